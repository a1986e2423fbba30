"""EVT 3.0 encoding of event arrays (the byte stream a Prophesee sensor emits), vectorised.

Words are 16-bit little-endian with the type in bits 15..12 (Prophesee's EVT 3.0 format):
``0x8`` EVT_TIME_HIGH (time bits 23..12), ``0x6`` EVT_TIME_LOW (bits 11..0), ``0x0`` EVT_ADDR_Y
(y, bits 10..0), ``0x2`` EVT_ADDR_X (x bits 10..0, polarity bit 11). Time is the sensor's
microsecond counter modulo 2**24; a TIME_HIGH word is written whenever the high part changes
(so at least every 4.096 ms of stream time with events), a TIME_LOW when the low part changes
and an ADDR_Y when the row changes. Events are one ADDR_X word each (no vector words).
"""

from __future__ import annotations

import numpy as np

ADDR_Y, ADDR_X, TIME_LOW, TIME_HIGH = 0x0, 0x2, 0x6, 0x8


def metavision_header(width_px: int, height_px: int) -> bytes:
    """The ``%`` text header of a Metavision EVT 3.0 stream."""
    return (f"% evt 3.0\n% format EVT3;height={height_px};width={width_px}\n"
            f"% geometry {width_px}x{height_px}\n% end\n").encode("ascii")


class Evt3Encoder:
    """Stateful encoder: ``encode(x, y, p, t_us)`` for successive time-ordered batches of one stream.

    ``x``, ``y``: pixel arrays (< 2048), ``p``: 1 ON / 0 OFF, ``t_us``: int64 sensor microseconds,
    non-decreasing within and across batches, consecutive events less than 2**24 us apart.
    """

    def __init__(self) -> None:
        self._high: int | None = None
        self._low: int | None = None
        self._y: int | None = None
        self._last_t: int | None = None

    def encode(self, x: np.ndarray, y: np.ndarray, p: np.ndarray, t_us: np.ndarray) -> bytes:
        t = np.asarray(t_us, np.int64)
        n = int(t.shape[0])
        if n == 0:
            return b""
        if (n > 1 and bool((t[1:] < t[:-1]).any())) or (self._last_t is not None and int(t[0]) < self._last_t):
            raise ValueError("EVT 3.0 events must be time-ordered")
        x, y = np.asarray(x), np.asarray(y)
        if int(x.min()) < 0 or int(x.max()) >= 2048 or int(y.min()) < 0 or int(y.max()) >= 2048:
            raise ValueError("EVT 3.0 addresses must be in 0..2047")
        t24 = (t & 0xFFFFFF).astype(np.int32)
        high, low = t24 >> 12, t24 & 0xFFF
        y16 = y.astype(np.uint16)
        # one row of candidate words per event (TIME_HIGH, TIME_LOW, ADDR_Y, ADDR_X) and which of
        # them the stream needs: a time or row word only where it changes
        words = np.empty((n, 4), "<u2")
        words[:, 0] = high
        words[:, 0] |= TIME_HIGH << 12
        words[:, 1] = low
        words[:, 1] |= TIME_LOW << 12
        words[:, 2] = y16  # ADDR_Y is type 0
        words[:, 3] = x
        words[:, 3] |= (np.asarray(p, np.uint16) & 1) << 11
        words[:, 3] |= ADDR_X << 12
        need = np.empty((n, 4), bool)
        need[0, 0] = self._high is None or int(high[0]) != self._high
        np.not_equal(high[1:], high[:-1], out=need[1:, 0])
        need[0, 1] = self._low is None or int(low[0]) != self._low
        np.not_equal(low[1:], low[:-1], out=need[1:, 1])
        need[:, 1] |= need[:, 0]
        need[0, 2] = self._y is None or int(y16[0]) != self._y
        np.not_equal(y16[1:], y16[:-1], out=need[1:, 2])
        need[:, 3] = True
        self._high, self._low, self._y, self._last_t = int(high[-1]), int(low[-1]), int(y16[-1]), int(t[-1])
        return words[need].tobytes()


def events_from_polarity_frame(frame: np.ndarray, t_start_us: int, t_end_us: int, rng: np.random.Generator,
                               *, events_per_level: float = 32.0) -> tuple[np.ndarray, ...]:
    """Events that bin back to ``frame`` ((H, W) uint8, 128 neutral): per pixel
    ``ceil(|v - 128| / events_per_level)`` events of the sign of ``v - 128``, at uniform random
    times in ``[t_start_us, t_end_us)``. Returns time-sorted ``(x, y, p, t_us)``."""
    dev = frame.astype(np.int32) - 128
    ys, xs = np.nonzero(dev)
    counts = np.ceil(np.abs(dev[ys, xs]) / events_per_level).astype(np.int64)
    x = np.repeat(xs, counts)
    y = np.repeat(ys, counts)
    p = np.repeat((dev[ys, xs] > 0).astype(np.int64), counts)
    t = rng.integers(t_start_us, max(t_start_us + 1, t_end_us), x.shape[0], dtype=np.int64)
    return tuple(a[_time_order(t, t_start_us, t_end_us)] for a in (x, y, p, t))


def _time_order(t_us: np.ndarray, t_start_us: int, t_end_us: int) -> np.ndarray:
    """Stable argsort of times in ``[t_start_us, t_end_us)``: a radix sort of 16-bit offsets when
    the span allows (a window of the event camera), else numpy's stable sort (same order)."""
    if t_end_us - t_start_us <= 1 << 16:
        return np.argsort((t_us - t_start_us).astype(np.uint16), kind="stable")
    return np.argsort(t_us, kind="stable")


def background_events(shape_hw: tuple[int, int], t_start_us: int, t_end_us: int, rate_hz: float,
                      rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Background-activity noise: a Poisson number of events (``rate_hz`` over the whole sensor),
    uniform in space and time in ``[t_start_us, t_end_us)``, random polarity; time-sorted."""
    span_us = max(0, t_end_us - t_start_us)
    n = int(rng.poisson(rate_hz * span_us / 1e6)) if span_us else 0
    t = np.sort(rng.integers(t_start_us, t_start_us + max(1, span_us), n, dtype=np.int64))
    return (rng.integers(0, shape_hw[1], n), rng.integers(0, shape_hw[0], n), rng.integers(0, 2, n), t)
