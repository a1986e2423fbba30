"""Pose-at-exposure error: the attitude the payload paired with each frame set against the TRUE
attitude at that frame's true exposure.

The frame-to-pose time error (:mod:`sitl.cameras.timing`) says how far off in time a frame set's
pose is; what geolocation feels is the attitude error that results, which grows with the
vehicle's rotation rate. A time error of 20 ms is harmless on a straight lane and 0.5 deg of
heading in a 23 deg/s turn, where it adds to (or, by the sign of the turn, cancels) the heading
bias of the telemetry. Inputs: ``exposures.jsonl`` (each true exposure: host ns and true
``t_boot_ms``), the stub's ``autopilot_truth.jsonl`` (true ``q_ned_frd`` against ``t_boot_ms``) and
the flight record's ``frame_sets`` (each set's host ns and the ``q_ned_frd`` the payload used).

Errors are payload minus truth in the aerospace Euler angles of body FRD in NED (yaw, pitch,
roll; degrees, wrapped to +-180). A frame set counts as turning (right: heading increasing, left:
decreasing) where the magnitude of the true heading rate at its exposure exceeds
``turn_rate_deg_s``.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from sitl.autopilot.truth_log import read_truth_jsonl
from sitl.cameras.timing import nearest_exposure, read_exposures

TURN_RATE_DEG_S = 5.0
"""Heading rate above which a frame set counts as taken in a turn (the field lane ends: ~23 deg/s)."""
RATE_SPAN_MS = 250.0
"""Half the span over which the true heading rate is differenced."""


@dataclass(frozen=True)
class PoseError:
    """One frame set: payload minus true attitude at its true exposure (deg) and the true heading
    rate there (deg/s)."""

    t_boot_ms: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    yaw_rate_deg_s: float


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return (a + 180.0) % 360.0 - 180.0


def pose_errors(exposures_jsonl: Path, truth_jsonl: Path, record_sqlite: Path, *, max_gap_ms: float = 100.0
                ) -> list[PoseError]:
    """Each recorded frame set with a pose, matched to the nearest true exposure within
    ``max_gap_ms`` (host clock) inside the span of the truth log."""
    truth_mono, truth_boot = read_exposures(exposures_jsonl)
    samples = read_truth_jsonl(truth_jsonl)
    t_truth, first = np.unique(np.array([x.t_boot_ms for x in samples], np.float64), return_index=True)
    if not len(truth_mono) or len(t_truth) < 2:
        return []
    q_wxyz = np.array([samples[i].q_ned_frd for i in first], np.float64)
    truth = Slerp(t_truth, Rotation.from_quat(q_wxyz, scalar_first=True))
    con = sqlite3.connect(f"file:{record_sqlite}?mode=ro", uri=True)
    try:
        sets = con.execute("SELECT t_mono_ns, q_w, q_x, q_y, q_z FROM frame_sets WHERE q_w IS NOT NULL").fetchall()
    finally:
        con.close()
    matched = [(j, q) for t_mono, *q in sets
               if (j := nearest_exposure(truth_mono, int(t_mono), max_gap_ms)) is not None]
    t_exp = np.array([truth_boot[j] for j, _ in matched], np.float64)
    inside = (t_exp >= t_truth[0] + RATE_SPAN_MS) & (t_exp <= t_truth[-1] - RATE_SPAN_MS)
    if not inside.any():
        return []
    t_exp = t_exp[inside]
    payload = Rotation.from_quat(np.array([q for (_, q), keep in zip(matched, inside, strict=True) if keep]),
                                 scalar_first=True).as_euler("ZYX", degrees=True)
    true = truth(t_exp).as_euler("ZYX", degrees=True)
    before = truth(t_exp - RATE_SPAN_MS).as_euler("ZYX", degrees=True)[:, 0]
    after = truth(t_exp + RATE_SPAN_MS).as_euler("ZYX", degrees=True)[:, 0]
    rate = _wrap_deg(after - before) / (2.0 * RATE_SPAN_MS / 1000.0)
    err = _wrap_deg(payload - true)
    return [PoseError(float(t), float(e[2]), float(e[1]), float(e[0]), float(r))
            for t, e, r in zip(t_exp, err, rate, strict=True)]


def _axes(errors: list[PoseError]) -> dict[str, Any]:
    out: dict[str, Any] = {"n": len(errors)}
    for axis in ("roll_deg", "pitch_deg", "yaw_deg"):
        v = np.array([getattr(e, axis) for e in errors], np.float64)
        out[axis] = ({"mean": float(v.mean()), "rms": float(np.sqrt(np.mean(v**2)))} if len(v)
                     else {"mean": None, "rms": None})
    return out


def pose_error_summary(exposures_jsonl: Path, truth_jsonl: Path, record_sqlite: Path,
                       turn_rate_deg_s: float = TURN_RATE_DEG_S) -> dict[str, Any]:
    """``metrics["pose_at_exposure_deg"]``: ``n`` and each axis's mean and rms over all frame sets,
    over those taken turning right (true heading rate above ``turn_rate_deg_s``), turning left
    (below minus that) and the rest; ``n`` 0 where an input is missing.

    The two turn directions are kept apart because a time error shifts the heading error by
    ``rate * time error``, with the sign of the turn: averaged over both it would vanish."""
    paths = (Path(exposures_jsonl), Path(truth_jsonl), Path(record_sqlite))
    errors = pose_errors(*paths) if all(p.exists() for p in paths) else []
    return {"all": _axes(errors),
            "turning_right": _axes([e for e in errors if e.yaw_rate_deg_s > turn_rate_deg_s]),
            "turning_left": _axes([e for e in errors if e.yaw_rate_deg_s < -turn_rate_deg_s]),
            "straight": _axes([e for e in errors if abs(e.yaw_rate_deg_s) <= turn_rate_deg_s]),
            "turn_rate_deg_s": turn_rate_deg_s}
