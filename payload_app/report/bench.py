"""``report`` benchmark: flight-record throughput, report encoding cost, budget with many tracks.

``run(quick) -> dict`` (see :mod:`payload_app.bench`). Numbers are wall-clock on this machine;
compare ratios within one run (shared machines vary).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from payload_app.report.budget import TokenBucket, TrackScheduler
from payload_app.report.encoders import TrackReportState, payload_track_report, wire_bytes
from payload_app.report.settings import ReportSettings
from payload_app.report.store import SessionStore
from payload_app.types import Modality, Track


def _track(i: int) -> Track:
    return Track(track_id=i, class_id=1, state="confirmed", t_boot_ms=1000.0 + i, pos_ned_m=(float(i), 0.0),
                 cov_ne_m2=((4.0, 0.0), (0.0, 4.0)), vel_ned_m_s=(1.0, 0.0), lat_deg=47.0 + i * 1e-5,
                 lon_deg=8.0, alt_amsl_m=400.0, best_score=0.9, last_score=0.8, hits=5, modalities=Modality.ALL)


def _store_rows_per_s(n_rows: int) -> float:
    tracks = [_track(i) for i in range(100)]
    with tempfile.TemporaryDirectory() as tmp:
        store = SessionStore(ReportSettings(), Path(tmp) / "s").open()
        t0 = time.perf_counter()
        for _ in range(n_rows // len(tracks)):
            store.record_tracks(tracks)
        store.flush(60.0)
        dt = time.perf_counter() - t0
        store.close()
    return n_rows / dt


def _encode_us(n: int) -> tuple[float, int]:
    from payload_app.mavlink.dialect import load_dialect

    d = load_dialect("payload_app")
    mav = d.MAVLink(None, 1, 191)
    track = _track(1)
    t0 = time.perf_counter()
    for _ in range(n):
        msg = payload_track_report(d, track, state=TrackReportState.UPDATED, t_unix_s=1.7e9)
        buf = msg.pack(mav)
    return (time.perf_counter() - t0) / n * 1e6, max(len(buf), wire_bytes(msg))


def _budget(n_tracks: int, seconds: float, settings: ReportSettings, msg_bytes: int) -> dict[str, float]:
    """Simulated time: how the scheduler and bucket share the budget among ``n_tracks``."""
    clock = [0.0]
    bucket = TokenBucket(settings.bandwidth_bytes_s - settings.reserved_bytes_s, settings.burst_bytes,
                         clock=lambda: clock[0])
    sched = TrackScheduler(settings.report_rate_hz)
    tracks = [_track(i) for i in range(n_tracks)]
    sent = 0
    last_sent: dict[int, float] = {}
    gaps: list[float] = []
    t_cpu = time.perf_counter()
    steps = int(seconds * 20)
    for _ in range(steps):
        clock[0] += 0.05
        sched.update(tracks, clock[0])
        for t in sched.due(clock[0]):
            if not bucket.try_consume(msg_bytes):
                break
            sched.mark_sent(t, clock[0])
            if t.track_id in last_sent:
                gaps.append(clock[0] - last_sent[t.track_id])
            last_sent[t.track_id] = clock[0]
            sent += 1
    cpu_ms = (time.perf_counter() - t_cpu) / steps * 1e3
    gaps.sort()
    return {
        "tracks": n_tracks, "reports_per_s": sent / seconds, "bytes_per_s": sent * msg_bytes / seconds,
        "tracks_reached": len(last_sent), "revisit_p50_s": gaps[len(gaps) // 2] if gaps else float("nan"),
        "scheduler_ms_per_tick": cpu_ms,
    }


def run(quick: bool) -> dict[str, Any]:
    settings = ReportSettings()
    encode_us, msg_bytes = _encode_us(500 if quick else 5000)
    return {
        "store_rows_per_s": round(_store_rows_per_s(5_000 if quick else 50_000)),
        "payload_track_report_encode_pack_us": round(encode_us, 1),
        "payload_track_report_wire_bytes_max": msg_bytes,
        "budget_bytes_s": settings.bandwidth_bytes_s,
        "budget": [_budget(n, 20.0 if quick else 60.0, settings, msg_bytes) for n in (10, 200)],
    }
