"""Faults injected into the whole SITL mission while it flies (real parts, real UDP on 127.0.0.1).

Each test flies :func:`sitl.faults.fly_with_faults` with a fault script: the autopilot link
going silent, the thermal camera unplugged, garbage flooding the hub. The payload's health is
sampled every 0.5 s (:class:`sitl.faults.HealthSample`); the flight record is read back from
its SQLite file.
"""

from __future__ import annotations

import asyncio
import itertools
import socket
import time
from pathlib import Path
from typing import Any

import pytest

from payload_app.mavlink.dialect import load_dialect
from payload_app.mavlink.health import AutopilotState
from payload_app.mavlink.parser import PacketParser
from payload_app.report.store import read_rows
from payload_app.sensors.camera import CameraError
from payload_app.sensors.pattern_camera import PatternCamera
from payload_app.types import Modality
from sitl.faults import (
    FailingCamera,
    FaultRun,
    GarbageFlooder,
    HealthSample,
    MissionHandles,
    fly_with_faults,
    short_mission_options,
)


# ---- the fault helpers on their own (fast) ----------------------------------------------------
def test_failing_camera_raises_camera_error_while_dead_and_recovers() -> None:
    cam = FailingCamera(PatternCamera(Modality.THERMAL, (64, 48)))
    assert cam.modality == Modality.THERMAL and cam.name == "pattern-thermal"  # the wrapped camera's name
    cam.open()
    assert cam.read(time.monotonic_ns()).image.shape == (48, 64)
    cam.kill(0.3)
    assert cam.dead
    with pytest.raises(CameraError, match="thermal"):
        cam.read(time.monotonic_ns())
    cam.close()
    with pytest.raises(CameraError, match="unplugged"):
        cam.open()
    time.sleep(0.35)
    assert not cam.dead
    cam.open()
    assert cam.read(time.monotonic_ns()).modality == Modality.THERMAL
    assert (cam.failed_reads, cam.failed_opens) == (1, 1)


@pytest.mark.parametrize("seconds", [0.0, -1.0, float("nan"), float("inf")])
def test_failing_camera_rejects_a_bad_outage(seconds: float) -> None:
    cam = FailingCamera(PatternCamera(Modality.RGB, (64, 48)))
    with pytest.raises(ValueError, match="seconds="):
        cam.kill(seconds)


def test_flooder_sends_bounded_garbage_that_a_real_parser_rejects(free_udp_port) -> None:
    port = free_udp_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", port))
    rx.settimeout(1.0)
    parser = PacketParser(load_dialect("payload_app"))
    decoded = received = 0
    with GarbageFlooder(port, rate_hz=2000.0, duration_s=2.0, max_datagrams=300, seed=1) as flooder:
        while received < 300:
            try:
                data = rx.recv(65536)
            except TimeoutError:
                break
            received += 1
            # an unknown message id has no CRC extra to check: the parser passes those on as UNKNOWN_n
            decoded += sum(not m.get_type().startswith("UNKNOWN_") for m in parser.feed(data))
            parser.end_datagram()
        counts = flooder.join(5.0)
    rx.close()
    assert counts.total == 300 == received  # bounded by max_datagrams, all on the loopback
    assert (counts.random_bytes, counts.truncated, counts.bad_crc) == (100, 100, 100)
    c = parser.counters
    assert decoded == 0, "a garbage datagram decoded as a known message"
    assert c.bad_crc >= 100 and c.truncated >= 100 and c.garbage_bytes > 0


def test_flooder_datagrams_are_reproducible() -> None:
    a, b = GarbageFlooder(9, seed=5), GarbageFlooder(9, seed=5)
    assert [a.datagram(i) for i in range(9)] == [b.datagram(i) for i in range(9)]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"host": "10.0.0.1"}, "loopback"),
        ({"host": "localhost-ish"}, "loopback"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"rate_hz": float("nan")}, "rate_hz"),
        ({"duration_s": -1.0}, "duration_s"),
        ({"max_datagrams": 0}, "max_datagrams"),
    ],
)
def test_flooder_rejects_bad_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        GarbageFlooder(14550, **kwargs)


