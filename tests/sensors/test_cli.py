"""``payload-app calibrate`` through the real CLI entry point."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from payload_app.cli import main
from payload_app.sensors.calibration import load_calibration
from payload_app.types import Modality

REPO = Path(__file__).resolve().parents[2]
H = np.array([[0.61, 0.01, -2.0], [0.0, 0.59, 1.5], [0.0, 1e-5, 1.0]])


def _pairs(path: Path, n: int = 25) -> None:
    rng = np.random.default_rng(5)
    src = rng.uniform([0, 0], [640, 512], (n, 2))
    dst = cv2.perspectiveTransform(src.reshape(-1, 1, 2), H).reshape(-1, 2)
    rows = "".join(f"{a},{b},{c},{d}\n" for (a, b), (c, d) in zip(src, dst, strict=True))
    path.write_text("u_src,v_src,u_dst,v_dst\n" + rows)


def test_calibrate_new_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _pairs(tmp_path / "pairs.csv")
    out = tmp_path / "cal.toml"
    rc = main(["calibrate", "--pairs", str(tmp_path / "pairs.csv"), "--camera", "thermal", "--size", "640x512",
               "--out", str(out), "--latency-ms", "25"])  # fmt: skip
    assert rc == 0
    printed = capsys.readouterr().out
    assert "25/25 inliers" in printed and "RMS 0.0" in printed
    cam = load_calibration(out).for_modality(Modality.THERMAL)
    assert cam is not None and cam.latency_ms == 25.0
    assert np.allclose(cam.homography_matrix, H, atol=1e-6)


def test_calibrate_updates_a_base_file_keeping_intrinsics(tmp_path: Path) -> None:
    _pairs(tmp_path / "pairs.csv")
    out = tmp_path / "mine.toml"
    base = REPO / "config/calibration/paper_payload.example.toml"
    assert main(["calibrate", "--pairs", str(tmp_path / "pairs.csv"), "--camera", "thermal",
                 "--base", str(base), "--out", str(out)]) == 0  # fmt: skip
    rig, before = load_calibration(out), load_calibration(base)
    assert rig.cameras["thermal"].camera_matrix == before.cameras["thermal"].camera_matrix
    assert rig.cameras["rgb"] == before.cameras["rgb"]
    assert "# camera thermal: homography from pairs.csv" in out.read_text()


def test_calibrate_bad_inputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "few.csv").write_text("1,2,3,4\n")
    args = ["calibrate", "--pairs", str(tmp_path / "few.csv"), "--camera", "thermal", "--size", "640x512",
            "--out", str(tmp_path / "x.toml")]  # fmt: skip
    assert main(args) == 2 and "at least 4" in capsys.readouterr().err
    _pairs(tmp_path / "p.csv")
    args = ["calibrate", "--pairs", str(tmp_path / "p.csv"), "--camera", "lwir2", "--out", str(tmp_path / "x.toml")]
    assert main(args) == 2 and "--modality" in capsys.readouterr().err
    assert main([*args, "--modality", "thermal"]) == 2 and "--size" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*args, "--size", "big"])


def test_sensors_check_on_a_replayed_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    (tmp_path / "data/images").mkdir(parents=True)
    for i in range(3):
        np.save(tmp_path / f"data/images/frame_{i:05d}.npy", np.full((301, 391, 5), 10 * i, np.uint8))
    profile = tmp_path / "replay.toml"
    profile.write_text(f'[sensors]\nsource = "replay"\nreplay_dir = "{tmp_path / "data"}"\nreplay_loop = true\n')
    rc = main(["sensors-check", "--config", str(profile), "--frames", "4", "--save", str(tmp_path / "rec")])
    out = capsys.readouterr()
    assert rc == 0, out.err
    report = json.loads(out.out)
    assert rc == 0 and report["frame_sets"] == [["rgb", "thermal", "event"]] * 4
    assert [c["connected"] for c in report["health"]["cameras"]] == [True, True, True]
    assert len(list((tmp_path / "rec/images").glob("*.npy"))) == 4
    profile.write_text('[sensors]\nsource = "opencv"\n')
    assert main(["sensors-check", "--config", str(profile)]) == 2
    assert "no camera has a device" in capsys.readouterr().err
