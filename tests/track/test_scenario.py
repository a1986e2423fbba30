"""End-to-end accuracy of camera model + geolocation + tracking on a synthetic flight."""

from __future__ import annotations

import numpy as np

from tests.track.scenario import run_scenario


def test_cep_at_100_m_agl_25_deg_off_nadir() -> None:
    result = run_scenario(duration_s=20.0, seed=1)
    single = result.single_errors_m()
    tracked = result.confirmed_track_errors_m()
    assert len(single) > 300 and len(tracked) > 300
    cep_single, cep_track = float(np.median(single)), float(np.median(tracked))
    print(f"single CEP50 {cep_single:.2f} m (n={len(single)}), track CEP50 {cep_track:.2f} m (n={len(tracked)})")
    assert cep_single <= 3.0
    assert cep_track <= 2.0
    assert cep_track < cep_single  # filtering helps


def test_reported_h_acc_is_consistent_with_the_errors() -> None:
    result = run_scenario(duration_s=8.0, seed=2, clutter_per_frame=0.0)
    errs, h_acc = [], []
    for f in result.frames:
        for tg, v in zip(f.targets, f.target_truth, strict=True):
            errs.append(np.hypot(*(np.asarray(tg.pos_ned_m[:2]) - f.truth_ne_m[v])))
            h_acc.append(tg.h_acc_m)
    rms, mean_h_acc = float(np.sqrt(np.mean(np.square(errs)))), float(np.mean(h_acc))
    assert 0.7 < rms / mean_h_acc < 1.3  # h_acc is the DRMS (1-sigma radial) error


def test_cep_with_a_constant_attitude_bias_recall_0_8_and_clutter() -> None:
    # 0.3 deg white + 0.4 deg constant bias: the bias survives filtering, the white part does not.
    result = run_scenario(duration_s=20.0, seed=1, sigma_att_deg=0.3, att_bias_deg=0.4, recall=0.8,
                          clutter_per_frame=1.0)
    cep_single = float(np.median(result.single_errors_m()))
    cep_track = float(np.median(result.confirmed_track_errors_m()))
    assert cep_single <= 3.0 and cep_track <= 2.0 and cep_track < cep_single
    # Clutter (random pixels, scores 0.2-0.6) rarely becomes a confirmed track.
    ids = {t.track_id for f in result.frames for t in f.tracks if t.state == "confirmed"}
    assert len(ids) <= 8  # 6 vehicles
