"""Assembly: warp each modality into the common plane and stack the 5-channel FrameSet.

Per camera a :class:`PlaneWarper` maps native pixels to the common plane (301 x 391 by
default). Without lens distortion it is one ``cv2.warpPerspective`` by the calibration
homography; with distortion, undistortion and the homography are composed into one
``cv2.remap`` lookup table built once (same result as ``cv2.undistort`` then
``cv2.warpPerspective``, with one interpolation instead of two).

Channel layout (uint8): RGB 0-2, thermal 3 (16-bit counts go through the AGC first), event 4.
A modality without a frame (camera down, timed out, wrong size) is left zero and its bit is
cleared from ``FrameSet.modalities``: the frame set is passed on degraded, never held back. A
washed-out thermal image (:attr:`~payload_app.sensors.agc.ThermalAgc.washed_out`) keeps its pixels
(the flight record has them) but loses its bit, so the detector masks it as a lost camera.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import cv2
import numpy as np

from payload_app.sensors.agc import ThermalAgc
from payload_app.sensors.calibration import CameraCalibration, RigCalibration
from payload_app.sensors.camera import RawFrame
from payload_app.sensors.events import NEUTRAL
from payload_app.types import FRAME_CHANNELS, FrameSet, Modality, VehicleState

log = logging.getLogger(__name__)

CHANNELS: dict[Modality, slice] = {
    Modality.RGB: slice(0, 3),
    Modality.THERMAL: slice(3, 4),
    Modality.EVENT: slice(4, 5),
}


def _composed_maps(cal: CameraCalibration, plane_wh: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """For every plane pixel, the distorted native pixel it samples: (H, W) float32 x and y maps."""
    width, height = plane_wh
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    plane = np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    und = np.linalg.inv(cal.homography_matrix) @ plane  # undistorted native pixels (homogeneous)
    k = cal.k_matrix
    assert k is not None
    rays = np.linalg.inv(k) @ und  # normalised camera coordinates (z = 1 after division)
    rays = (rays[:2] / rays[2]).T.reshape(-1, 1, 2)
    obj = np.concatenate([rays, np.ones((rays.shape[0], 1, 1))], axis=2)
    pix, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), k, cal.dist_vector)
    pix = pix.reshape(height, width, 2).astype(np.float32)
    return np.ascontiguousarray(pix[..., 0]), np.ascontiguousarray(pix[..., 1])


class PlaneWarper:
    """Warps one camera's native images into the common plane (see module doc)."""

    def __init__(self, cal: CameraCalibration, plane_wh: tuple[int, int], border_value: int = 0) -> None:
        self.cal = cal
        self.plane_wh = plane_wh
        self.border_value = border_value
        self._maps = _composed_maps(cal, plane_wh) if cal.has_distortion else None
        h = cal.homography_matrix
        self._identity = self._maps is None and np.allclose(h, np.eye(3)) and cal.size_wh == plane_wh

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(h, w[, c]) native image -> (H, W[, c]) plane image, same dtype; ``ValueError`` on a size mismatch."""
        h, w = image.shape[:2]
        if (w, h) != self.cal.size_wh:
            raise ValueError(
                f"{self.cal.modality} image is {w}x{h} but its calibration is for "
                f"{self.cal.width_px}x{self.cal.height_px}"
            )
        if self._identity:
            return image
        border = (self.border_value,) * 4
        if self._maps is not None:
            return cv2.remap(image, *self._maps, cv2.INTER_LINEAR, borderValue=border)
        return cv2.warpPerspective(
            image, self.cal.homography_matrix, self.plane_wh, flags=cv2.INTER_LINEAR, borderValue=border
        )


class Assembler:
    """Builds uint8 (H, W, 5) FrameSets from up to three RawFrames.

    ``last_error`` holds, per modality, why its most recent frame could not be used (None
    when it was fine); the frame source copies it into camera health.
    """

    def __init__(self, rig: RigCalibration, agc: ThermalAgc | None = None) -> None:
        self.plane_wh = rig.plane_size_wh
        self._agc = agc or ThermalAgc()
        self._warpers: dict[Modality, PlaneWarper] = {}
        for modality in CHANNELS:
            cal = rig.for_modality(modality)
            if cal is not None:
                border = NEUTRAL if modality == Modality.EVENT else 0
                self._warpers[modality] = PlaneWarper(cal, self.plane_wh, border)
        self.last_error: dict[Modality, str | None] = dict.fromkeys(CHANNELS)

    def _channel(self, frame: RawFrame) -> np.ndarray:
        warper = self._warpers.get(frame.modality)
        if warper is None:
            raise ValueError(f"no calibration for modality {frame.modality.names()[0]}")
        image = frame.image
        if frame.modality == Modality.THERMAL:
            image = self._agc(image)
        out = warper(image)
        return out.reshape(out.shape[0], out.shape[1], -1)

    def assemble(
        self,
        frames: Mapping[Modality, RawFrame],
        *,
        seq: int,
        t_mono_ns: int,
        t_boot_ms: float | None = None,
        t_unix_s: float | None = None,
        state: VehicleState | None = None,
    ) -> FrameSet:
        width, height = self.plane_wh
        image = np.zeros((height, width, FRAME_CHANNELS), np.uint8)
        present = Modality.NONE
        for modality, channels in CHANNELS.items():
            frame = frames.get(modality)
            if frame is None:
                continue
            try:
                image[:, :, channels] = self._channel(frame)
                if modality == Modality.THERMAL and self._agc.washed_out:
                    raise ValueError(f"image washed out: scene span under {self._agc.washout_span_counts:.0f} counts "
                                     "(sensors.agc.washout_span_counts)")
            except ValueError as exc:
                if self.last_error[modality] != str(exc):
                    log.warning("frame set %d: %s dropped: %s", seq, modality.names()[0], exc)
                self.last_error[modality] = str(exc)
                continue
            self.last_error[modality] = None
            present |= modality
        return FrameSet(seq, t_mono_ns, image, present, t_boot_ms, t_unix_s, state)
