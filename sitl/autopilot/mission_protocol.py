"""The MAVLink mission protocol of the stub (https://mavlink.io/en/services/mission.html).

Upload: MISSION_COUNT -> the stub requests each item with MISSION_REQUEST_INT (MISSION_REQUEST
once the partner has answered with a legacy MISSION_ITEM), re-requests after ``retry_s`` and gives
up with MISSION_ACK OPERATION_CANCELLED after ``timeout_s`` without an answer; the whole
mission is checked item by item and replaces the stored one only when the last item arrived
(MISSION_ACK ACCEPTED). Any error (unknown command UNSUPPORTED, unknown frame UNSUPPORTED_FRAME,
too many items NO_SPACE, an item ahead of the expected one INVALID_SEQUENCE, another ground station
uploading DENIED) is answered with its MAV_MISSION_RESULT and leaves the stored mission intact.
An item ahead of the expected one does not end the transfer (as in ArduPilot): the stub asks for
the expected item again.

Download: MISSION_REQUEST_LIST -> MISSION_COUNT; each MISSION_REQUEST_INT / MISSION_REQUEST is
answered with MISSION_ITEM_INT / MISSION_ITEM (INVALID_SEQUENCE outside the mission).
MISSION_CLEAR_ALL empties the mission; MISSION_SET_CURRENT is passed to ``on_set_current``.
Only the plain mission (MISSION_TYPE 0) is stored: fence and rally uploads get UNSUPPORTED
unless empty. ``now_s`` is any monotonic clock in seconds.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from payload_app.missions.items import MISSION_TYPE_MISSION, MissionItem, MissionResult, check_item
from sitl.autopilot.mavlink_common import mavlink

log = logging.getLogger(__name__)

MISSION_MESSAGES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                              "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
                              "MISSION_SET_CURRENT"})


@dataclass
class _Upload:
    partner: tuple[int, int]
    count: int
    started_s: float
    last_rx_s: float
    last_request_s: float
    legacy: bool = False
    items: list[MissionItem] = field(default_factory=list)

    @property
    def next_seq(self) -> int:
        return len(self.items)


@dataclass(frozen=True)
class UploadRecord:
    """A finished upload: partner, item count, result and seconds from MISSION_COUNT to the end."""

    partner: tuple[int, int]
    count: int
    result: MissionResult
    duration_s: float


class MissionProtocol:
    """Stores the mission and speaks the protocol through ``mav`` (the stub's encoder)."""

    def __init__(
        self, mav: mavlink.MAVLink, system_id: int, component_id: int, *, now_s: Callable[[], float],
        on_changed: Callable[[tuple[MissionItem, ...]], None], on_set_current: Callable[[int], object],
        retry_s: float = 1.0, timeout_s: float = 5.0, max_items: int = 700,
    ) -> None:
        self._mav = mav
        self._sysid, self._compid = system_id, component_id
        self._now = now_s
        self._on_changed = on_changed
        self._on_set_current = on_set_current
        self.retry_s, self.timeout_s, self.max_items = retry_s, timeout_s, max_items
        self.items: tuple[MissionItem, ...] = ()
        self._upload: _Upload | None = None
        self._last_done: tuple[tuple[int, int], int] | None = None
        self.uploads: list[UploadRecord] = []

    # ---- receive ----------------------------------------------------------------------------
    def handle(self, msg: Any) -> bool:
        """Handle ``msg`` if it is a mission message for us; True when it was one."""
        kind = msg.get_type()
        if kind not in MISSION_MESSAGES:
            return False
        if msg.target_system not in (0, self._sysid) or msg.target_component not in (0, self._compid):
            return True
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = int(getattr(msg, "mission_type", MISSION_TYPE_MISSION))
        if kind == "MISSION_COUNT":
            self._count(partner, int(msg.count), mission_type)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._item(partner, msg)
        elif kind == "MISSION_REQUEST_LIST":
            count = len(self.items) if mission_type == MISSION_TYPE_MISSION else 0
            self._mav.mission_count_send(*partner, count, mission_type)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._send_item(partner, int(msg.seq), mission_type, legacy=kind == "MISSION_REQUEST")
        elif kind == "MISSION_CLEAR_ALL":
            if mission_type == MISSION_TYPE_MISSION:
                self._replace(())
            self._ack(partner, MissionResult.ACCEPTED, mission_type)
        elif kind == "MISSION_SET_CURRENT":
            self._on_set_current(int(msg.seq))
        # MISSION_ACK: the end of a download (nothing to keep) or a partner giving up an upload
        elif kind == "MISSION_ACK" and self._upload is not None and self._upload.partner == partner:
            log.info("stub: upload cancelled by %s (MISSION_ACK %d)", partner, msg.type)
            self._finish(MissionResult(msg.type) if msg.type in iter(MissionResult) else MissionResult.ERROR)
        return True

    def _count(self, partner: tuple[int, int], count: int, mission_type: int) -> None:
        up = self._upload
        if up is not None and up.partner != partner:
            self._ack(partner, MissionResult.DENIED, mission_type)  # another ground station is uploading
            return
        if mission_type != MISSION_TYPE_MISSION:
            self._ack(partner, MissionResult.ACCEPTED if count == 0 else MissionResult.UNSUPPORTED, mission_type)
            return
        if count > self.max_items:
            self._ack(partner, MissionResult.NO_SPACE)
            return
        now = self._now()
        if count == 0:
            self._upload = None
            self._replace(())
            self._ack(partner, MissionResult.ACCEPTED)
            self.uploads.append(UploadRecord(partner, 0, MissionResult.ACCEPTED, 0.0))
            return
        self._upload = _Upload(partner, count, now, now, now)
        self._request(self._upload)

    def _item(self, partner: tuple[int, int], msg: Any) -> None:
        up = self._upload
        if up is None or up.partner != partner:
            if self._last_done == (partner, int(msg.seq)):  # our ACCEPTED was lost: say it again
                self._ack(partner, MissionResult.ACCEPTED)
            return
        item = MissionItem.from_message(msg)
        up.last_rx_s = self._now()
        up.legacy = msg.get_type() == "MISSION_ITEM"
        if item.seq < up.next_seq:
            return  # a duplicate of one we have: the request for the next one is out
        if item.seq > up.next_seq:
            log.info("stub: mission item %d while expecting %d", item.seq, up.next_seq)
            self._ack(partner, MissionResult.INVALID_SEQUENCE)
            self._request(up)
            return
        result = check_item(item)
        if result is not MissionResult.ACCEPTED:
            log.info("stub: mission item %d (command %d, frame %d) refused: %s", item.seq, item.command,
                     item.frame, result.name)
            self._ack(partner, result)
            self._finish(result)
            return
        up.items.append(item)
        if up.next_seq < up.count:
            self._request(up)
            return
        self._last_done = (partner, up.count - 1)
        self._ack(partner, MissionResult.ACCEPTED)
        items = tuple(up.items)
        self._finish(MissionResult.ACCEPTED)
        self._replace(items)

    def _finish(self, result: MissionResult) -> None:
        up = self._upload
        if up is not None:
            self.uploads.append(UploadRecord(up.partner, up.count, result, self._now() - up.started_s))
        self._upload = None

    def _replace(self, items: tuple[MissionItem, ...]) -> None:
        self.items = items
        log.info("stub: mission of %d items stored", len(items))
        self._on_changed(items)

    # ---- send -------------------------------------------------------------------------------
    def _ack(self, partner: tuple[int, int], result: MissionResult, mission_type: int = MISSION_TYPE_MISSION) -> None:
        self._mav.mission_ack_send(*partner, int(result), mission_type)

    def _request(self, up: _Upload) -> None:
        up.last_request_s = self._now()
        if up.legacy:
            self._mav.mission_request_send(*up.partner, up.next_seq, MISSION_TYPE_MISSION)
        else:
            self._mav.mission_request_int_send(*up.partner, up.next_seq, MISSION_TYPE_MISSION)

    def _send_item(self, partner: tuple[int, int], seq: int, mission_type: int, *, legacy: bool) -> None:
        if mission_type != MISSION_TYPE_MISSION or not 0 <= seq < len(self.items):
            self._ack(partner, MissionResult.INVALID_SEQUENCE, mission_type)
            return
        item = self.items[seq]
        if legacy:
            self._mav.mission_item_send(*partner, *item.float_fields())
        else:
            self._mav.mission_item_int_send(*partner, *item.int_fields())

    # ---- time -------------------------------------------------------------------------------
    def poll(self) -> float | None:
        """Re-request or time out a stalled upload; returns when to poll next (None: nothing pending)."""
        up = self._upload
        if up is None:
            return None
        now = self._now()
        if now - up.last_rx_s >= self.timeout_s:
            log.info("stub: upload from %s timed out waiting for item %d", up.partner, up.next_seq)
            self._ack(up.partner, MissionResult.OPERATION_CANCELLED)
            self._finish(MissionResult.OPERATION_CANCELLED)
            return None
        if now - up.last_request_s >= self.retry_s:
            self._request(up)
        return min(up.last_request_s + self.retry_s, up.last_rx_s + self.timeout_s)
