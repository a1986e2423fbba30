"""The autopilot stub: a pymavlink vehicle that flies the scenario's trajectory in real time.

One thread runs the loop: receive and answer (TIMESYNC, commands, parameters), send the due
telemetry streams of the TRUE state of the autopilot's latest sampling tick, stamped with its time
(:mod:`sitl.autopilot.tick_states`, 2 ms; noise added to the sent values only), record the truth
at those ticks, and release delayed packets. Sim time ``t_s`` is seconds since :meth:`start`; the boot
clock reads ``scenario.autopilot.boot_offset_ms`` at start and restarts on a reboot.

Faults come from ``scenario.faults`` (at given sim times) and from the methods
:meth:`drop_link`, :meth:`reboot`, :meth:`set_latency`, :meth:`set_loss`. While the link is down
(a drop, or the silence of a reboot) nothing is sent, nothing received is answered and packets
in flight are discarded.
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np
from scipy.spatial.transform import Rotation

from sitl.autopilot.boot_clock import BootClock
from sitl.autopilot.delay_line import DelayLine, check_latency, check_loss
from sitl.autopilot.errors import TelemetryErrors
from sitl.autopilot.inbound import InboundHandler
from sitl.autopilot.mavlink_common import mavlink
from sitl.autopilot.messages import (
    send_attitude,
    send_attitude_quaternion,
    send_autopilot_version,
    send_global_position_int,
    send_heartbeat,
    send_home_position,
    send_system_time,
)
from sitl.autopilot.mission_runner import MissionRunner
from sitl.autopilot.params import ParamTable
from sitl.autopilot.streams import StreamScheduler
from sitl.autopilot.tick_states import TickStates
from sitl.autopilot.trajectory import TrueState
from sitl.autopilot.transport import UdpEndpoint, UdpUrl
from sitl.autopilot.truth_log import TruthLog, TruthSample
from sitl.scenario import Scenario

log = logging.getLogger(__name__)

MAX_SLEEP_NS = 20_000_000
GROUND_PHASES = ("ground", "landed")


@dataclass(frozen=True)
class StubStatus:
    """A snapshot for status lines and tests. ``t_boot_ms`` is the current boot clock."""

    t_s: float
    t_boot_ms: float
    phase: str
    lat_deg: float
    lon_deg: float
    alt_rel_home_m: float
    link_up: bool
    reboots: int
    tx_packets: int
    tx_lost: int
    rx_messages: int
    commands: int


class AutopilotStub:
    """Simulated autopilot on ``url`` (pymavlink style, default ``udpout:host:port``).

    ``seed`` drives the wobble of the true trajectory, the measurement noise and the link
    impairments; ``truth_path`` optionally writes the truth as JSON lines. The scripted
    ``[mission]`` flies until a ground station starts an uploaded mission; with
    ``hold_until_mission`` the vehicle waits where it starts instead
    (:mod:`~sitl.autopilot.mission_runner`). Use as a context manager or call :meth:`start` / :meth:`stop`.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        url: str | None = None,
        host: str = "127.0.0.1",
        port: int = 14550,
        seed: int = 0,
        truth_path: str | Path | None = None,
        hold_until_mission: bool = False,
    ) -> None:
        self.scenario = scenario
        self.url = UdpUrl.parse(url) if url is not None else UdpUrl.parse(f"udpout:{host}:{port}")
        ap, faults = scenario.autopilot, scenario.faults
        noise_rng, link_rng = np.random.default_rng(seed).spawn(2)
        self._delay = DelayLine(link_rng, faults.latency_ms, faults.jitter_ms, faults.loss_fraction)
        self._mav = mavlink.MAVLink(self._delay, srcSystem=ap.system_id, srcComponent=ap.component_id)
        self.missions = MissionRunner(scenario, seed, self._mav, now_mono_ns=time.monotonic_ns,
                                      sim_time_of=lambda ns: self._require_clock().sim_time_from_mono_ns(ns),
                                      hold_until_mission=hold_until_mission)
        self.trajectory = self.missions.path
        """The true flight (scripted, or the mission flown; see :mod:`sitl.autopilot.flight_path`)."""
        self._ticks = TickStates(self.trajectory)
        self._reported: tuple[TrueState, Rotation] | None = None
        self._params = ParamTable(ap.params)
        self.errors = TelemetryErrors(scenario.errors, ap, scenario.origin, noise_rng)
        self._truth_path = truth_path
        self._truth = TruthLog(None)
        self._truth_period_ns = round(1e9 / ap.truth_rate_hz)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._endpoint: UdpEndpoint | None = None
        self._clock: BootClock | None = None
        self._scheduler: StreamScheduler | None = None
        self._inbound: InboundHandler | None = None
        self._link_down_until_ns = 0
        self._link_drop_done = faults.link_drop_at_s is None
        self._reboot_done = faults.reboot_at_s is None
        self._tx_packets = self._rx_messages = 0
        self._next_truth_ns = 0

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> AutopilotStub:
        """Open the socket (raises OSError if it cannot) and start flying; sim time 0 is now."""
        if self._thread is not None:
            raise RuntimeError("stub already started")
        self._endpoint = UdpEndpoint(self.url)
        self._truth = TruthLog(self._truth_path)
        now = time.monotonic_ns()
        ap = self.scenario.autopilot
        self._clock = BootClock(now, ap.boot_offset_ms)
        self._scheduler = StreamScheduler(ap.rates, now)
        self._inbound = InboundHandler(
            self._mav,
            ap.system_id,
            ap.component_id,
            self._scheduler,
            self._params,
            self._send_requested,
            lambda: round(self.boot_ms_now() * 1e6),
            time.monotonic_ns,
            vehicle_commands=self.missions.command,
        )
        self._next_truth_ns = now
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="autopilot-stub", daemon=True)
        self._thread.start()
        log.info("stub: sysid %d on %s, boot clock %.0f ms", ap.system_id, self.url, ap.boot_offset_ms)
        return self

    def stop(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(5.0)
        self._thread = None
        if self._endpoint is not None:
            self._endpoint.close()
        self._truth.close()

    def __enter__(self) -> AutopilotStub:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    # -- clocks ------------------------------------------------------------------------------
    def _require_clock(self) -> BootClock:
        if self._clock is None:
            raise RuntimeError("the stub has no clock before start()")
        return self._clock

    def boot_ms_now(self) -> float:
        """The autopilot's ``time_boot_ms`` now (float ms, exact)."""
        return self.boot_ms_from_mono_ns(time.monotonic_ns())

    def boot_ms_from_mono_ns(self, t_mono_ns: int) -> float:
        """``time_boot_ms`` (current boot epoch) at local ``time.monotonic_ns()`` value ``t_mono_ns``."""
        with self._lock:
            return self._require_clock().boot_ms_from_mono_ns(t_mono_ns)

    def sim_time_from_boot_ms(self, t_boot_ms: float) -> float:
        """Sim time (s since start) of a ``time_boot_ms`` of the current boot epoch."""
        with self._lock:
            return self._require_clock().sim_time_from_boot_ms(t_boot_ms)

    def sim_time_from_mono_ns(self, t_mono_ns: int) -> float:
        return self._require_clock().sim_time_from_mono_ns(t_mono_ns)

    def sim_time_now(self) -> float:
        return self.sim_time_from_mono_ns(time.monotonic_ns())

    # -- faults ------------------------------------------------------------------------------
    def drop_link(self, seconds: float) -> None:
        """Go silent (send nothing, answer nothing) for ``seconds`` from now."""
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"seconds={seconds}: allowed a finite value >= 0")
        with self._lock:
            self._go_silent(time.monotonic_ns(), seconds)

    def reboot(self, silence_s: float | None = None) -> None:
        """Reboot now: silent for ``silence_s`` (default ``faults.reboot_silence_s``), boot clock
        restarts at ``autopilot.reboot_boot_ms``, stream rates back to the scenario defaults."""
        silence = self.scenario.faults.reboot_silence_s if silence_s is None else silence_s
        if not (math.isfinite(silence) and silence >= 0):
            raise ValueError(f"silence_s={silence_s}: allowed a finite value >= 0")
        with self._lock:
            now = time.monotonic_ns()
            self._require_clock().reboot(now, self.scenario.autopilot.reboot_boot_ms)
            assert self._scheduler is not None
            self._scheduler.reset(now)
            self._mav.seq = 0  # a fresh boot numbers its packets from 0 again
            self._go_silent(now, silence)
        log.info("stub: rebooted (silent %.1f s)", silence)

    def set_latency(self, latency_ms: float, jitter_ms: float = 0.0) -> None:
        """One-way delay of every sent packet: ``latency_ms`` + U(0, ``jitter_ms``)."""
        check_latency(latency_ms, jitter_ms)
        with self._lock:
            self._delay.set_latency(latency_ms, jitter_ms)

    def set_loss(self, fraction: float) -> None:
        """Lose this fraction (0 <= f < 1) of sent packets at random."""
        check_loss(fraction)
        with self._lock:
            self._delay.set_loss(fraction)

    def _go_silent(self, now_ns: int, seconds: float) -> None:
        self._link_down_until_ns = max(self._link_down_until_ns, now_ns + round(seconds * 1e9))
        self._delay.clear()

    @property
    def link_up(self) -> bool:
        return time.monotonic_ns() >= self._link_down_until_ns

    # -- observation -------------------------------------------------------------------------
    @property
    def truth(self) -> list[TruthSample]:
        """The recorded true states so far (oldest first)."""
        with self._lock:
            return self._truth.samples()

    @property
    def params(self) -> dict[str, float]:
        with self._lock:
            return self._params.as_dict()

    def status(self) -> StubStatus:
        with self._lock:
            clock = self._require_clock()
            now = time.monotonic_ns()
            state = self.trajectory.state_at(clock.sim_time_from_mono_ns(now))
            return StubStatus(
                t_s=state.t_s,
                t_boot_ms=clock.boot_ms_from_mono_ns(now),
                phase=state.phase,
                lat_deg=state.lat_deg,
                lon_deg=state.lon_deg,
                alt_rel_home_m=state.alt_rel_home_m,
                link_up=now >= self._link_down_until_ns,
                reboots=clock.reboots,
                tx_packets=self._tx_packets,
                tx_lost=self._delay.lost,
                rx_messages=self._rx_messages,
                commands=self._inbound.commands_handled if self._inbound else 0,
            )

    # -- the loop ----------------------------------------------------------------------------
    def _run(self) -> None:
        assert self._endpoint is not None
        while not self._stop.is_set():
            try:
                wake_ns = self._step()
            except Exception:  # never let one bad packet or bug end the vehicle
                log.exception("stub: loop step failed")
                wake_ns = time.monotonic_ns() + MAX_SLEEP_NS
            timeout_s = max(0.0, (wake_ns - time.monotonic_ns()) / 1e9)
            select.select([self._endpoint], [], [], timeout_s)

    def _step(self) -> int:
        """One pass of the loop; returns the local time (ns) of the next thing to do."""
        assert self._endpoint is not None and self._scheduler is not None and self._clock is not None
        with self._lock:
            now = time.monotonic_ns()
            self._scheduled_faults(now)
            up = now >= self._link_down_until_ns
            datagrams = self._endpoint.receive_all()
            if up:
                for data in datagrams:
                    self._receive(data)
            mission_wake = self.missions.step(now) if up else now + MAX_SLEEP_NS
            due = self._scheduler.pop_due(now)
            state: TrueState | None = None
            t_sample_ns = now
            if due or now >= self._next_truth_ns:
                # the sample of the autopilot's latest tick, stamped with that tick's time
                state = self._ticks.at_or_before(self._clock.sim_time_from_mono_ns(now))
                t_sample_ns = self._clock.sim_start_mono_ns + round(state.t_s * 1e9)
            if state is not None and now >= self._next_truth_ns:
                self._truth.append(TruthSample.of(state, t_sample_ns, self._clock.boot_ms_from_mono_ns(t_sample_ns)))
                self._next_truth_ns += self._truth_period_ns
                if self._next_truth_ns <= now:  # fell behind: resume the grid from now, no burst
                    self._next_truth_ns = now + self._truth_period_ns
            if up and state is not None:
                for msg_id in due:
                    self._send(msg_id, state, t_sample_ns)
            for packet in self._delay.pop_due(time.monotonic_ns()):
                if self._endpoint.send(packet):
                    self._tx_packets += 1
            candidates = [now + MAX_SLEEP_NS, self._next_truth_ns, mission_wake]
            for t in (self._scheduler.next_due_mono_ns, self._delay.next_due_mono_ns):
                if t is not None:
                    candidates.append(t)
            return min(candidates)

    def _receive(self, data: bytes) -> None:
        assert self._inbound is not None
        # A UDP datagram carries whole packets: parse each on its own, so that a truncated or
        # corrupt one cannot swallow the start of the next datagram.
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            self._rx_messages += 1
            if not self.missions.handle(msg):
                self._inbound.handle(msg)

    def _scheduled_faults(self, now_ns: int) -> None:
        assert self._clock is not None
        faults = self.scenario.faults
        t_s = self._clock.sim_time_from_mono_ns(now_ns)
        if not self._link_drop_done and faults.link_drop_at_s is not None and t_s >= faults.link_drop_at_s:
            self._link_drop_done = True
            log.info("stub: scenario link drop for %.1f s", faults.link_drop_s)
            self._go_silent(now_ns, faults.link_drop_s)
        if not self._reboot_done and faults.reboot_at_s is not None and t_s >= faults.reboot_at_s:
            self._reboot_done = True
            self.reboot()

    def _send_requested(self, msg_id: int) -> bool:
        assert self._clock is not None
        now = time.monotonic_ns()
        return self._send(msg_id, self.trajectory.state_at(self._clock.sim_time_from_mono_ns(now)), now)

    def _reported_attitude(self, state: TrueState) -> Rotation:
        """The attitude the autopilot reports for ``state`` (its errors applied once per sample:
        ATTITUDE and ATTITUDE_QUATERNION of one sample carry the same estimate)."""
        if self._reported is None or self._reported[0] is not state:
            self._reported = (state, self.errors.attitude(state.q_ned_frd, state.t_s))
        return self._reported[1]

    def _send(self, msg_id: int, state: TrueState, now_ns: int) -> bool:
        """Encode one message of ``msg_id`` for ``state``, sampled at local time ``now_ns`` (its stamp)."""
        assert self._clock is not None
        ap = self.scenario.autopilot
        t_boot_ms = self._clock.boot_ms_from_mono_ns(now_ns)
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            flying = state.armed and state.phase not in GROUND_PHASES
            send_heartbeat(self._mav, ap, state.armed, flying, self.missions.custom_mode(flying))
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            send_attitude(self._mav, t_boot_ms, self._reported_attitude(state), state.rates_frd_rad_s)
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            send_attitude_quaternion(self._mav, t_boot_ms, self._reported_attitude(state), state.rates_frd_rad_s)
        elif msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            send_global_position_int(self._mav, t_boot_ms, self.errors.position(state, state.t_s), state)
        elif msg_id == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:  # both clocks read now, not at the sample
            send_system_time(self._mav, self._clock.boot_ms_from_mono_ns(time.monotonic_ns()), time.time_ns() // 1000)
        elif msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            send_home_position(self._mav, self.scenario.origin, round(t_boot_ms * 1000))
        elif msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            send_autopilot_version(self._mav, ap)
        else:
            return False
        return True
