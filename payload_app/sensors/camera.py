"""The camera protocol: what every sensor driver, replay source and simulated camera provides.

A :class:`Camera` delivers one :class:`RawFrame` per trigger at the sensor's native resolution;
:mod:`payload_app.sensors.assemble` warps the three modalities into the common 301x391 plane.

Time base: ``t_trigger_mono_ns`` and ``RawFrame.t_mono_ns`` are local ``time.monotonic_ns()``.
``t_mono_ns`` is the exposure mid-time as best the driver knows it (the trigger time plus the
per-sensor latency compensation from calibration, or the driver's own timestamp).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from payload_app.types import Modality


class CameraError(RuntimeError):
    """A camera cannot deliver a frame now (not opened, unplugged, timed out, bad data).

    Raised by :meth:`Camera.open` and :meth:`Camera.read`; the frame source catches it, marks the
    camera unhealthy, retries with backoff and keeps producing degraded frame sets.
    """


class FrameUnavailable(CameraError):
    """No frame for this one trigger, but the camera itself is fine (no reconnect needed).

    E.g. a replayed frame set that lacked this modality. The frame source answers the trigger
    without a frame and keeps the camera connected.
    """


@dataclass(frozen=True, eq=False)
class RawFrame:
    """One exposure of one sensor at its native resolution.

    ``image`` by modality:

    * ``Modality.RGB``: (H, W, 3) uint8, channel order R, G, B (not OpenCV's BGR).
    * ``Modality.THERMAL``: (H, W) uint8 (already AGC'd) or uint16 (raw Y16 counts).
    * ``Modality.EVENT``: (H, W) uint8 polarity frame, 128 neutral, ON brighter, OFF darker
      (see :mod:`payload_app.sensors.events`).

    ``t_mono_ns`` is the exposure mid-time in local ``time.monotonic_ns()``; ``seq`` counts the
    frames this camera delivered since it was opened (starting at 0).
    """

    modality: Modality
    t_mono_ns: int
    image: np.ndarray
    seq: int

    def __post_init__(self) -> None:
        check_raw_image(self.modality, self.image)


def check_raw_image(modality: Modality, image: np.ndarray) -> None:
    """Raise ``ValueError`` naming the problem when ``image`` does not fit ``modality``."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{modality.name} image must be a numpy array, got {type(image).__name__}")
    shape, dtype = image.shape, image.dtype
    if modality == Modality.RGB:
        ok = image.ndim == 3 and shape[2] == 3 and dtype == np.uint8
        allowed = "(H, W, 3) uint8"
    elif modality == Modality.THERMAL:
        ok = image.ndim == 2 and dtype in (np.uint8, np.uint16)
        allowed = "(H, W) uint8 or uint16"
    elif modality == Modality.EVENT:
        ok = image.ndim == 2 and dtype == np.uint8
        allowed = "(H, W) uint8"
    else:
        raise ValueError(f"RawFrame modality must be one of RGB, THERMAL, EVENT, got {modality!r}")
    if not ok or min(shape[:2], default=0) <= 0:
        raise ValueError(f"{modality.name} image has shape {shape} dtype {dtype}; allowed: {allowed}")


@runtime_checkable
class Camera(Protocol):
    """A triggered sensor of one modality.

    Lifecycle: ``open()`` once (raises :class:`CameraError` when the device is absent), then
    ``read(t)`` once per trigger, then ``close()`` (idempotent, never raises). ``read`` blocks at
    most about one frame period; it returns the exposure belonging to trigger time ``t`` (for a
    free-running camera: the newest frame; for an event camera: the events binned over the window
    centred at ``t``, or at ``t`` plus the offset a :class:`WindowedCamera` was aligned to) and
    raises :class:`CameraError` when none is available. A camera may be re-opened after
    ``close()`` (the frame source does so to recover from a disconnect).
    """

    modality: Modality

    def open(self) -> None: ...

    def read(self, t_trigger_mono_ns: int) -> RawFrame: ...

    def close(self) -> None: ...


@runtime_checkable
class WindowedCamera(Protocol):
    """A camera that integrates over a time window it places itself (an event camera).

    A frame camera's exposure lags its trigger (driver and sensor latency; a free-running or
    render-ahead camera exposes when it does), so a window centred on the trigger would not cover
    the instant the frame set's RGB and thermal images show. The frame source tells such a camera
    by how much the frame cameras' exposures lag their triggers (recent median), and it centres
    its window there: ``t_trigger + offset_ns``. Where the frame cameras have already stamped this
    trigger's exposure when the window is cut (``centre_window``, called as their frames arrive),
    the window is centred on that instant instead: the lag of a camera that exposes when it can
    varies from one trigger to the next."""

    def align_window(self, offset_ns: int) -> None: ...

    def centre_window(self, t_trigger_mono_ns: int, t_centre_mono_ns: int) -> None: ...
