"""Inference engines of the detector runtime: eager PyTorch or onnxruntime.

Both take one uint8 frame (301, 391, 5) and the modalities to use, and return numpy arrays
``boxes`` (N, 4) xyxy in common-plane pixels, ``scores`` (N,), ``labels`` (N,), best first.

* :class:`TorchEngine`: the model itself (CPU or CUDA; fp16 autocast on CUDA when asked;
  channels-last conv weights when asked).
* :class:`OnnxEngine`: the model exported to ONNX at start-up (with the runtime's proposal
  count and score threshold baked in) and run by onnxruntime on CPU: the deployment path
  towards other accelerators (TensorRT/CUDA execution providers consume the same file).
"""

from __future__ import annotations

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


class OnnxEngine:
    """The model exported to a temporary ONNX file and run by onnxruntime (CPU)."""

    def __init__(self, model: TriModalFasterRCNN, *, threads: int | None = None) -> None:
        from payload_app.detect.export import export_model, load_exported

        self._dir = tempfile.TemporaryDirectory(prefix="payload-detector-")
        path = Path(self._dir.name) / "detector.onnx"
        export_model(model, "onnx", path, height=FRAME_HEIGHT_PX, width=FRAME_WIDTH_PX)
        self._run = load_exported(path, threads=threads)

    def predict(self, image: np.ndarray, used: Modality) -> Prediction:
        chw = np.ascontiguousarray(image.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)
        keep = np.asarray(channel_keep(used), dtype=np.float32)
        boxes, labels, scores = self._run(chw, keep)
        return boxes, scores, labels

    def close(self) -> None:
        self._dir.cleanup()
