"""Run scoring: exact metrics on hand-made runs, an identity swap, the ceiling, bad files, the CLI."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from payload_app.track import cli
from payload_app.track.evaluate import evaluate_run_dir, score_run
from payload_app.track.run_files import EvalInputError, load_run
from tests.track.geojson_run import point, write
from tests.track.scenario import run_scenario

T0 = 1_700_000_000.0


def two_vehicle_run(run: Path, swap_at: int | None = None, offset_m: float = 0.0, n: int = 20) -> None:
    """Vehicles 7 and 9 drive east 30 m apart; tracks 1 and 2 report them (swapping ids at swap_at)."""
    truth, reports, dets = [], [], []
    for k in range(n):
        t = T0 + 0.1 * k
        for vid, north in ((7, 0.0), (9, 30.0)):
            truth.append(point(north, 1.0 * k, vehicle_id=vid, t_unix_s=t))
            tid = 1 if vid == 7 else 2
            if swap_at is not None and k >= swap_at:
                tid = 3 - tid
            reports.append(point(north + offset_m, 1.0 * k, track_id=tid, t_unix_s=t, h_acc_m=1.0))
            dets.append(point(north, 1.0 * k + 2.0 * offset_m, t_unix_s=t))
    write(run / "truth.geojson", truth)
    write(run / "reports.geojson", reports)
    write(run / "detections.geojson", dets)


def test_perfect_reports_score_one(tmp_path: Path) -> None:
    two_vehicle_run(tmp_path)
    m = score_run(load_run(tmp_path))
    assert m["tracking"]["MOTA"] == pytest.approx(1.0) and m["tracking"]["IDF1"] == pytest.approx(1.0)
    assert m["tracking"]["HOTA"] == pytest.approx(1.0) and m["tracking"]["IDSW"] == 0
    assert m["reports"]["cep50_m"] == pytest.approx(0.0, abs=1e-6) and m["reports"]["n"] == 40


def test_offsets_show_in_cep_and_similarity(tmp_path: Path) -> None:
    two_vehicle_run(tmp_path, offset_m=1.5)
    m = score_run(load_run(tmp_path))
    assert m["reports"]["cep50_m"] == pytest.approx(1.5, abs=1e-3)
    assert m["detections"]["cep50_m"] == pytest.approx(3.0, abs=1e-3)
    assert m["tracking"]["MOTA"] == pytest.approx(1.0)  # 1.5 m is within the 2.5 m match distance
    assert 0.6 < m["tracking"]["HOTA"] < 0.8  # HOTA integrates localisation (similarity 0.7)


def test_identity_swap_costs_idf1_but_not_the_ceiling(tmp_path: Path) -> None:
    two_vehicle_run(tmp_path, swap_at=10)
    m = score_run(load_run(tmp_path))
    assert m["tracking"]["IDSW"] == 2
    assert m["tracking"]["IDF1"] == pytest.approx(0.5)
    assert m["tracking"]["MOTA"] == pytest.approx(1.0 - 2 / 40)
    ceiling = m["tracking_perfect_ids"]
    assert ceiling["IDF1"] == pytest.approx(1.0) and ceiling["MOTA"] == pytest.approx(1.0)


def test_missing_track_reports_are_false_negatives(tmp_path: Path) -> None:
    two_vehicle_run(tmp_path)
    doc = json.loads((tmp_path / "reports.geojson").read_text())
    doc["features"] = [f for f in doc["features"] if f["properties"]["track_id"] == 1]
    (tmp_path / "reports.geojson").write_text(json.dumps(doc))
    m = score_run(load_run(tmp_path))
    assert m["tracking"]["MOTA"] == pytest.approx(0.5) and m["tracking"]["CLR_FN"] == 20


def test_ground_tool_files_with_mixed_messages_score_track_reports_only(tmp_path: Path) -> None:
    two_vehicle_run(tmp_path)
    doc = json.loads((tmp_path / "reports.geojson").read_text())
    for f in doc["features"]:
        f["properties"].update(msg_type="PAYLOAD_TRACK_REPORT", state="updated")
    extra = [point(500.0, 500.0, t_unix_s=T0 + 0.1 * k) for k in range(20)]
    for f in extra:
        f["properties"].update(msg_type="CAMERA_TRACKING_GEO_STATUS", track_id=None)
    lost = point(900.0, 900.0, track_id=1, t_unix_s=T0 + 1.0)
    lost["properties"].update(msg_type="PAYLOAD_TRACK_REPORT", state="lost")
    doc["features"] += [*extra, lost]
    (tmp_path / "reports.geojson").write_text(json.dumps(doc))
    run = load_run(tmp_path)
    assert len(run.reports) == 40
    assert score_run(run)["tracking"]["MOTA"] == pytest.approx(1.0)


def test_bad_inputs_name_the_file_and_feature(tmp_path: Path) -> None:
    with pytest.raises(EvalInputError, match=r"truth\.geojson: file not found"):
        load_run(tmp_path)
    write(tmp_path / "truth.geojson", [point(0, 0, vehicle_id=1, t_unix_s=T0), point(0, 0, t_unix_s=T0)])
    write(tmp_path / "reports.geojson", [])
    with pytest.raises(EvalInputError, match=r"feature 1: missing or bad 'vehicle_id'"):
        load_run(tmp_path)
    (tmp_path / "truth.geojson").write_text("{not json")
    with pytest.raises(EvalInputError, match="not readable GeoJSON"):
        load_run(tmp_path)


def test_eval_track_cli_writes_json_and_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    two_vehicle_run(tmp_path, offset_m=0.5)
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers())
    args = parser.parse_args(["eval-track", "--run", str(tmp_path)])
    assert args.handler(args) == 0
    out = capsys.readouterr().out
    assert "MOTA" in out and "ceiling" in out
    metrics = json.loads((tmp_path / "metrics_track.json").read_text())
    assert metrics["reports"]["cep50_m"] == pytest.approx(0.5, abs=1e-3)
    png = (tmp_path / "track_eval.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    args = parser.parse_args(["eval-track", "--run", str(tmp_path), "--json"])
    assert args.handler(args) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["reports"]["cep50_m"] == pytest.approx(0.5, abs=1e-3)  # stdout: the JSON alone
    assert "MOTA" in out.err
    args = parser.parse_args(["eval-track", "--run", str(tmp_path / "nope")])
    assert args.handler(args) == 2


def test_scored_scenario_run_is_plausible(tmp_path: Path) -> None:
    result = run_scenario(duration_s=10.0, seed=4)
    truth, reports, dets = [], [], []
    for f in result.frames:
        t = T0 + f.t_s
        truth += [point(ne[0], ne[1], vehicle_id=v, t_unix_s=t) for v, ne in enumerate(f.truth_ne_m)]
        dets += [point(tg.pos_ned_m[0], tg.pos_ned_m[1], t_unix_s=t) for tg in f.targets]
        reports += [point(tr.pos_ned_m[0], tr.pos_ned_m[1], track_id=tr.track_id, t_unix_s=t)
                    for tr in f.tracks if tr.state == "confirmed"]
    write(tmp_path / "truth.geojson", truth)
    write(tmp_path / "reports.geojson", reports)
    write(tmp_path / "detections.geojson", dets)
    m = evaluate_run_dir(tmp_path)
    print(json.dumps({k: m[k] for k in ("detections", "reports", "tracking", "tracking_perfect_ids")}))
    assert m["reports"]["cep50_m"] < m["detections"]["cep50_m"] < 3.0
    assert m["tracking_perfect_ids"]["IDF1"] >= m["tracking"]["IDF1"] > 0.3


def gap_run(run: Path, *, list_hidden: bool, coast_offset_m: float | None = None, h_acc_m: float = 1.0) -> None:
    """Vehicle 5 drives east at 1 m/frame for 30 frames, out of view in frames 10..19 (a gap).

    Track 1 reports it exactly whenever it is visible. ``list_hidden``: truth lists it in the gap
    with ``visible: false`` (complete truth) instead of leaving it out. ``coast_offset_m``: track 1
    also reports coasting in the gap, that far north of where the vehicle really is.
    """
    truth, reports = [], []
    for k in range(30):
        t = T0 + 0.1 * k
        hidden = 10 <= k < 20
        truth.append(point(0.0, 1.0 * k, vehicle_id=8, t_unix_s=t))  # a second vehicle keeps frame times
        if not hidden or list_hidden:
            truth.append(point(20.0, 1.0 * k, vehicle_id=5, t_unix_s=t, visible=not hidden))
        reports.append(point(0.0, 1.0 * k, track_id=2, t_unix_s=t, h_acc_m=h_acc_m, state="updated"))
        if not hidden:
            reports.append(point(20.0, 1.0 * k, track_id=1, t_unix_s=t, h_acc_m=h_acc_m, state="updated"))
        elif coast_offset_m is not None:
            reports.append(point(20.0 + coast_offset_m, 1.0 * k, track_id=1, t_unix_s=t, h_acc_m=h_acc_m,
                                 state="coasting"))
    write(run / "truth.geojson", truth)
    write(run / "reports.geojson", reports)


@pytest.mark.parametrize("list_hidden", [False, True])
def test_perfect_reports_at_every_visible_instant_score_one_across_a_gap(tmp_path: Path, list_hidden: bool) -> None:
    gap_run(tmp_path, list_hidden=list_hidden)
    m = score_run(load_run(tmp_path), hold_s=0.05)
    assert m["tracking"]["MOTA"] == pytest.approx(1.0) and m["tracking"]["IDF1"] == pytest.approx(1.0)
    assert m["tracking"]["CLR_FN"] == 0 and m["tracking"]["CLR_FP"] == 0
    assert m["reports"]["recall_5m"] == pytest.approx(1.0) and m["reports"]["precision_5m"] == pytest.approx(1.0)
    assert m["reports"]["purity"] == pytest.approx(1.0) and m["coasting"]["reports_total"] == 0


def test_truth_is_not_interpolated_across_a_gap(tmp_path: Path) -> None:
    from payload_app.track.truth_index import TruthIndex

    gap_run(tmp_path, list_hidden=False)
    index = TruthIndex(load_run(tmp_path).truth)
    assert 5 not in index.at(T0 + 1.5, visible_only=False)[0].tolist()  # inside the gap
    ids, pos = index.at(T0 + 0.25)  # between two joined points: interpolated
    assert pos[ids.tolist().index(5)] == pytest.approx([20.0, 2.5], abs=1e-3)
    lines = [ne for vid, ne, _ in index.segments() if vid == 5]
    assert len(lines) == 2 and all(np.ptp(ne[:, 1]) <= 9.0 + 1e-3 for ne in lines)  # no line over the gap
    gap_run(tmp_path, list_hidden=True)
    index = TruthIndex(load_run(tmp_path).truth)
    assert 5 not in index.at(T0 + 1.5)[0].tolist()
    ids, pos = index.at(T0 + 1.5, visible_only=False)  # complete truth: out of view, still known
    assert pos[ids.tolist().index(5)] == pytest.approx([20.0, 15.0], abs=1e-3)
    assert [vis for vid, _, vis in index.segments() if vid == 5] == [True, False, True]


def test_coasting_reports_are_scored_against_where_the_vehicle_really_was(tmp_path: Path) -> None:
    gap_run(tmp_path, list_hidden=True, coast_offset_m=12.0, h_acc_m=4.0)
    m = score_run(load_run(tmp_path), hold_s=0.05)
    c = m["coasting"]
    assert c["reports_total"] == 10 and c["n"] == 10 and c["unscored"] == 0 and c["false"] == 0
    assert c["cep50_m"] == pytest.approx(12.0, abs=1e-3)  # beyond the 10 m gate: still its own vehicle
    assert c["precision_5m"] == 0.0 and c["h_acc_calibration"] == 0.0  # 12 m > 2.45 * 4 m
    assert m["coasting_share"] == pytest.approx(10 / 60)
    assert m["tracking"]["MOTA"] == pytest.approx(1.0)  # coasting is out of the MOT picture
    gap_run(tmp_path, list_hidden=True, coast_offset_m=3.0, h_acc_m=1.5)
    c = score_run(load_run(tmp_path), hold_s=0.05)["coasting"]
    assert c["precision_5m"] == 1.0 and c["h_acc_calibration"] == 1.0 and c["purity"] == 1.0
    assert c["recall_5m"] == 0.0  # the vehicle was out of view: nothing visible to cover
    gap_run(tmp_path, list_hidden=False, coast_offset_m=3.0)  # truth of today: visible vehicles only
    c = score_run(load_run(tmp_path), hold_s=0.05)["coasting"]
    assert c["reports_total"] == 10 and c["n"] == 0 and c["unscored"] == 10


def test_h_acc_calibration_of_honest_gaussian_errors_is_about_95_percent(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    truth, reports = [], []
    for k in range(2000):
        t = T0 + 0.1 * k
        truth.append(point(0.0, 0.0, vehicle_id=1, t_unix_s=t))
        dn, de = rng.normal(0.0, 2.0, 2)
        reports.append(point(dn, de, track_id=1, t_unix_s=t, h_acc_m=2.0))
    write(tmp_path / "truth.geojson", truth)
    write(tmp_path / "reports.geojson", reports)
    m = score_run(load_run(tmp_path))["reports"]
    assert m["h_acc_calibration"] == pytest.approx(0.95, abs=0.015)
    assert m["cep50_m"] == pytest.approx(2.0 * 1.1774, rel=0.06)  # Rayleigh median
    assert m["precision_5m"] == pytest.approx(1 - np.exp(-(5.0**2) / 8.0), abs=0.03)


def test_purity_counts_reports_of_a_track_on_another_vehicle(tmp_path: Path) -> None:
    two_vehicle_run(tmp_path)
    doc = json.loads((tmp_path / "reports.geojson").read_text())
    for f in doc["features"]:  # track 1 jumps to vehicle 9 for its last 5 reports
        if f["properties"]["track_id"] == 2 and f["properties"]["t_unix_s"] >= T0 + 1.45:
            f["properties"]["track_id"] = 1
    (tmp_path / "reports.geojson").write_text(json.dumps(doc))
    m = score_run(load_run(tmp_path))["reports"]
    assert m["purity"] == pytest.approx(35 / 40)


def _series(rows: list[tuple[float, int, float, float]], **cols: object):  # type: ignore[no-untyped-def]
    """PointSeries of (t, id, north_m, east_m) rows, about the geojson_run origin."""
    from payload_app.track.run_files import make_series
    from tests.track.geojson_run import LAT0, LON0

    lat, lon = [], []
    for _, _, n, e in rows:
        p = point(n, e)["geometry"]["coordinates"]
        lon.append(p[0])
        lat.append(p[1])
    return make_series(t_unix_s=np.array([r[0] for r in rows]), ids=np.array([r[1] for r in rows]),
                       lat_deg=np.array(lat), lon_deg=np.array(lon), origin_lat_lon=(LAT0, LON0), **cols)


def test_recall_breakdown_names_the_stage_that_lost_each_truth_point() -> None:
    """Vehicle 7 (east along north 0): frames 0-4 undetected, 5-9 only a tentative track, 10-14 a
    confirmed but unreported track, 15-19 reported. Vehicle 9 (north 100): frames 0-4 reported 7 m
    off, 5-9 detected but untracked."""
    from payload_app.track.evaluate import TrackStates, recall_breakdown
    from payload_app.track.run_files import RunData
    from payload_app.track.truth_index import TruthIndex

    truth, reports, dets, tracks, codes = [], [], [], [], []
    for k in range(20):
        t = T0 + 0.25 * k
        truth += [(t, 7, 0.0, 1.0 * k), (t, 9, 100.0, 1.0 * k)]
        if k >= 5:
            dets.append((t, -1, 0.0, 1.0 * k))
            tracks.append((t, 1, 0.3, 1.0 * k))
            codes.append(0 if k < 10 else 1)
        if k >= 15:
            reports.append((t, 1, 0.3, 1.0 * k))
        if k < 5:
            reports.append((t, 2, 107.0, 1.0 * k))
        if 5 <= k < 10:
            dets.append((t, -1, 100.0, 1.0 * k))
    run = RunData(_series(truth), _series(reports, h_acc_m=np.ones(len(reports))), _series(dets),
                  (0.0, 0.0))
    index = TruthIndex(run.truth)
    bd = recall_breakdown(run, index, hold_s=1.0, tracks=TrackStates(_series(tracks), np.array(codes)))
    by = {(int(v), round(float(t) - T0, 2)): str(c) for v, t, c in zip(bd.vehicle, bd.t_unix_s, bd.cause, strict=True)}
    assert [by[(7, 0.25 * k)] for k in range(20)] == (["no_detection"] * 5 + ["unconfirmed"] * 5
                                                      + ["not_reported"] * 5 + ["covered"] * 5)
    # vehicle 9: a report 7 m off makes frames 0-4 report_off, and 5-7 while it is in the window
    # (t - hold_s, t]: at frame 8 (t = 2.0 s) the last one (t = 1.0 s) has left it
    assert [by[(9, 0.25 * k)] for k in range(10)] == ["report_off"] * 8 + ["not_tracked"] * 2
    counts = bd.counts()
    assert counts["total"] == 40 and counts["covered"] == 5
    assert counts["covered"] / counts["total"] == pytest.approx(score_run(run, mot=False)["reports"]["recall_5m"])
    # without the tracker's states the tracking causes are one
    plain = recall_breakdown(run, index, hold_s=1.0)
    assert plain.counts()["not_reported"] == 5 + 5 + 2 and plain.counts()["unconfirmed"] == 0


def test_truth_counts_only_while_detection_was_on(tmp_path: Path) -> None:
    """Reports cover vehicle 7 only while detection was on (frames 5-14 of 20): recall 1.0 with the
    detection intervals, 0.65 without; a malformed intervals file names itself."""
    from payload_app.track.run_files import INTERVALS_FILE, write_intervals

    truth, reports = [], []
    for k in range(20):
        t = T0 + 0.25 * k
        truth.append(point(0.0, 1.0 * k, vehicle_id=7, t_unix_s=t))
        if 5 <= k < 15:
            reports.append(point(0.0, 1.0 * k, track_id=1, t_unix_s=t, h_acc_m=1.0))
    write(tmp_path / "truth.geojson", truth)
    write(tmp_path / "reports.geojson", reports)
    # without intervals: 10 frames reported + 3 more while the last report is held (hold_s 1 s)
    assert score_run(load_run(tmp_path), mot=False)["reports"]["recall_5m"] == pytest.approx(13 / 20)
    write_intervals(tmp_path / INTERVALS_FILE, [(T0 + 1.2, T0 + 3.6)])
    m = score_run(load_run(tmp_path), mot=False)
    assert m["reports"]["recall_5m"] == pytest.approx(1.0) and m["counts"]["visible_truth_points"] == 10
    assert m["scored_intervals_unix_s"] == [[T0 + 1.2, T0 + 3.6]]
    write_intervals(tmp_path / INTERVALS_FILE, [(T0 + 1.2, None)])  # still on at the end
    assert load_run(tmp_path).truth.t_unix_s.size == 15
    (tmp_path / INTERVALS_FILE).write_text('{"intervals": []}')
    with pytest.raises(EvalInputError, match=INTERVALS_FILE):
        load_run(tmp_path)
