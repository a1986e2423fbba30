"""``payload-app bench pipeline``: the whole payload under SITL, measured.

Flies the demo mission (:func:`sitl.mission.fly`) with the detector at its fastest CPU
configuration and reports trigger-to-report latency (median, p95; trigger instant to the
tracks handed to the MAVLink reporter), the sustained frame-set rate, the process's CPU share
(of all cores) and its peak RSS. Everything (world renderer, stub, ground tool) runs in the
measured process, so CPU and RSS are upper bounds for the payload alone.
"""

from __future__ import annotations

import asyncio
import os
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

FASTEST_CPU_DETECTOR = {
    "PAYLOAD_DETECTOR__PROPOSALS": "50",
    "PAYLOAD_DETECTOR__PRE_NMS_PROPOSALS": "200",
}
"""Runtime overrides: fewer RPN proposals (vehicles per frame are far fewer than 50)."""


def run(quick: bool) -> dict[str, Any]:
    from sitl.mission import MissionOptions, fly

    duration_s = 30.0 if quick else 90.0
    with tempfile.TemporaryDirectory(prefix="bench-pipeline-") as tmp:
        cpu0 = time.process_time()
        t0 = time.monotonic()
        opts = MissionOptions(out_dir=Path(tmp), duration_s=duration_s, hub_port=_free_port(),
                              config_overrides=FASTEST_CPU_DETECTOR, progress_every_s=10.0)
        metrics = asyncio.run(fly(opts)).metrics
        wall_s = time.monotonic() - t0
        cpu_s = time.process_time() - cpu0
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {
        "duration_s": duration_s,
        "trigger_to_report_latency_ms": metrics["trigger_to_report_latency_ms"],
        "frame_sets": metrics["frame_sets"],
        "frame_set_rate_hz": metrics["frame_sets"] / duration_s,
        "frames_dropped": metrics["frames_dropped"],
        "cpu_share_of_all_cores": cpu_s / wall_s / (os.cpu_count() or 1),
        "peak_rss_mb": peak_rss_mb,
        "vehicles_reported": metrics["vehicles_reported"],
        "detector_overrides": FASTEST_CPU_DETECTOR,
    }


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
