"""FrameSource end to end with real threads and asyncio: full sets, a camera that disappears and
comes back, a camera that hangs, and the 5-channel content."""

from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest

from payload_app.sensors.assemble import Assembler
from payload_app.sensors.calibration import identity_rig
from payload_app.sensors.camera import Camera, CameraError, RawFrame
from payload_app.sensors.pattern_camera import PatternCamera
from payload_app.sensors.settings import CaptureSettings, TriggerSettings
from payload_app.sensors.source import FrameSource
from payload_app.sensors.trigger import TriggerScheduler
from payload_app.types import FrameSet, Modality

PLANE = (391, 301)
FAST_RETRY = CaptureSettings(frame_timeout_ms=250, retry_initial_s=0.05, retry_max_s=0.2)


class UnpluggableCamera:
    """A real pattern camera behind a 'cable': while unplugged, open and read fail like a lost USB device."""

    def __init__(self, inner: PatternCamera) -> None:
        self.inner = inner
        self.modality = inner.modality
        self.name = inner.name
        self.plugged = threading.Event()
        self.plugged.set()

    def open(self) -> None:
        if not self.plugged.is_set():
            raise CameraError(f"{self.name}: /dev/video9: No such device")
        self.inner.open()

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        if not self.plugged.is_set():
            raise CameraError(f"{self.name}: VIDIOC_DQBUF: No such device")
        return self.inner.read(t_trigger_mono_ns)

    def close(self) -> None:
        self.inner.close()


class HangingCamera(PatternCamera):
    """Answers only after ``delay_s`` (a stuck driver)."""

    def __init__(self, delay_s: float) -> None:
        super().__init__(Modality.EVENT, PLANE)
        self.delay_s = delay_s

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        threading.Event().wait(self.delay_s)
        return super().read(t_trigger_mono_ns)


def _cameras() -> list[Camera]:
    return [PatternCamera(m, PLANE) for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT)]


async def _take(source: FrameSource, n: int) -> list[FrameSet]:
    return [await asyncio.wait_for(source.__anext__(), 5.0) for _ in range(n)]


def test_full_frame_sets_in_order_with_content() -> None:
    async def main() -> list[FrameSet]:
        trigger = TriggerScheduler(TriggerSettings(rate_hz=40))
        async with FrameSource(_cameras(), trigger, Assembler(identity_rig()), FAST_RETRY) as source:
            sets = await _take(source, 8)
            health = source.health()
        assert health.all_connected and all(c.frames >= 8 for c in health.cameras)
        assert all(c.last_skew_ms == 0.0 for c in health.cameras)  # pattern cameras expose at the trigger
        return sets

    sets = asyncio.run(main())
    assert [fs.seq for fs in sets] == sorted(fs.seq for fs in sets)
    assert all(fs.modalities == Modality.ALL and fs.image.shape == (301, 391, 5) for fs in sets)
    fs = sets[-1]
    row = fs.image[150]
    square = row[:, 0] == 230  # the square in RGB ...
    assert square.any() and (row[square, 3] == 255).all()  # ... is the hot (saturated) one in thermal
    assert (fs.image[..., 4] != 128).any()


def test_camera_disappears_and_comes_back() -> None:
    flaky = UnpluggableCamera(PatternCamera(Modality.THERMAL, PLANE))
    cams: list[Camera] = [PatternCamera(Modality.RGB, PLANE), flaky, PatternCamera(Modality.EVENT, PLANE)]

    async def main() -> None:
        trigger = TriggerScheduler(TriggerSettings(rate_hz=50))
        async with FrameSource(cams, trigger, Assembler(identity_rig()), FAST_RETRY) as source:
            assert all(fs.modalities == Modality.ALL for fs in await _take(source, 5))
            flaky.plugged.clear()
            sets = await _take(source, 20)
            down = source.health().cameras[1]
            assert not down.connected and down.errors >= 1 and "No such device" in (down.last_error or "")
            assert down.retries >= 1  # backoff reconnects were attempted while unplugged
            tail = sets[-10:]
            assert all(Modality.THERMAL not in fs.modalities for fs in tail)  # degraded, not stalled
            assert sum(fs.modalities == Modality.RGB | Modality.EVENT for fs in tail) >= 8
            assert all(not fs.image[..., 3].any() for fs in tail)  # thermal channel zeroed
            flaky.plugged.set()
            recovered = [fs for fs in await _take(source, 40) if fs.modalities == Modality.ALL]
            assert recovered, "thermal never came back"
            health = source.health()
            assert health.cameras[1].connected and health.degraded_sets >= 10

    asyncio.run(main())


