"""EVT 3.0 decoding (via evt3) of streams written by our own spec encoder."""

from __future__ import annotations

import io
import os
import threading

import numpy as np
import pytest

from payload_app.sensors.events import EventArrays
from payload_app.sensors.evt3_stream import Evt3FormatError, Evt3Reader, parse_header
from tests.sensors.evt3_encoder import encode_evt3, metavision_header, random_events


def _decode_all(reader: Evt3Reader) -> EventArrays:
    parts = []
    while True:
        try:
            batch = reader.read_batch(timeout_s=1.0)
        except EOFError:
            break
        assert batch is not None, "stream stalled"
        parts.append(batch)
    return EventArrays(*(np.concatenate([getattr(b, f) for b in parts]) for f in ("x", "y", "p", "t_us")))


def _as_tuples(ev: EventArrays) -> list[tuple[int, int, int, int]]:
    return list(zip(ev.x.tolist(), ev.y.tolist(), ev.p.tolist(), ev.t_us.tolist(), strict=True))


@pytest.mark.parametrize("chunk_bytes", [7, 64, 65536])
@pytest.mark.parametrize("vectorize", [True, False])
def test_round_trip_across_chunk_boundaries(chunk_bytes: int, vectorize: bool) -> None:
    rng = np.random.default_rng(1)
    events = random_events(rng, 400, 640, 480, 100, 50_000)
    data = encode_evt3(events, vectorize=vectorize, header=metavision_header(640, 480))
    reader = Evt3Reader(io.BytesIO(data), chunk_bytes=chunk_bytes)
    decoded = _decode_all(reader)
    assert reader.size_wh == (640, 480)
    assert _as_tuples(decoded) == events


def test_vector_words_and_time_words() -> None:
    # one vectorized run spanning VECT_12 then VECT_8, a TIME_LOW-only step, a TIME_HIGH step
    events = [(x, 3, 1, 5000) for x in (100, 101, 111, 112, 119)]
    events += [(7, 3, 0, 5001), (8, 4, 1, 5000 + 4096 * 3)]
    data = encode_evt3(events)
    words = np.frombuffer(data, "<u2") >> 12
    assert {0x3, 0x4, 0x5, 0x6, 0x8} <= set(words.tolist())
    assert _as_tuples(_decode_all(Evt3Reader(io.BytesIO(data)))) == events


def test_24_bit_time_wrap_is_unwrapped() -> None:
    events = [(1, 1, 1, 2**24 - 5), (2, 1, 1, 2**24 + 7), (3, 1, 0, 2**24 + 9000)]
    decoded = _decode_all(Evt3Reader(io.BytesIO(encode_evt3(events))))
    assert decoded.t_us.tolist() == [2**24 - 5, 2**24 + 7, 2**24 + 9000]


def test_pipe_with_splits_inside_header_and_vectors() -> None:
    rng = np.random.default_rng(2)
    events = random_events(rng, 200, 320, 240, 0, 20_000)
    data = encode_evt3(events, header=metavision_header(320, 240))
    r_fd, w_fd = os.pipe()

    def writer() -> None:
        for start in range(0, len(data), 13):  # 13: splits words, vector runs and header lines
            os.write(w_fd, data[start : start + 13])
        os.close(w_fd)

    thread = threading.Thread(target=writer)
    thread.start()
    with os.fdopen(r_fd, "rb", buffering=0) as stream:
        decoded = _decode_all(Evt3Reader(stream, chunk_bytes=5))
    thread.join()
    assert _as_tuples(decoded) == events


def test_pipe_read_times_out_without_data() -> None:
    r_fd, w_fd = os.pipe()
    try:
        with os.fdopen(r_fd, "rb", buffering=0) as stream:
            assert Evt3Reader(stream).read_batch(timeout_s=0.05) is None
    finally:
        os.close(w_fd)


def test_header_geometry_and_bad_formats() -> None:
    assert parse_header(["geometry 1280x720"], (640, 480)).width_px == 1280
    assert parse_header(["format EVT3;height=480;width=640"], (1, 1)).height_px == 480
    with pytest.raises(Evt3FormatError, match="only EVT3"):
        parse_header(["format EVT21;height=480;width=640"], (640, 480))
    with pytest.raises(Evt3FormatError, match="WIDTHxHEIGHT"):
        parse_header(["geometry big"], (640, 480))
    with pytest.raises(Evt3FormatError, match=r"only EVT 3\.0"):
        parse_header(["evt 2.0"], (640, 480))


def test_the_simulated_cameras_encoder_writes_what_the_spec_encoder_writes_and_decodes_back() -> None:
    """sitl's vectorised encoder, batch after batch of one stream (time words carried over, the
    24-bit counter wrapping), against the spec encoder without vectors and the payload's decoder."""
    from sitl.cameras.evt3_encode import Evt3Encoder
    from sitl.cameras.evt3_encode import metavision_header as sim_header

    rng = np.random.default_rng(4)
    events = random_events(rng, 3000, 640, 480, (1 << 24) - 20_000, (1 << 24) + 40_000)  # wraps once
    encoder = Evt3Encoder()
    data = sim_header(640, 480)
    for part in np.array_split(np.array(events, np.int64), 5):
        data += encoder.encode(part[:, 0], part[:, 1], part[:, 2], part[:, 3])
    assert data == encode_evt3(events, vectorize=False, header=metavision_header(640, 480))
    decoded = _as_tuples(_decode_all(Evt3Reader(io.BytesIO(data))))
    assert [e[:3] for e in decoded] == [e[:3] for e in events]
    t0 = decoded[0][3] - events[0][3]  # the decoder's own time base; unwrapped across the wrap
    assert [e[3] - t0 for e in decoded] == [e[3] for e in events]
    with pytest.raises(ValueError, match="time-ordered"):
        encoder.encode(np.array([1]), np.array([1]), np.array([1]), np.array([0]))
    with pytest.raises(ValueError, match=r"0\.\.2047"):
        Evt3Encoder().encode(np.array([2048]), np.array([1]), np.array([1]), np.array([0]))
