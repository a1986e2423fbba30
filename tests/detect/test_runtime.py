"""The detector runtime: checkpoint loading, worker thread, Detection outputs, masking, errors."""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from payload_app.detect import CheckpointError, save_checkpoint
from payload_app.detect.runtime import DetectorRuntime, DetectorUnavailable
from payload_app.detect.settings import DetectorSettings
from payload_app.types import Detection, FrameSet, Modality
from tests.detect.test_models_support import tiny_detector


def _frame(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(301, 391, 5), dtype=np.uint8)


@pytest.fixture
def checkpoint(tmp_path: Path) -> Path:
    model = tiny_detector()
    return save_checkpoint(tmp_path / "tiny.pt", model, model.config, normalization=model.normalization)


def _settings(checkpoint: Path, **kw: object) -> DetectorSettings:
    base: dict[str, object] = {"checkpoint": checkpoint, "device": "cpu", "score_threshold": 0.0, "warmup_runs": 1}
    return DetectorSettings.model_validate({**base, **kw})


def test_async_detect_returns_detections_on_the_worker_thread(checkpoint: Path) -> None:
    async def run() -> list[Detection]:
        async with DetectorRuntime(_settings(checkpoint)) as runtime:
            frame = FrameSet(seq=1, t_mono_ns=0, image=_frame(), modalities=Modality.RGB | Modality.THERMAL)
            detections = await runtime.detect(frame)
            assert runtime.latency is not None and runtime.latency.count == 1
            return detections

    detections = asyncio.run(run())
    assert detections and all(isinstance(d, Detection) for d in detections)
    for d in detections:
        x0, y0, x1, y1 = d.box_xyxy_px
        assert 0 <= x0 < x1 <= 391 and 0 <= y0 < y1 <= 301
        assert d.modalities == Modality.RGB | Modality.THERMAL and d.class_id == 1


def test_sync_detect_masks_a_failed_sensor_and_thresholds(checkpoint: Path) -> None:
    image = _frame()
    changed = image.copy()
    changed[..., 4] = 255 - changed[..., 4]
    with DetectorRuntime(_settings(checkpoint)) as runtime:
        masked_a = runtime.detect_sync(image, Modality.RGB | Modality.THERMAL)
        masked_b = runtime.detect_sync(changed, Modality.RGB | Modality.THERMAL)
        assert masked_a == masked_b
        assert runtime.detect_sync(image, Modality.NONE) == []
    with DetectorRuntime(_settings(checkpoint, score_threshold=0.99)) as strict:
        assert all(d.score >= 0.99 for d in strict.detect_sync(image))


def test_worker_is_a_single_named_thread(checkpoint: Path) -> None:
    with DetectorRuntime(_settings(checkpoint)) as runtime:
        runtime.detect_sync(_frame())
        names = [t.name for t in threading.enumerate() if t.name.startswith("detector")]
    assert len(names) == 1
    assert not [t for t in threading.enumerate() if t.name.startswith("detector")]


def test_proposals_and_threshold_are_applied(checkpoint: Path) -> None:
    model = tiny_detector()
    with DetectorRuntime(_settings(checkpoint, proposals=7, pre_nms_proposals=30), model=model):
        assert model.rpn.post_nms_top_n() == 7 and model.rpn.pre_nms_top_n() == 30
        assert model.roi_heads.score_thresh == 0.0


def test_inference_failure_yields_no_detections(checkpoint: Path) -> None:
    model = tiny_detector()
    with DetectorRuntime(_settings(checkpoint, warmup_runs=0), model=model) as runtime:
        model.rpn.head.conv[0][0] = torch.nn.Conv2d(3, 32, 3)  # breaks the graph: wrong input width
        assert runtime.detect_sync(_frame()) == []
        assert runtime.errors == 1


def test_bad_frames_are_rejected(checkpoint: Path) -> None:
    with DetectorRuntime(_settings(checkpoint)) as runtime:
        with pytest.raises(ValueError, match=r"uint8 array of shape \(301, 391, 5\)"):
            runtime.detect_sync(np.zeros((301, 391, 3), dtype=np.uint8))
        with pytest.raises(ValueError, match="uint8"):
            runtime.detect_sync(np.zeros((301, 391, 5), dtype=np.float32))


def test_not_started_missing_and_unset_checkpoints(tmp_path: Path) -> None:
    with pytest.raises(DetectorUnavailable, match="not started"):
        DetectorRuntime(DetectorSettings()).detect_sync(_frame())
    with pytest.raises(CheckpointError, match="not found"):
        DetectorRuntime(_settings(tmp_path / "none.pt")).start()
    with pytest.raises(DetectorUnavailable, match="checkpoint is not set"):
        DetectorRuntime(DetectorSettings(device="cpu")).start()


def test_untrained_preset_for_smoke_runs() -> None:
    settings = DetectorSettings(device="cpu", untrained_preset="test_tiny", warmup_runs=0)
    with DetectorRuntime(settings) as runtime:
        assert isinstance(runtime.detect_sync(_frame()), list)


