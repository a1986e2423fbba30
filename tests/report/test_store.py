"""Flight record: one writer thread, batched transactions, flush/close, manifest, kill -9 safety."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from payload_app.report.settings import ReportSettings
from payload_app.report.store import SessionStore, new_session_dir, read_rows
from payload_app.types import Detection
from tests.report.factories import make_frame_set, make_track


def test_rows_of_every_table_are_committed_and_readable(tmp_path: Path) -> None:
    store = SessionStore.create(ReportSettings(), tmp_path, manifest={"profile": "test", "model": "tiny"})
    assert not (tmp_path / "sessions").exists()  # constructing does no I/O
    store.open()
    store.record_frame_set(make_frame_set(0))
    store.record_frame_set(make_frame_set(1, with_pose=False))
    store.record_detections([Detection((1.0, 2.0, 30.0, 40.0), 0.9)], frame_seq=1, t_boot_ms=10_100.0)
    store.record_tracks([make_track(7), make_track(8, state="coasting")])
    store.record_report("PAYLOAD_TRACK_REPORT", 53100, 73, 7)
    store.record_item_reached(4)
    store.record_command(31010, (1.0, 0, 0, 0, 0, 0, float("nan")), 1, 1, "mission", 191, 0)
    assert store.flush()
    assert store.stats().committed == {"frame_sets": 2, "detections": 1, "tracks": 2, "reports": 1,
                                       "mission_events": 2}
    events = read_rows(store.session_dir, "mission_events")
    assert [(e["kind"], e["seq"], e["command"], e["source"]) for e in events] == [
        ("item_reached", 4, None, None), ("command", None, 31010, "mission")]
    assert json.loads(events[1]["params"]) == [1.0, 0, 0, 0, 0, 0, None]
    tracks = read_rows(store.session_dir, "tracks")
    assert [r["track_id"] for r in tracks] == [7, 8] and tracks[1]["state"] == "coasting"
    # schema 2: the box of the last associated detection (calibrate boresight needs it)
    assert (tracks[0]["box_x_min_px"], tracks[0]["box_y_max_px"]) == (100.0, 150.0) and tracks[0]["updated"] is None
    poses = read_rows(store.session_dir, "frame_sets")
    assert poses[0]["q_w"] == pytest.approx(0.9238795) and poses[1]["lat_deg"] is None
    store.close()
    manifest = json.loads((store.session_dir / "manifest.json").read_text())
    assert manifest["profile"] == "test" and manifest["ended_utc"] is not None
    assert manifest["rows"]["tracks"] == 2


def test_close_drains_everything_queued(tmp_path: Path) -> None:
    settings = ReportSettings(store_batch_rows=50, store_flush_interval_s=5.0)
    with SessionStore(settings, tmp_path / "s") as store:
        store.record_tracks(make_track(i) for i in range(1234))
    assert len(read_rows(tmp_path / "s", "tracks")) == 1234
    journal = sqlite3.connect(tmp_path / "s" / "record.sqlite").execute("PRAGMA journal_mode").fetchone()[0]
    assert journal == "wal"


def test_closed_store_refuses_rows(tmp_path: Path) -> None:
    store = SessionStore(ReportSettings(store_queue_size=100), tmp_path / "s")
    store.close()
    with pytest.raises(RuntimeError, match="closed"):
        store.record_tracks([make_track(1)])
    store.close()  # idempotent


def test_bad_table_and_missing_session_are_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown flight-record table 'nope'"):
        read_rows(tmp_path, "nope")
    with pytest.raises(FileNotFoundError, match="session directory"):
        read_rows(tmp_path, "tracks")


def test_session_dirs_are_unique(tmp_path: Path) -> None:
    a, b = new_session_dir(tmp_path, 0.0), new_session_dir(tmp_path, 0.0)
    assert a != b and a.parent == b.parent == tmp_path / "sessions"


WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from payload_app.report.settings import ReportSettings
    from payload_app.report.store import SessionStore
    from tests.report.factories import make_track
    store = SessionStore(ReportSettings(store_flush_interval_s=0.05), Path(sys.argv[1])).open()
    n = 0
    while True:
        store.record_tracks([make_track(n + i) for i in range(50)])
        n += 50
        if store.flush():
            print(n, flush=True)  # n rows are committed now
        time.sleep(0.002)
    """
)


def test_kill_minus_9_loses_no_committed_row(tmp_path: Path) -> None:
    session = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(session)], stdout=subprocess.PIPE, text=True,
        cwd=Path(__file__).resolve().parents[2], env={**os.environ, "PYTHONPATH": str(Path.cwd())},
    )
    committed = 0
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 30
        while committed < 2000 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            committed = int(line)
        assert committed >= 2000, "writer subprocess did not commit"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    rows = read_rows(session, "tracks")
    assert len(rows) >= committed
    assert sorted(r["track_id"] for r in rows)[:committed] == list(range(committed))


