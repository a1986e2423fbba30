"""RGB and thermal cameras through OpenCV ``VideoCapture`` (V4L2 on the Jetson, files in tests).

Time stamps: for a V4L2 device the kernel's buffer time stamp (``CAP_PROP_POS_MSEC``,
``CLOCK_MONOTONIC`` like ``time.monotonic_ns``) is used when it is plausible (in the past by less
than a second); otherwise the time of arrival in Python. The calibration latency is subtracted.

``device`` forms: ``/dev/videoN`` or ``"N"`` (V4L2 backend), a video file, an image-sequence
pattern such as ``frames/%05d.png`` (16-bit PNGs give Y16 counts), or ``gst:PIPELINE`` for a
GStreamer pipeline ending in ``appsink`` (Jetson CSI cameras through ``nvarguscamerasrc``;
needs an OpenCV built with GStreamer, which the PyPI wheels are not). The camera free-runs; each
``read`` returns the next frame from the driver (``buffer_frames = 1`` keeps it fresh).

Thermal (FLIR Boson/Duo, UVC): with ``y16 = true`` the driver is asked for ``Y16`` and RGB
conversion is switched off (``CAP_PROP_CONVERT_RGB = 0``), so frames arrive as 16-bit counts;
depending on the OpenCV build they come as (H, W) uint16, (H, W, 2) uint8 or a flat (1, 2HW)
uint8 buffer, all of which :func:`thermal_counts` turns into (H, W) uint16.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from payload_app.sensors.camera import CameraError, RawFrame
from payload_app.sensors.settings import OpenCVCameraSettings
from payload_app.types import Modality


def thermal_counts(frame: np.ndarray, size_wh: tuple[int, int] | None) -> np.ndarray:
    """Y16 frame as delivered by OpenCV -> (H, W) uint16 counts (little-endian pairs).

    ``size_wh`` is needed only for a flat byte buffer. Raises ``ValueError`` on other layouts.
    """
    if frame.dtype == np.uint16 and frame.ndim == 2:
        return frame
    if frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 2:
        return np.ascontiguousarray(frame).view("<u2")[..., 0]
    if frame.dtype == np.uint8 and frame.ndim == 2 and frame.shape[0] == 1 and size_wh is not None:
        width, height = size_wh
        if frame.size == 2 * width * height:
            return np.ascontiguousarray(frame).view("<u2").reshape(height, width)
    raise ValueError(
        f"Y16 frame of shape {frame.shape} dtype {frame.dtype} not understood; expected (H, W) uint16, "
        f"(H, W, 2) uint8 or a (1, 2*W*H) uint8 buffer with a configured width_px/height_px"
    )


def to_rgb(frame: np.ndarray) -> np.ndarray:
    """OpenCV BGR / BGRA / gray uint8 -> (H, W, 3) uint8 RGB."""
    if frame.ndim == 2:
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB)
    if frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)


def to_gray8(frame: np.ndarray) -> np.ndarray:
    """An 8-bit thermal frame delivered as gray or replicated BGR -> (H, W) uint8."""
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if frame.dtype == np.uint16:
        return frame
    return frame.astype(np.uint8, copy=False)


def exposure_time_ns(rx_mono_ns: int, driver_ms: float | None, latency_ns: int) -> int:
    """Exposure time of a frame: the driver's monotonic stamp (ms) if plausible, else arrival; minus latency.

    Plausible: after 0 and not later than the arrival, at most 1 s before it (a V4L2 buffer
    stamp in ``CLOCK_MONOTONIC``; files report a position in the video instead, rejected here).
    """
    t_ns = rx_mono_ns
    if driver_ms is not None and driver_ms > 0:
        driver_ns = round(driver_ms * 1e6)
        if 0 <= rx_mono_ns - driver_ns < 1_000_000_000:
            t_ns = driver_ns
    return t_ns - latency_ns


def _is_v4l2(device: str) -> bool:
    return device.isdigit() or device.startswith("/dev/")


def _open_capture(device: str) -> cv2.VideoCapture:
    if device.startswith("gst:"):
        return cv2.VideoCapture(device[4:], cv2.CAP_GSTREAMER)
    if device.isdigit():
        return cv2.VideoCapture(int(device), cv2.CAP_V4L2)
    if device.startswith("/dev/"):
        return cv2.VideoCapture(device, cv2.CAP_V4L2)
    if "%" in device:
        return cv2.VideoCapture(device, cv2.CAP_IMAGES)
    if not Path(device).exists():
        raise CameraError(f"camera device or file {device!r} does not exist")
    return cv2.VideoCapture(device)


class OpenCVCamera:
    """A V4L2 / file camera of modality RGB or THERMAL implementing the Camera protocol."""

    def __init__(
        self,
        settings: OpenCVCameraSettings,
        modality: Modality,
        *,
        latency_ns: int = 0,
        name: str | None = None,
    ) -> None:
        if modality not in (Modality.RGB, Modality.THERMAL):
            raise ValueError(f"OpenCVCamera modality must be RGB or THERMAL, got {modality!r}")
        self.name = name or modality.names()[0]
        if not settings.device:
            raise ValueError(f"{self.name}: OpenCV camera needs a device (empty)")
        self.modality: Modality = modality
        self._s = settings
        self._latency_ns = latency_ns
        self._cap: cv2.VideoCapture | None = None
        self._seq = 0

    def open(self) -> None:
        self.close()
        s = self._s
        cap = _open_capture(s.device)
        if not cap.isOpened():
            cap.release()
            raise CameraError(f"{self.name}: cannot open {s.device!r}")
        fourcc = "Y16 " if s.y16 and not s.fourcc else s.fourcc
        if fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*fourcc.ljust(4)))
        if s.y16:
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        if s.width_px:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, s.width_px)
        if s.height_px:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, s.height_px)
        if s.fps:
            cap.set(cv2.CAP_PROP_FPS, s.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, s.buffer_frames)
        self._cap = cap
        self._seq = 0

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap = None

    def _convert(self, frame: np.ndarray) -> np.ndarray:
        if self.modality == Modality.RGB:
            return to_rgb(frame)
        if self._s.y16:
            size = (self._s.width_px, self._s.height_px) if self._s.width_px and self._s.height_px else None
            return thermal_counts(frame, size)
        return to_gray8(frame)

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        if self._cap is None:
            raise CameraError(f"{self.name}: not open")
        ok, frame = self._cap.read()
        t_rx_ns = time.monotonic_ns()
        driver_ms = self._cap.get(cv2.CAP_PROP_POS_MSEC) if _is_v4l2(self._s.device) else None
        if not ok or frame is None:
            raise CameraError(f"{self.name}: no frame from {self._s.device!r} (unplugged or end of stream)")
        try:
            image = self._convert(frame)
        except ValueError as exc:
            raise CameraError(f"{self.name}: {exc}") from exc
        raw = RawFrame(self.modality, exposure_time_ns(t_rx_ns, driver_ms, self._latency_ns), image, self._seq)
        self._seq += 1
        return raw
