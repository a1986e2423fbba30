"""The simulated camera rig's render ahead: the next periodic edge's exposure is rendered before
the edge, adopted only when it is not before the edge, and frames leave the cameras a readout
after the exposure. Real RFP/1 cameras of the payload over loopback TCP."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from payload_app.sensors.events import EventArrays
from payload_app.sensors.rfp_camera import RfpFrameCamera
from payload_app.sensors.settings import NetworkCameraSettings
from payload_app.types import Modality
from sitl.cameras.cadence import TriggerCadence
from sitl.cameras.rig import CameraRig

H, W = 40, 50
RENDER_S = 0.12
PERIOD_S = 0.25
GUARD_MS = 20.0
"""How late after its schedule a trigger may reach the rig and still adopt the render ahead. This
test process paces the triggers itself, so their delivery jitter is the host's scheduling: < 6 ms
on an idle or a training-loaded 2-core machine (measured 2026-12-24), but enough to make 4 of 9
edges late at the rig's 6 ms default in one CI run on a machine 5x slower, beside an e2e mission."""


class SlowRender:
    """A renderer that takes ``RENDER_S`` (asleep, so a loaded CI machine barely changes it) and
    writes its exposure time into the image, so a frame shows which instant it was rendered for."""

    def __init__(self) -> None:
        self.times: list[int] = []
        self.lock = threading.Lock()

    def __call__(self, t_mono_ns: int) -> tuple[np.ndarray, np.ndarray, EventArrays]:
        time.sleep(RENDER_S)
        with self.lock:
            self.times.append(t_mono_ns)
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[0, :8, 0] = np.frombuffer(int(t_mono_ns).to_bytes(8, "little"), np.uint8)
        return rgb, np.full((H, W), 30_000, np.uint16), EventArrays.empty()


def _rendered_for(image: np.ndarray) -> int:
    return int.from_bytes(image[0, :8, 0].tobytes(), "little")


def test_cadence_predicts_a_periodic_line_from_its_least_delayed_edge() -> None:
    rng = np.random.default_rng(3)
    cadence = TriggerCadence()
    period = 250_000_000
    schedule = [10**12 + k * period for k in range(40)]
    for k, t in enumerate(schedule[:12]):
        if k < 8:
            assert cadence.next_edge_ns() is None  # too few edges yet
        cadence.observe(t + int(rng.exponential(1e6)))  # each edge late by ~1 ms
    predicted = cadence.next_edge_ns()
    assert predicted is not None
    assert abs(predicted - schedule[12]) < 3_000_000  # the schedule (least delay seen), not each delay
    cadence.observe(schedule[12] + 130_000_000)  # one edge very late (a stalled sender)
    predicted = cadence.next_edge_ns()
    assert predicted is not None and abs(predicted - schedule[13]) < 3_000_000  # it does not move the phase
    t = schedule[13]
    for _ in range(4):  # the rate doubles: no prediction while most intervals disagree
        t += period // 2
        cadence.observe(t)
    assert cadence.next_edge_ns() is None
    for _ in range(4):
        t += period // 2
        cadence.observe(t)
    assert cadence.period_ns == pytest.approx(period / 2, rel=1e-6)
    assert cadence.next_edge_ns() == t + period // 2
    with pytest.raises(ValueError, match="4 edges"):
        TriggerCadence(edges=3)


