"""Handler of ``payload-app calibrate boresight`` (registered by :mod:`payload_app.sensors.cli`)."""

from __future__ import annotations

import argparse
import json
import sys

EXIT_BAD_INPUT = 2


def calibrate_boresight_command(args: argparse.Namespace) -> int:
    """Estimate, print the JSON and write it to ``--out``; exit 2 for a bad record or profile."""
    from payload_app.config import ConfigError, load_config
    from payload_app.geo.boresight import BoresightError, calibrate_boresight

    if args.record is None:
        print("calibrate boresight: --record SESSION_DIR is required", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        estimate = calibrate_boresight(args.record, cfg.geo)
    except BoresightError as exc:
        print(f"calibrate boresight: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    doc = estimate.to_json()
    text = json.dumps(doc, indent=2)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", encoding="utf-8")
    except OSError as exc:
        print(f"calibrate boresight: cannot write {args.out}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(text)
    print(f"wrote {args.out}; apply it with geo.boresight_file = \"{args.out}\" "
          f"(or PAYLOAD_GEO__BORESIGHT_FILE)", file=sys.stderr)
    return 0
