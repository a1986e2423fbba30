"""The detector benchmark's building blocks (one real, small case in-process)."""

from __future__ import annotations

from payload_app.detect.bench import BenchCase, _ratios, _run_case, cases


def test_quick_matrix_covers_paths_and_peers() -> None:
    names = [c.name for c in cases(quick=True)]
    assert "b0_native_1000" in names and "b0_native_runtime_default" in names
    assert "b0_800px_1000" in names and "torchvision_mobilenet_v3_large_fpn" in names
    full = [c.name for c in cases(quick=False)]
    assert {"b1_native_1000", "torchvision_resnet50_fpn"} <= set(full)


def test_one_case_reports_latency_memory_and_breakdown() -> None:
    result = _run_case(BenchCase("tiny", "ours", "cpu", "mit_tiny", "native", 50, 10), repeats=2, breakdown=True)
    assert result["runs"] == 2 and result["median_ms"] > 0 and result["peak_rss_mb"] > 100
    assert set(result["breakdown_ms"]) == {"transform", "encoders_fusion", "fpn", "rpn", "roi_heads"}
    assert result["proposals"] == [50, 10]


def test_ratios_use_numbers_of_the_same_run() -> None:
    results = {"b0_800px_1000": {"median_ms": 900.0}, "b0_native_runtime_default": {"median_ms": 200.0}}
    assert _ratios(results) == {"b0_800px_1000_over_b0_runtime_default": 4.5}
