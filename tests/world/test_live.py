"""Live synthetic cameras: Camera protocol, one render per trigger, pose = the stub's true trajectory."""

from __future__ import annotations

import numpy as np
import pytest

from payload_app.geo.camera import CameraIntrinsics, CameraModel, CameraMount
from payload_app.sensors.camera import Camera, CameraError
from payload_app.types import Modality
from sitl.autopilot.trajectory import Trajectory
from sitl.scenario import MissionSettings, Scenario, SurveySettings
from sitl.world.live import SyntheticCamera, SyntheticScene, scene_from_scenario, synthetic_cameras
from sitl.world.renderer import Renderer
from sitl.world.settings import LiveSettings
from sitl.world.world import World
from tests.world.conftest import small_world_settings

T0_NS = 5_000_000_000
SIM_AT_T0_S = 20.0


def _sim_time(t_mono_ns: int) -> float:
    return SIM_AT_T0_S + (t_mono_ns - T0_NS) / 1e9


@pytest.fixture(scope="module")
def setup() -> tuple[Scenario, Renderer, Trajectory]:
    survey = SurveySettings(centre_north_m=0.0, centre_east_m=0.0, length_m=120.0, width_m=0.0, alt_agl_m=80.0)
    scenario = Scenario(world=small_world_settings(seed=2, moving=20, parked=40, horizon_s=120.0),
                        mission=MissionSettings(start_alt_agl_m=80.0, takeoff_alt_agl_m=80.0, survey=survey))
    world = World(scenario.world)
    camera = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-90.0))
    return scenario, Renderer(world, camera), Trajectory(scenario)


def _projected_truth_error_px(scene: SyntheticScene, renderer: Renderer, trajectory: Trajectory,
                              t_trigger_ns: int) -> float:
    """Median distance between truth-box centres and truth positions projected with the NOMINAL camera
    at the telemetry (true trajectory) pose of the frame time."""
    frame = scene.frame_for(t_trigger_ns)
    state = trajectory.state_at(frame.t_s)
    boxes = [b for b in frame.truth if b.labelled and b.truncation == 0.0 and b.occlusion < 0.05]
    assert boxes, "no fully visible vehicle in view"
    pts = np.array([[*b.truth.pos_ned_m[:2], b.truth.pos_ned_m[2] - 0.6] for b in boxes])
    uv, _ = renderer.camera.project_ned(pts, state.pos_ned_m, state.q_ned_frd)
    xyxy = np.array([b.box_xyxy_px for b in boxes])
    centres = (xyxy[:, :2] + xyxy[:, 2:]) / 2 - 0.5  # pixel-edge box -> pixel-centre coordinates
    return float(np.median(np.linalg.norm(uv - centres, axis=1)))


def test_three_cameras_share_one_render(setup: tuple[Scenario, Renderer, Trajectory]) -> None:
    _, renderer, trajectory = setup
    scene = SyntheticScene(renderer, trajectory, _sim_time)
    cams = synthetic_cameras(scene)
    for cam in cams:
        assert isinstance(cam, Camera)
        cam.open()
    frames = [cam.read(T0_NS) for cam in cams]
    assert scene.renders == 1
    rgb, thermal, event = frames
    assert rgb.image.shape == (301, 391, 3) and rgb.image.dtype == np.uint8
    assert thermal.image.dtype == np.uint16 and event.image.dtype == np.uint8
    assert [f.modality for f in frames] == [Modality.RGB, Modality.THERMAL, Modality.EVENT]
    assert all(f.t_mono_ns == T0_NS and f.seq == 0 for f in frames)
    assert cams[0].read(T0_NS + 33_333_333).seq == 1 and scene.renders == 2
    truths = scene.truth_at(SIM_AT_T0_S)
    assert len(truths) == len(renderer.world.vehicles)


def test_pose_matches_telemetry_and_misalignment_shifts_it(setup: tuple[Scenario, Renderer, Trajectory]) -> None:
    _, renderer, trajectory = setup
    aligned = SyntheticScene(renderer, trajectory, _sim_time)
    assert _projected_truth_error_px(aligned, renderer, trajectory, T0_NS) < 1.5
    tilted = SyntheticScene(renderer, trajectory, _sim_time, LiveSettings(misalignment_pitch_deg=1.0))
    f_px = (391 / 2) / np.tan(np.radians(30.0))
    shift = _projected_truth_error_px(tilted, renderer, trajectory, T0_NS)
    assert shift == pytest.approx(f_px * np.tan(np.radians(1.0)), abs=1.5)


