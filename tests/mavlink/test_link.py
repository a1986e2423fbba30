"""MavlinkLink over real UDP on 127.0.0.1 against pymavlink peers."""

from __future__ import annotations

import asyncio
import itertools
import socket
import time
from collections import defaultdict
from typing import Any

import pytest

from payload_app.mavlink.commands import CommandTimeout
from payload_app.mavlink.health import AutopilotState
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from tests.mavlink.peers import FakeAutopilot, UdpPeer, mavcommon, wait_for


def _settings(url: str, **kw: Any) -> LinkSettings:
    base: dict[str, Any] = {"url": url, "heartbeat_hz": 10.0, "message_rates_hz": {}}
    base.update(kw)
    return LinkSettings(**base)


def test_heartbeat_identity_of_every_component() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=42).start()
        try:
            async with MavlinkLink(_settings(f"udpout:127.0.0.1:{ap.port}")) as link:
                first = await wait_for(lambda: bool(ap.of_type("HEARTBEAT")), 2.0)
                assert first
                assert ap.of_type("HEARTBEAT")[0].get_srcSystem() == 1  # default before the autopilot is known
                assert await link.wait_autopilot(2.0)
                assert link.system_id == 42 and link.autopilot_sysid == 42
                ap.received.clear()
                await asyncio.sleep(0.45)
        finally:
            ap.close()
        by_comp: dict[int, list[Any]] = defaultdict(list)
        for hb in ap.of_type("HEARTBEAT"):
            assert hb.get_srcSystem() == 42
            by_comp[hb.get_srcComponent()].append(hb)
        assert sorted(by_comp) == [100, 101, 102, 191]
        for comp, hbs in by_comp.items():
            assert len(hbs) >= 3
            assert all(h.autopilot == mavcommon.MAV_AUTOPILOT_INVALID for h in hbs)
            expected_type = mavcommon.MAV_TYPE_ONBOARD_CONTROLLER if comp == 191 else mavcommon.MAV_TYPE_CAMERA
            assert all(h.type == expected_type for h in hbs)
            seqs = [h.get_seq() for h in hbs]
            assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs)), (comp, seqs)

    asyncio.run(main())


def test_udpin_replies_to_last_sender(free_udp_port: Any) -> None:
    async def main() -> None:
        port = free_udp_port()
        async with MavlinkLink(_settings(f"udpin:127.0.0.1:{port}")) as link:
            ap = await FakeAutopilot(sysid=3, remote=("127.0.0.1", port)).start()
            try:
                assert await link.wait_autopilot(2.0)
                assert await wait_for(lambda: len(ap.of_type("HEARTBEAT")) >= 4, 2.0)
            finally:
                ap.close()

    asyncio.run(main())


def test_autopilot_lost_after_timeout_and_recovered() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=1, heartbeat_hz=10).start()
        events: list[tuple[AutopilotState, float]] = []
        loop = asyncio.get_running_loop()
        try:
            async with MavlinkLink(_settings(f"udpout:127.0.0.1:{ap.port}", autopilot_timeout_s=3.0)) as link:
                link.on_autopilot_state(lambda e: events.append((e.state, loop.time())))
                assert await link.wait_autopilot(2.0)
                ap.alive = False
                t_stop = loop.time()
                assert await wait_for(lambda: not link.connected, 5.0)
                lost_after = loop.time() - t_stop
                assert 2.8 < lost_after < 3.6, lost_after
                assert link.health().autopilot_losses == 1
                ap.alive = True
                assert await wait_for(lambda: link.connected, 1.0)
        finally:
            ap.close()
        assert [s for s, _ in events] == [AutopilotState.FOUND, AutopilotState.LOST, AutopilotState.RECOVERED]

    asyncio.run(main())


