"""Pose-at-exposure error: a frame set's attitude against the truth at its true exposure."""

from __future__ import annotations

import json
import sqlite3
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from payload_app.report.record_schema import DDL
from sitl.autopilot.truth_log import TruthSample
from sitl.pose_error import pose_error_summary

EPOCH_NS = 7_000_000_000
"""Host ns at autopilot boot time 0 (any offset: the two clocks are only matched through the files)."""


def _yaw_deg(t_boot_ms: np.ndarray) -> np.ndarray:
    """Straight on heading 30 deg for 5 s, then a right turn at 20 deg/s."""
    return 30.0 + 20.0 * np.clip(t_boot_ms / 1000.0 - 5.0, 0.0, None)


def _q_wxyz(yaw_deg: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    zyx = np.column_stack([yaw_deg, np.zeros_like(yaw_deg), np.full_like(yaw_deg, roll_deg)])
    rot = Rotation.from_euler("ZYX", zyx, degrees=True)
    return rot.as_quat(scalar_first=True)


def _flight(tmp_path: Path, stamp_early_ms: float, heading_bias_deg: float) -> tuple[Path, Path, Path]:
    t_truth = np.arange(0.0, 12_000.0, 20.0)
    with (tmp_path / "truth.jsonl").open("w") as f:
        for t, q in zip(t_truth, _q_wxyz(_yaw_deg(t_truth), roll_deg=-20.0), strict=True):
            sample = TruthSample(t / 1000.0, EPOCH_NS + round(t * 1e6), float(t), 47.4, 8.5, 588.0, 100.0,
                                 (0.0, 0.0, -100.0), (10.0, 0.0, 0.0), tuple(q.tolist()))  # type: ignore[arg-type]
            f.write(json.dumps(asdict(sample)) + "\n")
    t_exp = np.arange(1_000.0, 11_000.0, 250.0)
    with (tmp_path / "exposures.jsonl").open("w") as f:
        for t in t_exp:
            f.write(json.dumps({"t_exposure_mono_ns": EPOCH_NS + round(t * 1e6), "t_boot_ms": float(t),
                                "tags": {}}) + "\n")
    db = tmp_path / "record.sqlite"
    con = sqlite3.connect(db)
    for ddl in DDL:
        con.execute(ddl)
    t_stamp = t_exp - stamp_early_ms  # the payload's pose belongs to its (early) stamp
    for k, (t, q) in enumerate(zip(t_stamp, _q_wxyz(_yaw_deg(t_stamp) + heading_bias_deg, -20.0), strict=True)):
        con.execute("INSERT INTO frame_sets (seq, t_mono_ns, t_boot_ms, modalities, q_w, q_x, q_y, q_z) "
                    "VALUES (?, ?, ?, 7, ?, ?, ?, ?)", (k, EPOCH_NS + round(t * 1e6), float(t), *q.tolist()))
    con.execute("INSERT INTO frame_sets (seq, t_mono_ns, modalities) VALUES (99, 0, 7)")  # no pose: left out
    con.commit()
    con.close()
    return tmp_path / "exposures.jsonl", tmp_path / "truth.jsonl", db


def test_a_stamp_20_ms_early_shows_as_heading_error_only_while_turning(tmp_path: Path) -> None:
    summary = pose_error_summary(*_flight(tmp_path, stamp_early_ms=20.0, heading_bias_deg=1.0))
    straight, right, left = summary["straight"], summary["turning_right"], summary["turning_left"]
    assert straight["n"] >= 14 and right["n"] >= 20 and left["n"] == 0, summary
    assert straight["yaw_deg"]["mean"] == pytest.approx(1.0, abs=0.01)
    assert right["yaw_deg"]["mean"] == pytest.approx(1.0 - 20.0 * 0.020, abs=0.02)  # rate x time error
    for part in (straight, right):
        assert abs(part["roll_deg"]["mean"]) < 0.01 and abs(part["pitch_deg"]["mean"]) < 0.01, part
    assert summary["all"]["n"] == straight["n"] + right["n"]


def test_stamps_at_the_exposure_leave_the_bias_alone(tmp_path: Path) -> None:
    summary = pose_error_summary(*_flight(tmp_path, stamp_early_ms=0.0, heading_bias_deg=-0.5))
    assert summary["turning_right"]["yaw_deg"]["mean"] == pytest.approx(-0.5, abs=0.01)
    assert summary["all"]["yaw_deg"]["rms"] == pytest.approx(0.5, abs=0.01)


def test_missing_inputs_give_an_empty_summary(tmp_path: Path) -> None:
    summary = pose_error_summary(tmp_path / "exposures.jsonl", tmp_path / "truth.jsonl", tmp_path / "record.sqlite")
    assert summary["all"] == {"n": 0, "roll_deg": {"mean": None, "rms": None},
                              "pitch_deg": {"mean": None, "rms": None}, "yaw_deg": {"mean": None, "rms": None}}
