"""Settings of mission control: camera protocol, commands, parameters."""

from __future__ import annotations

from pydantic import Field

from payload_app.settings_base import Settings


class CameraIdentity(Settings):
    """What one camera component (MAVLink compid 100-102) says about itself in CAMERA_INFORMATION."""

    component_id: int = Field(ge=100, le=105)
    model_name: str = Field(max_length=32)
    vendor_name: str = Field("payload_app", max_length=32)
    # NaN = unknown (CAMERA_INFORMATION sends NaN for what the camera does not know).
    focal_length_mm: float = Field(float("nan"), allow_inf_nan=True)
    sensor_size_h_mm: float = Field(float("nan"), allow_inf_nan=True)
    sensor_size_v_mm: float = Field(float("nan"), allow_inf_nan=True)
    resolution_h_px: int = Field(391, ge=0, le=65535)
    resolution_v_px: int = Field(301, ge=0, le=65535)


def _default_cameras() -> tuple[CameraIdentity, ...]:
    return (
        CameraIdentity(component_id=100, model_name="RGB"),
        CameraIdentity(component_id=101, model_name="Thermal LWIR"),
        CameraIdentity(component_id=102, model_name="Event"),
    )


class ControlSettings(Settings):
    """Mission control: camera protocol on the camera components, commands and parameters on the
    supervisor component (``[link] supervisor_component_id``).

    Each ground-station parameter takes its default from the one section that owns the value
    (:func:`payload_app.control.parameters.payload_parameters`): ``DET_ENABLE`` from
    ``detection_enabled_at_start`` here, ``DET_MIN_CONF`` from ``[detector] score_threshold``,
    ``TRK_CONFIRM_HITS`` from ``[tracker] confirm_hits``, ``RPT_RATE_HZ`` and ``ADSB_MIRROR``
    from ``[report]``. Once a ground station sets a parameter, its value persists in the state
    directory and wins over the configured default at the next start.
    """

    detection_enabled_at_start: bool = False
    cameras: tuple[CameraIdentity, ...] = Field(default_factory=_default_cameras, min_length=1, max_length=6)
    """Camera components; they all drive the one synchronized trigger."""
    firmware_version: int = Field(0x00010000, ge=0)
    """CAMERA_INFORMATION ``firmware_version`` (0xDDCCBBAA: AA major, BB minor...)."""
    parameters_file: str = Field("parameters.json", min_length=1)
    """File name of the persisted parameters inside the service state directory."""
    statustext_min_interval_s: float = Field(1.0, ge=1.0, le=60)
    """STATUSTEXT is queued and sent at most once per this interval (never faster than 1 Hz)."""
    statustext_queue_size: int = Field(64, ge=1, le=10_000)
    """Queued STATUSTEXT beyond this are dropped oldest-first and counted."""
    min_capture_interval_s: float = Field(0.1, gt=0, le=60)
    """IMAGE_START_CAPTURE with a shorter interval is refused (DENIED)."""
    max_message_interval_hz: float = Field(20.0, gt=0, le=100)
    """SET_MESSAGE_INTERVAL faster than this is refused (DENIED)."""
