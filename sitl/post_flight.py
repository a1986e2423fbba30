"""After landing: calibrate the boresight on the flight's own record, reprocess the flight with it, score it.

``payload-app sitl run --post-flight-calibration`` does, on the flight it just flew, what an
operator does after a survey flight (README, "Post-flight calibration"):

1. ``payload-app calibrate boresight --record SESSION --out DIR/post_flight/boresight.json``
   (:func:`payload_app.geo.boresight.calibrate_boresight`, no truth used);
2. ``payload-app reprocess --record SESSION --boresight that file --out DIR/post_flight``
   (:mod:`payload_app.service.reprocess`);
3. ``eval-track`` of ``DIR/post_flight`` against the run's own truth (truth.geojson and
   detection_intervals.json copied in), the same scoring as the live reports.

A calibration that is refused (too few vehicles, or no held-out gain) reprocesses nothing and says so.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from payload_app.track.evaluate import evaluate_run_dir
from payload_app.track.run_files import INTERVALS_FILE, TRUTH_FILE

POST_FLIGHT_DIR = "post_flight"


def post_flight_calibration(out_dir: Path, session_dir: Path) -> dict[str, Any]:
    """Calibrate, reprocess and score (see the module doc); the ``post_flight`` entry of metrics.json."""
    from payload_app.geo.boresight import BoresightRefused, calibrate_boresight
    from payload_app.geo.boresight_data import BoresightError, record_geo_settings
    from payload_app.service.reprocess import reprocess_record

    post = out_dir / POST_FLIGHT_DIR
    post.mkdir(parents=True, exist_ok=True)
    geo = record_geo_settings(session_dir)
    if geo is None:
        return {"error": f"{session_dir}/manifest.json: no [geo] settings recorded"}
    try:
        estimate = calibrate_boresight(session_dir, geo)
    except BoresightError as exc:  # too little to calibrate on, or refused by cross-validation
        if isinstance(exc, BoresightRefused):
            (post / "boresight_refused.json").write_text(json.dumps(exc.report, indent=2) + "\n")
        return {"refused": str(exc)}
    boresight = post / "boresight.json"
    doc = estimate.to_json()
    boresight.write_text(json.dumps(doc, indent=2) + "\n")
    reprocessed = reprocess_record(session_dir, post, boresight_file=boresight)
    for name in (TRUTH_FILE, INTERVALS_FILE):
        if (out_dir / name).exists():
            shutil.copy(out_dir / name, post / name)
    return {
        "boresight": {name: {"value": p["value"], "sigma": p["sigma"], "status": p["status"]}
                      for name, p in doc["parameters"].items()},
        "cross_validation_gain": doc["cross_validation"]["gain"],
        "track_reports": reprocessed["track_reports"],
        "tracking": evaluate_run_dir(post),
        "dir": str(post),
    }


def summary_lines(post: dict[str, Any] | None) -> str:
    """The post-flight part of the printed summary ('' when it was not asked for)."""
    if not post:
        return ""
    if "refused" in post or "error" in post:
        return f"  post-flight calibration  none: {post.get('refused') or post.get('error')}\n"
    b = post["boresight"]
    est = ", ".join(f"{name.removeprefix('boresight_').removesuffix('_deg')} {p['value']:+.2f}±{p['sigma']:.2f} deg"
                    if name.endswith("_deg") else f"latency {p['value']:+.0f}±{p['sigma']:.0f} ms"
                    for name, p in b.items())
    m = post["tracking"].get("reports", {})

    def num(v: Any, fmt: str = ".2f") -> str:
        return "n/a" if v is None else format(v, fmt)

    return (f"  post-flight calibration  {est}\n"
            f"  reprocessed reports      CEP50 {num(m.get('cep50_m'))} m, R95 {num(m.get('r95_m'))} m, precision@5m "
            f"{num(m.get('precision_5m'), '.3f')}, recall {num(m.get('recall_5m'), '.3f')}, purity "
            f"{num(m.get('purity'), '.3f')} ({post['dir']}/reports.geojson)\n")
