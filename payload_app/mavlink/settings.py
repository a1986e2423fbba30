"""Settings of the MAVLink link, time sync and telemetry history."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from payload_app.settings_base import Settings


class LinkSettings(Settings):
    """MAVLink connection. ``url``: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
    or a serial device path (``/dev/ttyTHS1``) with ``baud``."""

    url: str = "udpout:127.0.0.1:14550"
    baud: int = Field(921600, gt=0)
    dialect: str = "common"
    supervisor_component_id: int = Field(191, ge=1, le=255)
    camera_component_ids: tuple[int, ...] = (100, 101, 102)
    heartbeat_hz: float = Field(1.0, gt=0, le=10)
    autopilot_timeout_s: float = Field(3.0, gt=0)
    tx_queue_size: int = Field(512, ge=1)
    signing_key_file: Path | None = None
    tlog_file: Path | None = None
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


class TimeSyncSettings(Settings):
    """TIMESYNC exchange and filter (PX4's scheme)."""

    rate_hz: float = Field(10.0, gt=0, le=100)
    max_rtt_ms: float = Field(10.0, gt=0)
    alpha_gain_initial: float = Field(0.05, gt=0, le=1)
    alpha_gain_final: float = Field(0.003, gt=0, le=1)
    convergence_window: int = Field(250, ge=1)
    max_consecutive_high_deviation: int = Field(5, ge=1)
    max_deviation_ms: float = Field(100.0, gt=0)


class TelemetrySettings(Settings):
    """Telemetry history and interpolation bounds."""

    history_s: float = Field(30.0, gt=0)
    stale_after_ms: float = Field(500.0, gt=0)
    max_extrapolation_ms: float = Field(100.0, ge=0)
