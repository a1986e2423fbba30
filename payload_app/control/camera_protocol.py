"""The MAVLink camera protocol for one camera component (compid 100-102).

Answers what QGroundControl and MAVSDK ask a camera: REQUEST_MESSAGE (512) and the legacy
request commands (521/522/525/527) with COMMAND_ACK then the message; IMAGE_START/STOP_CAPTURE
(single, interval, count); VIDEO_START/STOP_CAPTURE (continuous detection); DO_DIGICAM_CONTROL
with param5 = 1 (how ArduPilot missions trigger a MAVLink camera); DO_SET_CAM_TRIGG_DIST (a frame set
every param1 metres flown, 0 stops; param3 = 1 also one now); SET_CAMERA_MODE; and, when a
:class:`~payload_app.control.protocols.TrackSelection` is given, CAMERA_TRACK_POINT /
CAMERA_TRACK_RECTANGLE / CAMERA_STOP_TRACKING (the operator picks the primary track on video).
Times in messages are ``time_boot_ms`` of this process (ms since control started).
"""

from __future__ import annotations

import logging
import math
import shutil
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

from payload_app.control.capture_state import CAMERA_MODE_IMAGE, CAMERA_MODE_VIDEO, CaptureState
from payload_app.control.commands import (
    BadParam,
    Cmd,
    CommandReply,
    CommandRequest,
    MavResult,
    denied,
    finite,
    unit,
    whole,
)
from payload_app.control.protocols import TrackSelection
from payload_app.control.settings import CameraIdentity, ControlSettings

log = logging.getLogger(__name__)

MSG_CAMERA_INFORMATION = 259
MSG_CAMERA_SETTINGS = 260
MSG_STORAGE_INFORMATION = 261
MSG_CAMERA_CAPTURE_STATUS = 262

_LEGACY_REQUESTS = {
    Cmd.REQUEST_CAMERA_INFORMATION: MSG_CAMERA_INFORMATION,
    Cmd.REQUEST_CAMERA_SETTINGS: MSG_CAMERA_SETTINGS,
    Cmd.REQUEST_STORAGE_INFORMATION: MSG_STORAGE_INFORMATION,
    Cmd.REQUEST_CAMERA_CAPTURE_STATUS: MSG_CAMERA_CAPTURE_STATUS,
}


def _fixed_bytes(text: str, size: int) -> list[int]:
    data = text.encode("utf-8")[:size]
    return list(data) + [0] * (size - len(data))


