"""mavlink-router's delivery rule, for the hub's ``targeted`` mode.

mavlink-router (and MAVLink routing in general) delivers a message that names a target system
(``target_system`` != 0) only to the endpoints on which that system was seen, and when it also
names a component (``target_component`` != 0) only to those on which that system/component pair
was seen; a target nobody has seen gets nothing. Messages without target fields, broadcasts
(target system 0) and ids the dialect does not know go to every other endpoint. An endpoint
learns the ids of every message it sends.

:class:`TargetedRouting` keeps what each peer has sent and answers, per datagram, which peers
get it. Nothing of the payload may depend on the hub's copy-to-everyone default; the tests fly
through this mode to prove it.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable
from typing import Any

from payload_app.mavlink.dialect import load_dialect


class TargetedRouting:
    """Per-peer MAVLink parsing and the target rule (see the module doc)."""

    def __init__(self) -> None:
        self._dialect = load_dialect("payload_app")
        self._parsers: dict[Hashable, Any] = {}
        self._seen: dict[Hashable, set[tuple[int, int]]] = {}
        self.unroutable = 0
        """Messages whose target no peer has shown (delivered to nobody)."""

    def forget(self, peer: Hashable) -> None:
        self._parsers.pop(peer, None)
        self._seen.pop(peer, None)

    def _messages(self, peer: Hashable, data: bytes) -> list[Any]:
        mav = self._parsers.get(peer)
        if mav is None:
            mav = self._parsers[peer] = self._dialect.MAVLink(None)
            mav.robust_parsing = True
        try:
            return list(mav.parse_buffer(data) or [])
        except Exception:  # not MAVLink: route like an unknown id
            return []

    def destinations(self, source: Hashable, data: bytes, peers: Iterable[Hashable]) -> list[Hashable]:
        """The peers (other than ``source``) that get the datagram ``data`` from ``source``."""
        others = [p for p in peers if p != source]
        msgs = self._messages(source, data)
        seen = self._seen.setdefault(source, set())
        if not msgs:
            return others
        out: set[Hashable] = set()
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                out.update(others)
                continue
            seen.add((msg.get_srcSystem(), msg.get_srcComponent()))
            target_sys = int(getattr(msg, "target_system", 0) or 0)
            target_comp = int(getattr(msg, "target_component", 0) or 0)
            if target_sys == 0:
                out.update(others)
                continue
            hits = [p for p in others if any(s == target_sys and (target_comp == 0 or c == target_comp)
                                             for s, c in self._seen.get(p, ()))]
            if not hits:
                self.unroutable += 1
            out.update(hits)
        return [p for p in others if p in out]
