"""Settings of the synthetic world and renderer (the ``[world]`` section of a scenario file).

Distances are metres in the local NED frame of the scenario origin, speeds m/s, temperatures
degrees Celsius, times seconds of sim time. Everything random is drawn from ``seed``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from payload_app.sensors.settings import AgcSettings
from payload_app.settings_base import Settings


class TerrainSettings(Settings):
    """Ground height above the origin: flat, a plane, or a smooth random height grid."""

    kind: Literal["flat", "slope", "grid"] = "flat"
    slope_north_deg: float = Field(0.0, ge=-10, le=10)
    """Rise of the ground towards north (``kind="slope"``), degrees."""
    slope_east_deg: float = Field(0.0, ge=-10, le=10)
    grid_amplitude_m: float = Field(3.0, ge=0, le=30)
    """Peak height of the random hills (``kind="grid"``)."""
    grid_cell_m: float = Field(100.0, gt=5)
    """Spacing of the random height samples; the grid is smoothly interpolated between them."""
    relief_m: float | None = Field(None, ge=0, le=200)
    """``kind="grid"``: scale the hills to exactly this peak-to-peak height over the world and put
    home (the origin) at height 0 (set from the scenario's ``errors.terrain_relief_m``); None: the
    raw ``grid_amplitude_m`` samples."""


class RoadSettings(Settings):
    block_m: float = Field(130.0, ge=40, le=400)
    """Mean spacing of the street grid."""
    block_jitter_m: float = Field(15.0, ge=0, le=60)
    lane_width_m: float = Field(3.5, ge=2.5, le=5)
    arterial_every: int = Field(3, ge=1)
    """Every n-th grid street is a four-lane arterial; the others have two lanes."""
    curved_roads: int = Field(3, ge=0, le=20)
    """Curved streets cutting diagonally through blocks."""


class TrafficSettings(Settings):
    moving: int = Field(140, ge=0, le=2000)
    parked: int = Field(400, ge=0, le=5000)
    cruise_speed_m_s: tuple[float, float] = (8.0, 14.0)
    """Range of per-vehicle cruise speeds on two-lane streets (arterials +20 %)."""
    turn_speed_m_s: float = Field(4.5, gt=0)
    accel_m_s2: float = Field(1.8, gt=0)
    decel_m_s2: float = Field(2.8, gt=0)
    stop_probability: float = Field(0.45, ge=0, le=1)
    """Chance a vehicle stops at an intersection (stop sign / red light)."""
    stop_duration_s: tuple[float, float] = (1.0, 12.0)
    horizon_s: float = Field(1800.0, gt=0)
    """Routes are planned this far ahead; beyond it vehicles are parked at their last point."""
    parked_age_s: tuple[float, float] = (60.0, 6 * 3600.0)
    """Range of how long parked vehicles have been standing at t = 0 (engine cooling)."""
    mix: dict[str, float] = Field(default_factory=lambda: {"car": 0.7, "van": 0.15, "truck": 0.08, "bus": 0.07})
    """Relative frequency of each vehicle kind (car, van, truck, bus)."""

    @model_validator(mode="after")
    def _check(self) -> TrafficSettings:
        allowed = {"car", "van", "truck", "bus"}
        bad = sorted(set(self.mix) - allowed)
        if bad:
            raise ValueError(f"traffic.mix has unknown kinds {bad}; allowed: {sorted(allowed)}")
        if not self.mix or min(self.mix.values()) < 0 or sum(self.mix.values()) <= 0:
            raise ValueError(f"traffic.mix = {self.mix}: weights must be >= 0 with a positive sum")
        for name in ("cruise_speed_m_s", "stop_duration_s", "parked_age_s"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"traffic.{name} = {(lo, hi)}: need 0 <= low <= high")
        return self


class ClutterSettings(Settings):
    building_fill: float = Field(0.55, ge=0, le=1)
    """Fraction of block lots that get a building."""
    park_fraction: float = Field(0.12, ge=0, le=1)
    parking_lot_fraction: float = Field(0.15, ge=0, le=1)
    trees_per_block: float = Field(6.0, ge=0, le=100)
    roof_units_per_building: float = Field(1.5, ge=0, le=20)
    """HVAC units on roofs: hot in thermal (false-positive bait)."""
    hot_boxes: int = Field(25, ge=0, le=1000)
    """Vehicle-sized warm ground objects (generators, transformers, dumpsters)."""
    warm_patches: int = Field(40, ge=0, le=2000)
    """Sun-warmed or heated pavement patches."""
    pipes: int = Field(10, ge=0, le=500)


class EventSettings(Settings):
    """Event camera model (log-intensity change detector, as in ESIM / v2e)."""

    window_s: float = Field(1.0 / 30.0, gt=0, le=0.2)
    """Events are binned over this window centred at the frame time (the paper: 33.3 ms)."""
    substeps: int = Field(5, ge=2, le=32)
    """Intensity renders inside the window (window ends included)."""
    contrast_threshold: float = Field(0.18, gt=0.01, le=2)
    """Log-intensity step per event (ON and OFF)."""
    threshold_sigma: float = Field(0.03, ge=0, le=0.5)
    """Per-pixel threshold mismatch (standard deviation, log units)."""
    refractory_s: float = Field(0.001, ge=0, le=0.05)
    noise_rate_hz: float = Field(0.2, ge=0, le=100)
    """Background-activity events per pixel per second at daylight; grows in the dark."""
    hot_pixel_fraction: float = Field(0.0005, ge=0, le=0.05)
    log_eps: float = Field(2e-5, gt=0, le=1)
    """Offset in ``log(I + eps)`` (I in 0..1, daylight white = 1): the pixel's dark-current floor,
    below which its log response flattens. 2e-5 is 94 dB under daylight white, inside a DVS's
    intra-scene range (86 dB for Sony's IMX636, 120 dB for the DAVIS346): unlit night ground
    (ambient 0.0008 x reflectance) still fires under ego-motion, while the RGB camera's capped
    gain leaves it dark. (A floor of 0.004, 48 dB, less than a frame camera's own range, kept
    the unlit night silent.)"""


class RenderSettings(Settings):
    raster_m_px: float = Field(0.25, ge=0.05, le=2)
    """Resolution of the precomputed orthographic rasters of the static ground."""
    rgb_noise_sigma: float = Field(2.0, ge=0, le=50)
    """Extra noise (8-bit levels at unit gain) of the RGB readout chain (ADC, compression), on top
    of the physical shot and read noise; the analogue gain multiplies it."""
    rgb_full_well_e: float = Field(5000.0, ge=100, le=1e6)
    """Photo-electrons of a white surface in daylight at unit gain (shot noise: sqrt of the signal)."""
    rgb_read_noise_e: float = Field(3.0, ge=0, le=100)
    """Read noise in electrons (dominates the dark, high-gain night frames)."""
    rgb_exposure_target: float = Field(0.16, gt=0, le=1)
    """Auto exposure: the analogue gain brings the frame's mean linear level here, within
    [1, the time of day's maximum gain]."""
    rgb_defocus_px: float = Field(0.5, ge=0, le=5)
    """Gaussian sigma of the RGB optics' slight defocus, pixels."""
    thermal_vignetting_c: float = Field(0.8, ge=0, le=10)
    """LWIR shading: apparent offset at the image corners from the warm housing (centre 0)."""
    thermal_nuc_period_s: float = Field(90.0, gt=1, le=3600)
    """Shutter NUC interval: the residual non-uniformity grows from 0 after each NUC."""
    thermal_nuc_drift_c: float = Field(0.35, ge=0, le=10)
    """Amplitude (degrees C) of the low-frequency non-uniformity just before a NUC."""
    thermal_netd_c: float = Field(0.06, ge=0, le=2)
    """Thermal temporal noise (NETD), degrees C."""
    thermal_blur_px: float = Field(0.8, ge=0, le=5)
    """Gaussian sigma of the LWIR optics in common-plane pixels."""
    motion_blur: bool = True
    agc: AgcSettings = Field(default_factory=AgcSettings)
    """Thermal AGC of the dataset writer: the payload's own percentile AGC
    (:mod:`payload_app.sensors.agc`) applied to the rendered Y16 counts."""
    min_visible_px: int = Field(12, ge=1)
    """Truth boxes need at least this many visible pixels to be labelled."""
    max_occlusion: float = Field(0.8, ge=0, le=1)
    """Vehicles hidden more than this fraction are not labelled."""
    events: EventSettings = Field(default_factory=EventSettings)


class LiveSettings(Settings):
    """Live synthetic cameras: how the simulated hardware differs from what the payload believes."""

    misalignment_roll_deg: float = Field(0.0, ge=-10, le=10)
    """True camera boresight error (added to the mount the payload is configured with)."""
    misalignment_pitch_deg: float = Field(0.0, ge=-10, le=10)
    misalignment_yaw_deg: float = Field(0.0, ge=-10, le=10)
    latency_ms: float = Field(0.0, ge=0, le=1000)
    """The exposure happens this long after the trigger."""
    stamp: Literal["trigger", "exposure"] = "trigger"
    """``RawFrame.t_mono_ns`` is the trigger time (a driver that does not know its latency) or
    the true exposure mid-time."""
    thermal_output: Literal["y16", "agc8"] = "y16"
    """Thermal frames as raw Y16 centi-kelvin counts (the payload runs its AGC) or already 8-bit."""
    cache_frames: int = Field(8, ge=1, le=256)
    """Rendered trigger times kept for the three cameras to share."""


class WorldSettings(Settings):
    """The synthetic tri-modal world: terrain, streets, traffic, clutter, and its renderer."""

    seed: int = 0
    size_m: float = Field(1000.0, ge=100, le=5000)
    """Side of the square world, centred on the origin (north and east from -size/2 to +size/2)."""
    time_of_day: Literal["day", "dusk", "night"] = "day"
    """Illumination of the live cameras (the dataset writer draws its own per sequence)."""
    thermal_washout: float = Field(0.0, ge=0, le=1)
    """Rain on the live cameras: the fraction of every LWIR contrast to the air it takes away
    (0 dry; 0.96-0.995 as the dataset writer's wet sequences; :mod:`sitl.world.appearance`)."""
    terrain: TerrainSettings = Field(default_factory=TerrainSettings)
    roads: RoadSettings = Field(default_factory=RoadSettings)
    traffic: TrafficSettings = Field(default_factory=TrafficSettings)
    clutter: ClutterSettings = Field(default_factory=ClutterSettings)
    render: RenderSettings = Field(default_factory=RenderSettings)
    live: LiveSettings = Field(default_factory=LiveSettings)
