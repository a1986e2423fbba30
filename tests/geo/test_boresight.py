"""``calibrate boresight``: a known misalignment and latency recovered from a synthetic flight record."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from payload_app.cli import main as run_cli
from payload_app.config import ConfigError, load_config
from payload_app.geo.boresight import BoresightRefused, calibrate_boresight, locate
from payload_app.geo.boresight_data import PARAM_NAMES, BoresightError, load_sightings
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
    assert max(doc["sigma"][n] for n in PARAM_NAMES[:3]) < 0.05 and doc["sigma"]["exposure_latency_ms"] < 8.0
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


ONE_SPEED = (((0.0, -200.0), 90.0, 10.0), ((0.0, 200.0), 270.0, 10.0))
"""Two opposite legs at one constant speed: a pitch error and a latency both move the sightings
along the track with the sign of the heading (apart only through how the pitch shift grows with
the view angle), as on a survey lawnmower."""
FIELD_NOISE = {"attitude_noise_deg": 0.2, "pixel_noise_px": 1.0}
"""With field-like noise that small difference is lost: the flight alone gives the latency to
about +-50 ms (with clean pixels and poses it would still resolve it to about +-8 ms)."""


def test_at_one_constant_speed_the_latency_is_held_and_its_prior_propagates_into_the_pitch(tmp_path: Path) -> None:
    """True latency 25 ms, unresolvable here: held at the profile's 0 ms with its prior sigma, and
    the pitch fitted with it carries that uncertainty (anti-correlated), so the estimate lies
    within its uncertainty when judged jointly."""
    write_record(tmp_path / "s", sitl_like_geo(), TRUE[:3], TRUE[3], legs=ONE_SPEED, speed_variation=0.0,
                 **FIELD_NOISE)
    est = calibrate_boresight(tmp_path / "s", sitl_like_geo())
    doc = est.to_json()
    assert "exposure_latency_ms" in doc["held"] and doc["parameters"]["exposure_latency_ms"]["value"] == 0.0
    reason = doc["parameters"]["exposure_latency_ms"]["reason"]
    assert "determines it only to" in reason and "boresight_pitch_deg" in reason, reason
    assert doc["sigma"]["exposure_latency_ms"] == pytest.approx(25.0)
    corr = est.covariance[1, 3] / (est.sigma[1] * est.sigma[3])
    assert corr < -0.9
    err = est.values - np.array(TRUE)
    mahalanobis2 = float(err @ np.linalg.solve(est.covariance, err))
    assert mahalanobis2 <= 18.47, (err, est.sigma)  # chi-square, 4 dof, 99.9 %: judged jointly


def test_degenerate_flight_with_no_latency_recovers_the_mount(tmp_path: Path) -> None:
    """The same one-speed flight with a camera that really has no latency (an RFP/1 network camera
    stamps its own exposure): the latency is held at 0 and roll, pitch and yaw come out right,
    where a free latency would have traded against the pitch."""
    write_record(tmp_path / "s", sitl_like_geo(), TRUE[:3], 0.0, legs=ONE_SPEED, speed_variation=0.0, **FIELD_NOISE)
    est = calibrate_boresight(tmp_path / "s", sitl_like_geo())
    assert est.status[3] == "held" and est.values[3] == 0.0 and "pitch" in est.estimated[0] + est.estimated[-1]
    for name, value, truth, sigma, status in zip(PARAM_NAMES, est.values, (*TRUE[:3], 0.0), est.sigma, est.status,
                                                 strict=True):
        assert abs(value - truth) <= 3.0 * sigma, (name, value, truth, sigma)
        if status == "held":  # at the profile's value, with the profile's own uncertainty
            assert value == 0.0 and sigma == pytest.approx(est.prior_sigma[PARAM_NAMES.index(name)])
    assert est.cross_validation["passed"] and est.scatter_rms_after_m < 0.6 * est.scatter_rms_before_m


def test_a_camera_that_moved_during_the_flight_is_refused_by_cross_validation(tmp_path: Path) -> None:
    """The mount shifts between the first two legs and the last two (+m, then -m): fitted on the
    others, the held-out parts of the flight scatter more than uncalibrated with every parameter
    set tried (all three, then fewer), so no calibration is written (exit 3) and the report says why."""
    m, n = (0.8, 0.5, 0.0), (-0.8, -0.5, 0.0)
    write_record(tmp_path / "s", sitl_like_geo(), (0.0, 0.0, 0.0), 0.0, leg_misalignment_deg=(m, m, n, n),
                 speed_variation=0.0)
    with pytest.raises(BoresightRefused, match="held-out") as info:
        calibrate_boresight(tmp_path / "s", sitl_like_geo())
    tried = info.value.report["tried"]
    assert len(tried) >= 2 and all(t["gain"] <= 0.0 for t in tried), tried
    profile = tmp_path / "geo.toml"
    profile.write_text("[geo]\nhfov_deg = 40.0\nmount_pitch_deg = -70.0\nsigma_timing_ms = 25.0\n")
    out = tmp_path / "b.json"
    assert run_cli(["calibrate", "boresight", "--record", str(tmp_path / "s"), "--out", str(out),
                    "--config", str(profile)]) == 3
    assert not out.exists()


def test_too_few_tracks_exit_2_naming_the_count(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_record(tmp_path / "s", sitl_like_geo(), TRUE[:3], TRUE[3], n_parked=2,
                 legs=(((0.0, -200.0), 90.0, 8.0),))
    out = tmp_path / "b.json"
    assert run_cli(["calibrate", "boresight", "--record", str(tmp_path / "s"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "too few to calibrate" in err and "need 5" in err and "calibration.plan" in err
    assert not out.exists()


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
