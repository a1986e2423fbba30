"""The deployed pipeline (``sitl run`` as separate processes), measured quiet and with a competing
CPU-bound process pinned to one core: ``payload-app bench pipeline`` (``benchmarks/results/
pipeline.json``) and ``payload-app sitl bench`` (the same cases, its own duration/rate/output).

For each case it flies the demo mission through :func:`sitl.launcher.launch` and reports the
sustained frame-set rate (frame sets the payload processed per second of flight), the drops
(frame sets superseded by newer ones, never queued), trigger-to-report latency (median, p95),
the detector's own inference times and the per-stage breakdown the payload writes into its
session manifest (:mod:`payload_app.stage_timing`), and the payload process's CPU seconds,
against the issue's targets: p95 <= detector median + 100 ms quiet, <= 3 x detector median
with the hog. The hog (:func:`start_hog`) is ``python -c 'while True: pass'`` pinned with
``os.sched_setaffinity`` to core 0.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

HOG_CORE = 0


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _free_tcp_base() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1]) % 20000 + 30000


def start_hog(core: int = HOG_CORE) -> subprocess.Popen[bytes]:
    """A one-core CPU-bound process pinned to ``core`` (kill it when done)."""
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        os.sched_setaffinity(hog.pid, {core})
    except OSError:
        hog.kill()
        hog.wait()
        raise
    return hog


def latency_target_ms(detector_median_ms: float, hog: bool) -> float:
    """The issue's bound on p95 trigger-to-report latency: 3 x detector median with the hog, else median + 100 ms."""
    return 3.0 * detector_median_ms if hog else detector_median_ms + 100.0


def case_result(metrics: Mapping[str, Any], manifest: Mapping[str, Any], *, hog: bool, duration_s: float,
                rate_hz: float | None) -> dict[str, Any]:
    """One case's numbers from the launcher's metrics and the payload's session manifest."""
    lat = metrics["trigger_to_report_latency_ms"]
    detector = manifest.get("detector") or {}
    det = (detector.get("wall_ms") or {}).get("median") or manifest.get("detector_median_ms")
    processed = int(manifest.get("pipeline", {}).get("detected", 0))
    cpu_s = manifest.get("process_cpu_s")
    profile_rate_hz = manifest.get("config", {}).get("sensors", {}).get("trigger", {}).get("rate_hz")
    out: dict[str, Any] = {
        "hog": hog, "trigger_rate_hz": rate_hz or profile_rate_hz, "duration_s": duration_s,
        "frame_sets": metrics["frame_sets"], "frames_dropped": metrics["frames_dropped"],
        "processed": processed, "processed_rate_hz": round(processed / duration_s, 2),
        "latency_ms": lat, "detector_median_ms": det, "detector": detector,
        "stages_ms": manifest.get("stages_ms"), "payload_process_cpu_s": cpu_s,
        "payload_thread_cpu_s": manifest.get("thread_cpu_s"), "gc_pauses_ms": manifest.get("gc_pauses_ms"),
        "frame_to_pose_ms": metrics.get("frame_to_pose_ms"), "render_ahead": metrics.get("render_ahead"),
        "sim_cpu_s": metrics.get("sim_cpu_s"), "errors": metrics["errors"],
    }
    if det is not None and lat.get("p95") is not None:
        out["latency_target_ms"] = round(latency_target_ms(det, hog), 1)
        out["latency_target_met"] = lat["p95"] <= out["latency_target_ms"]
    return out


def fly_case(duration_s: float, rate_hz: float | None, hog: bool,
             overrides: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Fly one case (``rate_hz`` None: the profile's trigger rate) and return :func:`case_result`."""
    from sitl.launcher import launch  # heavy (the ground tool, the mission's scoring)
    from sitl.mission import MissionOptions

    env = dict(overrides or {})
    if rate_hz is not None:
        env["PAYLOAD_SENSORS__TRIGGER__RATE_HZ"] = str(rate_hz)
    with tempfile.TemporaryDirectory(prefix="bench-deployed-") as tmp:
        opts = MissionOptions(out_dir=Path(tmp), duration_s=duration_s, hub_port=_free_udp_port(),
                              config_overrides=env, progress_every_s=10.0,
                              use_mission_file=False)  # detection on from the start
        load_before = os.getloadavg()[0]
        hog_proc = start_hog() if hog else None
        try:
            metrics = asyncio.run(launch(opts, camera_port=_free_tcp_base()))
        finally:
            if hog_proc is not None:
                hog_proc.kill()
                hog_proc.wait()
        manifest = json.loads((Path(metrics["session_db"]).parent / "manifest.json").read_text())
    out = case_result(metrics, manifest, hog=hog, duration_s=duration_s, rate_hz=rate_hz)
    out["load_avg_1m_before"] = round(load_before, 2)
    out["load_avg_1m_after"] = round(os.getloadavg()[0], 2)
    if overrides:
        out["overrides"] = dict(overrides)
    return out


def run_cases(duration_s: float, rate_hz: float | None, hogs: Sequence[bool] = (False, True),
              overrides: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Every case in ``hogs`` order; a case that fails is recorded with its error, not lost."""
    cases = []
    for hog in hogs:
        try:
            case = fly_case(duration_s, rate_hz, hog=hog, overrides=overrides)
        except (OSError, RuntimeError) as exc:  # one case failing must not lose the other
            case = {"hog": hog, "error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps(case), file=sys.stderr, flush=True)
        cases.append(case)
    return {"cpu_count": os.cpu_count(), "hog_core": HOG_CORE, "cases": cases}


def pipeline(quick: bool) -> dict[str, Any]:
    """``payload-app bench pipeline``: both cases at the profile's trigger rate (40 s each quick, 90 s full)."""
    return run_cases(40.0 if quick else 90.0, None)


def run_bench(args: argparse.Namespace) -> int:
    overrides = dict(kv.split("=", 1) for kv in args.set)
    doc = run_cases(args.duration, args.rate, (False,) if args.quiet_only else (False, True), overrides)
    doc["load_avg_1m"] = os.getloadavg()[0]
    text = json.dumps(doc, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


def _override(text: str) -> str:
    if "=" not in text or not text.startswith("PAYLOAD_"):
        raise argparse.ArgumentTypeError(f"expected PAYLOAD_SECTION__KEY=VALUE, got {text!r}")
    return text


def add_bench_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("bench", help="the deployed pipeline (separate processes), quiet and with a one-core CPU hog")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of flight per case (default 60)")
    p.add_argument("--rate", type=float, default=None, help="trigger rate, Hz (default: the profile's)")
    p.add_argument("--quiet-only", action="store_true", help="skip the case with the CPU hog")
    p.add_argument("--set", action="append", default=[], type=_override, metavar="PAYLOAD_SECTION__KEY=VALUE",
                   help="payload config override for every case (repeatable), e.g. PAYLOAD_DETECTOR__THREADS=1")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    p.set_defaults(handler=run_bench)
