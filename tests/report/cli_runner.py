"""Run ``payload-app export``/``gcs`` through this package's ``register`` alone (no torch import)."""

from __future__ import annotations

import argparse

from payload_app.report.cli import register


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="payload-app")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return int(args.handler(args))
