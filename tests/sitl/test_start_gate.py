"""The pilot's start gate (:mod:`sitl.start_gate`): the stub's sim clock read through a real ground
tool on the hub (real UDP on 127.0.0.1, real pymavlink), holding a flight's start until a sim time."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from payload_app.report.gcs import GroundTool
from sitl.autopilot.mavlink_common import mavlink
from sitl.autopilot.stub import AutopilotStub
from sitl.hub import UdpHub
from sitl.scenario import Scenario, load_scenario
from sitl.start_gate import AutopilotSimClock, start_when

DEMO = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "demo.toml"


@pytest.fixture(scope="module")
def demo() -> Scenario:
    return load_scenario(DEMO)


def _decoded(msg: object, src_system: int, src_component: int) -> object:
    """``msg`` as a ground station receives it from ``src_system``/``src_component``."""
    buf = msg.pack(mavlink.MAVLink(None, src_system, src_component))  # type: ignore[attr-defined]
    return mavlink.MAVLink(None).decode(bytearray(buf))


def test_the_clock_reads_the_autopilots_time_boot_ms_less_its_boot_offset_and_nothing_else(demo: Scenario) -> None:
    clock = AutopilotSimClock.of(demo)
    boot_ms = demo.autopilot.boot_offset_ms + 7_250.0
    clock.on_message(_decoded(mavlink.MAVLink_attitude_message(int(boot_ms), 0, 0, 0, 0, 0, 0), 1, 191))
    clock.on_message(_decoded(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3), 1, 1))
    assert clock.sim_s() is None  # the payload's own time stamps, and messages without one, do not count
    clock.on_message(_decoded(mavlink.MAVLink_attitude_message(int(boot_ms), 0, 0, 0, 0, 0, 0), 1, 1))
    t = clock.sim_s()
    assert t is not None and 7.25 <= t < 7.3


def test_a_late_delivered_message_does_not_set_the_clock_back(demo: Scenario) -> None:
    clock = AutopilotSimClock.of(demo)
    fresh_ms = demo.autopilot.boot_offset_ms + 10_000.0
    clock.on_message(_decoded(mavlink.MAVLink_attitude_message(int(fresh_ms), 0, 0, 0, 0, 0, 0), 1, 1))
    # a message stamped a second earlier, delivered now (it waited in a socket or a busy loop)
    clock.on_message(_decoded(mavlink.MAVLink_attitude_message(int(fresh_ms - 1000.0), 0, 0, 0, 0, 0, 0), 1, 1))
    t = clock.sim_s()
    assert t is not None and 10.0 <= t < 10.05, t


def test_the_start_is_held_until_the_stubs_sim_clock_reads_it(demo: Scenario,
                                                              free_udp_port: Callable[[], int]) -> None:
    said: list[str] = []

    async def fly() -> tuple[float | None, float | None, float, int]:
        async with GroundTool(f"udpout:127.0.0.1:{hub.port}") as gcs:
            started = await start_when(gcs, demo, 2.0, timeout_s=10.0, say=said.append)
            true_sim_s = stub.sim_time_from_mono_ns(time.monotonic_ns())
            late = await start_when(gcs, demo, 1.0, timeout_s=10.0, say=said.append)
            return started, late, true_sim_s, len(gcs.listeners)

    with UdpHub("127.0.0.1", free_udp_port()) as hub, AutopilotStub(demo, port=hub.port, seed=1) as stub:
        started, late, true_sim_s, listeners = asyncio.run(fly())
    assert started is not None and 2.0 <= started < 2.1, started
    assert 2.0 <= true_sim_s < 2.15, true_sim_s  # the stub's own clock agrees with what the ground tool read
    assert late is not None and late > 2.0  # already past: returns at once, and says the run is not paired
    assert said[0].startswith("ground tool: holding the start until the autopilot's sim clock reads 2 s"), said
    assert "not paired" in said[1], said
    assert listeners == 0  # the gate leaves the ground tool's listeners as it found them


def test_without_an_autopilot_the_start_goes_ahead_and_says_why(demo: Scenario,
                                                                free_udp_port: Callable[[], int]) -> None:
    said: list[str] = []

    async def fly() -> tuple[float | None, float | None, float]:
        async with GroundTool(f"udpout:127.0.0.1:{hub.port}") as gcs:
            held = await start_when(gcs, demo, 5.0, timeout_s=0.5, say=said.append)
            t0 = time.monotonic()
            noted = await start_when(gcs, demo, None, say=said.append)  # no hold: only notes the start
            return held, noted, time.monotonic() - t0

    with UdpHub("127.0.0.1", free_udp_port()) as hub:
        held, noted, waited_s = asyncio.run(fly())
    assert held is None and noted is None
    assert waited_s < 1.5  # a flight without telemetry is not held for the default 30 s
    assert said == ["ground tool: no time-stamped message from autopilot 1/1 within 0.5 s; "
                    "not waiting for sim time 5 s",
                    "ground tool: no time-stamped message from autopilot 1/1 within 1 s"]
