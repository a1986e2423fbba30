"""Camera flights for the dataset writer when no scenario is given: varied, short, straight passes.

Each sequence is a straight pass at constant velocity over the world at 60-150 m, heading
random, with the camera (a gimbal) looking 0-30 deg off nadir and a small deterministic wobble
of body and camera (a few tenths of a degree, ~1-3 Hz), so platform motion produces events and
motion blur as in flight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl.world.rasterize import CameraPose


def quat_zyx_deg(roll_deg: float, pitch_deg: float, yaw_deg: float) -> tuple[float, float, float, float]:
    """Scalar-first quaternion (w >= 0) of aerospace Z-Y-X angles: the closed form of
    :func:`payload_app.geo.frames.quat_from_euler_deg` (checked against it in the tests), without
    scipy's per-call overhead (this runs ~10 times per rendered frame)."""
    r, p, y = np.radians(roll_deg) / 2, np.radians(pitch_deg) / 2, np.radians(yaw_deg) / 2
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy)
    sign = -1.0 if q[0] < 0 else 1.0
    return (float(sign * q[0]), float(sign * q[1]), float(sign * q[2]), float(sign * q[3]))


@dataclass(frozen=True)
class FlightPass:
    """Straight pass: position ``start_ned_m`` at ``t0_s``, constant ``vel_ned_m_s``; camera
    attitude Z-Y-X (yaw, pitch, roll) in degrees with ``pitch_deg = -90 + off_nadir``."""

    t0_s: float
    start_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    yaw_deg: float
    yaw_rate_deg_s: float
    camera_pitch_deg: float
    camera_yaw_offset_deg: float
    wobble_deg: float
    wobble_hz: tuple[float, float, float]
    wobble_phase: tuple[float, float, float]

    def pose_at(self, t_s: float) -> CameraPose:
        dt = t_s - self.t0_s
        pos = tuple(float(p + v * dt) for p, v in zip(self.start_ned_m, self.vel_ned_m_s, strict=True))
        wob = [self.wobble_deg * np.sin(2 * np.pi * f * dt + ph) for f, ph in zip(self.wobble_hz, self.wobble_phase,
                                                                                 strict=True)]
        yaw = self.yaw_deg + self.yaw_rate_deg_s * dt
        body = quat_zyx_deg(wob[0], -3.0 + wob[1], yaw)
        cam_yaw = yaw + self.camera_yaw_offset_deg + wob[2]
        cam = quat_zyx_deg(wob[0] * 0.5, self.camera_pitch_deg + wob[1] * 0.5, cam_yaw)
        return CameraPose(pos, body, cam)  # type: ignore[arg-type]


def random_pass(rng: np.random.Generator, size_m: float, t0_s: float, duration_s: float,
                alt_range_m: tuple[float, float] = (60.0, 150.0), off_nadir_max_deg: float = 30.0,
                centre_ne_m: np.ndarray | None = None) -> FlightPass:
    """A pass over the inner part of the world for ``duration_s`` from ``t0_s``, its middle at
    ``centre_ne_m`` (clipped to the inner part) or at random."""
    alt = float(rng.uniform(*alt_range_m))
    speed = float(rng.uniform(3.0, 15.0))
    course = float(rng.uniform(0.0, 2 * np.pi))
    vel = (speed * np.cos(course), speed * np.sin(course), 0.0)
    margin = min(size_m / 2 - 50.0, size_m / 2 - 0.5 * speed * duration_s - 120.0)
    margin = max(margin, 0.0)
    mid = rng.uniform(-margin, margin, 2) if centre_ne_m is None else np.clip(centre_ne_m, -margin, margin)
    start = (float(mid[0] - vel[0] * duration_s / 2), float(mid[1] - vel[1] * duration_s / 2), -alt)
    return FlightPass(
        t0_s=t0_s,
        start_ned_m=start,
        vel_ned_m_s=(float(vel[0]), float(vel[1]), 0.0),
        yaw_deg=float(np.degrees(course) + rng.normal(0, 10)),
        yaw_rate_deg_s=float(rng.normal(0, 1.5)),
        camera_pitch_deg=-90.0 + float(rng.uniform(0.0, off_nadir_max_deg)),
        camera_yaw_offset_deg=float(rng.uniform(-180, 180)),
        wobble_deg=float(rng.uniform(0.1, 0.8)),
        wobble_hz=tuple(float(x) for x in rng.uniform(0.7, 3.0, 3)),  # type: ignore[arg-type]
        wobble_phase=tuple(float(x) for x in rng.uniform(0, 2 * np.pi, 3)),  # type: ignore[arg-type]
    )


class TrajectoryPoses:
    """Camera poses along a true flight: ``trajectory`` (``states_at(times_s)`` with ``pos_ned_m``
    (N, 3) and ``q_ned_frd`` (N, 4), as :class:`sitl.autopilot.trajectory.Trajectory`; or only
    ``state_at(t_s)``) plus the lever arm of ``camera`` (a :class:`~payload_app.geo.camera.CameraModel`).

    Call it with one sim time, or :meth:`many` with all the times of a frame: one batched
    trajectory evaluation instead of one per time (the renderer needs ~11 a frame).
    """

    def __init__(self, trajectory: object, camera: object) -> None:
        self.trajectory = trajectory
        self.camera = camera

    def __call__(self, t_s: float) -> CameraPose:
        return self.many(np.array([t_s], dtype=float))[0]

    def many(self, times_s: np.ndarray) -> list[CameraPose]:
        """Poses at ``times_s`` (seconds, (N,)), in order."""
        lever = self.camera.camera_position_ned  # type: ignore[attr-defined]
        batched = getattr(self.trajectory, "states_at", None)
        if batched is not None:
            states = batched(np.asarray(times_s, dtype=float))
            pos_all, q_all = np.asarray(states.pos_ned_m, dtype=float), np.asarray(states.q_ned_frd, dtype=float)
            pairs = [(pos_all[i], q_all[i]) for i in range(len(times_s))]
        else:
            one = [self.trajectory.state_at(float(t)) for t in times_s]  # type: ignore[attr-defined]
            pairs = [(np.asarray(s.pos_ned_m, dtype=float), np.asarray(s.q_ned_frd, dtype=float)) for s in one]
        out = []
        for pos_v, q in pairs:
            q_t = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
            pos = lever(pos_v, q_t)
            out.append(CameraPose((float(pos[0]), float(pos[1]), float(pos[2])), q_t))
        return out
