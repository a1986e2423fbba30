"""The renderer's speed-ups keep their contracts: batched poses, opt-in stage timing, event order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from payload_app.geo.geolocate import build_camera
from payload_app.geo.settings import GeoSettings
from sitl.autopilot.trajectory import Trajectory
from sitl.cameras.evt3_encode import _time_order, events_from_polarity_frame
from sitl.scenario import load_scenario
from sitl.world.poses import TrajectoryPoses
from sitl.world.rasterize import CameraPose, poses_at
from sitl.world.renderer import RENDER_STAGES, Renderer
from sitl.world.world import World
from tests.world.conftest import small_world_settings, static_pose

FIELD = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "field.toml"


def test_trajectory_poses_in_one_batch_equal_one_call_per_time() -> None:
    scenario = load_scenario(FIELD)
    trajectory = Trajectory(scenario)
    camera = build_camera(GeoSettings())
    poses = TrajectoryPoses(trajectory, camera)
    times = np.array([30.0, 30.0166, 30.5, 61.25])
    batch = poses.many(times)
    for t, pose in zip(times, batch, strict=True):
        st = trajectory.state_at(float(t))
        assert pose.pos_ned_m == pytest.approx(tuple(camera.camera_position_ned(st.pos_ned_m, st.q_ned_frd)),
                                               abs=1e-9)
        assert pose.q_ned_frd == pytest.approx(st.q_ned_frd, abs=1e-12)
        assert poses(float(t)) == pose


def test_poses_at_uses_a_batch_source_and_checks_its_length() -> None:
    pose = CameraPose((0.0, 0.0, -50.0), (1.0, 0.0, 0.0, 0.0))

    class Source:
        def __init__(self, extra: int = 0) -> None:
            self.batches: list[int] = []
            self.extra = extra

        def __call__(self, t_s: float) -> CameraPose:
            raise AssertionError("the batch should have been used")

        def many(self, times_s: np.ndarray) -> list[CameraPose]:
            self.batches.append(len(times_s))
            return [pose] * (len(times_s) + self.extra)

    src = Source()
    assert poses_at(src, [1.0, 2.0, 3.0]) == [pose] * 3 and src.batches == [3]
    with pytest.raises(ValueError, match="2 poses for 1 times"):
        poses_at(Source(extra=1), [1.0])
    assert poses_at(lambda t: pose, [1.0, 2.0]) == [pose, pose]  # a plain function: one call each


def test_stage_times_only_when_asked(nadir_camera: object) -> None:
    world = World(small_world_settings(moving=3, parked=3))
    renderer = Renderer(world, nadir_camera)  # type: ignore[arg-type]
    pose_at = static_pose(0.0, 0.0, 60.0)
    renderer.render(pose_at, 1.0, "day", np.random.default_rng(0))
    assert renderer.last_stage_cpu_s == {}
    renderer.time_stages = True
    renderer.render(pose_at, 1.25, "night", np.random.default_rng(1))
    stages = renderer.last_stage_cpu_s
    assert tuple(stages) == RENDER_STAGES and all(v >= 0.0 for v in stages.values())
    assert sum(stages.values()) > 0.0


@pytest.mark.parametrize("span_us", [33_333, 65_536, 250_000])
def test_event_window_order_is_numpys_stable_sort(span_us: int) -> None:
    rng = np.random.default_rng(span_us)
    t = rng.integers(1_000_000, 1_000_000 + span_us, 20_000)  # many ties
    assert np.array_equal(_time_order(t, 1_000_000, 1_000_000 + span_us), np.argsort(t, kind="stable"))


def test_polarity_frame_events_are_time_ordered_and_bin_back() -> None:
    frame = np.full((20, 30), 128, np.uint8)
    frame[5, 7], frame[10, 3] = 255, 0
    x, y, p, t = events_from_polarity_frame(frame, 500, 33_833, np.random.default_rng(0))
    assert np.all(np.diff(t) >= 0) and len(t) == 8  # ceil(127 / 32) + ceil(128 / 32)
    assert set(zip(x[p == 1].tolist(), y[p == 1].tolist(), strict=True)) == {(7, 5)}
    assert set(zip(x[p == 0].tolist(), y[p == 0].tolist(), strict=True)) == {(3, 10)}