def test_flooder_rejects_a_bad_port() -> None:
    with pytest.raises(ValueError, match="port=0"):
        GarbageFlooder(0)


# ---- faults in the whole mission (slow) -------------------------------------------------------


def _fly(tmp_path: Path, port: int, duration_s: float, script) -> FaultRun:  # type: ignore[no-untyped-def]
    t0 = time.monotonic()
    run = asyncio.run(fly_with_faults(short_mission_options(tmp_path, port, duration_s), script))
    print(f"mission wall time {time.monotonic() - t0:.1f} s; {len(run.samples)} health samples")
    assert run.run_error is None, run.run_error
    return run


def _between(samples: list[HealthSample], t0_s: float, t1_s: float) -> list[HealthSample]:
    return [s for s in samples if t0_s <= s.t_s <= t1_s]


async def _detection_steady(m: MissionHandles) -> None:
    """Wait until detection is on (the ground switches it on at once) and 5 s past its start-up."""
    await m.sleep_until(1.0)
    while not m.service.detector.detection_active():
        await asyncio.sleep(0.2)
    await asyncio.sleep(5.0)


def _thermal_is_back(back: list[Any]) -> None:
    """Thermal is in at least half as many of the frame sets ``back`` (record rows) as the best
    healthy camera's frames, and in at least 3. (Not "most sets whole": on a starved machine any
    late frame is left out of its set, so one CI run on a machine 5x slower had 4 whole sets of 19
    after a thermal outage, while thermal was in more sets than RGB; another had thermal in 8, RGB
    in 12, events in 9.)"""
    seen = {m: sum(bool(r["modalities"] & m) for r in back) for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT)}
    assert seen[Modality.THERMAL] >= max(3.0, 0.5 * max(seen.values())), (seen, [r["modalities"] for r in back])


def _grows(samples: list[HealthSample]) -> None:
    """Rows committed to the flight record never decrease from one sample to the next."""
    for a, b in itertools.pairwise(samples):
        for table, n in a.record_rows.items():
            later = b.record_rows[table]
            assert later >= n, f"{table}: {n} rows at {a.t_s:.1f} s, only {later} at {b.t_s:.1f} s"


@pytest.mark.slow
def test_autopilot_link_lost_for_5_s(tmp_path: Path, free_udp_port) -> None:
    fault: dict[str, float] = {}
    rows_before: dict[str, int] = {}

    async def script(m: MissionHandles) -> None:
        await m.sleep_until(1.0)
        while not m.service.detector.detection_active():  # the pilot's switch-on, then a steady state
            await asyncio.sleep(0.2)
        await asyncio.sleep(4.0)
        rows_before.update((await m.sample()).record_rows)
        fault["t0_ns"], fault["t0_s"] = time.monotonic_ns(), m.elapsed_s()
        m.stub.drop_link(5.0)
        await asyncio.sleep(5.0)
        fault["t1_ns"], fault["t1_s"] = time.monotonic_ns(), m.elapsed_s()

    run = _fly(tmp_path, free_udp_port(), 32.0, script)
    samples, h = run.samples, run.handles
    assert "t1_s" in fault, "the fault script did not get to drop the link"
    t0_s, t1_s = fault["t0_s"], fault["t1_s"]

    # link health: lost during the silence, recovered after it
    events = [e.state for e in h.autopilot_events]
    assert AutopilotState.LOST in events and AutopilotState.RECOVERED in events[events.index(AutopilotState.LOST):]
    assert any(not s.link_connected for s in _between(samples, t0_s, t1_s + 1.0))
    assert samples[-1].link_connected
    assert h.service.link.health().autopilot_losses >= 1

    # the pilot is told, then told again when it is back
    texts = list(h.gcs.statustexts)  # a bounded deque: copy to slice
    assert "Detection degraded: no telemetry" in texts, texts
    assert "Detection active" in texts[texts.index("Detection degraded: no telemetry"):], texts
    assert samples[-1].detection_state == "active"

    # frames keep coming during the outage, recorded without a usable pose
    during = _between(samples, t0_s + 3.5, t1_s)
    assert during and during[-1].frame_sets > during[0].frame_sets, "no frame sets while the link was down"
    rows = read_rows(run.session_db.parent, "frame_sets")
    lost = [r for r in rows if fault["t0_ns"] + 3.5e9 <= r["t_mono_ns"] <= fault["t1_ns"]]
    assert lost, "no frame set recorded while the link was down"
    assert all(r["lat_deg"] is None or r["stale"] == 1 or r["t_boot_ms"] is None for r in lost), lost[:3]
    after = [r for r in rows if r["t_mono_ns"] > fault["t1_ns"] + 3e9]
    assert after and any(r["lat_deg"] is not None and r["stale"] == 0 for r in after)

    # detection resumes with pose: located detections and track reports after the outage
    end = samples[-1]
    at_recovery = min(_between(samples, t1_s, t1_s + 1.0), key=lambda s: s.t_s)
    assert end.detected > at_recovery.detected
    assert end.reports_received > at_recovery.reports_received
    after_seqs = {r["seq"] for r in after}
    located = [d for d in read_rows(run.session_db.parent, "detections")
               if d["frame_seq"] in after_seqs and d["lat_deg"] is not None]
    assert located, "no geolocated detection after the link came back"

    # nothing committed is lost
    _grows(samples)
    final = {t: len(read_rows(run.session_db.parent, t)) for t in samples[-1].record_rows}
    assert rows_before and all(final[t] >= n for t, n in rows_before.items()), (rows_before, final)
    assert all(final[t] >= n for t, n in samples[-1].record_rows.items())
    assert final["frame_sets"] > rows_before["frame_sets"]