def _fly(rig: CameraRig, n: int, on_edge: Callable[[int], None] | None = None) -> list[tuple[int, int, int, int]]:
    """Trigger the payload's RGB and thermal RFP/1 cameras every PERIOD_S on a fixed schedule; per
    edge (trigger, arrival of the later frame, RGB stamp, the instant the RGB image was rendered
    for), all host-clock ns."""
    settings = NetworkCameraSettings(clock_rate_hz=50.0, frame_timeout_ms=5_000.0)
    cams = (RfpFrameCamera(rig.urls["rgb"], Modality.RGB, settings),
            RfpFrameCamera(rig.urls["thermal"], Modality.THERMAL, settings))
    out = []
    pool = ThreadPoolExecutor(2)
    try:
        for cam in cams:
            cam.open()
        t0 = time.monotonic_ns() + 100_000_000
        for k in range(n):
            t = t0 + round(k * PERIOD_S * 1e9)
            time.sleep(max(0.0, (t - time.monotonic_ns()) / 1e9))
            if on_edge is not None:
                on_edge(k)
            f_rgb, _ = pool.map(lambda cam, t=t: cam.read(t), cams)
            out.append((t, time.monotonic_ns(), f_rgb.t_mono_ns, _rendered_for(f_rgb.image)))
    finally:
        pool.shutdown()
        for cam in cams:
            cam.close()
    return out


def _delivery_delays_ms(rig: CameraRig, edges: list[tuple[int, int, int, int]]) -> list[float]:
    """Per edge, how long after its schedule the first trigger reached the rig (ms): shown when an
    adoption count falls short, to tell host jitter (late triggers) from a broken render ahead."""
    return [round((e.t_receipt_mono_ns - t) / 1e6, 1) for e, (t, *_rest) in zip(rig.exposures, edges, strict=False)]


def test_render_ahead_delivers_a_readout_after_the_exposure_never_before_the_trigger() -> None:
    render = SlowRender()
    with CameraRig(render, shape_hw=(H, W), latency_ms=1.0, readout_ms=8.0, ahead_guard_ms=GUARD_MS,
                   ahead_max_delay_ms=40.0) as rig:
        edges = _fly(rig, 20)
    # most of the 12 edges from the 9th on (the cadence needs 8)
    assert rig.ahead_used >= 6, (rig.ahead_edges, _delivery_delays_ms(rig, edges))
    delays_ms = [(e.t_exposure_mono_ns - e.t_receipt_mono_ns) / 1e6 for e in rig.exposures]
    assert min(delays_ms) >= 1.0 - 1e-6  # an exposure never starts before its edge plus latency
    assert max(delays_ms) <= 40.0 + 1.0 + 1e-6
    arrival_ms = [(arrived - t) / 1e6 for t, arrived, _, _ in edges[9:]]
    # the frames of adopted edges left a readout after the exposure, not a render after the edge
    assert float(np.median(arrival_ms)) < RENDER_S * 1000 - 20, arrival_ms
    for _t, arrived, stamp, rendered in edges:
        assert abs(stamp - rendered) < 1_000_000  # the stamp is the instant rendered (clock mapping < 1 ms)
        assert arrived >= rendered + 5_000_000 // 2 + 8_000_000 - 1_000_000  # never before the readout


def test_without_render_ahead_every_edge_waits_for_its_render() -> None:
    with CameraRig(SlowRender(), shape_hw=(H, W), latency_ms=1.0, render_ahead=False) as rig:
        edges = _fly(rig, 10)
    assert rig.ahead_used == rig.ahead_missed == 0 and rig.ahead_edges["none"] == 0
    assert min((arrived - t) / 1e6 for t, arrived, _, _ in edges) >= RENDER_S * 1000


def test_a_changed_future_path_discards_the_render_ahead_and_renders_afresh() -> None:
    revision = [0]
    discarded: list[int] = []
    render = SlowRender()
    with CameraRig(render, shape_hw=(H, W), latency_ms=1.0, ahead_guard_ms=GUARD_MS, ahead_max_delay_ms=40.0,
                   world_revision=lambda: revision[0], discard=discarded.append) as rig:

        def take_over(k: int) -> None:
            if k == 10:
                revision[0] += 1  # e.g. a mission took over the vehicle between render and edge

        edges = _fly(rig, 18, take_over)
    assert rig.ahead_edges["path_changed"] >= 1 and discarded, rig.ahead_edges
    # the discarded render was for edge 10's predicted exposure; edge 10 got a render of its own
    t10, _, stamp10, rendered10 = edges[10]
    assert abs(rendered10 - stamp10) < 1_000_000 and rendered10 not in discarded
    assert any(abs(d - t10) < 45_000_000 for d in discarded)
    assert rig.ahead_used >= 6, (rig.ahead_edges, _delivery_delays_ms(rig, edges))


