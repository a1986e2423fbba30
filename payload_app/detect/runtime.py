"""The detector worker of the payload: one thread that owns the model (and the CUDA context).

Usage::

    async with DetectorRuntime(settings) as runtime:
        detections = await runtime.detect(frame_set)      # list[Detection], common-plane px

or, outside asyncio, ``with runtime: runtime.detect_sync(image_5ch_uint8, modalities)``.

Start-up loads the checkpoint (``torch.load(weights_only=True)``), moves the model to the
applies the runtime proposal count and score threshold, hands the model to its engine
(:mod:`payload_app.detect.engines`: eager PyTorch on CPU/CUDA, fp16 autocast on CUDA when
``half_precision`` with box arithmetic, RoIAlign and NMS kept in fp32 by torchvision's
autocast rules; or onnxruntime on CPU) and warms up. Every inference runs on the one worker
thread. Absent modalities (``FrameSet.modalities``) are masked exactly as in
training. A failed inference (e.g. CUDA out of memory) is logged, counted in
:attr:`DetectorRuntime.errors` and yields no detections instead of raising.
"""

from __future__ import annotations

import asyncio
import logging
import statistics
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from types import TracebackType

import numpy as np
import torch

from payload_app.detect.checkpoint import load_checkpoint
from payload_app.detect.engines import Engine, OnnxEngine, TorchEngine, onnx_cache_dir
from payload_app.detect.model import TriModalFasterRCNN, build_detector
from payload_app.detect.presets import preset
from payload_app.detect.settings import DetectorSettings
from payload_app.types import FRAME_CHANNELS, FRAME_HEIGHT_PX, FRAME_WIDTH_PX, Detection, FrameSet, Modality

log = logging.getLogger(__name__)

LATENCY_WINDOW = 200
RUN_WINDOW = 5000
"""Inference times kept for the run summary (:meth:`DetectorRuntime.run_summary`)."""


class DetectorUnavailable(RuntimeError):
    """The runtime is not started, or its model could not be loaded (message says why)."""


@dataclass(frozen=True)
class LatencyStats:
    """Per-call inference latency over the last calls (milliseconds, worker-thread wall time)."""

    count: int
    last_ms: float
    median_ms: float
    p90_ms: float


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when available else CPU; ``ValueError`` for CUDA without a GPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"detector device {name!r} requested but CUDA is not available; use 'cpu' or 'auto'")
    return device


def check_frame(image: np.ndarray) -> None:
    """``ValueError`` unless ``image`` is uint8 (301, 391, 5) (RGB 0-2, thermal 3, event 4)."""
    expected = (FRAME_HEIGHT_PX, FRAME_WIDTH_PX, FRAME_CHANNELS)
    if not isinstance(image, np.ndarray) or image.shape != expected or image.dtype != np.uint8:
        got = (image.shape, image.dtype) if isinstance(image, np.ndarray) else type(image).__name__
        raise ValueError(f"detector expects a uint8 array of shape {expected}, got {got}")


