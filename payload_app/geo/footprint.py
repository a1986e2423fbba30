"""The camera's footprint on the ground: the polygon of local NED north/east points it sees.

The tracker uses it to tell "not detected although in view" (a miss) from "out of view"
(coasting). Border rays that miss the ground (above the horizon or beyond the range limit) are
clipped to ``max_range_m`` horizontally along their azimuth, so an oblique footprint is finite.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from matplotlib.path import Path as PolygonPath

from payload_app.geo.camera import CameraModel
from payload_app.geo.frames import QuatLike


@dataclass(frozen=True, eq=False)
class GroundFootprint:
    """A ground polygon ``polygon_ne_m`` (K, 2): north, east metres in local NED, in order."""

    polygon_ne_m: np.ndarray
    _path: PolygonPath = field(init=False, repr=False)

    def __post_init__(self) -> None:
        poly = np.asarray(self.polygon_ne_m, dtype=float)
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.all(np.isfinite(poly)):
            raise ValueError(f"polygon_ne_m must be (K >= 3, 2) finite metres, got shape {poly.shape}")
        object.__setattr__(self, "polygon_ne_m", poly)
        object.__setattr__(self, "_path", PolygonPath(poly, closed=False))

    def contains(self, points_ne_m: np.ndarray) -> np.ndarray:
        """(N,) bool for (N, 2) north/east points (the boundary counts as inside, to ~1 mm)."""
        pts = np.asarray(points_ne_m, dtype=float).reshape(-1, 2)
        inside = self._path.contains_points(pts, radius=1e-3) | self._path.contains_points(pts, radius=-1e-3)
        return np.asarray(inside)

    @property
    def area_m2(self) -> float:
        x, y = self.polygon_ne_m[:, 0], self.polygon_ne_m[:, 1]
        return float(0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))


def border_pixels(width_px: int, height_px: int, per_edge: int = 8, margin_px: float = 0.0) -> np.ndarray:
    """(4 * per_edge, 2) pixels walking the image border clockwise, ``margin_px`` inside the edge."""
    if per_edge < 1:
        raise ValueError(f"per_edge = {per_edge}: must be >= 1")
    lo_u, hi_u = -0.5 + margin_px, width_px - 0.5 - margin_px
    lo_v, hi_v = -0.5 + margin_px, height_px - 0.5 - margin_px
    if lo_u >= hi_u or lo_v >= hi_v:
        raise ValueError(f"margin_px = {margin_px} leaves no image of {width_px}x{height_px} px")
    f = np.linspace(0.0, 1.0, per_edge, endpoint=False)
    top = np.column_stack([lo_u + f * (hi_u - lo_u), np.full(per_edge, lo_v)])
    right = np.column_stack([np.full(per_edge, hi_u), lo_v + f * (hi_v - lo_v)])
    bottom = np.column_stack([hi_u - f * (hi_u - lo_u), np.full(per_edge, hi_v)])
    left = np.column_stack([np.full(per_edge, lo_u), hi_v - f * (hi_v - lo_v)])
    return np.vstack([top, right, bottom, left])


def camera_footprint(
    camera: CameraModel,
    cam_pos_ned_m: np.ndarray,
    q_ned_frd: QuatLike,
    ground_down_m: float,
    gimbal_q_ned_cam: QuatLike | None = None,
    max_range_m: float = 1500.0,
    per_edge: int = 8,
    margin_px: float = 0.0,
) -> GroundFootprint | None:
    """Footprint on the plane ``down = ground_down_m``; None when the camera sees no ground at all."""
    k = camera.intrinsics
    uv = border_pixels(k.width_px, k.height_px, per_edge, margin_px)
    hits = camera.ground_intersection(uv, cam_pos_ned_m, q_ned_frd, ground_down_m, gimbal_q_ned_cam,
                                      max_range_m=max_range_m)
    if not hits.valid.any():
        return None
    pts = hits.points_ned_m[:, :2].copy()
    miss = ~hits.valid
    if miss.any():
        horiz = hits.rays_ned[miss, :2]
        norm = np.linalg.norm(horiz, axis=1, keepdims=True)
        horiz = np.where(norm > 1e-9, horiz / np.maximum(norm, 1e-12), 0.0)
        cam = np.asarray(cam_pos_ned_m, dtype=float)
        pts[miss] = cam[None, :2] + horiz * max_range_m
    return GroundFootprint(pts)
