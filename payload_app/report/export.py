"""Export a session's tracks for GIS users: GeoJSON, CSV and KML.

Input is the ``tracks`` table of a session (:mod:`payload_app.report.store`). Coordinates are
WGS84; GeoJSON and KML order them (lon, lat, alt AMSL m) as those formats require. GeoJSON holds
one Point feature per track snapshot, one LineString per track and the UAV's flight path (from
the frame-set poses); CSV one row per snapshot; KML one folder per track with its path and last
position, plus the flight path.
"""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from itertools import groupby
from pathlib import Path
from typing import Any

from payload_app.report.store import read_rows


@dataclass(frozen=True)
class TrackPoint:
    """One recorded track snapshot (autopilot time ms, WGS84 deg, AMSL m, NED m/s, m^2)."""

    track_id: int
    t_boot_ms: float
    state: str
    class_id: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    vel_n_m_s: float
    vel_e_m_s: float
    h_acc_m: float
    confidence: float
    hits: int


def load_track_points(session_dir: Path) -> list[TrackPoint]:
    """Track snapshots of a session, sorted by track id then time."""
    points = []
    for r in read_rows(session_dir, "tracks"):
        var = max(float(r["cov_nn_m2"] or 0.0), float(r["cov_ee_m2"] or 0.0))
        points.append(TrackPoint(
            track_id=int(r["track_id"]), t_boot_ms=float(r["t_boot_ms"]), state=str(r["state"]),
            class_id=int(r["class_id"]), lat_deg=float(r["lat_deg"]), lon_deg=float(r["lon_deg"]),
            alt_amsl_m=float(r["alt_amsl_m"]), vel_n_m_s=float(r["vel_n_m_s"] or 0.0),
            vel_e_m_s=float(r["vel_e_m_s"] or 0.0), h_acc_m=var**0.5,
            confidence=float(r["last_score"] or 0.0), hits=int(r["hits"] or 0),
        ))
    points.sort(key=lambda p: (p.track_id, p.t_boot_ms))
    return points


def load_flight_path(session_dir: Path) -> list[tuple[float, float, float]]:
    """The UAV positions of the session's frame sets, in capture order: (lon deg, lat deg, alt AMSL m)."""
    rows = sorted(read_rows(session_dir, "frame_sets"), key=lambda r: r["t_mono_ns"])
    return [(float(r["lon_deg"]), float(r["lat_deg"]), float(r["alt_amsl_m"]))
            for r in rows if r["lat_deg"] is not None]


def _by_track(points: Sequence[TrackPoint]) -> list[tuple[int, list[TrackPoint]]]:
    return [(tid, list(group)) for tid, group in groupby(points, key=lambda p: p.track_id)]


def to_geojson(points: Sequence[TrackPoint],
               flight_path: Sequence[tuple[float, float, float]] = ()) -> dict[str, Any]:
    """A GeoJSON FeatureCollection (RFC 7946): Point per snapshot, LineString per track and flight path."""
    features: list[dict[str, Any]] = [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [p.lon_deg, p.lat_deg, p.alt_amsl_m]},
         "properties": {**asdict(p), "kind": "snapshot"}}
        for p in points
    ]
    for tid, group in _by_track(points):
        if len(group) >= 2:
            features.append({
                "type": "Feature",
                "geometry": {"type": "LineString",
                             "coordinates": [[p.lon_deg, p.lat_deg, p.alt_amsl_m] for p in group]},
                "properties": {"track_id": tid, "kind": "path", "n_points": len(group)},
            })
    if len(flight_path) >= 2:
        features.append({
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": [list(p) for p in flight_path]},
            "properties": {"kind": "flight_path", "n_points": len(flight_path)},
        })
    return {"type": "FeatureCollection", "features": features}


def write_geojson(points: Sequence[TrackPoint], path: Path,
                  flight_path: Sequence[tuple[float, float, float]] = ()) -> None:
    Path(path).write_text(json.dumps(to_geojson(points, flight_path), indent=1) + "\n", encoding="utf-8")


def write_csv(points: Sequence[TrackPoint], path: Path) -> None:
    names = [f.name for f in fields(TrackPoint)]
    with Path(path).open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=names)
        writer.writeheader()
        for p in points:
            writer.writerow(asdict(p))


def write_kml(points: Sequence[TrackPoint], path: Path, name: str = "payload tracks",
              flight_path: Sequence[tuple[float, float, float]] = ()) -> None:
    """KML 2.2: one Folder per track with a LineString path and a Point at its last position, and
    the flight path."""
    ns = "http://www.opengis.net/kml/2.2"
    ET.register_namespace("", ns)
    kml = ET.Element(f"{{{ns}}}kml")
    doc = ET.SubElement(kml, f"{{{ns}}}Document")
    ET.SubElement(doc, f"{{{ns}}}name").text = name
    for tid, group in _by_track(points):
        folder = ET.SubElement(doc, f"{{{ns}}}Folder")
        ET.SubElement(folder, f"{{{ns}}}name").text = f"track {tid}"
        last = group[-1]
        mark = ET.SubElement(folder, f"{{{ns}}}Placemark")
        ET.SubElement(mark, f"{{{ns}}}name").text = f"track {tid} (last)"
        ET.SubElement(mark, f"{{{ns}}}description").text = (
            f"t_boot_ms={last.t_boot_ms:.0f} h_acc_m={last.h_acc_m:.1f} state={last.state} hits={last.hits}"
        )
        point = ET.SubElement(mark, f"{{{ns}}}Point")
        ET.SubElement(point, f"{{{ns}}}altitudeMode").text = "absolute"
        ET.SubElement(point, f"{{{ns}}}coordinates").text = f"{last.lon_deg},{last.lat_deg},{last.alt_amsl_m}"
        if len(group) >= 2:
            path_mark = ET.SubElement(folder, f"{{{ns}}}Placemark")
            ET.SubElement(path_mark, f"{{{ns}}}name").text = f"track {tid} (path)"
            line = ET.SubElement(path_mark, f"{{{ns}}}LineString")
            ET.SubElement(line, f"{{{ns}}}altitudeMode").text = "absolute"
            ET.SubElement(line, f"{{{ns}}}coordinates").text = " ".join(
                f"{p.lon_deg},{p.lat_deg},{p.alt_amsl_m}" for p in group
            )
    if len(flight_path) >= 2:
        mark = ET.SubElement(doc, f"{{{ns}}}Placemark")
        ET.SubElement(mark, f"{{{ns}}}name").text = "flight path"
        line = ET.SubElement(mark, f"{{{ns}}}LineString")
        ET.SubElement(line, f"{{{ns}}}altitudeMode").text = "absolute"
        coords = " ".join(f"{lon},{lat},{alt}" for lon, lat, alt in flight_path)
        ET.SubElement(line, f"{{{ns}}}coordinates").text = coords
    ET.ElementTree(kml).write(path, encoding="utf-8", xml_declaration=True)


def export_session(
    session_dir: Path, *, geojson: Path | None = None, csv_path: Path | None = None, kml: Path | None = None
) -> int:
    """Write the requested files; returns the number of track snapshots exported."""
    points = load_track_points(session_dir)
    path = load_flight_path(session_dir)
    if geojson is not None:
        write_geojson(points, geojson, path)
    if csv_path is not None:
        write_csv(points, csv_path)
    if kml is not None:
        write_kml(points, kml, flight_path=path)
    return len(points)
