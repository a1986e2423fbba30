"""``payload-app bench detector``: latency and peak memory of the detector and its peers.

All cases see the same seeded 301 x 391 frame (uniform noise; untrained weights, so the RPN
keeps its full proposal budget: the worst case) at batch 1:

* ours, through :class:`DetectorRuntime` (uint8 frame in, Detections out; channels-last as
  configured by default): MiT-B0 and MiT-B1 (B0 also through the onnxruntime engine),
  MAGE+BiTE at s1-s4, native resolution (padded to 320 x 416), at the training-time proposal
  budget (1000 before / 1000 after NMS) and at the runtime default (``DetectorSettings``);
* the same B0 model through the published code's 800-px resize path (``torchvision800``);
* torchvision ``fasterrcnn_mobilenet_v3_large_fpn`` and ``fasterrcnn_resnet50_fpn``
  (``weights=None, weights_backbone=None``, their own default 800-px transform, RGB channels).

Each case runs in a fresh process so its peak RSS (``ru_maxrss``) is its own. For ours a
per-stage breakdown (transform, encoders+fusion, FPN, RPN, RoI heads) shows where time goes.
On a machine with CUDA the cases are repeated on the GPU (ours in fp16) with peak GPU memory.
Ratios (800-px path / runtime default) are computed from numbers of this one run.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import resource
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

FULL_PROPOSALS = (1000, 1000)


@dataclass(frozen=True)
class BenchCase:
    """One benchmark configuration; ``kind`` is ``ours``, ``mobilenet_v3`` or ``resnet50``."""

    name: str
    kind: str
    device: str = "cpu"
    backbone: str = "mit_b0"
    resize: str = "native"
    pre_nms: int | None = None
    post_nms: int | None = None
    engine: str = "torch"


def _frame() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, size=(301, 391, 5), dtype=np.uint8)


def _timed(fn: Callable[[], object], repeats: int, sync: Callable[[], None]) -> tuple[list[float], list[float]]:
    """Wall-clock and process-CPU milliseconds of ``repeats`` calls of ``fn``."""
    wall, cpu = [], []
    for _ in range(repeats):
        sync()
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        sync()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return wall, cpu


def _summary(wall_ms: list[float], cpu_ms: list[float]) -> dict[str, float]:
    """Latency statistics; ``cpu_ms_median`` (all threads) is robust to other processes' load."""
    return {
        "median_ms": round(statistics.median(wall_ms), 1),
        "p90_ms": round(float(np.percentile(wall_ms, 90)), 1),
        "min_ms": round(min(wall_ms), 1),
        "cpu_ms_median": round(statistics.median(cpu_ms), 1),
        "runs": len(wall_ms),
    }


def _breakdown(model: Any, image: Any, repeats: int, sync: Callable[[], None]) -> dict[str, float]:
    """Median milliseconds per stage of our detector's eval forward."""
    import torch

    times: dict[str, list[float]] = {k: [] for k in ("transform", "encoders_fusion", "fpn", "rpn", "roi_heads")}
    with torch.inference_mode():
        for _ in range(repeats):
            marks = [time.perf_counter()]
            image_list, _ = model.transform([image])
            sync()
            marks.append(time.perf_counter())
            body = model.backbone.body(image_list.tensors)
            sync()
            marks.append(time.perf_counter())
            feats = model.backbone.fpn(body)
            sync()
            marks.append(time.perf_counter())
            proposals, _ = model.rpn(image_list, feats)
            sync()
            marks.append(time.perf_counter())
            model.roi_heads(feats, proposals, image_list.image_sizes)
            sync()
            marks.append(time.perf_counter())
            for key, t0, t1 in zip(times, marks[:-1], marks[1:], strict=True):
                times[key].append((t1 - t0) * 1e3)
    return {k: round(statistics.median(v), 1) for k, v in times.items()}