def test_a_client_that_stops_reading_is_dropped_and_the_camera_serves_the_next() -> None:
    """Triggers keep being taken while big frames back up behind a client that reads nothing; once
    64 messages wait, the camera drops that client, and a new one gets frames again."""
    import socket

    from payload_app.sensors import rfp

    big_h, big_w = 600, 800  # 1.4 MB frames: a few fill the socket buffers

    def render(t_mono_ns: int) -> tuple[np.ndarray, np.ndarray, EventArrays]:
        return np.zeros((big_h, big_w, 3), np.uint8), np.zeros((big_h, big_w), np.uint16), EventArrays.empty()

    with CameraRig(render, shape_hw=(big_h, big_w), readout_ms=0.0, render_ahead=False) as rig:
        host, port = rig.urls["rgb"].split(":")[1:]
        stalled = socket.create_connection((host, int(port)), timeout=5.0)
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 65536)
        for k in range(8):  # frames pile up in the sender: the socket is full, nobody reads
            stalled.sendall(rfp.pack(rfp.MsgType.TRIGGER, rfp.TRIGGER.pack(k + 1)))
            time.sleep(0.05)
        for _ in range(200):  # clock requests: the replies queue behind the frames
            stalled.sendall(rfp.pack(rfp.MsgType.CLOCK_REQ, rfp.CLOCK_REQ.pack(time.monotonic_ns())))
        deadline = time.monotonic() + 10.0
        while rig.has_client("rgb") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not rig.has_client("rgb"), "the stalled client was not dropped"
        stalled.close()
        assert len(rig.exposures) >= 8  # every trigger was taken while the frames backed up
        cam = RfpFrameCamera(rig.urls["rgb"], Modality.RGB, NetworkCameraSettings(frame_timeout_ms=5_000.0))
        cam.open()
        try:
            frame = cam.read(time.monotonic_ns())
        finally:
            cam.close()
        assert frame.image.shape == (big_h, big_w, 3)


def test_the_event_camera_streams_the_dvs_events_at_their_own_times() -> None:
    """The window's events keep their times (moved into the camera clock), the already streamed
    time before the cursor is not sent again, and only background noise lies outside the window."""
    rel_us = np.array([-16_000, -5_000, -5_000, 0, 9_999, 16_000], np.int64)
    events = EventArrays(np.array([1, 2, 3, 4, 5, 6], np.uint16), np.array([7, 8, 9, 10, 11, 12], np.uint16),
                         np.array([1, 0, 1, 1, 0, 1], np.uint8), rel_us)
    rig = CameraRig(SlowRender(), shape_hw=(H, W), event_window_ms=33.334, background_hz=0.0)
    centre = 5_000_000
    (x, y, p, t), cursor = rig.event_batch(events, centre, cursor_us=centre - 10_000)
    assert t.tolist() == (centre + rel_us[1:]).tolist()  # the first lies before the cursor
    assert x.tolist() == [2, 3, 4, 5, 6] and y.tolist() == [8, 9, 10, 11, 12] and p.tolist() == [0, 1, 1, 0, 1]
    assert cursor == centre - 16_667 + 33_334 + 2_000  # the window's end plus the tail
    noisy = CameraRig(SlowRender(), shape_hw=(H, W), event_window_ms=20.0, background_hz=50_000.0)
    (x, y, p, t), _ = noisy.event_batch(EventArrays.empty(), centre, cursor_us=centre - 100_000)
    assert len(t) > 1000 and np.all(np.diff(t) >= 0)  # noise from the cursor to past the window, in order
    assert t.min() >= centre - 100_000 and t.max() < centre + 10_000 + 2_000
