"""Handler of ``payload-app calibrate boresight`` (registered by :mod:`payload_app.sensors.cli`)."""

from __future__ import annotations

import argparse
import json
import sys

EXIT_BAD_INPUT = 2
EXIT_REFUSED = 3
"""The record was read but the calibration did not improve the held-out scatter: nothing written."""


def calibrate_boresight_command(args: argparse.Namespace) -> int:
    """Estimate, print the JSON and write it to ``--out``; exit 2 for a bad record or profile, 3 when
    the calibration is refused (cross-validation), writing nothing.

    The camera model is the record's own (the ``[geo]`` it was flown with, from its manifest, so its
    terrain file too) unless ``--config`` names a profile."""
    from payload_app.config import ConfigError, load_config
    from payload_app.geo.boresight import BoresightRefused, calibrate_boresight
    from payload_app.geo.boresight_data import BoresightError, record_geo_settings

    if args.record is None:
        print("calibrate boresight: --record SESSION_DIR is required", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        geo = None if args.config is not None else record_geo_settings(args.record)
        if geo is None:
            geo = load_config(args.config).geo
        else:
            print(f"calibrate boresight: using the [geo] settings the record was flown with "
                  f"({args.record}/manifest.json; --config PROFILE to override)", file=sys.stderr)
        estimate = calibrate_boresight(args.record, geo)
    except ConfigError as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return EXIT_BAD_INPUT
    except BoresightRefused as exc:
        print(json.dumps(exc.report, indent=2))
        print(f"calibrate boresight: {exc}", file=sys.stderr)
        print(f"calibrate boresight: nothing written to {args.out}", file=sys.stderr)
        return EXIT_REFUSED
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
    for name, par in doc["parameters"].items():
        unit = "ms" if name == "exposure_latency_ms" else "deg"
        print(f"  {name} = {par['value']:+.3f} +- {par['sigma']:.3f} {unit}: {par['status']}"
              + ("" if par["status"] == "estimated" else f" ({par['reason']})"), file=sys.stderr)
    cv = doc["cross_validation"]
    print(f"  held-out scatter (robust cost) {cv['robust_cost_uncalibrated']:g} -> {cv['robust_cost_calibrated']:g} "
          f"({cv['split']}, gain {cv['gain']:+.3f})", file=sys.stderr)
    print(f"wrote {args.out}; apply it with geo.boresight_file = \"{args.out}\" "
          f"(or PAYLOAD_GEO__BORESIGHT_FILE)", file=sys.stderr)
    return 0
