"""Ablation grids: shipped grid files carry the paper's tables; a 2-run grid runs end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from payload_app.cli import main
from payload_app.detect.ablate import GridError, load_grid, results_markdown, write_results
from tests.detect.test_data_toy import make_toy_dataset

GRIDS = Path(__file__).resolve().parents[2] / "config" / "ablations"
EXPECTED_RUNS = {
    "backbone": 5,
    "gaff_phase1": 8,
    "gaff_phase2": 11,
    "cssa": 21,
    "modality": 7,
    "mage_bite": 3,
    "daynight": 3,
}


@pytest.mark.parametrize("name", sorted(EXPECTED_RUNS))
def test_shipped_grids_validate(name: str) -> None:
    grid = load_grid(GRIDS / f"{name}.toml")
    assert grid.name == name and grid.paper_table.startswith("Table")
    assert len(grid.runs) == EXPECTED_RUNS[name]
    for run in grid.runs:
        grid.model_config(run)  # builds the fusion block once: options must be valid
        grid.train_config(run, Path("data"), Path("out"))
        if not run.paper:  # a row of ours (single-modality baselines): the note says so
            assert "not in the paper" in run.note, run.name
            continue
        assert 60.0 < run.paper["map"] < 90.0, run.name


def test_grids_hold_the_papers_numbers() -> None:
    runs = {r.name: r for r in load_grid(GRIDS / "cssa.toml").runs}
    assert runs["s1 tau 0.5"].paper == {"map": 83.44, "map50": 97.45}
    assert load_grid(GRIDS / "cssa.toml").model_config(runs["s34 tau 0.7"]).stages == (3, 4)
    backbone = {r.name: r for r in load_grid(GRIDS / "backbone.toml").runs}
    assert backbone["MiT-B1"].paper["params_m"] == 60.01
    gaff = load_grid(GRIDS / "gaff_phase2.toml")
    best = next(r for r in gaff.runs if r.paper["map"] == 83.78)
    assert gaff.model_config(best).fusion_options == {"se_ratio": 8, "guidance": "separate", "merge": "direct"}
    daynight = {r.name: r for r in load_grid(GRIDS / "daynight.toml").runs}
    assert daynight["Night-only"].train == {"train_condition": "night"}
    assert [r.name for r in load_grid(GRIDS / "modality.toml").references][:2] == ["YOLOv11-RGBT", "DetFusion"]


def test_bad_grids_name_the_problem(tmp_path: Path) -> None:
    def grid(text: str) -> Path:
        path = tmp_path / "g.toml"
        path.write_text(text)
        return path

    with pytest.raises(GridError, match="not found"):
        load_grid(tmp_path / "missing.toml")
    with pytest.raises(GridError, match="cannot read"):
        load_grid(grid("[[runs]\n"))
    with pytest.raises(GridError, match="no \\[\\[runs\\]\\]"):
        load_grid(grid("[grid]\nname='x'\n"))
    with pytest.raises(GridError, match="duplicate"):
        load_grid(grid("[[runs]]\nname='a'\n[[runs]]\nname='a'\n"))
    with pytest.raises(GridError, match="unknown keys"):
        load_grid(grid("[[runs]]\nname='a'\nmodle={}\n"))
    with pytest.raises(GridError, match="paper keys"):
        load_grid(grid("[[runs]]\nname='a'\npaper={mAP=1}\n"))
    bad = load_grid(grid("[[runs]]\nname='a'\nmodel={backbone='mit_b9'}\n"))
    with pytest.raises(GridError, match=r"run .a.*backbone"):
        bad.model_config(bad.runs[0])
    sched = load_grid(grid("[schedule]\nepoch=3\n[[runs]]\nname='a'\n"))
    with pytest.raises(GridError, match="unknown training keys"):
        sched.train_config(sched.runs[0], tmp_path, tmp_path)


def test_two_run_grid_end_to_end_via_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = make_toy_dataset(tmp_path / "ds", n_frames=8)
    grid = tmp_path / "tiny.toml"
    grid.write_text(
        """
