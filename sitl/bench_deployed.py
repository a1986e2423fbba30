"""``payload-app sitl bench``: the deployed pipeline (``sitl run`` as separate processes), measured
quiet and with a competing CPU-bound process pinned to one core.

For each case it flies the demo mission through :func:`sitl.launcher.launch` and reports the
sustained frame-set rate (frame sets the payload processed per second of flight), the drops
(frame sets superseded by newer ones, never queued), trigger-to-report latency (median, p95)
and the detector's median time, against the issue's targets: p95 <= detector median + 100 ms
quiet, <= 3 x detector median with the hog. The hog is ``python -c 'while True: pass'`` pinned
with ``os.sched_setaffinity`` to core 0.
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
from pathlib import Path
from typing import Any


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _free_tcp_base() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1]) % 20000 + 30000


def start_hog(core: int = 0) -> subprocess.Popen[bytes]:
    """A one-core CPU-bound process pinned to ``core``."""
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    os.sched_setaffinity(hog.pid, {core})
    return hog


def fly_case(duration_s: float, rate_hz: float, hog: bool) -> dict[str, Any]:
    from sitl.launcher import launch  # heavy (the ground tool, the mission's scoring)
    from sitl.mission import MissionOptions

    with tempfile.TemporaryDirectory(prefix="bench-deployed-") as tmp:
        opts = MissionOptions(out_dir=Path(tmp), duration_s=duration_s, hub_port=_free_udp_port(),
                              config_overrides={"PAYLOAD_SENSORS__TRIGGER__RATE_HZ": str(rate_hz)},
                              progress_every_s=10.0, use_mission_file=False)  # detection on from the start
        hog_proc = start_hog() if hog else None
        try:
            metrics = asyncio.run(launch(opts, camera_port=_free_tcp_base()))
        finally:
            if hog_proc is not None:
                hog_proc.kill()
                hog_proc.wait()
        manifest = json.loads((Path(metrics["session_db"]).parent / "manifest.json").read_text())
    lat = metrics["trigger_to_report_latency_ms"]
    det = manifest.get("detector_median_ms")
    processed = int(manifest.get("pipeline", {}).get("detected", 0))
    out = {
        "hog": hog, "trigger_rate_hz": rate_hz, "duration_s": duration_s,
        "frame_sets": metrics["frame_sets"], "frames_dropped": metrics["frames_dropped"],
        "processed_rate_hz": processed / duration_s,
        "latency_ms": lat, "detector_median_ms": det,
        "frame_to_pose_ms": metrics.get("frame_to_pose_ms"), "errors": metrics["errors"],
    }
    if det is not None and lat.get("p95") is not None:
        bound = 3.0 * det if hog else det + 100.0
        out["latency_target_ms"] = bound
        out["latency_target_met"] = lat["p95"] <= bound
    return out


def run_bench(args: argparse.Namespace) -> int:
    cases = []
    for hog in (False,) if args.quiet_only else (False, True):
        try:
            case = fly_case(args.duration, args.rate, hog=hog)
        except (OSError, RuntimeError) as exc:  # one case failing must not lose the other
            case = {"hog": hog, "error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps(case), file=sys.stderr, flush=True)
        cases.append(case)
    text = json.dumps({"cpu_count": os.cpu_count(), "load_avg_1m": os.getloadavg()[0], "cases": cases}, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


def add_bench_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("bench", help="the deployed pipeline (separate processes), quiet and with a one-core CPU hog")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of flight per case (default 60)")
    p.add_argument("--rate", type=float, default=2.0, help="trigger rate, Hz (default 2)")
    p.add_argument("--quiet-only", action="store_true", help="skip the case with the CPU hog")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    p.set_defaults(handler=run_bench)
