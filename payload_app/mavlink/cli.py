"""``payload-app mavlink inspect``: connect, list the systems heard and print link health;
``payload-app mavlink regen-dialect``: regenerate the shipped private dialect module from its XML."""

from __future__ import annotations

import argparse
import asyncio
import sys
from dataclasses import asdict
from typing import Any

from payload_app.mavlink.settings import LinkSettings


async def _inspect(settings: LinkSettings, seconds: float) -> dict[str, Any]:
    from payload_app.mavlink.link import MavlinkLink

    heard: dict[str, dict[str, Any]] = {}

    def on_heartbeat(msg: Any) -> None:
        key = f"{msg.get_srcSystem()}/{msg.get_srcComponent()}"
        entry = heard.setdefault(key, {"type": msg.type, "autopilot": msg.autopilot, "heartbeats": 0})
        entry["heartbeats"] += 1

    async with MavlinkLink(settings) as link:
        link.subscribe("HEARTBEAT", on_heartbeat, promiscuous=True)
        await asyncio.sleep(seconds)
        health = asdict(link.health())
    return {"heard": heard, "health": health}


def _handle(args: argparse.Namespace) -> int:
    from payload_app.json_output import json_stdout, print_json

    with json_stdout() as stdout:
        try:
            settings = LinkSettings(url=args.url, message_rates_hz={}, signing_key_file=args.signing_key)
            report = asyncio.run(_inspect(settings, args.seconds))
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print_json(report, stdout, indent=2)
    return 0 if report["health"]["autopilot_sysid"] is not None else 1


def _regen(args: argparse.Namespace) -> int:
    from payload_app.mavlink.dialect_gen import (
        PRIVATE_DIALECT_DIR,
        DialectError,
        recorded_digest,
        write_module,
        xml_digest,
    )

    names = [args.name] if args.name else sorted(p.stem for p in PRIVATE_DIALECT_DIR.glob("*.xml"))
    stale = [
        n for n in names
        if recorded_digest(PRIVATE_DIALECT_DIR / f"{n}.py") != xml_digest(PRIVATE_DIALECT_DIR / f"{n}.xml")
    ]
    if args.check:
        for n in stale:
            print(f"{n}: {n}.py does not match {n}.xml; run: payload-app mavlink regen-dialect", file=sys.stderr)
        return 1 if stale else 0
    for n in names:
        try:
            path = write_module(n)
        except (DialectError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {path}", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mavlink", help="MAVLink link tools")
    tools = p.add_subparsers(dest="mavlink_command", metavar="TOOL", required=True)
    q = tools.add_parser("inspect", help="listen for a while; print heartbeats heard and link health (JSON)")
    q.add_argument("--url", default=LinkSettings().url, help="connection URL (default %(default)s)")
    q.add_argument("--seconds", type=float, default=3.0, help="how long to listen (default %(default)s)")
    q.add_argument("--signing-key", default=None, help="signing key file (32 bytes raw or 64 hex digits)")
    q.set_defaults(handler=_handle)
    g = tools.add_parser("regen-dialect", help="regenerate the shipped private dialect module(s) from their XML")
    g.add_argument("name", nargs="?", default=None, help="dialect name (default: every private dialect)")
    g.add_argument("--check", action="store_true", help="only check; exit 1 when a module does not match its XML")
    g.set_defaults(handler=_regen)
