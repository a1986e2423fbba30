"""``payload-app geo locate``: locate one pixel on the ground from a hand-given vehicle state."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from payload_app.types import VehicleState

EXIT_REJECTED = 3
EXIT_CONFIG = 2


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    parts = [p for p in text.replace(" ", "").split(",") if p]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} {text!r}: expected {n} comma-separated numbers") from None
    if len(values) != n:
        raise argparse.ArgumentTypeError(f"{what} {text!r}: expected {n} comma-separated numbers, got {len(values)}")
    return values


def _pixel(text: str) -> tuple[float, ...]:
    return _floats(text, 2, "pixel")


def _vel(text: str) -> tuple[float, ...]:
    return _floats(text, 3, "velocity")


def _quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    from payload_app.geo.frames import quat_from_euler_deg

    q = quat_from_euler_deg(roll, pitch, yaw)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _state(args: argparse.Namespace) -> VehicleState:
    from payload_app.types import VehicleState

    ground = args.ground_amsl if args.ground_amsl is not None else args.alt_amsl - args.alt_rel_home
    gimbal = None
    if any(v is not None for v in (args.gimbal_roll, args.gimbal_pitch, args.gimbal_yaw)):
        g_yaw = args.gimbal_yaw or 0.0
        # MAVLink gimbal frames: roll/pitch relative to the horizon; yaw relative to the vehicle's
        # heading (default, "vehicle frame") or to north (earth frame).
        yaw = g_yaw if args.gimbal_earth_frame else args.yaw + g_yaw
        gimbal = _quat(args.gimbal_roll or 0.0, args.gimbal_pitch or 0.0, yaw)
    return VehicleState(
        t_boot_ms=0.0,
        lat_deg=args.lat,
        lon_deg=args.lon,
        alt_amsl_m=args.alt_amsl,
        alt_rel_home_m=args.alt_amsl - ground,
        vel_ned_m_s=tuple(args.vel),  # type: ignore[arg-type]
        q_ned_frd=_quat(args.roll, args.pitch, args.yaw),
        home_alt_amsl_m=ground,
        gimbal_q_ned_cam=gimbal,
        range_to_ground_m=args.range,
    )


def _locate(args: argparse.Namespace) -> int:
    from payload_app.config import ConfigError, load_config
    from payload_app.geo.frames import GeoOrigin
    from payload_app.geo.geolocate import Geolocator, GeoRejected

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return EXIT_CONFIG
    state = _state(args)
    origin = GeoOrigin(args.lat, args.lon, state.home_alt_amsl_m or 0.0, cfg.geo.geoid_height_m)
    try:
        geo = Geolocator(cfg.geo, origin=origin)
        target = geo.locate_pixel((args.pixel[0], args.pixel[1]), state)
    except GeoRejected as exc:
        print(json.dumps({"rejected": exc.reason.value, "detail": exc.detail}))
        return EXIT_REJECTED
    except ValueError as exc:  # e.g. an unreadable terrain grid
        print(f"payload-app geo locate: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    print(json.dumps({
        "lat_deg": round(target.lat_deg, 8),
        "lon_deg": round(target.lon_deg, 8),
        "alt_amsl_m": round(target.alt_amsl_m, 3),
        "h_acc_m": round(target.h_acc_m, 3),
        "v_acc_m": round(target.v_acc_m, 3),
        "ground_range_m": round(target.ground_range_m, 3),
        "north_m": round(target.pos_ned_m[0], 3),
        "east_m": round(target.pos_ned_m[1], 3),
        "cov_ne_m2": [[round(c, 4) for c in row] for row in target.cov_ne_m2],
    }))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    geo = sub.add_parser("geo", help="camera model and geolocation tools")
    geo_sub = geo.add_subparsers(dest="geo_command", metavar="GEO_COMMAND", required=True)
    p = geo_sub.add_parser(
        "locate",
        help="locate a pixel on the ground; prints JSON (exit 3 with a reason when rejected)",
        description="Camera intrinsics, mount and error model come from the [geo] section of --config.",
    )
    p.add_argument("--config", type=Path, default=None, help="profile TOML (default: built-in defaults)")
    p.add_argument("--pixel", type=_pixel, required=True, metavar="U,V", help="pixel in the common plane")
    p.add_argument("--lat", type=float, required=True, help="vehicle latitude, deg")
    p.add_argument("--lon", type=float, required=True, help="vehicle longitude, deg")
    p.add_argument("--alt-amsl", type=float, required=True, help="vehicle altitude above mean sea level, m")
    p.add_argument("--ground-amsl", type=float, default=None, help="flat ground height AMSL, m (home altitude)")
    p.add_argument("--alt-rel-home", type=float, default=100.0,
                   help="height above home, m, used when --ground-amsl is not given (default 100)")
    p.add_argument("--roll", type=float, default=0.0, help="vehicle roll, deg")
    p.add_argument("--pitch", type=float, default=0.0, help="vehicle pitch, deg")
    p.add_argument("--yaw", type=float, default=0.0, help="vehicle yaw (heading), deg")
    p.add_argument("--gimbal-roll", type=float, default=None, help="gimbal roll vs horizon, deg")
    p.add_argument("--gimbal-pitch", type=float, default=None, help="gimbal pitch vs horizon, deg (-90 = down)")
    p.add_argument("--gimbal-yaw", type=float, default=None, help="gimbal yaw vs vehicle heading, deg")
    p.add_argument("--gimbal-earth-frame", action="store_true", help="--gimbal-yaw is relative to north")
    p.add_argument("--vel", type=_vel, default=(0.0, 0.0, 0.0), metavar="N,E,D",
                   help="vehicle velocity NED, m/s (timing uncertainty)")
    p.add_argument("--range", type=float, default=None, help="downward range-sensor distance, m")
    p.set_defaults(handler=_locate)
