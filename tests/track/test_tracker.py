"""Tracker behaviour: lifecycle, occlusion, crossing vehicles, low-score second pass, bad input."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest

from payload_app.track.settings import TrackerSettings
from payload_app.track.tracker import Tracker
from payload_app.types import Modality, Track
from tests.track.helpers import HOME_AMSL, LAT0, LON0, HalfPlane, target_at

DT_MS = 100.0


def confirmed(tracks: list[Track]) -> list[Track]:
    return [t for t in tracks if t.state in ("confirmed", "coasting")]


def test_empty_stream_gives_nothing() -> None:
    tracker = Tracker(TrackerSettings())
    for k in range(50):
        assert tracker.update([], k * DT_MS) == []
    assert tracker.tracks == []


def test_track_is_tentative_then_confirmed_and_follows_a_moving_vehicle() -> None:
    tracker = Tracker(TrackerSettings(confirm_hits=3))
    rng = np.random.default_rng(3)
    states = []
    for k in range(60):
        t = k * DT_MS
        out = tracker.update([target_at(10.0 + 0.8 * k, -5.0 + 0.6 * k, t, rng=rng)], t)  # 8 m/s N, 6 m/s E
        assert len(out) == 1
        states.append(out[0].state)
    assert states[:2] == ["tentative", "tentative"] and states[2] == "confirmed"
    track = out[0]
    assert track.track_id == 1 and track.hits == 60
    assert track.speed_m_s == pytest.approx(10.0, abs=1.0)
    assert track.heading_deg == pytest.approx(np.degrees(np.arctan2(6, 8)), abs=6.0)
    # Geodetic output agrees with the NED position.
    lat, lon, _ = pymap3d.ned2geodetic(*track.pos_ned_m, 0.0, LAT0, LON0, HOME_AMSL)
    assert abs(track.lat_deg - lat) < 1e-7 and abs(track.lon_deg - lon) < 1e-7
    assert track.alt_amsl_m == HOME_AMSL
    assert track.first_seen_boot_ms == 0.0 and track.last_seen_boot_ms == 59 * DT_MS
    # The filter's own share is well below the 2 m^2 input; the public covariance adds the last
    # target's geolocation covariance back (correlated errors do not average out).
    assert 2.0 <= np.trace(np.asarray(track.cov_ne_m2)) < 3.0


def test_identity_kept_through_a_2_s_occlusion_in_view() -> None:
    tracker = Tracker(TrackerSettings())
    rng = np.random.default_rng(5)
    ids = set()
    for k in range(80):
        t = k * DT_MS
        occluded = 30 <= k < 50  # 2 s without detections, in view
        targets = [] if occluded else [target_at(0.0, 1.2 * k, t, rng=rng)]  # 12 m/s east
        out = tracker.update(targets, t)
        if occluded:
            assert [tr.state for tr in out] == ["coasting"]
        ids |= {tr.track_id for tr in confirmed(out)}
    assert ids == {1}
    assert out[0].state == "confirmed" and out[0].extra["misses"] == 0


def test_two_vehicles_crossing_keep_their_identities() -> None:
    tracker = Tracker(TrackerSettings())
    rng = np.random.default_rng(11)
    seen: dict[int, set[int]] = {0: set(), 1: set()}
    for k in range(100):
        t = k * DT_MS
        a = (-40.0 + 0.8 * k, 0.0)  # northbound, 8 m/s
        b = (0.0, -40.0 + 0.8 * k)  # eastbound, 8 m/s: both at the origin at k = 50
        out = tracker.update([target_at(*a, t, rng=rng), target_at(*b, t, rng=rng)], t)
        for tr in confirmed(out):
            da = np.hypot(tr.pos_ned_m[0] - a[0], tr.pos_ned_m[1] - a[1])
            db = np.hypot(tr.pos_ned_m[0] - b[0], tr.pos_ned_m[1] - b[1])
            if min(da, db) < 5.0 and abs(da - db) > 3.0:
                seen[0 if da < db else 1].add(tr.track_id)
    assert len(seen[0]) == 1 and len(seen[1]) == 1 and seen[0] != seen[1]


def test_out_of_view_track_coasts_without_misses_then_times_out() -> None:
    settings = TrackerSettings(coast_timeout_s=3.0)
    tracker = Tracker(settings)
    rng = np.random.default_rng(2)
    for k in range(10):
        tracker.update([target_at(0.5 * k, 0.0, k * DT_MS, rng=rng, sigma_m=0.3)], k * DT_MS)
    footprint = HalfPlane(max_north_m=-100.0)  # the camera now looks elsewhere
    for k in range(10, 40):
        out = tracker.update([], k * DT_MS, footprint=footprint)
        assert [tr.state for tr in out] == ["coasting"] and out[0].extra["misses"] == 0
        assert out[0].extra["in_view"] == 0.0
    states = [tracker.update([], k * DT_MS, footprint=footprint) for k in range(40, 45)]
    lost = [tr for out in states for tr in out]
    assert [tr.state for tr in lost] == ["lost"] and lost[0].track_id == 1
    assert tracker.tracks == []


def test_in_view_misses_delete_a_track() -> None:
    tracker = Tracker(TrackerSettings(min_misses=3, miss_timeout_s=1.0))
    for k in range(5):
        tracker.update([target_at(0.0, 0.0, k * DT_MS)], k * DT_MS)
    states = [tracker.update([], k * DT_MS)[0].state for k in range(5, 15)]
    assert states[:9] == ["coasting"] * 9 and states[9] == "lost"  # 1.0 s after the last detection
    assert tracker.update([], 1600.0) == []


def test_tentative_track_dies_on_first_miss() -> None:
    tracker = Tracker(TrackerSettings(confirm_hits=3))
    tracker.update([target_at(0.0, 0.0, 0.0)], 0.0)
    out = tracker.update([], DT_MS)
    assert [t.state for t in out] == ["lost"]
    assert tracker.tracks == []


def test_low_score_detections_only_extend_existing_tracks() -> None:
    tracker = Tracker(TrackerSettings(high_score=0.5, low_score=0.1))
    for k in range(5):
        tracker.update([target_at(0.0, 1.0 * k, k * DT_MS, score=0.9, modalities=Modality.RGB)], k * DT_MS)
    out = tracker.update(
        [target_at(0.0, 5.0, 500.0, score=0.3, modalities=Modality.THERMAL),  # weak, on the track
         target_at(80.0, 80.0, 500.0, score=0.3),  # weak, alone: starts nothing
         target_at(0.0, 20.0, 500.0, score=0.05)],  # below low_score: ignored
        500.0,
    )
    assert len(out) == 1 and out[0].state == "confirmed" and out[0].last_score == pytest.approx(0.3)
    assert out[0].best_score == pytest.approx(0.9)
    assert out[0].modalities == Modality.RGB | Modality.THERMAL


def test_class_mismatch_is_never_associated() -> None:
    tracker = Tracker(TrackerSettings(confirm_hits=1))
    tracker.update([target_at(0.0, 0.0, 0.0, class_id=1)], 0.0)
    out = tracker.update([target_at(0.0, 0.0, DT_MS, class_id=2)], DT_MS)
    assert sorted((t.class_id, t.track_id) for t in out) == [(1, 1), (2, 2)]


def test_bad_targets_and_times_are_ignored_gracefully() -> None:
    tracker = Tracker(TrackerSettings(confirm_hits=1))
    tracker.update([target_at(0.0, 0.0, 1000.0)], 1000.0)
    nan_target = target_at(float("nan"), 0.0, 1100.0)
    out = tracker.update([nan_target], 1100.0)
    assert tracker.dropped_targets == 1 and len(out) == 1
    before = tracker.tracks
    assert tracker.update([target_at(0.0, 0.0, 500.0)], 500.0) == before  # time went backwards
    assert tracker.update([target_at(0.0, 0.0, 0.0)], float("nan")) == before


def test_settings_reject_inverted_score_thresholds() -> None:
    with pytest.raises(ValueError, match=r"low_score = 0\.8 must not exceed high_score = 0\.5"):
        TrackerSettings(low_score=0.8, high_score=0.5)


class BrokenFootprint:
    def contains(self, points_ne_m: np.ndarray) -> np.ndarray:
        raise RuntimeError("boom")


def test_failing_footprint_degrades_to_in_view() -> None:
    tracker = Tracker(TrackerSettings(confirm_hits=1))
    tracker.update([target_at(0.0, 0.0, 0.0)], 0.0)
    out = tracker.update([], DT_MS, footprint=BrokenFootprint())
    assert [t.extra["in_view"] for t in out] == [1.0] and out[0].extra["misses"] == 1


def test_long_coasting_track_does_not_grab_a_far_vehicle() -> None:
    tracker = Tracker(TrackerSettings(coast_timeout_s=30.0, gate_max_distance_m=40.0))
    for k in range(5):
        tracker.update([target_at(0.0, 0.0, k * DT_MS)], k * DT_MS)
    away = HalfPlane(max_north_m=-1000.0)
    for k in range(5, 205):  # 20 s out of view: the prediction's gate is now very wide
        tracker.update([], k * DT_MS, footprint=away)
    out = tracker.update([target_at(60.0, 0.0, 205 * DT_MS)], 205 * DT_MS, footprint=away)
    assert sorted(t.track_id for t in out) == [1, 2]  # a new track, not the old one


def test_snapshots_say_whether_a_detection_was_associated_and_keep_its_box() -> None:
    """What the flight record stores for ``calibrate boresight``: ``updated`` and the last box."""
    tracker = Tracker(TrackerSettings(confirm_hits=1))
    rng = np.random.default_rng(0)
    first = tracker.update([target_at(10.0, 5.0, 0.0, rng=rng)], 0.0)[0]
    second = tracker.update([], DT_MS)[0]
    assert first.extra["updated"] == 1.0 and second.extra["updated"] == 0.0
    assert second.last_box_xyxy_px == first.last_box_xyxy_px is not None


def test_coasting_noise_widens_only_the_public_covariance_of_coasting_tracks() -> None:
    """``coast_accel_sigma_m_s2``: a coasting track's reported covariance is predicted from its last
    update with the coasting noise (exactly: F P_u F^T + Q(T, sigma_c) + the target's covariance);
    confirmed tracks and the filter's own covariance (gates) stay as with the default."""
    from payload_app.track.kalman import cv_process_noise, cv_transition

    def run(coast_sigma: float | None) -> tuple[Tracker, list[Track], list[Track]]:
        tracker = Tracker(TrackerSettings(coast_accel_sigma_m_s2=coast_sigma))
        rng = np.random.default_rng(5)
        for k in range(10):
            seen = tracker.update([target_at(0.5 * k, 0.0, k * DT_MS, rng=rng, sigma_m=0.5)], k * DT_MS)
        coast = []
        for k in range(10, 14):
            coast = tracker.update([], k * DT_MS, footprint=HalfPlane(max_north_m=-100.0))
        return tracker, seen, coast

    base_tracker, seen0, coast0 = run(None)
    wide_tracker, seen1, coast1 = run(6.0)
    assert seen0 == seen1  # confirmed tracks: identical
    assert coast0[0].state == coast1[0].state == "coasting"
    np.testing.assert_allclose(wide_tracker._bank.p, base_tracker._bank.p)  # the gates do not change
    bank = wide_tracker._bank
    t_s = float(bank.since_u_s[0])
    f = cv_transition(t_s)
    expected = (f @ bank.p_u[0] @ f.T + cv_process_noise(t_s, 6.0))[:2, :2] + 0.25 * np.eye(2)
    np.testing.assert_allclose(np.array(coast1[0].cov_ne_m2), expected, rtol=1e-9)
    extra_var = (6.0**2 - TrackerSettings().accel_sigma_m_s2**2) * t_s**4 / 4.0  # position part of Q, per axis
    assert np.trace(np.array(coast1[0].cov_ne_m2)) == pytest.approx(np.trace(np.array(coast0[0].cov_ne_m2))
                                                                    + 2 * extra_var)
