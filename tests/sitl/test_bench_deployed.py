"""The deployed-pipeline bench (``bench pipeline`` / ``sitl bench``): its hog and how a case is judged."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from sitl import bench, bench_deployed
from sitl.bench_deployed import case_result, latency_target_ms, start_hog


def test_the_hog_is_one_busy_process_pinned_to_one_core() -> None:
    hog = start_hog(core=0)
    try:
        assert os.sched_getaffinity(hog.pid) == {0}
        cpu0 = _cpu_s(hog.pid)
        time.sleep(0.5)
        assert hog.poll() is None and _cpu_s(hog.pid) - cpu0 > 0.05  # it burns CPU
    finally:
        hog.kill()
        hog.wait()


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_targets_are_the_issues() -> None:
    assert latency_target_ms(80.0, hog=False) == 180.0 and latency_target_ms(80.0, hog=True) == 240.0


def _manifest(detector_median_ms: float) -> dict[str, object]:
    return {"detector": {"engine": "onnxruntime", "threads": 1,
                         "wall_ms": {"n": 150, "median": detector_median_ms, "p95": 99.0, "mean": 85.0}},
            "pipeline": {"detected": 150}, "stages_ms": {"total": {"median": 190.0}}, "process_cpu_s": 30.5,
            "thread_cpu_s": {"detector_0": 12.0}, "config": {"sensors": {"trigger": {"rate_hz": 4.0}}}}


@pytest.mark.parametrize(("p95", "hog", "met"), [(170.0, False, True), (190.0, False, False), (240.0, True, True)])
def test_a_case_is_judged_by_the_payloads_own_detector_median(p95: float, hog: bool, met: bool) -> None:
    metrics = {"trigger_to_report_latency_ms": {"median": 150.0, "p95": p95}, "frame_sets": 160,
               "frames_dropped": 0, "errors": [], "sim_cpu_s": {"process": 40.0, "threads": {"render": 30.0}}}
    out = case_result(metrics, _manifest(80.0), hog=hog, duration_s=40.0, rate_hz=None)
    assert out["latency_target_met"] is met and out["detector_median_ms"] == 80.0
    assert out["trigger_rate_hz"] == 4.0 and out["processed_rate_hz"] == 3.75 and out["payload_process_cpu_s"] == 30.5
    assert out["stages_ms"] == {"total": {"median": 190.0}} and out["payload_thread_cpu_s"] == {"detector_0": 12.0}
    assert out["sim_cpu_s"] == {"process": 40.0, "threads": {"render": 30.0}}


def test_bench_pipeline_runs_both_cases_through_the_shared_code(monkeypatch: pytest.MonkeyPatch) -> None:
    flown: list[tuple[float, float | None, bool]] = []

    def fake_fly(duration_s: float, rate_hz: float | None, hog: bool, overrides: object = None) -> dict[str, object]:
        flown.append((duration_s, rate_hz, hog))
        if hog:
            raise RuntimeError("the payload wrote no flight record")
        return {"hog": hog}

    monkeypatch.setattr(bench_deployed, "fly_case", fake_fly)
    doc = bench.pipeline(quick=True)
    assert flown == [(40.0, None, False), (40.0, None, True)]
    assert doc["cases"][0] == {"hog": False} and "no flight record" in doc["cases"][1]["error"]
    assert doc["hog_core"] == 0
