"""Telemetry history keyed by autopilot time, and the interpolated vehicle state at any instant.

:class:`TelemetryHistory` keeps ring buffers (``history_s`` long) of ATTITUDE_QUATERNION and
ATTITUDE (both stored as ``q_ned_frd`` plus body rates), GLOBAL_POSITION_INT,
GIMBAL_DEVICE_ATTITUDE_STATUS and DISTANCE_SENSOR, and the latest HOME_POSITION.
:meth:`TelemetryHistory.state_at` interpolates them at one ``t_boot_ms``:

* attitude by quaternion SLERP (``scipy.spatial.transform.Slerp``), ATTITUDE_QUATERNION
  preferred over ATTITUDE; beyond the newest sample it is propagated with the body rates;
* position (lat, lon, alt AMSL, alt above home) and NED velocity linearly; beyond the newest
  sample it is dead-reckoned with the velocity (``pymap3d.ned2geodetic``);
* the gimbal attitude, if reported, converted to NED: GIMBAL_DEVICE_ATTITUDE_STATUS gives
  yaw relative to the vehicle heading unless its flags say earth frame (YAW_IN_EARTH_FRAME,
  or YAW_LOCK without YAW_IN_VEHICLE_FRAME), so a vehicle-frame quaternion is rotated by the
  vehicle's yaw at the same instant. The result rotates the gimbal's FRD frame (x along the
  optical axis) into NED;
* the downward rangefinder distance, linearly.

It refuses (:class:`TelemetryUnavailable`) when attitude or position is missing or would
need extrapolating more than ``max_extrapolation_ms`` (before the oldest or after the newest
sample). A step back of ``time_boot_ms`` (autopilot reboot) clears every buffer. Thread-safe:
samples arrive on the event loop, queries may come from any thread.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pymap3d
from scipy.spatial.transform import Rotation, Slerp

from payload_app.mavlink.health import AutopilotEvent, AutopilotState
from payload_app.mavlink.reboot import BootClockWatch
from payload_app.mavlink.series import Bracket, TimeSeries
from payload_app.mavlink.settings import TelemetrySettings
from payload_app.types import VehicleState

if TYPE_CHECKING:
    from payload_app.mavlink.link import MavlinkLink

_log = logging.getLogger(__name__)

MAV_SENSOR_ROTATION_PITCH_270 = 25
"""DISTANCE_SENSOR orientation of a downward-facing rangefinder."""
GIMBAL_DEVICE_FLAGS_YAW_LOCK = 16
GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME = 32
GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME = 64

TIMED_TYPES = (
    "ATTITUDE_QUATERNION",
    "ATTITUDE",
    "GLOBAL_POSITION_INT",
    "DISTANCE_SENSOR",
)


class TelemetryUnavailable(LookupError):
    """No usable telemetry for the requested instant; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class HomePosition:
    """Latest HOME_POSITION (WGS84, altitude AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


@dataclass(frozen=True)
class TelemetryStats:
    """Sample counts per buffer and housekeeping counters."""

    samples: dict[str, int]
    out_of_order: int
    reboots: int
    ignored: int


def gimbal_yaw_is_earth_frame(flags: int) -> bool:
    """True when a GIMBAL_DEVICE_ATTITUDE_STATUS quaternion's yaw is relative to North."""
    if flags & GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME:
        return True
    if flags & GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME:
        return False
    return bool(flags & GIMBAL_DEVICE_FLAGS_YAW_LOCK)  # legacy: yaw lock means earth frame


def _rotation(q_wxyz: tuple[float, ...]) -> Rotation:
    return Rotation.from_quat(np.asarray(q_wxyz[:4], dtype=float), scalar_first=True)


def _quat(rot: Rotation) -> tuple[float, float, float, float]:
    q = rot.as_quat(canonical=True, scalar_first=True)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


