"""``DetectionSwitch.detects``: a frame set goes to the detector only when detection is active and
the set was taken after the pilot's switch-on, so a set that waited for a late camera (or behind a
busy loop) across the switch-on is recorded but not detected."""

from __future__ import annotations

import dataclasses
import time

from payload_app.detect.runtime import DetectorRuntime
from payload_app.detect.settings import DetectorSettings
from payload_app.service.detection_switch import DetectionSwitch
from payload_app.types import FrameSet
from tests.report.factories import make_frame_set


def _switch(*, enabled: bool = False) -> DetectionSwitch:
    switch = DetectionSwitch(DetectorRuntime(DetectorSettings(untrained_preset="test_tiny", device="cpu")),
                             enabled=enabled)
    switch._ready.set()  # warm-up (loading the model) is not what this tests
    return switch


def _taken(t_mono_ns: int) -> FrameSet:
    return dataclasses.replace(make_frame_set(0), t_mono_ns=t_mono_ns)


def test_only_frame_sets_taken_after_the_switch_on_are_detected() -> None:
    switch = _switch()
    before = _taken(time.monotonic_ns())
    assert not switch.detects(before)  # off
    switch.set_detection_enabled(True)
    after = _taken(time.monotonic_ns())
    assert switch.detection_active()
    assert not switch.detects(before), "a set taken before the switch-on was detected"
    assert switch.detects(after)
    switch.set_detection_enabled(True)  # on again while on: the switch-on time stays
    assert switch.detects(after)
    switch.set_detection_enabled(False)
    assert not switch.detects(after) and not switch.detects(_taken(time.monotonic_ns()))


def test_a_switch_on_after_an_off_moves_the_start() -> None:
    switch = _switch(enabled=True)
    first = _taken(time.monotonic_ns())
    assert switch.detects(first) and switch.detects(_taken(0))  # on from the start: every set
    switch.set_detection_enabled(False)
    switch.set_detection_enabled(True)
    assert not switch.detects(first)
    assert switch.detects(_taken(time.monotonic_ns()))


def test_not_ready_detects_nothing() -> None:
    switch = DetectionSwitch(DetectorRuntime(DetectorSettings(untrained_preset="test_tiny", device="cpu")),
                             enabled=True)
    assert not switch.detects(_taken(time.monotonic_ns()))
