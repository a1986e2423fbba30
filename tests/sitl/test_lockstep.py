"""Lockstep harness: detections cached once, then replayed through the production geolocator,
tracker and report sink (an oracle detector on the renderer's truth boxes keeps this fast)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from payload_app.config import load_config
from payload_app.types import Detection
from sitl import lockstep as ls
from sitl.paths import DEFAULT_CONFIG, REPO_ROOT
from sitl.world.renderer import RenderedFrame

pytestmark = pytest.mark.slow  # renders 16 frames and replays them three times: ~20 s CPU

IDEAL = REPO_ROOT / "config" / "scenarios" / "ideal.toml"


def oracle(frame: RenderedFrame) -> list[Detection]:
    return [Detection(b.box_xyxy_px, 0.9) for b in frame.truth if b.labelled]


@pytest.fixture(scope="module")
def detected() -> ls.DetectedRun:
    cfg = load_config(DEFAULT_CONFIG, environ={})
    return ls.detect_frames(IDEAL, cfg, seed=0, rate_hz=4.0, duration_s=4.0, detect=oracle)


def test_cache_round_trip_and_key(detected: ls.DetectedRun, tmp_path: Path) -> None:
    assert len(detected.t_s) == 16 and detected.state.shape == (16, 16)
    assert len(detected.det_frame) > 0 and detected.truth_visible.any() and (~detected.truth_visible).any()
    path = tmp_path / "run.npz"
    detected.save(path)
    back = ls.DetectedRun.load(path)
    for name in ls.DetectedRun._ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(detected, name))
    assert back.detections(3) == detected.detections(3)
    cfg = load_config(DEFAULT_CONFIG, environ={})
    key = ls.cache_key(IDEAL, cfg, 0, 4.0, 4.0)
    assert key == ls.cache_key(IDEAL, cfg, 0, 4.0, 4.0)
    assert len({key, ls.cache_key(IDEAL, cfg, 1, 4.0, 4.0), ls.cache_key(IDEAL, cfg, 0, 2.0, 4.0),
                ls.cache_key(IDEAL, cfg, 0, 4.0, 5.0),
                ls.cache_key(IDEAL, load_config(DEFAULT_CONFIG, environ={"PAYLOAD_DETECTOR__SCORE_THRESHOLD": "0.05"}),
                             0, 4.0, 4.0)}) == 5
    (tmp_path / "bad.npz").write_bytes(b"not a cache")
    with pytest.raises(ValueError):
        ls.DetectedRun.load(tmp_path / "bad.npz")


def test_replay_scores_the_reports_the_sink_sent(detected: ls.DetectedRun) -> None:
    cfg = load_config(DEFAULT_CONFIG, environ={})
    rp = ls.replay(detected, cfg)
    m = ls.score_replay(rp)
    bd = m["recall_breakdown"]
    assert bd["total"] == m["counts"]["visible_truth_points"] == int(detected.truth_visible.sum())
    assert bd["covered"] / bd["total"] == pytest.approx(m["reports"]["recall_5m"])
    assert m["reports"]["recall_5m"] > 0.5 and m["reports"]["precision_5m"] > 0.9  # truth boxes, ideal world
    assert m["reports"]["cep50_m"] < 1.5
    # every report passed the scheduler: at most report_rate_hz per track, first ones at confirmation
    rep = rp.run.reports
    for tid in np.unique(rep.ids):
        t = rep.t_unix_s[rep.ids == tid]
        assert np.all(np.diff(t) >= 1.0 / cfg.report.report_rate_hz - 1e-6)
    # the same cache replayed with other settings: deterministic, and the settings take effect
    again = ls.score_replay(ls.replay(detected, cfg))
    assert again["reports"] == m["reports"]
    slow = load_config(DEFAULT_CONFIG, environ={"PAYLOAD_REPORT__REPORT_RATE_HZ": "0.5"})
    assert ls.score_replay(ls.replay(detected, slow))["reports"]["reports_total"] < m["reports"]["reports_total"]


def test_overrides_are_profile_environment_variables() -> None:
    assert ls._overrides(["tracker.confirm_hits=3", "report.coast_in_view=true"]) == {
        "PAYLOAD_TRACKER__CONFIRM_HITS": "3", "PAYLOAD_REPORT__COAST_IN_VIEW": "true"}
    with pytest.raises(SystemExit, match=r"SECTION\.KEY=VALUE"):
        ls._overrides(["confirm_hits"])
