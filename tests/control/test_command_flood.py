"""Command bursts from spoofed senders must not stall the event loop; a failing tick part never ends the tick.

Real parts: the MavlinkLink on a UDP socket, the ControlServer, pymavlink-encoded COMMAND_LONG
packets from 6,000 different (system, component) pairs, packed 1,000 to a datagram as a
flooding radio would deliver them. A 5 ms ticker on the same loop measures the lag.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest

from payload_app.control.server import RETRY_CACHE_SIZE, RETRY_WINDOW_S
from tests.control.harness import PAYLOAD_SYSID, D, Rig, control_rig, loop_lag_probe

N_COMMANDS = 6000
PER_DATAGRAM = 1000
UNSUPPORTED_COMMAND = 31013  # MAV_CMD_USER_4: cheap to handle (UNSUPPORTED), still ACKed and cached
MAX_LOOP_LAG_S = 1.5
"""Very generous for a loaded shared 2-core machine (one 1,000-command datagram is handled in one
callback: 0.1-0.8 s measured there); the discriminating check is the ratio below."""
MAX_SPOOFED_TO_SAME_SOURCE = 2.0
"""6,000 senders may cost at most this times 6,000 commands from one sender (plus 0.3 s). Measured on
the loaded shared machine: 1.0-1.1 s against 1.3-1.6 s from one sender (max loop lag 0.19 s) with
the time-ordered cache; the old cache, rebuilt on every command (O(n^2)), 14.8 s against 1.2 s with
a 3.2 s stall."""


def burst(spoofed: bool) -> list[bytes]:
    """``N_COMMANDS`` COMMAND_LONG, each from another (system, component) or all from one, as datagrams."""
    mav = D.MAVLink(None, 2, 1)
    packets = []
    for i in range(N_COMMANDS):
        if spoofed:
            mav.srcSystem, mav.srcComponent = 2 + i % 240, 1 + i // 240
        msg = D.MAVLink_command_long_message(PAYLOAD_SYSID, 191, UNSUPPORTED_COMMAND, 0, float(i), 0, 0, 0, 0, 0, 0)
        packets.append(bytes(msg.pack(mav)))
    return [b"".join(packets[i:i + PER_DATAGRAM]) for i in range(0, N_COMMANDS, PER_DATAGRAM)]


def test_spoofed_command_burst_does_not_stall_the_loop(tmp_path: Path) -> None:
    async def send(rig: Rig, datagrams: list[bytes]) -> tuple[float, float, int]:
        """Send a burst; return (seconds until all handled, max loop lag, commands handled)."""
        async with loop_lag_probe() as lags:
            await asyncio.sleep(0.05)
            start = rig.server.counters.commands
            t_start = time.perf_counter()
            assert rig.client.transport is not None
            for datagram in datagrams:  # paced only so the kernel's receive buffer drops none
                rig.client.transport.sendto(datagram)
                await asyncio.sleep(0.002)
            deadline = time.monotonic() + 60
            while rig.server.counters.commands - start < N_COMMANDS and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            elapsed_s = time.perf_counter() - t_start
            await asyncio.sleep(0.02)
        return elapsed_s, max(lags, default=0.0), rig.server.counters.commands - start

    async def scenario() -> tuple[tuple[float, float, int], tuple[float, float, int], int]:
        async with control_rig(tmp_path) as rig:
            same = await send(rig, burst(spoofed=False))
            spoofed = await send(rig, burst(spoofed=True))
            ack, _ = await rig.client.command(191, UNSUPPORTED_COMMAND, 7.0)  # still answering
            assert ack.result == 3  # MAV_RESULT_UNSUPPORTED
            return same, spoofed, len(rig.server._recent)

    (same_s, _, same_n), (spoofed_s, max_lag_s, spoofed_n), cached = asyncio.run(scenario())
    print(f"6,000 commands from one sender: {same_s:.3f} s; from 6,000 senders: {spoofed_s:.3f} s, "
          f"max loop lag {max_lag_s * 1000:.0f} ms")
    assert same_n >= N_COMMANDS and spoofed_n >= N_COMMANDS  # every datagram arrived, every command handled
    assert spoofed_s < MAX_SPOOFED_TO_SAME_SOURCE * same_s + 0.3, (spoofed_s, same_s)
    assert max_lag_s < MAX_LOOP_LAG_S, f"loop stalled {max_lag_s:.2f} s"
    assert cached <= RETRY_CACHE_SIZE


def test_retransmission_cache_forgets_oldest_first_and_expired(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            server = rig.server
            for i in range(RETRY_CACHE_SIZE + 10):
                server._on_command(_decoded(2 + i % 200, 1 + i // 200))
            assert len(server._recent) == RETRY_CACHE_SIZE
            first_kept = next(iter(server._recent))
            assert first_kept[:2] == (2 + 10 % 200, 1)  # the ten oldest left first
            times = [entry[1] for entry in server._recent.values()]
            assert times == sorted(times)
            await asyncio.sleep(0)
            later = server._clock() + RETRY_WINDOW_S + 0.1
            server._clock = lambda: later  # type: ignore[method-assign]
            server._on_command(_decoded(2, 1))
            assert len(server._recent) == 1  # everything older than the window expired

    asyncio.run(scenario())


def _decoded(system: int, component: int) -> object:
    """A COMMAND_LONG from ``system``/``component`` as the link delivers it: packed and parsed back."""
    mav = D.MAVLink(None, system, component)
    msg = D.MAVLink_command_long_message(PAYLOAD_SYSID, 191, UNSUPPORTED_COMMAND, 0, 0, 0, 0, 0, 0, 0, 0)
    return D.MAVLink(None).parse_char(bytes(msg.pack(mav)))


def test_a_failing_statustext_pump_never_ends_the_control_tick(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    async def scenario() -> None:
        async with control_rig(tmp_path) as rig:
            def broken() -> None:
                raise OSError("injected outbox failure")

            monkeypatch.setattr(rig.server.outbox, "pump", broken)
            await asyncio.sleep(0.5)  # about five ticks
            assert rig.server._task is not None and not rig.server._task.done()
            assert rig.server.counters.tick_failures >= 3
            ack, _ = await rig.client.command(191, UNSUPPORTED_COMMAND)  # commands still answered
            assert ack.result == 3

    asyncio.run(scenario())
    failures = [r for r in caplog.records if "STATUSTEXT outbox failed" in r.getMessage()]
    assert len(failures) == 1 and failures[0].exc_info is not None  # one traceback, then counted quietly
