"""Pinhole camera with OpenCV distortion, mounted on the vehicle or on a gimbal.

Frames, in the order a pixel travels through them:

1. pixel ``(u, v)`` in the common image plane (right, down; integer values at pixel centres);
2. the OpenCV optical frame (x right, y down, z forward), reached by undistortion;
3. the camera's FRD frame (forward = boresight, right, down), a fixed axis swap
   (:data:`~payload_app.geo.frames.R_FRD_FROM_OPTICAL`) followed by the small boresight
   correction of the :class:`CameraMount`;
4. body FRD, through the mount attitude (roll, pitch, yaw of the camera FRD frame relative to
   body FRD; MAVLink gimbal convention: pitch -90 deg looks straight down);
5. local NED, through the vehicle attitude ``q_ned_frd``.

When a gimbal reports its attitude in NED (``gimbal_q_ned_cam``, camera FRD -> NED, e.g. from
GIMBAL_DEVICE_ATTITUDE_STATUS converted to NED), it replaces steps 4-5; the boresight correction
is still applied on top of it.

The synthetic world renders with this very model, so keep it exact and vectorised.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from payload_app.geo.frames import R_FRD_FROM_OPTICAL, QuatLike, rotation_from_euler_deg, rotation_from_quat
from payload_app.types import FRAME_HEIGHT_PX, FRAME_WIDTH_PX

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)
_MIN_DEPTH_M = 1e-6
_VALID_RADIUS_MARGIN = 1.5
"""Distortion polynomials fold back far outside the field of view; points beyond this multiple of
the image's largest normalised radius are not projected (uv = NaN)."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels of the common plane plus OpenCV distortion.

    ``dist`` is ``(k1, k2, p1, p2, k3)`` (OpenCV's 5-coefficient model, dimensionless).
    The principal point ``(cx_px, cy_px)`` uses the pixel-centre convention: the image centre of a
    W x H image is ``((W - 1) / 2, (H - 1) / 2)``.
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int = FRAME_WIDTH_PX
    height_px: int = FRAME_HEIGHT_PX
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"CameraIntrinsics.{name} = {value}: must be a positive number of pixels")
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if int(value) != value or value < 2:
                raise ValueError(f"CameraIntrinsics.{name} = {value}: must be an integer >= 2")
        for name in ("cx_px", "cy_px"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"CameraIntrinsics.{name} = {getattr(self, name)}: must be finite")
        if len(self.dist) != 5 or not all(np.isfinite(c) for c in self.dist):
            raise ValueError(f"CameraIntrinsics.dist = {self.dist}: must be 5 finite numbers (k1, k2, p1, p2, k3)")

    @classmethod
    def from_hfov(
        cls,
        hfov_deg: float,
        width_px: int = FRAME_WIDTH_PX,
        height_px: int = FRAME_HEIGHT_PX,
        dist: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0),
    ) -> CameraIntrinsics:
        """Square pixels, centred principal point, ``hfov_deg`` across the full image width."""
        if not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"hfov_deg = {hfov_deg}: allowed range is (0, 180) degrees")
        f_px = (width_px / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        d = tuple(float(c) for c in dist)
        if len(d) != 5:
            raise ValueError(f"dist = {tuple(dist)}: must be 5 numbers (k1, k2, p1, p2, k3)")
        return cls(
            fx_px=float(f_px),
            fy_px=float(f_px),
            cx_px=(width_px - 1) / 2.0,
            cy_px=(height_px - 1) / 2.0,
            width_px=int(width_px),
            height_px=int(height_px),
            dist=d,  # type: ignore[arg-type]
        )

    @property
    def matrix(self) -> np.ndarray:
        """3x3 camera matrix K."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def dist_array(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=float)

    @property
    def has_distortion(self) -> bool:
        return any(c != 0.0 for c in self.dist)

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view of the pinhole (ignoring distortion), edge to edge."""
        return float(2.0 * np.degrees(np.arctan2(self.width_px / 2.0, self.fx_px)))

    @property
    def vfov_deg(self) -> float:
        return float(2.0 * np.degrees(np.arctan2(self.height_px / 2.0, self.fy_px)))


@dataclass(frozen=True)
class CameraMount:
    """Attitude of the camera FRD frame relative to body FRD, in degrees (aerospace Z-Y-X).

    ``pitch_deg = -90`` looks straight down with the image top towards the vehicle's nose.
    ``boresight_*_deg`` are small calibrated misalignments applied after the mount (or after a
    gimbal's reported attitude). ``offset_frd_m`` is the camera's position in body FRD (lever arm).
    """

    roll_deg: float = 0.0
    pitch_deg: float = -90.0
    yaw_deg: float = 0.0
    boresight_roll_deg: float = 0.0
    boresight_pitch_deg: float = 0.0
    boresight_yaw_deg: float = 0.0
    offset_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("roll_deg", "pitch_deg", "yaw_deg", "boresight_roll_deg", "boresight_pitch_deg",
                     "boresight_yaw_deg"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"CameraMount.{name} = {getattr(self, name)}: must be finite")
        if len(self.offset_frd_m) != 3 or not all(np.isfinite(c) for c in self.offset_frd_m):
            raise ValueError(f"CameraMount.offset_frd_m = {self.offset_frd_m}: must be 3 finite metres")

    @property
    def r_frd_cam(self) -> np.ndarray:
        """3x3: camera FRD (after boresight correction) -> body FRD."""
        return rotation_from_euler_deg(self.roll_deg, self.pitch_deg, self.yaw_deg).as_matrix() @ self.r_boresight

    @property
    def r_boresight(self) -> np.ndarray:
        """3x3: corrected camera FRD -> nominal camera FRD."""
        return rotation_from_euler_deg(
            self.boresight_roll_deg, self.boresight_pitch_deg, self.boresight_yaw_deg
        ).as_matrix()


def _radial_fold_radius(dist: Sequence[float], r_max: float) -> float:
    """Smallest normalised radius <= r_max where the radial distortion r (1 + k1 r^2 + k2 r^4 + k3 r^6)
    stops increasing (beyond it the polynomial folds back into the image); ``r_max`` if it never does."""
    k1, k2, _, _, k3 = dist
    r = np.linspace(0.0, r_max, 2001)
    slope = 1.0 + 3.0 * k1 * r**2 + 5.0 * k2 * r**4 + 7.0 * k3 * r**6
    bad = np.flatnonzero(slope <= 0.0)
    return float(r[bad[0]]) if bad.size else float(r_max)


def _points(arr: np.ndarray | Sequence[Sequence[float]], cols: int, name: str) -> np.ndarray:
    out = np.asarray(arr, dtype=float)
    if out.ndim == 1 and out.shape == (cols,):
        out = out[None, :]
    if out.ndim != 2 or out.shape[1] != cols:
        raise ValueError(f"{name} must have shape (N, {cols}), got {np.shape(arr)}")
    return out


def _vector3(arr: np.ndarray | Sequence[float], name: str) -> np.ndarray:
    out = np.asarray(arr, dtype=float)
    if out.shape != (3,) or not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be 3 finite numbers, got {arr!r}")
    return out


@dataclass(frozen=True)
class GroundHits:
    """Ray/ground intersections of N pixels.

    ``points_ned_m`` (N, 3) local NED (NaN where invalid); ``valid`` (N,) bool: the ray points
    below the horizon, meets the ground in front of the camera and within the range limit;
    ``slant_range_m`` (N,) camera-to-point distance (NaN where invalid); ``rays_ned`` (N, 3) unit rays.
    """

    points_ned_m: np.ndarray
    valid: np.ndarray
    slant_range_m: np.ndarray
    rays_ned: np.ndarray


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics plus mount: projection of NED points and back-projection of pixels.

    All methods are vectorised over N points; attitudes are scalar-first quaternions.
    """

    intrinsics: CameraIntrinsics
    mount: CameraMount = field(default_factory=CameraMount)
    _max_valid_radius: float = field(init=False, repr=False, compare=False, default=np.inf)
    _grid_rays_optical: np.ndarray | None = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self) -> None:
        # Cached, read-only helpers (the dataclass stays frozen for users).
        k = self.intrinsics
        corners = np.array([[0.0, 0.0], [k.width_px - 1.0, 0.0], [0.0, k.height_px - 1.0],
                            [k.width_px - 1.0, k.height_px - 1.0]])
        radius = float(np.max(np.linalg.norm(self._undistort(corners), axis=1)))
        limit = min(_VALID_RADIUS_MARGIN * radius, _radial_fold_radius(k.dist, 2.0 * _VALID_RADIUS_MARGIN * radius))
        object.__setattr__(self, "_max_valid_radius", limit)

    # ---- rotations -------------------------------------------------------------------------
    def r_ned_optical(self, q_ned_frd: QuatLike, gimbal_q_ned_cam: QuatLike | None = None) -> np.ndarray:
        """3x3 matrix taking optical-frame vectors into NED (``v_ned = R @ v_optical``)."""
        if gimbal_q_ned_cam is not None:
            r_ned_cam = rotation_from_quat(gimbal_q_ned_cam, "gimbal_q_ned_cam").as_matrix() @ self.mount.r_boresight
        else:
            r_ned_cam = rotation_from_quat(q_ned_frd, "q_ned_frd").as_matrix() @ self.mount.r_frd_cam
        return r_ned_cam @ R_FRD_FROM_OPTICAL

    def camera_position_ned(self, vehicle_pos_ned_m: np.ndarray | Sequence[float], q_ned_frd: QuatLike) -> np.ndarray:
        """Camera position (3,) in NED from the vehicle position and attitude (adds the lever arm)."""
        pos = _vector3(vehicle_pos_ned_m, "vehicle_pos_ned_m")
        offset = np.asarray(self.mount.offset_frd_m, dtype=float)
        if not offset.any():
            return pos
        return pos + rotation_from_quat(q_ned_frd, "q_ned_frd").as_matrix() @ offset

    # ---- optical <-> pixel -----------------------------------------------------------------
    def _undistort(self, uv_px: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 2) normalised undistorted coordinates (x/z, y/z)."""
        k = self.intrinsics
        if not k.has_distortion:
            return np.column_stack([(uv_px[:, 0] - k.cx_px) / k.fx_px, (uv_px[:, 1] - k.cy_px) / k.fy_px])
        out = cv2.undistortPoints(
            uv_px.reshape(-1, 1, 2), k.matrix, k.dist_array, None, None, None, _UNDISTORT_CRITERIA
        )
        return np.asarray(out, dtype=float).reshape(-1, 2)

    def optical_rays(self, uv_px: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) unit rays in the optical frame (z forward)."""
        uv = _points(uv_px, 2, "uv_px")
        xy = self._undistort(uv)
        rays = np.column_stack([xy, np.ones(len(xy))])
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def project_optical(self, points_optical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) optical-frame points -> ``(uv_px (N, 2), in_front (N,))``.

        ``uv_px`` is NaN where the point is not in front of the camera or lies so far outside the
        field of view that the distortion polynomial is not valid there.
        """
        pts = _points(points_optical, 3, "points_optical")
        in_front = pts[:, 2] > _MIN_DEPTH_M
        uv = np.full((len(pts), 2), np.nan)
        if in_front.any():
            p = pts[in_front]
            xy = p[:, :2] / p[:, 2:3]
            ok = np.linalg.norm(xy, axis=1) <= self._max_valid_radius
            idx = np.flatnonzero(in_front)[ok]
            if idx.size:
                k = self.intrinsics
                if k.has_distortion:
                    proj, _ = cv2.projectPoints(pts[idx], np.zeros(3), np.zeros(3), k.matrix, k.dist_array)
                    uv[idx] = np.asarray(proj, dtype=float).reshape(-1, 2)
                else:
                    xy_ok = xy[ok]
                    uv[idx, 0] = k.fx_px * xy_ok[:, 0] + k.cx_px
                    uv[idx, 1] = k.fy_px * xy_ok[:, 1] + k.cy_px
        return uv, in_front

    # ---- NED <-> pixel ---------------------------------------------------------------------
    def project_ned(
        self,
        points_ned_m: np.ndarray | Sequence[Sequence[float]],
        cam_pos_ned_m: np.ndarray | Sequence[float],
        q_ned_frd: QuatLike,
        gimbal_q_ned_cam: QuatLike | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) NED points (metres) seen from the camera at ``cam_pos_ned_m`` (3,).

        Returns ``(uv_px (N, 2), in_front (N,) bool)``; uv includes lens distortion and is NaN for
        points behind the camera (see :meth:`project_optical`). Points in front may still fall
        outside the image: compare with ``width_px``/``height_px`` (or use :meth:`in_image`).
        """
        pts = _points(points_ned_m, 3, "points_ned_m")
        cam = _vector3(cam_pos_ned_m, "cam_pos_ned_m")
        r = self.r_ned_optical(q_ned_frd, gimbal_q_ned_cam)
        return self.project_optical((pts - cam) @ r)

    def in_image(self, uv_px: np.ndarray) -> np.ndarray:
        """(N,) bool: pixel lies inside the image (pixel edges at -0.5 and W - 0.5)."""
        uv = _points(uv_px, 2, "uv_px")
        k = self.intrinsics
        with np.errstate(invalid="ignore"):
            inside_u = (uv[:, 0] >= -0.5) & (uv[:, 0] <= k.width_px - 0.5)
            inside_v = (uv[:, 1] >= -0.5) & (uv[:, 1] <= k.height_px - 0.5)
        return np.asarray(inside_u & inside_v)

    def pixel_rays_ned(
        self,
        uv_px: np.ndarray | Sequence[Sequence[float]],
        q_ned_frd: QuatLike,
        gimbal_q_ned_cam: QuatLike | None = None,
    ) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) unit rays in NED (lens distortion removed)."""
        return self.optical_rays(uv_px) @ self.r_ned_optical(q_ned_frd, gimbal_q_ned_cam).T

    def grid_rays_ned(self, q_ned_frd: QuatLike, gimbal_q_ned_cam: QuatLike | None = None) -> np.ndarray:
        """Unit NED rays of every pixel centre, shape (height_px, width_px, 3).

        The undistorted optical rays of the grid are computed once and cached; each call is then a
        single 3x3 matrix product (about a millisecond for 301 x 391).
        """
        grid = self._grid_rays_optical
        if grid is None:
            k = self.intrinsics
            u, v = np.meshgrid(np.arange(k.width_px, dtype=float), np.arange(k.height_px, dtype=float))
            grid = self.optical_rays(np.column_stack([u.ravel(), v.ravel()])).astype(np.float32)
            grid = grid.reshape(k.height_px, k.width_px, 3)
            grid.setflags(write=False)
            object.__setattr__(self, "_grid_rays_optical", grid)
        r = self.r_ned_optical(q_ned_frd, gimbal_q_ned_cam).astype(np.float32)
        return grid @ r.T

    def ground_intersection(
        self,
        uv_px: np.ndarray | Sequence[Sequence[float]],
        cam_pos_ned_m: np.ndarray | Sequence[float],
        q_ned_frd: QuatLike,
        ground_down_m: float | np.ndarray,
        gimbal_q_ned_cam: QuatLike | None = None,
        max_range_m: float = np.inf,
    ) -> GroundHits:
        """Intersect pixel rays with the horizontal plane ``down = ground_down_m`` (NED metres).

        ``ground_down_m`` is a scalar or an (N,) array (one plane height per pixel, e.g. from a
        terrain grid iteration). Rays at or above the horizon, planes above the camera and hits
        beyond ``max_range_m`` (slant range) are invalid (NaN points).
        """
        cam = _vector3(cam_pos_ned_m, "cam_pos_ned_m")
        rays = self.pixel_rays_ned(uv_px, q_ned_frd, gimbal_q_ned_cam)
        ground = np.broadcast_to(np.asarray(ground_down_m, dtype=float), (len(rays),))
        height = ground - cam[2]  # metres of descent from camera to plane (> 0 when camera above)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(rays[:, 2] > 1e-9, height / rays[:, 2], np.nan)
        valid = np.isfinite(t) & (t > 0.0) & (t <= max_range_m)
        t = np.where(valid, t, np.nan)
        points = cam + rays * t[:, None]
        return GroundHits(points_ned_m=points, valid=valid, slant_range_m=t, rays_ned=rays)