def test_hanging_camera_does_not_stall_the_stream() -> None:
    cams: list[Camera] = [PatternCamera(Modality.RGB, PLANE), PatternCamera(Modality.THERMAL, PLANE),
                          HangingCamera(delay_s=0.6)]  # fmt: skip

    async def main() -> None:
        trigger = TriggerScheduler(TriggerSettings(rate_hz=30))
        settings = CaptureSettings(frame_timeout_ms=150)
        async with FrameSource(cams, trigger, Assembler(identity_rig()), settings) as source:
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            sets = await _take(source, 12)
            elapsed = loop.time() - t0
            health = source.health()
        assert elapsed < 3.0  # ~0.55 s at 30 Hz; waiting for the stuck camera would take > 7 s
        missing_event = [fs for fs in sets if Modality.EVENT not in fs.modalities]
        with_rgb = [fs for fs in sets if Modality.RGB in fs.modalities]
        assert len(missing_event) == 12 and len(with_rgb) >= 10  # (a loaded CPU may delay one or two)
        assert health.cameras[2].drops >= 1  # busy camera: triggers replaced or frames late

    asyncio.run(main())


def test_duplicate_modalities_rejected() -> None:
    cams: list[Camera] = [PatternCamera(Modality.RGB, PLANE), PatternCamera(Modality.RGB, PLANE)]
    with pytest.raises(ValueError, match="one camera per modality"):
        FrameSource(cams, TriggerScheduler(TriggerSettings()), Assembler(identity_rig()), CaptureSettings())


def test_pattern_camera_shapes() -> None:
    for m, shape, dtype in ((Modality.RGB, (48, 64, 3), np.uint8), (Modality.THERMAL, (48, 64), np.uint16),
                            (Modality.EVENT, (48, 64), np.uint8)):  # fmt: skip
        cam = PatternCamera(m, (64, 48))
        cam.open()
        f = cam.read(0)
        assert f.image.shape == shape and f.image.dtype == dtype
    with pytest.raises(ValueError, match="smaller than the square"):
        PatternCamera(Modality.RGB, (8, 8))


def test_a_broken_trigger_ends_iteration_with_a_clear_error() -> None:
    class BrokenTrigger(TriggerScheduler):
        async def next(self):  # type: ignore[no-untyped-def]
            raise OSError("timer gone")

    async def main() -> None:
        trigger = BrokenTrigger(TriggerSettings())
        async with FrameSource(_cameras(), trigger, Assembler(identity_rig()), FAST_RETRY) as source:
            with pytest.raises(RuntimeError, match="timer gone"):
                await asyncio.wait_for(source.__anext__(), 5.0)

    asyncio.run(main())


class LateExposureCamera(PatternCamera):
    """Stamps its frames ``late_ms`` after the trigger, as a camera with its own exposure clock does."""

    def __init__(self, modality: Modality, late_ms: float) -> None:
        super().__init__(modality, PLANE)
        self.late_ns = round(late_ms * 1e6)

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        frame = super().read(t_trigger_mono_ns)
        return RawFrame(frame.modality, t_trigger_mono_ns + self.late_ns, frame.image, frame.seq)


class OffsetClock:
    """Autopilot boot ms = local ms + 1000 (a synchronised time sync)."""

    def boot_ms_from_mono_ns(self, t_mono_ns: int) -> float | None:
        return t_mono_ns / 1e6 + 1000.0


