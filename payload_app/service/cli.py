"""Service commands: ``run`` (the payload service), ``check-config`` and ``reprocess`` (a flight record again)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from payload_app.config import PayloadConfig

EXIT_CONFIG = 2
"""Exit status for an invalid configuration (systemd: do not restart in a loop on it)."""


def load_or_report(path: Path | None) -> PayloadConfig | None:
    """Load a profile; on problems print one line each to stderr and return None."""
    from payload_app.config import ConfigError, load_config

    try:
        return load_config(path)
    except ConfigError as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return None


def _check_config(args: argparse.Namespace) -> int:
    worst = 0
    for path in args.files:
        cfg = load_or_report(path)
        if cfg is None:
            worst = EXIT_CONFIG
        elif not args.quiet:
            print(f"{path}: ok (profile {cfg.service.profile!r})")
    return worst


def _run(args: argparse.Namespace) -> int:
    cfg = load_or_report(args.config)
    if cfg is None:
        print("payload-app: refusing to start with an invalid configuration", file=sys.stderr)
        return EXIT_CONFIG
    from payload_app.service.payload_service import run_service

    return run_service(cfg, config_path=args.config, duration_s=args.duration)


def _reprocess(args: argparse.Namespace) -> int:
    """Exit 0 done, 2 for a bad record, profile or boresight file (nothing written)."""
    import json

    from payload_app.service.reprocess import ReprocessError, reprocess_record

    try:
        summary = reprocess_record(args.record, args.out, boresight_file=args.boresight, profile=args.config)
    except ReprocessError as exc:
        print(f"reprocess: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except OSError as exc:
        print(f"reprocess: cannot write {args.out}: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    print(json.dumps(summary, indent=1))
    states = ", ".join(f"{k} {v}" for k, v in sorted(summary["track_reports"].items())) or "none"
    print(f"reprocess: {summary['processed']} of {summary['frame_sets']} frame sets with detection, "
          f"{summary['detections']} detections ({summary['rejected']} not located); track reports: {states}; "
          f"wrote {summary['reports_geojson']}", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from payload_app.service import install

    install.register(sub)
    p = sub.add_parser("check-config", help="validate configuration files (exit 0 valid, 2 invalid)")
    p.add_argument("files", nargs="+", type=Path, metavar="FILE")
    p.add_argument("-q", "--quiet", action="store_true", help="print problems only")
    p.set_defaults(handler=_check_config)

    p = sub.add_parser("run", help="run the payload service")
    p.add_argument("--config", type=Path, default=None, help="profile TOML (default: built-in defaults)")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds (tests, demos)")
    p.set_defaults(handler=_run)

    p = sub.add_parser(
        "reprocess", help="a flight record's detections through geolocation, tracking and reports again "
        "(e.g. with a boresight calibration from the same flight)",
        description="reprocess --record SESSION_DIR --out DIR [--boresight FILE] [--config PROFILE]: run the "
        "recorded detections of every frame set the flight ran detection on through the production pipeline "
        "(geolocation, tracker, report budget, MAVLink encoding) and write DIR/reports.geojson (the ground "
        "tool's form; score it with eval-track) and DIR/reprocess.json. Definitions: "
        "payload_app/service/reprocess.py.")
    p.add_argument("--record", type=Path, required=True, metavar="SESSION_DIR",
                   help="a flight record's session directory (STATE_DIR/sessions/<session>)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument("--boresight", type=Path, default=None, metavar="FILE",
                   help="apply this 'calibrate boresight' file (default: the values the flight used)")
    p.add_argument("--config", type=Path, default=None, metavar="PROFILE",
                   help="use this profile's [geo], [tracker], [report] and [link] (default: the ones the record "
                   "was flown with, from its manifest)")
    p.set_defaults(handler=_reprocess)
