"""``calibrate boresight``: a known misalignment and latency recovered from a synthetic flight record."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from payload_app.cli import main as run_cli
from payload_app.config import ConfigError, load_config
from payload_app.geo.boresight import PARAM_NAMES, BoresightError, calibrate_boresight, load_sightings, locate
from payload_app.geo.settings import GeoSettings
from payload_app.report.settings import ReportSettings
from payload_app.report.store import SessionStore
from tests.geo.boresight_record import sitl_like_geo, write_record

TRUE = (0.4, -0.5, 0.6, 25.0)  # roll, pitch, yaw deg; latency ms


@pytest.fixture(scope="module")
def record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    session = tmp_path_factory.mktemp("flight") / "session"
    n = write_record(session, sitl_like_geo(), TRUE[:3], TRUE[3])
    assert n > 500
    return session


@pytest.fixture(scope="module")
def calibrated(record: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The CLI run once on the record, with the SITL camera profile."""
    profile = tmp_path_factory.mktemp("profile") / "geo.toml"
    profile.write_text("[geo]\nhfov_deg = 40.0\nmount_pitch_deg = -70.0\nsigma_timing_ms = 25.0\n")
    out = tmp_path_factory.mktemp("cal") / "boresight.json"
    assert run_cli(["calibrate", "boresight", "--record", str(record), "--out", str(out),
                    "--config", str(profile)]) == 0
    return out


def test_estimate_recovers_the_misalignment_and_latency_within_its_uncertainty(calibrated: Path) -> None:
    doc = json.loads(calibrated.read_text())
    print(json.dumps(doc, indent=1))
    assert doc["converged"] and doc["n_stationary_objects"] >= 10
    for name, truth in zip(PARAM_NAMES, TRUE, strict=True):
        value, sigma = doc[name], doc["sigma"][name]
        assert abs(value - truth) <= 3.0 * sigma, (name, value, truth, sigma)
    assert doc["estimated"] == list(PARAM_NAMES) and doc["held"] == []  # four legs at four speeds: all observable
    assert max(doc["sigma"][n] for n in PARAM_NAMES[:3]) < 0.05 and doc["sigma"]["exposure_latency_ms"] < 6.0
    assert doc["cross_validation"]["passed"] and doc["cross_validation"]["gain"] > 0.5
    assert doc["scatter_rms_m"]["after"] < 0.3 * doc["scatter_rms_m"]["before"]
    assert np.asarray(doc["covariance"]).shape == (4, 4)


def test_the_calibrated_profile_locates_the_parked_vehicles_tighter(record: Path, calibrated: Path) -> None:
    doc = json.loads(calibrated.read_text())
    cfg = load_config(None, environ={"PAYLOAD_GEO__BORESIGHT_FILE": str(calibrated)})
    assert cfg.geo.boresight_roll_deg == pytest.approx(doc["boresight_roll_deg"])
    assert cfg.geo.exposure_latency_ms == pytest.approx(doc["exposure_latency_ms"])
    base = sitl_like_geo()
    applied = GeoSettings(**{**base.model_dump(), "boresight_file": calibrated})
    assert applied.boresight_yaw_deg == pytest.approx(doc["boresight_yaw_deg"])
    sightings = load_sightings(record, base)

    def spread(settings: GeoSettings) -> float:
        """RMS offset of each track's sightings from their mean, located by the Geolocator itself."""
        from payload_app.geo.geolocate import Geolocator

        geo = Geolocator(settings)
        ne = np.array([geo.ground_points(sightings.uv_px[k:k + 1], geo.pose(sightings.states[f]),
                                         sightings.point_height_m)[0, :2]
                       for k, f in enumerate(sightings.frame)])
        offsets = [ne[sightings.track_id == t] - ne[sightings.track_id == t].mean(axis=0)
                   for t in np.unique(sightings.track_id)]
        return float(np.sqrt(np.mean(np.concatenate(offsets) ** 2)))

    assert spread(applied) < 0.5 * spread(base)
    ne = locate(sightings, base, np.array([doc[n] for n in PARAM_NAMES]))
    assert np.isfinite(ne).all()


