"""``payload-app export``: a recorded session as GeoJSON, CSV and KML."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from payload_app.report.settings import ReportSettings
from payload_app.report.store import SessionStore
from tests.report.cli_runner import run_cli as main
from tests.report.factories import LAT0_DEG, LON0_DEG, make_frame_set, make_track


@pytest.fixture
def session(tmp_path: Path) -> Path:
    with SessionStore(ReportSettings(), tmp_path / "session") as store:
        for k in range(5):
            store.record_tracks([make_track(1, t_boot_ms=1000.0 * k, north_m=10.0 * k),
                                 make_track(2, t_boot_ms=1000.0 * k, east_m=-5.0 * k)])
        store.record_tracks([make_track(3)])
        for k in range(4):
            store.record_frame_set(make_frame_set(k))
    return tmp_path / "session"


def test_export_writes_geojson_csv_kml(session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gj, cs, kml = tmp_path / "t.geojson", tmp_path / "t.csv", tmp_path / "t.kml"
    assert main(["export", str(session), "--geojson", str(gj), "--csv", str(cs), "--kml", str(kml)]) == 0
    assert "exported 11 track points" in capsys.readouterr().out

    doc = json.loads(gj.read_text())
    points = [f for f in doc["features"] if f["geometry"]["type"] == "Point"]
    paths = [f for f in doc["features"] if f["geometry"]["type"] == "LineString"]
    tracks = [f for f in paths if f["properties"]["kind"] == "path"]
    assert len(points) == 11 and sorted(f["properties"]["track_id"] for f in tracks) == [1, 2]
    flight = [f for f in paths if f["properties"]["kind"] == "flight_path"]
    assert len(flight) == 1 and len(flight[0]["geometry"]["coordinates"]) == 4
    lon, lat, _ = points[0]["geometry"]["coordinates"]  # GeoJSON order: lon, lat
    assert lat == pytest.approx(LAT0_DEG) and lon == pytest.approx(LON0_DEG)
    assert paths[0]["geometry"]["coordinates"][-1][1] > LAT0_DEG  # track 1 went north

    rows = list(csv.DictReader(cs.open()))
    assert len(rows) == 11 and {"track_id", "t_boot_ms", "lat_deg", "lon_deg", "h_acc_m"} <= set(rows[0])
    assert float(rows[0]["h_acc_m"]) == pytest.approx(2.0)  # sqrt(max(4, 2.25))

    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ET.parse(kml).getroot()
    assert len(root.findall(".//k:Folder", ns)) == 3
    assert len(root.findall(".//k:LineString", ns)) == 3  # two tracks and the flight path


def test_export_errors_are_clear(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["export", str(tmp_path), "--geojson", str(tmp_path / "x.geojson")]) == 1
    assert "no record.sqlite" in capsys.readouterr().err
    assert main(["export", str(tmp_path)]) == 2
    assert "nothing to do" in capsys.readouterr().err
