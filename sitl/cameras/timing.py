"""Frame-to-pose time error: the payload's frame-set time against the true exposure time.

The payload records each frame set's trigger (``frame_sets.t_mono_ns``, the tag its cameras'
triggers carried) and the autopilot time it took the pose at (``frame_sets.t_boot_ms``); ``sitl
up`` records each exposure's true ``t_boot_ms`` with the tags of the triggers that joined it
(``exposures.jsonl``). The error is their difference in ms (positive: the pose is late).
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np


def frame_to_pose_errors_ms(exposures_jsonl: Path, record_sqlite: Path) -> list[float]:
    """One error per recorded frame set whose trigger the simulated cameras received."""
    truth: dict[int, float] = {}
    for line in Path(exposures_jsonl).read_text().splitlines():
        row = json.loads(line)
        for tag in row["tags"].values():
            truth[int(tag)] = float(row["t_boot_ms"])
    con = sqlite3.connect(f"file:{record_sqlite}?mode=ro", uri=True)
    try:
        rows = con.execute("SELECT t_mono_ns, t_boot_ms FROM frame_sets WHERE t_boot_ms IS NOT NULL").fetchall()
    finally:
        con.close()
    return [float(t_boot) - truth[int(t_mono)] for t_mono, t_boot in rows if int(t_mono) in truth]


def summarize_errors(errors_ms: list[float]) -> dict[str, float | int | None]:
    """Count, mean, p50/p95/max of |error| in ms (None when empty)."""
    if not errors_ms:
        return {"n": 0, "mean_ms": None, "p50_abs_ms": None, "p95_abs_ms": None, "max_abs_ms": None}
    a = np.abs(np.asarray(errors_ms))
    return {"n": len(errors_ms), "mean_ms": float(np.mean(errors_ms)), "p50_abs_ms": float(np.percentile(a, 50)),
            "p95_abs_ms": float(np.percentile(a, 95)), "max_abs_ms": float(a.max())}


def timesync_error_ms(exposures_jsonl: Path, payload_offset_ns: float) -> float | None:
    """The payload's autopilot-clock error at the end: its TIMESYNC offset (local - autopilot, ns,
    from the session manifest) against the stub's true one (``t_mono - t_boot`` of the last
    exposures, the same host clock). Positive: the payload's ``t_boot_ms`` runs ahead."""
    rows = [json.loads(line) for line in Path(exposures_jsonl).read_text().splitlines()[-20:]]
    if not rows:
        return None
    true_offsets = [r["t_exposure_mono_ns"] - r["t_boot_ms"] * 1e6 for r in rows]
    return (float(np.median(true_offsets)) - payload_offset_ns) / 1e6
