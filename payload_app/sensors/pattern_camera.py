"""Generated-frames cameras: a deterministic moving scene at any native size (bench, tests, demos).

Not the SITL world (``sitl/world`` renders real geometry); this is the smallest honest source
of correctly typed frames: a bright square moving right at ``speed_px_s`` over a gradient.
RGB (H, W, 3) uint8; thermal (H, W) uint16 counts around 30 000 with a +1 500 hot square;
event (H, W) uint8 polarity frame with ON at the square's leading edge and OFF at its
trailing edge (what the motion would produce over one window).
"""

from __future__ import annotations

import numpy as np

from payload_app.sensors.camera import CameraError, RawFrame
from payload_app.sensors.events import NEUTRAL
from payload_app.types import Modality


class PatternCamera:
    """A Camera of any modality producing the moving-square scene at the trigger time."""

    def __init__(
        self, modality: Modality, size_wh: tuple[int, int], *, speed_px_s: float = 60.0, square_px: int = 24
    ) -> None:
        if modality not in (Modality.RGB, Modality.THERMAL, Modality.EVENT):
            raise ValueError(f"PatternCamera modality must be RGB, THERMAL or EVENT, got {modality!r}")
        width, height = size_wh
        if width < square_px or height < square_px:
            raise ValueError(f"pattern size {size_wh} is smaller than the square ({square_px} px)")
        self.modality: Modality = modality
        self.name = f"pattern-{modality.names()[0]}"
        self.size_wh = size_wh
        self._speed = speed_px_s
        self._square = square_px
        self._t0_ns: int | None = None
        self._seq = 0
        self._open = False
        self._background = self._render_background()

    def open(self) -> None:
        self._open, self._seq, self._t0_ns = True, 0, None

    def close(self) -> None:
        self._open = False

    def square_x0(self, t_mono_ns: int) -> int:
        """Left edge (px) of the square at a local time."""
        if self._t0_ns is None:
            self._t0_ns = t_mono_ns
        width = self.size_wh[0]
        travel = width - self._square
        return int(self._speed * (t_mono_ns - self._t0_ns) / 1e9) % max(travel, 1)

    def _render_background(self) -> np.ndarray:
        width, height = self.size_wh
        gradient = np.broadcast_to(np.linspace(0.0, 1.0, width, dtype=np.float32), (height, width))
        if self.modality == Modality.RGB:
            return np.repeat((gradient * 120).astype(np.uint8)[..., None], 3, axis=2)
        if self.modality == Modality.THERMAL:
            return (30_000 + gradient * 400).astype(np.uint16)
        return np.full((height, width), NEUTRAL, np.uint8)

    def render(self, t_mono_ns: int) -> np.ndarray:
        """The scene at local time ``t_mono_ns`` (a fresh array, native size)."""
        height = self.size_wh[1]
        x0, s = self.square_x0(t_mono_ns), self._square
        y0 = (height - s) // 2
        img = self._background.copy()
        if self.modality == Modality.RGB:
            img[y0 : y0 + s, x0 : x0 + s] = (230, 200, 40)
            return img
        if self.modality == Modality.THERMAL:
            img[y0 : y0 + s, x0 : x0 + s] += 1_500
            return img
        ev = img
        edge = max(1, s // 8)
        ev[y0 : y0 + s, x0 + s - edge : x0 + s] = 255
        ev[y0 : y0 + s, x0 : x0 + edge] = 1
        return ev

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        if not self._open:
            raise CameraError(f"{self.name}: not open")
        frame = RawFrame(self.modality, t_trigger_mono_ns, self.render(t_trigger_mono_ns), self._seq)
        self._seq += 1
        return frame
