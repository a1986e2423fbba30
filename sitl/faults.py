"""Fault injection for the SITL mission: a camera that can die, a garbage flooder, a mission with handles.

* :class:`FailingCamera` wraps any payload :class:`~payload_app.sensors.camera.Camera`;
  :meth:`FailingCamera.kill` makes it raise :class:`CameraError` on ``open``/``read`` for N
  seconds (an unplugged sensor), after which it works again.
* :class:`GarbageFlooder` sends bounded bursts of random bytes, truncated MAVLink 2 packets and
  packets with a corrupted CRC to a UDP port on the loopback interface only, at a given rate.
* :func:`fly_with_faults` flies :func:`sitl.mission.fly` with killable cameras, hands the
  running parts to a fault script and samples the payload's health (:class:`HealthSample`)
  while it flies.

Time base: local ``time.monotonic_ns()`` throughout; ``t_s`` of a sample is seconds since the
service started running.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import socket
import sqlite3
import threading
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from payload_app.mavlink.health import AutopilotEvent
from payload_app.sensors.camera import Camera, CameraError, RawFrame
from payload_app.types import Modality
from sitl.mission import MissionOptions, MissionParts, fly

log = logging.getLogger(__name__)

RECORD_TABLES = ("frame_sets", "detections", "tracks", "reports")


# ---- a camera that can be unplugged -----------------------------------------------------------
class FailingCamera:
    """A :class:`Camera` wrapper that is dead (raises :class:`CameraError`) while killed.

    ``kill(seconds)`` starts an outage now; ``open`` and ``read`` raise during it and pass through
    to the wrapped camera otherwise. ``failed_reads`` / ``failed_opens`` count the refused calls.
    Thread-safe (the capture thread calls ``read`` while a test calls ``kill``).
    """

    def __init__(self, camera: Camera) -> None:
        self.camera = camera
        self.modality: Modality = camera.modality
        self.name: str = getattr(camera, "name", None) or camera.modality.names()[0]
        self._lock = threading.Lock()
        self._dead_until_ns = 0
        self.failed_reads = 0
        self.failed_opens = 0

    def kill(self, seconds: float) -> None:
        """Be dead for ``seconds`` (finite, > 0) from now."""
        if not (np.isfinite(seconds) and seconds > 0):
            raise ValueError(f"seconds={seconds}: allowed a finite value > 0")
        with self._lock:
            self._dead_until_ns = max(self._dead_until_ns, time.monotonic_ns() + round(seconds * 1e9))
        log.info("fault: %s camera dead for %.1f s", self.name, seconds)

    @property
    def dead(self) -> bool:
        with self._lock:
            return time.monotonic_ns() < self._dead_until_ns

    def open(self) -> None:
        if self.dead:
            with self._lock:
                self.failed_opens += 1
            raise CameraError(f"{self.name} camera unplugged (fault injection)")
        self.camera.open()

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        if self.dead:
            with self._lock:
                self.failed_reads += 1
            raise CameraError(f"{self.name} camera stopped answering (fault injection)")
        return self.camera.read(t_trigger_mono_ns)

    def close(self) -> None:
        self.camera.close()


# ---- garbage on the link ----------------------------------------------------------------------
@dataclass(frozen=True)
class FloodCounts:
    """What a :class:`GarbageFlooder` sent: datagrams by kind and the seconds it ran."""

    random_bytes: int
    truncated: int
    bad_crc: int
    send_errors: int
    duration_s: float

    @property
    def total(self) -> int:
        return self.random_bytes + self.truncated + self.bad_crc


def _require_loopback(host: str) -> None:
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise ValueError(f"host={host!r}: the flooder only sends to a loopback address (e.g. 127.0.0.1)")


class GarbageFlooder:
    """Sends ``rate_hz`` garbage datagrams per second to ``host:port`` for ``duration_s`` seconds.

    Datagrams cycle through three kinds: random bytes (1..280 bytes, starting with the MAVLink 2
    marker 0xFD half the time), valid MAVLink 2 packets cut short, and whole packets with one CRC
    byte flipped (GLOBAL_POSITION_INT / HEARTBEAT claiming to come from the autopilot, system 1).
    At most ``max_datagrams`` in all; ``seed`` makes the bytes reproducible. Runs in a daemon
    thread: :meth:`start`, then :meth:`join` or :meth:`stop` (or use it as a context manager).
    """

    def __init__(self, port: int, *, rate_hz: float = 1000.0, duration_s: float = 5.0,
                 max_datagrams: int = 20_000, seed: int = 0, host: str = "127.0.0.1") -> None:
        _require_loopback(host)
        if not 0 < port <= 65535:
            raise ValueError(f"port={port}: allowed 1..65535")
        if not (np.isfinite(rate_hz) and 0 < rate_hz <= 20_000):
            raise ValueError(f"rate_hz={rate_hz}: allowed 0 < rate_hz <= 20000")
        if not (np.isfinite(duration_s) and 0 < duration_s <= 600):
            raise ValueError(f"duration_s={duration_s}: allowed 0 < duration_s <= 600")
        if not 0 < max_datagrams <= 1_000_000:
            raise ValueError(f"max_datagrams={max_datagrams}: allowed 1..1000000")
        self.address = (host, port)
        self.rate_hz = rate_hz
        self.duration_s = duration_s
        self.max_datagrams = max_datagrams
        self._rng = np.random.default_rng(seed)
        self._mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._counts = {"random_bytes": 0, "truncated": 0, "bad_crc": 0, "send_errors": 0}
        self._t_start_s = self._t_end_s = 0.0

    # -- datagrams ---------------------------------------------------------------------------
    def _valid_packet(self) -> bytes:
        if self._rng.random() < 0.5:
            msg: Any = mavlink2.MAVLink_heartbeat_message(2, 3, 81, 0, 4, 3)
        else:
            vals = self._rng.integers(-1000, 1000, size=4)
            msg = mavlink2.MAVLink_global_position_int_message(
                int(self._rng.integers(0, 2**31)), 473977420 + int(vals[0]), 85455940 + int(vals[1]),
                588000 + int(vals[2]), 100000 + int(vals[3]), 0, 0, 0, 0)
        return bytes(msg.pack(self._mav))

    def datagram(self, index: int) -> tuple[str, bytes]:
        """The ``index``-th datagram and its kind (``random_bytes``, ``truncated`` or ``bad_crc``)."""
        kind = ("random_bytes", "truncated", "bad_crc")[index % 3]
        if kind == "random_bytes":
            data = bytearray(self._rng.integers(0, 256, size=int(self._rng.integers(1, 281)), dtype=np.uint8))
            if self._rng.random() < 0.5:
                data[0] = 0xFD
            return kind, bytes(data)
        packet = bytearray(self._valid_packet())
        if kind == "truncated":
            return kind, bytes(packet[: int(self._rng.integers(1, len(packet)))])
        packet[-1 - int(self._rng.integers(0, 2))] ^= 0xFF  # one of the two CRC bytes
        return kind, bytes(packet)

    # -- the thread --------------------------------------------------------------------------
    def start(self) -> GarbageFlooder:
        if self._thread is not None:
            raise RuntimeError("flooder already started")
        self._thread = threading.Thread(target=self._run, name="garbage-flooder", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            self._t_start_s = time.monotonic()
            end_s = self._t_start_s + self.duration_s
            sent = 0
            while not self._stop.is_set() and sent < self.max_datagrams:
                now = time.monotonic()
                if now >= end_s:
                    break
                due = min(int((now - self._t_start_s) * self.rate_hz) + 1, self.max_datagrams)
                while sent < due:
                    kind, data = self.datagram(sent)
                    try:
                        sock.sendto(data, self.address)
                        self._counts[kind] += 1
                    except OSError:
                        self._counts["send_errors"] += 1
                    sent += 1
                self._stop.wait(0.002)
            self._t_end_s = time.monotonic()

    def join(self, timeout_s: float | None = None) -> FloodCounts:
        """Wait for the flood to end (``duration_s`` or ``max_datagrams``); returns the counts."""
        if self._thread is not None:
            self._thread.join(timeout_s)
        return self.counts

    def stop(self) -> FloodCounts:
        self._stop.set()
        return self.join(5.0)

    @property
    def counts(self) -> FloodCounts:
        c = self._counts
        duration = max(0.0, (self._t_end_s or time.monotonic()) - self._t_start_s) if self._t_start_s else 0.0
        return FloodCounts(c["random_bytes"], c["truncated"], c["bad_crc"], c["send_errors"], duration)

    def __enter__(self) -> GarbageFlooder:
        return self.start()

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()


# ---- the mission with handles -----------------------------------------------------------------
def record_row_counts(db_path: Path) -> dict[str, int]:
    """Rows committed so far in each flight-record table (read-only; works while it is written)."""
    with contextlib.closing(sqlite3.connect(f"file:{db_path}?mode=ro", uri=True, timeout=5.0)) as db:
        return {t: int(db.execute(f"SELECT count(*) FROM {t}").fetchone()[0]) for t in RECORD_TABLES}


@dataclass(frozen=True)
class HealthSample:
    """The payload's health at one instant (``t_s``: seconds since the service started running)."""

    t_s: float
    t_mono_ns: int
    link_connected: bool
    cameras_connected: dict[str, bool]
    frame_sets: int
    degraded_sets: int
    no_state_sets: int
    detected: int
    detection_state: str
    reports_received: int
    gcs_heartbeats: int
    bad_crc: int
    garbage_bytes: int
    truncated: int
    rx_overflows: int
    """Datagrams the kernel dropped before the payload's link read them (its buffer full)."""
    hub_drops: int
    """Datagrams the kernel dropped at the hub (the router) before it could forward them."""
    record_rows: dict[str, int]
    """Rows committed in the flight record (read from the database file)."""


