"""Detector experiments: ``payload-app train``, ``payload-app eval``, ``payload-app ablate``.

Multi-GPU: ``torchrun --nproc_per_node N -m payload_app train ...`` (see
:mod:`payload_app.detect.distributed`). Every handler returns 0 on success and 2 with one
``error:`` line on bad input (bad flag values, unreadable dataset, grid or checkpoint).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from payload_app.tomlcompat import tomllib

if TYPE_CHECKING:
    from payload_app.detect.evaluate import FrameMask

log = logging.getLogger(__name__)


def parse_assignment(text: str) -> tuple[str, Any]:
    """``key=value`` with the value read as a TOML literal when it parses (else a string)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip(), value


def parse_stages(text: str) -> list[int]:
    """``1234``, ``1,2,3,4`` or ``s34`` -> [1, 2, 3, 4] / [3, 4]."""
    digits = text.strip().lower().removeprefix("s").replace(",", "")
    if not digits or not digits.isdigit():
        raise argparse.ArgumentTypeError(f"stages {text!r}: expected digits 1-4 such as 1234 or 34")
    return [int(c) for c in digits]


def parse_size(text: str) -> tuple[int, int]:
    """``160x208`` or ``160,208`` -> (H, W) pixels."""
    parts = text.lower().replace("x", ",").split(",")
    try:
        h, w = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"input size {text!r}: expected HxW such as 160x208") from None
    return h, w


def parse_modality_mix(text: str) -> tuple[tuple[str, float], ...]:
    """``rgb+thermal+event=0.5,rgb=0.5`` -> (("rgb+thermal+event", 0.5), ("rgb", 0.5))."""
    out: list[tuple[str, float]] = []
    for part in text.split(","):
        kept, sep, weight = part.strip().partition("=")
        try:
            value = float(weight)
        except ValueError:
            value = float("nan")
        if not sep or not kept or not value >= 0:
            raise argparse.ArgumentTypeError(
                f"modality mix {text!r}: expected KEPT=WEIGHT pairs such as rgb+thermal+event=0.5,rgb=0.5"
            )
        out.append((kept.strip(), value))
    return tuple(out)


