"""Proposal-budget sweep on a real (tiny) checkpoint and a small dataset in the paper's layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from payload_app.cli import main
from payload_app.detect import save_checkpoint
from payload_app.detect.proposal_sweep import format_sweep, parse_budget, sweep_proposals
from tests.detect.test_models_support import tiny_detector


def _dataset(root: Path, frames: int = 2) -> Path:
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    rng = np.random.default_rng(0)
    for i in range(frames):
        np.save(root / "images" / f"frame_{i:05d}.npy", rng.integers(0, 256, (301, 391, 5), dtype=np.uint8))
        (root / "labels" / f"frame_{i:05d}.txt").write_text("0 0.5 0.5 0.1 0.1\n")
    return root


@pytest.fixture
def checkpoint(tmp_path: Path) -> Path:
    model = tiny_detector()
    return save_checkpoint(tmp_path / "tiny.pt", model, model.config, normalization=model.normalization)


def test_sweep_reports_each_budget(tmp_path: Path, checkpoint: Path) -> None:
    rows = sweep_proposals(checkpoint, _dataset(tmp_path / "data"), budgets=[(50, 20), (20, 5)])
    assert [(r.pre_nms, r.post_nms) for r in rows] == [(50, 20), (20, 5)]
    assert all(r.frames == 2 and r.s_per_frame > 0 and r.map is not None for r in rows)
    assert "50/20" in format_sweep(rows)


def test_budget_parsing() -> None:
    assert parse_budget("500/100") == (500, 100)
    with pytest.raises(ValueError, match="PRE/POST"):
        parse_budget("500")
    with pytest.raises(ValueError, match=">= 1"):
        parse_budget("0/10")


def test_cli_proposals(tmp_path: Path, checkpoint: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _dataset(tmp_path / "data", frames=1)
    argv = ["detector", "proposals", "--checkpoint", str(checkpoint), "--data", str(data), "--budget"]
    assert main([*argv, "30/10"]) == 0
    assert "30/10" in capsys.readouterr().out
    assert main([*argv, "x"]) == 1
    assert "PRE/POST" in capsys.readouterr().err


def test_engines_check_compares_runtime_variants_on_a_dataset(tmp_path: Path, checkpoint: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from payload_app.detect.engine_check import check_engines

    data = _dataset(tmp_path / "data")
    rows = check_engines(checkpoint, data, variants=[{"engine": "torch", "threads": 1},
                                                     {"engine": "torch", "threads": 1, "channels_last": False}],
                         score_threshold=0.0)
    assert [r["frames"] for r in rows] == [2, 2] and rows[0]["map50"] is not None and rows[0]["cpu_ms_per_frame"] > 0
    assert rows[1]["vs_first"]["same_counts"] and rows[1]["vs_first"]["max_box_diff_px"] < 0.05
    argv = ["detector", "engines", "--checkpoint", str(checkpoint), "--data", str(data),
            "--variant", '{"engine": "torch", "threads": 1, "proposals": 5}']
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[0])["proposals"] == 5
    assert main([*argv[:4], "--data", str(tmp_path / "missing")]) == 2
    assert "missing" in capsys.readouterr().err
