"""Start a SITL flight at a fixed autopilot sim time, so runs of one seed meet the same world.

The synthetic world's traffic and the stub's error processes run on the stub's sim time, which
starts when the stub does. The pilot starts the flight (uploads and starts the plan, or switches
detection on) once the payload serves, and how long that takes depends on the machine and on
the mode: an in-process payload is up ~2 s into sim time, a separate ``payload-app run`` ~6 s in
on a fast 2-core machine and later on a slow one. A run of seed S therefore meets different
vehicles in view depending on how fast the payload started. With ``--start-at T`` the pilot waits
until the autopilot's clock reads sim time T: the flight path and the traffic it meets are then the
same in every run of that seed (as long as the payload is up before T), so an in-process and a
deployed run, or runs on two machines, can be compared flight for flight.

The pilot reads the autopilot's clock as any ground station can: the ``time_boot_ms`` of the
autopilot's own messages, less the scenario's ``autopilot.boot_offset_ms`` (what the stub's boot
clock reads at sim time 0).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from typing import Any

from sitl.scenario import Scenario

NOTE_TIMEOUT_S = 1.0
"""Without a hold, how long :func:`start_when` waits to note the sim time of the start."""


@dataclass
class AutopilotSimClock:
    """The stub's sim time (s) as a ground tool sees it; feed it every received message.

    Each stamped message bounds the sim time from below: at its arrival the autopilot's clock read
    at least its stamp. The clock keeps the tightest bound, the largest ``stamp - arrival`` seen
    (the least-delayed message), so a message that waited in a socket or behind a busy event loop
    cannot set it back.
    """

    system_id: int
    component_id: int
    boot_offset_ms: float
    _offset_s: float | None = field(default=None, repr=False)
    """Largest (message sim time - ``time.monotonic()`` at its arrival) seen, s."""

    @classmethod
    def of(cls, scenario: Scenario) -> AutopilotSimClock:
        ap = scenario.autopilot
        return cls(ap.system_id, ap.component_id, float(ap.boot_offset_ms))

    def on_message(self, msg: Any) -> None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (self.system_id, self.component_id):
            return
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None:
            offset_s = (float(boot_ms) - self.boot_offset_ms) / 1000.0 - time.monotonic()
            if self._offset_s is None or offset_s > self._offset_s:
                self._offset_s = offset_s

    def sim_s(self) -> float | None:
        """Sim time now (s), from the least-delayed stamped message; None before any."""
        return None if self._offset_s is None else time.monotonic() + self._offset_s


async def start_when(gcs: Any, scenario: Scenario, t_sim_s: float | None, timeout_s: float = 30.0,
                     say: Any = print) -> float | None:
    """Wait until the autopilot's clock, read through ground tool ``gcs`` (its ``listeners``), reaches
    ``t_sim_s``. Returns the sim time (s) at which it returned, the flight's start (None: no
    time-stamped autopilot message within ``timeout_s``). Already past ``t_sim_s``: returns at once
    and says so (that run is not paired with runs that started on time). ``t_sim_s`` None: no hold,
    only the sim time now, waiting at most ``NOTE_TIMEOUT_S`` for a stamped message (a flight
    without telemetry starts as before, with its start unknown)."""
    clock = AutopilotSimClock.of(scenario)
    gcs.listeners.append(clock.on_message)
    try:
        wait_s = timeout_s if t_sim_s is not None else min(timeout_s, NOTE_TIMEOUT_S)
        deadline = time.monotonic() + wait_s
        while (now := clock.sim_s()) is None:
            if time.monotonic() > deadline:
                unpaired = "" if t_sim_s is None else f"; not waiting for sim time {t_sim_s:g} s"
                say(f"ground tool: no time-stamped message from autopilot {clock.system_id}/{clock.component_id} "
                    f"within {wait_s:g} s{unpaired}")
                return None
            await asyncio.sleep(0.05)
        if t_sim_s is None:
            return now
        if now >= t_sim_s:
            say(f"ground tool: the autopilot's sim clock already reads {now:.1f} s, past the start at {t_sim_s:g} s: "
                "this flight is not paired with runs that started on time")
            return now
        say(f"ground tool: holding the start until the autopilot's sim clock reads {t_sim_s:g} s (now {now:.1f} s)")
        while now < t_sim_s:
            await asyncio.sleep(min(0.05, t_sim_s - now))
            now = clock.sim_s() or now
        return now
    finally:
        gcs.listeners.remove(clock.on_message)
