"""The event window covers the instant the RGB and thermal images show, not the trigger.

The simulated RFP/1 rig (real loopback TCP, the cameras' own offset and skewed clocks) exposes
7 ms after each trigger, as a triggered USB/CSI camera does. Its event camera streams, as EVT 3.0,
the events of the 33 ms window centred on that exposure (and sparse background activity between
windows). The payload's frame source learns the frame cameras' exposure lag and centres the event
windows there: each frame set's event channel then shows that exposure's own events where they
fell. Centred on the trigger (alignment off) the window loses the exposure's last 7 ms of events.
"""

from __future__ import annotations

import asyncio

import numpy as np

from payload_app.sensors.assemble import Assembler
from payload_app.sensors.calibration import identity_rig
from payload_app.sensors.camera import WindowedCamera
from payload_app.sensors.events import EventArrays, bin_polarity
from payload_app.sensors.rfp_camera import RfpEventCamera, RfpFrameCamera
from payload_app.sensors.settings import CaptureSettings, EventCameraSettings, NetworkCameraSettings, TriggerSettings
from payload_app.sensors.source import ALIGN_SETS, FrameSource
from payload_app.sensors.trigger import TriggerScheduler
from payload_app.types import Modality
from sitl.cameras.rig import CameraRig
from tests.sensors.test_rfp_camera import _clocks

H, W = 301, 391
LATENCY_MS = 7.0
HALF_SPAN_US = 14_000  # the render's events lie within +-14 ms of the exposure (inside the 33 ms window)


class Render:
    """Random events over the exposure's +-14 ms; keeps each exposure's own binning."""

    def __init__(self) -> None:
        self.binned: dict[int, np.ndarray] = {}

    def __call__(self, t_exposure_mono_ns: int) -> tuple[np.ndarray, np.ndarray, EventArrays]:
        rng = np.random.default_rng(t_exposure_mono_ns % 2**32)
        n = 4000
        t_us = np.sort(rng.integers(-HALF_SPAN_US, HALF_SPAN_US, n)).astype(np.int64)
        events = EventArrays(rng.integers(0, W, n).astype(np.uint16), rng.integers(0, H, n).astype(np.uint16),
                             rng.integers(0, 2, n).astype(np.uint8), t_us)
        self.binned[t_exposure_mono_ns] = bin_polarity(events, (H, W))
        return np.zeros((H, W, 3), np.uint8), np.full((H, W), 30_000, np.uint16), events


def _fly(align: bool, n_sets: int = ALIGN_SETS // 2 + 6, render_ahead: bool = False
         ) -> tuple[list[float], list[float], list[float]]:
    """Per full frame set (after the first few): the share of its exposure's event pixels that its
    event channel shows as the exposure's own binning does; and the event frame's centre minus the
    exposure (ms); and that centre minus the trigger (ms). Without ``render_ahead`` the rig exposes
    a fixed lag after each trigger; with it, anywhere in the 16 ms after."""
    render = Render()
    network = NetworkCameraSettings(clock_rate_hz=50.0, frame_timeout_ms=2000.0)
    event = EventCameraSettings(sensor_width_px=W, sensor_height_px=H, read_timeout_ms=2000.0, window_ms=33.334)
    capture = CaptureSettings(frame_timeout_ms=1500.0, frame_time="exposure", align_event_window=align)
    same: list[float] = []
    offsets_ms: list[float] = []
    skews_ms: list[float] = []
    with CameraRig(render, shape_hw=(H, W), latency_ms=LATENCY_MS, clocks=_clocks(), event_window_ms=33.334,
                   background_hz=2000.0, render_ahead=render_ahead) as rig:
        cameras = [RfpFrameCamera(rig.urls["rgb"], Modality.RGB, network),
                   RfpFrameCamera(rig.urls["thermal"], Modality.THERMAL, network),
                   RfpEventCamera(rig.urls["event"], network, event)]
        assert isinstance(cameras[2], WindowedCamera) and not isinstance(cameras[0], WindowedCamera)

        async def take() -> None:
            trigger = TriggerScheduler(TriggerSettings(rate_hz=4.0))
            async with FrameSource(cameras, trigger, Assembler(identity_rig()), capture) as source:
                for k in range(n_sets):
                    fs = await asyncio.wait_for(source.__anext__(), 10.0)
                    exposure = min(rig.exposures, key=lambda e: abs(e.t_exposure_mono_ns - fs.t_mono_ns))
                    if k >= 3 and fs.modalities == Modality.ALL:  # the lag is learnt from the first sets
                        own = render.binned[exposure.t_exposure_mono_ns]
                        lit = own != 128
                        same.append(float((fs.image[..., 4][lit] == own[lit]).mean()))
                        event_cam = next(c for c in source.health().cameras if c.modality == Modality.EVENT)
                        trigger_ns = source.trigger_of(fs.seq).t_mono_ns  # type: ignore[union-attr]
                        lag_ms = (exposure.t_exposure_mono_ns - trigger_ns) / 1e6
                        skews_ms.append(float(event_cam.last_skew_ms or 0.0))
                        offsets_ms.append(skews_ms[-1] - lag_ms)

        asyncio.run(take())
    return same, offsets_ms, skews_ms


