"""The detector as mission control sees it: the pilot's switch, warm-up, profiles, missing inputs.

:class:`DetectionSwitch` implements control's ``DetectionSwitchProtocol`` and the pipeline's
``Detector`` protocol around one :class:`DetectorRuntime`. Profiles are
modality subsets a ground station selects with MAV_CMD_USER_1 (``param1 = 2``, ``param2`` =
index): the frame set's modality mask is narrowed before detection, so e.g. a pilot can fly
thermal-only at night without a restart.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Sequence

from payload_app.detect.runtime import DetectorRuntime
from payload_app.types import Detection, FrameSet, Modality

log = logging.getLogger(__name__)

PROFILES: dict[str, Modality] = {
    "tri-modal": Modality.ALL,
    "rgb+thermal": Modality.RGB | Modality.THERMAL,
    "thermal+event": Modality.THERMAL | Modality.EVENT,
    "rgb": Modality.RGB,
}
"""Selectable detector profiles, in MAV_CMD_USER_1 ``param2`` order."""


class DetectionSwitch:
    """On/off switch and profile of the detector; ``missing_inputs`` names what is absent now."""

    def __init__(
        self,
        runtime: DetectorRuntime,
        *,
        missing_inputs: Callable[[], Sequence[str]] = lambda: (),
        enabled: bool = False,
    ) -> None:
        self.runtime = runtime
        self._missing_inputs = missing_inputs
        self._on_since_mono_ns: int | None = 0 if enabled else None
        """``time.monotonic_ns()`` of the last switch-on (0 when on from the start); None while off."""
        self._ready = threading.Event()
        self._profile = 0
        self.load_error: str | None = None

    # ---- warm-up (called by the payload service in a worker thread) -------------------------
    def warm_up(self) -> None:
        """Load the model and run it once (blocking); raises on a fatal model error."""
        try:
            self.runtime.start()
        except Exception as exc:
            self.load_error = f"{type(exc).__name__}: {exc}"
            raise
        self._ready.set()

    # ---- DetectionSwitchProtocol (mission control) --------------------------------------------------
    def set_detection_enabled(self, enabled: bool) -> None:
        if enabled != self.enabled:
            log.info("detection %s", "on" if enabled else "off")
            self._on_since_mono_ns = time.monotonic_ns() if enabled else None

    def detector_ready(self) -> bool:
        return self._ready.is_set()

    def missing_inputs(self) -> Sequence[str]:
        return list(self._missing_inputs())

    def profiles(self) -> Sequence[str]:
        return list(PROFILES)

    def select_profile(self, index: int) -> None:
        if not 0 <= index < len(PROFILES):
            raise ValueError(f"profile {index} does not exist; allowed 0..{len(PROFILES) - 1} ({', '.join(PROFILES)})")
        self._profile = index
        log.info("detector profile %s", self.profile_name)

    @property
    def profile_name(self) -> str:
        return list(PROFILES)[self._profile]

    # ---- Detector (pipeline) -----------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return self._on_since_mono_ns is not None

    def detection_active(self) -> bool:
        return self.enabled and self._ready.is_set()

    def detects(self, frame_set: FrameSet) -> bool:
        """Whether ``frame_set`` is to be detected: detection is active now and the set was taken
        (``t_mono_ns``) after the switch went on. A set taken before the switch-on but assembled or
        delivered after it (it waited for a late camera, or behind a busy loop) is not: the
        pilot's switch says from when on frames are looked at, and the detector's time goes to the
        fresh ones."""
        since = self._on_since_mono_ns
        return self.detection_active() and since is not None and frame_set.t_mono_ns >= since

    async def detect(self, frame_set: FrameSet) -> list[Detection]:
        mask = PROFILES[self.profile_name]
        if frame_set.modalities & ~mask:
            frame_set = dataclasses.replace(frame_set, modalities=frame_set.modalities & mask)
        return await self.runtime.detect(frame_set)
