"""``payload-app``: the one command-line entry point.

Each stage contributes its own subcommands from a ``cli`` module exposing
``register(subparsers)``; this module only collects them, so the command list below is the
table of contents of what an operator can do.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys
from collections.abc import Callable, Sequence

from payload_app import __version__

COMMAND_MODULES: tuple[str, ...] = (
    "payload_app.service.cli",  # run, check-config, install-units
    "payload_app.mavlink.cli",  # mavlink inspect
    "payload_app.sensors.cli",  # calibrate, sensors-check
    "payload_app.detect.cli",  # detector params, export
    "payload_app.detect.experiment_cli",  # train, eval, ablate
    "payload_app.geo.cli",  # geo locate
    "payload_app.track.cli",  # eval-track
    "payload_app.report.cli",  # export, gcs
    "sitl.cli",  # sitl hub, sitl autopilot, sitl run
    "sitl.world.cli",  # dataset synth, dataset preview
    "payload_app.bench",  # bench <target>
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="payload-app",
        description="UAV payload: tri-modal fused vehicle detection with geotagged MAVLink reports.",
    )
    parser.add_argument("--version", action="version", version=f"payload-app {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        if importlib.util.find_spec(name) is None:
            continue  # stage not present in this build
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    handler: Callable[[argparse.Namespace], int] | None = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        return int(handler(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
