"""``payload-app``: the one command-line entry point.

Each stage contributes its own subcommands from a ``cli`` module exposing
``register(subparsers)``; this module only collects them, so :data:`COMMAND_MODULES` is the
table of contents of what an operator can do with the product. Other installed packages add
commands through the ``payload_app.commands`` entry-point group (the simulator adds ``sitl``
and ``dataset``); the product never imports them.

Building the parser must stay light (no torch, no evaluators, no plotting): ``cli`` modules
import what their commands need inside the handlers, so ``--help`` and ``check-config`` start
in about a second (``tests/test_cli_light.py``).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points

from payload_app import __version__

log = logging.getLogger(__name__)

COMMAND_MODULES: tuple[str, ...] = (
    "payload_app.service.cli",  # run, check-config, install-units
    "payload_app.mavlink.cli",  # mavlink inspect
    "payload_app.sensors.cli",  # calibrate, sensors-check
    "payload_app.detect.cli",  # detector params, export
    "payload_app.detect.experiment_cli",  # train, eval, ablate
    "payload_app.geo.cli",  # geo locate
    "payload_app.track.cli",  # eval-track
    "payload_app.report.cli",  # export, gcs
    "payload_app.bench",  # bench <target>
)

PLUGIN_GROUP = "payload_app.commands"
"""Entry-point group of ``register(subparsers)`` functions from other installed packages."""

Register = Callable[[argparse._SubParsersAction], None]


def plugin_commands() -> list[tuple[str, Register]]:
    """``(name, register)`` of every installed ``payload_app.commands`` entry point, by name.

    A plugin that fails to import is left out with a warning on stderr (the product's own
    commands still work).
    """
    found: list[tuple[str, Register]] = []
    for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        try:
            found.append((ep.name, ep.load()))
        except Exception as exc:  # a broken plugin must not take the product's CLI down
            print(f"payload-app: commands {ep.name!r} ({ep.value}) not available: {exc}", file=sys.stderr)
    return found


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
    for _name, register in plugin_commands():
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Logs go to stderr: stdout carries only what a command prints (JSON for the --json ones).
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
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
