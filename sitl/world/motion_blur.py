"""Motion blur of a frame camera over its exposure: the whole frame along the camera's own image
motion, and each moving vehicle along its own.

A moving vehicle smears over its background by its image motion relative to the ground during
the exposure: a car at 14 m/s moves 0.42 m in a 30 ms night exposure, 2-4 px at 60-150 m in
the SITL camera, and its lamps draw streaks. The frame's own kernel (camera motion) cannot show
that, so each moving vehicle is blurred as a layer (:func:`blur_moving_layers`): its sharp
pixels and its coverage are smeared along its total image motion and laid over the background,
whose pixels the vehicle hid are filled from their surroundings (normalised convolution) and
blurred along the camera's motion like the rest of the frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MIN_BLUR_PX = 0.4
"""Image motion under this many pixels is not blurred (below the kernel's resolution)."""


def line_kernel(d_px: np.ndarray) -> np.ndarray | None:
    """Normalised (K, K) float32 kernel of a uniform motion by ``d_px`` (du, dv) pixels over the
    exposure, centred (the frame's mid-exposure image); None under :data:`MIN_BLUR_PX`."""
    length = float(np.hypot(*d_px))
    if length < MIN_BLUR_PX:
        return None
    half = int(np.ceil(length / 2)) + 1
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    c = np.array([half, half], float)
    a, b = np.round((c - d_px / 2) * 8).astype(int), np.round((c + d_px / 2) * 8).astype(int)
    cv2.line(k, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 1.0, 1, cv2.LINE_AA, 3)
    return k / max(float(k.sum()), 1e-9)


@dataclass(frozen=True)
class MovingLayer:
    """One moving object of a frame: the pixels where ``ids == label_value``, inside
    ``box_xyxy_px`` (its silhouette's bounds, integer pixels, end exclusive), moved by
    ``motion_px`` (du, dv) over the exposure (its total image motion, the camera's included)."""

    label_value: int
    box_xyxy_px: tuple[int, int, int, int]
    motion_px: np.ndarray


def blur_moving_layers(blurred: np.ndarray, sharp: np.ndarray, ids: np.ndarray, layers: list[MovingLayer],
                       frame_motion_px: np.ndarray) -> np.ndarray:
    """Lay each moving layer, blurred along its own motion, into ``blurred``.

    ``sharp`` (H, W, C) float32 is the frame before any blur, ``blurred`` the same frame blurred
    along the camera's image motion ``frame_motion_px`` (du, dv) over the exposure, ``ids``
    (H, W) int the layer labels of ``sharp``'s pixels. Returns ``blurred`` (changed in place)
    where only the pixels each layer covers or smears over differ. A layer whose motion differs
    from the frame's by under :data:`MIN_BLUR_PX` is already right and is left as it is.
    """
    h, w = ids.shape
    frame_kernel = line_kernel(frame_motion_px)
    for layer in layers:
        motion = np.asarray(layer.motion_px, float)
        if not np.isfinite(motion).all() or float(np.hypot(*(motion - frame_motion_px))) < MIN_BLUR_PX:
            continue
        kernel = line_kernel(motion)  # None: the layer stays sharp on a blurred background
        reach = max(k.shape[0] if k is not None else 1 for k in (kernel, frame_kernel))
        fill_sigma = 1.0 + float(np.hypot(*motion)) / 2
        margin = reach + int(np.ceil(3 * fill_sigma)) + 2
        x0, y0, x1, y1 = layer.box_xyxy_px
        x0, y0, x1, y1 = max(x0 - margin, 0), max(y0 - margin, 0), min(x1 + margin, w), min(y1 + margin, h)
        if x1 <= x0 or y1 <= y0:
            continue
        cover = (ids[y0:y1, x0:x1] == layer.label_value).astype(np.float32)
        if not cover.any():
            continue
        crop = sharp[y0:y1, x0:x1]
        ground = 1.0 - cover
        seen_ground = crop * ground[..., None]
        smeared = crop - seen_ground  # the layer's own pixels, 0 elsewhere
        # the background the layer hid: filled from the pixels around it (normalised convolution;
        # where none lie within reach, the mean of the ground in the crop)
        den = cv2.GaussianBlur(ground, (0, 0), fill_sigma)
        fill = cv2.GaussianBlur(seen_ground, (0, 0), fill_sigma) / np.maximum(den, np.float32(1e-3))[..., None]
        far = den <= 1e-3
        if far.any():
            fill[far] = seen_ground.sum(axis=(0, 1)) / max(float(ground.sum()), 1.0)
        background = seen_ground + fill * cover[..., None]
        if frame_kernel is not None:
            background = cv2.filter2D(background, -1, frame_kernel, borderType=cv2.BORDER_REFLECT)
        share = cover
        if kernel is not None:
            smeared = cv2.filter2D(smeared, -1, kernel, borderType=cv2.BORDER_REFLECT)
            share = cv2.filter2D(cover, -1, kernel, borderType=cv2.BORDER_REFLECT)
        out = background * (1.0 - share)[..., None] + smeared
        touched = (share > 1e-4) | (cover > 0)
        np.copyto(blurred[y0:y1, x0:x1], out, where=touched[..., None])
    return blurred