def test_a_heartbeat_behind_a_flood_of_unread_datagrams_keeps_the_autopilot(free_udp_port: Any) -> None:
    """The event loop is held up past the timeout while a flood and then the autopilot's heartbeat
    queue in the socket. The loop reads one datagram a turn, so the watchdog runs before the
    heartbeat is read: the unread backlog holds the loss back, and the heartbeat comes in time."""
    bad_crc = bytearray(mavcommon.MAVLink(None, 9, 9).statustext_encode(6, b"flood", 0, 0).pack(
        mavcommon.MAVLink(None, 9, 9)))
    bad_crc[-1] ^= 0xFF

    async def main() -> None:
        port = free_udp_port()
        async with MavlinkLink(_settings(f"udpin:127.0.0.1:{port}", autopilot_timeout_s=1.0)) as link:
            ap = await UdpPeer(sysid=1, remote=("127.0.0.1", port)).start()
            try:
                ap.heartbeat()
                assert await link.wait_autopilot(2.0)
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                    time.sleep(1.3)  # the loop is held up: no heartbeat read for longer than the timeout
                    for _ in range(500):
                        tx.sendto(bytes(bad_crc), ("127.0.0.1", port))
                    ap.heartbeat()  # sent at once: nothing else is queued on the peer's socket
                assert link.transport.rx_backlog
                assert await wait_for(lambda: link.health().bad_crc >= 500, 5.0)
                await asyncio.sleep(0.2)
                assert link.connected and link.health().autopilot_losses == 0
                assert not link.transport.rx_backlog
            finally:
                ap.close()

    asyncio.run(main())


def test_command_long_ack_retry_and_timeout() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=5).start()
        try:
            settings = _settings(f"udpout:127.0.0.1:{ap.port}", command_timeout_s=0.2, command_retries=2)
            async with MavlinkLink(settings) as link:
                assert await link.wait_autopilot(2.0)
                ack = await link.request_message_interval("ATTITUDE", 25.0)
                assert ack.accepted and ack.attempts == 1 and ack.from_system == 5
                cmd = ap.commands[-1]
                assert cmd.command == 511 and cmd.param1 == 30 and cmd.param2 == pytest.approx(40000.0)
                ap.ignore_first = 10
                ap.commands.clear()
                ap.ignore_first = 1
                ack = await link.command_long(1, 31010, 1.0)
                assert ack.attempts == 2
                assert [c.confirmation for c in ap.commands] == [0, 1]
                ap.ack_result = None
                with pytest.raises(CommandTimeout, match="31011"):
                    await link.command_long(1, 31011, timeout_s=0.1, retries=1)
        finally:
            ap.close()

    asyncio.run(main())


def test_message_rates_requested_when_autopilot_found() -> None:
    rates = {"ATTITUDE": 50.0, "GLOBAL_POSITION_INT": 10.0, "SYSTEM_TIME": 0.0}

    async def main() -> None:
        ap = await FakeAutopilot(sysid=9).start()
        try:
            async with MavlinkLink(_settings(f"udpout:127.0.0.1:{ap.port}", message_rates_hz=rates)):
                assert await wait_for(lambda: len(ap.commands) >= 3, 3.0)
        finally:
            ap.close()
        asked = {int(c.param1): c.param2 for c in ap.commands if c.command == 511}
        assert asked == {30: pytest.approx(20000.0), 33: pytest.approx(100000.0), 2: -1.0}

    asyncio.run(main())


def test_unknown_rate_message_name_is_rejected() -> None:
    with pytest.raises(ValueError, match="NOT_A_MESSAGE"):
        MavlinkLink(_settings("udpout:127.0.0.1:14550", message_rates_hz={"NOT_A_MESSAGE": 1.0}))


def test_bad_url_is_rejected() -> None:
    with pytest.raises(ValueError, match="udpin:HOST:PORT"):
        MavlinkLink(_settings("udp://nowhere"))


