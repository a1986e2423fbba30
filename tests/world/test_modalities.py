"""Illumination and thermal physics: night kills RGB contrast but not thermal contrast."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from payload_app.geo.camera import CameraModel
from sitl.world.rasterize import PoseAt
from sitl.world.renderer import RenderedFrame, Renderer
from sitl.world.world import World
from tests.world.conftest import small_world_settings, static_pose


def _contrast(image: np.ndarray, box: tuple[float, float, float, float]) -> float:
    """|mean inside the (shrunk) box - mean of a ring 3-8 px around it| in 8-bit levels."""
    x0, y0, x1, y1 = (round(v) for v in box)
    inner = image[y0 + 2: y1 - 2, x0 + 2: x1 - 2].astype(float)
    outer = image[y0 - 8: y1 + 8, x0 - 8: x1 + 8].astype(float).copy()
    outer[5: -5, 5: -5] = np.nan
    return abs(float(inner.mean()) - float(np.nanmean(outer)))


@dataclass(frozen=True)
class VanScene:
    """A renderer over a small world with a white van parked two minutes ago (lamps off, engine
    still hot) in the middle of a block (grass), and the static nadir pose 60 m above it."""

    renderer: Renderer
    pose: PoseAt
    van_id: int


@pytest.fixture(scope="module")
def van() -> VanScene:
    from payload_app.geo.camera import CameraIntrinsics, CameraMount

    world = World(small_world_settings(seed=5))
    grid_n, grid_e = world.roads.grid_north_m, world.roads.grid_east_m
    north, east = float(grid_n[:2].mean()), float(grid_e[:2].mean())
    vid = world.add_parked_vehicle("van", north, east, 0.3, parked_for_s=120.0, paint_rgb=(0.92, 0.92, 0.9))
    camera = CameraModel(CameraIntrinsics.from_hfov(60.0), CameraMount(pitch_deg=-90.0))
    return VanScene(Renderer(world, camera), static_pose(north, east, 60.0), vid)


@pytest.fixture(scope="module")
def frames(van: VanScene) -> dict[str, tuple[RenderedFrame, int]]:
    return {tod: (van.renderer.render(van.pose, 10.0, tod, np.random.default_rng(4)), van.van_id)
            for tod in ("day", "night")}


def test_night_rgb_contrast_falls_thermal_stays(frames: dict[str, tuple[RenderedFrame, int]]) -> None:
    contrast = {}
    for tod, (frame, vid) in frames.items():
        (box,) = [b for b in frame.truth if b.vehicle_id == vid]
        luma = frame.rgb.astype(float) @ np.array([0.299, 0.587, 0.114])
        contrast[tod] = (_contrast(luma, box.box_xyxy_px), _contrast(frame.thermal, box.box_xyxy_px))
    rgb_day, thermal_day = contrast["day"]
    rgb_night, thermal_night = contrast["night"]
    assert rgb_day > 60.0
    # the van stands at the edge of a street-light pool: the auto exposure's full night gain
    # still shows it, with half the contrast or less (and far more noise)
    assert rgb_night < 0.5 * rgb_day
    assert thermal_night > 20.0
    assert thermal_night > 0.5 * thermal_day


def test_recently_stopped_engine_is_still_hot(frames: dict[str, tuple[RenderedFrame, int]]) -> None:
    frame, vid = frames["night"]
    (box,) = [b for b in frame.truth if b.vehicle_id == vid]
    x0, y0, x1, y1 = (int(v) for v in box.box_xyxy_px)
    kelvin = frame.thermal_counts[y0:y1, x0:x1].astype(float) / 100.0 - 273.15
    ground = np.median(frame.thermal_counts.astype(float) / 100.0 - 273.15)
    assert kelvin.max() > ground + 25.0  # engine
    assert frame.thermal_counts.dtype == np.uint16 and frame.thermal.dtype == np.uint8


def test_night_rgb_is_dark_and_noisy(frames: dict[str, tuple[RenderedFrame, int]]) -> None:
    day, night = frames["day"][0].rgb.astype(float), frames["night"][0].rgb.astype(float)
    assert night.mean() < 0.35 * day.mean()
    assert frames["night"][0].time_of_day == "night"


def test_rain_washes_the_thermal_contrast_out_and_leaves_rgb_and_events(
        frames: dict[str, tuple[RenderedFrame, int]], van: VanScene) -> None:
    """At a wash-out of 0.99 the van's LWIR contrast falls to about 1 %: after the AGC it sinks
    from 0.55 frame sigma to ~0.1, under the core's own artefacts, while RGB and events stay the
    same bytes (same scene, same random draws)."""
    dry, vid = frames["night"]
    wet = van.renderer.render(van.pose, 10.0, "night", np.random.default_rng(4), 0.99)
    (box,) = [b for b in dry.truth if b.vehicle_id == vid]
    kelvin = {name: _contrast(f.thermal_counts.astype(float), box.box_xyxy_px) / 100.0 for name, f in
              (("dry", dry), ("wet", wet))}
    sigmas = {name: _contrast(f.thermal, box.box_xyxy_px) / float(f.thermal.std()) for name, f in
              (("dry", dry), ("wet", wet))}
    assert kelvin["dry"] > 4.0 and kelvin["wet"] < 0.03 * kelvin["dry"], kelvin
    assert sigmas["dry"] > 0.4 and sigmas["wet"] < 0.3 * sigmas["dry"], sigmas
    assert wet.thermal_washout == 0.99 and dry.thermal_washout == 0.0
    np.testing.assert_array_equal(wet.rgb, dry.rgb)
    np.testing.assert_array_equal(wet.event, dry.event)
    with pytest.raises(ValueError, match=r"washout 1\.5 must lie in \[0, 1\]"):
        van.renderer.render(van.pose, 10.0, "night", np.random.default_rng(4), 1.5)


def test_the_sitl_profile_masks_a_rained_out_thermal_frame_and_keeps_a_dry_one(
        frames: dict[str, tuple[RenderedFrame, int]], van: VanScene) -> None:
    """The payload's assembler with ``config/sitl.toml``'s AGC, on the renderer's own Y16 counts:
    the dry night frame keeps its thermal bit, the same frame in rain (wash-out 0.97) loses it."""
    from payload_app.config import load_config
    from payload_app.sensors.agc import ThermalAgc
    from payload_app.sensors.assemble import Assembler
    from payload_app.sensors.calibration import identity_rig
    from payload_app.sensors.camera import RawFrame
    from payload_app.types import Modality

    agc = load_config(Path(__file__).resolve().parents[2] / "config" / "sitl.toml").sensors.agc
    assert agc.washout_span_counts == 300
    dry = frames["night"][0]
    wet = van.renderer.render(van.pose, 10.0, "night", np.random.default_rng(4), 0.97)
    h, w = dry.thermal_counts.shape
    rig = identity_rig((w, h))
    kept = {}
    for name, frame in (("dry", dry), ("wet", wet)):
        asm = Assembler(rig, ThermalAgc(agc))
        raw = RawFrame(Modality.THERMAL, 1, frame.thermal_counts, 0)
        fs = asm.assemble({Modality.THERMAL: raw}, seq=0, t_mono_ns=0)
        kept[name] = (fs.modalities, round(frame.thermal_span_counts / 100.0, 2))
    assert kept["dry"][0] == Modality.THERMAL and kept["wet"][0] == Modality.NONE, kept


def test_unknown_time_of_day_is_rejected(nadir_camera: CameraModel) -> None:
    world = World(small_world_settings())
    with pytest.raises(ValueError, match="allowed: day, dusk, night"):
        Renderer(world, nadir_camera).render(static_pose(0, 0, 80), 1.0, "noon", np.random.default_rng(0))


def test_thermal_channel_is_the_payload_agc_of_the_y16_counts(frames: dict[str, tuple[RenderedFrame, int]]) -> None:
    from payload_app.sensors.agc import agc_linear, percentile_limits
    from payload_app.sensors.settings import AgcSettings

    frame = frames["day"][0]
    s = AgcSettings()
    low, high = percentile_limits(frame.thermal_counts, s.low_percentile, s.high_percentile)
    np.testing.assert_array_equal(frame.thermal, agc_linear(frame.thermal_counts, low, high, s.min_span_counts))
    kelvin = frame.thermal_counts.astype(float) / 100.0
    assert 270.0 < float(np.median(kelvin)) < 330.0  # centi-kelvin Y16, plausible scene temperatures
