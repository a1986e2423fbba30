"""Settings of the MAVLink link, time sync and telemetry history."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationInfo, field_validator

from payload_app.mavlink.peer_filter import parse_network
from payload_app.settings_base import Settings


class LinkSettings(Settings):
    """MAVLink connection. ``url``: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
    or a serial device (``/dev/ttyTHS1`` or ``serial:/dev/ttyTHS1[:BAUD]``) with ``baud``."""

    url: str = "udpout:127.0.0.1:14550"
    baud: int = Field(921600, gt=0)
    dialect: str = "payload_app"
    """pymavlink dialect: ``payload_app`` (private: common + PAYLOAD_*) or a bundled one."""
    default_system_id: int = Field(1, ge=1, le=255)
    """System id we send with until the autopilot's is known (then we use the autopilot's)."""
    autopilot_system_id: int = Field(0, ge=0, le=255)
    """Only accept this autopilot system id; 0 = the first autopilot heartbeat seen."""
    autopilot_component_id: int = Field(1, ge=1, le=255)
    supervisor_component_id: int = Field(191, ge=1, le=255)
    camera_component_ids: tuple[int, ...] = (100, 101, 102)
    heartbeat_hz: float = Field(1.0, gt=0, le=10)
    autopilot_timeout_s: float = Field(3.0, gt=0)
    reboot_backstep_ms: float = Field(500.0, ge=0)
    """A step back of more than this in an autopilot ``time_boot_ms`` means it rebooted."""
    tx_queue_size: int = Field(512, ge=1)
    tx_overflow: Literal["drop_oldest", "reject_new"] = "drop_oldest"
    tx_buffer_max_bytes: int = Field(256 * 1024, ge=1024, le=64 * 1024 * 1024)
    """Most bytes left waiting in the OS-side send buffer (a TCP peer that stops reading, a full UDP
    socket) or, on a serial link, for its writer thread (capped at one second of line time,
    ``baud / 10`` bytes); packets beyond it are dropped and counted in ``tx_dropped``."""
    rx_buffer_bytes: int = Field(4 * 1024 * 1024, ge=64 * 1024, le=256 * 1024 * 1024)
    """UDP only: the socket receive buffer asked of the kernel (granted up to its
    ``net.core.rmem_max``); datagrams arriving while it is full are dropped by the kernel and
    counted in ``rx_overflows``. 4 MiB holds seconds of a 1,000-datagram/s flood."""
    allowed_peers: tuple[str, ...] = ()
    """``udpin`` only: networks (CIDR, e.g. ``127.0.0.0/8``, ``192.168.1.10``) whose datagrams are
    read; others are dropped unparsed. Empty: any sender (the reply address still moves only on a
    packet that parsed and, with signing on, verified)."""
    command_timeout_s: float = Field(1.0, gt=0)
    command_retries: int = Field(3, ge=0, le=20)
    signing_key_file: Path | None = None
    """32-byte MAVLink 2 signing key (raw or 64 hex digits); unset = no signing."""
    signing_link_id: int = Field(0, ge=0, le=255)
    tlog_file: Path | None = None
    """Record all traffic in pymavlink tlog format; unset = no tlog."""
    tlog_max_bytes: int = Field(64 * 1024 * 1024, ge=64 * 1024)
    """Largest size of one tlog file; the file is rotated before it would grow past this."""
    tlog_keep_files: int = Field(4, ge=1, le=100)
    """Rotated tlog files kept (``link.tlog.1`` newest ... ``link.tlog.N``), besides the current one."""
    message_rates_hz: dict[str, float] = Field(
        default_factory=lambda: {
            "ATTITUDE_QUATERNION": 50.0,
            "ATTITUDE": 50.0,
            "GLOBAL_POSITION_INT": 10.0,
            "SYSTEM_TIME": 1.0,
            "GIMBAL_DEVICE_ATTITUDE_STATUS": 20.0,
            "DISTANCE_SENSOR": 10.0,
        }
    )
    """Message rates asked of the autopilot (MAV_CMD_SET_MESSAGE_INTERVAL); 0 disables a message."""

    @field_validator("url")
    @classmethod
    def _check_url(cls, value: str, info: ValidationInfo) -> str:
        from payload_app.mavlink.urls import parse_url

        parse_url(value, default_baud=info.data.get("baud", 921600))  # ValueError names the allowed forms
        return value

    @field_validator("camera_component_ids")
    @classmethod
    def _check_components(cls, value: tuple[int, ...], info: ValidationInfo) -> tuple[int, ...]:
        bad = [c for c in value if not 1 <= c <= 255]
        if bad:
            raise ValueError(f"component ids must be 1..255, got {bad}")
        if len(set(value)) != len(value):
            raise ValueError(f"camera component ids must be distinct, got {list(value)}")
        supervisor = info.data.get("supervisor_component_id")
        if supervisor in value:
            raise ValueError(f"supervisor_component_id {supervisor} is also a camera component id")
        return value

    @field_validator("signing_key_file")
    @classmethod
    def _check_key_file(cls, value: Path | None) -> Path | None:
        if value is not None:
            from payload_app.mavlink.signing import read_key_file

            read_key_file(value)  # ValueError: missing, unreadable or not 32 bytes / 64 hex digits
        return value

    @field_validator("allowed_peers")
    @classmethod
    def _check_peers(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(str(parse_network(v)) for v in value)

    @field_validator("message_rates_hz")
    @classmethod
    def _check_rates(cls, value: dict[str, float], info: ValidationInfo) -> dict[str, float]:
        bad = {k: v for k, v in value.items() if not 0 <= v <= 1000}
        if bad:
            raise ValueError(f"message rates must be 0..1000 Hz (0 disables), got {bad}")
        dialect_name = info.data.get("dialect")
        if value and dialect_name is not None:
            from payload_app.mavlink.dialect import load_dialect

            dialect = load_dialect(dialect_name)
            unknown = sorted(k for k in value
                             if not isinstance(getattr(dialect, f"MAVLINK_MSG_ID_{k.upper()}", None), int))
            if unknown:
                raise ValueError(f"unknown message name(s) {unknown} in dialect {dialect_name!r}")
        return value

    @field_validator("dialect")
    @classmethod
    def _check_dialect(cls, value: str) -> str:
        from payload_app.mavlink.dialect import DialectError, load_dialect

        try:
            load_dialect(value)  # ValueError: unknown name (lists the available ones); cached per process
        except DialectError as exc:
            raise ValueError(str(exc)) from None
        return value


class TimeSyncSettings(Settings):
    """TIMESYNC exchange and filter (PX4's scheme)."""

    rate_hz: float = Field(10.0, gt=0, le=100)
    max_rtt_ms: float = Field(10.0, gt=0)
    alpha_gain_initial: float = Field(0.05, gt=0, le=1)
    alpha_gain_final: float = Field(0.003, gt=0, le=1)
    beta_gain_initial: float = Field(0.05, gt=0, le=1)
    beta_gain_final: float = Field(0.003, gt=0, le=1)
    convergence_window: int = Field(250, ge=1)
    max_consecutive_high_deviation: int = Field(5, ge=1)
    max_deviation_ms: float = Field(100.0, gt=0)
    request_timeout_s: float = Field(1.0, gt=0)
    """Outstanding requests older than this are forgotten (their replies are ignored)."""


class TelemetrySettings(Settings):
    """Telemetry history and interpolation bounds."""

    history_s: float = Field(30.0, gt=0)
    stale_after_ms: float = Field(500.0, gt=0)
    max_extrapolation_ms: float = Field(100.0, ge=0)
    reboot_backstep_ms: float = Field(500.0, ge=0)
    """A step back of more than this in ``time_boot_ms`` clears the histories (autopilot reboot)."""
