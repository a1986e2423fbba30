"""Telemetry stream scheduling: one interval per message id, changed by SET_MESSAGE_INTERVAL."""

from __future__ import annotations

from dataclasses import dataclass

from sitl.autopilot.mavlink_common import mavlink
from sitl.scenario import TelemetryRatesSettings

STREAMED_IDS: dict[str, int] = {
    "heartbeat_hz": mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    "attitude_hz": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "attitude_quaternion_hz": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "global_position_int_hz": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "system_time_hz": mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
}
"""Scenario rate key -> MAVLink message id of the streams the stub sends."""


@dataclass
class _Stream:
    interval_ns: int | None  # None: off
    next_due_ns: int


class StreamScheduler:
    """Which streamed messages are due; intervals follow MAV_CMD_SET_MESSAGE_INTERVAL semantics
    (``interval_us`` -1: off, 0: back to the default, > 0: that interval)."""

    def __init__(self, rates: TelemetryRatesSettings, now_mono_ns: int) -> None:
        self._defaults = {
            msg_id: (None if getattr(rates, key) == 0 else round(1e9 / getattr(rates, key)))
            for key, msg_id in STREAMED_IDS.items()
        }
        self._streams: dict[int, _Stream] = {}
        self.reset(now_mono_ns)

    def reset(self, now_mono_ns: int) -> None:
        """Back to the scenario's default rates (as after a reboot), all due now."""
        self._streams = {m: _Stream(iv, now_mono_ns) for m, iv in self._defaults.items()}

    def handles(self, msg_id: int) -> bool:
        return msg_id in self._streams

    def set_interval(self, msg_id: int, interval_us: float, now_mono_ns: int) -> None:
        """Apply SET_MESSAGE_INTERVAL; KeyError for a message the stub does not stream,
        ValueError for an interval below -1."""
        stream = self._streams[msg_id]
        if interval_us < -1:
            raise ValueError(f"interval_us={interval_us}: allowed -1 (off), 0 (default) or > 0")
        if interval_us == -1:
            stream.interval_ns = None
        elif interval_us == 0:
            stream.interval_ns = self._defaults[msg_id]
        else:
            stream.interval_ns = round(interval_us * 1e3)
        stream.next_due_ns = now_mono_ns

    def interval_us(self, msg_id: int) -> int:
        """Current interval as MESSAGE_INTERVAL reports it: -1 off, 0 not streamed here."""
        stream = self._streams.get(msg_id)
        if stream is None:
            return 0
        return -1 if stream.interval_ns is None else round(stream.interval_ns / 1e3)

    def pop_due(self, now_mono_ns: int) -> list[int]:
        """Ids due now; each is rescheduled one interval later (skipping missed slots)."""
        due: list[int] = []
        for msg_id, s in self._streams.items():
            if s.interval_ns is None or s.next_due_ns > now_mono_ns:
                continue
            due.append(msg_id)
            s.next_due_ns += s.interval_ns
            if s.next_due_ns <= now_mono_ns:  # fell behind: do not burst to catch up
                s.next_due_ns = now_mono_ns + s.interval_ns
        return due

    @property
    def next_due_mono_ns(self) -> int | None:
        times = [s.next_due_ns for s in self._streams.values() if s.interval_ns is not None]
        return min(times) if times else None
