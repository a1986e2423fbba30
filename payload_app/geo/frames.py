"""Reference frames: rotations between camera optical, camera FRD, body FRD and local NED, and
local NED <-> geodetic conversion.

Conventions (project-wide, see :mod:`payload_app.types`):

* Quaternions are Hamilton, scalar first ``(w, x, y, z)``; ``q_ned_frd`` rotates a vector given
  in body FRD (forward, right, down) into local NED (north, east, down).
* Euler angles are aerospace intrinsic Z-Y-X (yaw, then pitch, then roll), in degrees, describing
  the FRD frame relative to NED (or a camera frame relative to body FRD for a mount).
* The OpenCV optical frame is x right, y down, z forward (along the boresight).

Heights: pymap3d's geodetic maths wants heights above the WGS84 ellipsoid, MAVLink reports
heights above mean sea level (AMSL). :class:`GeoOrigin` carries ``geoid_height_m`` (the geoid
undulation N, ellipsoid height = AMSL + N). Every public function here takes and returns AMSL;
N is added before and removed after pymap3d. With the default N = 0 the AMSL surface is used as
if it were the ellipsoid: over a flight area of a few kilometres N is practically constant, so the
horizontal error of this choice is far below a centimetre, and heights stay consistently AMSL.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymap3d
from scipy.spatial.transform import Rotation

QuatLike = Sequence[float] | np.ndarray

R_FRD_FROM_OPTICAL: np.ndarray = np.array(
    [
        [0.0, 0.0, 1.0],  # forward = optical z
        [1.0, 0.0, 0.0],  # right   = optical x
        [0.0, 1.0, 0.0],  # down    = optical y
    ]
)
"""3x3 matrix taking a vector in the OpenCV optical frame (x right, y down, z forward) into the
camera's FRD frame (forward, right, down): ``v_frd = R_FRD_FROM_OPTICAL @ v_optical``."""
R_FRD_FROM_OPTICAL.setflags(write=False)


def _as_quat(q: QuatLike, name: str = "q") -> np.ndarray:
    arr = np.asarray(q, dtype=float)
    if arr.shape != (4,):
        raise ValueError(f"{name} must be a (w, x, y, z) quaternion of 4 numbers, got shape {arr.shape}")
    norm = float(np.linalg.norm(arr))
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError(f"{name} = {tuple(arr.tolist())} is not a valid quaternion (needs finite, non-zero norm)")
    return arr / norm


def rotation_from_quat(q: QuatLike, name: str = "q") -> Rotation:
    """scipy Rotation from a scalar-first ``(w, x, y, z)`` quaternion (normalised here).

    Raises ValueError naming ``name`` for a wrong shape, a zero or a non-finite quaternion.
    """
    return Rotation.from_quat(_as_quat(q, name), scalar_first=True)


def quat_from_rotation(rot: Rotation) -> np.ndarray:
    """Scalar-first ``(w, x, y, z)`` quaternion of a rotation, with ``w >= 0`` (canonical sign)."""
    return np.asarray(rot.as_quat(canonical=True, scalar_first=True), dtype=float)


def rotation_from_euler_deg(roll_deg: float, pitch_deg: float, yaw_deg: float) -> Rotation:
    """Aerospace Z-Y-X rotation: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (child frame -> parent)."""
    return Rotation.from_euler("ZYX", [yaw_deg, pitch_deg, roll_deg], degrees=True)


def quat_from_euler_deg(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """``q_ned_frd`` (w, x, y, z) for aerospace roll, pitch, yaw in degrees (body FRD -> NED)."""
    return quat_from_rotation(rotation_from_euler_deg(roll_deg, pitch_deg, yaw_deg))


def euler_deg_from_quat(q: QuatLike) -> tuple[float, float, float]:
    """``(roll_deg, pitch_deg, yaw_deg)`` of a ``q_ned_frd`` quaternion; yaw in (-180, 180].

    Near pitch +-90 deg (gimbal lock) roll and yaw are not separable; scipy then sets roll to 0
    and puts the whole rotation about the vertical into yaw (and warns).
    """
    yaw, pitch, roll = rotation_from_quat(q).as_euler("ZYX", degrees=True)
    return float(roll), float(pitch), float(yaw)


@dataclass(frozen=True)
class GeoOrigin:
    """Origin of a local NED frame (usually the home position).

    ``alt_amsl_m`` is above mean sea level (MAVLink ``alt``); ``geoid_height_m`` is the geoid
    undulation N at the origin (ellipsoid height = AMSL + N), 0 by default (see module doc).
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    geoid_height_m: float = 0.0

    def __post_init__(self) -> None:
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"GeoOrigin.lat_deg = {self.lat_deg}: allowed range is [-90, 90]")
        if not -180.0 <= self.lon_deg <= 360.0:
            raise ValueError(f"GeoOrigin.lon_deg = {self.lon_deg}: allowed range is [-180, 360]")
        if not np.isfinite(self.alt_amsl_m):
            raise ValueError(f"GeoOrigin.alt_amsl_m = {self.alt_amsl_m}: must be finite")

    @property
    def alt_ellipsoid_m(self) -> float:
        return self.alt_amsl_m + self.geoid_height_m


def ned_to_geodetic(
    ned_m: np.ndarray | Sequence[float], origin: GeoOrigin
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local NED metres (shape (3,) or (N, 3)) -> ``(lat_deg, lon_deg, alt_amsl_m)`` arrays.

    Outputs have shape () for a single point and (N,) otherwise.
    """
    arr = np.asarray(ned_m, dtype=float)
    if arr.shape[-1:] != (3,) or arr.ndim > 2:
        raise ValueError(f"ned_m must have shape (3,) or (N, 3), got {arr.shape}")
    lat, lon, h = pymap3d.ned2geodetic(
        arr[..., 0], arr[..., 1], arr[..., 2], origin.lat_deg, origin.lon_deg, origin.alt_ellipsoid_m
    )
    return np.asarray(lat), np.asarray(lon), np.asarray(h) - origin.geoid_height_m


def geodetic_to_ned(
    lat_deg: Any, lon_deg: Any, alt_amsl_m: Any, origin: GeoOrigin
) -> np.ndarray:
    """Geodetic position(s) with AMSL height -> local NED metres, shape (3,) or (N, 3)."""
    n, e, d = pymap3d.geodetic2ned(
        np.asarray(lat_deg, dtype=float),
        np.asarray(lon_deg, dtype=float),
        np.asarray(alt_amsl_m, dtype=float) + origin.geoid_height_m,
        origin.lat_deg,
        origin.lon_deg,
        origin.alt_ellipsoid_m,
    )
    return np.stack([np.asarray(n), np.asarray(e), np.asarray(d)], axis=-1)
