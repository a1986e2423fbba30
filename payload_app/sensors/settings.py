"""Settings of the trigger, the three cameras, assembly and recording (``[sensors]`` section)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from payload_app.settings_base import Settings


class TriggerSettings(Settings):
    """When frame sets are taken.

    ``time``: every ``1 / rate_hz`` seconds. ``distance``: every ``distance_m`` metres of
    horizontal travel (positions supplied by the caller). ``command``: only on capture commands
    (``start_capture``); commands also work in the other modes and then take precedence.
    """

    mode: Literal["time", "distance", "command"] = "time"
    rate_hz: float = Field(30.0, gt=0, le=120)
    distance_m: float = Field(10.0, gt=0)
    min_interval_ms: float = Field(20.0, ge=0, le=10_000)
    """Distance and command triggers closer than this to the previous trigger are deferred."""
    stall_resync_periods: float = Field(3.0, ge=1.0, le=100.0)
    """A loop stall longer than this many periods re-anchors the schedule (no burst of triggers)."""


class OpenCVCameraSettings(Settings):
    """An OpenCV ``VideoCapture`` camera (V4L2 device or a video file).

    ``device``: ``/dev/videoN``, a bare index ``"N"``, a file path or image pattern (tests,
    replay), or ``gst:PIPELINE`` (GStreamer, e.g. Jetson CSI cameras).
    ``fourcc``: pixel format to request (``MJPG``, ``YUYV``, ``Y16``); empty keeps the driver's.
    ``y16``: raw 16-bit thermal counts (``CAP_PROP_CONVERT_RGB = 0``); the AGC maps them to 8 bits.
    """

    device: str = ""
    width_px: int | None = Field(None, gt=0, le=8192)
    height_px: int | None = Field(None, gt=0, le=8192)
    fps: float | None = Field(None, gt=0, le=240)
    fourcc: str = Field("", max_length=4)
    y16: bool = False
    buffer_frames: int = Field(1, ge=1, le=16)


class EventCameraSettings(Settings):
    """A Prophesee-style EVT 3.0 event source and its binning to a polarity frame.

    ``device``: a ``.raw`` recording, a FIFO or a character device streaming EVT 3.0 words.
    ``clock``: ``arrival`` maps sensor microseconds to local time by the earliest arrival seen
    (live streams); ``replay`` puts the first event at the first trigger (recordings); ``auto``
    picks ``replay`` for a regular file and ``arrival`` for a FIFO, pipe or device.
    """

    device: str = ""
    window_ms: float = Field(33.3, gt=0, le=1000)
    clock: Literal["auto", "arrival", "replay"] = "auto"
    sensor_width_px: int = Field(640, gt=0, le=4096)
    sensor_height_px: int = Field(480, gt=0, le=4096)
    chunk_bytes: int = Field(65536, ge=512, le=64 * 1024 * 1024)
    read_timeout_ms: float = Field(100.0, gt=0, le=10_000)
    normalize_percentile: float = Field(99.0, gt=0, le=100)
    """Per-window scale: this percentile of |ON - OFF| over active pixels maps to full swing."""


class NetworkCameraSettings(Settings):
    """Network cameras speaking RFP/1 (``source = "network"``; protocol in :mod:`payload_app.sensors.rfp`).

    Each ``*_url`` is ``tcp:HOST:PORT`` or ``unix:/PATH``; an empty one leaves that camera out.
    Each ``read`` fires the camera's trigger line and waits ``frame_timeout_ms`` for its frame;
    exposure times come from the camera's own clock, mapped by a two-way exchange at
    ``clock_rate_hz``.
    """

    rgb_url: str = ""
    thermal_url: str = ""
    event_url: str = ""
    connect_timeout_ms: float = Field(2000.0, gt=0, le=60_000)
    frame_timeout_ms: float = Field(1000.0, gt=0, le=10_000)
    clock_rate_hz: float = Field(10.0, gt=0, le=1000)

    @model_validator(mode="after")
    def _urls(self) -> NetworkCameraSettings:
        for key in ("rgb_url", "thermal_url", "event_url"):
            url = getattr(self, key)
            if url and not (url.startswith("unix:/") or (url.startswith("tcp:") and url.rpartition(":")[2].isdigit())):
                raise ValueError(f"{key} {url!r}: allowed forms tcp:HOST:PORT, unix:/PATH")
        return self


class AgcSettings(Settings):
    """Histogram (percentile) AGC from 16-bit thermal counts to 8 bits, like FLIR's linear AGC."""

    low_percentile: float = Field(1.0, ge=0, lt=50)
    high_percentile: float = Field(99.0, gt=50, le=100)
    min_span_counts: float = Field(64.0, gt=0)
    """Smallest count range stretched to 0..255 (keeps a uniform scene from amplifying noise)."""
    smoothing: float = Field(0.2, gt=0, le=1)
    """EMA weight of the newest frame's limits (1 = no temporal smoothing)."""
    washout_span_counts: float = Field(0.0, ge=0, le=65535)
    """A frame whose scene span (counts between the two percentiles) is under this is washed out
    (rain, fog, a lens cap, a core at crossover with nothing warm in view): its pixels stay in the
    frame set (and the record) but its bit is cleared, so the detector masks it like a lost camera
    and runs on RGB and events, an input its modality dropout trained it for, instead of on a
    stretched image of the core's own non-uniformity. Counts are the core's units (centi-kelvin
    Y16: 300 = 3 K, as in config/sitl.toml); 0: never."""


