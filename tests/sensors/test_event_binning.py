"""Event binning: window edges, encoding, and the EventCamera over a .raw recording and a pipe."""

from __future__ import annotations

import io
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from payload_app.sensors import event_camera
from payload_app.sensors.camera import CameraError
from payload_app.sensors.event_camera import EventCamera
from payload_app.sensors.events import NEUTRAL, EventArrays, EventBuffer, EventWindow, bin_polarity
from payload_app.sensors.settings import EventCameraSettings
from tests.sensors.evt3_encoder import encode_evt3, metavision_header


def _arrays(events: list[tuple[int, int, int, int]]) -> EventArrays:
    x, y, p, t = (np.asarray(c) for c in zip(*events, strict=True))
    return EventArrays(x.astype(np.uint16), y.astype(np.uint16), p.astype(np.uint8), t.astype(np.int64))


def test_window_is_half_open_at_the_half_width_edges() -> None:
    centre, width = 1_000_000, 33_400  # half width 16.7 ms
    w = EventWindow.centred(centre, width)
    events = _arrays(
        [(1, 0, 1, centre - 16_701), (0, 0, 1, centre - 16_700), (2, 0, 1, centre + 16_699), (3, 0, 1, centre + 16_700)]
    )
    inside = events.select(w)
    assert inside.x.tolist() == [0, 2]  # leading edge in, trailing edge out
    nxt = events.select(EventWindow.centred(centre + width, width))
    assert nxt.x.tolist() == [3]  # the trailing-edge event belongs to the next window


def test_polarity_encoding_and_normalisation() -> None:
    events = _arrays([(1, 0, 1, 0)] * 4 + [(2, 0, 0, 0)] * 2 + [(3, 0, 1, 0), (3, 0, 0, 0)] + [(9, 9, 1, 0)])
    frame = bin_polarity(events, (4, 5), normalize_percentile=100)
    assert frame.dtype == np.uint8 and frame.shape == (4, 5)
    assert frame[0, 1] == 255  # +4 is the window's maximum
    assert frame[0, 2] == NEUTRAL - 64  # -2 of 4 -> -63.5 -> rint
    assert frame[0, 3] == NEUTRAL  # ON and OFF cancel
    assert frame[0, 0] == NEUTRAL  # no events; (9, 9) outside the frame is ignored
    assert (bin_polarity(EventArrays.empty(), (2, 2)) == NEUTRAL).all()


def test_bad_shapes_and_widths_are_rejected() -> None:
    with pytest.raises(ValueError, match="positive"):
        bin_polarity(EventArrays.empty(), (0, 5))
    with pytest.raises(ValueError, match="width must be > 0"):
        EventWindow.centred(0, 0)


def test_buffer_prunes_old_events() -> None:
    buf = EventBuffer()
    buf.append(_arrays([(0, 0, 1, 10), (1, 0, 1, 20)]))
    buf.append(_arrays([(2, 0, 1, 30)]))
    buf.drop_before(20)
    assert len(buf) == 2 and buf.newest_us == 30 and buf.oldest_us == 10


def _recording(tmp_path: Path) -> Path:
    # 3 windows of 10 ms: window k has k+1 ON events at pixel (k, 0); t0 = 5 ms
    events = [(k, 0, 1, 5_000 + 10_000 * k + 100 * i) for k in range(3) for i in range(k + 1)]
    path = tmp_path / "rec.raw"
    path.write_bytes(encode_evt3(events, header=metavision_header(16, 8)))
    return path


def test_event_camera_replays_a_raw_recording_window_by_window(tmp_path: Path) -> None:
    path = _recording(tmp_path)
    cam = EventCamera(EventCameraSettings(device=str(path), window_ms=10.0, clock="replay"))
    cam.open()
    t0 = 1_000_000_000
    frames = [cam.read(t0 + k * 10_000_000) for k in range(3)]
    for k, f in enumerate(frames):
        assert f.image.shape == (8, 16) and f.seq == k and f.t_mono_ns == t0 + k * 10_000_000
        assert f.image[0, k] == 255 and (np.delete(f.image.ravel(), k) == NEUTRAL).all()
    with pytest.raises(CameraError, match="ended"):
        cam.read(t0 + 10 * 10_000_000)
    cam.close()


