"""Dataset reader: layout, every bad-data case, splits without leakage, channel statistics."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from payload_app.detect.data import (
    IMAGENET_MEAN_RGB,
    DatasetIndex,
    DetectionDataset,
    SplitSpec,
    collate_detection,
    compute_channel_stats,
    frame_condition,
    parse_yolo_labels,
    resolve_splits,
    split_frames,
)
from tests.detect.test_data_toy import make_toy_dataset


def test_yolo_to_pixels_and_labels() -> None:
    boxes, labels, issues = parse_yolo_labels(
        "0 0.5 0.5 0.2 0.4\n", width_px=100, height_px=50, num_classes=1, source="x.txt"
    )
    assert issues == []
    np.testing.assert_allclose(boxes, [[40.0, 15.0, 60.0, 35.0]])
    assert labels.tolist() == [1]  # YOLO class 0 -> torchvision label 1 (0 is background)


def test_bad_label_lines_are_skipped_clipped_or_dropped() -> None:
    text = "\n".join(
        [
            "0 0.5 0.5 0.2 0.2",  # fine
            "0 0.5 0.5 0.2",  # 4 fields
            "0 a 0.5 0.2 0.2",  # non-numeric
            "0 nan 0.5 0.2 0.2",  # non-finite
            "3 0.5 0.5 0.2 0.2",  # unknown class
            "0.5 0.5 0.5 0.2 0.2",  # fractional class
            "0 0.98 0.5 0.2 0.2",  # sticks out on the right: clipped
            "0 0.9 0.5 0.200001 0.2",  # rounding: 0.0001 px out, clipped silently
            "0 1.5 0.5 0.2 0.2",  # entirely outside: dropped
            "0 0.5 0.5 0.0 0.2",  # zero width: dropped
        ]
    )
    boxes, labels, issues = parse_yolo_labels(text, width_px=100, height_px=100, num_classes=1, source="f.txt")
    kinds = [i.kind for i in issues]
    assert kinds.count("bad_label_line") == 3
    assert kinds.count("unknown_class") == 2
    assert kinds.count("box_clipped") == 1
    assert kinds.count("box_dropped") == 2
    assert all(i.path.startswith("f.txt:") for i in issues)
    assert len(labels) == 3
    np.testing.assert_allclose(boxes[1], [88.0, 40.0, 100.0, 60.0])
    assert boxes[2, 2] == 100.0


def test_every_bad_file_case_is_reported_and_skipped(tmp_path: Path) -> None:
    root = make_toy_dataset(tmp_path / "ds", n_frames=10)
    img, lab = root / "images", root / "labels"
    np.save(img / "frame_00001.npy", np.zeros((64, 80, 3), np.uint8))  # wrong channel count
    np.save(img / "frame_00002.npy", np.zeros((64, 80, 5), np.float32))  # wrong dtype
    (img / "frame_00003.npy").write_bytes(b"not a numpy file")  # corrupt
    raw = (img / "frame_00004.npy").read_bytes()
    (img / "frame_00004.npy").write_bytes(raw[: len(raw) // 2])  # truncated
    (lab / "frame_00005.txt").unlink()  # missing label file
    (lab / "frame_00006.txt").write_text("")  # empty labels: kept as a negative
    (lab / "frame_00007.txt").write_bytes(b"\xff\xfe\x00bad")  # undecodable
    (lab / "frame_00099.txt").write_text("0 0.5 0.5 0.1 0.1\n")  # orphan label
    index = DatasetIndex(root)
    report = index.report()
    counts = report.counts()
    assert counts["bad_image_shape"] == 1
    assert counts["bad_image_dtype"] == 1
    assert counts["corrupt_image"] == 2
    assert counts["missing_label_file"] == 1
    assert counts["empty_labels"] == 1
    assert counts["unreadable_label_file"] == 1
    assert counts["orphan_label_file"] == 1
    assert report.frames_found == 10
    assert report.frames_usable == 4  # 0, 6 (negative), 8, 9
    assert index.stems == ["frame_00000", "frame_00006", "frame_00008", "frame_00009"]
    named = {Path(i.path.split(":")[0]).name for i in report.issues}
    assert {"frame_00001.npy", "frame_00003.npy", "frame_00005.txt", "frame_00099.txt"} <= named
    assert "frames usable" in report.summary()
    # A missing label file may instead be kept as a negative.
    assert "frame_00005" in DatasetIndex(root, missing_labels="empty").stems


def test_expected_size_and_bad_arguments(tmp_path: Path) -> None:
    root = make_toy_dataset(tmp_path / "ds", n_frames=2)
    assert DatasetIndex(root, expected_hw=(301, 391)).stems == []
    with pytest.raises(FileNotFoundError, match="images"):
        DatasetIndex(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="missing_labels"):
        DatasetIndex(root, missing_labels="drop")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="num_classes"):
        DatasetIndex(root, num_classes=0)


def test_image_that_breaks_mid_epoch_is_dropped_not_fatal(tmp_path: Path) -> None:
    root = make_toy_dataset(tmp_path / "ds", n_frames=3)
    index = DatasetIndex(root)
    ds = DetectionDataset(index, index.stems)
    (root / "images" / "frame_00001.npy").write_bytes(b"garbage after the scan")
    images, _targets = collate_detection([ds[i] for i in range(len(ds))])
    assert len(images) == 2
    assert ds.runtime_issues[0].kind == "corrupt_image"
    assert index.report(ds.runtime_issues).counts()["corrupt_image"] == 1


def test_sample_format(tmp_path: Path) -> None:
    root = make_toy_dataset(tmp_path / "ds", n_frames=2)
    index = DatasetIndex(root)
    image, target = DetectionDataset(index, index.stems)[0]  # type: ignore[misc]
    assert image.shape == (5, 64, 80) and image.dtype == torch.float32
    assert float(image.min()) >= 0.0 and float(image.max()) <= 1.0
    assert target["boxes"].shape == (2, 4) and target["labels"].tolist() == [1, 1]
    assert target["orig_size"].tolist() == [64, 80]


def test_split_files_accept_stems_and_paths(tmp_path: Path) -> None:
    root = make_toy_dataset(tmp_path / "ds", n_frames=8, split_files=True)
    (root / "test.txt").write_text("frame_00000\nframe_12345\n")
    index = DatasetIndex(root)
    splits = resolve_splits(index, SplitSpec("auto"))
    assert splits["train"] == [f"frame_{i:05d}" for i in range(6)]
    assert splits["val"] == ["frame_00006", "frame_00007"]  # listed as images/<stem>.npy
    assert splits["test"] == ["frame_00000"]
    assert index.report().counts()["unknown_split_entry"] == 1
    with pytest.raises(FileNotFoundError):
        resolve_splits(DatasetIndex(make_toy_dataset(tmp_path / "b", n_frames=2)), SplitSpec("files"))


def _neighbour_leaks(splits: dict[str, list[str]], n: int) -> int:
    where = {s: k for k, v in splits.items() for s in v}
    names = [f"frame_{i:05d}" for i in range(n)]
    return sum(
        1
        for a, b in itertools.pairwise(names)
        if a in where and b in where and where[a] != where[b] and "train" in (where[a], where[b])
    )


def test_sequence_split_does_not_leak_but_random_does() -> None:
    n = 400
    stems = [f"frame_{i:05d}" for i in range(n)]
    seq = split_frames(stems, SplitSpec("sequence", block_len=40, guard_frames=1, seed=3))
    rnd = split_frames(stems, SplitSpec("random", seed=3))
    for splits in (seq, rnd):
        sets = [set(v) for v in splits.values()]
        assert not (sets[0] & sets[1]) and not (sets[0] & sets[2]) and not (sets[1] & sets[2])
        assert len(splits["train"]) > 0.7 * n and len(splits["val"]) > 0 and len(splits["test"]) > 0
    assert _neighbour_leaks(seq, n) == 0
    assert _neighbour_leaks(rnd, n) > 50
    # Deterministic for a seed.
    assert split_frames(stems, SplitSpec("sequence", block_len=40, seed=3)) == split_frames(
        stems, SplitSpec("sequence", block_len=40, seed=3)
    )


def test_sequence_split_keeps_manifest_sequences_whole(tmp_path: Path) -> None:
    stems = [f"frame_{i:05d}" for i in range(30)]
    sequence_of = {s: i // 10 for i, s in enumerate(stems)}
    splits = split_frames(stems, SplitSpec("sequence", fractions=(1, 1, 1), guard_frames=0), sequence_of=sequence_of)
    for part in splits.values():
        assert len({sequence_of[s] for s in part}) == 1 and len(part) == 10


def test_split_spec_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="mode"):
        SplitSpec("leaky")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="fractions"):
        SplitSpec(fractions=(0.8, -0.1, 0.3))
    with pytest.raises(ValueError, match="block_len"):
        SplitSpec(block_len=0)


def test_channel_stats_from_training_split(tmp_path: Path) -> None:
    root = make_toy_dataset(tmp_path / "ds", n_frames=4)
    index = DatasetIndex(root)
    stats = compute_channel_stats(index, index.stems[:2])
    assert stats.mean5[:3] == IMAGENET_MEAN_RGB
    te = np.stack([np.load(root / "images" / f"{s}.npy")[:, :, 3:5] for s in index.stems[:2]]) / 255.0
    np.testing.assert_allclose(stats.mean5[3:], te.reshape(-1, 2).mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats.std5[3:], te.reshape(-1, 2).std(0), rtol=1e-6)
    assert stats.frames_used == 2
    code = compute_channel_stats(index, index.stems, mode="published_code")
    assert code.mean5[3] == pytest.approx(0.5 / 255)
    with pytest.raises(ValueError, match="empty"):
        compute_channel_stats(index, [])
    with pytest.raises(ValueError, match="normalization mode"):
        compute_channel_stats(index, index.stems, mode="zscore")  # type: ignore[arg-type]


def test_lenient_manifest_shapes(tmp_path: Path) -> None:
    assert frame_condition({"time_of_day": "Night"}) == "night"
    assert frame_condition({"night": True}) == "night"
    assert frame_condition({"is_night": False}) == "day"
    assert frame_condition({"illumination": "daylight"}) == "day"
    assert frame_condition({"weather": "rain"}) is None
    root = make_toy_dataset(tmp_path / "ds", n_frames=2)
    (root / "manifest.json").write_text(json.dumps({"frame_00000": {"night": True}, "frame_00001": {"day": True}}))
    index = DatasetIndex(root)
    assert [index.records[s].condition for s in index.stems] == ["night", "day"]
    (root / "manifest.json").write_text("{broken")
    index = DatasetIndex(root)
    assert index.report().counts() == {"bad_manifest": 1}
    assert index.records["frame_00000"].condition is None
