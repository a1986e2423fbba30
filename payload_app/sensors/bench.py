"""``payload-app bench sensors``: assembly cost, event binning throughput, sustained 30 Hz.

Sources: generated frames (:class:`~payload_app.sensors.pattern_camera.PatternCamera`) at the
paper's native sizes (RGB 1920x1080, thermal 640x512 Y16, event 640x480) warped with the
example calibration of the paper's payload (distortion + homographies), and at the common
plane size with identity calibration; then, when the simulator runs this bench
(``sitl.bench.sensors``, the installed ``sensors`` target), the SITL world cameras, whose
renderer, not the sensor stage, bounds the rate on a small CPU. This module imports no ``sitl``.
"""

from __future__ import annotations

import asyncio
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.sensors.agc import ThermalAgc
from payload_app.sensors.assemble import Assembler
from payload_app.sensors.calibration import RigCalibration, identity_rig, load_calibration
from payload_app.sensors.camera import Camera, RawFrame
from payload_app.sensors.events import EventArrays, EventWindow, bin_polarity
from payload_app.sensors.pattern_camera import PatternCamera
from payload_app.sensors.settings import CaptureSettings, TriggerSettings
from payload_app.sensors.source import FrameSource
from payload_app.sensors.trigger import TriggerScheduler
from payload_app.types import Modality

PAPER_CALIBRATION = Path(__file__).resolve().parents[2] / "config/calibration/paper_payload.example.toml"
PAPER_SIZES = {Modality.RGB: (1920, 1080), Modality.THERMAL: (640, 512), Modality.EVENT: (640, 480)}


def _cameras(rig: RigCalibration) -> list[Camera]:
    cams: list[Camera] = []
    for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT):
        cal = rig.for_modality(m)
        assert cal is not None
        cams.append(PatternCamera(m, cal.size_wh))
    return cams


def _frames(rig: RigCalibration) -> dict[Modality, RawFrame]:
    frames = {}
    for cam in _cameras(rig):
        cam.open()
        frames[cam.modality] = cam.read(time.monotonic_ns())
    return frames


def bench_assembly(rig: RigCalibration, repeats: int) -> dict[str, float]:
    asm = Assembler(rig, ThermalAgc())
    frames = _frames(rig)
    asm.assemble(frames, seq=0, t_mono_ns=0)  # warm-up
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        asm.assemble(frames, seq=i, t_mono_ns=i)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": round(statistics.median(times), 3), "p95_ms": round(float(np.percentile(times, 95)), 3)}


def bench_binning(n_events: int, windows: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    span_us = 33_300 * windows
    t = np.sort(rng.integers(0, span_us, n_events)).astype(np.int64)
    ev = EventArrays(
        rng.integers(0, 640, n_events).astype(np.uint16),
        rng.integers(0, 480, n_events).astype(np.uint16),
        rng.integers(0, 2, n_events).astype(np.uint8),
        t,
    )
    t0 = time.perf_counter()
    for k in range(windows):
        bin_polarity(ev.select(EventWindow.centred(16_650 + 33_300 * k, 33_300)), (480, 640))
    dt = time.perf_counter() - t0
    return {
        "events": n_events,
        "events_per_window": n_events // windows,
        "events_per_s": round(n_events / dt),
        "ms_per_window": round(dt / windows * 1e3, 3),
    }


async def _sustain(
    rig: RigCalibration,
    seconds: float,
    rate_hz: float,
    cameras: list[Camera] | None = None,
    frame_timeout_ms: float = 80.0,
) -> dict[str, Any]:
    trigger = TriggerScheduler(TriggerSettings(rate_hz=rate_hz))
    settings = CaptureSettings(frame_timeout_ms=frame_timeout_ms)
    latencies_ms: list[float] = []
    n = 0
    cams = cameras if cameras is not None else _cameras(rig)
    async with FrameSource(cams, trigger, Assembler(rig), settings) as source:
        t_end = time.monotonic() + seconds
        t_start = time.monotonic()
        async for fs in source:
            latencies_ms.append((time.monotonic_ns() - fs.t_mono_ns) / 1e6)
            n += 1
            if time.monotonic() >= t_end:
                break
        elapsed = time.monotonic() - t_start
        health = source.health()
    return {
        "target_hz": rate_hz,
        "achieved_hz": round(n / elapsed, 2),
        "frame_sets": n,
        "degraded_sets": health.degraded_sets,
        "dropped_sets": health.dropped_sets,
        "triggers_missed": health.triggers_missed,
        "camera_drops": {c.name: c.drops for c in health.cameras},
        "latency_trigger_to_set_ms_p50": round(statistics.median(latencies_ms), 2),
        "latency_trigger_to_set_ms_p95": round(float(np.percentile(latencies_ms, 95)), 2),
        "sustained_without_drops": health.degraded_sets == 0
        and health.dropped_sets == 0
        and health.triggers_missed == 0
        and n / elapsed >= 0.97 * rate_hz,
    }


WorldCameras = Callable[[], list[Camera]]
"""Builds a fresh set of cameras of a rendered world (the simulator passes its own; see ``sitl.bench``)."""


def bench_world_cameras(build: WorldCameras, seconds: float) -> dict[str, Any]:
    """Sustained rate with cameras whose renderer, not the sensor stage, bounds the rate."""
    t0 = time.perf_counter()
    cams = build()
    build_s = time.perf_counter() - t0
    rig = identity_rig()
    at_30 = asyncio.run(_sustain(rig, seconds, 30.0, cams))
    at_5 = asyncio.run(_sustain(rig, seconds, 5.0, build(), frame_timeout_ms=400.0))
    return {"world_build_s": round(build_s, 2), "at_30hz_timeout_80ms": at_30, "at_5hz_timeout_400ms": at_5}


def run(quick: bool, world_cameras: WorldCameras | None = None) -> dict[str, Any]:
    """The sensor stage's numbers; with ``world_cameras`` also the sustained rate with them."""
    paper = load_calibration(PAPER_CALIBRATION)
    sitl = identity_rig()
    repeats = 20 if quick else 200
    seconds = 3.0 if quick else 15.0
    results: dict[str, Any] = {
        "source": "generated frames (PatternCamera)" + ("; sitl_world: world cameras" if world_cameras else ""),
        "assembly_identity_391x301": bench_assembly(sitl, repeats),
        "assembly_paper_native_sizes": bench_assembly(paper, repeats),
        "event_binning_vga_33ms": bench_binning(200_000 if quick else 2_000_000, 10 if quick else 50),
        "sustain_30hz_identity": asyncio.run(_sustain(sitl, seconds, 30.0)),
        "sustain_30hz_paper_sizes": asyncio.run(_sustain(paper, seconds, 30.0)),
    }
    if world_cameras is not None:
        results["sitl_world"] = bench_world_cameras(world_cameras, seconds)
    return results
