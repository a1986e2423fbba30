"""Where a frame set's trigger-to-report time goes, stage by stage (milliseconds).

Per processed frame set, :func:`stage_times` splits the time from the trigger to the tracks
handed to the reporter into consecutive stages (local monotonic clock):

* ``capture``: trigger -> the slowest camera's frame reached the frame source (exposure,
  the camera's readout/render, transport, RFP/1 receive, EVT 3.0 decode and binning); also
  per camera as ``capture_rgb`` / ``capture_thermal`` / ``capture_event``;
* ``waited``: the last frame -> the consumer took the set: the time a complete set waits
  while the detector is still busy with an earlier one;
* ``timeout``: the same for a set that lacks a camera's frame: it waited for
  ``frame_timeout_ms`` (or for the detector), then went on degraded;
* ``assemble``: warping, thermal AGC and 5-channel stacking;
* ``handoff``: assembled -> inference submitted (flight-record and reporter calls);
* ``detect``: the detector call (worker thread, its queue included);
* ``post``: geolocation, tracking, flight record, reporter;
* ``total``: trigger -> tracks handed to the reporter (the trigger-to-report latency).

:func:`summarize_stages` gives the median, p95 and mean of each stage over a run and, to show
what makes the tail, the mean of each stage over the slowest 5 % of frame sets (by ``total``).
"""

from __future__ import annotations

import gc
import math
import os
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from payload_app.types import FrameTiming

STAGES: tuple[str, ...] = ("capture", "waited", "timeout", "assemble", "handoff", "detect", "post", "total")


def stage_times(
    timing: FrameTiming, t_detect_start_ns: int, t_detect_end_ns: int, t_reported_ns: int
) -> dict[str, float]:
    """The stages of one frame set in ms (see the module doc); ``capture`` is 0 when no camera answered."""
    t0 = timing.t_trigger_mono_ns
    t_last = max(timing.t_frames_mono_ns.values(), default=t0)
    waited_ms = max(0, timing.t_taken_mono_ns - t_last) / 1e6
    complete = len(timing.t_frames_mono_ns) >= timing.cameras
    out = {
        "capture": (t_last - t0) / 1e6,
        "waited": waited_ms if complete else 0.0,
        "timeout": 0.0 if complete else waited_ms,
        "assemble": (timing.t_assembled_mono_ns - timing.t_taken_mono_ns) / 1e6,
        "handoff": (t_detect_start_ns - timing.t_assembled_mono_ns) / 1e6,
        "detect": (t_detect_end_ns - t_detect_start_ns) / 1e6,
        "post": (t_reported_ns - t_detect_end_ns) / 1e6,
        "total": (t_reported_ns - t0) / 1e6,
    }
    for name, t_ns in timing.t_frames_mono_ns.items():
        out[f"capture_{name}"] = (t_ns - t0) / 1e6
    return out


def percentile(values: Sequence[float], q: float) -> float:
    """The nearest-rank ``q`` percentile (0 < q <= 100) of non-empty ``values``."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q / 100.0 * len(ordered)) - 1))]


def summarize_values(values: Sequence[float]) -> dict[str, float | int | None]:
    """``n``, ``median`` (nearest rank, upper middle), ``p95`` and ``mean`` of ``values`` (ms), rounded to 0.1 ms."""
    if not values:
        return {"n": 0, "median": None, "p95": None, "mean": None}
    ordered = sorted(values)
    return {"n": len(ordered), "median": round(ordered[len(ordered) // 2], 1),
            "p95": round(percentile(ordered, 95.0), 1), "mean": round(sum(ordered) / len(ordered), 1)}


def summarize_stages(records: Sequence[Mapping[str, float]]) -> dict[str, object]:
    """Per stage ``{n, median, p95, mean}`` over ``records`` and ``slowest_5pct_mean``: each
    stage's mean over the frame sets whose ``total`` is at or above the run's p95."""
    names = [*STAGES, *sorted({k for r in records for k in r} - set(STAGES))]
    out: dict[str, object] = {name: summarize_values([r[name] for r in records if name in r]) for name in names}
    totals = [r["total"] for r in records]
    if totals:
        cut = percentile(totals, 95.0)
        tail = [r for r in records if r["total"] >= cut]
        out["slowest_5pct_mean"] = {name: round(sum(r.get(name, 0.0) for r in tail) / len(tail), 1)
                                    for name in STAGES}
    return out


def thread_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) of each live Python thread of this process, by thread name
    (Linux ``/proc/self/task/TID/stat``; empty elsewhere). Threads that have ended and native
    threads (an engine's own pool) are not in it: compare the sum with ``time.process_time()``."""
    ticks = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    out: dict[str, float] = {}
    for thread in threading.enumerate():
        try:
            fields = Path(f"/proc/self/task/{thread.native_id}/stat").read_text().rsplit(")", 1)[1].split()
            cpu_s = (int(fields[11]) + int(fields[12])) / ticks  # utime, stime after the command name
        except (OSError, IndexError, ValueError):
            continue
        out[thread.name] = round(out.get(thread.name, 0.0) + cpu_s, 2)
    return out


class GcPauses:
    """Pauses of Python's cyclic garbage collector, by generation (``gc.callbacks``; ms, wall).

    A full collection walks every tracked object while holding the GIL: with torch, torchvision
    and timm imported that is ~460,000 objects, about 0.2 s of CPU, during which no Python
    thread (event loop, camera receivers, the detector's Python side) runs. The service calls
    :func:`freeze_startup_objects` once the model is loaded, so later collections skip them.
    """

    def __init__(self) -> None:
        self._t0_ns = 0
        self._pauses: dict[int, list[float]] = {0: [], 1: [], 2: []}
        self._installed = False

    def _callback(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0_ns = time.perf_counter_ns()
        elif self._t0_ns:
            pauses = self._pauses.setdefault(int(info.get("generation", 2)), [])
            pauses.append((time.perf_counter_ns() - self._t0_ns) / 1e6)
            del pauses[:-10000]
            self._t0_ns = 0

    def install(self) -> GcPauses:
        if not self._installed:
            gc.callbacks.append(self._callback)
            self._installed = True
        return self

    def uninstall(self) -> None:
        if self._installed:
            gc.callbacks.remove(self._callback)
            self._installed = False

    def summary(self) -> dict[str, dict[str, float | int | None]]:
        """Per generation ``{n, median, p95, mean, max, total}`` of the pauses seen (ms)."""
        out: dict[str, dict[str, float | int | None]] = {}
        for generation, pauses in sorted(self._pauses.items()):
            stats = summarize_values(pauses)
            stats["max"] = round(max(pauses), 1) if pauses else None
            stats["total"] = round(sum(pauses), 1)
            out[f"gen{generation}"] = stats
        return out


def freeze_startup_objects() -> int:
    """Collect once, then move every object alive now (modules, the model) to the collector's
    permanent generation (``gc.freeze``), so later collections do not walk them; returns how
    many objects were frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
