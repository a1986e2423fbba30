"""Frame-to-pose time error: the payload's frame-set time against the true exposure time.

With ``capture.frame_time = "exposure"`` the payload records each frame set at the exposure its
cameras stamped: ``frame_sets.t_mono_ns`` (local clock, from the camera clock exchange) and
``frame_sets.t_boot_ms`` (autopilot clock, the pose's time). ``sitl up`` records each exposure's
true host-clock time and true ``t_boot_ms`` (``exposures.jsonl``); both processes share the
host's monotonic clock. The error is their difference in ms (positive: the pose is late).
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def frame_to_pose_errors_ms(exposures_jsonl: Path, record_sqlite: Path) -> list[float]:
    """One error per recorded frame set (with ``t_boot_ms``) matched to a true exposure."""
    return [e.total_ms for e in frame_time_errors(exposures_jsonl, record_sqlite)]


@dataclass(frozen=True)
class FrameTimeError:
    """One frame set: the total error (its ``t_boot_ms`` minus the true exposure's) and its parts:
    ``camera_ms``, the camera clock mapping (its ``t_mono_ns`` minus the true exposure's, the
    same host clock), and ``timesync_ms``, the rest (the payload's autopilot-clock mapping)."""

    total_ms: float
    camera_ms: float
    timesync_ms: float


def frame_time_errors(exposures_jsonl: Path, record_sqlite: Path, *, max_gap_ms: float = 100.0
                      ) -> list[FrameTimeError]:
    """Frame sets stamped at the exposure (``capture.frame_time = "exposure"``) matched to the
    nearest true exposure within ``max_gap_ms``."""
    rows = [json.loads(line) for line in Path(exposures_jsonl).read_text().splitlines()]
    if not rows:
        return []
    truth_mono = np.array([r["t_exposure_mono_ns"] for r in rows], np.int64)
    order = np.argsort(truth_mono)
    truth_mono = truth_mono[order]
    truth_boot = np.array([rows[i]["t_boot_ms"] for i in order], np.float64)
    con = sqlite3.connect(f"file:{record_sqlite}?mode=ro", uri=True)
    try:
        sets = con.execute("SELECT t_mono_ns, t_boot_ms FROM frame_sets WHERE t_boot_ms IS NOT NULL").fetchall()
    finally:
        con.close()
    out = []
    for t_mono, t_boot in sets:
        i = int(np.searchsorted(truth_mono, t_mono))
        near = [j for j in (i - 1, i) if 0 <= j < len(truth_mono)]
        j = min(near, key=lambda k: abs(int(truth_mono[k]) - int(t_mono)))
        camera_ms = (int(t_mono) - int(truth_mono[j])) / 1e6
        if abs(camera_ms) > max_gap_ms:
            continue
        total = float(t_boot) - float(truth_boot[j])
        out.append(FrameTimeError(total, camera_ms, total - camera_ms))
    return out


def summarize_errors(errors_ms: list[float]) -> dict[str, float | int | None]:
    """Count, mean, p50/p95/max of |error| in ms (None when empty)."""
    if not errors_ms:
        return {"n": 0, "mean_ms": None, "p50_abs_ms": None, "p95_abs_ms": None, "max_abs_ms": None}
    a = np.abs(np.asarray(errors_ms))
    return {"n": len(errors_ms), "mean_ms": float(np.mean(errors_ms)), "p50_abs_ms": float(np.percentile(a, 50)),
            "p95_abs_ms": float(np.percentile(a, 95)), "max_abs_ms": float(a.max())}