class TelemetryHistory:
    """Autopilot telemetry buffers and :meth:`state_at` (see the module docstring)."""

    def __init__(self, settings: TelemetrySettings) -> None:
        self.settings = settings
        history_ms = settings.history_s * 1000.0
        self._att_q = TimeSeries("ATTITUDE_QUATERNION", history_ms)  # w, x, y, z, p, q, r (rad/s)
        self._att_e = TimeSeries("ATTITUDE", history_ms)  # same layout, from Euler angles
        self._pos = TimeSeries("GLOBAL_POSITION_INT", history_ms)  # lat, lon, alt, rel_alt, vn, ve, vd
        self._gimbal = TimeSeries("GIMBAL_DEVICE_ATTITUDE_STATUS", history_ms)  # w, x, y, z, earth(0/1)
        self._range = TimeSeries("DISTANCE_SENSOR", history_ms)  # metres
        self._series = (self._att_q, self._att_e, self._pos, self._gimbal, self._range)
        self._home: HomePosition | None = None
        self._watch = BootClockWatch(settings.reboot_backstep_ms)
        self._lock = threading.RLock()
        self._out_of_order = 0
        self._reboots = 0
        self._ignored = 0
        self._unsubscribe: list[Callable[[], None]] = []
        self._handlers: dict[str, Callable[[Any], None]] = {
            "ATTITUDE_QUATERNION": self._add_attitude_quaternion,
            "ATTITUDE": self._add_attitude,
            "GLOBAL_POSITION_INT": self._add_position,
            "GIMBAL_DEVICE_ATTITUDE_STATUS": self._add_gimbal,
            "DISTANCE_SENSOR": self._add_range,
            "HOME_POSITION": self._add_home,
        }

    # ----------------------------------------------------------------- wiring
    def attach(self, link: MavlinkLink) -> TelemetryHistory:
        """Subscribe to the autopilot's telemetry on ``link`` (and its reboot events); returns self.

        Gimbal status is taken from any component of the autopilot's system, whatever its
        target fields say (gimbal devices address it to their gimbal manager).
        """
        for msg_type in (*TIMED_TYPES, "HOME_POSITION"):
            self._unsubscribe.append(link.subscribe(msg_type, self.add, from_autopilot=True))

        def gimbal(msg: Any) -> None:
            if link.autopilot_sysid is not None and msg.get_srcSystem() == link.autopilot_sysid:
                self.add(msg)

        self._unsubscribe.append(link.subscribe("GIMBAL_DEVICE_ATTITUDE_STATUS", gimbal, promiscuous=True))
        self._unsubscribe.append(link.on_autopilot_state(self._on_autopilot_state))
        return self

    def detach(self) -> None:
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._unsubscribe = []

    def _on_autopilot_state(self, event: AutopilotEvent) -> None:
        if event.state is AutopilotState.REBOOTED:
            self.clear()

    # ----------------------------------------------------------------- intake
    def add(self, msg: Any) -> None:
        """Store one telemetry message (pymavlink message object); others are ignored."""
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            self._ignored += 1
            return
        with self._lock:
            handler(msg)

    def clear(self) -> None:
        """Forget all samples (autopilot rebooted)."""
        with self._lock:
            for series in self._series:
                series.clear()
            self._home = None
            self._watch.reset()

    def _append(self, series: TimeSeries, msg_type: str, t_boot_ms: float, values: tuple[float, ...]) -> None:
        if self._watch.observe(msg_type, t_boot_ms):
            self._reboots += 1
            _log.warning("%s time_boot_ms stepped back to %.0f: autopilot reboot, history cleared", msg_type, t_boot_ms)
            for s in self._series:
                s.clear()
            self._home = None
        if not series.append(t_boot_ms, values):
            self._out_of_order += 1

    def _add_attitude_quaternion(self, msg: Any) -> None:
        q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
        norm = float(np.linalg.norm(q))
        if not math.isfinite(norm) or norm < 0.5:
            self._ignored += 1
            return
        q /= norm
        rates = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
        self._append(self._att_q, "ATTITUDE_QUATERNION", float(msg.time_boot_ms), (*map(float, q), *rates))

    def _add_attitude(self, msg: Any) -> None:
        angles = (msg.yaw, msg.pitch, msg.roll)
        if not all(math.isfinite(a) for a in angles):
            self._ignored += 1
            return
        q = _quat(Rotation.from_euler("ZYX", angles))
        rates = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
        self._append(self._att_e, "ATTITUDE", float(msg.time_boot_ms), (*q, *rates))

    def _add_position(self, msg: Any) -> None:
        values = (
            msg.lat / 1e7,
            msg.lon / 1e7,
            msg.alt / 1000.0,
            msg.relative_alt / 1000.0,
            msg.vx / 100.0,
            msg.vy / 100.0,
            msg.vz / 100.0,
        )
        self._append(self._pos, "GLOBAL_POSITION_INT", float(msg.time_boot_ms), values)

    def _add_gimbal(self, msg: Any) -> None:
        q = np.array(msg.q, dtype=float)
        norm = float(np.linalg.norm(q))
        if not math.isfinite(norm) or norm < 0.5:  # NaN quaternion: no attitude known
            self._ignored += 1
            return
        earth = 1.0 if gimbal_yaw_is_earth_frame(int(msg.flags)) else 0.0
        values = (*map(float, q / norm), earth)
        self._append(self._gimbal, "GIMBAL_DEVICE_ATTITUDE_STATUS", float(msg.time_boot_ms), values)

    def _add_range(self, msg: Any) -> None:
        if msg.orientation != MAV_SENSOR_ROTATION_PITCH_270:
            self._ignored += 1
            return
        if not msg.min_distance <= msg.current_distance <= msg.max_distance:
            self._ignored += 1  # out of the sensor's valid range
            return
        self._append(self._range, "DISTANCE_SENSOR", float(msg.time_boot_ms), (msg.current_distance / 100.0,))

    def _add_home(self, msg: Any) -> None:
        self._home = HomePosition(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)

    # ----------------------------------------------------------------- queries
    @property
    def home(self) -> HomePosition | None:
        return self._home

    def stats(self) -> TelemetryStats:
        with self._lock:
            return TelemetryStats(
                samples={s.name: len(s) for s in self._series},
                out_of_order=self._out_of_order,
                reboots=self._reboots,
                ignored=self._ignored,
            )

    def _locate(self, series: TimeSeries, t_boot_ms: float) -> Bracket:
        if not len(series):
            raise TelemetryUnavailable(f"no {series.name} received")
        b = series.bracket(t_boot_ms)
        limit = self.settings.max_extrapolation_ms
        if b.outside_ms > limit:
            raise TelemetryUnavailable(
                f"{series.name}: t_boot_ms={t_boot_ms:.1f} is {b.outside_ms:.1f} ms after the newest sample "
                f"(max_extrapolation_ms={limit:g})"
            )
        if -b.outside_ms > limit:
            raise TelemetryUnavailable(
                f"{series.name}: t_boot_ms={t_boot_ms:.1f} is {-b.outside_ms:.1f} ms before the oldest sample "
                f"(max_extrapolation_ms={limit:g}, history_s={self.settings.history_s:g})"
            )
        return b

    def _attitude_at(self, t_boot_ms: float) -> tuple[Rotation, float, tuple[float, float, float]]:
        try:
            return self._slerp(self._att_q, t_boot_ms)
        except TelemetryUnavailable as preferred:
            try:
                return self._slerp(self._att_e, t_boot_ms)
            except TelemetryUnavailable as fallback:
                raise TelemetryUnavailable(f"attitude: {preferred.reason}; {fallback.reason}") from None

    def _slerp(self, series: TimeSeries, t_boot_ms: float) -> tuple[Rotation, float, tuple[float, float, float]]:
        """Attitude (SLERP), age and body rates (FRD rad/s, linear) at ``t_boot_ms``."""
        b = self._locate(series, t_boot_ms)
        v0 = series.value(b.i0)
        if b.i0 == b.i1:  # outside the span: propagate with the body rates
            rates = (v0[4], v0[5], v0[6])
            return _rotation(v0) * Rotation.from_rotvec(np.asarray(rates) * (b.outside_ms / 1000.0)), b.age_ms, rates
        v1 = series.value(b.i1)
        ends = Rotation.from_quat(np.array([v0[:4], v1[:4]]), scalar_first=True)
        r0, r1 = np.asarray(v0[4:7]), np.asarray(v1[4:7])
        rate = r0 + (r1 - r0) * b.frac
        return Slerp([0.0, 1.0], ends)(b.frac), b.age_ms, (float(rate[0]), float(rate[1]), float(rate[2]))

    def _position_at(self, t_boot_ms: float) -> tuple[tuple[float, ...], float]:
        b = self._locate(self._pos, t_boot_ms)
        v0 = self._pos.value(b.i0)
        if b.i0 == b.i1:
            dt_s = b.outside_ms / 1000.0
            if dt_s == 0.0:
                return v0, b.age_ms
            lat, lon, alt, rel, vn, ve, vd = v0
            lat1, lon1, _ = pymap3d.ned2geodetic(vn * dt_s, ve * dt_s, vd * dt_s, lat, lon, alt)
            return (float(lat1), float(lon1), alt - vd * dt_s, rel - vd * dt_s, vn, ve, vd), b.age_ms
        v1 = list(self._pos.value(b.i1))
        if v1[1] - v0[1] > 180.0:  # longitude across the antimeridian
            v1[1] -= 360.0
        elif v0[1] - v1[1] > 180.0:
            v1[1] += 360.0
        f = b.frac
        out = [a + (c - a) * f for a, c in zip(v0, v1, strict=True)]
        out[1] = (out[1] + 180.0) % 360.0 - 180.0
        return tuple(out), b.age_ms

    def _slerp_gimbal(self, t_boot_ms: float) -> tuple[Rotation, float]:
        b = self._locate(self._gimbal, t_boot_ms)
        v0 = self._gimbal.value(b.i0)
        if b.i0 == b.i1:
            rot = _rotation(v0)
        else:
            ends = Rotation.from_quat(np.array([v0[:4], self._gimbal.value(b.i1)[:4]]), scalar_first=True)
            rot = Slerp([0.0, 1.0], ends)(b.frac)
        return rot, v0[4]

    def _range_at(self, t_boot_ms: float) -> float | None:
        try:
            b = self._locate(self._range, t_boot_ms)
        except TelemetryUnavailable:
            return None
        r0 = self._range.value(b.i0)[0]
        return r0 + (self._range.value(b.i1)[0] - r0) * b.frac

    def state_at(self, t_boot_ms: float) -> VehicleState:
        """Vehicle state at autopilot time ``t_boot_ms`` (ms since autopilot boot).

        Raises :class:`TelemetryUnavailable` when attitude or position is unavailable there.
        ``age_ms`` is the larger of the attitude and position ages (query time minus the newest
        sample at or before it); ``stale`` when it exceeds ``stale_after_ms``.
        """
        if not math.isfinite(t_boot_ms):
            raise ValueError(f"t_boot_ms must be finite, got {t_boot_ms}")
        with self._lock:
            body, att_age, rates = self._attitude_at(t_boot_ms)
            pos, pos_age = self._position_at(t_boot_ms)
            gimbal_q = self._gimbal_ned(t_boot_ms, body)
            range_m = self._range_at(t_boot_ms)
            home = self._home
        age_ms = max(att_age, pos_age)
        return VehicleState(
            t_boot_ms=float(t_boot_ms),
            lat_deg=pos[0],
            lon_deg=pos[1],
            alt_amsl_m=pos[2],
            alt_rel_home_m=pos[3],
            vel_ned_m_s=(pos[4], pos[5], pos[6]),
            rate_frd_rad_s=rates,
            q_ned_frd=_quat(body),
            home_alt_amsl_m=home.alt_amsl_m if home else None,
            gimbal_q_ned_cam=gimbal_q,
            range_to_ground_m=range_m,
            stale=age_ms > self.settings.stale_after_ms,
            age_ms=age_ms,
        )

    def _gimbal_ned(self, t_boot_ms: float, body: Rotation) -> tuple[float, float, float, float] | None:
        try:
            rot, earth = self._slerp_gimbal(t_boot_ms)
        except TelemetryUnavailable:
            return None
        if not earth:
            yaw = body.as_euler("ZYX")[0]
            rot = Rotation.from_euler("Z", yaw) * rot
        return _quat(rot)
