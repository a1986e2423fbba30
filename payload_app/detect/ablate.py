"""Ablation grids: train and evaluate a set of detector configurations on one shared schedule.

A grid file (TOML, see ``config/ablations/``)::

    [grid]
    name = "backbone"
    title = "Backbone capacity study (MAGE+BiTE, RGB+Thermal+Event)"
    paper_table = "Table 1"
    [base]                      # ModelConfig keys shared by every run
    backbone = "mit_b1"
    [schedule]                  # TrainConfig keys shared by every run (epochs, optimizer, ...)
    epochs = 15
    [[runs]]
    name = "MiT-B0"
    model = { backbone = "mit_b0" }   # ModelConfig overrides of this run
    train = {}                        # TrainConfig overrides of this run (e.g. train_condition)
    paper = { map = 80.63, map50 = 97.85, params_m = 27.79 }   # the paper's numbers, in %
    [[reference]]               # rows reported by the paper that this project cannot run
    name = "YOLOv11-RGBT"
    paper = { map = 82.08 }

Each run trains into ``OUT/<run>/``, is evaluated on the test split (val if there is none)
and appended to ``OUT/results.json`` and ``OUT/results.md`` beside the paper's numbers.
``also_eval`` (``ablate --also-eval NAME=DIR``) evaluates each run's best checkpoint on every
frame of further datasets too (e.g. an unseen world), into the row's ``also_eval[NAME]`` and a
column of results.md. Finished runs found in ``results.json`` are skipped, so an interrupted grid
resumes; a finished run without a requested ``also_eval`` entry (or with a failed one) is
evaluated, not retrained. Rows are merged into ``results.json`` under a lock, so grids run
piecewise (``--only``) or by several processes at once (one ``--only`` set each, e.g. one per
core) into one ``OUT`` keep every row. Each row records its training ``data``, the call's
``setup`` (schedule and model overrides, preset, eval split) and when it finished.
"""

from __future__ import annotations

import fcntl
import json
import logging
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from payload_app.detect.evaluate import METRIC_NAMES, evaluate_checkpoint, format_percent
from payload_app.detect.model_config import ModelConfig, ModelConfigError
from payload_app.detect.train import TrainConfig, train
from payload_app.tomlcompat import tomllib

log = logging.getLogger(__name__)

PAPER_KEYS: tuple[str, ...] = ("map", "map50", "params_m", "day", "night", "all")


class GridError(ValueError):
    """A grid file that cannot be used; the message names the file, the run and the key."""


@dataclass(frozen=True)
class AblationRun:
    """One configuration: ModelConfig and TrainConfig overrides plus the paper's numbers (%)."""

    name: str
    model: Mapping[str, Any] = field(default_factory=dict)
    train: Mapping[str, Any] = field(default_factory=dict)
    paper: Mapping[str, float] = field(default_factory=dict)
    note: str = ""

    @property
    def slug(self) -> str:
        """File-system safe run name (the run's output directory)."""
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", self.name).strip("_") or "run"


@dataclass(frozen=True)
class AblationGrid:
    """A parsed grid file (see the module docstring)."""

    name: str
    title: str
    paper_table: str
    base: Mapping[str, Any]
    schedule: Mapping[str, Any]
    runs: tuple[AblationRun, ...]
    references: tuple[AblationRun, ...] = ()
    source: str = "<grid>"

    def model_config(
        self,
        run: AblationRun,
        overrides: Mapping[str, Any] | None = None,
        defaults: Mapping[str, Any] | None = None,
    ) -> ModelConfig:
        """``base`` < ``defaults`` < run ``model`` < ``overrides``, validated.

        ``defaults`` (e.g. a CPU preset) shrink every run without undoing what the run varies;
        ``overrides`` win over everything. Raises :class:`GridError` naming the run.
        """
        layers = [dict(self.base), dict(defaults or {}), dict(run.model), dict(overrides or {})]
        merged: dict[str, Any] = {}
        options: dict[str, Any] = {}
        for layer in layers:
            options.update(dict(layer.pop("fusion_options", {}) or {}))
            merged.update(layer)
        if options:
            merged["fusion_options"] = options
        try:
            config = ModelConfig.from_dict(merged)
            check_fusion_options(config)
        except (ModelConfigError, ValueError, TypeError) as exc:
            raise GridError(f"{self.source}: run {run.name!r}: {exc}") from None
        return config

    def train_config(
        self, run: AblationRun, data_dir: Path, out_dir: Path, overrides: Mapping[str, Any] | None = None
    ) -> TrainConfig:
        """``schedule`` + run ``train`` + ``overrides``, writing into ``out_dir/<run slug>``."""
        merged = {**self.schedule, **run.train, **(overrides or {})}
        merged.update(data_dir=data_dir, out_dir=out_dir / run.slug)
        try:
            return TrainConfig.from_mapping(merged)
        except (TypeError, ValueError) as exc:
            raise GridError(f"{self.source}: run {run.name!r}: {exc}") from None