@pytest.mark.slow
def test_thermal_camera_dead_for_10_s(tmp_path: Path, free_udp_port) -> None:
    fault: dict[str, float] = {}

    async def script(m: MissionHandles) -> None:
        await _detection_steady(m)
        fault["t0_ns"], fault["t0_s"] = time.monotonic_ns(), m.elapsed_s()
        m.camera(Modality.THERMAL).kill(10.0)
        await asyncio.sleep(10.0)
        fault["t1_ns"], fault["t1_s"] = time.monotonic_ns(), m.elapsed_s()

    run = _fly(tmp_path, free_udp_port(), 34.0, script)
    samples, h = run.samples, run.handles
    assert "t1_s" in fault, "the fault script did not get to kill the camera"
    t0_s, t1_s = fault["t0_s"], fault["t1_s"]
    thermal = h.camera(Modality.THERMAL)
    assert thermal.failed_reads + thermal.failed_opens >= 1

    # camera health: disconnected during the outage, connected again after it
    during = _between(samples, t0_s + 1.0, t1_s)
    assert during and all(not s.cameras_connected["thermal"] for s in during)
    assert all(s.cameras_connected["rgb"] and s.cameras_connected["event"] for s in during)
    assert samples[-1].cameras_connected["thermal"]
    assert h.service.frames.health().all_connected

    # frame sets degraded (thermal bit missing) during the outage, whole again after it
    rows = read_rows(run.session_db.parent, "frame_sets")
    out = [r for r in rows if fault["t0_ns"] + 1e9 <= r["t_mono_ns"] <= fault["t1_ns"]]
    assert len(out) >= 3, "too few frame sets during the outage"
    assert not any(r["modalities"] & Modality.THERMAL for r in out), [r["modalities"] for r in out]
    # a set may also lack a late RGB/event frame (renderer starved of CPU), but most carry them
    others = [r for r in out if r["modalities"] & (Modality.RGB | Modality.EVENT)]
    assert len(others) >= len(out) // 2, [r["modalities"] for r in out]
    _thermal_is_back([r for r in rows if r["t_mono_ns"] > fault["t1_ns"] + 3e9])
    assert during[-1].degraded_sets > during[0].degraded_sets

    # the pilot is told; detection continues on RGB + event meanwhile and recovers
    texts = list(h.gcs.statustexts)  # a bounded deque: copy to slice
    assert "Detection degraded: no thermal" in texts, texts
    assert "Detection active" in texts[texts.index("Detection degraded: no thermal"):], texts
    assert during[-1].detected > during[0].detected, "the detector stopped while the thermal camera was dead"
    dets = read_rows(run.session_db.parent, "detections")
    out_seqs = {r["seq"] for r in out}
    assert any(d["frame_seq"] in out_seqs and not d["modalities"] & Modality.THERMAL for d in dets)
    assert samples[-1].detection_state == "active"
    assert samples[-1].detected > during[-1].detected
    _grows(samples)


