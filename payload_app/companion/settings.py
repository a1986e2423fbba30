"""Settings of the companion health report (``[companion]`` section)."""

from __future__ import annotations

from pydantic import Field

from payload_app.settings_base import Settings

JETSON_GPU_LOAD_FILES = (
    "/sys/devices/gpu.0/load",
    "/sys/devices/platform/gpu.0/load",
    "/sys/devices/platform/bus@0/17000000.gpu/load",
    "/sys/devices/platform/17000000.ga10b/load",
    "/sys/devices/platform/17000000.gv11b/load",
)
"""Where the Jetson kernels publish GPU load in per mille (Nano/TX2, Xavier, Orin)."""


class CompanionSettings(Settings):
    """ONBOARD_COMPUTER_STATUS (id 390) from the supervisor component, and health warnings.

    Temperatures come from Linux thermal zones under ``thermal_root`` (each ``thermal_zone*``
    with ``type`` and ``temp`` in millidegrees C; on a Jetson these are its own CPU/GPU/SoC/
    board zones); GPU load from the first readable ``gpu_load_files`` entry (per mille, Jetson
    sysfs). A missing sensor is sent as the message's "unknown" value, never an error.
    """

    enabled: bool = True
    rate_hz: float = Field(1.0, gt=0, le=10)
    computer_type: int = Field(6, ge=0, le=9)
    """ONBOARD_COMPUTER_STATUS.type: 0 mission computer primary ... 6-9 payload computers."""
    thermal_root: str = "/sys/class/thermal"
    gpu_load_files: tuple[str, ...] = JETSON_GPU_LOAD_FILES
    temperature_warn_c: float = Field(85.0, gt=0, lt=150)
    """A zone at or above this warns (approaching throttling)."""
    trip_margin_c: float = Field(5.0, ge=0, le=50)
    """A zone within this of its own ``passive`` trip point (where the kernel throttles) warns too."""
    storage_warn_free_mib: float = Field(1024.0, ge=0)
    """The state directory's file system with less free space than this warns."""
    storage_warn_free_fraction: float = Field(0.05, ge=0, lt=1)
    """... or with less than this fraction free."""
    warn_repeat_s: float = Field(60.0, ge=1, le=3600)
    """The same warning (storage, temperature) is repeated at most this often while it lasts."""
