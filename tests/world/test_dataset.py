"""Dataset writer: the paper's layout, read back by the detector's own reader; same seed, same bytes."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from payload_app.cli import main as cli_main
from payload_app.detect.data import DatasetIndex
from payload_app.geo.camera import CameraIntrinsics, CameraModel
from sitl.world.dataset import split_of_sequences, write_dataset
from sitl.world.preview import preview_mosaic, write_preview
from sitl.world.renderer import Renderer
from sitl.world.world import World
from tests.world.conftest import small_world_settings

N_FRAMES, SEQ_LEN = 6, 2


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    world = World(small_world_settings(seed=11, moving=25, parked=30, empty=False, horizon_s=200.0))
    return Renderer(world, CameraModel(CameraIntrinsics.from_hfov(60.0)))


@pytest.fixture(scope="module")
def dataset(renderer: Renderer, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    write_dataset(out, N_FRAMES, renderer, seed=7, night_fraction=0.34, seq_len=SEQ_LEN, progress=False)
    return out


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_matches_the_paper(dataset: Path) -> None:
    for i in range(N_FRAMES):
        arr = np.load(dataset / "images" / f"frame_{i:05d}.npy")
        assert arr.shape == (301, 391, 5) and arr.dtype == np.uint8
        for line in (dataset / "labels" / f"frame_{i:05d}.txt").read_text().splitlines():
            fields = line.split()
            assert fields[0] == "0" and len(fields) == 5
            assert all(0.0 <= float(v) <= 1.0 for v in fields[1:])
    splits = {name: (dataset / f"{name}.txt").read_text().split() for name in ("train", "val", "test")}
    assert splits == {"train": ["images/frame_00000.npy", "images/frame_00001.npy"],
                      "val": ["images/frame_00002.npy", "images/frame_00003.npy"],
                      "test": ["images/frame_00004.npy", "images/frame_00005.npy"]}
    manifest = json.loads((dataset / "manifest.json").read_text())
    frames = manifest["frames"]
    assert [f["stem"] for f in frames] == [f"frame_{i:05d}" for i in range(N_FRAMES)]
    assert sum(f["night"] for f in frames) == SEQ_LEN  # round(3 sequences * 0.34) = 1 night sequence
    for f in frames:
        assert f["time_of_day"] in ("day", "dusk", "night") and f["night"] == (f["time_of_day"] == "night")
        assert len(f["camera"]["q_ned_frd"]) == 4 and -150.0 <= f["camera"]["pos_ned_m"][2] <= -60.0
        labelled = [v for v in f["vehicles"] if v["labelled"]]
        assert f["vehicle_ids"] == [v["vehicle_id"] for v in labelled]


def test_detector_reader_loads_what_the_writer_wrote(dataset: Path) -> None:
    index = DatasetIndex(dataset, expected_hw=(301, 391))
    report = index.report()
    assert report.frames_usable == N_FRAMES
    assert set(report.counts()) <= {"empty_labels", "box_clipped"}
    manifest = {f["stem"]: f for f in json.loads((dataset / "manifest.json").read_text())["frames"]}
    total = 0
    for stem, record in index.records.items():
        ours = np.array([v["box_xyxy_px"] for v in manifest[stem]["vehicles"] if v["labelled"]]).reshape(-1, 4)
        np.testing.assert_allclose(record.boxes_xyxy_px, ours, atol=0.01)
        assert record.condition == ("night" if manifest[stem]["night"] else "day")
        total += len(ours)
    assert total > 0
    assert index.split_file_stems() == {
        "train": ["frame_00000", "frame_00001"], "val": ["frame_00002", "frame_00003"],
        "test": ["frame_00004", "frame_00005"]}


def test_same_seed_same_bytes_any_workers(renderer: Renderer, dataset: Path, tmp_path: Path) -> None:
    again, forked, other = tmp_path / "again", tmp_path / "forked", tmp_path / "other"
    write_dataset(again, N_FRAMES, renderer, seed=7, night_fraction=0.34, seq_len=SEQ_LEN, progress=False)
    write_dataset(forked, N_FRAMES, renderer, seed=7, night_fraction=0.34, seq_len=SEQ_LEN, progress=False,
                  workers=2)
    write_dataset(other, 2, renderer, seed=8, seq_len=SEQ_LEN, progress=False)
    reference = _digest(dataset)
    assert _digest(again) == reference
    assert _digest(forked) == reference
    assert _digest(other)["images/frame_00000.npy"] != reference["images/frame_00000.npy"]


def test_bad_arguments_are_rejected(renderer: Renderer, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="frames = 0"):
        write_dataset(tmp_path, 0, renderer, progress=False)
    with pytest.raises(ValueError, match=r"night_fraction = 1\.5"):
        write_dataset(tmp_path, 2, renderer, night_fraction=1.5, progress=False)
    with pytest.raises(ValueError, match="workers = 0"):
        write_dataset(tmp_path, 2, renderer, workers=0, progress=False)
    with pytest.raises(ValueError, match=r"wet_fraction = -0\.1"):
        write_dataset(tmp_path, 2, renderer, wet_fraction=-0.1, progress=False)


def test_wet_sequences_wash_out_only_the_thermal_channel(renderer: Renderer, dataset: Path, tmp_path: Path) -> None:
    """Half the sequences rained on: their frames carry a wash-out in the manifest and differ from
    the dry dataset's only in the thermal channel; the dry frames are the dry dataset's bytes."""
    wet = tmp_path / "wet"
    summary = write_dataset(wet, N_FRAMES, renderer, seed=7, night_fraction=0.34, wet_fraction=0.5,
                            seq_len=SEQ_LEN, progress=False)
    entries = json.loads((wet / "manifest.json").read_text())["frames"]
    dry_entries = json.loads((dataset / "manifest.json").read_text())["frames"]
    washouts = {e["sequence"]: e["thermal_washout"] for e in entries}
    assert sum(w > 0 for w in washouts.values()) == round(N_FRAMES / SEQ_LEN * 0.5)  # 3 sequences: 2 wet
    assert all(w == 0.0 or 0.96 <= w <= 0.995 for w in washouts.values()), washouts
    assert all(e["thermal_washout"] == 0.0 for e in dry_entries)
    assert summary.wet_frames == sum(e["thermal_washout"] > 0 for e in entries)
    for e, d in zip(entries, dry_entries, strict=True):
        assert e["time_of_day"] == d["time_of_day"] and e["vehicles"] == d["vehicles"]  # same scene
        a, b = np.load(wet / "images" / f"{e['stem']}.npy"), np.load(dataset / "images" / f"{e['stem']}.npy")
        np.testing.assert_array_equal(a[..., [0, 1, 2, 4]], b[..., [0, 1, 2, 4]])  # RGB and events as dry
        if e["thermal_washout"] > 0:
            assert not np.array_equal(a[..., 3], b[..., 3])
        else:
            np.testing.assert_array_equal(a[..., 3], b[..., 3])


def test_cli_stats_reports_box_contrast_by_condition(dataset: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """``dataset stats``: JSON of how well a channel shows the labelled vehicles; the frame and
    box counts add up to the manifest's, and a frame's score is its boxes' mean |contrast|."""
    from sitl.world.sensor_stats import box_contrasts

    capsys.readouterr()
    assert cli_main(["dataset", "stats", str(dataset)]) == 0
    report = json.loads(capsys.readouterr().out)
    entries = [e for e in json.loads((dataset / "manifest.json").read_text())["frames"]
               if any(v["labelled"] for v in e["vehicles"])]
    frames = report["frames"]
    assert report["channel"] == "thermal" and frames["all"]["n"] == len(entries) > 0
    assert frames["day"]["n"] + frames["night"]["n"] == frames["all"]["n"] == frames["dry"]["n"]
    assert frames["wet"] == {"n": 0, "shown_fraction": None, "median_sigma": None}
    labelled = sum(v["labelled"] for e in entries for v in e["vehicles"])
    assert sum(b["n"] for b in report["boxes"].values()) == labelled
    scores = []
    for e in entries:
        image = np.load(dataset / "images" / f"{e['stem']}.npy")[..., 3]
        scores.append(float(np.mean(np.abs(box_contrasts(image, [v["box_xyxy_px"] for v in e["vehicles"]
                                                                  if v["labelled"]])))))
    assert frames["all"]["median_sigma"] == pytest.approx(float(np.median(scores)), abs=1e-4)
    assert frames["all"]["shown_fraction"] == pytest.approx(float(np.mean(np.array(scores) >= 0.3)), abs=1e-4)

    assert cli_main(["dataset", "stats", str(dataset), "--channel", "event", "--min-sigma", "0.1"]) == 0
    assert json.loads(capsys.readouterr().out)["min_sigma"] == 0.1
    assert cli_main(["dataset", "stats", str(tmp_path / "missing")]) == 2  # no manifest: a clear error, no trace
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "manifest.json").write_text("{not json")
    assert cli_main(["dataset", "stats", str(tmp_path / "broken")]) == 2
    from sitl.world.sensor_stats import dataset_contrast_report

    with pytest.raises(ValueError, match="channel 'uv' is unknown; allowed: red, green"):
        dataset_contrast_report(dataset, "uv")