@pytest.mark.slow
def test_rain_washes_the_thermal_camera_out_for_10_s(tmp_path: Path, free_udp_port) -> None:
    """Rain (a wash-out of 0.98 on the live world) for 10 s: the thermal camera stays connected and
    its frames are recorded, but config/sitl.toml's AGC gate (3 K) masks them, the pilot hears
    "Detection degraded: no thermal", detection goes on with RGB and events and recovers after."""
    fault: dict[str, float] = {}

    async def script(m: MissionHandles) -> None:
        await _detection_steady(m)
        fault["t0_ns"], fault["t0_s"] = time.monotonic_ns(), m.elapsed_s()
        m.scene.thermal_washout = 0.98
        await asyncio.sleep(10.0)
        m.scene.thermal_washout = 0.0
        fault["t1_ns"], fault["t1_s"] = time.monotonic_ns(), m.elapsed_s()

    run = _fly(tmp_path, free_udp_port(), 30.0, script)
    samples, h = run.samples, run.handles
    assert "t1_s" in fault, "the fault script did not get to make it rain"
    during = _between(samples, fault["t0_s"] + 2.0, fault["t1_s"])
    assert during and all(s.cameras_connected["thermal"] for s in during)  # connected throughout

    rows = read_rows(run.session_db.parent, "frame_sets")
    # frames rendered in the rain: the sim renders a trigger's frame when a camera first asks for
    # it, up to ~1.5 s after the trigger on a starved machine, so a frame exposed (triggered) just
    # before the rain began or ended may be rendered after it: 2 s margins
    wet = [r for r in rows if fault["t0_ns"] + 2e9 <= r["t_mono_ns"] <= fault["t1_ns"] - 2e9]
    assert len(wet) >= 3, "too few frame sets in the rain"
    assert not any(r["modalities"] & Modality.THERMAL for r in wet), [
        (round((r["t_mono_ns"] - fault["t0_ns"]) / 1e9, 2), r["modalities"]) for r in wet]
    assert any(r["modalities"] & (Modality.RGB | Modality.EVENT) for r in wet)
    _thermal_is_back([r for r in rows if r["t_mono_ns"] > fault["t1_ns"] + 3e9])

    texts = list(h.gcs.statustexts)
    assert "Detection degraded: no thermal" in texts, texts
    assert "Detection active" in texts[texts.index("Detection degraded: no thermal"):], texts
    assert during[-1].detected > during[0].detected, "the detector stopped in the rain"
    assert samples[-1].detection_state == "active"
    _grows(samples)


FLOOD_RATE_HZ = 1000.0