def test_subscribe_addressing_and_callback_errors() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=4).start()
        ap.ack_result = None
        try:
            async with MavlinkLink(_settings(f"udpout:127.0.0.1:{ap.port}")) as link:
                assert await link.wait_autopilot(2.0)
                got: dict[str, list[int]] = defaultdict(list)

                def boom(msg: Any) -> None:
                    raise RuntimeError("subscriber bug")

                link.subscribe("COMMAND_LONG", boom)
                link.subscribe("COMMAND_LONG", lambda m: got["any"].append(m.command))
                link.subscribe("COMMAND_LONG", lambda m: got["cam100"].append(m.command), component=100)
                link.subscribe("COMMAND_LONG", lambda m: got["cam101"].append(m.command), component=101)
                link.subscribe("COMMAND_LONG", lambda m: got["wild"].append(m.command), promiscuous=True)
                gcs = UdpPeer(255, 190, remote=ap.remote)
                gcs.transport = ap.transport
                for target_sys, target_comp, cmd in ((4, 100, 1), (4, 0, 2), (99, 100, 3), (4, 150, 4)):
                    command = mavcommon.MAVLink_command_long_message(target_sys, target_comp, cmd, 0, *[0] * 7)
                    gcs.send(command)
                assert await wait_for(lambda: len(got["wild"]) == 4, 2.0)
                health = link.health()
        finally:
            ap.close()
        assert got["any"] == [1, 2]
        assert got["cam100"] == [1, 2]
        assert got["cam101"] == [2]
        assert got["wild"] == [1, 2, 3, 4]
        assert health.misaddressed == 2
        assert health.callback_errors == 2
        assert health.other_system_rx == 4

    asyncio.run(main())


def test_tx_queue_overflow_is_counted() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        try:
            for policy, expect_ok in (("drop_oldest", True), ("reject_new", False)):
                settings = _settings(f"udpout:127.0.0.1:{ap.port}", tx_queue_size=4, tx_overflow=policy)
                async with MavlinkLink(settings) as link:
                    msg = link.dialect.MAVLink_statustext_message(6, b"hello", 0, 0)
                    results = [link.send(msg) for _ in range(10)]  # no await: the tx task cannot run
                    assert results[-1] is expect_ok
                    assert link.health().tx_dropped == 6
                    with pytest.raises(ValueError, match="component_id 77"):
                        link.send(msg, component_id=77)
        finally:
            ap.close()

    asyncio.run(main())


def test_reboot_is_detected_and_rates_are_asked_again() -> None:
    rates = {"ATTITUDE": 10.0}

    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        events: list[AutopilotState] = []
        try:
            async with MavlinkLink(_settings(f"udpout:127.0.0.1:{ap.port}", message_rates_hz=rates)) as link:
                link.on_autopilot_state(lambda e: events.append(e.state))
                assert await wait_for(lambda: len(ap.commands) == 1, 2.0)
                for t_ms in (50_000, 50_020, 50_040, 300):  # time_boot_ms restarts: a reboot
                    ap.send(mavcommon.MAVLink_attitude_message(t_ms, 0, 0, 0, 0, 0, 0))
                assert await wait_for(lambda: len(ap.commands) == 2, 2.0)
                assert link.health().autopilot_reboots == 1
        finally:
            ap.close()
        assert AutopilotState.REBOOTED in events

    asyncio.run(main())


def test_send_is_thread_safe() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        try:
            async with MavlinkLink(_settings(f"udpout:127.0.0.1:{ap.port}")) as link:
                msg = link.dialect.MAVLink_statustext_message(6, b"from a thread", 0, 0)
                ok = await asyncio.to_thread(lambda: [link.send(msg, component_id=101) for _ in range(20)])
                assert all(ok)
                assert await wait_for(lambda: len(ap.of_type("STATUSTEXT")) == 20, 2.0)
                assert {m.get_srcComponent() for m in ap.of_type("STATUSTEXT")} == {101}
            assert not link.send(msg)  # closed
        finally:
            ap.close()

    asyncio.run(main())


def test_broadcast_command_is_acked_by_the_answering_component() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=2).start()
        ap.ack_result = None

        def ack_from_component_1(msg: Any) -> None:
            if msg.get_type() == "COMMAND_LONG" and msg.target_component == 0:
                ap.send(mavcommon.MAVLink_command_ack_message(msg.command, 4, 0, 0, msg.get_srcSystem(), 191))

        ap.hooks.append(ack_from_component_1)
        try:
            async with MavlinkLink(_settings(f"udpout:127.0.0.1:{ap.port}")) as link:
                assert await link.wait_autopilot(2.0)
                ack = await link.command_long(0, 31012, timeout_s=0.5, retries=0)
                assert ack.result_name == "FAILED" and ack.from_component == 1 and not ack.accepted
        finally:
            ap.close()

    asyncio.run(main())