@dataclass
class MissionHandles(MissionParts):
    """The running parts of a mission plus the health samples and autopilot events seen so far."""

    samples: list[HealthSample] = field(default_factory=list)
    autopilot_events: list[AutopilotEvent] = field(default_factory=list)

    @classmethod
    def of(cls, parts: MissionParts) -> MissionHandles:
        return cls(**{f.name: getattr(parts, f.name) for f in fields(MissionParts)})

    def camera(self, modality: Modality) -> FailingCamera:
        cam = next(c for c in self.cameras if c.modality == modality)
        if not isinstance(cam, FailingCamera):
            raise TypeError(f"the {modality.name} camera is not a FailingCamera (fly with fly_with_faults)")
        return cam

    @property
    def session_dir(self) -> Path:
        return self.service.store.session_dir

    def elapsed_s(self) -> float:
        """Seconds since the service started running."""
        return time.monotonic() - self.t_run_mono_s

    async def sleep_until(self, t_s: float) -> None:
        """Sleep until ``t_s`` seconds after the service started running."""
        await asyncio.sleep(max(0.0, t_s - self.elapsed_s()))

    async def sample(self) -> HealthSample:
        """Take (and keep) one :class:`HealthSample` (the database is read in a worker thread)."""
        svc = self.service
        rows = await asyncio.to_thread(record_row_counts, svc.store.db_path)
        src, link = svc.frames.health(), svc.link.health()
        s = HealthSample(
            t_s=self.elapsed_s(), t_mono_ns=time.monotonic_ns(), link_connected=link.connected,
            cameras_connected={c.name: c.connected for c in src.cameras}, frame_sets=src.sets,
            degraded_sets=src.degraded_sets, no_state_sets=src.no_state_sets, detected=svc.pipeline.stats.detected,
            detection_state=svc.control.detection.state.value, reports_received=len(self.gcs.reports),
            gcs_heartbeats=self.gcs.message_counts["HEARTBEAT"], bad_crc=link.bad_crc,
            garbage_bytes=link.garbage_bytes, truncated=link.truncated, rx_overflows=link.rx_overflows,
            hub_drops=self.hub.kernel_drops, record_rows=rows,
        )
        self.samples.append(s)
        return s


