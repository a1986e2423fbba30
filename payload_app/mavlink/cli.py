"""``payload-app mavlink inspect``: connect, list the systems heard and print link health."""

from __future__ import annotations

import argparse
import asyncio
import json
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
    try:
        settings = LinkSettings(url=args.url, message_rates_hz={}, signing_key_file=args.signing_key)
        report = asyncio.run(_inspect(settings, args.seconds))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2))
    return 0 if report["health"]["autopilot_sysid"] is not None else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mavlink", help="MAVLink link tools")
    tools = p.add_subparsers(dest="mavlink_command", metavar="TOOL", required=True)
    q = tools.add_parser("inspect", help="listen for a while; print heartbeats heard and link health (JSON)")
    q.add_argument("--url", default=LinkSettings().url, help="connection URL (default %(default)s)")
    q.add_argument("--seconds", type=float, default=3.0, help="how long to listen (default %(default)s)")
    q.add_argument("--signing-key", default=None, help="signing key file (32 bytes raw or 64 hex digits)")
    q.set_defaults(handler=_handle)
