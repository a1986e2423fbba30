"""Write run directories (truth.geojson, reports.geojson, detections.geojson) for evaluation tests."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import pymap3d

LAT0, LON0 = 47.3977, 8.5456


def point(north_m: float, east_m: float, **props: float | int) -> dict:
    lat, lon, _ = pymap3d.ned2geodetic(north_m, east_m, 0.0, LAT0, LON0, 0.0)
    return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [float(lon), float(lat)]},
            "properties": props}


def write(path: Path, features: Iterable[dict]) -> None:
    path.write_text(json.dumps({"type": "FeatureCollection", "features": list(features)}))
