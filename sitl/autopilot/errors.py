"""The telemetry half of the error budget: what the stub SENDS differs from its true state.

:class:`GaussMarkov` is a seeded first-order Gauss-Markov process sampled on a fixed sim-time
grid (so the realised error is a pure function of seed and sim time, whatever the send times
are; between grid points it is interpolated linearly). :class:`TelemetryErrors` combines the
``[errors]`` table of a scenario (roll/pitch and heading biases, white attitude noise, the
correlated GPS error and the altitude bias) with the deprecated ``[autopilot]`` white altitude
noise, and applies them to attitudes and positions. The truth stays clean.

Frames and units: biases are radians on the aerospace Euler angles (roll, pitch, yaw of body FRD
in NED), GPS errors metres north/east, altitude metres (up positive); sim time in seconds.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pymap3d
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from payload_app.types import VehicleState
from sitl.autopilot.trajectory import TrueState
from sitl.scenario import AutopilotSettings, ErrorSettings, OriginSettings

GRID_DT_S = 0.1
"""Sim-time step of the Gauss-Markov grid (the stub sends attitude at up to 50 Hz; biases change
over tens of seconds, so 10 Hz with linear interpolation is exact enough)."""
GRID_CHUNK = 4096
"""Grid points generated at a time (the process extends lazily as sim time advances)."""


class GaussMarkov:
    """``dims`` independent stationary first-order Gauss-Markov processes of 1 sigma ``sigma``.

    ``tau_s = 0`` gives a constant drawn once (``zero_tau="constant"``, for biases) or white noise,
    a fresh draw at every call (``zero_tau="white"``, for noise); ``sigma = 0`` gives zeros.
    ``value_at(t_s)`` is defined for ``t_s >= 0`` (earlier times get the value at 0).
    """

    def __init__(self, sigma: float, tau_s: float, dims: int, rng: np.random.Generator,
                 zero_tau: str = "constant") -> None:
        self.sigma = float(sigma)
        self.tau_s = float(tau_s)
        self.dims = dims
        self.white = self.tau_s == 0 and zero_tau == "white"
        self._rng = rng
        self._grid = rng.normal(0.0, 1.0, (1, dims)) * self.sigma
        self._lock = threading.Lock()

    def _extend_to(self, index: int) -> None:
        while len(self._grid) <= index:
            if self.tau_s == 0 or self.sigma == 0:
                block = np.repeat(self._grid[-1:], GRID_CHUNK, axis=0)
            else:
                phi = np.exp(-GRID_DT_S / self.tau_s)
                kick = self._rng.normal(0.0, self.sigma * np.sqrt(1.0 - phi**2), (GRID_CHUNK, self.dims))
                # x[k] = phi x[k-1] + kick[k], continuing from the last grid value
                block, _ = lfilter([1.0], [1.0, -phi], kick, axis=0, zi=(phi * self._grid[-1])[None, :])
            self._grid = np.concatenate([self._grid, block])

    def value_at(self, t_s: float) -> np.ndarray:
        """(dims,) value at sim time ``t_s`` (linear between grid points)."""
        if self.sigma == 0:
            return np.zeros(self.dims)
        if self.white:
            with self._lock:
                return np.asarray(self._rng.normal(0.0, self.sigma, self.dims))
        x = max(float(t_s), 0.0) / GRID_DT_S
        i = int(np.floor(x))
        with self._lock:
            self._extend_to(i + 1)
            a, b = self._grid[i], self._grid[i + 1]
        w = x - i
        return np.asarray((1.0 - w) * a + w * b)


class TelemetryErrors:
    """Errors of the sent attitude and position (see the module docstring).

    One generator per process, spawned from ``rng`` in a fixed order, so adding an error source
    does not change the others' realisation.
    """

    def __init__(self, errors: ErrorSettings, autopilot: AutopilotSettings, origin: OriginSettings,
                 rng: np.random.Generator) -> None:
        self.settings = errors
        self._origin = origin
        rngs = rng.spawn(5)
        self.roll_pitch_bias = GaussMarkov(np.radians(errors.attitude_bias_deg), errors.bias_tau_s, 2, rngs[0])
        self.heading_bias = GaussMarkov(np.radians(errors.heading_bias_deg), errors.bias_tau_s, 1, rngs[1])
        self.gps = GaussMarkov(errors.gps_noise_m, errors.gps_tau_s, 2, rngs[2], zero_tau="white")
        self.altitude_bias = GaussMarkov(errors.altitude_bias_m, errors.bias_tau_s, 1, rngs[3])
        self._white = rngs[4]
        self._att_noise_rad = float(np.radians(errors.attitude_noise_deg))
        self._alt_noise_m = float(autopilot.altitude_noise_m)  # deprecated white altitude noise
        self._white_lock = threading.Lock()

    def attitude_bias_rad(self, t_s: float) -> np.ndarray:
        """(3,) roll, pitch, yaw bias at sim time ``t_s``, radians."""
        return np.concatenate([self.roll_pitch_bias.value_at(t_s), self.heading_bias.value_at(t_s)])

    def attitude(self, q_ned_frd: tuple[float, float, float, float], t_s: float) -> Rotation:
        """The attitude to send for the true ``q_ned_frd`` (scalar first) at sim time ``t_s``."""
        rot = Rotation.from_quat(q_ned_frd, scalar_first=True)
        offset = self.attitude_bias_rad(t_s)
        if self._att_noise_rad > 0:
            with self._white_lock:
                offset = offset + self._white.normal(0.0, self._att_noise_rad, 3)
        if not offset.any():
            return rot
        rpy = rot.as_euler("ZYX")[::-1] + offset
        return Rotation.from_euler("ZYX", rpy[::-1])

    def position(self, state: TrueState, t_s: float) -> tuple[float, float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m, alt_rel_home_m) to send for the true ``state`` at ``t_s``."""
        d_alt = float(self.altitude_bias.value_at(t_s)[0])
        if self._alt_noise_m > 0:
            with self._white_lock:
                d_alt += float(self._white.normal(0.0, self._alt_noise_m))
        dn, de = self.gps.value_at(t_s)
        if dn == 0 and de == 0:
            return state.lat_deg, state.lon_deg, state.alt_amsl_m + d_alt, state.alt_rel_home_m + d_alt
        n, e, d = state.pos_ned_m
        lat, lon, _ = pymap3d.ned2geodetic(
            n + dn, e + de, d, self._origin.lat_deg, self._origin.lon_deg, self._origin.alt_amsl_m
        )
        return float(lat), float(lon), state.alt_amsl_m + d_alt, state.alt_rel_home_m + d_alt

    def told_state(self, state: TrueState, t_s: float, home_alt_amsl_m: float | None = None) -> VehicleState:
        """The payload's view of the true ``state`` at sim time ``t_s`` (boot time = sim time): the
        sent position and attitude (drawn in that order), the true velocity and body rates."""
        lat, lon, alt, rel = self.position(state, t_s)
        q = self.attitude(state.q_ned_frd, t_s).as_quat(scalar_first=True)
        return VehicleState(t_boot_ms=t_s * 1000.0, lat_deg=lat, lon_deg=lon, alt_amsl_m=alt, alt_rel_home_m=rel,
                            vel_ned_m_s=state.vel_ned_m_s,
                            q_ned_frd=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                            home_alt_amsl_m=home_alt_amsl_m, rate_frd_rad_s=state.rates_frd_rad_s)

    def series(self, t0_s: float, t1_s: float, dt_s: float = 1.0) -> dict[str, Any]:
        """The realised slowly varying errors from ``t0_s`` to ``t1_s`` (for ``truth_errors.json``):
        times and roll/pitch/heading biases (deg), GPS north/east (m), altitude bias (m)."""
        times = np.arange(max(t0_s, 0.0), max(t1_s, 0.0) + 1e-9, dt_s)
        att = np.degrees(np.array([self.attitude_bias_rad(t) for t in times])).reshape(-1, 3)
        gps = np.array([self.gps.value_at(t) for t in times]).reshape(-1, 2)
        alt = np.array([self.altitude_bias.value_at(t)[0] for t in times])
        r = np.round
        return {
            "t_sim_s": r(times, 3).tolist(),
            "roll_bias_deg": r(att[:, 0], 4).tolist(),
            "pitch_bias_deg": r(att[:, 1], 4).tolist(),
            "heading_bias_deg": r(att[:, 2], 4).tolist(),
            "gps_north_m": r(gps[:, 0], 3).tolist(),
            "gps_east_m": r(gps[:, 1], 3).tolist(),
            "altitude_bias_m": r(alt, 3).tolist(),
        }
