"""Service commands: ``run`` (the payload service) and ``check-config``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from payload_app.config import PayloadConfig

EXIT_CONFIG = 2
"""Exit status for an invalid configuration (systemd: do not restart in a loop on it)."""


def load_or_report(path: Path | None) -> PayloadConfig | None:
    """Load a profile; on problems print one line each to stderr and return None."""
    from payload_app.config import ConfigError, load_config

    try:
        return load_config(path)
    except ConfigError as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return None


def _check_config(args: argparse.Namespace) -> int:
    worst = 0
    for path in args.files:
        cfg = load_or_report(path)
        if cfg is None:
            worst = EXIT_CONFIG
        elif not args.quiet:
            print(f"{path}: ok (profile {cfg.service.profile!r})")
    return worst


def _run(args: argparse.Namespace) -> int:
    cfg = load_or_report(args.config)
    if cfg is None:
        print("payload-app: refusing to start with an invalid configuration", file=sys.stderr)
        return EXIT_CONFIG
    from payload_app.service.payload_service import run_service

    return run_service(cfg, config_path=args.config, duration_s=args.duration)


def register(sub: argparse._SubParsersAction) -> None:
    from payload_app.service import install

    install.register(sub)
    p = sub.add_parser("check-config", help="validate configuration files (exit 0 valid, 2 invalid)")
    p.add_argument("files", nargs="+", type=Path, metavar="FILE")
    p.add_argument("-q", "--quiet", action="store_true", help="print problems only")
    p.set_defaults(handler=_check_config)

    p = sub.add_parser("run", help="run the payload service")
    p.add_argument("--config", type=Path, default=None, help="profile TOML (default: built-in defaults)")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds (tests, demos)")
    p.set_defaults(handler=_run)
