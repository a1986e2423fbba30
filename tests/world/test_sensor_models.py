"""Sensor models of the synthetic cameras: DVS state and noise, LWIR non-uniformities, RGB exposure,
sun shadows, and the per-modality statistics of rendered frames (issue 12)."""

from __future__ import annotations

import numpy as np
import pytest

from payload_app.geo.camera import CameraIntrinsics, CameraModel
from payload_app.geo.frames import quat_from_euler_deg
from sitl.world import appearance as ap
from sitl.world.dataset import write_dataset
from sitl.world.event_sim import EventSimulator
from sitl.world.rasterize import CameraPose
from sitl.world.renderer import Renderer
from sitl.world.sensor_stats import box_contrasts, dataset_contrast_report, event_rate_hz_px
from sitl.world.settings import EventSettings, RenderSettings
from sitl.world.world import World
from tests.world.conftest import small_world_settings, static_pose

QUIET = EventSettings(noise_rate_hz=0.0, hot_pixel_fraction=0.0)


def _times(t0_us: int, n: int = 5, span_us: int = 33_333) -> np.ndarray:
    return t0_us + np.round(np.linspace(0, span_us, n)).astype(np.int64)


def test_event_state_carries_over_between_windows() -> None:
    """A slow brightening below one threshold per window still fires once it adds up (state kept),
    where a simulator reset each window would never fire."""
    sim = EventSimulator(QUIET.model_copy(update={"threshold_sigma": 0.0}), (4, 4), seed=0)
    rng = np.random.default_rng(0)
    level, fired = 0.0, 0
    for k in range(12):  # +0.05 log per window, threshold 0.18
        frames = [np.full((4, 4), level + 0.05 * i / 4, np.float32) for i in range(5)]
        fired += len(sim.simulate(frames, _times(k * 500_000), rng))
        level += 0.05
        assert sim.state_t_us == k * 500_000 + 33_333
    assert fired >= 16 * 2  # 0.6 log units of change: at least 2 ON events in every pixel
    # a reset sensor (fresh per window) sees only 0.05 per window: never a whole threshold
    fresh = 0
    for k in range(12):
        sim.reset()
        frames = [np.full((4, 4), 0.05 * i / 4, np.float32) for i in range(5)]
        fresh += len(sim.simulate(frames, _times(k * 500_000), rng))
    assert fresh == 0
    # time going backwards (a new recording) resets instead of bridging
    sim.simulate([np.zeros((4, 4), np.float32)] * 2, _times(0, 2), rng)
    assert sim.state_t_us == 33_333


def test_refractory_period_and_interpolated_event_times() -> None:
    settings = QUIET.model_copy(update={"threshold_sigma": 0.0, "refractory_s": 0.001})
    sim = EventSimulator(settings, (1, 1), seed=0)
    rng = np.random.default_rng(0)
    # 10 thresholds (1.8 log) in one 2 ms step: spacing 0.2 ms < 1 ms refractory -> every 5th kept
    out = sim.simulate([np.zeros((1, 1), np.float32), np.full((1, 1), 1.8 + 1e-3, np.float32)],
                       np.array([0, 2000]), rng)
    assert 1 <= len(out) <= 2
    assert np.all(np.diff(out.t_us) >= 1000) and (out.p == 1).all()
    # without refractory: all 10, evenly spaced over the step, in time order
    sim = EventSimulator(settings.model_copy(update={"refractory_s": 0.0}), (1, 1), seed=0)
    out = sim.simulate([np.zeros((1, 1), np.float32), np.full((1, 1), -1.8 - 1e-3, np.float32)],
                       np.array([0, 2000]), rng)
    assert len(out) == 10 and (out.p == 0).all()
    assert np.all(np.diff(out.t_us) > 0) and out.t_us[-1] <= 2000


def test_threshold_mismatch_and_hot_pixels_are_per_pixel() -> None:
    sim = EventSimulator(EventSettings(), (50, 60), seed=1)
    assert 0.02 < float(np.std(sim.threshold_on)) < 0.04
    assert not np.array_equal(sim.threshold_on, sim.threshold_off)
    flat = [np.zeros((50, 60), np.float32)] * 5
    out = sim.simulate(flat, _times(0), np.random.default_rng(0))
    hot = set(int(i) for i in sim.hot_pixels)
    on_hot = np.isin(out.y.astype(int) * 60 + out.x.astype(int), list(hot)).sum()
    assert on_hot > 0 and len(out) < 50 * 60 * 0.05  # background activity is sparse


def test_ego_motion_fires_textured_ground_static_camera_does_not(nadir_camera: CameraModel) -> None:
    """Event rate: a hovering camera over a static scene (noise only) vs a flying one (every edge fires)."""
    world = World(small_world_settings(empty=False))
    window = EventSettings().window_s

    def flying(t_s: float) -> CameraPose:
        q = tuple(float(x) for x in quat_from_euler_deg(0.0, 0.0, 0.0))
        return CameraPose((12.0 * t_s - 240.0, 0.0, -80.0), q)  # type: ignore[arg-type]

    renderer = Renderer(world, nadir_camera)
    static = renderer.render(static_pose(5.0, -3.0, 80.0), 20.0, "day", np.random.default_rng(0))
    rate_static = event_rate_hz_px(len(static.events), window, renderer.shape_hw)
    renderer.events.reset()
    moving = renderer.render(flying, 20.0, "day", np.random.default_rng(0))
    rate_moving = event_rate_hz_px(len(moving.events), window, renderer.shape_hw)
    assert rate_static < 2.0  # ~0.2 Hz background + hot pixels
    assert rate_moving > 20 * rate_static