def test_numpy_values_are_stored_and_bad_rows_are_dropped_not_raised(tmp_path: Path) -> None:
    import dataclasses

    import numpy as np

    with SessionStore(ReportSettings(), tmp_path / "s") as store:
        good = dataclasses.replace(make_track(1), track_id=np.int64(5), hits=np.int32(3),
                                   lat_deg=np.float32(47.5))  # type: ignore[arg-type]
        bad = dataclasses.replace(make_track(2), lat_deg=None)  # type: ignore[arg-type]
        store.record_tracks([good, bad])
        assert store.flush()
        assert store.stats().dropped == 1 and "tracks" in (store.last_row_error or "")
    rows = read_rows(tmp_path / "s", "tracks")
    assert [(r["track_id"], r["hits"]) for r in rows] == [(5, 3)]


def test_body_rates_are_recorded_so_a_replay_locates_with_the_flights_uncertainty(tmp_path: Path) -> None:
    """Geolocation widens a target's uncertainty for timing error by the body rates (a turn);
    the record keeps them with the pose (schema 3), so a reprocessing gets the flight's h_acc."""
    import dataclasses

    from payload_app.geo.geolocate import Geolocator
    from payload_app.geo.settings import GeoSettings
    from payload_app.report.record_schema import pose_from_row

    turning = dataclasses.replace(make_frame_set(0), state=dataclasses.replace(
        make_frame_set(0).state, rate_frd_rad_s=(0.05, -0.02, 0.35)))
    store = SessionStore(ReportSettings(), tmp_path / "s").open()
    store.record_frame_set(turning)
    store.record_frame_set(make_frame_set(1))  # telemetry without rates
    store.close()
    rows = read_rows(tmp_path / "s", "frame_sets")
    replayed = [pose_from_row(r) for r in rows]
    assert replayed[0] is not None and replayed[0].rate_frd_rad_s == (0.05, -0.02, 0.35)
    assert replayed[1] is not None and replayed[1].rate_frd_rad_s is None

    geo = GeoSettings(sigma_timing_ms=25.0)
    box = [Detection((180.0, 140.0, 210.0, 160.0), 0.9)]
    assert turning.state is not None
    (flown,), _ = Geolocator(geo).locate_all(box, turning.state)
    (again,), _ = Geolocator(geo).locate_all(box, replayed[0])
    (no_rates,), _ = Geolocator(geo).locate_all(box, dataclasses.replace(replayed[0], rate_frd_rad_s=None))
    assert again.h_acc_m == pytest.approx(flown.h_acc_m, rel=1e-9)
    assert no_rates.h_acc_m < flown.h_acc_m - 0.005  # what the replay got before schema 3


def test_a_record_of_an_older_schema_gets_the_new_columns_and_keeps_its_rows(tmp_path: Path) -> None:
    """A schema-2 record (frame_sets without the body-rate columns) opened to be written again:
    the columns are added, its old rows read back without rates, new rows with them."""
    import dataclasses

    from payload_app.report.record_schema import pose_from_row

    session = tmp_path / "old"
    session.mkdir()
    with sqlite3.connect(session / "record.sqlite") as db:
        db.execute("CREATE TABLE frame_sets (seq INTEGER NOT NULL, t_mono_ns INTEGER NOT NULL, t_boot_ms REAL, "
                   "t_unix_s REAL, modalities INTEGER NOT NULL, lat_deg REAL, lon_deg REAL, alt_amsl_m REAL, "
                   "alt_rel_home_m REAL, q_w REAL, q_x REAL, q_y REAL, q_z REAL, vel_n_m_s REAL, vel_e_m_s REAL, "
                   "vel_d_m_s REAL, stale INTEGER)")
        db.execute("INSERT INTO frame_sets VALUES (0, 1, 10000.0, 1.0, 7, 47.4, 8.5, 588.0, 100.0, 1.0, 0.0, 0.0, "
                   "0.0, 5.0, 0.0, 0.0, 0)")
    old = pose_from_row(read_rows(session, "frame_sets")[0])
    assert old is not None and old.rate_frd_rad_s is None
    store = SessionStore(ReportSettings(), session).open()
    frame = make_frame_set(1)
    assert frame.state is not None
    store.record_frame_set(dataclasses.replace(frame, state=dataclasses.replace(frame.state,
                                                                               rate_frd_rad_s=(0.0, 0.0, 0.2))))
    store.close()
    assert store.stats().dropped == 0
    rows = read_rows(session, "frame_sets")
    assert [r["seq"] for r in rows] == [0, 1]
    assert [None if (p := pose_from_row(r)) is None else p.rate_frd_rad_s for r in rows] == [None, (0.0, 0.0, 0.2)]