class DetectorRuntime:
    """Inference worker (one thread). ``model`` may be injected (tests, benchmarks)."""

    def __init__(self, settings: DetectorSettings, *, model: TriModalFasterRCNN | None = None) -> None:
        self.settings = settings
        self._injected = model
        self._model: TriModalFasterRCNN | None = None
        self._engine: Engine | None = None
        self._device = torch.device("cpu")
        self._executor: ThreadPoolExecutor | None = None
        self._latencies_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._run_ms: deque[tuple[float, float]] = deque(maxlen=RUN_WINDOW)
        """(wall ms, worker-thread CPU ms) of each inference since warm-up."""
        self._lock = threading.Lock()
        self.errors = 0

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Start the worker thread, load the model there and warm up (blocking)."""
        if self._executor is not None:
            return
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="detector")
        try:
            self._executor.submit(self._load).result()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Stop the worker thread (waits for a running inference)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        if self._engine is not None:
            self._engine.close()
        self._engine = None
        self._model = None

    def __enter__(self) -> DetectorRuntime:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    async def __aenter__(self) -> DetectorRuntime:
        await asyncio.get_running_loop().run_in_executor(None, self.start)
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await asyncio.get_running_loop().run_in_executor(None, self.close)

    # ----------------------------------------------------------------- worker side
    def _build(self) -> TriModalFasterRCNN:
        s = self.settings
        if self._injected is not None:
            return self._injected
        if s.checkpoint is not None:
            return load_checkpoint(s.checkpoint).model
        if s.untrained_preset is not None:
            log.warning("detector: no checkpoint, running UNTRAINED preset %r", s.untrained_preset)
            return build_detector(**preset(s.untrained_preset))
        raise DetectorUnavailable("detector.checkpoint is not set (and no untrained_preset for smoke runs)")

    def _load(self) -> None:
        s = self.settings
        if s.threads is not None:
            torch.set_num_threads(s.threads)
        self._device = resolve_device(s.device)
        model = self._build().eval()
        model.set_proposals(pre_nms_top_n=s.pre_nms_proposals, post_nms_top_n=s.proposals)
        model.roi_heads.score_thresh = s.score_threshold
        model.roi_heads.detections_per_img = s.max_detections
        if s.engine == "onnxruntime":
            if self._device.type != "cpu":
                raise ValueError(f"engine 'onnxruntime' runs on the CPU here; set device = 'cpu' (got {s.device!r})")
            self._engine = OnnxEngine(model, threads=s.threads, cache_dir=onnx_cache_dir())
        else:
            self._engine = TorchEngine(model, self._device, half=s.half_precision, channels_last=s.channels_last)
        self._model = model
        blank = np.zeros((FRAME_HEIGHT_PX, FRAME_WIDTH_PX, FRAME_CHANNELS), dtype=np.uint8)
        for _ in range(s.warmup_runs):
            self._infer(blank, Modality.ALL)
        self._latencies_ms.clear()
        self._run_ms.clear()
        log.info("detector ready: %s engine on %s, %d proposals", s.engine, self._device, s.proposals)

    def _infer(self, image: np.ndarray, modalities: Modality) -> list[Detection]:
        model = self._model
        if model is None or self._engine is None:
            raise DetectorUnavailable("detector runtime is not started")
        used = model.effective_modalities(modalities)
        if used == Modality.NONE:
            return []
        t0, c0 = time.perf_counter(), time.thread_time()
        boxes, scores, labels = self._engine.predict(image, used)
        wall_ms, cpu_ms = (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
        with self._lock:
            self._latencies_ms.append(wall_ms)
            self._run_ms.append((wall_ms, cpu_ms))
        return [
            Detection(
                box_xyxy_px=(float(b[0]), float(b[1]), float(b[2]), float(b[3])),
                score=float(sc),
                class_id=int(lb),
                modalities=used,
            )
            for b, sc, lb in zip(boxes, scores, labels, strict=True)
            if sc >= self.settings.score_threshold
        ]

    def _infer_safely(self, image: np.ndarray, modalities: Modality) -> list[Detection]:
        try:
            return self._infer(image, modalities)
        except (RuntimeError, MemoryError) as exc:
            if isinstance(exc, DetectorUnavailable):
                raise
            self.errors += 1
            log.error("detector inference failed (%s); no detections for this frame", exc)
            return []

    # ----------------------------------------------------------------- callers' side
    def detect_sync(self, image_5ch_uint8: np.ndarray, modalities: Modality = Modality.ALL) -> list[Detection]:
        """Detect in one (301, 391, 5) uint8 frame on the worker thread; blocks until done."""
        check_frame(image_5ch_uint8)
        if self._executor is None:
            raise DetectorUnavailable("detector runtime is not started (use 'with runtime:' or start())")
        return self._executor.submit(self._infer_safely, image_5ch_uint8, Modality(modalities)).result()

    async def detect(self, frame_set: FrameSet) -> list[Detection]:
        """Detect in a frame set without blocking the event loop; absent modalities are masked."""
        check_frame(frame_set.image)
        if self._executor is None:
            raise DetectorUnavailable("detector runtime is not started (use 'async with runtime:')")
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, self._infer_safely, frame_set.image, frame_set.modalities)

    @property
    def device(self) -> torch.device:
        return self._device

    @property
    def latency(self) -> LatencyStats | None:
        """Latency of the recent calls (None before the first call after warm-up)."""
        with self._lock:
            values = list(self._latencies_ms)
        if not values:
            return None
        return LatencyStats(len(values), values[-1], statistics.median(values), float(np.percentile(values, 90)))

    def run_summary(self) -> dict[str, object]:
        """Inference times of the whole run (since warm-up; the last :data:`RUN_WINDOW` calls), ms.

        ``wall_ms``: ``{n, median, p95, mean}`` of each call's wall time on the worker thread;
        ``cpu_ms``: the same of the worker thread's own CPU time (with ``threads`` > 1 the
        intra-op pool's other threads are not in it); plus the engine and thread count.
        """
        from payload_app.stage_timing import summarize_values

        with self._lock:
            calls = list(self._run_ms)
        return {"engine": self.settings.engine, "threads": self.settings.threads or torch.get_num_threads(),
                "wall_ms": summarize_values([w for w, _ in calls]), "cpu_ms": summarize_values([c for _, c in calls])}