def test_noisy_attitude_and_pixels_still_give_an_estimate_within_its_uncertainty(tmp_path: Path) -> None:
    """0.2 deg white attitude noise on the recorded poses, 1 px on the boxes (field-like)."""
    write_record(tmp_path / "s", sitl_like_geo(), TRUE[:3], TRUE[3], attitude_noise_deg=0.2, pixel_noise_px=1.0)
    est = calibrate_boresight(tmp_path / "s", sitl_like_geo())
    for value, truth, sigma in zip(est.values, TRUE, est.sigma, strict=True):
        assert abs(value - truth) <= 3.0 * sigma, (value, truth, sigma)
    assert est.scatter_rms_after_m < 0.6 * est.scatter_rms_before_m
    # The noise leaves the latency to +-13 ms from the data alone (> half its 25 ms prior): held at
    # the profile's 0 ms, its prior sigma propagated into the pitch it trades with.
    assert est.status[3] == "held" and est.sigma[3] == pytest.approx(25.0)
    assert est.sigma[1] > 0.1 and abs(est.covariance[1, 3]) > 0.5 * est.sigma[1] * est.sigma[3]


def test_at_one_constant_speed_pitch_and_latency_trade_off_and_the_uncertainty_says_so(tmp_path: Path) -> None:
    """Two opposite legs at the same constant speed: a pitch error and a latency both move the
    sightings along the track (apart only through how the pitch shift grows with the view angle):
    the uncertainty shows the two strongly anti-correlated, and the estimate lies within it when
    judged jointly (one at 3 sigma is then expected along the traded direction)."""
    one_speed = (((0.0, -200.0), 90.0, 10.0), ((0.0, 200.0), 270.0, 10.0))
    write_record(tmp_path / "s", sitl_like_geo(), TRUE[:3], TRUE[3], legs=one_speed, speed_variation=0.0)
    est = calibrate_boresight(tmp_path / "s", sitl_like_geo())
    corr = est.covariance[1, 3] / (est.sigma[1] * est.sigma[3])
    assert corr < -0.9
    err = est.values - np.array(TRUE)
    mahalanobis2 = float(err @ np.linalg.solve(est.covariance, err))
    assert mahalanobis2 <= 18.47, (err, est.sigma)  # chi-square, 4 dof, 99.9 %: judged jointly
    assert est.to_json()["sigma"]["exposure_latency_ms"] > 2.0


def test_boresight_file_errors_name_the_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "b.json"
    bad.write_text(json.dumps({"boresight_roll_deg": 0.1, "boresight_pitch_deg": "x"}))
    with pytest.raises(ConfigError, match="boresight_pitch_deg"):
        load_config(None, environ={"PAYLOAD_GEO__BORESIGHT_FILE": str(bad)})
    with pytest.raises(ConfigError, match="file not found"):
        load_config(None, environ={"PAYLOAD_GEO__BORESIGHT_FILE": str(tmp_path / "none.json")})


def test_missing_or_corrupt_record_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "b.json"
    assert run_cli(["calibrate", "boresight", "--record", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "no such session directory" in capsys.readouterr().err
    (tmp_path / "s").mkdir()
    assert run_cli(["calibrate", "boresight", "--record", str(tmp_path / "s"), "--out", str(out)]) == 2
    assert "no flight record" in capsys.readouterr().err
    (tmp_path / "s" / "record.sqlite").write_bytes(b"this is not sqlite" * 100)
    assert run_cli(["calibrate", "boresight", "--record", str(tmp_path / "s"), "--out", str(out)]) == 2
    assert "not a readable flight record" in capsys.readouterr().err
    old = tmp_path / "old"
    old.mkdir()
    with sqlite3.connect(old / "record.sqlite") as db:  # schema 1: tracks without boxes
        db.execute("CREATE TABLE frame_sets (seq INTEGER)")
        db.execute("CREATE TABLE tracks (t_boot_ms REAL, track_id INTEGER)")
    assert run_cli(["calibrate", "boresight", "--record", str(old), "--out", str(out)]) == 2
    assert "schema 2" in capsys.readouterr().err
    assert run_cli(["calibrate", "boresight", "--out", str(out)]) == 2
    assert not out.exists()
    empty = tmp_path / "empty"
    SessionStore(ReportSettings(), empty).open().close()  # a real record of a flight that saw nothing
    with pytest.raises(BoresightError, match="no associated detections"):
        calibrate_boresight(empty, sitl_like_geo())
    assert run_cli(["calibrate", "boresight", "--record", str(empty), "--out", str(out)]) == 2
