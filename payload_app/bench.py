"""``payload-app bench TARGET``: run a benchmark and write its numbers as JSON.

Each stage owns its benchmark function (``run(quick: bool) -> dict``); this module records the
machine (CPU, cores, load average) beside the numbers so results can be compared honestly.
:data:`TARGETS` lists the product's own; other installed packages add targets (or extend one
of the product's under the same name) through the ``payload_app.benches`` entry-point group:
the simulator adds ``pipeline`` and ``world`` and extends ``sensors`` with its world cameras.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

TARGETS: dict[str, str] = {
    "mavlink": "payload_app.mavlink.bench:run",
    "detector": "payload_app.detect.bench:run",
    "track": "payload_app.track.bench:run",
    "sensors": "payload_app.sensors.bench:run",
}
"""The product's benchmarks: name -> ``module:function`` (imported only when run)."""

PLUGIN_GROUP = "payload_app.benches"


def all_targets() -> dict[str, str]:
    """:data:`TARGETS` updated with the installed ``payload_app.benches`` entry points (by name)."""
    targets = dict(TARGETS)
    for ep in entry_points(group=PLUGIN_GROUP):
        targets[ep.name] = ep.value
    return targets

DEFAULT_OUT_DIR = Path("benchmarks/results")


def machine_info() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "load_avg_1m_at_start": os.getloadavg()[0],
        "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["cuda"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    except ImportError:
        pass
    return info


def run_target(name: str, quick: bool) -> dict[str, Any]:
    module_name, func_name = all_targets()[name].split(":")
    func = getattr(importlib.import_module(module_name), func_name)
    machine = machine_info()
    t0 = time.perf_counter()
    results = func(quick=quick)
    machine["load_avg_1m_at_end"] = os.getloadavg()[0]
    return {
        "target": name,
        "quick": quick,
        "machine": machine,
        "wall_s": round(time.perf_counter() - t0, 3),
        "results": results,
    }


def _handle(args: argparse.Namespace) -> int:
    from payload_app.json_output import json_stdout, print_json

    with json_stdout() as stdout:  # a bench's progress lines go to stderr
        doc = run_target(args.target, quick=args.quick)
        out = args.out or DEFAULT_OUT_DIR / f"{args.target}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {out}", file=sys.stderr)
        print_json(doc["results"], stdout, indent=2)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark and write JSON numbers")
    p.add_argument("target", choices=sorted(all_targets()), help="what to measure")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    p.add_argument("--out", type=Path, default=None, help="JSON file (default benchmarks/results/TARGET.json)")
    p.set_defaults(handler=_handle)
