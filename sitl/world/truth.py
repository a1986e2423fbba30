"""Ground truth of a rendered frame: per-vehicle visible boxes, occlusion and truncation.

Boxes use the pixel-edge convention of torchvision and the dataset reader
(:mod:`payload_app.detect.data`): pixel ``(u, v)`` (integer at its centre) covers
``[u, u + 1) x [v, v + 1)``, so a box spanning the whole image is ``(0, 0, W, H)``.

* ``box_xyxy_px``: tight box of the pixels where the vehicle is actually visible (so truncated at
  the image border and shrunk by occluders);
* ``amodal_box_xyxy_px``: box of the whole projected vehicle (may extend outside the image);
* ``occlusion``: fraction of its in-image silhouette hidden by nearer objects;
* ``truncation``: fraction of its silhouette outside the image.

:func:`footprint_ne_m` and :func:`vehicles_near_footprint` give the complete truth of a frame: every
vehicle within the camera's ground footprint plus a margin, seen or not.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from payload_app.geo.camera import CameraModel
from sitl.world.world import VehicleTruth, World

FOOTPRINT_BORDER_RAYS = 16
"""Rays per image edge that outline the ground footprint."""


@dataclass(frozen=True)
class TruthBox:
    """One vehicle in one frame (see module doc for the box conventions)."""

    vehicle_id: int
    kind: str
    box_xyxy_px: tuple[float, float, float, float]
    amodal_box_xyxy_px: tuple[float, float, float, float]
    visible_px: int
    occlusion: float
    truncation: float
    labelled: bool
    """True when the vehicle is visible enough to be a label (``min_visible_px``, ``max_occlusion``)."""
    truth: VehicleTruth


def truth_boxes(ids: np.ndarray, silhouettes: dict[int, np.ndarray], truths: dict[int, VehicleTruth],
                min_visible_px: int, max_occlusion: float) -> list[TruthBox]:
    """Boxes of every vehicle drawn in ``ids`` ((H, W) int32: vehicle id + 1, 0 elsewhere).

    ``silhouettes`` maps vehicle id -> (M, 2) projected vertices of its solids (pixel centres).
    """
    h, w = ids.shape
    out = []
    for vid, uv in silhouettes.items():
        hull = cv2.convexHull(uv.astype(np.float32))
        area = float(cv2.contourArea(hull))
        x0, y0 = uv.min(axis=0)
        x1, y1 = uv.max(axis=0)
        c0, r0 = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
        c1, r1 = min(int(np.ceil(x1)) + 1, w), min(int(np.ceil(y1)) + 1, h)
        if c1 <= c0 or r1 <= r0:
            continue
        mask = np.zeros((r1 - r0, c1 - c0), np.uint8)
        shifted = np.round((hull.reshape(-1, 2) - [c0, r0]) * 8).astype(np.int32)
        cv2.fillConvexPoly(mask, shifted, 1, cv2.LINE_8, 3)
        in_image = int(mask.sum())
        roi = ids[r0:r1, c0:c1] == vid + 1
        visible = int(roi.sum())
        if visible == 0:
            continue
        rows, cols = np.nonzero(roi)
        box = (float(c0 + cols.min()), float(r0 + rows.min()), float(c0 + cols.max() + 1), float(r0 + rows.max() + 1))
        amodal = (float(x0 + 0.5), float(y0 + 0.5), float(x1 + 0.5), float(y1 + 0.5))
        occlusion = float(np.clip(1.0 - visible / max(in_image, 1), 0.0, 1.0))
        truncation = float(np.clip(1.0 - in_image / max(area, 1.0), 0.0, 1.0))
        labelled = visible >= min_visible_px and occlusion <= max_occlusion
        truth = truths[vid]
        out.append(TruthBox(vid, truth.kind, box, amodal, visible, occlusion, truncation, labelled, truth))
    out.sort(key=lambda b: b.vehicle_id)
    return out


def footprint_ne_m(world: World, camera: CameraModel, pos_ned_m: tuple[float, float, float],
                   q_ned_frd: tuple[float, float, float, float],
                   gimbal_q_ned_cam: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """(K, 2) north/east polygon (metres) of the ground the camera sees, from rays along the image
    border hitting the world's terrain; rays above the horizon are left out (empty when none hits)."""
    k = camera.intrinsics
    n = FOOTPRINT_BORDER_RAYS
    u = np.linspace(0.0, k.width_px - 1.0, n)
    v = np.linspace(0.0, k.height_px - 1.0, n)
    border = np.concatenate([np.stack([u, np.zeros(n)], 1), np.stack([np.full(n, k.width_px - 1.0), v], 1),
                             np.stack([u[::-1], np.full(n, k.height_px - 1.0)], 1),
                             np.stack([np.zeros(n), v[::-1]], 1)])
    rays = camera.pixel_rays_ned(border, q_ned_frd, gimbal_q_ned_cam)
    pts = world.terrain.intersect(np.asarray(pos_ned_m, dtype=np.float64), rays)
    return np.asarray(pts[np.isfinite(pts[:, 0]), :2])


def vehicles_near_footprint(world: World, t_s: float, polygon_ne_m: np.ndarray, margin_m: float
                            ) -> list[VehicleTruth]:
    """True state of every vehicle whose centre is inside ``polygon_ne_m`` (K, 2) or within
    ``margin_m`` of it at sim time ``t_s``."""
    if len(polygon_ne_m) < 3:
        return []
    lo, hi = polygon_ne_m.min(axis=0) - margin_m, polygon_ne_m.max(axis=0) + margin_m
    ids = {p.vehicle_id for p in world.vehicles_in(t_s, lo, hi)}
    if not ids:
        return []
    hull = cv2.convexHull(polygon_ne_m.astype(np.float32))
    return [tr for tr in world.truth_at(t_s, ids)
            if cv2.pointPolygonTest(hull, (tr.pos_ned_m[0], tr.pos_ned_m[1]), True) >= -margin_m]