def test_bad_settings() -> None:
    with pytest.raises(ValidationError, match="device must be auto, cpu, cuda or cuda:N"):
        DetectorSettings(device="tpu")
    with pytest.raises(ValidationError):
        DetectorSettings(proposals=0)


@pytest.mark.skipif(torch.cuda.is_available(),
                    reason="checks the error of device=cuda without a GPU; with one, cuda is valid (no error)")
def test_cuda_without_gpu_is_a_clear_error(checkpoint: Path) -> None:
    with pytest.raises(ValueError, match="CUDA is not available"):
        DetectorRuntime(_settings(checkpoint, device="cuda")).start()


def test_onnxruntime_engine_matches_torch_engine(checkpoint: Path) -> None:
    image = _frame(3)
    with DetectorRuntime(_settings(checkpoint)) as runtime:
        eager = runtime.detect_sync(image, Modality.RGB | Modality.EVENT)
    with DetectorRuntime(_settings(checkpoint, engine="onnxruntime")) as runtime:
        exported = runtime.detect_sync(image, Modality.RGB | Modality.EVENT)
    assert len(exported) == len(eager) > 0
    for a, b in zip(eager, exported, strict=True):
        assert np.allclose(a.box_xyxy_px, b.box_xyxy_px, atol=0.1) and abs(a.score - b.score) < 1e-3
        assert b.modalities == Modality.RGB | Modality.EVENT



def test_channels_last_gives_the_same_detections(checkpoint: Path) -> None:
    image = _frame(4)
    results = []
    for channels_last in (False, True):
        with DetectorRuntime(_settings(checkpoint, channels_last=channels_last)) as runtime:
            results.append(runtime.detect_sync(image))
    assert len(results[0]) == len(results[1]) > 0
    for a, b in zip(*results, strict=True):
        assert np.allclose(a.box_xyxy_px, b.box_xyxy_px, atol=1e-2) and abs(a.score - b.score) < 1e-4


def test_onnx_export_is_cached_by_content_and_reused(checkpoint: Path, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from payload_app.detect import export

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    image = _frame(5)
    with DetectorRuntime(_settings(checkpoint, engine="onnxruntime", threads=1)) as runtime:
        first = runtime.detect_sync(image)
    cached = list((tmp_path / "cache/payload_app/onnx").glob("detector-*.onnx"))
    assert len(cached) == 1

    def no_export(*args: object, **kw: object) -> Path:
        raise AssertionError("exported again although the cache holds this model")

    monkeypatch.setattr(export, "export_model", no_export)
    with DetectorRuntime(_settings(checkpoint, engine="onnxruntime", threads=1)) as runtime:
        assert runtime.detect_sync(image) == first
    assert cached[0].exists()  # a cached file outlives the runtime


def test_export_key_changes_with_weights_and_baked_in_settings() -> None:
    from payload_app.detect.engines import export_key

    model = tiny_detector().eval()
    key = export_key(model)
    assert export_key(model) == key and len(key) == 32
    model.set_proposals(pre_nms_top_n=50, post_nms_top_n=7)
    assert export_key(model) != key
    key = export_key(model)
    model.roi_heads.score_thresh = 0.33
    assert export_key(model) != key
    key = export_key(model)
    with torch.no_grad():
        next(model.parameters()).add_(1e-3)
    assert export_key(model) != key


def test_onnx_export_falls_back_to_a_temporary_file_when_the_cache_cannot_be_written(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from payload_app.detect import export
    from payload_app.detect.engines import cached_export

    def fake_export(model: object, fmt: str, out: Path, **kw: object) -> Path:
        Path(out).write_bytes(b"onnx")
        return Path(out)

    monkeypatch.setattr(export, "export_model", fake_export)
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    path, tmp = cached_export(tiny_detector().eval(), blocker / "onnx")
    assert tmp is not None and path.read_bytes() == b"onnx" and not path.is_relative_to(blocker)
    tmp.cleanup()
    path, tmp = cached_export(tiny_detector().eval(), tmp_path / "cache")
    assert tmp is None and path.parent == tmp_path / "cache" and path.is_file()
    assert [p.name for p in (tmp_path / "cache").iterdir()] == [path.name]  # no partial file left


def test_run_summary_has_every_inference_since_warm_up(checkpoint: Path) -> None:
    with DetectorRuntime(_settings(checkpoint, threads=1, warmup_runs=2)) as runtime:
        for seed in range(3):
            runtime.detect_sync(_frame(seed))
        runtime.detect_sync(_frame(0), Modality.NONE)  # no inference: not counted
        summary = runtime.run_summary()
    assert summary["engine"] == "torch" and summary["threads"] == 1
    wall, cpu = summary["wall_ms"], summary["cpu_ms"]
    assert isinstance(wall, dict) and isinstance(cpu, dict) and wall["n"] == cpu["n"] == 3
    assert 0.0 < cpu["median"] <= wall["p95"] * 1.5
