"""``payload-app sitl ...``: run the SITL pieces on their own.

``sitl hub`` serves the UDP hub; ``sitl autopilot`` flies a scenario with the autopilot stub;
``sitl run`` flies the whole mission as separate processes (:mod:`sitl.launcher`; ``--in-process``:
in one process, :mod:`sitl.mission`).
Each sub-subcommand is one ``add_*_parser`` function listed in :data:`SUBCOMMANDS`; adding one
(e.g. ``sitl run``) is a new function and a new entry.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sitl.bench_deployed import add_bench_parser
from sitl.paths import DEFAULT_CONFIG, DEFAULT_SCENARIO
from sitl.up import add_up_parser

if TYPE_CHECKING:
    from sitl.autopilot.stub import StubStatus
    from sitl.mission import MissionOptions

# Building the parser imports no simulator module (they import pymavlink, scipy, the world):
# each handler imports what it runs.

DEFAULT_URL = "udpout:127.0.0.1:14550"


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0")
    return value


def _run_until(duration_s: float | None, status_every_s: float, report: Callable[[], None]) -> None:
    """Call ``report`` every ``status_every_s`` until ``duration_s`` (None: until Ctrl-C)."""
    end = None if duration_s is None else time.monotonic() + duration_s
    next_report = time.monotonic() + status_every_s
    while end is None or time.monotonic() < end:
        wake = next_report if end is None else min(next_report, end)
        time.sleep(max(0.0, wake - time.monotonic()))
        if time.monotonic() >= next_report:
            report()
            next_report += status_every_s


# -- sitl hub ------------------------------------------------------------------------------
def run_hub(args: argparse.Namespace) -> int:
    from sitl.hub import UdpHub

    try:
        hub = UdpHub(args.host, args.port, peer_timeout_s=args.peer_timeout).start()
    except (OSError, ValueError) as exc:
        print(f"sitl hub: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    print(f"sitl hub: listening on udp {args.host}:{hub.port}; connect with udpout:{args.host}:{hub.port}")

    def report() -> None:
        peers = hub.peers()
        parts = [f"{a[0]}:{a[1]} rx={c.rx_datagrams} tx={c.tx_datagrams}" for a, c in sorted(peers.items())]
        print(f"sitl hub: {len(peers)} peer(s)" + ("; " + ", ".join(parts) if parts else ""), flush=True)

    try:
        _run_until(args.duration, args.status_every, report)
    finally:
        hub.stop()
    return 0


def add_hub_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("hub", help="UDP hub: copies every datagram to every other peer")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=14550, help="UDP port (default 14550)")
    p.add_argument("--peer-timeout", type=_positive, default=10.0, help="forget peers silent this long (s)")
    p.add_argument("--duration", type=_positive, default=None, help="stop after this many seconds")
    p.add_argument("--status-every", type=_positive, default=5.0, help="status line period (s)")
    p.set_defaults(handler=run_hub)


# -- sitl autopilot ------------------------------------------------------------------------
def format_status(s: StubStatus) -> str:
    return (
        f"t={s.t_s:7.1f} s boot={s.t_boot_ms:10.0f} ms {s.phase:<8} lat={s.lat_deg:.7f} lon={s.lon_deg:.7f} "
        f"alt_rel={s.alt_rel_home_m:6.1f} m link={'up' if s.link_up else 'DOWN'} tx={s.tx_packets} "
        f"lost={s.tx_lost} rx={s.rx_messages} cmds={s.commands} reboots={s.reboots}"
    )


def run_autopilot(args: argparse.Namespace) -> int:
    from sitl.autopilot.stub import AutopilotStub
    from sitl.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"sitl autopilot: {exc}", file=sys.stderr)
        return 2
    try:
        stub = AutopilotStub(scenario, url=args.url, seed=args.seed, truth_path=args.truth,
                             hold_until_mission=args.wait_for_mission)
    except ValueError as exc:
        print(f"sitl autopilot: {exc}", file=sys.stderr)
        return 2
    duration = args.duration or scenario.duration_s or stub.trajectory.duration_s
    try:
        stub.start()
    except OSError as exc:
        print(f"sitl autopilot: cannot open {args.url}: {exc}", file=sys.stderr)
        return 1
    print(f"sitl autopilot: scenario {scenario.name!r} on {stub.url} for {duration:.0f} s", flush=True)
    try:
        _run_until(duration, args.status_every, lambda: print(format_status(stub.status()), flush=True))
    finally:
        stub.stop()
    return 0


def add_autopilot_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("autopilot", help="fly a scenario with the autopilot stub")
    p.add_argument("--scenario", type=Path, required=True, help="scenario TOML (config/scenarios/*.toml)")
    p.add_argument("--url", default=DEFAULT_URL, help=f"connection (default {DEFAULT_URL})")
    p.add_argument("--duration", type=_positive, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="wobble, noise and link-fault seed")
    p.add_argument("--truth", type=Path, default=None, help="also write the true state to this .jsonl")
    p.add_argument("--wait-for-mission", action="store_true",
                   help="hold where the scenario starts until a ground station uploads and starts a mission "
                        "(default: fly the scripted survey; an uploaded mission takes over when started)")
    p.add_argument("--status-every", type=_positive, default=5.0, help="status line period (s)")
    p.set_defaults(handler=run_autopilot)


def mission_options(args: argparse.Namespace) -> MissionOptions:
    """The ``sitl run`` arguments as :class:`~sitl.mission.MissionOptions` (``--inflight-refit`` is
    the payload profile's ``geo.inflight_refit_s`` for this run)."""
    from sitl.mission import MissionOptions

    overrides = {} if args.inflight_refit is None else {"PAYLOAD_GEO__INFLIGHT_REFIT_S": str(args.inflight_refit)}
    return MissionOptions(out_dir=args.out, duration_s=args.duration, scenario_path=args.scenario,
                          config_path=args.config, hub_port=args.port, seed=args.seed,
                          payload_terrain=args.payload_terrain, mission_path=args.mission,
                          use_mission_file=not args.scripted, config_overrides=overrides,
                          render_ahead=args.render_ahead, start_at_sim_s=args.start_at)


def _post_flight(args: argparse.Namespace, metrics: dict[str, Any]) -> None:
    """``--post-flight-calibration``: calibrate, reprocess and score the flight (:mod:`sitl.post_flight`);
    the result goes into ``metrics["post_flight"]`` and metrics.json."""
    if not args.post_flight_calibration or not metrics.get("session_db"):
        return
    from sitl.post_flight import post_flight_calibration

    print("sitl run: post-flight calibration (calibrate boresight on the record, reprocess, score; ~15 s)",
          file=sys.stderr)
    try:
        metrics["post_flight"] = post_flight_calibration(args.out, Path(metrics["session_db"]).parent)
    except Exception as exc:  # the flight's own outputs stand; say why this part is missing
        metrics["post_flight"] = {"error": f"{type(exc).__name__}: {exc}"}
    (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")


def run_mission(args: argparse.Namespace) -> int:
    import asyncio

    from payload_app.config import ConfigError
    from sitl.mission import fly, print_summary

    opts = mission_options(args)
    if not args.in_process:
        from sitl.launcher import launch

        try:
            metrics = asyncio.run(launch(opts, camera_port=args.camera_port))
        except (ConfigError, ValueError) as exc:
            print(f"sitl run: {exc}", file=sys.stderr)
            return 2
        except (OSError, RuntimeError) as exc:
            print(f"sitl run: cannot fly: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 1
        _post_flight(args, metrics)
        print_summary(metrics, args.out)
        for error in metrics["errors"]:
            print(f"sitl run: {error}", file=sys.stderr)
        return 1 if metrics["errors"] else 0
    try:
        result = asyncio.run(fly(opts))
    except (ConfigError, ValueError) as exc:
        print(f"sitl run: {exc}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as exc:  # e.g. no detector checkpoint, port in use
        print(f"sitl run: cannot fly: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    _post_flight(args, result.metrics)
    print_summary(result.metrics, args.out)
    for error in result.errors:
        print(f"sitl run: {error}", file=sys.stderr)
    return 1 if result.errors else 0


def add_run_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("run", help="the whole SITL mission as separate processes: sitl up (hub, stub, world, "
                                   "cameras), payload-app run, and the ground tool (--in-process: one process)")
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO,
                   help="scenario TOML (default: config/scenarios/field.toml, the field-grade demo)")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="payload profile (default config/sitl.toml)")
    p.add_argument("--duration", type=_positive, default=75.0, help="seconds of flight (default 75)")
    p.add_argument("--mission", type=Path, default=None,
                   help="QGroundControl .plan the ground tool uploads and starts "
                        "(default: the scenario's mission_file; none: its scripted survey)")
    p.add_argument("--scripted", action="store_true",
                   help="fly the scenario's scripted survey even if it names a mission_file "
                        "(the ground tool switches detection on at once)")
    p.add_argument("--out", type=Path, required=True, help="output directory (truth, reports, record, metrics)")
    p.add_argument("--port", type=int, default=14550, help="hub UDP port on 127.0.0.1 (default 14550)")
    p.add_argument("--seed", type=int, default=0, help="world, noise and fault seed")
    p.add_argument("--camera-port", type=int, default=5600,
                   help="TCP port of the simulated RGB camera; thermal +1, event +2 (default 5600)")
    p.add_argument("--in-process", action="store_true",
                   help="fly hub, stub, world cameras, payload service and ground tool in this one process "
                        "(default: separate processes, sitl up and payload-app run --config)")
    p.add_argument("--processes", action="store_true", help=argparse.SUPPRESS)  # the default now; kept for scripts
    p.add_argument("--no-payload-terrain", dest="payload_terrain", action="store_false",
                   help="do not point the payload at the world's DEM (DIR/terrain.tif): it assumes flat ground")
    p.add_argument("--inflight-refit", type=float, default=None, metavar="S",
                   help="refit the boresight on the live flight record every S seconds while detection is on "
                        "(the payload's geo.inflight_refit_s; default: the profile's, off in config/sitl.toml)")
    p.add_argument("--post-flight-calibration", action="store_true",
                   help="after the flight: calibrate the boresight on its record, reprocess it with that "
                        "(payload-app reprocess) and score the result too (DIR/post_flight/)")
    p.add_argument("--start-at", type=_positive, default=None, metavar="SIM_S",
                   help="the pilot starts the flight (plan, or detection on) when the autopilot's sim clock reads "
                        "SIM_S, so runs of one seed meet the same traffic however long the payload took to start "
                        "(in-process against deployed, one machine against another); default: once the payload "
                        "serves. metrics.json's 'start' says when it started")
    p.add_argument("--render-ahead", action=argparse.BooleanOptionalAction, default=True,
                   help="the sim renders each periodic trigger's exposure before it comes, so a camera's delivery "
                        "latency is its readout, not the render (default on; sitl up --no-render-ahead)")
    p.set_defaults(handler=run_mission)


SUBCOMMANDS: tuple[Callable[[argparse._SubParsersAction], None], ...] = (  # type: ignore[type-arg]
    add_hub_parser,
    add_autopilot_parser,
    add_run_parser,
    add_up_parser,
    add_bench_parser,
)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``sitl`` with its sub-subcommands to the ``payload-app`` parser."""
    parser = subparsers.add_parser("sitl", help="software in the loop: UDP hub, autopilot stub, the whole mission")
    sitl_sub = parser.add_subparsers(dest="sitl_command", metavar="SITL_COMMAND")
    for add in SUBCOMMANDS:
        add(sitl_sub)

    def show_help(_: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    parser.set_defaults(handler=show_help)