def test_event_windows_follow_the_frame_cameras_exposure() -> None:
    same, offsets_ms, _ = _fly(align=True)
    # all but background noise landing on them; a set may lose a little to a camera-clock
    # estimate jolted by a delayed clock exchange on a loaded machine
    assert len(same) >= 6 and float(np.median(same)) > 0.98 and np.mean(np.array(same) > 0.9) >= 0.8, same
    assert max(abs(o) for o in offsets_ms) < 1.0, offsets_ms  # the window's centre is the exposure's


def test_event_windows_follow_each_exposure_when_the_lag_varies() -> None:
    """A render-ahead (or free-running) camera exposes anywhere in the 16 ms after its trigger, so
    the median lag would miss up to half of that on either side: each window is centred on its
    own trigger's exposure, which the frame cameras stamp before the window closes."""
    same, offsets_ms, _ = _fly(align=True, n_sets=14, render_ahead=True)
    assert len(same) >= 6 and float(np.median(same)) > 0.98 and np.mean(np.array(same) > 0.95) >= 0.8, same
    assert max(abs(o) for o in offsets_ms) < 1.0, offsets_ms


def test_a_window_centred_on_the_trigger_misses_the_exposures_last_milliseconds() -> None:
    same, _, skews_ms = _fly(align=False, n_sets=8)
    assert len(same) >= 3 and float(np.median(same)) < 0.9, same  # the last 4.3 of its 28 ms (15 %) lost
    assert all(abs(o) < 1.0 for o in skews_ms), skews_ms  # centred on the trigger


def test_a_window_ending_after_the_exposures_batch_waits_milliseconds_not_for_the_next_exposure() -> None:
    """Between exposures the simulated DVS keeps streaming its background activity, as a real one
    does: a window centred 5 ms after the exposure (its end 3 ms past the exposure's batch) closes
    within ~25 ms of real time, not when the next exposure's events come 250 ms later."""
    import time

    network = NetworkCameraSettings(clock_rate_hz=50.0)
    event = EventCameraSettings(sensor_width_px=W, sensor_height_px=H, read_timeout_ms=2000.0, window_ms=33.334)
    with CameraRig(Render(), shape_hw=(H, W), latency_ms=LATENCY_MS, clocks=_clocks(), event_window_ms=33.334,
                   background_hz=20_000.0, render_ahead=False) as rig:
        cam = RfpEventCamera(rig.urls["event"], network, event)
        cam.open()
        try:
            cam.read(time.monotonic_ns())  # the clock exchange converges on the first window
            time.sleep(0.25)
            cam.align_window(round((LATENCY_MS + 5.0) * 1e6))
            waits_ms = []
            for _ in range(4):
                t = time.monotonic_ns()
                cam.read(t)
                waits_ms.append((time.monotonic_ns() - t) / 1e6 - LATENCY_MS - 5.0 - 33.334 / 2)
                time.sleep(0.25)
        finally:
            cam.close()
    assert max(waits_ms) < 60.0, waits_ms  # past its window's end (the next exposure: ~230 ms)
