"""A small EVT 3.0 encoder written from Prophesee's format specification (test helper).

Words are 16-bit little-endian, type in bits 15..12:
0x0 EVT_ADDR_Y (y in 10..0), 0x2 EVT_ADDR_X (x in 10..0, polarity bit 11),
0x3 VECT_BASE_X (x 10..0, polarity bit 11), 0x4 VECT_12 (12-bit valid mask, base += 12),
0x5 VECT_8 (8-bit mask, base += 8), 0x6 EVT_TIME_LOW (time bits 11..0),
0x8 EVT_TIME_HIGH (time bits 23..12). Time is a 24-bit microsecond counter that wraps.
"""

from __future__ import annotations

from itertools import groupby

import numpy as np

ADDR_Y, ADDR_X, VECT_BASE_X, VECT_12, VECT_8, TIME_LOW, TIME_HIGH = 0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x8


def _word(kind: int, payload: int) -> int:
    return (kind << 12) | (payload & 0xFFF)


def encode_evt3(events: list[tuple[int, int, int, int]], *, vectorize: bool = True, header: str | None = None) -> bytes:
    """Encode ``(x, y, p, t_us)`` events (time-ordered) as EVT 3.0 bytes, optionally with a header.

    Events sharing (t, y, p) become one VECT_BASE_X + VECT_12/VECT_8 run when ``vectorize``
    and there are at least two; otherwise one EVT_ADDR_X each. Successive times must differ by
    less than 2**24 us (one wrap of the 24-bit counter at most).
    """
    words: list[int] = []
    cur_high = cur_low = cur_y = None
    last_t = None
    for (t, y, p), group in groupby(events, key=lambda e: (e[3], e[1], e[2])):
        if last_t is not None and not 0 <= t - last_t < 2**24:
            raise ValueError("events must be time-ordered with gaps < 2**24 us")
        last_t = t
        t24 = t % 2**24
        high, low = t24 >> 12, t24 & 0xFFF
        if high != cur_high:
            words.append(_word(TIME_HIGH, high))
            cur_high, cur_low = high, None
        if low != cur_low:
            words.append(_word(TIME_LOW, low))
            cur_low = low
        if y != cur_y:
            words.append(_word(ADDR_Y, y))
            cur_y = y
        xs = sorted({e[0] for e in group})
        if vectorize and len(xs) >= 2:
            base = xs[0]
            words.append(_word(VECT_BASE_X, base | (p << 11)))
            remaining = xs
            while remaining:
                span = 8 if remaining[-1] - base < 8 else 12
                mask = sum(1 << (x - base) for x in remaining if x - base < span)
                words.append(_word(VECT_8 if span == 8 else VECT_12, mask))
                remaining = [x for x in remaining if x - base >= span]
                base += span
        else:
            words.extend(_word(ADDR_X, x | (p << 11)) for x in xs)
    data = np.asarray(words, dtype="<u2").tobytes()
    return (header.encode("ascii") if header else b"") + data


def metavision_header(width: int, height: int) -> str:
    return f"% evt 3.0\n% format EVT3;height={height};width={width}\n% geometry {width}x{height}\n% end\n"


def random_events(
    rng: np.random.Generator, n: int, width: int, height: int, t0_us: int, t1_us: int
) -> list[tuple[int, int, int, int]]:
    """``n`` random events, time-ordered, with some same-time same-row runs (vectorizable)."""
    out: list[tuple[int, int, int, int]] = []
    t = np.sort(rng.integers(t0_us, t1_us, n // 4))
    for ti in t:
        y, p = int(rng.integers(0, height)), int(rng.integers(0, 2))
        x0 = int(rng.integers(0, width - 30))
        for x in sorted(set(rng.integers(x0, x0 + 30, 4).tolist())):
            out.append((x, y, p, int(ti)))
    return out
