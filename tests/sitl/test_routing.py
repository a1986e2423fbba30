"""The hub's targeted mode delivers like mavlink-router: targeted messages only where the target was seen."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavcommon

from sitl.routing import TargetedRouting


def _pack(sysid: int, compid: int, msg: object) -> bytes:
    return bytes(msg.pack(mavcommon.MAVLink(None, sysid, compid)))  # type: ignore[attr-defined]


def test_targeted_messages_reach_only_the_peer_that_showed_the_target() -> None:
    r = TargetedRouting()
    autopilot, payload, gcs, mavproxy = "ap", "payload", "gcs", "mavproxy"
    peers = [autopilot, payload, gcs, mavproxy]
    hb = mavcommon.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    assert set(r.destinations(autopilot, _pack(1, 1, hb), peers)) == {payload, gcs, mavproxy}  # broadcast
    r.destinations(payload, _pack(1, 191, hb), peers)
    r.destinations(payload, _pack(1, 100, hb), peers)
    r.destinations(gcs, _pack(255, 190, hb), peers)
    cmd = mavcommon.MAVLink_command_long_message(1, 191, 31010, 0, 1, 0, 0, 0, 0, 0, 0)
    assert r.destinations(gcs, _pack(255, 190, cmd), peers) == [payload]
    to_autopilot = mavcommon.MAVLink_command_long_message(1, 1, 511, 0, 30, 20000, 0, 0, 0, 0, 0)
    assert r.destinations(payload, _pack(1, 191, to_autopilot), peers) == [autopilot]
    any_comp = mavcommon.MAVLink_param_request_list_message(1, 0)
    assert set(r.destinations(gcs, _pack(255, 190, any_comp), peers)) == {autopilot, payload}
    ack = mavcommon.MAVLink_command_ack_message(31010, 0, 0, 0, 255, 190)
    assert r.destinations(payload, _pack(1, 191, ack), peers) == [gcs]  # not to the other GCS
    nobody = mavcommon.MAVLink_command_long_message(42, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert r.destinations(gcs, _pack(255, 190, nobody), peers) == [] and r.unroutable == 1
    assert set(r.destinations(mavproxy, b"not mavlink at all", peers)) == {autopilot, payload, gcs}
