"""Bandwidth budget: token bucket, priorities, and 200 tracks within the radio budget over UDP."""

from __future__ import annotations

import asyncio
import dataclasses
import time

import pytest

from payload_app.report.budget import TokenBucket, TrackScheduler
from payload_app.report.settings import ReportSettings
from tests.report.factories import make_track
from tests.report.rig import report_rig


class ManualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_token_bucket_refills_at_rate_up_to_burst() -> None:
    clock = ManualClock()
    bucket = TokenBucket(100.0, 250.0, clock=clock)
    assert bucket.try_consume(200) and not bucket.try_consume(100)
    clock.t = 0.5
    assert bucket.available() == pytest.approx(100.0)
    clock.t = 100.0
    assert bucket.available() == pytest.approx(250.0)  # capped at the burst
    assert bucket.refused == 1 and bucket.spent_bytes == 200
    with pytest.raises(ValueError, match="rate_bytes_s 0"):
        TokenBucket(0, 10)
    with pytest.raises(ValueError, match="n_bytes -1"):
        bucket.try_consume(-1)


def test_scheduler_new_and_changed_first_then_round_robin() -> None:
    sched = TrackScheduler(report_rate_hz=1.0)
    sched.update([make_track(i) for i in range(4)] + [make_track(9, state="tentative")], now_s=0.0)
    assert [t.track_id for t in sched.due(0.0)] == [0, 1, 2, 3]  # tentative never reported
    for i, t in enumerate(list(sched.due(0.0))):
        sched.mark_sent(t, 0.1 * i)
    assert list(sched.due(0.5)) == []  # all reported within the period
    sched.update([make_track(0), make_track(1), make_track(2, state="coasting"), make_track(3)], now_s=1.35)
    # a track turned coasting is not urgent: it goes out with its periodic report (oldest first)
    assert [t.track_id for t in sched.due(1.35)] == [0, 1, 2, 3]
    sched.update([make_track(0), make_track(1, state="lost")], now_s=1.4)  # 2, 3 vanished
    due = list(sched.due(1.4))
    assert [t.track_id for t in due] == [1, 0]
    for t in due:
        sched.mark_sent(t, 1.4)
    assert len(sched) == 1  # lost track forgotten once reported
    sched.update([make_track(7, state="lost")], now_s=2.0)
    assert list(sched.due(2.0)) == [] and len(sched) == 0  # never reported: nothing to retract


def test_200_tracks_fit_the_radio_budget_over_udp() -> None:
    settings = ReportSettings()  # 2880 B/s: 40 % of a 57.6 kbit/s radio

    async def scenario() -> tuple[float, set[int], dict[str, int]]:
        async with report_rig(settings) as rig:
            await rig.gcs.wait_for("HEARTBEAT", 1)
            tx0, t0 = rig.link.health().tx_bytes, time.monotonic()
            tracks = [make_track(i, north_m=float(i)) for i in range(200)]
            while (elapsed := time.monotonic() - t0) < 6.5:
                if elapsed > 3.0 and len(tracks) == 200:
                    tracks.append(make_track(999))  # a new track amid the backlog
                rig.sink.on_tracks(tracks, t_unix_s=time.time())
                await asyncio.sleep(0.1)
            elapsed = time.monotonic() - t0
            sent = rig.link.health().tx_bytes - tx0  # everything: heartbeats, reports, ...
            await asyncio.sleep(0.2)
            return sent / elapsed, set(rig.gcs.vehicles()), dict(rig.gcs.message_counts)

    rate, ids, counts = asyncio.run(scenario())
    print(f"payload tx {rate:.0f} B/s for 200 tracks (budget {settings.bandwidth_bytes_s:.0f} B/s)")
    assert rate <= settings.bandwidth_bytes_s + settings.burst_bytes / 6.5
    assert rate >= 0.8 * settings.bandwidth_bytes_s  # the budget is used, not wasted
    assert ids == set(range(200)) | {999}  # round robin reached every track
    assert counts["CAMERA_TRACKING_GEO_STATUS"] >= 5 and counts["HEARTBEAT"] >= 4 * 6


def test_coasting_track_reported_while_its_h_acc_holds_then_lost_once_and_dropped() -> None:

    sched = TrackScheduler(report_rate_hz=100.0, max_coast_h_acc_m=5.0)

    def step(t_s: float, state: str, sigma_m: float) -> list[tuple[int, str]]:
        track = dataclasses.replace(make_track(7, state=state), cov_ne_m2=((sigma_m**2, 0.0), (0.0, 1.0)))
        sched.update([track], t_s)
        sent = list(sched.due(t_s))
        for tr in sent:
            sched.mark_sent(tr, t_s)
        return [(tr.track_id, tr.state) for tr in sent]

    assert step(0.0, "confirmed", 1.0) == [(7, "confirmed")]
    assert step(1.0, "coasting", 4.0) == [(7, "coasting")]
    assert step(2.0, "coasting", 6.0) == [(7, "lost")]  # h_acc 6 m > 5 m: lost, once
    assert step(3.0, "coasting", 7.0) == [] and step(4.0, "coasting", 8.0) == []
    assert sched.coasts_ended == 1
    assert step(5.0, "confirmed", 1.0) == [(7, "confirmed")]  # re-acquired: a new report
    assert sched.is_first_report(7) is False


