"""Frame-to-pose time error: the payload's frame-set time against the true exposure time.

The payload records each frame set at the instant it believes the images show:
``frame_sets.t_mono_ns`` (local clock) and ``frame_sets.t_boot_ms`` (autopilot clock, the pose's
time). With ``capture.frame_time = "exposure"`` and cameras with their own clocks (``sitl up``'s
RFP/1 rig) that is the exposure they stamped; with the in-process synthetic cameras it is the
trigger, which the true exposure follows by the scenario's ``exposure_latency_ms``. Both forms of
``sitl run`` record each exposure's true host-clock time and true ``t_boot_ms``
(``exposures.jsonl``, :func:`write_exposures`); all processes share the host's monotonic clock.
The error is their difference in ms (positive: the pose is late, negative: early).
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class TrueExposure:
    """One exposure as it really happened: host-clock time and the host trigger tag of each camera
    that joined it (``rgb``, ``thermal``, ``event``)."""

    t_exposure_mono_ns: int
    tags: Mapping[str, int]


def write_exposures(exposures: Iterable[TrueExposure], boot_ms_of: Callable[[int], float], path: Path) -> int:
    """``exposures.jsonl``: one JSON line per exposure, ``{"t_exposure_mono_ns", "t_boot_ms",
    "tags"}`` (``boot_ms_of`` maps host ns to the autopilot's true boot time); returns the count."""
    n = 0
    with path.open("w") as f:
        for e in exposures:
            f.write(json.dumps({"t_exposure_mono_ns": e.t_exposure_mono_ns,
                                "t_boot_ms": boot_ms_of(e.t_exposure_mono_ns), "tags": dict(e.tags)}) + "\n")
            n += 1
    return n


def frame_to_pose_summary(exposures_jsonl: Path, record_sqlite: Path) -> dict[str, Any]:
    """``metrics["frame_to_pose_ms"]``: the summary of the total error, and of its camera-clock and
    time-sync parts (see :class:`FrameTimeError`)."""
    parts = frame_time_errors(exposures_jsonl, record_sqlite) if Path(exposures_jsonl).exists() else []
    return summarize_errors([p.total_ms for p in parts]) | {
        "camera_clock_part": summarize_errors([p.camera_ms for p in parts]),
        "timesync_part": summarize_errors([p.timesync_ms for p in parts])}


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


def read_exposures(exposures_jsonl: Path) -> tuple[np.ndarray, np.ndarray]:
    """``exposures.jsonl`` as (host ns int64, true ``t_boot_ms`` float64) arrays in time order."""
    rows = [json.loads(line) for line in Path(exposures_jsonl).read_text().splitlines() if line.strip()]
    mono = np.array([r["t_exposure_mono_ns"] for r in rows], np.int64)
    order = np.argsort(mono)
    return mono[order], np.array([rows[i]["t_boot_ms"] for i in order], np.float64)


def nearest_exposure(truth_mono_ns: np.ndarray, t_mono_ns: int, max_gap_ms: float) -> int | None:
    """Index of the true exposure (sorted host ns) nearest ``t_mono_ns``; None beyond ``max_gap_ms``."""
    i = int(np.searchsorted(truth_mono_ns, t_mono_ns))
    near = [j for j in (i - 1, i) if 0 <= j < len(truth_mono_ns)]
    if not near:
        return None
    j = min(near, key=lambda k: abs(int(truth_mono_ns[k]) - int(t_mono_ns)))
    return j if abs(int(t_mono_ns) - int(truth_mono_ns[j])) <= max_gap_ms * 1e6 else None


def frame_time_errors(exposures_jsonl: Path, record_sqlite: Path, *, max_gap_ms: float = 100.0
                      ) -> list[FrameTimeError]:
    """Frame sets stamped at the exposure (``capture.frame_time = "exposure"``) matched to the
    nearest true exposure within ``max_gap_ms``."""
    truth_mono, truth_boot = read_exposures(exposures_jsonl)
    if not len(truth_mono):
        return []
    con = sqlite3.connect(f"file:{record_sqlite}?mode=ro", uri=True)
    try:
        sets = con.execute("SELECT t_mono_ns, t_boot_ms FROM frame_sets WHERE t_boot_ms IS NOT NULL").fetchall()
    finally:
        con.close()
    out = []
    for t_mono, t_boot in sets:
        j = nearest_exposure(truth_mono, int(t_mono), max_gap_ms)
        if j is None:
            continue
        camera_ms = (int(t_mono) - int(truth_mono[j])) / 1e6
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