def test_splits_are_contiguous_blocks() -> None:
    assert split_of_sequences(10) == ["train"] * 8 + ["val"] + ["test"]
    assert split_of_sequences(2) == ["train", "train"]


def test_preview_mosaic_and_cli(dataset: Path, tmp_path: Path) -> None:
    mosaic = preview_mosaic(dataset, max_frames=3)
    assert mosaic.shape == (3 * 301, 3 * 391, 3)
    png = write_preview(dataset, tmp_path / "p.png", max_frames=2)
    assert png.stat().st_size > 1000
    assert cli_main(["dataset", "preview", str(dataset), "--out", str(tmp_path / "cli.png"), "--frames", "2"]) == 0
    assert (tmp_path / "cli.png").exists()
    assert cli_main(["dataset", "preview", str(tmp_path / "nowhere")]) == 2
    with pytest.raises(ValueError, match="no images"):
        preview_mosaic(tmp_path)


def test_cli_synth_rejects_bad_files_before_rendering(tmp_path: Path) -> None:
    assert cli_main(["dataset", "synth", "--out", str(tmp_path / "a"), "--frames", "2",
                     "--config", str(tmp_path / "missing.toml")]) == 2
    assert cli_main(["dataset", "synth", "--out", str(tmp_path / "b"), "--frames", "2",
                     "--scenario", str(tmp_path / "missing.toml")]) == 2
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    with pytest.raises(SystemExit):  # argparse: "argument --wet-fraction: 1.5 is outside [0, 1]"
        cli_main(["dataset", "synth", "--out", str(tmp_path / "c"), "--frames", "2", "--wet-fraction", "1.5"])


@pytest.mark.slow
def test_cli_synth_with_demo_scenario(tmp_path: Path) -> None:
    scenario = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "demo.toml"
    out = tmp_path / "demo"
    profile = Path(__file__).resolve().parents[2] / "config" / "sitl.toml"
    rc = cli_main(["dataset", "synth", "--out", str(out), "--frames", "4", "--seed", "2", "--scenario", str(scenario),
                   "--config", str(profile), "--seq-len", "2", "--no-progress", "--workers", "1",
                   "--wet-fraction", "0.5"])
    assert rc == 0
    frames = json.loads((out / "manifest.json").read_text())["frames"]
    assert len(frames) == 4
    assert sorted(f["thermal_washout"] > 0 for f in frames) == [False, False, True, True]  # one of two sequences
    assert all(-110.0 < f["camera"]["pos_ned_m"][2] < -80.0 for f in frames)  # the demo flies at 100 m AGL
