"""AutopilotWatch state machine on real decoded pymavlink messages (no sockets)."""

from __future__ import annotations

import pytest

from payload_app.mavlink.autopilot_watch import AutopilotWatch
from payload_app.mavlink.health import AutopilotState
from tests.mavlink.peers import mavcommon

S = 1_000_000_000


def _msg(msg: object, sysid: int, compid: int) -> object:
    mav = mavcommon.MAVLink(None, sysid, compid)
    return mav.decode(bytearray(msg.pack(mav)))  # type: ignore[attr-defined]


def _hb(sysid: int = 1, compid: int = 1, autopilot: int = 3) -> object:
    return _msg(mavcommon.MAVLink_heartbeat_message(2, autopilot, 0, 0, 4, 3), sysid, compid)


def test_found_lost_recovered_and_rebooted() -> None:
    w = AutopilotWatch(component_id=1, timeout_s=3.0, backstep_ms=500.0)
    assert w.on_heartbeat(_hb(autopilot=8), 0) is None  # a GCS or companion, not an autopilot
    assert w.on_heartbeat(_hb(compid=2), 0) is None  # not the autopilot component
    assert w.on_heartbeat(_hb(sysid=4), 0) is AutopilotState.FOUND and w.sysid == 4
    assert w.on_heartbeat(_hb(sysid=5), S) is None  # a second autopilot does not take over
    assert w.check(3 * S) is None
    assert w.check(3 * S + 1) is AutopilotState.LOST and not w.connected
    assert w.check(4 * S) is None  # reported once
    assert w.on_heartbeat(_hb(sysid=4), 5 * S) is AutopilotState.RECOVERED
    att = mavcommon.MAVLink_attitude_message
    assert w.on_message(_msg(att(9000, 0, 0, 0, 0, 0, 0), 4, 1)) is None
    assert w.on_message(_msg(att(8800, 0, 0, 0, 0, 0, 0), 4, 1)) is None  # small step: reordering
    assert w.on_message(_msg(att(5000, 0, 0, 0, 0, 0, 0), 5, 1)) is None  # another system
    assert w.on_message(_msg(att(100, 0, 0, 0, 0, 0, 0), 4, 1)) is AutopilotState.REBOOTED
    assert (w.losses, w.reboots) == (1, 1)


def test_unread_datagrams_hold_the_loss_back_for_one_more_timeout_only() -> None:
    """A flood that never ends must not keep a dead autopilot alive."""
    w = AutopilotWatch(component_id=1, timeout_s=3.0, backstep_ms=500.0)
    assert w.on_heartbeat(_hb(), 0) is AutopilotState.FOUND
    asked: list[int] = []

    def backlog() -> bool:
        asked.append(1)
        return True

    assert w.check(3 * S, rx_backlog=backlog) is None and not asked  # not overdue: the socket is not asked
    assert w.check(5 * S, rx_backlog=backlog) is None
    assert w.check(6 * S, rx_backlog=backlog) is None
    assert w.check(6 * S + 1, rx_backlog=backlog) is AutopilotState.LOST
    assert w.on_heartbeat(_hb(), 7 * S) is AutopilotState.RECOVERED
    assert w.check(10 * S + 1, rx_backlog=lambda: False) is AutopilotState.LOST  # no backlog: no grace


def test_fixed_system_id_and_bad_timeout() -> None:
    w = AutopilotWatch(component_id=1, system_id=7, timeout_s=1.0, backstep_ms=0.0)
    assert w.on_heartbeat(_hb(sysid=1), 0) is None
    assert w.on_heartbeat(_hb(sysid=7), 0) is AutopilotState.FOUND
    with pytest.raises(ValueError, match="timeout_s must be > 0"):
        AutopilotWatch(component_id=1, timeout_s=0.0, backstep_ms=0.0)
