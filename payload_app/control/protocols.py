"""What mission control drives: small Protocols the pipeline satisfies.

The link it talks through is :class:`payload_app.mavlink.protocols.MessageLink`.

* :class:`CaptureController` - the synchronized trigger of the three cameras.
* :class:`DetectionSwitchProtocol` - the detector runtime (switch, warm-up state, profiles) and the
  health of its inputs.
* :class:`MessageRates`, :class:`TrackSelection` - the report sink's rates and primary track.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable


@runtime_checkable
class CaptureController(Protocol):
    """The camera trigger: all cameras fire together, one timestamp per trigger."""

    def start_capture(self, interval_s: float, count: int) -> None:
        """Start capturing: ``count`` frame sets (0 = until stopped) every ``interval_s`` seconds
        (``interval_s`` is ignored when ``count == 1``). Raises ``ValueError`` for a bad request."""
        ...

    def stop_capture(self) -> None:
        """Stop capturing (harmless when idle)."""
        ...


@runtime_checkable
class DistanceTrigger(Protocol):
    """A trigger that can also fire by distance flown (MAV_CMD_DO_SET_CAM_TRIGG_DIST)."""

    def set_distance(self, distance_m: float | None, *, trigger_now: bool = False) -> None:
        """Every ``distance_m`` metres of horizontal travel (None/0: stop); ``trigger_now``: one frame set now."""
        ...


@runtime_checkable
class DetectionSwitchProtocol(Protocol):
    """The detector runtime as control sees it."""

    def set_detection_enabled(self, enabled: bool) -> None:
        """Start (load and warm up the model if needed) or stop running detection."""
        ...

    def detector_ready(self) -> bool:
        """True once the model is loaded and has run once (warm)."""
        ...

    def missing_inputs(self) -> Sequence[str]:
        """Names of inputs that are missing now (``"thermal"``, ``"telemetry"``...); empty when all work."""
        ...

    def profiles(self) -> Sequence[str]:
        """Names of the selectable detector profiles, index = MAV_CMD_USER_1 ``param2``."""
        ...

    def select_profile(self, index: int) -> None:
        """Switch to profile ``index``; raises ``ValueError`` when it does not exist."""
        ...


@runtime_checkable
class MessageRates(Protocol):
    """Who sends the tracking messages and lets a ground station change their rate."""

    def set_message_interval(self, message_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 stop, 0 default, > 0 period in us. False: not ours."""
        ...


@runtime_checkable
class TrackSelection(Protocol):
    """Who picks the primary track when the operator points at the video (the report sink).

    Coordinates are normalized image coordinates, 0..1 (x right, y down).
    """

    def track_point(self, x: float, y: float, radius: float) -> bool:
        """Select the track at ``(x, y)`` within ``radius``; False when there is none."""
        ...

    def track_rectangle(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        """Select the track in the rectangle (top-left, bottom-right); False when there is none."""
        ...

    def stop_tracking(self) -> None: ...