def test_frame_time_exposure_stamps_sets_at_the_cameras_mean_exposure() -> None:
    cams = [LateExposureCamera(Modality.RGB, 6.0), LateExposureCamera(Modality.THERMAL, 10.0),
            LateExposureCamera(Modality.EVENT, 50.0)]  # the event window time does not count

    async def main(frame_time: str) -> list[tuple[FrameSet, int]]:
        trigger = TriggerScheduler(TriggerSettings(rate_hz=20), OffsetClock())
        settings = FAST_RETRY.model_copy(update={"frame_time": frame_time})
        async with FrameSource(cams, trigger, Assembler(identity_rig()), settings) as source:
            sets = await _take(source, 4)
            return [(fs, source.trigger_of(fs.seq).t_mono_ns) for fs in sets]  # type: ignore[union-attr]

    for fs, t_trigger in asyncio.run(main("exposure")):
        assert fs.t_mono_ns - t_trigger == 8_000_000  # mean of 6 and 10 ms
        assert fs.t_boot_ms == pytest.approx(fs.t_mono_ns / 1e6 + 1000.0)
    for fs, t_trigger in asyncio.run(main("trigger")):
        assert fs.t_mono_ns == t_trigger


def test_frame_sets_carry_when_each_camera_answered_and_when_they_were_assembled() -> None:
    async def main() -> list[FrameSet]:
        cams = _cameras()
        cams[2] = HangingCamera(0.05)  # events 50 ms after the trigger
        trigger = TriggerScheduler(TriggerSettings(rate_hz=10))
        async with FrameSource(cams, trigger, Assembler(identity_rig()), FAST_RETRY) as source:
            return await _take(source, 3)

    for fs in asyncio.run(main()):
        t = fs.timing
        assert t is not None and set(t.t_frames_mono_ns) == {"rgb", "thermal", "event"} and t.cameras == 3
        assert all(t.t_trigger_mono_ns <= v <= t.t_taken_mono_ns for v in t.t_frames_mono_ns.values())
        assert t.t_frames_mono_ns["event"] - t.t_trigger_mono_ns >= 50_000_000  # the slow camera
        assert t.t_taken_mono_ns <= t.t_assembled_mono_ns


class RainyThermalCamera:
    """A Y16 thermal camera (centi-kelvin counts) over a scene with a 15 K step; while ``raining``
    the step is 1.5 K, as after the scene has been washed out."""

    modality = Modality.THERMAL
    name = "thermal"

    def __init__(self) -> None:
        self.raining = threading.Event()
        self._rng = np.random.default_rng(0)

    def open(self) -> None:
        pass

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        img = 28_400 + self._rng.integers(0, 6, (PLANE[1], PLANE[0]))
        img[:, PLANE[0] // 2:] += 150 if self.raining.is_set() else 1_500
        return RawFrame(Modality.THERMAL, t_trigger_mono_ns, img.astype(np.uint16), 0)

    def close(self) -> None:
        pass


def test_a_washed_out_thermal_camera_is_unusable_while_connected() -> None:
    """Rain on the LWIR: the camera stays connected and its images are recorded, but its frame sets
    lose the thermal bit and health names it unusable (the pilot's "Detection degraded: no
    thermal"); when the scene has contrast again, both come back."""
    from payload_app.sensors.agc import ThermalAgc
    from payload_app.sensors.settings import AgcSettings

    thermal = RainyThermalCamera()
    cams: list[Camera] = [PatternCamera(Modality.RGB, PLANE), thermal, PatternCamera(Modality.EVENT, PLANE)]
    assembler = Assembler(identity_rig(), ThermalAgc(AgcSettings(washout_span_counts=300, smoothing=1.0)))

    async def main() -> None:
        trigger = TriggerScheduler(TriggerSettings(rate_hz=50))
        async with FrameSource(cams, trigger, assembler, FAST_RETRY) as source:
            assert all(fs.modalities == Modality.ALL for fs in await _take(source, 3))
            assert source.health().unusable == []
            thermal.raining.set()
            wet = (await _take(source, 8))[-4:]
            assert all(fs.modalities == Modality.RGB | Modality.EVENT for fs in wet), [fs.modalities for fs in wet]
            assert all(fs.image[..., 3].std() > 50 for fs in wet)  # the washed-out image is kept
            health = source.health()
            assert health.all_connected and health.unusable == ["thermal"], health
            thermal.raining.clear()
            dry = (await _take(source, 8))[-4:]
            assert all(fs.modalities == Modality.ALL for fs in dry)
            assert source.health().unusable == []

    asyncio.run(main())
