"""Detector commands: ``payload-app detector params|proposals|engines|compact`` and ``payload-app export-model``.

(``export-model`` is named so it does not clash with the flight-record ``payload-app export``.)
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

# No torch at parser build time: names are checked against the registries in the handler.


def _check_names(args: argparse.Namespace) -> str | None:
    """A one-line error for an unknown backbone, fusion or form (None when all are known)."""
    from payload_app.detect.fusion import FORMS, FUSIONS
    from payload_app.detect.mit import MIT_SPECS

    for what, values, allowed in (("backbone", args.backbone or [], MIT_SPECS), ("fusion", [args.fusion], FUSIONS),
                                  ("form", [args.form], FORMS)):
        for value in values:
            if value not in allowed:
                return f"detector params: unknown {what} {value!r}; allowed: {', '.join(sorted(allowed))}"
    return None


def _params(args: argparse.Namespace) -> int:
    from payload_app.detect.params import PAPER_BACKBONES, format_table, params_table

    problem = _check_names(args)
    if problem is not None:
        print(problem, file=sys.stderr)
        return 2
    backbones = tuple(args.backbone) if args.backbone else PAPER_BACKBONES
    kwargs = {"fusion": args.fusion, "form": args.form, "streams": args.streams}
    rows = params_table(backbones, **kwargs)
    is_paper_config = (args.fusion, args.form, args.streams) == ("mage_bite", "reference", "dual")
    if args.json:
        print(json.dumps([{**asdict(r), "total": r.total} for r in rows], indent=2))  # built before: no noise
    else:
        print(format_table(rows, paper=is_paper_config))
        if is_paper_config:
            print("Paper Table 1 rows 'B3'/'B4' have depths 3,8,27,3 and 3,6,40,3 (MiT-B4/B5); MiT-B3 is not listed.")
    return 0


def _proposals(args: argparse.Namespace) -> int:
    from payload_app.detect.checkpoint import CheckpointError
    from payload_app.detect.proposal_sweep import DEFAULT_BUDGETS, format_sweep, parse_budget, sweep_proposals

    try:
        budgets = [parse_budget(b) for b in args.budget] if args.budget else list(DEFAULT_BUDGETS)
        rows = sweep_proposals(args.checkpoint, args.data, budgets=budgets)
    except (CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(format_sweep(rows))
    return 0


def _engines(args: argparse.Namespace) -> int:
    from payload_app.detect.engine_check import DEFAULT_VARIANTS, check_engines

    variants = [json.loads(v) for v in args.variant] or list(DEFAULT_VARIANTS)
    try:
        rows = check_engines(args.checkpoint, args.data, variants=variants)
    except (OSError, ValueError) as exc:
        print(f"payload-app detector engines: {exc}", file=sys.stderr)
        return 2
    for row in rows:
        print(json.dumps(row))
    return 0


def _compact(args: argparse.Namespace) -> int:
    from payload_app.detect.checkpoint import CheckpointError, compact_checkpoint

    try:
        out = compact_checkpoint(args.checkpoint, args.out)
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB, fp16 weights)")
    return 0


def _export(args: argparse.Namespace) -> int:
    from payload_app.detect.checkpoint import CheckpointError
    from payload_app.detect.export import ExportError, describe, export_checkpoint
    from payload_app.json_output import json_stdout, print_json

    with json_stdout() as stdout:  # the exporters' notices go to stderr
        try:
            report = export_checkpoint(args.checkpoint, args.format, args.out, height=args.height, width=args.width)
        except (CheckpointError, ExportError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        print_json(describe(report), stdout, indent=2)
    return 0 if report.parity_ok else 3


def register(sub: argparse._SubParsersAction) -> None:
    det = sub.add_parser("detector", help="detector model tools")
    det_sub = det.add_subparsers(dest="detector_command", metavar="SUBCOMMAND", required=True)
    p = det_sub.add_parser("params", help="parameter counts of B0-B5 beside the paper's Table 1")
    p.add_argument("--backbone", action="append", help="mit_b0..mit_b5, mit_small, mit_tiny (default B0-B5)")
    p.add_argument("--fusion", default="mage_bite", help="mage_bite (default), mage, bite, cssa, gaff")
    p.add_argument("--form", default="reference", help="reference (default) or paper")
    p.add_argument("--streams", default="dual", choices=("dual", "triple"))
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(handler=_params)
    s = det_sub.add_parser("proposals", help="mAP and time per frame of a checkpoint at several proposal budgets")
    s.add_argument("--checkpoint", type=Path, required=True)
    s.add_argument("--data", type=Path, required=True, help="dataset directory (held-out frames)")
    s.add_argument("--budget", action="append", metavar="PRE/POST", help="repeatable (default 1000/1000 ... 300/50)")
    s.set_defaults(handler=_proposals)
    g = det_sub.add_parser("engines", help="mAP, CPU ms per frame and detection differences of the runtime per engine")
    g.add_argument("--checkpoint", type=Path, required=True)
    g.add_argument("--data", type=Path, required=True, help="dataset directory (held-out frames)")
    g.add_argument("--variant", action="append", default=[], metavar="JSON",
                   help='detector settings to try, e.g. \'{"engine": "onnxruntime", "threads": 1}\' (repeatable; '
                        "default: torch and onnxruntime at one thread; differences are against the first)")
    g.set_defaults(handler=_engines)
    c = det_sub.add_parser("compact", help="rewrite a checkpoint with fp16 weights (half the size, for shipping)")
    c.add_argument("--checkpoint", type=Path, required=True)
    c.add_argument("--out", type=Path, required=True)
    c.set_defaults(handler=_compact)

    e = sub.add_parser("export-model", help="export a detector checkpoint to TorchScript or ONNX (with parity check)")
    e.add_argument("--checkpoint", type=Path, required=True, help="checkpoint written by training")
    e.add_argument("--format", choices=("torchscript", "onnx"), required=True)
    e.add_argument("--out", type=Path, required=True, help="output file")
    e.add_argument("--height", type=int, default=301, help="input height in pixels (default 301)")
    e.add_argument("--width", type=int, default=391, help="input width in pixels (default 391)")
    e.set_defaults(handler=_export)
