"""``build_service``: every pipeline stage can be replaced (torchvision-style), building reads no
file and opens nothing (``prepare``, which entering runs, reads the input files: a missing or
corrupt one stops the start with its name), and the flight record's directory appears only when
the service is entered."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from payload_app.config import config_from_mapping
from payload_app.detect.runtime import DetectorRuntime
from payload_app.detect.settings import DetectorSettings
from payload_app.geo.geolocate import Geolocator
from payload_app.geo.settings import GeoSettings
from payload_app.report.settings import ReportSettings
from payload_app.report.store import SessionStore
from payload_app.sensors.build import build_frame_source
from payload_app.sensors.calibration import identity_rig
from payload_app.sensors.pattern_camera import PatternCamera
from payload_app.sensors.settings import SensorSettings
from payload_app.service.detection_switch import DetectionSwitch
from payload_app.service.payload_service import ServiceInputError, build_service, run_service
from payload_app.track.settings import TrackerSettings
from payload_app.track.tracker import Tracker
from payload_app.types import Modality


def test_every_pipeline_stage_can_be_replaced_and_building_opens_nothing(tmp_path: Path) -> None:
    cfg = config_from_mapping({"service": {"state_dir": str(tmp_path / "state")},
                               "detector": {"untrained_preset": "test_tiny", "device": "cpu"}})
    cams = [PatternCamera(m, (391, 301)) for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT)]
    frames = build_frame_source(SensorSettings(), cameras=cams, rig=identity_rig())
    detector = DetectionSwitch(DetectorRuntime(DetectorSettings(untrained_preset="test_tiny", device="cpu")))
    locator = Geolocator(GeoSettings(hfov_deg=50.0))
    tracker = Tracker(TrackerSettings(confirm_hits=2))
    store = SessionStore(ReportSettings(), state_dir=tmp_path / "elsewhere")
    service = build_service(cfg, frames=frames, detector=detector, locator=locator, tracker=tracker, store=store)
    assert not hasattr(service, "pipeline")  # nothing built before prepare()
    p = service.prepare().pipeline
    assert (p.frames, p.detector, p.locator, p.tracker, p.record) == (frames, detector, locator, tracker, store)
    assert service.mission.server is service.control  # mission control is wired to the same switch
    assert not (tmp_path / "state").exists() and not (tmp_path / "elsewhere").exists()  # no I/O yet
    store.close()


def test_defaults_come_from_the_config(tmp_path: Path) -> None:
    cfg = config_from_mapping({"service": {"state_dir": str(tmp_path)}, "sensors": {"source": "synthetic"},
                               "tracker": {"confirm_hits": 4}})
    cams = [PatternCamera(m, (391, 301)) for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT)]
    service = build_service(cfg, cameras=cams).prepare()
    assert service.params.get("TRK_CONFIRM_HITS") == 4 and service.tracker.settings.confirm_hits == 4
    assert list(tmp_path.iterdir()) == []
    service.store.close()


def _cameras() -> list[PatternCamera]:
    return [PatternCamera(m, (391, 301)) for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT)]


async def _enter(service: object) -> None:
    async with service:  # type: ignore[attr-defined]
        pass


@pytest.mark.parametrize("content", [None, "[rgb\nwidth_px = 'x'\n"], ids=["missing", "corrupt"])
def test_a_bad_calibration_file_stops_the_start_with_its_name_and_building_does_not_read_it(
        tmp_path: Path, content: str | None) -> None:
    calibration = tmp_path / "rig.toml"
    if content is not None:
        calibration.write_text(content)
    cfg = config_from_mapping({"service": {"state_dir": str(tmp_path / "state")},
                               "sensors": {"source": "synthetic", "calibration_file": str(calibration)}})
    service = build_service(cfg, cameras=_cameras())  # builds: the file is not read yet
    with pytest.raises(ServiceInputError, match=str(calibration)) as err:
        asyncio.run(_enter(service))
    assert ("not found" if content is None else "not valid TOML") in str(err.value)
    assert not (tmp_path / "state").exists()  # nothing was opened


def test_a_signing_key_file_gone_before_the_start_exits_1_naming_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    key = tmp_path / "signing.key"
    key.write_text("ab" * 32)
    cfg = config_from_mapping({"service": {"state_dir": str(tmp_path / "state")},
                               "sensors": {"source": "replay", "replay_dir": str(tmp_path)},
                               "link": {"url": "udpout:127.0.0.1:9", "signing_key_file": str(key)}})
    key.write_text("not a key")  # corrupted after the profile was checked
    assert run_service(cfg, duration_s=1) == 1
    err = capsys.readouterr().err
    assert "cannot start: ServiceInputError" in err and f"signing key file {key}" in err, err
    key.unlink()  # and missing: the same, from entering
    with pytest.raises(ServiceInputError, match=r"signing key file .*cannot read"):
        asyncio.run(_enter(build_service(cfg, cameras=_cameras())))
    assert not (tmp_path / "state").exists()
