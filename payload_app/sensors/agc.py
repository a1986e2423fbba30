"""Automatic gain control: 16-bit thermal counts (Y16) to 8 bits.

A percentile (histogram-clipping) linear AGC in the manner of FLIR's default "linear" mode:
the counts between the ``low_percentile`` and ``high_percentile`` of the frame are stretched
linearly to 0..255 and the tails saturate. The limits are smoothed over time (EMA) so the
brightness does not pump from frame to frame, and the span never drops below
``min_span_counts`` so that a uniform scene does not blow sensor noise up to full contrast. A
frame whose raw span is under ``washout_span_counts`` (rain, fog) is :attr:`ThermalAgc.washed_out`:
the assembler then keeps its image but clears its bit, so the detector masks it as a lost camera.

The synthetic world renders its training frames through the same :func:`agc_linear` so that
live and training thermal channels share one mapping.
"""

from __future__ import annotations

import numpy as np

from payload_app.sensors.settings import AgcSettings


def percentile_limits(counts: np.ndarray, low_percentile: float, high_percentile: float) -> tuple[float, float]:
    """The (low, high) count limits of a uint16 image at the given percentiles (0..100).

    Uses a 65536-bin histogram (``np.bincount``), which is exact for integer counts and
    several times faster than ``np.percentile`` on a 640x512 frame.
    """
    if counts.dtype != np.uint16:
        raise ValueError(f"AGC input must be uint16 thermal counts, got {counts.dtype}")
    if counts.size == 0:
        raise ValueError("AGC input is empty")
    hist = np.bincount(counts.ravel(), minlength=65536)
    cdf = np.cumsum(hist)
    total = cdf[-1]
    low = int(np.searchsorted(cdf, total * low_percentile / 100.0, side="left"))
    high = int(np.searchsorted(cdf, total * high_percentile / 100.0, side="left"))
    return float(low), float(max(high, low))


def agc_linear(counts: np.ndarray, low: float, high: float, min_span_counts: float = 1.0) -> np.ndarray:
    """Map counts linearly so ``low`` -> 0 and ``high`` -> 255 (clipped), returning uint8.

    If ``high - low < min_span_counts`` the span is widened symmetrically about its centre.
    """
    span = high - low
    if span < min_span_counts:
        centre = 0.5 * (low + high)
        low, span = centre - 0.5 * min_span_counts, float(min_span_counts)
    scaled = (counts.astype(np.float32) - np.float32(low)) * np.float32(255.0 / span)
    return np.clip(scaled + 0.5, 0, 255).astype(np.uint8)


class ThermalAgc:
    """Stateful percentile AGC with temporally smoothed limits (one per thermal camera).

    ``__call__`` takes (H, W) uint16 counts and returns (H, W) uint8; uint8 input (a camera that
    does its own AGC) passes through unchanged.
    """

    def __init__(self, settings: AgcSettings | None = None) -> None:
        self._s = settings or AgcSettings()
        self._limits: tuple[float, float] | None = None
        self.last_span_counts: float | None = None
        """High less low percentile of the last 16-bit frame's raw counts (before smoothing)."""

    @property
    def limits(self) -> tuple[float, float] | None:
        """The smoothed (low, high) count limits used for the last frame, or None before one."""
        return self._limits

    def reset(self) -> None:
        self._limits = None

    @property
    def washout_span_counts(self) -> float:
        """Raw span under which a frame is washed out (``AgcSettings.washout_span_counts``; 0: never)."""
        return self._s.washout_span_counts

    @property
    def washed_out(self) -> bool:
        """Whether the last 16-bit frame's raw span was under ``washout_span_counts``."""
        return self.last_span_counts is not None and self.last_span_counts < self._s.washout_span_counts

    def __call__(self, image: np.ndarray) -> np.ndarray:
        if image.dtype == np.uint8:
            self.last_span_counts = None
            return image
        low, high = percentile_limits(image, self._s.low_percentile, self._s.high_percentile)
        self.last_span_counts = high - low
        if self._limits is not None:
            a = self._s.smoothing
            low = a * low + (1.0 - a) * self._limits[0]
            high = a * high + (1.0 - a) * self._limits[1]
        self._limits = (low, high)
        return agc_linear(image, low, high, self._s.min_span_counts)
