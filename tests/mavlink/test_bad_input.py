"""Bad arguments get clear errors naming the value and what is allowed."""

from __future__ import annotations

import asyncio

import pytest

from payload_app.mavlink.dispatch import Dispatcher
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.reboot import BootClockWatch
from payload_app.mavlink.series import TimeSeries
from payload_app.mavlink.settings import LinkSettings, TimeSyncSettings
from payload_app.mavlink.timesync import TimeSync
from tests.mavlink.peers import FakeAutopilot


def test_settings_reject_bad_components_and_rates() -> None:
    with pytest.raises(ValueError, match=r"1\.\.255"):
        LinkSettings(camera_component_ids=(100, 300))
    with pytest.raises(ValueError, match="distinct"):
        LinkSettings(camera_component_ids=(100, 100))
    with pytest.raises(ValueError, match=r"0\.\.1000 Hz"):
        LinkSettings(message_rates_hz={"ATTITUDE": -1.0})
    with pytest.raises(ValueError, match="also a camera component"):
        MavlinkLink(LinkSettings(supervisor_component_id=100, message_rates_hz={}))


def test_subscribe_rejects_bad_arguments() -> None:
    d = Dispatcher([191], 1)
    with pytest.raises(ValueError, match="msg_type"):
        d.subscribe("", print)
    with pytest.raises(ValueError, match=r"component must be 0\.\.255"):
        d.subscribe("HEARTBEAT", print, component=999)
    unsubscribe = d.subscribe("heartbeat", print)
    unsubscribe()
    unsubscribe()  # idempotent


def test_helpers_reject_bad_values() -> None:
    with pytest.raises(ValueError, match="backstep_ms"):
        BootClockWatch(-1.0)
    with pytest.raises(ValueError, match="history_ms"):
        TimeSeries("x", 0.0)


def test_timesync_lifecycle_errors() -> None:
    ts = TimeSync(TimeSyncSettings())

    async def enter() -> None:
        async with ts:
            pass

    with pytest.raises(RuntimeError, match="attach"):
        asyncio.run(enter())
    link = MavlinkLink(LinkSettings(message_rates_hz={}))
    ts.attach(link)
    with pytest.raises(RuntimeError, match="already attached"):
        ts.attach(link)


def test_command_arguments_are_checked() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        try:
            settings = LinkSettings(url=f"udpout:127.0.0.1:{ap.port}", message_rates_hz={})
            link = MavlinkLink(settings)
            with pytest.raises(RuntimeError, match="not open"):
                await link.command_long(1, 400)
            async with link:
                with pytest.raises(ValueError, match="at most 7 params, got 8"):
                    await link.command_long(1, 400, *range(8))
                with pytest.raises(ValueError, match=r"rate_hz must be 0\.\.1000"):
                    await link.request_message_interval("ATTITUDE", -2.0)
                with pytest.raises(ValueError, match="unknown MAVLink message 'NOPE'"):
                    await link.request_message_interval("NOPE", 1.0)
        finally:
            ap.close()

    asyncio.run(main())


def test_tx_queue_policies() -> None:
    from payload_app.mavlink.txqueue import TxQueue

    q: TxQueue[int] = TxQueue(2, "drop_oldest")
    assert all(q.put(i) for i in range(4)) and q.dropped == 2
    assert [q.pop(), q.pop(), q.pop()] == [2, 3, None]
    r: TxQueue[int] = TxQueue(2, "reject_new")
    assert [r.put(i) for i in range(3)] == [True, True, False] and r.dropped == 1
    with pytest.raises(ValueError, match="size must be >= 1"):
        TxQueue(0)
    with pytest.raises(ValueError, match="overflow must be"):
        TxQueue(1, "drop_all")  # type: ignore[arg-type]
