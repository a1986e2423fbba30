"""Sensor commands: ``payload-app calibrate`` and ``payload-app sensors-check``.

``calibrate`` fits a camera's homography into the common plane from point pairs::

    payload-app calibrate --pairs thermal_pairs.csv --camera thermal \\
        --base config/calibration/paper_payload.example.toml --out config/calibration/mine.toml

The camera's intrinsics and distortion (if the base file has them) are kept and used to
undistort the source points first; the homography and the fit's reprojection error are
reported and written. Exit status 0 on success, 2 on bad input (the message says what).

``calibrate boresight --record SESSION_DIR --out FILE [--config PROFILE]`` estimates the camera
mount misalignment and the exposure latency from a flight record
(:mod:`payload_app.geo.boresight`); ``geo.boresight_file = FILE`` applies it.

``sensors-check`` is the bring-up tool: it opens the cameras a profile names, takes a few
frame sets and prints each camera's health (connected, frames, drops, errors, skew) as JSON;
``--save DIR`` also records them in the dataset layout. Exit status 0 when every frame set
was complete, 1 when some were degraded, 2 on a configuration error.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from payload_app.sensors.calibration import CameraCalibration, RigCalibration

# Building the parser imports neither OpenCV nor numpy: each handler imports what it runs.

_MODALITIES = ("rgb", "thermal", "event")


def _size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", text.strip())
    if not m:
        raise argparse.ArgumentTypeError(f"size {text!r} is not WIDTHxHEIGHT, e.g. 640x512")
    return int(m.group(1)), int(m.group(2))


def _base_rig(args: argparse.Namespace) -> RigCalibration:
    from payload_app.sensors.calibration import RigCalibration, load_calibration

    if args.base is not None:
        return load_calibration(args.base)
    if args.out.exists():
        return load_calibration(args.out)
    return RigCalibration()


def _camera_entry(rig: RigCalibration, args: argparse.Namespace) -> CameraCalibration:
    from payload_app.sensors.calibration import CameraCalibration

    existing = rig.cameras.get(args.camera)
    if existing is not None:
        return existing
    modality = args.modality or (args.camera if args.camera in _MODALITIES else None)
    if modality is None:
        raise ValueError(f"camera {args.camera!r} is new: give --modality ({', '.join(_MODALITIES)})")
    if args.size is None:
        raise ValueError(f"camera {args.camera!r} is new: give its native --size WIDTHxHEIGHT")
    return CameraCalibration(modality=modality, width_px=args.size[0], height_px=args.size[1])


def calibrate(args: argparse.Namespace) -> int:
    if args.target == "boresight":
        from payload_app.geo.boresight_cli import calibrate_boresight_command

        return calibrate_boresight_command(args)
    missing = [flag for flag, value in (("--pairs", args.pairs), ("--camera", args.camera)) if value is None]
    if missing:
        print(f"calibrate: {' and '.join(missing)} required for a camera homography "
              "(or: calibrate boresight --record SESSION_DIR --out FILE)", file=sys.stderr)
        return 2
    if args.record is not None:
        print("calibrate: --record belongs to 'calibrate boresight'", file=sys.stderr)
        return 2
    from payload_app.sensors.calibration import CalibrationError, CameraCalibration, RigCalibration, save_calibration
    from payload_app.sensors.homography_fit import fit_homography, load_pairs

    try:
        rig = _base_rig(args)
        camera = _camera_entry(rig, args)
        src, dst = load_pairs(args.pairs)
        fit = fit_homography(src, dst, ransac_px=args.ransac_px, camera=camera)
    except (CalibrationError, ValueError) as exc:
        print(f"calibrate: {exc}", file=sys.stderr)
        return 2
    h = tuple(tuple(float(v) for v in row) for row in fit.homography)
    updates: dict[str, object] = {"homography": h}
    if args.latency_ms is not None:
        updates["latency_ms"] = args.latency_ms
    new_camera = CameraCalibration.model_validate({**camera.model_dump(), **updates})
    new_rig = RigCalibration(plane=rig.plane, cameras={**rig.cameras, args.camera: new_camera})
    comment = (
        f"camera {args.camera}: homography from {args.pairs.name} ({fit.n_inliers}/{fit.n_pairs} inliers, "
        f"RMS {fit.rms_px:.3f} px, max {fit.max_px:.3f} px)"
    )
    try:
        save_calibration(new_rig, args.out, comment=comment)
    except OSError as exc:
        print(f"calibrate: cannot write {args.out}: {exc}", file=sys.stderr)
        return 2
    print(comment)
    print(f"wrote {args.out}")
    return 0


async def _check(args: argparse.Namespace) -> dict[str, Any]:
    from payload_app.config import load_config
    from payload_app.sensors.build import build_frame_source

    settings = load_config(args.config).sensors
    if args.save is not None:
        settings = settings.model_copy(update={"record": settings.record.model_copy(update={"enabled": True})})
    source = build_frame_source(settings, session_dir=args.save)
    modalities: list[list[str]] = []
    async with source:
        for _ in range(args.frames):
            fs = await asyncio.wait_for(source.__anext__(), timeout=10.0)
            modalities.append(fs.modalities.names())
        health = dataclasses.asdict(source.health())
    for cam in health["cameras"]:
        cam["modality"] = cam["modality"].names()
    return {"frame_sets": modalities, "health": health}


def sensors_check(args: argparse.Namespace) -> int:
    from payload_app.config import ConfigError
    from payload_app.json_output import json_stdout, print_json
    from payload_app.sensors.calibration import CalibrationError

    with json_stdout() as stdout:
        try:
            report = asyncio.run(_check(args))
        except (ConfigError, CalibrationError, ValueError) as exc:
            print(f"sensors-check: {exc}", file=sys.stderr)
            return 2
        print_json(report, stdout, indent=2, default=str)
    return 0 if report["health"]["degraded_sets"] == 0 else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="fit a camera's homography into the common plane from point pairs; "
        "'calibrate boresight': mount misalignment and exposure latency from a flight record",
        description="calibrate --pairs CSV --camera NAME --out FILE: a camera's homography. "
        "calibrate boresight --record SESSION_DIR --out FILE [--config PROFILE]: the camera's "
        "[roll, pitch, yaw] misalignment and exposure latency from the repeated geolocations of the "
        "vehicles of a flight record (JSON on stdout and in FILE; apply with geo.boresight_file).",
    )
    p.add_argument("target", nargs="?", choices=("boresight",), default=None,
                   help="'boresight' for the mount/latency calibration; omit for a homography")
    p.add_argument("--pairs", type=Path, default=None, help="CSV u_src,v_src,u_dst,v_dst (or JSON list)")
    p.add_argument("--camera", default=None, help="camera name in the calibration file (e.g. thermal)")
    p.add_argument("--out", type=Path, required=True, help="file to write (.toml or .json; boresight: .json)")
    p.add_argument("--record", type=Path, default=None, metavar="SESSION_DIR",
                   help="boresight: a flight record's session directory (DIR/state/sessions/<session>)")
    p.add_argument("--config", type=Path, default=None,
                   help="boresight: the payload profile whose [geo] camera to use (default: the [geo] the record "
                        "was flown with, from its manifest; else defaults + env)")
    p.add_argument("--base", type=Path, default=None, help="start from this calibration (default: --out if present)")
    p.add_argument("--modality", choices=_MODALITIES, default=None, help="for a new camera not named after one")
    p.add_argument("--size", type=_size, default=None, help="native WIDTHxHEIGHT of a new camera")
    p.add_argument("--ransac-px", type=float, default=3.0, help="RANSAC inlier threshold, plane pixels")
    p.add_argument("--latency-ms", type=float, default=None, help="also set the camera's latency (ms)")
    p.set_defaults(handler=calibrate)

    c = sub.add_parser("sensors-check", help="open the configured cameras, take frame sets, print health")
    c.add_argument("--config", type=Path, default=None, help="payload profile (default: defaults + env)")
    c.add_argument("--frames", type=int, default=10, help="frame sets to take")
    c.add_argument("--save", type=Path, default=None, help="also record them into this directory")
    c.set_defaults(handler=sensors_check)