[grid]
name = "tiny"
title = "Two tiny configurations"
paper_table = "Table 4 (excerpt)"
[base]
backbone = "mit_tiny"
fpn_channels = 16
box_head_dim = 32
rpn_post_nms_top_n_train = 50
rpn_post_nms_top_n_test = 50
[schedule]
optimizer = "adamw"
epochs = 1
batch_size = 2
workers = 0
device = "cpu"
warmup_iters = 1
progress = false
tensorboard = false
split = { mode = "random", fractions = [0.5, 0.25, 0.25] }
[[runs]]
name = "MAGE+BiTE s1234"
model = { fusion = "mage_bite", stages = [1, 2, 3, 4] }
paper = { map = 84.24, map50 = 98.95 }
[[runs]]
name = "CSSA s1 tau 0.5"
model = { fusion = "cssa", stages = [1], fusion_options = { tau = 0.5 } }
paper = { map = 83.44, map50 = 97.45 }
[[reference]]
name = "YOLOv11-RGBT"
paper = { map = 82.08 }
"""
    )
    out = tmp_path / "abl"
    assert main(["ablate", "--grid", str(grid), "--data", str(data), "--out", str(out), "--max-iters", "2"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert [r["name"] for r in doc["runs"]] == ["MAGE+BiTE s1234", "CSSA s1 tau 0.5"]
    assert all(r["status"] == "ok" and r["split"] == "test" and r["steps"] == 2 for r in doc["runs"])
    assert doc["runs"][1]["config"].startswith("mit_tiny cssa(tau=0.5) s1 R+T+E")
    table = (out / "results.md").read_text()
    assert "| MAGE+BiTE s1234 |" in table and "| 84.24 |" in table and "| YOLOv11-RGBT |" in table
    assert (out / "CSSA_s1_tau_0.5" / "best.pt").exists()
    # A second call finds both runs done and trains nothing.
    mtime = (out / "CSSA_s1_tau_0.5" / "best.pt").stat().st_mtime_ns
    assert main(["ablate", "--grid", str(grid), "--data", str(data), "--out", str(out)]) == 0
    assert (out / "CSSA_s1_tau_0.5" / "best.pt").stat().st_mtime_ns == mtime
    assert "Two tiny configurations" in capsys.readouterr().out
    # --also-eval: the finished runs are evaluated on every frame of another dataset, not retrained
    unseen = make_toy_dataset(tmp_path / "unseen", n_frames=5, seed=7)
    assert main(["ablate", "--grid", str(grid), "--data", str(data), "--out", str(out),
                 "--also-eval", f"unseen={unseen}"]) == 0
    assert (out / "CSSA_s1_tau_0.5" / "best.pt").stat().st_mtime_ns == mtime
    doc = json.loads((out / "results.json").read_text())
    for r in doc["runs"]:
        entry = r["also_eval"]["unseen"]
        assert entry["data"] == str(unseen) and entry["split"] == "all" and entry["frames"] == 5, entry
        assert 0.0 <= entry["metrics"]["overall"]["map50"] <= 1.0
        assert r["data"] == str(data) and r["setup"]["schedule"] == {"max_iters": 2}, r["setup"]
    assert "| unseen mAP50 |" in (out / "results.md").read_text()
    assert main(["ablate", "--grid", str(grid), "--data", str(data), "--out", str(out),
                 "--also-eval", f"gone={tmp_path / 'missing'}"]) == 2
    assert "also_eval gone=" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["ablate", "--grid", str(grid), "--data", str(data), "--out", str(out), "--also-eval", "no-name"])
    assert "expected NAME=DIR" in capsys.readouterr().err
    assert main(["ablate", "--grid", str(grid), "--data", str(data), "--out", str(out), "--only", "nope"]) == 2
    # fine-tuning would replace every run's model with the checkpoint's: refused
    assert main(["ablate", "--grid", str(grid), "--data", str(data), "--out", str(out),
                 "--init-from", str(out / "CSSA_s1_tau_0.5" / "best.pt")]) == 2
    assert "--init-from is not for ablate" in capsys.readouterr().err


def test_failed_run_is_tabulated() -> None:
    grid = load_grid(GRIDS / "mage_bite.toml")
    rows = [{"name": "BiTE-only", "config": "x", "paper": {"map": 76.88}, "status": "failed", "error": "OOM"}]
    table = results_markdown(grid, rows)
    assert "failed: OOM" in table and "76.88" in table


def test_rows_of_separate_calls_are_merged_in_grid_order(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Two processes (or two ``--only`` calls) writing into one OUT keep each other's rows."""
    grid = load_grid(GRIDS / "modality.toml")
    first, second = grid.runs[0].name, grid.runs[2].name

    def row(name: str) -> dict[str, object]:
        return {"name": name, "config": "x", "paper": {}, "status": "ok", "metrics": {"overall": {"map": 0.5}}}

    write_results(grid, [row(second)], tmp_path)
    write_results(grid, [row(first)], tmp_path)  # the other process, which knows nothing of `second`
    doc = json.loads((tmp_path / "results.json").read_text())
    assert [r["name"] for r in doc["runs"]] == [first, second]
    assert f"| {first} |" in (tmp_path / "results.md").read_text()
    # a corrupt file is set aside, not overwritten
    (tmp_path / "results.json").write_text("{not json")
    write_results(grid, [row(first)], tmp_path)
    assert [r["name"] for r in json.loads((tmp_path / "results.json").read_text())["runs"]] == [first]
    assert (tmp_path / "results.json.corrupt").read_text() == "{not json"
    assert "unreadable" in caplog.text


def test_single_stream_runs_are_described_without_a_fusion() -> None:
    from payload_app.detect.ablate import _describe

    grid = load_grid(GRIDS / "modality.toml")
    runs = {r.name: r for r in grid.runs}
    assert _describe(grid.model_config(runs["Thermal"])) == "mit_b1 single stream T"
    assert _describe(grid.model_config(runs["RGB+Event"])) == "mit_b1 mage_bite s1234 R+E"