@pytest.mark.slow
def test_garbage_flood_of_1000_datagrams_per_s(tmp_path: Path, free_udp_port) -> None:
    """5 s of 1,000 garbage datagrams a second into the hub (the router the payload hangs on): none
    is decoded, each bad-CRC frame is counted (by the parser or, on a full buffer, by the kernel),
    heartbeats, reports and frames go on, and the autopilot link holds wherever the payload kept up."""
    port = free_udp_port()
    fault: dict[str, object] = {"max_backlog_s": 0.0}

    async def watch_backlog(m: MissionHandles, flooder: GarbageFlooder, before: HealthSample) -> None:
        """How far the payload's reading fell behind the flood, in seconds of bad-CRC frames sent but
        neither parsed nor dropped yet (this task runs on the link's loop, between its reads). A
        random-bytes datagram that happens to parse as a bad-CRC frame adds to the parsed count
        (about 4 %), so this slightly understates the backlog."""
        per_s = FLOOD_RATE_HZ / 3  # one datagram in three is a bad-CRC frame
        while True:
            h = m.service.link.health()
            dropped = h.rx_overflows - before.rx_overflows + m.hub.kernel_drops - before.hub_drops
            unread = flooder.counts.bad_crc - (h.bad_crc - before.bad_crc) - dropped
            fault["max_backlog_s"] = max(float(fault["max_backlog_s"]), unread / per_s)  # type: ignore[arg-type]
            await asyncio.sleep(0.25)

    async def script(m: MissionHandles) -> None:
        await m.sleep_until(1.0)
        while not m.service.detector.detection_active():
            await asyncio.sleep(0.2)
        await asyncio.sleep(3.0)
        before = fault["before"] = await m.sample()
        flooder = GarbageFlooder(port, rate_hz=FLOOD_RATE_HZ, duration_s=5.0, max_datagrams=5000, seed=3).start()
        watcher = asyncio.create_task(watch_backlog(m, flooder, before))
        counts = await asyncio.to_thread(flooder.join, 15.0)
        await asyncio.sleep(1.0)  # the backlog, if any, shows its peak after the last send
        watcher.cancel()
        fault["counts"] = counts
        fault["after"] = await m.sample()

    run = _fly(tmp_path, port, 28.0, script)
    samples, h = run.samples, run.handles
    assert "after" in fault, "the fault script did not finish the flood"
    before, after, counts = fault["before"], fault["after"], fault["counts"]
    assert isinstance(before, HealthSample) and isinstance(after, HealthSample)
    end = samples[-1]
    overflows = end.rx_overflows - before.rx_overflows + end.hub_drops - before.hub_drops
    backlog_s = float(fault["max_backlog_s"])  # type: ignore[arg-type]
    print(f"flood: {counts}; payload link bad_crc +{end.bad_crc - before.bad_crc}, garbage bytes "
          f"+{end.garbage_bytes - before.garbage_bytes}, truncated +{end.truncated - before.truncated}, "
          f"kernel drops +{overflows} (hub +{end.hub_drops - before.hub_drops}); "
          f"reading fell {backlog_s:.2f} s behind at most")
    assert counts.total >= 4000 and counts.send_errors == 0  # type: ignore[attr-defined]

    # the payload's link counted the garbage and decoded none of it; what the kernel dropped on a
    # full receive buffer (4 MiB at the hub and the payload: seconds of this flood) is counted
    # too, so none is lost unseen
    assert end.bad_crc - before.bad_crc + overflows >= counts.bad_crc  # type: ignore[attr-defined]
    assert end.garbage_bytes - before.garbage_bytes > 10_000
    assert h.service.link.health().bad_crc >= end.bad_crc

    # heartbeats and reports went on during and after the flood
    # 5 components at 1 Hz; a machine 5x slower than the usual CI one served 2.2 a second (2026-12-24)
    assert after.gcs_heartbeats - before.gcs_heartbeats >= 1.5 * (after.t_s - before.t_s)
    assert after.reports_received > before.reports_received
    assert after.frame_sets > before.frame_sets
    # the autopilot's heartbeats wait behind the unread garbage: read at a fraction r of the
    # flood's rate they parse 1/r seconds apart, and after its 5 s the reading is 5 (1 - r) s
    # behind. At r >= 1/2 (at most 2.5 s behind) they come at most 2 s apart, under the 3 s loss
    # timeout, so the link must never drop, unless the kernel dropped datagrams (heartbeats among
    # them). A host too starved for that (a CI run on a shared 2-core machine) may see the link
    # drop while the backlog drains, and it must be back by the end.
    flood = _between(samples, before.t_s, after.t_s)
    if backlog_s <= 2.5 and overflows == 0:
        assert all(s.link_connected for s in flood), [(round(s.t_s, 1), s.link_connected) for s in flood]
    assert end.link_connected and end.detection_state == "active"
    assert end.reports_received > after.reports_received and end.gcs_heartbeats > after.gcs_heartbeats
    _grows(samples)
