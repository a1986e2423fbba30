"""Training curves as PNG (matplotlib, Agg backend: no display needed).

Reads the CSV logs that :mod:`payload_app.detect.train` writes into its output directory:
``steps.csv`` (loss every few optimizer steps) and ``epochs.csv`` (mean loss and validation
mAP per epoch).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after matplotlib.use: the backend must be chosen first


def read_csv_columns(path: Path) -> dict[str, list[float]]:
    """Numeric columns of a CSV (non-numbers and empty cells become NaN); {} if absent."""
    if not path.exists():
        return {}
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    columns: dict[str, list[float]] = {}
    for row in rows:
        for key in row:
            columns.setdefault(key, [])
    for row in rows:
        for key in columns:
            try:
                columns[key].append(float(row.get(key) or "nan"))
            except ValueError:
                columns[key].append(math.nan)
    return columns


def plot_training_curves(run_dir: str | Path, out_png: str | Path) -> Path:
    """Two panels: training loss against step (plus per-epoch mean), validation mAP / mAP50
    (and day/night mAP where logged) against epoch, in percent.

    Raises ``ValueError`` if ``run_dir`` holds neither ``steps.csv`` nor ``epochs.csv``.
    """
    run_dir = Path(run_dir)
    steps = read_csv_columns(run_dir / "steps.csv")
    epochs = read_csv_columns(run_dir / "epochs.csv")
    if not steps and not epochs:
        raise ValueError(f"{run_dir}: no steps.csv or epochs.csv to plot")
    fig, (ax_loss, ax_map) = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    if steps.get("loss"):
        ax_loss.plot(steps["step"], steps["loss"], lw=1, alpha=0.6, label="loss (logged steps)")
    if epochs.get("train_loss"):
        ax_loss.plot(epochs["step"], epochs["train_loss"], "o-", lw=2, label="epoch mean")
    ax_loss.set_xlabel("optimizer step")
    ax_loss.set_ylabel("total loss")
    ax_loss.set_title("Training loss")
    ax_loss.grid(alpha=0.3)
    ax_loss.legend(loc="upper right")
    plotted = False
    for key, label in (
        ("val_map", "mAP"),
        ("val_map50", "mAP50"),
        ("val_day_map", "mAP day"),
        ("val_night_map", "mAP night"),
    ):
        values = epochs.get(key)
        if values and any(math.isfinite(v) for v in values):
            ax_map.plot(epochs["epoch"], [100 * v for v in values], "o-", label=label)
            plotted = True
    ax_map.set_xlabel("epoch")
    ax_map.set_ylabel("%")
    ax_map.set_title("Validation (COCO bbox)")
    ax_map.set_ylim(0, 100)
    ax_map.grid(alpha=0.3)
    if plotted:
        ax_map.legend(loc="best")
    else:
        ax_map.text(0.5, 0.5, "no validation metrics", ha="center", va="center", transform=ax_map.transAxes)
    fig.suptitle(run_dir.name)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