class CameraComponent:
    """Camera-protocol handler of one camera component; all components share one ``capture``.

    ``video_interval_s`` is the trigger period of continuous capture; ``on_video`` is told when
    continuous capture (and with it continuous detection) starts (True) or stops (False).
    """

    def __init__(
        self, identity: CameraIdentity, dialect: ModuleType, settings: ControlSettings, capture: CaptureState,
        *, boot_ms: Callable[[], int], storage_dir: Path, video_interval_s: float = 0.2,
        on_video: Callable[[bool], None] | None = None, tracking: TrackSelection | None = None,
    ) -> None:
        self.identity = identity
        self.component_id = identity.component_id
        self._d = dialect
        self._settings = settings
        self._capture = capture
        self._boot_ms = boot_ms
        self._storage_dir = storage_dir
        self._video_interval_s = video_interval_s
        self._on_video = on_video
        self._tracking = tracking

    # ---- messages ---------------------------------------------------------------------------
    def message(self, message_id: int) -> Any | None:
        """The message with id ``message_id`` this camera can send now, or None if unsupported."""
        d = self._d
        if message_id == MSG_CAMERA_INFORMATION:
            ident = self.identity
            flags = (d.CAMERA_CAP_FLAGS_CAPTURE_IMAGE | d.CAMERA_CAP_FLAGS_CAPTURE_VIDEO
                     | d.CAMERA_CAP_FLAGS_CAN_CAPTURE_IMAGE_IN_VIDEO_MODE
                     | d.CAMERA_CAP_FLAGS_CAN_CAPTURE_VIDEO_IN_IMAGE_MODE
                     | d.CAMERA_CAP_FLAGS_HAS_TRACKING_GEO_STATUS)
            if self._tracking is not None:
                flags |= d.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT | d.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
            return d.MAVLink_camera_information_message(
                time_boot_ms=self._boot_ms(), vendor_name=_fixed_bytes(ident.vendor_name, 32),
                model_name=_fixed_bytes(ident.model_name, 32), firmware_version=self._settings.firmware_version,
                focal_length=ident.focal_length_mm, sensor_size_h=ident.sensor_size_h_mm,
                sensor_size_v=ident.sensor_size_v_mm, resolution_h=ident.resolution_h_px,
                resolution_v=ident.resolution_v_px, lens_id=0, flags=flags, cam_definition_version=0,
                cam_definition_uri=b"", gimbal_device_id=0, camera_device_id=0,
            )
        if message_id == MSG_CAMERA_SETTINGS:
            return d.MAVLink_camera_settings_message(
                time_boot_ms=self._boot_ms(), mode_id=self._capture.mode, zoomLevel=math.nan,
                focusLevel=math.nan, camera_device_id=0,
            )
        if message_id == MSG_STORAGE_INFORMATION:
            total_mib, used_mib, free_mib = self._storage_mib()
            return d.MAVLink_storage_information_message(
                time_boot_ms=self._boot_ms(), storage_id=1, storage_count=1,
                status=d.STORAGE_STATUS_READY if total_mib > 0 else d.STORAGE_STATUS_NOT_SUPPORTED,
                total_capacity=total_mib, used_capacity=used_mib, available_capacity=free_mib,
                read_speed=math.nan, write_speed=math.nan, type=d.STORAGE_TYPE_OTHER,
                name=b"flight record", storage_usage=1,
            )
        if message_id == MSG_CAMERA_CAPTURE_STATUS:
            c = self._capture
            return d.MAVLink_camera_capture_status_message(
                time_boot_ms=self._boot_ms(), image_status=c.image_status, video_status=c.video_status,
                image_interval=c.image_interval_s, recording_time_ms=c.recording_time_ms,
                available_capacity=self._storage_mib()[2], image_count=c.image_count, camera_device_id=0,
            )
        return None

    def _storage_mib(self) -> tuple[float, float, float]:
        try:
            usage = shutil.disk_usage(self._storage_dir)
        except OSError:
            return (0.0, 0.0, 0.0)
        mib = 1024.0 * 1024.0
        return (usage.total / mib, usage.used / mib, usage.free / mib)

    # ---- commands ---------------------------------------------------------------------------
    HANDLED = frozenset({
        Cmd.REQUEST_MESSAGE, *_LEGACY_REQUESTS, Cmd.IMAGE_START_CAPTURE, Cmd.IMAGE_STOP_CAPTURE,
        Cmd.VIDEO_START_CAPTURE, Cmd.VIDEO_STOP_CAPTURE, Cmd.DO_DIGICAM_CONTROL, Cmd.DO_SET_CAM_TRIGG_DIST,
        Cmd.SET_CAMERA_MODE,
        Cmd.CAMERA_TRACK_POINT, Cmd.CAMERA_TRACK_RECTANGLE, Cmd.CAMERA_STOP_TRACKING,
    })

    def handle(self, req: CommandRequest) -> CommandReply:
        """Reply to one command addressed to this camera (never raises for bad parameters)."""
        try:
            return self._dispatch(req)
        except BadParam as exc:
            return denied(str(exc))
        except ValueError as exc:  # the capture controller refused the request
            return denied(f"capture refused: {exc}")
        except Exception as exc:
            log.exception("camera %d: command %d failed", self.component_id, req.command)
            return CommandReply(MavResult.FAILED, reason=f"{type(exc).__name__}: {exc}")

    def _dispatch(self, req: CommandRequest) -> CommandReply:
        cmd = req.command
        if cmd == Cmd.REQUEST_MESSAGE:
            return self._reply_with(whole(req, 1, "message id", 0, 2**24))
        if cmd in _LEGACY_REQUESTS:
            if cmd == Cmd.REQUEST_CAMERA_INFORMATION and finite(req, 1, "request") == 0:
                return CommandReply(MavResult.ACCEPTED)  # "0: no action"
            return self._reply_with(_LEGACY_REQUESTS[Cmd(cmd)])
        if cmd == Cmd.IMAGE_START_CAPTURE:
            return self._image_start(finite(req, 2, "interval s"), whole(req, 3, "total images", 0, 2**31 - 1))
        if cmd == Cmd.IMAGE_STOP_CAPTURE:
            self._capture.stop_images()
            return CommandReply(MavResult.ACCEPTED)
        if cmd == Cmd.DO_DIGICAM_CONTROL:
            shoot = finite(req, 5, "shoot")
            if shoot == 1:
                return self._image_start(0.0, 1)
            return CommandReply(MavResult.ACCEPTED, reason="no shot requested (param5 != 1)")
        if cmd == Cmd.DO_SET_CAM_TRIGG_DIST:
            if not self._capture.distance_capable:
                return CommandReply(MavResult.UNSUPPORTED, reason="this trigger cannot fire by distance")
            distance_m = finite(req, 1, "distance m")
            if distance_m < 0:
                return denied(f"distance {distance_m:g} m: must be >= 0 (0 stops distance triggering)")
            self._capture.set_distance(distance_m, finite(req, 3, "trigger once") == 1)
            return CommandReply(MavResult.ACCEPTED)
        if cmd == Cmd.VIDEO_START_CAPTURE:
            self._capture.start_video(self._video_interval_s)
            if self._on_video is not None:
                self._on_video(True)
            return CommandReply(MavResult.ACCEPTED)
        if cmd == Cmd.VIDEO_STOP_CAPTURE:
            self._capture.stop_video()
            if self._on_video is not None:
                self._on_video(False)
            return CommandReply(MavResult.ACCEPTED)
        if cmd == Cmd.SET_CAMERA_MODE:
            mode = whole(req, 2, "camera mode", 0, 2)
            if mode not in (CAMERA_MODE_IMAGE, CAMERA_MODE_VIDEO):
                return denied(f"camera mode {mode}: allowed 0 (image) or 1 (video)")
            self._capture.mode = mode
            return CommandReply(MavResult.ACCEPTED)
        if cmd in (Cmd.CAMERA_TRACK_POINT, Cmd.CAMERA_TRACK_RECTANGLE, Cmd.CAMERA_STOP_TRACKING):
            return self._tracking_command(req)
        return CommandReply(MavResult.UNSUPPORTED, reason=f"command {cmd} not supported by a camera")

    def _tracking_command(self, req: CommandRequest) -> CommandReply:
        if self._tracking is None:
            return CommandReply(MavResult.UNSUPPORTED, reason="no track selection wired to this camera")
        if req.command == Cmd.CAMERA_STOP_TRACKING:
            self._tracking.stop_tracking()
            return CommandReply(MavResult.ACCEPTED)
        if req.command == Cmd.CAMERA_TRACK_POINT:
            found = self._tracking.track_point(unit(req, 1, "point x"), unit(req, 2, "point y"),
                                               unit(req, 3, "radius"))
        else:
            x0, y0 = unit(req, 1, "top left x"), unit(req, 2, "top left y")
            x1, y1 = unit(req, 3, "bottom right x"), unit(req, 4, "bottom right y")
            if x1 < x0 or y1 < y0:
                return denied(f"rectangle ({x0:g}, {y0:g})-({x1:g}, {y1:g}): bottom right must not be above or "
                              "left of top left")
            found = self._tracking.track_rectangle(x0, y0, x1, y1)
        if not found:
            return CommandReply(MavResult.FAILED, reason="no tracked vehicle there")
        return CommandReply(MavResult.ACCEPTED)

    def _reply_with(self, message_id: int) -> CommandReply:
        msg = self.message(message_id)
        if msg is None:
            return CommandReply(MavResult.UNSUPPORTED, reason=f"message {message_id} not provided by this camera")
        return CommandReply(MavResult.ACCEPTED, messages=(msg,))

    def _image_start(self, interval_s: float, count: int) -> CommandReply:
        if interval_s < 0:
            return denied(f"interval {interval_s:g} s: must be >= 0")
        if count != 1 and interval_s < self._settings.min_capture_interval_s:
            return denied(f"interval {interval_s:g} s: at least {self._settings.min_capture_interval_s:g} s "
                          "for interval capture")
        self._capture.start_images(interval_s, count)
        return CommandReply(MavResult.ACCEPTED, messages=(self.message(MSG_CAMERA_CAPTURE_STATUS),))