def test_a_read_waits_for_the_exposure_the_frame_cameras_stamp_after_its_window_closed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A loaded host delivers a frame camera's readout after the event window around the trigger
    closed: the read waits (while the frame cameras are answering) and bins the stamped window."""
    monkeypatch.setattr(event_camera, "CENTRE_WAIT_S", 5.0)  # a host slower than this one's timer
    cam = EventCamera(EventCameraSettings(device=str(_recording(tmp_path)), window_ms=10.0, clock="replay",
                                          read_timeout_ms=2000))
    cam.open()
    t0 = 1_000_000_000
    cam.centre_window(t0, t0)
    assert cam.read(t0).image[0, 0] == 255
    trigger_ns, exposure_ns = t0 + 10_000_000, t0 + 20_000_000  # exposed 10 ms after its trigger
    teller = threading.Timer(0.1, cam.centre_window, (trigger_ns, exposure_ns))
    teller.start()
    frame = cam.read(trigger_ns)  # the trigger's own window (event 1) closed long ago
    teller.join()
    cam.close()
    assert frame.t_mono_ns == exposure_ns and frame.image[0, 2] == 255 and frame.image[0, 1] == NEUTRAL


@pytest.mark.parametrize("silent_s", [0.0, 0.1])
def test_a_read_does_not_wait_long_for_a_stamp_that_is_not_coming(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, silent_s: float) -> None:
    """The frame cameras missed one trigger (0 s: they are answering; the wait is CENTRE_WAIT_S)
    or fell silent (0.1 s > TELLING_S here: no wait): never the read's 5 s deadline."""
    if silent_s:  # only the silence may end the wait
        monkeypatch.setattr(event_camera, "TELLING_S", 0.05)
        monkeypatch.setattr(event_camera, "CENTRE_WAIT_S", 10.0)
    else:  # only CENTRE_WAIT_S may end it
        monkeypatch.setattr(event_camera, "TELLING_S", 30.0)
    cam = EventCamera(EventCameraSettings(device=str(_recording(tmp_path)), window_ms=10.0, clock="replay",
                                          read_timeout_ms=5000))
    cam.open()
    t0 = 1_000_000_000
    cam.centre_window(t0, t0)
    cam.read(t0)
    time.sleep(silent_s)
    started = time.monotonic()
    frame = cam.read(t0 + 10_000_000)
    cam.close()
    assert time.monotonic() - started < 2.0
    assert frame.t_mono_ns == t0 + 10_000_000 and frame.image[0, 1] == 255  # the trigger's own window


def test_event_camera_missing_device_and_silent_stream() -> None:
    cam = EventCamera(EventCameraSettings(device="/nonexistent/evt.raw"))
    with pytest.raises(CameraError, match="does not exist"):
        cam.open()
    r_fd, w_fd = os.pipe()
    cam = EventCamera(EventCameraSettings(read_timeout_ms=30), opener=lambda: os.fdopen(r_fd, "rb", buffering=0))
    cam.open()
    try:
        with pytest.raises(CameraError, match="no events"):
            cam.read(0)
    finally:
        cam.close()
        os.close(w_fd)


def test_event_camera_rejects_other_formats() -> None:
    data = b"% format EVT21;width=4;height=4\n% end\n" + b"\x00" * 64
    cam = EventCamera(EventCameraSettings(), opener=lambda: io.BytesIO(data))
    cam.open()
    with pytest.raises(CameraError, match="only EVT3"):
        cam.read(0)


def test_live_stream_arrival_clock_maps_sensor_time_to_local_time() -> None:
    """A writer streams one event column per 10 ms in real time (sensor clock 5 s ahead)."""
    r_fd, w_fd = os.pipe()
    base_ns = time.monotonic_ns()
    sensor_offset_us = 5_000_000

    def writer() -> None:
        for k in range(16):
            time.sleep(max(0.0, (base_ns + k * 10_000_000 - time.monotonic_ns()) / 1e9))
            t_us = sensor_offset_us + k * 10_000
            os.write(w_fd, encode_evt3([(k, 2, 1, t_us)], header=metavision_header(32, 8) if k == 0 else None))
        os.close(w_fd)

    thread = threading.Thread(target=writer)
    thread.start()
    cam = EventCamera(
        EventCameraSettings(window_ms=20.0, clock="arrival", read_timeout_ms=500),
        opener=lambda: os.fdopen(r_fd, "rb", buffering=0),
    )
    cam.open()
    try:
        time.sleep(0.03)
        frame = cam.read(base_ns + 85_000_000)  # window 75..95 ms: the columns written at 80 and 90 ms
    finally:
        thread.join()
        cam.close()
    active = set(np.nonzero((frame.image != NEUTRAL).any(axis=0))[0].tolist())
    assert active & {8, 9} and active <= {6, 7, 8, 9}, active  # 6: a loaded CPU delaying every write


def test_auto_clock_follows_the_kind_of_stream(tmp_path: Path) -> None:
    path = _recording(tmp_path)
    cam = EventCamera(EventCameraSettings(device=str(path), clock="auto"))
    cam.open()
    assert cam.clock_mode == "replay"
    cam.close()
    r_fd, w_fd = os.pipe()
    cam = EventCamera(EventCameraSettings(clock="auto"), opener=lambda: os.fdopen(r_fd, "rb", buffering=0))
    cam.open()
    assert cam.clock_mode == "arrival"
    cam.close()
    os.close(w_fd)


def test_default_33_3_ms_window_edges() -> None:
    width_us = round(EventCameraSettings().window_ms * 1000)  # 33 300 us: half width 16.65 ms
    centre = 2_000_000
    offsets = [-16_700, -16_651, -16_650, 0, 16_649, 16_650, 16_700]
    events = _arrays([(i, 0, 1, centre + dt) for i, dt in enumerate(offsets)])
    inside = events.select(EventWindow.centred(centre, width_us))
    assert [offsets[i] for i in inside.x.tolist()] == [-16_650, 0, 16_649]
