"""Building the sensor stage from ``[sensors]`` settings (used by the composition root).

``source = "opencv"``: V4L2 RGB and thermal (:class:`OpenCVCamera`) plus the EVT 3.0 event
device (:class:`EventCamera`); a camera whose ``device`` is empty is left out (its channels
stay zero, frame sets are degraded). ``source = "replay"``: the three cameras of a
:class:`DatasetReplay` with an identity calibration. ``source = "synthetic"``: the caller
passes the SITL world's cameras (``cameras=``); this package does not import the simulator.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from payload_app.sensors.agc import ThermalAgc
from payload_app.sensors.assemble import Assembler
from payload_app.sensors.calibration import RigCalibration, identity_rig, load_calibration
from payload_app.sensors.camera import Camera
from payload_app.sensors.clock import ClockMapper
from payload_app.sensors.event_camera import EventCamera
from payload_app.sensors.frame_recorder import FrameRecorder
from payload_app.sensors.opencv_camera import OpenCVCamera
from payload_app.sensors.replay import DatasetReplay
from payload_app.sensors.rfp_camera import RfpEventCamera, RfpFrameCamera
from payload_app.sensors.settings import SensorSettings
from payload_app.sensors.source import FrameSource, StateAt
from payload_app.sensors.trigger import TriggerScheduler
from payload_app.types import Modality


def _latency_ns(rig: RigCalibration, modality: Modality) -> int:
    cal = rig.for_modality(modality)
    return cal.latency_ns if cal is not None else 0


def build_cameras(settings: SensorSettings, rig: RigCalibration) -> list[Camera]:
    """The cameras ``settings.source`` names (``opencv`` or ``replay``); see the module doc."""
    if settings.source == "replay":
        return list(DatasetReplay(settings.replay_dir, loop=settings.replay_loop).cameras())
    if settings.source == "opencv":
        cams: list[Camera] = []
        if settings.rgb.device:
            cams.append(OpenCVCamera(settings.rgb, Modality.RGB, latency_ns=_latency_ns(rig, Modality.RGB)))
        if settings.thermal.device:
            lat = _latency_ns(rig, Modality.THERMAL)
            cams.append(OpenCVCamera(settings.thermal, Modality.THERMAL, latency_ns=lat))
        if settings.event.device:
            cams.append(EventCamera(settings.event, latency_ns=_latency_ns(rig, Modality.EVENT)))
        if not cams:
            raise ValueError("sensors.source = 'opencv' but no camera has a device (sensors.rgb.device, ...)")
        return cams
    if settings.source == "network":
        net = settings.network
        cams = []
        if net.rgb_url:
            cams.append(RfpFrameCamera(net.rgb_url, Modality.RGB, net))
        if net.thermal_url:
            cams.append(RfpFrameCamera(net.thermal_url, Modality.THERMAL, net))
        if net.event_url:
            cams.append(RfpEventCamera(net.event_url, net, settings.event))
        if not cams:
            raise ValueError("sensors.source = 'network' but no camera has a URL (sensors.network.rgb_url, ...)")
        return cams
    raise ValueError("sensors.source = 'synthetic': pass the SITL world's cameras to build_frame_source(cameras=...)")


def load_rig(settings: SensorSettings, base_dir: str | Path = ".") -> RigCalibration:
    """The calibration for ``settings`` (identity for replay); :class:`CalibrationError` if invalid."""
    if settings.source == "replay":
        return identity_rig()
    path = Path(settings.calibration_file)
    return load_calibration(path if path.is_absolute() else Path(base_dir) / path)


def build_frame_source(
    settings: SensorSettings,
    *,
    clock: ClockMapper | None = None,
    cameras: Sequence[Camera] | None = None,
    rig: RigCalibration | None = None,
    state_at: StateAt | None = None,
    session_dir: str | Path | None = None,
) -> FrameSource:
    """Trigger + cameras + assembly as one :class:`FrameSource` (enter it with ``async with``).

    ``clock`` is the autopilot time mapper (``TimeSync``); ``state_at(t_boot_ms)`` the telemetry
    interpolation for each frame set's pose; ``cameras``/``rig`` override what the settings name.
    With ``record.enabled`` frame sets are recorded into ``session_dir`` (default ``record.dir``).
    """
    rig = rig if rig is not None else load_rig(settings)
    cams = list(cameras) if cameras is not None else build_cameras(settings, rig)
    trigger = TriggerScheduler(settings.trigger, clock)
    assembler = Assembler(rig, ThermalAgc(settings.agc))
    recorder = build_frame_recorder(settings, session_dir)
    return FrameSource(cams, trigger, assembler, settings.capture, state_at=state_at, recorder=recorder)


def build_frame_recorder(settings: SensorSettings, session_dir: str | Path | None = None) -> FrameRecorder | None:
    """A :class:`FrameRecorder` (started by the frame source) when ``record.enabled``, else None."""
    if not settings.record.enabled:
        return None
    return FrameRecorder(settings.record, session_dir if session_dir is not None else settings.record.dir)