def check_fusion_options(config: ModelConfig) -> None:
    """Build the configured fusion block once at a small width, so a bad option (e.g. an
    unknown GAFF merge) fails before any training starts."""
    from payload_app.detect.fusion import build_fusion

    build_fusion(config.fusion, 32, num_heads=1, form=config.form, **dict(config.fusion_options))


def _table(doc: Mapping[str, Any], key: str, source: str) -> dict[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        raise GridError(f"{source}: [{key}] must be a table, got {type(value).__name__}")
    return dict(value)


def _run(entry: Any, source: str, where: str) -> AblationRun:
    if not isinstance(entry, Mapping) or not isinstance(entry.get("name"), str):
        raise GridError(f"{source}: {where}: each entry needs a string 'name'")
    unknown = sorted(set(entry) - {"name", "model", "train", "paper", "note"})
    if unknown:
        raise GridError(
            f"{source}: {where} {entry['name']!r}: unknown keys {unknown}; allowed model, train, paper, note"
        )
    paper = dict(entry.get("paper", {}))
    bad = [k for k, v in paper.items() if k not in PAPER_KEYS or not isinstance(v, int | float)]
    if bad:
        raise GridError(
            f"{source}: {where} {entry['name']!r}: paper keys {bad}; allowed numeric {', '.join(PAPER_KEYS)}"
        )
    return AblationRun(
        entry["name"],
        dict(entry.get("model", {})),
        dict(entry.get("train", {})),
        {k: float(v) for k, v in paper.items()},
        str(entry.get("note", "")),
    )


def load_grid(path: str | Path) -> AblationGrid:
    """Parse and check a grid file (run names unique, keys known); configs are validated later."""
    source = str(path)
    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise GridError(f"{source}: grid file not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise GridError(f"{source}: cannot read grid: {exc}") from None
    unknown = sorted(set(doc) - {"grid", "base", "schedule", "runs", "reference"})
    if unknown:
        raise GridError(f"{source}: unknown top-level keys {unknown}; allowed grid, base, schedule, runs, reference")
    meta = _table(doc, "grid", source)
    runs = tuple(_run(e, source, f"runs[{i}]") for i, e in enumerate(doc.get("runs", [])))
    if not runs:
        raise GridError(f"{source}: no [[runs]]")
    slugs = [r.slug for r in runs]
    dupes = sorted({s for s in slugs if slugs.count(s) > 1})
    if dupes:
        raise GridError(f"{source}: duplicate run names {dupes}")
    return AblationGrid(
        name=str(meta.get("name", Path(path).stem)),
        title=str(meta.get("title", "")),
        paper_table=str(meta.get("paper_table", "")),
        base=_table(doc, "base", source),
        schedule=_table(doc, "schedule", source),
        runs=runs,
        references=tuple(_run(e, source, f"reference[{i}]") for i, e in enumerate(doc.get("reference", []))),
        source=source,
    )


def _describe(config: ModelConfig) -> str:
    mods = "+".join(m[0].upper() for m in config.modalities)
    if len(config.modalities) == 1:  # one stream: there is no fusion to name
        return f"{config.backbone} single stream {mods}"
    stages = "s" + "".join(str(s) for s in config.stages)
    options = ",".join(f"{k}={v}" for k, v in sorted(config.fusion_options.items()))
    return f"{config.backbone} {config.fusion}{'(' + options + ')' if options else ''} {stages} {mods}"


def run_grid(
    grid: AblationGrid,
    data_dir: str | Path,
    out_dir: str | Path,
    *,
    schedule_overrides: Mapping[str, Any] | None = None,
    model_overrides: Mapping[str, Any] | None = None,
    model_defaults: Mapping[str, Any] | None = None,
    only: Sequence[str] = (),
    eval_split: str = "test",
    eval_device: str = "cpu",
    also_eval: Mapping[str, str | Path] | None = None,
) -> list[dict[str, Any]]:
    """Train and evaluate each run (or those named in ``only``); returns the result rows.

    All configurations, and the ``also_eval`` datasets (name -> dataset directory, evaluated on
    all their frames), are validated before the first run trains. A run that fails is recorded
    with its error and the grid goes on.
    """
    out = Path(out_dir)
    extra = {name: Path(d) for name, d in (also_eval or {}).items()}
    for name, d in extra.items():
        if not (d / "images").is_dir():
            raise GridError(f"also_eval {name}={d}: not a dataset directory (no {d / 'images'})")
    selected = [r for r in grid.runs if not only or r.name in only or r.slug in only]
    if only and not selected:
        raise GridError(f"{grid.source}: no run named {list(only)}; runs: {[r.name for r in grid.runs]}")
    plans = [
        (
            r,
            grid.model_config(r, model_overrides, model_defaults),
            grid.train_config(r, Path(data_dir), out, schedule_overrides),
        )
        for r in selected
    ]
    # what every row of this call shares, so a results.json merged from several calls says how each row was made
    setup = {"schedule": dict(schedule_overrides or {}), "model": dict(model_overrides or {}),
             "model_defaults": dict(model_defaults or {}), "eval_split": eval_split}
    setup = json.loads(json.dumps(setup, default=str))
    out.mkdir(parents=True, exist_ok=True)
    done = {row["name"]: row for row in _rows_on_disk(out / "results.json") if row.get("status") == "ok"}
    rows: list[dict[str, Any]] = []
    for run, model_cfg, train_cfg in plans:
        if run.name in done:
            finished = done[run.name]
            have = finished.get("also_eval") or {}
            missing = {n: d for n, d in extra.items() if n not in have or "error" in have[n]}  # or failed before
            log.info("ablation %s: %s already trained%s", grid.name, run.name,
                     f"; evaluating it on {', '.join(missing)}" if missing else ", skipped")
            if missing:
                added = _evaluate_also(finished["checkpoint"], missing, eval_device, train_cfg.batch_size)
                finished = {**finished, "also_eval": {**(finished.get("also_eval") or {}), **added}}
                write_results(grid, [finished], out)
            rows.append(finished)
            continue
        log.info("ablation %s: training %s (%s)", grid.name, run.name, _describe(model_cfg))
        t0 = time.perf_counter()
        row: dict[str, Any] = {"name": run.name, "config": _describe(model_cfg), "paper": dict(run.paper),
                               "data": str(data_dir), "setup": setup}
        try:
            trained = train(model_cfg, train_cfg)
            evaluated = evaluate_checkpoint(
                trained.best_checkpoint,
                data_dir,
                split=eval_split,
                device=eval_device,
                batch_size=train_cfg.batch_size,
            )
            row.update(
                status="ok",
                split=evaluated.split,
                frames=evaluated.frames,
                params_m=evaluated.parameters / 1e6,
                steps=trained.steps,
                metrics=evaluated.result.to_dict(),
                checkpoint=str(trained.best_checkpoint),
            )
            if extra:
                row["also_eval"] = _evaluate_also(trained.best_checkpoint, extra, eval_device, train_cfg.batch_size)
        except Exception as exc:  # one failed configuration must not lose the rest of the grid
            log.exception("ablation %s: run %s failed", grid.name, run.name)
            row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        row["wall_s"] = round(time.perf_counter() - t0, 1)
        row["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        rows.append(row)
        write_results(grid, rows, out)
    write_results(grid, rows, out)
    return rows


def _evaluate_also(checkpoint: str | Path, datasets: Mapping[str, Path], device: str,
                   batch_size: int) -> dict[str, dict[str, Any]]:
    """``also_eval`` entries: every frame of each dataset (``split="all"``); a dataset that cannot
    be evaluated gets its ``error`` (the grid goes on)."""
    out: dict[str, dict[str, Any]] = {}
    for name, data in datasets.items():
        t0 = time.perf_counter()
        try:
            ev = evaluate_checkpoint(checkpoint, data, split="all", device=device, batch_size=batch_size)
            out[name] = {"data": str(data), "split": "all", "frames": ev.frames, "metrics": ev.result.to_dict()}
        except Exception as exc:  # recorded in the row, like a failed run; the grid goes on
            log.exception("ablation: evaluating %s on %s failed", checkpoint, data)
            out[name] = {"data": str(data), "error": f"{type(exc).__name__}: {exc}"}
        out[name]["wall_s"] = round(time.perf_counter() - t0, 1)
    return out


def _measured(row: Mapping[str, Any], key: str) -> float | None:
    metrics = row.get("metrics") or {}
    if key in ("day", "night"):
        value = (metrics.get("by_condition") or {}).get(key, {}).get("map")
    else:
        value = (metrics.get("overall") or {}).get("map" if key == "all" else key)
    return None if value is None else float(value)


def results_markdown(grid: AblationGrid, rows: Sequence[Mapping[str, Any]]) -> str:
    """One table: each run's measured mAP / mAP50 (and day/night) beside the paper's, in %."""
    has_daynight = any(k in r.paper for r in (*grid.runs, *grid.references) for k in ("day", "night"))
    keys = ["map", "map50", *(["day", "night"] if has_daynight else [])]
    labels = {"map": "mAP", "map50": "mAP50", "day": "mAP day", "night": "mAP night"}
    head = ["run", "configuration", "params (M)"]
    for k in keys:
        head += [labels[k], f"paper {labels[k]}"]
    also = list(dict.fromkeys(n for r in rows for n in (r.get("also_eval") or {})))
    head += [f"{n} mAP50" for n in also]
    head += ["Δ mAP", "status"]
    lines = [
        f"## {grid.title or grid.name}" + (f" ({grid.paper_table})" if grid.paper_table else ""),
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in rows:
        paper = row.get("paper", {})
        params = row.get("params_m")
        cells = [row["name"], row.get("config", ""), "n/a" if params is None else f"{params:.2f}"]
        for k in keys:
            measured = _measured(row, k)
            cells += [format_percent(measured), "n/a" if k not in paper else f"{paper[k]:.2f}"]
        for n in also:
            entry = (row.get("also_eval") or {}).get(n) or {}
            value = ((entry.get("metrics") or {}).get("overall") or {}).get("map50")
            cells.append(format_percent(None if value is None else float(value)))
        measured_map = _measured(row, "map")
        delta = "n/a" if measured_map is None or "map" not in paper else f"{100 * measured_map - paper['map']:+.2f}"
        status = row.get("status", "")
        if status == "failed":
            status = "failed: " + str(row.get("error", ""))[:80].replace("|", "/")
        cells += [delta, status]
        lines.append("| " + " | ".join(cells) + " |")
    for ref in grid.references:
        cells = [
            ref.name,
            ref.note or "paper only",
            f"{ref.paper['params_m']:.2f}" if "params_m" in ref.paper else "n/a",
        ]
        for k in keys:
            cells += ["not run", "n/a" if k not in ref.paper else f"{ref.paper[k]:.2f}"]
        cells += ["not run"] * len(also) + ["n/a", "reference"]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        "Measured: COCO bbox on the evaluated split (NAME mAP50: every frame of that dataset), in %. "
        "Paper: the numbers reported in the paper for the same configuration (its dataset and schedule); "
        "compare trends, not absolute values, unless data and schedule match."
    )
    return "\n".join(lines) + "\n"


def write_results(grid: AblationGrid, rows: Sequence[Mapping[str, Any]], out_dir: Path) -> tuple[Path, Path]:
    """Merge ``rows`` into ``results.json`` (grid metadata + rows) and rewrite ``results.md``.

    Rows already on disk whose run is not in ``rows`` are kept (another ``--only`` call or a
    process running beside this one wrote them); the merged rows follow the grid's order. The
    read-merge-write holds an exclusive lock on ``results.lock``.
    """
    json_path, md_path = out_dir / "results.json", out_dir / "results.md"
    with (out_dir / "results.lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        merged = {row["name"]: row for row in _rows_on_disk(json_path)}
        merged.update({row["name"]: row for row in rows})
        order = {run.name: i for i, run in enumerate(grid.runs)}
        ordered = sorted(merged.values(), key=lambda row: order.get(row["name"], len(order)))
        doc = {
            "grid": grid.name,
            "title": grid.title,
            "paper_table": grid.paper_table,
            "source": grid.source,
            "metrics": list(METRIC_NAMES),
            "runs": ordered,
            "references": [{"name": r.name, "paper": dict(r.paper), "note": r.note} for r in grid.references],
        }
        tmp = json_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(doc, indent=2) + "\n")
        tmp.replace(json_path)
        md_path.write_text(results_markdown(grid, ordered))
    return json_path, md_path


def _rows_on_disk(json_path: Path) -> list[dict[str, Any]]:
    """The rows of an earlier ``results.json`` ([] when there is none; a corrupt one is set aside
    as ``results.json.corrupt`` with a warning, never silently overwritten)."""
    if not json_path.exists():
        return []
    try:
        rows = json.loads(json_path.read_text()).get("runs", [])
        if not isinstance(rows, list) or not all(isinstance(r, dict) and "name" in r for r in rows):
            raise ValueError("'runs' is not a list of named rows")
        return rows
    except (ValueError, AttributeError) as exc:
        aside = json_path.with_suffix(".json.corrupt")
        json_path.replace(aside)
        log.warning("ablation results %s unreadable (%s): moved to %s", json_path, exc, aside)
        return []