def _run_case(case: BenchCase, repeats: int, breakdown: bool) -> dict[str, Any]:
    """Build and time one case (meant to run in its own process)."""
    import torch

    from payload_app.detect.engines import half_precision
    from payload_app.detect.model import build_detector
    from payload_app.detect.runtime import DetectorRuntime
    from payload_app.detect.settings import DetectorSettings

    torch.manual_seed(0)
    cuda = case.device.startswith("cuda")
    sync: Callable[[], None] = torch.cuda.synchronize if cuda else (lambda: None)
    frame = _frame()
    result: dict[str, Any] = {"case": asdict(case)}
    if case.kind == "ours":
        defaults = DetectorSettings()
        pre = case.pre_nms or defaults.pre_nms_proposals
        post = case.post_nms or defaults.proposals
        model = build_detector(backbone=case.backbone, resize=case.resize)
        settings = DetectorSettings(
            device=case.device,
            engine=case.engine,
            score_threshold=0.05,
            proposals=post,
            pre_nms_proposals=pre,
            warmup_runs=1,
        )
        with DetectorRuntime(settings, model=model) as runtime:
            wall, cpu = _timed(lambda: runtime.detect_sync(frame), repeats, sync)
            if breakdown and case.engine == "torch":
                tensor = torch.from_numpy(frame).permute(2, 0, 1).to(runtime.device).float() / 255.0
                with half_precision(cuda):
                    result["breakdown_ms"] = _breakdown(model, tensor, max(2, repeats // 2), sync)
        result["proposals"] = [pre, post]
    else:
        from torchvision.models import detection

        builder = {
            "mobilenet_v3": detection.fasterrcnn_mobilenet_v3_large_fpn,
            "resnet50": detection.fasterrcnn_resnet50_fpn,
        }[case.kind]
        peer = builder(weights=None, weights_backbone=None).eval().to(case.device)
        image = torch.from_numpy(frame[..., :3]).permute(2, 0, 1).float().div(255.0).to(case.device)
        with torch.inference_mode():
            peer([image])
            wall, cpu = _timed(lambda: peer([image]), repeats, sync)
    result.update(_summary(wall, cpu))
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
    if cuda:
        result["peak_gpu_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
    return result


def _in_child(case: BenchCase, repeats: int, breakdown: bool) -> dict[str, Any]:
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        result: dict[str, Any] = pool.apply(_run_case, (case, repeats, breakdown))
    return result


def cases(quick: bool, device: str = "cpu") -> list[BenchCase]:
    """The benchmark matrix (``quick`` on CPU: B1 at the runtime default only, no onnxruntime
    engine, no ResNet-50)."""
    out = [
        BenchCase("b0_native_1000", "ours", device, "mit_b0", "native", *FULL_PROPOSALS),
        BenchCase("b0_native_runtime_default", "ours", device, "mit_b0", "native"),
        BenchCase("b1_native_runtime_default", "ours", device, "mit_b1", "native"),
        BenchCase("b0_800px_1000", "ours", device, "mit_b0", "torchvision800", *FULL_PROPOSALS),
        BenchCase("torchvision_mobilenet_v3_large_fpn", "mobilenet_v3", device),
    ]
    if device == "cpu" and not quick:
        onnx_case = BenchCase("b0_native_runtime_default_onnxruntime", "ours", device, "mit_b0", engine="onnxruntime")
        out.insert(2, onnx_case)
    if not quick or device != "cpu":
        out.insert(2, BenchCase("b1_native_1000", "ours", device, "mit_b1", "native", *FULL_PROPOSALS))
        out.append(BenchCase("torchvision_resnet50_fpn", "resnet50", device))
    return out


def _ratios(results: dict[str, dict[str, Any]]) -> dict[str, float]:
    def ratio(a: str, b: str) -> float | None:
        if a in results and b in results:
            return round(results[a]["median_ms"] / results[b]["median_ms"], 2)
        return None

    pairs = {
        "b0_800px_1000_over_b0_runtime_default": ("b0_800px_1000", "b0_native_runtime_default"),
        "b0_native_1000_over_b0_runtime_default": ("b0_native_1000", "b0_native_runtime_default"),
        "b1_native_1000_over_b1_runtime_default": ("b1_native_1000", "b1_native_runtime_default"),
        "mobilenet_over_b0_runtime_default": ("torchvision_mobilenet_v3_large_fpn", "b0_native_runtime_default"),
        "b0_torch_over_onnxruntime": ("b0_native_runtime_default", "b0_native_runtime_default_onnxruntime"),
    }
    out = {}
    for name, (a, b) in pairs.items():
        value = ratio(a, b)
        if value is not None:
            out[name] = value
    return out


def run(quick: bool) -> dict[str, Any]:
    """Run the matrix on CPU (and CUDA when present); returns JSON-ready numbers."""
    import torch

    repeats = 3 if quick else 10
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    doc: dict[str, Any] = {"input": "301x391 uint8 frame, padded to 320x416 (native)", "repeats": repeats}
    for device in devices:
        results: dict[str, dict[str, Any]] = {}
        for case in cases(quick, device):
            breakdown = not quick or (case.backbone == "mit_b0" and case.resize == "native")
            results[case.name] = _in_child(case, repeats, breakdown and case.kind == "ours")
            results[case.name]["load_avg_1m"] = round(os.getloadavg()[0], 2)
        doc[device] = {"cases": results, "ratios": _ratios(results)}
    return doc
