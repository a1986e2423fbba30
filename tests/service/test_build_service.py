"""``build_service``: every pipeline stage can be replaced (torchvision-style), and building
opens nothing: the flight record's directory appears only when the service is entered."""

from __future__ import annotations

from pathlib import Path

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
from payload_app.service.payload_service import build_service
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
    p = service.pipeline
    assert (p.frames, p.detector, p.locator, p.tracker, p.record) == (frames, detector, locator, tracker, store)
    assert service.mission.server is service.control  # mission control is wired to the same switch
    assert not (tmp_path / "state").exists() and not (tmp_path / "elsewhere").exists()  # no I/O yet
    store.close()


def test_defaults_come_from_the_config(tmp_path: Path) -> None:
    cfg = config_from_mapping({"service": {"state_dir": str(tmp_path)}, "sensors": {"source": "synthetic"},
                               "tracker": {"confirm_hits": 4}})
    cams = [PatternCamera(m, (391, 301)) for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT)]
    service = build_service(cfg, cameras=cams)
    assert service.params.get("TRK_CONFIRM_HITS") == 4 and service.tracker.settings.confirm_hits == 4
    assert list(tmp_path.iterdir()) == []
    service.store.close()
