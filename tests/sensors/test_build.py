"""Building the sensor stage from settings: opencv files + EVT 3.0 recording, replay, bad settings."""

from __future__ import annotations

import asyncio
from pathlib import Path

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from payload_app.sensors.build import build_cameras, build_frame_source, load_rig
from payload_app.sensors.calibration import identity_rig
from payload_app.sensors.settings import (
    CaptureSettings,
    EventCameraSettings,
    OpenCVCameraSettings,
    SensorSettings,
)
from payload_app.types import Modality
from tests.sensors.evt3_encoder import encode_evt3, metavision_header

REPO = Path(__file__).resolve().parents[2]


def test_opencv_source_from_files_end_to_end(tmp_path: Path) -> None:
    avi = tmp_path / "rgb.avi"
    writer = cv2.VideoWriter(str(avi), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (392, 302))  # MJPG: even sizes
    for _ in range(20):
        writer.write(np.full((302, 392, 3), (0, 0, 200), np.uint8))
    writer.release()
    raw = tmp_path / "ev.raw"
    events = [(x, 100, 1, 1000 + 50 * x) for x in range(0, 390, 3)]
    raw.write_bytes(encode_evt3(events, header=metavision_header(391, 301)))
    settings = SensorSettings(
        source="opencv",
        rgb=OpenCVCameraSettings(device=str(avi)),
        event=EventCameraSettings(device=str(raw), window_ms=33.3),
        capture=CaptureSettings(frame_timeout_ms=200),
    )

    async def main() -> None:
        rig = identity_rig()
        rgb = rig.cameras["rgb"].model_copy(update={"width_px": 392, "height_px": 302})
        rig = rig.model_copy(update={"cameras": {**rig.cameras, "rgb": rgb}})
        async with build_frame_source(settings, rig=rig) as source:
            fs = await asyncio.wait_for(source.__anext__(), 5.0)
        assert fs.modalities == Modality.RGB | Modality.EVENT  # no thermal device configured
        assert abs(int(fs.image[150, 200, 0]) - 200) < 20 and (fs.image[100, :, 4] > 128).any()

    asyncio.run(main())


def test_replay_and_shipped_calibration() -> None:
    assert load_rig(SensorSettings(), base_dir=REPO).plane_size_wh == (391, 301)
    with pytest.raises(ValidationError, match="needs replay_dir"):
        SensorSettings(source="replay")


def test_default_source_is_a_real_one() -> None:
    assert SensorSettings().source == "opencv"  # the SITL profile names "synthetic" itself


def test_bad_sensor_settings() -> None:
    with pytest.raises(ValueError, match="pass the SITL world's cameras"):
        build_cameras(SensorSettings(source="synthetic"), identity_rig())
    with pytest.raises(ValueError, match="no camera has a device"):
        build_cameras(SensorSettings(source="opencv"), identity_rig())
    with pytest.raises(ValidationError, match="retry_max_s"):
        CaptureSettings(retry_initial_s=5, retry_max_s=1)


def test_example_config_documents_every_sensor_key_with_its_default() -> None:
    from payload_app.tomlcompat import tomllib

    text = (REPO / "config/payload.example.toml").read_text()
    documented = tomllib.loads(text)["sensors"]
    defaults = SensorSettings().model_dump()
    for key, value in defaults.items():
        if isinstance(value, dict):
            for sub, sub_value in value.items():
                if sub in documented[key]:
                    assert documented[key][sub] == sub_value, f"sensors.{key}.{sub}"
                else:
                    assert sub_value is None and f"# {sub} =" in text, f"sensors.{key}.{sub} undocumented"
        else:
            assert documented[key] == value, f"sensors.{key}"
    assert SensorSettings.model_validate(documented) == SensorSettings()
