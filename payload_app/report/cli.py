"""``payload-app export`` (flight record -> GeoJSON/CSV/KML) and ``payload-app gcs`` (ground tool)."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def _export(args: argparse.Namespace) -> int:
    from payload_app.report.export import export_session

    if not (args.geojson or args.csv or args.kml):
        print("export: nothing to do; give at least one of --geojson, --csv, --kml", file=sys.stderr)
        return 2
    try:
        n = export_session(args.session, geojson=args.geojson, csv_path=args.csv, kml=args.kml)
    except (FileNotFoundError, OSError, ValueError) as exc:
        print(f"export: {exc}", file=sys.stderr)
        return 1
    written = ", ".join(str(p) for p in (args.geojson, args.csv, args.kml) if p)
    print(f"exported {n} track points from {args.session} to {written}")
    return 0


async def _run_gcs(args: argparse.Namespace, plan: Any = None) -> int:
    from payload_app.report.gcs import GroundTool

    async with GroundTool(args.listen, max_age_s=args.max_age if args.max_age > 0 else None) as gcs:
        pilot = None
        if plan is not None:  # upload and start the plan as a pilot would; progress joins the table
            from payload_app.mavlink.dialect import load_dialect
            from payload_app.missions.upload import attach, fly_plan

            pilot = asyncio.create_task(fly_plan(attach(gcs, load_dialect("payload_app")), plan))
        try:
            await gcs.run(args.duration, refresh_s=args.refresh)
            if pilot is not None and pilot.done() and pilot.exception() is not None:
                print(f"gcs: mission not started: {pilot.exception()}", file=sys.stderr)
                return 1
        finally:
            if pilot is not None:
                pilot.cancel()
            if args.geojson:
                gcs.write_geojson(args.geojson)
                print(f"wrote {len(gcs.reports)} reports to {args.geojson}")
            if args.map:
                gcs.write_map(args.map, roads=args.roads)
                print(f"wrote map {args.map}")
    return 0


def _gcs(args: argparse.Namespace) -> int:
    if args.duration is not None and args.duration <= 0:
        print(f"gcs: --duration {args.duration}: must be > 0 seconds", file=sys.stderr)
        return 2
    if args.max_age < 0:
        print(f"gcs: --max-age {args.max_age}: must be >= 0 seconds (0: never age out)", file=sys.stderr)
        return 2
    if args.roads is not None and not args.roads.is_file():
        print(f"gcs: --roads {args.roads}: no such file", file=sys.stderr)
        return 2
    plan = None
    if args.upload_mission is not None:
        from payload_app.missions.plan_file import PlanError, read_plan

        try:
            plan = read_plan(args.upload_mission)
        except PlanError as exc:
            print(f"gcs: {exc}", file=sys.stderr)
            return 2
    try:
        return asyncio.run(_run_gcs(args, plan))
    except ValueError as exc:  # bad URL
        print(f"gcs: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"gcs: cannot listen on {args.listen}: {exc}", file=sys.stderr)
        return 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export a flight-record session as GeoJSON, CSV and/or KML")
    p.add_argument("session", type=Path, help="session directory (STATE_DIR/sessions/<start>_<pid>)")
    p.add_argument("--geojson", type=Path, default=None, help="GeoJSON output file")
    p.add_argument("--csv", type=Path, default=None, help="CSV output file")
    p.add_argument("--kml", type=Path, default=None, help="KML output file")
    p.set_defaults(handler=_export)

    g = sub.add_parser("gcs", help="ground tool: receive reports, live vehicle table, GeoJSON and PNG map")
    g.add_argument("--listen", required=True, help="MAVLink URL, e.g. udpin:0.0.0.0:14550 or udpout:127.0.0.1:14550")
    g.add_argument("--geojson", type=Path, default=None, help="write every received report (reports.geojson)")
    g.add_argument("--map", type=Path, default=None, help="write a PNG map of the tracks")
    g.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: until Ctrl-C)")
    g.add_argument("--refresh", type=float, default=1.0, help="table refresh period, seconds")
    g.add_argument("--max-age", type=float, default=10.0, metavar="S",
                   help="tracks unheard of for S seconds leave the table and the map's current tracks "
                   "(default 10; 0: never)")
    g.add_argument("--roads", type=Path, default=None, metavar="GEOJSON",
                   help="draw the map over these roads (LineStrings; sitl run writes roads.geojson)")
    g.add_argument("--upload-mission", type=Path, default=None, metavar="FILE.plan",
                   help="upload this QGroundControl plan to the autopilot, arm and start it; show its progress")
    g.set_defaults(handler=_gcs)