def test_latency_moves_the_exposure_not_the_stamp(setup: tuple[Scenario, Renderer, Trajectory]) -> None:
    _, renderer, trajectory = setup
    late = SyntheticScene(renderer, trajectory, _sim_time, LiveSettings(latency_ms=50.0))
    cam = SyntheticCamera(late, Modality.RGB)
    cam.open()
    raw = cam.read(T0_NS)
    assert raw.t_mono_ns == T0_NS
    assert late.frame_for(T0_NS).t_s == pytest.approx(SIM_AT_T0_S + 0.05)
    honest = SyntheticScene(renderer, trajectory, _sim_time, LiveSettings(latency_ms=50.0, stamp="exposure"))
    assert honest.stamp_ns(T0_NS) == T0_NS + 50_000_000


def test_scene_from_scenario_uses_its_origin_and_trajectory(setup: tuple[Scenario, Renderer, Trajectory]) -> None:
    scenario, _, trajectory = setup
    scene = scene_from_scenario(scenario, _sim_time, trajectory=trajectory)
    assert scene.world.origin.lat_deg == scenario.origin.lat_deg
    assert scene.pose_at(SIM_AT_T0_S).pos_ned_m == pytest.approx(trajectory.state_at(SIM_AT_T0_S).pos_ned_m)
    truth = scene.truth_at(SIM_AT_T0_S)[0]
    assert truth.alt_amsl_m == pytest.approx(scenario.origin.alt_amsl_m, abs=0.05)


def test_camera_errors(setup: tuple[Scenario, Renderer, Trajectory]) -> None:
    _, renderer, trajectory = setup
    scene = SyntheticScene(renderer, trajectory, _sim_time)
    cam = SyntheticCamera(scene, Modality.EVENT)
    with pytest.raises(CameraError, match="not open"):
        cam.read(T0_NS)
    cam.open()
    cam.close()
    cam.close()  # idempotent
    with pytest.raises(CameraError):
        cam.read(T0_NS)
    with pytest.raises(ValueError, match="RGB, THERMAL or EVENT"):
        SyntheticCamera(scene, Modality.ALL)


def test_rain_in_the_world_settings_washes_out_the_live_thermal_camera(
        setup: tuple[Scenario, Renderer, Trajectory]) -> None:
    """``[world] thermal_washout`` of a scenario: the live thermal camera's Y16 frames lose their
    contrast (span under the payload's 3 K gate of config/sitl.toml) while RGB stays as dry."""
    scenario, renderer, trajectory = setup
    wet_world = World(scenario.world.model_copy(update={"thermal_washout": 0.98}))
    frames = {}
    for name, rend in (("dry", renderer), ("wet", Renderer(wet_world, renderer.camera))):
        scene = SyntheticScene(rend, trajectory, _sim_time)
        rgb, thermal = (SyntheticCamera(scene, m) for m in (Modality.RGB, Modality.THERMAL))
        rgb.open()
        thermal.open()
        frames[name] = (rgb.read(T0_NS).image, thermal.read(T0_NS).image, scene.frame_for(T0_NS))
    dry_rgb, dry_counts, dry_frame = frames["dry"]
    wet_rgb, wet_counts, wet_frame = frames["wet"]
    np.testing.assert_array_equal(wet_rgb, dry_rgb)
    assert dry_frame.thermal_washout == 0.0 and wet_frame.thermal_washout == 0.98
    assert dry_frame.thermal_span_counts > 500 > 300 > wet_frame.thermal_span_counts, (
        dry_frame.thermal_span_counts, wet_frame.thermal_span_counts)
    assert float(np.ptp(wet_counts)) < 0.2 * float(np.ptp(dry_counts))
    with pytest.raises(ValueError, match="thermal_washout"):
        scenario.world.model_validate({**scenario.world.model_dump(), "thermal_washout": 1.5})