def parse_fractions(text: str) -> tuple[float, float, float]:
    try:
        a, b, c = (float(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"fractions {text!r}: expected three numbers such as 0.8,0.1,0.1") from None
    return a, b, c


def _add_schedule_args(p: argparse.ArgumentParser, *, defaults: bool) -> None:
    """Flags of TrainConfig; with ``defaults=False`` unset flags stay None (grid decides)."""

    def d(value: Any) -> Any:
        return value if defaults else None

    g = p.add_argument_group("schedule")
    g.add_argument("--epochs", type=int, default=d(15), help="epochs (paper: 15)")
    g.add_argument("--max-iters", type=int, default=None, help="stop after this many optimizer steps")
    g.add_argument("--batch-size", type=int, default=d(2), help="images per step per process")
    g.add_argument("--workers", type=int, default=d(2), help="data loader processes")
    g.add_argument("--device", default=d("auto"), help="auto, cpu, cuda or cuda:N")
    g.add_argument("--seed", type=int, default=d(0))
    g.add_argument("--init-from", type=Path, default=None,
                   help="fine-tune from this checkpoint (its model config and normalization; fresh schedule)")
    g.add_argument("--optimizer", choices=["sgd", "adamw"], default=d("sgd"))
    g.add_argument("--lr", type=float, default=None, help="default: 0.02 x batch/16 (sgd), 1e-3 (adamw)")
    g.add_argument("--weight-decay", type=float, default=d(1e-4))
    g.add_argument("--warmup-iters", type=int, default=d(500))
    g.add_argument("--grad-clip", type=float, default=d(10.0), help="max gradient norm (0: off)")
    g.add_argument("--no-amp", dest="amp", action="store_false", default=None, help="no mixed precision on CUDA")
    g.add_argument("--input-size", type=parse_size, default=None, help="resize frames to HxW (default: native)")
    g.add_argument("--normalization", choices=["paper", "published_code"], default=d("paper"))
    g.add_argument("--no-augment", dest="augment", action="store_false", default=None)
    g.add_argument("--modality-dropout", type=float, default=None,
                   help="probability a training sample loses sensors (default 0.3)")
    g.add_argument("--modality-dropout-keep-one", type=float, default=None,
                   help="of those, probability only one modality survives (default 0.4)")
    g.add_argument("--modality-mix", type=parse_modality_mix, default=None,
                   help="explicit kept-modality mix replacing the two above, "
                   "e.g. rgb+thermal+event=0.25,rgb+event=0.5,rgb=0.25")
    g.add_argument("--train-crop", type=parse_size, default=None,
                   help="train on random native-scale HxW crops (cheaper steps, same object size)")
    g.add_argument("--train-condition", choices=["day", "night"], default=None, help="train on day or night frames")
    s = p.add_argument_group("split")
    s.add_argument("--split-mode", choices=["auto", "files", "random", "sequence"], default=d("auto"))
    s.add_argument("--split-fractions", type=parse_fractions, default=None, help="train,val,test (0.8,0.1,0.1)")
    s.add_argument("--block-len", type=int, default=None, help="frames per contiguous block (sequence split)")
    s.add_argument("--guard-frames", type=int, default=None, help="frames dropped at block edges")
    g.add_argument(
        "--ddp-find-unused",
        dest="ddp_find_unused_parameters",
        action="store_true",
        default=None,
        help="torchrun: let DDP handle parameters without gradients",
    )
    g.add_argument(
        "--no-validate", dest="validate", action="store_false", default=None, help="skip per-epoch validation"
    )
    o = p.add_argument_group("logging")
    o.add_argument("--log-every", type=int, default=d(10), help="steps between steps.csv rows")
    o.add_argument("--no-progress", dest="progress", action="store_false", default=None)
    o.add_argument("--no-tensorboard", dest="tensorboard", action="store_false", default=None)


def schedule_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """TrainConfig keys given on the command line (None values left out)."""
    direct = {
        "epochs": args.epochs,
        "max_iters": args.max_iters,
        "batch_size": args.batch_size,
        "workers": args.workers,
        "device": args.device,
        "seed": args.seed,
        "init_from": args.init_from,
        "optimizer": args.optimizer,
        "lr": args.lr,
        "weight_decay": args.weight_decay,
        "warmup_iters": args.warmup_iters,
        "amp": args.amp,
        "input_size_hw": args.input_size,
        "normalization": args.normalization,
        "train_condition": args.train_condition,
        "log_every": args.log_every,
        "progress": args.progress,
        "tensorboard": args.tensorboard,
        "validate_every_epoch": args.validate,
        "ddp_find_unused_parameters": args.ddp_find_unused_parameters,
    }
    out = {k: v for k, v in direct.items() if v is not None}
    if args.grad_clip is not None:
        out["grad_clip_norm"] = args.grad_clip if args.grad_clip > 0 else None
    split = {
        "mode": args.split_mode,
        "fractions": args.split_fractions,
        "block_len": args.block_len,
        "guard_frames": args.guard_frames,
        "seed": args.seed,
    }
    split = {k: v for k, v in split.items() if v is not None}
    if split:
        out["split"] = split
    augment: dict[str, Any] = {}
    if args.augment is False:
        augment["enabled"] = False
    if args.modality_dropout is not None:
        augment["modality_dropout_p"] = args.modality_dropout
    if args.modality_dropout_keep_one is not None:
        augment["modality_dropout_keep_one_p"] = args.modality_dropout_keep_one
    if args.modality_mix is not None:
        augment["modality_keep_mix"] = args.modality_mix
    if args.train_crop is not None:
        augment["crop_hw"] = tuple(args.train_crop)
    if augment:
        out["augment"] = augment
    return out


def _add_model_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model (ModelConfig)")
    g.add_argument(
        "--preset",
        default=None,
        help="base configuration: paper_b1, paper_b0, cpu_small, test_tiny (ablate: under each run's own keys)",
    )
    g.add_argument("--backbone", default=None, help="mit_b0..mit_b5, mit_small, mit_tiny (default mit_b1)")
    g.add_argument("--fusion", default=None, help="mage_bite, mage, bite, cssa, gaff")
    g.add_argument("--stages", type=parse_stages, default=None, help="fusion stages, e.g. 1234 or 34")
    g.add_argument("--modalities", default=None, help="rgb,thermal,event or a subset")
    g.add_argument("--fusion-option", type=parse_assignment, action="append", default=[], metavar="KEY=VALUE")
    g.add_argument(
        "--model",
        type=parse_assignment,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any ModelConfig key",
    )


def preset_from_args(args: argparse.Namespace) -> dict[str, Any]:
    from payload_app.detect.presets import preset

    return preset(args.preset) if args.preset else {}


def model_overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """ModelConfig keys from explicit flags (not the preset)."""
    out: dict[str, Any] = {}
    for key in ("backbone", "fusion", "stages", "modalities"):
        if getattr(args, key) is not None:
            out[key] = getattr(args, key)
    out.update(dict(args.model))
    if args.fusion_option:
        out["fusion_options"] = {**dict(out.get("fusion_options", {})), **dict(args.fusion_option)}
    return out


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _expected_errors() -> tuple[type[BaseException], ...]:
    from payload_app.detect.ablate import GridError
    from payload_app.detect.checkpoint import CheckpointError
    from payload_app.detect.train import TrainingError

    return (ValueError, FileNotFoundError, TrainingError, GridError, CheckpointError)


def _train(args: argparse.Namespace) -> int:
    from payload_app.detect.model_config import ModelConfig
    from payload_app.detect.train import TrainConfig, train

    try:
        model_cfg = ModelConfig.from_dict({**preset_from_args(args), **model_overrides_from_args(args)})
        schedule = schedule_from_args(args)
        schedule.update(data_dir=args.data, out_dir=args.out, resume=args.resume)
        result = train(model_cfg, TrainConfig.from_mapping(schedule))
    except _expected_errors() as exc:
        return _fail(str(exc))
    if not result.is_main:
        return 0
    best = "n/a" if result.best_map is None else f"{100 * result.best_map:.2f}"
    print(f"trained {result.steps} steps; best val mAP {best}")
    print(f"checkpoints: {result.best_checkpoint} (best), {result.last_checkpoint} (last)")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from payload_app.detect.distributed import resolve_device
    from payload_app.detect.evaluate import evaluate_checkpoint, write_eval_report

    if args.lost_sensors:
        return _eval_lost_sensors(args)
    try:
        device = resolve_device(args.device)
        evaluated = evaluate_checkpoint(
            args.checkpoint,
            args.data,
            split=args.split,
            device=device,
            batch_size=args.batch_size,
            input_size_hw=args.input_size,
            without=args.without,
            frame_mask=_frame_mask(args),
        )
    except _expected_errors() as exc:
        return _fail(str(exc))
    out = args.out or Path(args.checkpoint).parent
    stem = f"eval_{evaluated.split}" + "".join(f"_without_{m}" for m in args.without) + _gate_suffix(args)
    extra = {
        "checkpoint": str(args.checkpoint),
        "data": str(args.data),
        "split": evaluated.split,
        "frames": evaluated.frames,
        "parameters": evaluated.parameters,
        "without": list(args.without),
        "thermal_min_span_k": args.thermal_min_span_k,
        "thermal_gated_frames": evaluated.gated_frames,
    }
    json_path, md_path = write_eval_report(evaluated.result, out, stem=stem, extra=extra)
    print(
        evaluated.result.to_markdown(f"{Path(args.checkpoint).name} on {evaluated.split} ({evaluated.frames} frames)")
    )
    print(f"wrote {json_path} and {md_path}")
    return 0


def _frame_mask(args: argparse.Namespace) -> FrameMask | None:
    """The ``--thermal-min-span-k`` gate of ``eval`` (None when not asked)."""
    from payload_app.detect.evaluate import thermal_washout_gate

    return None if args.thermal_min_span_k is None else thermal_washout_gate(args.thermal_min_span_k)


def _gate_suffix(args: argparse.Namespace) -> str:
    return "" if args.thermal_min_span_k is None else f"_gated_{args.thermal_min_span_k:g}k"


def _eval_lost_sensors(args: argparse.Namespace) -> int:
    """``eval --lost-sensors``: the table of :mod:`payload_app.detect.lost_sensors`, printed and
    written as ``eval_<split>_lost_sensors.json`` / ``.md``."""
    from payload_app.detect.distributed import resolve_device
    from payload_app.detect.lost_sensors import lost_sensor_table

    if args.without:
        return _fail("--lost-sensors evaluates every --without condition itself; give one or the other")
    try:
        table = lost_sensor_table(args.checkpoint, args.data, split=args.split, device=resolve_device(args.device),
                                  batch_size=args.batch_size, input_size_hw=args.input_size,
                                  frame_mask=_frame_mask(args))
    except _expected_errors() as exc:
        return _fail(str(exc))
    out = args.out or Path(args.checkpoint).parent
    out.mkdir(parents=True, exist_ok=True)
    stem = f"eval_{table.split}_lost_sensors" + _gate_suffix(args)
    doc = {"checkpoint": str(args.checkpoint), "data": str(args.data),
           "thermal_min_span_k": args.thermal_min_span_k, **table.to_dict()}
    (out / f"{stem}.json").write_text(json.dumps(doc, indent=2) + "\n")
    markdown = table.to_markdown(f"{Path(args.checkpoint).name} on {args.data} {table.split} ({table.frames} frames), "
                                 "sensors lost")
    (out / f"{stem}.md").write_text(markdown)
    print(markdown)
    print(f"wrote {out / (stem + '.json')} and {out / (stem + '.md')}")
    return 0


def _positive_kelvin(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number of kelvin, e.g. 3") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be finite and > 0 K")
    return value


def _named_dataset(text: str) -> tuple[str, Path]:
    """``NAME=DIR`` of ``ablate --also-eval``."""
    name, sep, path = text.partition("=")
    if not sep or not name.strip() or not path.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=DIR, e.g. world21=data/synth_eval21")
    return name.strip(), Path(path.strip())


def _ablate(args: argparse.Namespace) -> int:
    from payload_app.detect.ablate import load_grid, run_grid

    try:
        grid = load_grid(args.grid)
        schedule = schedule_from_args(args)
        if "init_from" in schedule:
            return _fail("--init-from is not for ablate: a fine-tuned run takes its checkpoint's model, "
                         "which would override each run's own configuration")
        models = model_overrides_from_args(args)
        defaults = preset_from_args(args)
        if args.dry_run:
            for run in grid.runs:
                if args.only and run.name not in args.only:
                    continue
                cfg = grid.model_config(run, models, defaults)
                grid.train_config(run, args.data, args.out, schedule)
                print(f"{run.name}: {json.dumps(cfg.to_dict(), sort_keys=True)}")
            return 0
        rows = run_grid(
            grid,
            args.data,
            args.out,
            schedule_overrides=schedule,
            model_overrides=models,
            model_defaults=defaults,
            only=args.only,
            eval_split=args.eval_split,
            also_eval=dict(args.also_eval),
        )
    except _expected_errors() as exc:
        return _fail(str(exc))
    print((Path(args.out) / "results.md").read_text())
    failed = [r["name"] for r in rows if r.get("status") != "ok"]
    if failed:
        log.error("runs failed: %s", failed)
        return 1
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the fused detector on a dataset directory")
    p.add_argument("--data", type=Path, required=True, help="dataset directory (images/, labels/)")
    p.add_argument("--out", type=Path, required=True, help="run directory (checkpoints, logs, curves)")
    p.add_argument("--resume", type=Path, default=None, help="continue from a last.pt")
    _add_model_args(p)
    _add_schedule_args(p, defaults=True)
    p.set_defaults(handler=_train)

    p = sub.add_parser("eval", help="COCO metrics of a checkpoint on a dataset split")
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--split", default="test", help="train, val, test or all (default test)")
    p.add_argument("--device", default="auto")
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--input-size", type=parse_size, default=None, help="HxW (default: the training size)")
    p.add_argument(
        "--without",
        action="append",
        default=[],
        choices=["rgb", "thermal", "event"],
        help="blank this modality as a failed sensor (repeatable)",
    )
    p.add_argument("--lost-sensors", action="store_true",
                   help="evaluate with every modality, then with each one blanked, then RGB only: the table of "
                        "mAP50 (all, day, night), the share each loss keeps and its night cost")
    p.add_argument("--thermal-min-span-k", type=_positive_kelvin, default=None, metavar="K",
                   help="blank thermal in each frame whose manifest thermal_span_k is under K, as the payload's AGC "
                        "wash-out gate ([sensors.agc] washout_span_counts; config/sitl.toml: 300 counts = 3 K) does "
                        "live (default: off)")
    p.add_argument("--out", type=Path, default=None, help="report directory (default: beside the checkpoint)")
    p.set_defaults(handler=_eval)

    p = sub.add_parser("ablate", help="run an ablation grid and tabulate it beside the paper's numbers")
    p.add_argument("--grid", type=Path, required=True, help="grid file, e.g. config/ablations/cssa.toml")
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--only", action="append", default=[], metavar="RUN", help="run only this run (repeatable)")
    p.add_argument("--eval-split", default="test")
    p.add_argument("--also-eval", action="append", default=[], type=_named_dataset, metavar="NAME=DIR",
                   help="also evaluate each run's best checkpoint on every frame of dataset DIR (e.g. an unseen "
                        "world), as results column NAME; finished runs are evaluated, not retrained (repeatable)")
    p.add_argument("--dry-run", action="store_true", help="validate and print every configuration, train nothing")
    _add_model_args(p)
    _add_schedule_args(p, defaults=False)
    p.set_defaults(handler=_ablate)
