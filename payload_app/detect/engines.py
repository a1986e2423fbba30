"""Inference engines of the detector runtime: eager PyTorch or onnxruntime.

Both take one uint8 frame (301, 391, 5) and the modalities to use, and return numpy arrays
``boxes`` (N, 4) xyxy in common-plane pixels, ``scores`` (N,), ``labels`` (N,), best first.

* :class:`TorchEngine`: the model itself (CPU or CUDA; fp16 autocast on CUDA when asked;
  channels-last conv weights when asked).
* :class:`OnnxEngine`: the model exported to ONNX at start-up (with the runtime's proposal
  count and score threshold baked in) and run by onnxruntime on CPU: the deployment path
  towards other accelerators (TensorRT/CUDA execution providers consume the same file). The
  export (~5 s of CPU for the SITL model) is cached by content (:func:`cached_export`), so a
  restart with the same model and settings loads the file in well under a second.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from payload_app.detect.model import TriModalFasterRCNN
from payload_app.detect.normalize import channel_keep
from payload_app.types import FRAME_HEIGHT_PX, FRAME_WIDTH_PX, Modality

Prediction = tuple[np.ndarray, np.ndarray, np.ndarray]

log = logging.getLogger(__name__)


class Engine(Protocol):
    def predict(self, image: np.ndarray, used: Modality) -> Prediction: ...

    def close(self) -> None: ...


def half_precision(enabled: bool) -> AbstractContextManager[object]:
    """fp16 CUDA autocast when ``enabled``, else a no-op context."""
    return torch.autocast("cuda", torch.float16) if enabled else nullcontext()


class TorchEngine:
    """Eager PyTorch inference under ``torch.inference_mode``."""

    def __init__(self, model: TriModalFasterRCNN, device: torch.device, *, half: bool, channels_last: bool) -> None:
        model = model.eval().to(device)
        self.model = model.to(memory_format=torch.channels_last) if channels_last else model
        self.device = device
        self.half = half and device.type == "cuda"

    def predict(self, image: np.ndarray, used: Modality) -> Prediction:
        tensor = torch.from_numpy(image).to(self.device).permute(2, 0, 1).float().div_(255.0)
        with torch.inference_mode(), half_precision(self.half):
            out = self.model([tensor], modality_mask=used)[0]
        return out["boxes"].float().cpu().numpy(), out["scores"].float().cpu().numpy(), out["labels"].cpu().numpy()

    def close(self) -> None:
        pass


def onnx_cache_dir() -> Path:
    """Where exported models are kept between starts: ``$XDG_CACHE_HOME/payload_app/onnx``
    (default ``~/.cache/payload_app/onnx``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "payload_app" / "onnx"


def export_key(model: TriModalFasterRCNN) -> str:
    """A digest of everything the exported graph depends on: the architecture (its repr), every
    parameter and buffer, the test-time proposal counts, score threshold and detection cap,
    the input size and the torch version."""
    digest = hashlib.sha256()
    rpn, heads = model.rpn, model.roi_heads
    settings = (repr(model), rpn._pre_nms_top_n, rpn._post_nms_top_n, rpn.nms_thresh, rpn.score_thresh,
                heads.score_thresh, heads.nms_thresh,
                heads.detections_per_img, FRAME_HEIGHT_PX, FRAME_WIDTH_PX, torch.__version__)
    digest.update(repr(settings).encode())
    for name, value in model.state_dict().items():
        digest.update(name.encode())
        digest.update(value.detach().float().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:32]


def cached_export(
    model: TriModalFasterRCNN, cache_dir: Path | None
) -> tuple[Path, tempfile.TemporaryDirectory[str] | None]:
    """The model's ONNX file: from ``cache_dir`` when exported before (same :func:`export_key`),
    else exported now (into ``cache_dir`` atomically; into a temporary directory, returned for
    cleanup, when ``cache_dir`` is None or cannot be written)."""
    from payload_app.detect.export import export_model

    if cache_dir is not None:
        path = cache_dir / f"detector-{export_key(model)}.onnx"
        if path.is_file():
            return path, None
        try:
            cache_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
            with tempfile.TemporaryDirectory(dir=cache_dir, prefix=".export-") as tmp:
                partial = export_model(model, "onnx", Path(tmp) / path.name, height=FRAME_HEIGHT_PX,
                                       width=FRAME_WIDTH_PX)
                os.replace(partial, path)
            return path, None
        except OSError as exc:
            log.warning("detector: cannot cache the ONNX export in %s (%s); exporting to a temporary file",
                        cache_dir, exc)
    tmp_dir = tempfile.TemporaryDirectory(prefix="payload-detector-")
    path = export_model(model, "onnx", Path(tmp_dir.name) / "detector.onnx", height=FRAME_HEIGHT_PX,
                        width=FRAME_WIDTH_PX)
    return path, tmp_dir


class OnnxEngine:
    """The model exported to ONNX (cached by :func:`cached_export`) and run by onnxruntime (CPU)."""

    def __init__(self, model: TriModalFasterRCNN, *, threads: int | None = None,
                 cache_dir: Path | None = None) -> None:
        from payload_app.detect.export import load_exported

        path, self._tmp = cached_export(model, cache_dir)
        self.path = path
        self._run = load_exported(path, threads=threads)

    def predict(self, image: np.ndarray, used: Modality) -> Prediction:
        chw = np.ascontiguousarray(image.transpose(2, 0, 1), dtype=np.float32)
        chw /= np.float32(255.0)  # in place: one float copy of the frame, not two
        keep = np.asarray(channel_keep(used), dtype=np.float32)
        boxes, labels, scores = self._run(chw, keep)
        return boxes, scores, labels

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()
