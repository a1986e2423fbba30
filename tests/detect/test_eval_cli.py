"""``payload-app train`` then ``payload-app eval`` on generated files; bad input gives exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from payload_app.cli import main
from tests.detect.test_data_toy import make_toy_dataset

TINY = ["--preset", "test_tiny", "--device", "cpu", "--workers", "0", "--no-progress", "--no-tensorboard"]


def test_train_then_eval_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = make_toy_dataset(tmp_path / "ds", n_frames=8)
    run = tmp_path / "run"
    args = ["train", "--data", str(data), "--out", str(run), *TINY, "--optimizer", "adamw", "--max-iters", "2"]
    args += ["--split-mode", "random", "--split-fractions", "0.5,0.25,0.25", "--input-size", "48x64"]
    assert main(args) == 0
    assert "trained 2 steps" in capsys.readouterr().out
    config = json.loads((run / "train_config.json").read_text())
    assert config["model"]["backbone"] == "mit_tiny" and config["train"]["input_size_hw"] == [48, 64]
    assert main(["eval", "--data", str(data), "--checkpoint", str(run / "best.pt"), "--device", "cpu"]) == 0
    report = json.loads((run / "eval_test.json").read_text())
    assert report["split"] == "test" and report["frames"] == 2
    # Same test frames as the training run's stored split: none of them was trained on.
    assert not set(json.loads((run / "splits.json").read_text())["train"]) & set(
        json.loads((run / "splits.json").read_text())["test"]
    )
    assert "| all | 2 | 4 |" in (run / "eval_test.md").read_text()
    assert main(["eval", "--data", str(data), "--checkpoint", str(run / "best.pt"), "--split", "all"]) == 0
    assert json.loads((run / "eval_all.json").read_text())["frames"] == 8
    # Robustness to a failed sensor: the thermal stream blanked inside the model.
    assert main(["eval", "--data", str(data), "--checkpoint", str(run / "best.pt"), "--without", "thermal"]) == 0
    assert json.loads((run / "eval_test_without_thermal.json").read_text())["without"] == ["thermal"]
    without_thermal = json.loads((run / "eval_test_without_thermal.json").read_text())["overall"]
    # The lost-sensor table: every condition on the same frames, each the same as its own --without run.
    assert main(["eval", "--data", str(data), "--checkpoint", str(run / "best.pt"), "--lost-sensors"]) == 0
    table = json.loads((run / "eval_test_lost_sensors.json").read_text())
    assert table["split"] == "test" and table["frames"] == 2
    assert list(table["conditions"]) == ["all modalities", "without rgb", "without thermal", "without event",
                                         "rgb only"]
    assert table["conditions"]["all modalities"]["all"]["map50"] == report["overall"]["map50"]
    assert table["conditions"]["without thermal"]["all"]["map50"] == without_thermal["map50"]
    assert "| without thermal |" in capsys.readouterr().out
    assert main(["eval", "--data", str(data), "--checkpoint", str(run / "best.pt"), "--lost-sensors",
                 "--without", "rgb"]) == 2
    assert "give one or the other" in capsys.readouterr().err


def test_bad_cli_input_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = make_toy_dataset(tmp_path / "ds", n_frames=2)
    assert main(["eval", "--data", str(data), "--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "checkpoint file not found" in capsys.readouterr().err
    bad_model = ["train", "--data", str(data), "--out", str(tmp_path / "r"), *TINY, "--fusion", "sum"]
    assert main(bad_model) == 2
    assert "unknown fusion 'sum'" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r"), *TINY]) == 2
    assert "no images/ directory" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--stages", "s1x"])
    with pytest.raises(SystemExit):
        main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--input-size", "big"])
