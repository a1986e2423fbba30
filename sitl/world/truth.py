"""Ground truth of a rendered frame: per-vehicle visible boxes, occlusion and truncation.

Boxes use the pixel-edge convention of torchvision and the dataset reader
(:mod:`payload_app.detect.data`): pixel ``(u, v)`` (integer at its centre) covers
``[u, u + 1) x [v, v + 1)``, so a box spanning the whole image is ``(0, 0, W, H)``.

* ``box_xyxy_px``: tight box of the pixels where the vehicle is actually visible (so truncated at
  the image border and shrunk by occluders);
* ``amodal_box_xyxy_px``: box of the whole projected vehicle (may extend outside the image);
* ``occlusion``: fraction of its in-image silhouette hidden by nearer objects;
* ``truncation``: fraction of its silhouette outside the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sitl.world.world import VehicleTruth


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