class CaptureSettings(Settings):
    """Frame-set collection: how long to wait for each camera, and reconnect backoff."""

    frame_timeout_ms: float = Field(80.0, gt=0, le=5000)
    """After the trigger, a frame set is assembled with whatever arrived within this time."""
    retry_initial_s: float = Field(0.5, gt=0, le=60)
    retry_max_s: float = Field(10.0, gt=0, le=600)
    pending_sets: int = Field(4, ge=1, le=64)
    """Frame sets in collection at once; beyond this the oldest is dropped (counted)."""
    frame_time: Literal["trigger", "exposure"] = "trigger"
    """The instant a frame set's pose and time stamps (``t_mono_ns``, ``t_boot_ms``, ``t_unix_s``)
    belong to: the trigger, or the mean exposure mid-time the RGB and thermal cameras stamped
    (cameras with their own clock; latencies are then counted from the exposure)."""
    align_event_window: bool = True
    """Centre each event window on the instant the RGB and thermal images show: their own exposure
    stamps for that trigger where they have arrived before the window is cut, otherwise the trigger
    plus the median lag of their exposures behind their triggers over the last ``ALIGN_SETS`` frame
    sets (:class:`~payload_app.sensors.camera.WindowedCamera`); False: on the trigger."""

    @model_validator(mode="after")
    def _backoff_order(self) -> CaptureSettings:
        if self.retry_max_s < self.retry_initial_s:
            raise ValueError(f"retry_max_s ({self.retry_max_s}) must be >= retry_initial_s ({self.retry_initial_s})")
        return self


class RecordSettings(Settings):
    """Optional recording of frame sets in the paper's dataset layout plus ``frames.jsonl``."""

    enabled: bool = False
    dir: str = "out/recordings"
    min_free_mb: float = Field(500.0, ge=0)
    queue_frames: int = Field(16, ge=1, le=1024)


class SensorSettings(Settings):
    """The ``[sensors]`` section.

    ``source``: ``opencv`` (default: V4L2 RGB and thermal plus the EVT 3.0 event device),
    ``replay`` (``replay_dir``: a recorded session or the paper's dataset directory with
    ``images/*.npy``), ``network`` (RFP/1 cameras, ``[sensors.network]``; the SITL profile names
    them) or ``synthetic`` (SITL world cameras, supplied by the in-process simulator).
    """

    source: Literal["opencv", "replay", "synthetic", "network"] = "opencv"
    calibration_file: str = "config/calibration/sitl.toml"
    replay_dir: str = ""
    replay_loop: bool = False
    trigger: TriggerSettings = Field(default_factory=TriggerSettings)
    rgb: OpenCVCameraSettings = Field(default_factory=OpenCVCameraSettings)
    thermal: OpenCVCameraSettings = Field(default_factory=lambda: OpenCVCameraSettings(y16=True))
    event: EventCameraSettings = Field(default_factory=EventCameraSettings)
    network: NetworkCameraSettings = Field(default_factory=NetworkCameraSettings)
    agc: AgcSettings = Field(default_factory=AgcSettings)
    capture: CaptureSettings = Field(default_factory=CaptureSettings)
    record: RecordSettings = Field(default_factory=RecordSettings)

    @model_validator(mode="after")
    def _replay_needs_dir(self) -> SensorSettings:
        if self.source == "replay" and not self.replay_dir:
            raise ValueError("source = 'replay' needs replay_dir (a session or dataset directory)")
        return self
