"""Recording in the dataset layout (with the free-space guard) and replaying it through FrameSource."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from payload_app.sensors.assemble import Assembler
from payload_app.sensors.calibration import identity_rig
from payload_app.sensors.camera import CameraError
from payload_app.sensors.frame_recorder import FrameRecorder
from payload_app.sensors.replay import DatasetReplay
from payload_app.sensors.settings import CaptureSettings, RecordSettings, TriggerSettings
from payload_app.sensors.source import FrameSource
from payload_app.sensors.trigger import TriggerScheduler
from payload_app.types import FrameSet, Modality, VehicleState


def _frame_set(seq: int, modalities: Modality = Modality.ALL) -> FrameSet:
    image = np.full((301, 391, 5), seq % 250, np.uint8)
    image[..., 4] = 128 + seq
    state = VehicleState(1000.0 + seq, 47.0, 8.0, 500.0, 100.0, (1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    return FrameSet(seq, 10**9 + seq * 33_000_000, image, modalities, 1000.0 + seq, 1.7e9 + seq, state)


def test_recording_layout_and_index(tmp_path: Path) -> None:
    rec = FrameRecorder(RecordSettings(enabled=True, min_free_mb=0), tmp_path / "s1")
    rec.start()
    for seq in range(3):
        assert rec.submit(_frame_set(seq, Modality.ALL if seq != 1 else Modality.RGB))
    rec.close()
    assert rec.status.written == 3 and rec.status.stopped_reason is None
    files = sorted(p.name for p in (tmp_path / "s1/images").iterdir())
    assert files == ["frame_00000.npy", "frame_00001.npy", "frame_00002.npy"]
    assert (tmp_path / "s1/labels").is_dir()
    arr = np.load(tmp_path / "s1/images/frame_00002.npy")
    assert arr.shape == (301, 391, 5) and arr.dtype == np.uint8 and arr[0, 0, 4] == 130
    lines = [json.loads(x) for x in (tmp_path / "s1/frames.jsonl").read_text().splitlines()]
    assert [r["seq"] for r in lines] == [0, 1, 2] and lines[1]["modalities"] == ["rgb"]
    assert lines[2]["t_boot_ms"] == 1002.0 and lines[2]["t_unix_s"] == 1.7e9 + 2
    assert lines[2]["state"]["lat_deg"] == 47.0 and lines[2]["state"]["q_ned_frd"] == [1.0, 0.0, 0.0, 0.0]


def test_free_space_guard_with_the_real_file_system(tmp_path: Path) -> None:
    rec = FrameRecorder(RecordSettings(enabled=True, min_free_mb=1e12), tmp_path / "s2")  # no disk has an exabyte
    rec.start()
    rec.submit(_frame_set(0))
    rec.close()
    status = rec.status
    assert status.written == 0 and "below min_free_mb" in (status.stopped_reason or "")
    assert not list((tmp_path / "s2/images").iterdir())


def test_free_space_running_out_mid_session_stops_cleanly(tmp_path: Path) -> None:
    free = {"bytes": 10**9}

    def probe(_: Path) -> int:
        free["bytes"] -= 300_000_000  # every frame eats a lot of a small card
        return free["bytes"]

    rec = FrameRecorder(RecordSettings(enabled=True, min_free_mb=200), tmp_path / "s3", free_space=probe)
    rec.start()
    for seq in range(5):
        rec.submit(_frame_set(seq))
    rec.close()
    assert rec.status.written == 2 and not rec.status.recording
    assert rec.submit(_frame_set(9)) is False  # stopped for good, and says so


def test_recorder_on_unwritable_directory(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rec = FrameRecorder(RecordSettings(enabled=True, min_free_mb=0), blocker / "sub")
    rec.start()
    assert not rec.submit(_frame_set(0)) and "cannot create" in (rec.status.stopped_reason or "")
    rec.close()


def test_session_replays_through_frame_source_and_degrades_where_it_did(tmp_path: Path) -> None:
    rec = FrameRecorder(RecordSettings(enabled=True, min_free_mb=0), tmp_path / "s4")
    rec.start()
    for seq in range(4):
        rec.submit(_frame_set(seq, Modality.RGB | Modality.EVENT if seq == 2 else Modality.ALL))
    rec.close()

    async def main() -> list[FrameSet]:
        replay = DatasetReplay(tmp_path / "s4")
        trigger = TriggerScheduler(TriggerSettings(rate_hz=30))
        async with FrameSource(replay.cameras(), trigger, Assembler(identity_rig()), CaptureSettings()) as src:
            sets = [await asyncio.wait_for(src.__anext__(), 5.0) for _ in range(4)]
            assert src.health().cameras[1].connected  # a recorded gap is not a disconnect
            sets.append(await asyncio.wait_for(src.__anext__(), 5.0))
            assert "ended after 4 frames" in (src.health().cameras[0].last_error or "")
        return sets

    sets = asyncio.run(main())
    assert [int(fs.image[0, 0, 4]) for fs in sets[:4]] == [128, 129, 130, 131]
    assert [fs.modalities for fs in sets[:4]] == [Modality.ALL, Modality.ALL, Modality.RGB | Modality.EVENT,
                                                   Modality.ALL]  # fmt: skip
    assert sets[4].modalities == Modality.NONE  # the recording ended; the stream did not


def test_paper_dataset_directory_replay(tmp_path: Path) -> None:
    (tmp_path / "images").mkdir()
    (tmp_path / "labels").mkdir()
    for i in (3, 1, 2):
        np.save(tmp_path / f"images/frame_{i:05d}.npy", np.full((301, 391, 5), i, np.uint8))
    replay = DatasetReplay(tmp_path, loop=True)
    rgb, thermal, event = replay.cameras()
    for cam in (rgb, thermal, event):
        cam.open()
    values = []
    for k in range(4):
        t = 1000 + k
        f_rgb, f_t, f_e = rgb.read(t), thermal.read(t), event.read(t)
        assert f_rgb.image.shape == (301, 391, 3) and f_t.image.shape == (301, 391) and f_e.image.dtype == np.uint8
        values.append(int(f_t.image[0, 0]))
    assert values == [1, 2, 3, 1]  # name order, then looped


def test_bad_replay_inputs(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no images/"):
        DatasetReplay(tmp_path)
    (tmp_path / "images").mkdir()
    with pytest.raises(ValueError, match=r"no \.npy frames"):
        DatasetReplay(tmp_path)
    np.save(tmp_path / "images/frame_00000.npy", np.zeros((301, 391, 3), np.uint8))
    cam = DatasetReplay(tmp_path).cameras()[0]
    with pytest.raises(CameraError, match=r"expected \(H, W, 5\) uint8"):
        cam.read(0)


def test_frame_source_records_commanded_captures(tmp_path: Path) -> None:
    from payload_app.sensors.pattern_camera import PatternCamera

    cams = [PatternCamera(m, (391, 301)) for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT)]
    recorder = FrameRecorder(RecordSettings(enabled=True, min_free_mb=0), tmp_path / "s5")

    async def main() -> None:
        trigger = TriggerScheduler(TriggerSettings(mode="command"))
        source = FrameSource(cams, trigger, Assembler(identity_rig()), CaptureSettings(), recorder=recorder)
        async with source:
            source.trigger.start_capture(interval_s=0.05, count=3)
            sets = [await asyncio.wait_for(source.__anext__(), 5.0) for _ in range(3)]
            for fs in sets:
                trig = source.trigger_of(fs.seq)
                assert trig is not None and trig.capture and trig.t_mono_ns == fs.t_mono_ns
        assert source.health().recorder is not None

    asyncio.run(main())
    assert recorder.status.written == 3
    assert len((tmp_path / "s5/frames.jsonl").read_text().splitlines()) == 3


def test_missing_telemetry_leaves_state_empty_and_is_counted() -> None:
    from payload_app.sensors.pattern_camera import PatternCamera

    class NoTelemetry(Exception):
        pass

    def state_at(t_boot_ms: float) -> VehicleState | None:
        raise NoTelemetry(f"no attitude at {t_boot_ms:.0f} ms")

    class Mapper:
        def boot_ms_from_mono_ns(self, t_mono_ns: int) -> float | None:
            return t_mono_ns / 1e6

    cams = [PatternCamera(m, (391, 301)) for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT)]

    async def main() -> None:
        trigger = TriggerScheduler(TriggerSettings(rate_hz=50), Mapper())
        source = FrameSource(cams, trigger, Assembler(identity_rig()), CaptureSettings(), state_at=state_at)
        async with source:
            sets = [await asyncio.wait_for(source.__anext__(), 5.0) for _ in range(3)]
        assert all(fs.state is None and fs.t_boot_ms is not None for fs in sets)
        assert source.health().no_state_sets == 3

    asyncio.run(main())
