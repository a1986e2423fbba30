"""Event binning: polarity events over a time window -> one uint8 polarity frame.

Encoding of the event channel (channel 4 of a frame set), per pixel::

    net = (ON events) - (OFF events) in the window
    value = 128 + round(127 * clip(net / scale, -1, 1))

so 128 is "no change", ON (brighter) pushes towards 255 and OFF (darker) towards 1. ``scale``
is set per window (the paper's "per-window normalization"): the ``normalize_percentile``
percentile of ``|net|`` over the pixels that saw any event, at least 1. A window without events
is uniformly 128.

Window: half-open ``[t_centre - w/2, t_centre - w/2 + w)`` in integer microseconds of the
sensor clock (``w/2`` rounded down), so an event exactly at the leading edge counts and one
exactly at the trailing edge belongs to the next window: consecutive windows tile time with
no event counted twice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NEUTRAL = 128
"""Event-channel value of a pixel without events."""


@dataclass(frozen=True)
class EventWindow:
    """A half-open window ``[start_us, end_us)`` of sensor time in microseconds."""

    start_us: int
    end_us: int

    @classmethod
    def centred(cls, t_centre_us: int, width_us: int) -> EventWindow:
        if width_us <= 0:
            raise ValueError(f"event window width must be > 0 us, got {width_us}")
        start = int(t_centre_us) - int(width_us) // 2
        return cls(start, start + int(width_us))


@dataclass(frozen=True, eq=False)
class EventArrays:
    """Decoded events, time-ordered: ``x``, ``y`` (pixels), ``p`` (1 ON, 0 OFF), ``t_us`` (sensor µs)."""

    x: np.ndarray
    y: np.ndarray
    p: np.ndarray
    t_us: np.ndarray

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    @classmethod
    def empty(cls) -> EventArrays:
        return cls(np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.uint8), np.empty(0, np.int64))

    def select(self, window: EventWindow) -> EventArrays:
        """The events with ``start_us <= t_us < end_us`` (binary search; events are time-ordered)."""
        i0, i1 = np.searchsorted(self.t_us, [window.start_us, window.end_us], side="left")
        return EventArrays(self.x[i0:i1], self.y[i0:i1], self.p[i0:i1], self.t_us[i0:i1])


def bin_polarity(events: EventArrays, shape_hw: tuple[int, int], normalize_percentile: float = 99.0) -> np.ndarray:
    """Bin already-selected events into an (H, W) uint8 polarity frame (encoding in the module doc).

    Events outside ``shape_hw`` are ignored (a sensor ROI larger than the configured geometry).
    """
    height, width = shape_hw
    if height <= 0 or width <= 0:
        raise ValueError(f"event frame shape must be positive (H, W), got {shape_hw}")
    frame = np.full((height, width), NEUTRAL, np.uint8)
    if len(events) == 0:
        return frame
    x = events.x.astype(np.intp)
    y = events.y.astype(np.intp)
    inside = (x < width) & (y < height)
    sign = np.where(events.p[inside] > 0, 1, -1).astype(np.int32)
    flat = y[inside] * width + x[inside]
    net = np.bincount(flat, weights=sign, minlength=height * width).astype(np.float32)
    active = np.bincount(flat, minlength=height * width) > 0
    if not active.any():
        return frame
    magnitude = np.abs(net[active])
    scale = max(float(np.percentile(magnitude, normalize_percentile)), 1.0)
    value = NEUTRAL + np.rint(127.0 * np.clip(net / scale, -1.0, 1.0))
    return value.reshape(height, width).astype(np.uint8)


class EventBuffer:
    """A time-ordered store of decoded events, pruned from the old end.

    ``append`` takes batches in time order (as an EVT 3.0 decoder yields them);
    ``newest_us`` tells how far the stream has been decoded, so a reader knows when a window
    is complete.
    """

    def __init__(self) -> None:
        self._chunks: list[EventArrays] = []
        self._merged: EventArrays = EventArrays.empty()
        self.newest_us: int | None = None
        """Sensor time of the newest event appended, None while empty."""
        self.oldest_us: int | None = None
        """Sensor time of the oldest event ever appended, None while empty."""

    def __len__(self) -> int:
        return len(self._merged) + sum(len(c) for c in self._chunks)

    def append(self, batch: EventArrays) -> None:
        if len(batch) == 0:
            return
        self._chunks.append(batch)
        if self.oldest_us is None:
            self.oldest_us = int(batch.t_us[0])
        self.newest_us = int(batch.t_us[-1])

    def _merge(self) -> EventArrays:
        if self._chunks:
            parts = [self._merged, *self._chunks]
            self._merged = EventArrays(
                np.concatenate([c.x for c in parts]),
                np.concatenate([c.y for c in parts]),
                np.concatenate([c.p for c in parts]),
                np.concatenate([c.t_us for c in parts]),
            )
            self._chunks = []
        return self._merged

    def window(self, window: EventWindow) -> EventArrays:
        return self._merge().select(window)

    def drop_before(self, t_us: int) -> None:
        """Forget events older than ``t_us`` (they can belong to no future window)."""
        merged = self._merge()
        i = int(np.searchsorted(merged.t_us, t_us, side="left"))
        if i:
            self._merged = EventArrays(merged.x[i:], merged.y[i:], merged.p[i:], merged.t_us[i:])
