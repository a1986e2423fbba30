"""The per-stage breakdown of trigger-to-report time: arithmetic, run summary and its tail."""

from __future__ import annotations

import threading

from payload_app.stage_timing import (
    STAGES,
    GcPauses,
    freeze_startup_objects,
    percentile,
    stage_times,
    summarize_stages,
    summarize_values,
    thread_cpu_s,
)
from payload_app.types import FrameTiming

MS = 1_000_000


def test_stages_add_up_to_the_total_and_name_each_camera() -> None:
    timing = FrameTiming(0, {"rgb": 80 * MS, "event": 95 * MS}, 120 * MS, 125 * MS, cameras=2)
    st = stage_times(timing, 126 * MS, 206 * MS, 210 * MS)
    assert st == {"capture": 95.0, "waited": 25.0, "timeout": 0.0, "assemble": 5.0, "handoff": 1.0, "detect": 80.0,
                  "post": 4.0, "total": 210.0, "capture_rgb": 80.0, "capture_event": 95.0}


def test_a_set_missing_a_camera_waited_for_its_timeout_not_for_the_detector() -> None:
    st = stage_times(FrameTiming(0, {"rgb": 90 * MS}, 1000 * MS, 1001 * MS), 1001 * MS, 1002 * MS, 1003 * MS)
    assert st["capture"] == 90.0 and st["timeout"] == 910.0 and st["waited"] == 0.0
    st = stage_times(FrameTiming(0, {}, 1000 * MS, 1001 * MS), 1001 * MS, 1002 * MS, 1003 * MS)
    assert st["capture"] == 0.0 and st["timeout"] == 1000.0 and "capture_rgb" not in st


def test_summary_shows_what_makes_the_slowest_sets_slow() -> None:
    fast = {"capture": 90.0, "waited": 0.0, "timeout": 0.0, "assemble": 5.0, "handoff": 0.0, "detect": 80.0,
            "post": 5.0, "total": 180.0}
    slow = fast | {"waited": 200.0, "total": 380.0}  # a complete set that sat while the detector was busy
    summary = summarize_stages([fast] * 19 + [slow])
    assert set(STAGES) <= set(summary)
    assert summary["total"] == {"n": 20, "median": 180.0, "p95": 180.0, "mean": 190.0}
    assert summary["slowest_5pct_mean"]["waited"] > 0.0  # type: ignore[index]
    assert summarize_stages([fast] * 18 + [slow] * 2)["slowest_5pct_mean"] == {k: slow[k] for k in STAGES}
    assert summarize_stages([]) == {k: {"n": 0, "median": None, "p95": None, "mean": None} for k in STAGES}


def test_percentile_and_values_use_the_nearest_rank() -> None:
    values = [float(k) for k in range(1, 101)]
    assert percentile(values, 95.0) == 95.0 and percentile(values, 100.0) == 100.0 and percentile([3.0], 50) == 3.0
    assert summarize_values(values) == {"n": 100, "median": 51.0, "p95": 95.0, "mean": 50.5}


def test_thread_cpu_names_the_threads_that_burnt_it() -> None:
    def spin() -> None:
        x = 0
        for k in range(3_000_000):
            x += k
        done.wait(5.0)

    done = threading.Event()
    worker = threading.Thread(target=spin, name="spinner")
    worker.start()
    try:
        while worker.is_alive() and thread_cpu_s().get("spinner", 0.0) < 0.05:
            done.wait(0.02)
        cpu = thread_cpu_s()
    finally:
        done.set()
        worker.join()
    assert cpu["spinner"] >= 0.05 and "MainThread" in cpu


def test_gc_pauses_are_recorded_by_generation() -> None:
    import gc

    pauses = GcPauses().install()
    try:
        gc.collect(0)
        gc.collect(2)
    finally:
        pauses.uninstall()
    gc.collect()  # after uninstall: not recorded
    summary = pauses.summary()
    assert summary["gen0"]["n"] >= 1 and summary["gen2"]["n"] == 1
    assert summary["gen2"]["max"] is not None and summary["gen2"]["total"] >= 0.0


def test_freezing_start_up_objects_keeps_full_collections_off_them() -> None:
    import gc

    try:
        frozen = freeze_startup_objects()
        assert frozen > 1000 and gc.get_freeze_count() == frozen
        cycle: list[object] = []
        cycle.append(cycle)  # garbage made after the freeze is still collected
        del cycle
        assert gc.collect() >= 1
    finally:
        gc.unfreeze()