def test_coasting_tracks_are_re_reported_at_their_own_slower_rate() -> None:
    sched = TrackScheduler(report_rate_hz=8.0, coast_report_rate_hz=1.0)
    sent: list[tuple[float, str]] = []
    for k in range(32):  # 4 s at 8 Hz (exact binary times): 1 s confirmed, then coasting
        t = k / 8.0
        sched.update([make_track(3, state="confirmed" if t < 1.0 else "coasting")], t)
        for tr in sched.due(t):
            sched.mark_sent(tr, t)
            sent.append((round(t, 1), tr.state))
    confirmed = [t for t, s in sent if s == "confirmed"]
    coasting = [t for t, s in sent if s == "coasting"]
    assert len(confirmed) == 8 and coasting == [1.0, 2.0, 3.0]  # the change with the next report, then 1 Hz
    with pytest.raises(ValueError, match="coast_report_rate_hz"):
        TrackScheduler(report_rate_hz=1.0, coast_report_rate_hz=0.0)


def _sent(sched: TrackScheduler, t_s: float, tracks: list) -> list[tuple[int, str]]:  # type: ignore[type-arg]
    sched.update(tracks, t_s)
    out = list(sched.due(t_s))
    for tr in out:
        sched.mark_sent(tr, t_s)
    return [(tr.track_id, tr.state) for tr in out]


def test_a_detection_missed_for_one_frame_makes_no_coasting_report() -> None:
    """4 Hz frames, 2 Hz reports: a one-frame miss between two reports is never reported as coasting;
    a track that keeps coasting (out of view) is, with its next periodic report."""
    sched = TrackScheduler(report_rate_hz=2.0, coast_report_rate_hz=1.0)
    states = ["confirmed", "coasting", "confirmed", "confirmed", "coasting", "coasting", "coasting"]
    log = [(k * 0.25, _sent(sched, k * 0.25, [make_track(5, state=s)])) for k, s in enumerate(states)]
    assert log == [(0.0, [(5, "confirmed")]), (0.25, []), (0.5, [(5, "confirmed")]), (0.75, []),
                   (1.0, [(5, "coasting")]), (1.25, []), (1.5, [])]
    assert _sent(sched, 2.0, [make_track(5, state="coasting")]) == [(5, "coasting")]  # then at 1 Hz
    assert _sent(sched, 2.25, [make_track(5, state="confirmed")]) == [(5, "confirmed")]  # re-acquired: at once


def test_coasting_in_view_is_held_until_seen_again_out_of_view_or_lost() -> None:
    """``coast_in_view`` off: a coasting track the camera looks at is not reported (neither coasting
    nor lost); seen again it is reported at once, out of view it is reported coasting; a track
    deleted while held is reported lost once. On: the in-view coasting reports go out."""

    def track(state: str, in_view: bool, tid: int = 4):  # type: ignore[no-untyped-def]
        return dataclasses.replace(make_track(tid, state=state), extra={"in_view": float(in_view)})

    held = TrackScheduler(report_rate_hz=2.0, coast_in_view=False)
    assert _sent(held, 0.0, [track("confirmed", True)]) == [(4, "confirmed")]
    assert [_sent(held, 0.5 * k, [track("coasting", True)]) for k in range(1, 5)] == [[], [], [], []]
    assert held.reportable([track("coasting", True)]) != []  # the primary track (a pin) keeps it
    assert _sent(held, 2.5, [track("confirmed", True)]) == [(4, "confirmed")]
    assert _sent(held, 3.0, [track("coasting", True)]) == []
    assert _sent(held, 3.5, [track("coasting", False)]) == [(4, "coasting")]  # left the view
    assert _sent(held, 4.0, [track("coasting", True)]) == []
    assert _sent(held, 4.5, [track("lost", True)]) == [(4, "lost")] and len(held) == 0
    assert _sent(held, 5.0, [track("coasting", True, tid=6)]) == []  # never reported: nothing held
    shown = TrackScheduler(report_rate_hz=2.0, coast_in_view=True)
    assert _sent(shown, 0.0, [track("confirmed", True)]) == [(4, "confirmed")]
    assert _sent(shown, 0.5, [track("coasting", True)]) == [(4, "coasting")]
    assert ReportSettings().coast_in_view is False  # the shipped default
