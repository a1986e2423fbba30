"""``payload-app eval-track --run DIR``: score a SITL run's reports against its ground truth."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _eval_track(args: argparse.Namespace) -> int:
    from payload_app.json_output import json_stdout
    from payload_app.track.evaluate import evaluate_run_dir, format_table
    from payload_app.track.run_files import EvalInputError

    try:
        with json_stdout():  # nothing but the report (or the JSON) on stdout
            metrics = evaluate_run_dir(args.run, hold_s=args.hold_s, sim_zero_m=args.sim_zero_m, gate_m=args.gate_m)
    except EvalInputError as exc:
        print(f"eval-track: {exc}", file=sys.stderr)
        return 2
    written = f"wrote {args.run / 'metrics_track.json'} and {args.run / 'track_eval.png'}"
    if args.json:  # stdout is the JSON alone; the table and the note go to stderr
        print(format_table(metrics), file=sys.stderr)
        print(written, file=sys.stderr)
        print(json.dumps(metrics, indent=2))
        return 0
    print(format_table(metrics))
    print(written)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval-track",
        help="score a SITL run: for observed and coasting reports apart CEP50/R95, precision@5 m, h_acc "
        "calibration, recall, purity; MOTA, IDF1, HOTA (+ perfect-identity ceiling)",
        description="Reads DIR/truth.geojson (vehicles with 'visible'; without it, visible), DIR/reports.geojson "
        "(and DIR/detections.geojson if present); writes DIR/metrics_track.json and DIR/track_eval.png. "
        "Definitions: payload_app/track/evaluate.py.",
    )
    p.add_argument("--run", type=Path, required=True, metavar="DIR", help="run directory")
    p.add_argument("--hold-s", type=float, default=1.0, help="a report shows its track for this long (s)")
    p.add_argument("--sim-zero-m", type=float, default=5.0, help="distance of zero similarity (m)")
    p.add_argument("--gate-m", type=float, default=10.0, help="farther points are false alarms for CEP (m)")
    p.add_argument("--json", action="store_true", help="print all metrics as JSON on stdout (the table on stderr)")
    p.set_defaults(handler=_eval_track)