@dataclass(frozen=True)
class FaultRun:
    """The outcome of :func:`fly_with_faults`: the mission's metrics, the handles and the samples."""

    metrics: dict[str, Any]
    handles: MissionHandles
    session_db: Path
    run_error: str | None
    """Why ``service.run`` or the fault script ended with an exception (None: it did not)."""

    @property
    def samples(self) -> list[HealthSample]:
        return self.handles.samples


FaultScript = Callable[[MissionHandles], Coroutine[Any, Any, None]]


async def _sample_every(handles: MissionHandles, every_s: float) -> None:
    while True:
        try:
            await handles.sample()
        except sqlite3.Error as exc:  # the writer holding a lock a moment too long: skip this one
            log.warning("health sample skipped: %s", exc)
        await asyncio.sleep(every_s)


async def fly_with_faults(opts: MissionOptions, script: FaultScript | None = None, *,
                          sample_every_s: float = 0.5) -> FaultRun:
    """:func:`sitl.mission.fly` with every camera behind a :class:`FailingCamera`.

    Once the service runs, ``script(handles)`` is started (it injects faults at chosen times)
    and a :class:`HealthSample` is taken every ``sample_every_s``. The mission lasts
    ``opts.duration_s`` from the start of ``service.run``; the outputs are those of ``fly``.
    """
    box: dict[str, MissionHandles] = {}
    script_done = asyncio.Event()

    async def beside_the_mission(parts: MissionParts) -> None:
        handles = box["handles"] = MissionHandles.of(parts)
        parts.service.link.on_autopilot_state(handles.autopilot_events.append)
        sampler = asyncio.create_task(_sample_every(handles, sample_every_s))
        try:
            if script is not None:
                await script(handles)
            script_done.set()
            await sampler
        finally:
            sampler.cancel()

    result = await fly(opts, wrap_camera=FailingCamera, script=beside_the_mission)
    errors = list(result.errors)
    if script is not None and not script_done.is_set() and not errors:
        errors.append("fault script still running when the mission ended")
    return FaultRun(result.metrics, box["handles"], result.session_db, "; ".join(errors) or None)


def short_mission_options(out_dir: Path, hub_port: int, duration_s: float, *, seed: int = 0,
                          **overrides: str) -> MissionOptions:
    """:class:`MissionOptions` for a short CPU run with the shipped SITL detector.

    At most the best 5 boxes of a frame are kept (above the profile's score floor) and one hit
    confirms a track, so reports flow within seconds; the tests check the plumbing and the
    degradation, not accuracy. A dead camera is retried at least once a second. The scripted
    survey flies (detection on from the ground at once), not the scenario's plan.
    ``overrides`` add ``PAYLOAD_SECTION__KEY`` values.
    """
    config = {
        "PAYLOAD_DETECTOR__MAX_DETECTIONS": "5",
        "PAYLOAD_TRACKER__CONFIRM_HITS": "1",
        "PAYLOAD_SENSORS__CAPTURE__RETRY_MAX_S": "1.0",
        **overrides,
    }
    return MissionOptions(out_dir=out_dir, duration_s=duration_s, hub_port=hub_port, seed=seed,
                          progress_every_s=duration_s, config_overrides=config, use_mission_file=False)
