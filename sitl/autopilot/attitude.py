"""Attitude laws of the simulated vehicle: attitude that follows from the motion, plus wobble.

Frames: NED (north, east, down) and body FRD (forward, right, down). Rotations are
:class:`scipy.spatial.transform.Rotation` objects that rotate body FRD vectors into NED
(``q_ned_frd``). Gravity is +g along NED down.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from sitl.scenario import GRAVITY_M_S2

GRAVITY_NED_M_S2 = np.array([0.0, 0.0, GRAVITY_M_S2])
FIXED_WING_MAX_PITCH_DEG = 25.0


def multirotor_attitude(acc_ned_m_s2: np.ndarray, yaw_rad: np.ndarray) -> Rotation:
    """Thrust-vector law: body down axis along ``g - a``, nose towards ``yaw_rad``.

    A multirotor tilts its thrust to produce its acceleration: in a level coordinated turn this
    gives bank = atan(v * omega / g); accelerating forward pitches the nose down.
    ``acc_ned_m_s2`` has shape (N, 3), ``yaw_rad`` shape (N,).
    """
    down = GRAVITY_NED_M_S2 - acc_ned_m_s2
    down /= np.linalg.norm(down, axis=1, keepdims=True)
    heading = np.column_stack([np.cos(yaw_rad), np.sin(yaw_rad), np.zeros_like(yaw_rad)])
    right = np.cross(down, heading)
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    forward = np.cross(right, down)
    return Rotation.from_matrix(np.stack([forward, right, down], axis=2))


def fixed_wing_attitude(vel_ned_m_s: np.ndarray, acc_ned_m_s2: np.ndarray, yaw_rad: np.ndarray) -> Rotation:
    """Yaw = ``yaw_rad``, pitch = flight-path angle (limited to +-``FIXED_WING_MAX_PITCH_DEG``),
    bank = atan(lateral acceleration / g).

    Shapes: velocity and acceleration (N, 3), yaw (N,). Angle of attack and sideslip are zero.
    The path itself is the mission's (legs start and end at rest); only the attitude differs.
    """
    ground_speed = np.hypot(vel_ned_m_s[:, 0], vel_ned_m_s[:, 1])
    limit = np.radians(FIXED_WING_MAX_PITCH_DEG)
    pitch = np.clip(np.arctan2(-vel_ned_m_s[:, 2], np.maximum(ground_speed, 1e-3)), -limit, limit)
    lateral = -np.sin(yaw_rad) * acc_ned_m_s2[:, 0] + np.cos(yaw_rad) * acc_ned_m_s2[:, 1]
    roll = np.arctan2(lateral, GRAVITY_M_S2 - acc_ned_m_s2[:, 2])
    return Rotation.from_euler("ZYX", np.column_stack([yaw_rad, pitch, roll]))


class Wobble:
    """Deterministic attitude wobble: per axis a sum of three seeded sines.

    Each of roll and pitch peaks at ``amplitude_deg`` at most, yaw at half of it; the component
    frequencies are drawn within +-40 % of ``frequency_hz``.
    """

    COMPONENTS = 3

    def __init__(self, amplitude_deg: float, frequency_hz: float, seed: int) -> None:
        rng = np.random.default_rng(seed)
        shape = (3, self.COMPONENTS)  # axes roll, pitch, yaw x components
        self._freq_hz = frequency_hz * rng.uniform(0.6, 1.4, shape)
        self._phase_rad = rng.uniform(0.0, 2.0 * np.pi, shape)
        axis_scale = np.array([1.0, 1.0, 0.5])[:, None]
        self._amp_rad = np.radians(amplitude_deg) * axis_scale / self.COMPONENTS * np.ones(shape)

    def angles_rad(self, t_s: np.ndarray) -> np.ndarray:
        """(roll, pitch, yaw) offsets in radians at sim times ``t_s`` (N,), shape (N, 3)."""
        arg = 2.0 * np.pi * self._freq_hz[None] * np.asarray(t_s)[:, None, None] + self._phase_rad[None]
        return np.sum(self._amp_rad[None] * np.sin(arg), axis=2)


def apply_body_offsets(rot: Rotation, roll_pitch_yaw_rad: np.ndarray) -> Rotation:
    """Compose a small body-frame rotation (roll, pitch, yaw offsets, shape (N, 3)) after ``rot``."""
    offset = Rotation.from_euler("ZYX", roll_pitch_yaw_rad[:, ::-1])
    return rot * offset


def body_rates_frd_rad_s(before: Rotation, after: Rotation, dt_s: float | np.ndarray) -> np.ndarray:
    """Body angular rates (FRD, rad/s), shape (N, 3), from attitudes ``dt_s`` apart (a float or
    shape (N, 1)); a central difference when ``before``/``after`` straddle the instant."""
    return (before.inv() * after).as_rotvec() / dt_s


def quaternion_wxyz(rot: Rotation) -> np.ndarray:
    """Scalar-first unit quaternions with w >= 0, shape (N, 4)."""
    return rot.as_quat(canonical=True, scalar_first=True)


def euler_rpy_rad(rot: Rotation) -> np.ndarray:
    """(roll, pitch, yaw) in radians (ZYX convention, yaw in (-pi, pi]), shape (N, 3)."""
    return rot.as_euler("ZYX")[:, ::-1]
