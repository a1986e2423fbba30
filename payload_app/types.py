"""The nouns shared by the pipeline stages.

Frozen dataclasses with units and frames in their field names. Conventions used project-wide
(the simulator in ``sitl/`` uses the very same ones):

* Local time is ``time.monotonic_ns()`` (``t_mono_ns``). Autopilot time is its boot clock
  (``t_boot_ms``, float milliseconds). :mod:`payload_app.mavlink.timesync` maps one to the other.
* Quaternions are Hamilton, scalar first ``(w, x, y, z)``. ``q_ned_frd`` rotates a vector
  expressed in body FRD (forward, right, down) into local NED (north, east, down), exactly as
  MAVLink ATTITUDE_QUATERNION ``q1..q4``.
* Images live in the common plane of :data:`FRAME_HEIGHT_PX` x :data:`FRAME_WIDTH_PX`; pixel
  coordinates ``(u, v)`` are (right, down) with integer values at pixel centres (OpenCV).
* Boxes are ``(x_min, y_min, x_max, y_max)`` in pixels of the common plane.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntFlag
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:  # annotations only: loading a profile (check-config) needs no numpy
    import numpy as np

FRAME_HEIGHT_PX = 301
FRAME_WIDTH_PX = 391
FRAME_CHANNELS = 5
"""Channel layout of an assembled frame: RGB 0-2, thermal 3, event 4 (uint8)."""

CLASS_NAMES: tuple[str, ...] = ("vehicle",)
"""Detector classes (index 1.. in torchvision terms; 0 is background)."""


class Modality(IntFlag):
    """Bit set of sensor modalities (also used as the supporting-modalities field of reports)."""

    NONE = 0
    RGB = 1
    THERMAL = 2
    EVENT = 4
    ALL = 7

    @classmethod
    def parse(cls, names: str | list[str] | tuple[str, ...]) -> Modality:
        """``"rgb,thermal"`` or ``["rgb", "thermal"]`` -> ``Modality.RGB | Modality.THERMAL``."""
        if isinstance(names, str):
            names = [n for n in names.replace("+", ",").split(",") if n.strip()]
        out = cls.NONE
        for name in names:
            key = name.strip().upper()
            if key not in cls.__members__ or key in ("NONE", "ALL"):
                raise ValueError(f"unknown modality {name!r}; allowed: rgb, thermal, event")
            out |= cls[key]
        return out

    def names(self) -> list[str]:
        return [str(m.name).lower() for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT) if m in self]


@dataclass(frozen=True)
class VehicleState:
    """Interpolated vehicle state at one instant of autopilot time.

    Positions are WGS84 latitude/longitude; ``alt_amsl_m`` is MAVLink's ``alt`` (above mean sea
    level), ``alt_rel_home_m`` is above the home position. ``q_ned_frd`` is the body attitude.
    ``gimbal_q_ned_cam`` is the gimbal's camera-frame attitude in NED when a gimbal reports it.
    ``rate_frd_rad_s`` lets geolocation widen its uncertainty for timing error during rotations.
    ``stale`` is true when the newest sample used is older than the configured staleness bound.
    """

    t_boot_ms: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_home_m: float
    vel_ned_m_s: tuple[float, float, float]
    q_ned_frd: tuple[float, float, float, float]
    home_alt_amsl_m: float | None = None
    gimbal_q_ned_cam: tuple[float, float, float, float] | None = None
    range_to_ground_m: float | None = None
    rate_frd_rad_s: tuple[float, float, float] | None = None
    """Body angular rates (roll, pitch, yaw rate about FRD axes, rad/s) when telemetry has them."""
    stale: bool = False
    age_ms: float = 0.0


@dataclass(frozen=True)
class FrameTiming:
    """Where a frame set's time went before the detector, local ``time.monotonic_ns()``.

    ``t_trigger_mono_ns``: the trigger instant; ``t_frames_mono_ns``: when each camera's answer
    reached the frame source (capture thread), by modality name (``rgb``, ``thermal``,
    ``event``; a camera that answered empty is absent); ``t_taken_mono_ns``: when the consumer
    took the set (after waiting for its last camera or its timeout, and for itself to be free);
    ``t_assembled_mono_ns``: when assembly (warp, AGC, stacking) ended.
    """

    t_trigger_mono_ns: int
    t_frames_mono_ns: Mapping[str, int]
    t_taken_mono_ns: int
    t_assembled_mono_ns: int
    cameras: int = 3
    """Cameras asked for a frame (a set with fewer frames waited for its timeout)."""


@dataclass(frozen=True, eq=False)
class FrameSet:
    """One triggered, aligned 5-channel frame set.

    ``image`` is uint8 of shape (301, 391, 5): RGB 0-2, thermal 3, event 4. ``modalities`` lists
    the channels that really came from a working sensor; the absent ones are zero and must be
    masked by the detector. ``t_boot_ms`` is None until time sync has converged.
    """

    seq: int
    t_mono_ns: int
    image: np.ndarray
    modalities: Modality = Modality.ALL
    t_boot_ms: float | None = None
    t_unix_s: float | None = None
    state: VehicleState | None = None
    timing: FrameTiming | None = None
    """Capture and assembly times (the frame source fills it; None for sets made elsewhere)."""

    @property
    def degraded(self) -> bool:
        return self.modalities != Modality.ALL


@dataclass(frozen=True)
class Detection:
    """One detector output in the common image plane (pixels)."""

    box_xyxy_px: tuple[float, float, float, float]
    score: float
    class_id: int = 1
    modalities: Modality = Modality.ALL

    @property
    def bottom_centre_px(self) -> tuple[float, float]:
        x0, _, x1, y1 = self.box_xyxy_px
        return ((x0 + x1) / 2.0, y1)


@dataclass(frozen=True)
class GeoTarget:
    """A detection located on the ground.

    ``pos_ned_m`` is in the local NED frame of the geolocation origin; ``cov_ne_m2`` is the 2x2
    horizontal covariance (north, east) in m^2. ``alt_amsl_m`` is the ground height (AMSL).
    """

    detection: Detection
    t_boot_ms: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    pos_ned_m: tuple[float, float, float]
    cov_ne_m2: tuple[tuple[float, float], tuple[float, float]]
    h_acc_m: float
    v_acc_m: float
    ground_range_m: float


@dataclass(frozen=True)
class Track:
    """A tracked vehicle on the ground plane (local NED, metres)."""

    track_id: int
    class_id: int
    state: str
    """One of ``tentative``, ``confirmed``, ``coasting``, ``lost``."""
    t_boot_ms: float
    pos_ned_m: tuple[float, float]
    cov_ne_m2: tuple[tuple[float, float], tuple[float, float]]
    vel_ned_m_s: tuple[float, float]
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    best_score: float
    last_score: float
    hits: int
    modalities: Modality = Modality.NONE
    first_seen_boot_ms: float = 0.0
    last_seen_boot_ms: float = 0.0
    last_box_xyxy_px: tuple[float, float, float, float] | None = None
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def heading_deg(self) -> float:
        """Course over ground, degrees clockwise from north in [0, 360)."""
        return math.degrees(math.atan2(self.vel_ned_m_s[1], self.vel_ned_m_s[0])) % 360.0

    @property
    def speed_m_s(self) -> float:
        return math.hypot(*self.vel_ned_m_s)


class Footprint(Protocol):
    """What the camera sees on the ground (:class:`payload_app.geo.footprint.GroundFootprint`);
    the tracker tells a miss in view from a target out of view with it."""

    def contains(self, points_ne_m: np.ndarray) -> np.ndarray:
        """(N,) bool for (N, 2) local north/east points in metres."""
        ...