def test_thermal_core_vignetting_and_nuc_drift(nadir_camera: CameraModel) -> None:
    world = World(small_world_settings())
    r = Renderer(world, nadir_camera, RenderSettings(thermal_netd_c=0.0))
    period = r.settings.thermal_nuc_period_s
    assert np.abs(r.nuc_residual_c(3 * period)).max() < 1e-6  # just after a NUC
    late = r.nuc_residual_c(4 * period - 0.5)
    assert 0.05 < float(late.std()) < 1.0 and not np.allclose(late, r.nuc_residual_c(5 * period - 0.5))
    counts = r.render(static_pose(0, 0, 80), 3 * period, "day", np.random.default_rng(0)).thermal_counts
    h, w = counts.shape
    corners = np.concatenate([counts[:20, :20].ravel(), counts[-20:, -20:].ravel()]).astype(float)
    centre = counts[h // 2 - 10:h // 2 + 10, w // 2 - 10:w // 2 + 10].astype(float)
    assert np.median(corners) > np.median(centre) + 20  # warm housing: +0.2 C or more at the corners


def test_auto_exposure_targets_mid_grey_by_day_and_runs_out_at_night(nadir_camera: CameraModel) -> None:
    world = World(small_world_settings(empty=False))
    r = Renderer(world, nadir_camera)
    day = r.render(static_pose(0, 0, 80), 5.0, "day", np.random.default_rng(0))
    night = r.render(static_pose(0, 0, 80), 5.0, "night", np.random.default_rng(0))
    lin_day = (day.rgb.astype(float) / 255.0) ** 2
    assert abs(lin_day.mean() - r.settings.rgb_exposure_target) < 0.06
    assert night.rgb.mean() < 0.35 * day.rgb.mean()  # gain capped: night stays dark
    assert ap.illumination("night").gain > ap.illumination("day").gain


def test_vehicles_cast_sun_shadows_by_day_not_at_night(nadir_camera: CameraModel) -> None:
    """The same ground with and without a parked truck: by day a patch beside it, away from the
    sun, is darker; at night nothing is."""
    quiet = RenderSettings(rgb_noise_sigma=0.0, rgb_read_noise_e=0.0, rgb_full_well_e=1e6)
    empty = World(small_world_settings(seed=5))
    north, east = float(empty.roads.grid_north_m[:2].mean()), float(empty.roads.grid_east_m[:2].mean())
    with_truck = World(small_world_settings(seed=5))
    with_truck.add_parked_vehicle("truck", north, east, 0.0, parked_for_s=3600.0, paint_rgb=(0.9, 0.9, 0.9))
    pose = static_pose(north, east, 60.0)
    for tod, expect in (("day", True), ("night", False)):
        frames = [Renderer(w, nadir_camera, quiet).render(pose, 5.0, tod, np.random.default_rng(0))
                  for w in (empty, with_truck)]
        a, b = (f.rgb.astype(float).mean(axis=2) + 1.0 for f in frames)
        (box,) = frames[1].truth
        x0, y0, x1, y1 = (int(v) for v in box.box_xyxy_px)
        darker = b < 0.75 * a
        darker[max(y0 - 1, 0):y1 + 1, max(x0 - 1, 0):x1 + 1] = False  # the truck itself
        if not expect:
            assert darker.sum() < 5
            continue
        assert darker.sum() > 30
        vs, us = np.nonzero(darker)
        d_ne = np.array([-(vs.mean() - (y0 + y1) / 2), us.mean() - (x0 + x1) / 2])  # image up = north
        away = Renderer(with_truck, nadir_camera).rasters.sun_away_ne()
        assert float(d_ne @ away) > 0.5 * np.linalg.norm(d_ne)  # on the side away from the sun


@pytest.fixture(scope="module")
def stats_dataset(tmp_path_factory: pytest.TempPathFactory) -> str:
    world = World(small_world_settings(seed=21, moving=40, parked=60, empty=False, horizon_s=200.0))
    renderer = Renderer(world, CameraModel(CameraIntrinsics.from_hfov(40.0)))
    out = tmp_path_factory.mktemp("stats")
    write_dataset(out, 24, renderer, seed=21, night_fraction=0.5, seq_len=4, progress=False)
    return str(out)


def test_thermal_vehicle_contrast_in_most_frames(stats_dataset: str) -> None:
    """Issue 12 target: |box - frame| >= 0.3 sigma (either sign) in >= 70 % of frames with vehicles."""
    frames = dataset_contrast_report(stats_dataset, "thermal", min_sigma=0.3)["frames"]
    assert frames["all"]["n"] >= 8
    assert frames["all"]["shown_fraction"] >= 0.7, frames
    assert frames["night"]["shown_fraction"] >= 0.7 and frames["day"]["shown_fraction"] >= 0.7


def test_box_contrast_measure() -> None:
    img = np.zeros((20, 20))
    img[5:10, 5:10] = 10.0
    (c,) = box_contrasts(img, [(5, 5, 10, 10)])
    assert c > 3.0
    (c,) = box_contrasts(-img, [(5, 5, 10, 10)])
    assert c < -3.0
    assert box_contrasts(img, [(30, 30, 40, 40)]) == []
