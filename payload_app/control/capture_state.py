"""The one capture state shared by the camera components (they all drive the same trigger).

Owns the :class:`~payload_app.control.protocols.CaptureController` calls so that every camera
component reports the same CAMERA_CAPTURE_STATUS and repeated commands are harmless.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from payload_app.control.protocols import CaptureController, DistanceTrigger

CAMERA_MODE_IMAGE = 0
CAMERA_MODE_VIDEO = 1


class CaptureState:
    """Current capture request (photo single/interval/count or continuous "video") and counters.

    ``images_captured`` returns how many frame sets were captured this session (the report sink's
    CAMERA_IMAGE_CAPTURED counter); ``clock`` is monotonic seconds.
    """

    def __init__(
        self, capture: CaptureController, *, images_captured: Callable[[], int] = lambda: 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._capture = capture
        self._images_captured = images_captured
        self._clock = clock
        self.mode = CAMERA_MODE_IMAGE
        self.image_interval_s = 0.0
        self._interval_until: int | None = None
        """Image count at which the running interval capture ends (-1: until stopped; None: idle)."""
        self.video_started_s: float | None = None
        self.trigger_distance_m = 0.0
        """Spacing of distance triggering in force (m, 0: off)."""

    @property
    def image_count(self) -> int:
        return int(self._images_captured())

    def start_images(self, interval_s: float, count: int) -> None:
        """Single shot (``count == 1``), ``count`` shots or, with ``count == 0``, until stopped.

        During continuous ("video") capture the trigger already fires continuously, so photo
        requests are accepted without disturbing it.
        """
        if self.video_started_s is None:
            self._capture.start_capture(interval_s, count)
        if count == 1:
            self._interval_until, self.image_interval_s = None, 0.0
        else:
            self._interval_until = -1 if count == 0 else self.image_count + count
            self.image_interval_s = interval_s

    def stop_images(self) -> None:
        if self.video_started_s is None:
            self._capture.stop_capture()
        self._interval_until = None
        self.image_interval_s = 0.0

    @property
    def interval_active(self) -> bool:
        until = self._interval_until
        return until is not None and (until < 0 or self.image_count < until)

    @property
    def distance_capable(self) -> bool:
        return isinstance(self._capture, DistanceTrigger)

    def set_distance(self, distance_m: float, trigger_now: bool) -> None:
        """DO_SET_CAM_TRIGG_DIST: a frame set every ``distance_m`` flown (0: stop distance triggering)."""
        if not isinstance(self._capture, DistanceTrigger):
            raise ValueError("this trigger cannot fire by distance")
        self._capture.set_distance(distance_m or None, trigger_now=trigger_now)
        self.trigger_distance_m = distance_m

    def start_video(self, interval_s: float) -> None:
        """Continuous capture (the payload's "video" is continuous detection at ``interval_s``)."""
        if self.video_started_s is None:
            self._capture.start_capture(interval_s, 0)
            self.video_started_s = self._clock()

    def stop_video(self) -> None:
        if self.video_started_s is not None:
            self._capture.stop_capture()
        self.video_started_s = None

    @property
    def recording_time_ms(self) -> int:
        return 0 if self.video_started_s is None else int((self._clock() - self.video_started_s) * 1000)

    @property
    def image_status(self) -> int:
        """CAMERA_CAPTURE_STATUS.image_status: 0 idle, 3 interval capture in progress."""
        return 3 if self.interval_active else 0

    @property
    def video_status(self) -> int:
        return 0 if self.video_started_s is None else 1
