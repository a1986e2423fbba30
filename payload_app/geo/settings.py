"""Settings of the camera model and the geolocation (the ``[geo]`` section)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator

from payload_app.settings_base import Settings
from payload_app.types import FRAME_HEIGHT_PX, FRAME_WIDTH_PX


class GeoSettings(Settings):
    """Camera intrinsics and mount, error model, range limits and the ground-height source.

    Intrinsics: give ``hfov_deg`` (square pixels, centred principal point) or ``fx_px`` (then
    ``fy_px`` defaults to ``fx_px`` and ``cx_px``/``cy_px`` to the image centre). All angles in
    degrees, lengths in metres, times in milliseconds; sigmas are 1-sigma.
    """

    # Intrinsics (common image plane).
    width_px: int = Field(FRAME_WIDTH_PX, ge=2)
    height_px: int = Field(FRAME_HEIGHT_PX, ge=2)
    hfov_deg: float = Field(60.0, gt=0, lt=180)
    fx_px: float | None = Field(None, gt=0)
    fy_px: float | None = Field(None, gt=0)
    cx_px: float | None = None
    cy_px: float | None = None
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    """OpenCV distortion (k1, k2, p1, p2, k3)."""

    # Mount: attitude of the camera FRD frame relative to body FRD (pitch -90 = nadir).
    mount_roll_deg: float = Field(0.0, ge=-180, le=180)
    mount_pitch_deg: float = Field(-90.0, ge=-90, le=90)
    mount_yaw_deg: float = Field(0.0, ge=-180, le=360)
    boresight_roll_deg: float = Field(0.0, ge=-10, le=10)
    boresight_pitch_deg: float = Field(0.0, ge=-10, le=10)
    boresight_yaw_deg: float = Field(0.0, ge=-10, le=10)
    lever_arm_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    exposure_latency_ms: float = Field(0.0, ge=-500, le=500)
    """The exposure happens this long after the frame's time stamp: geolocation uses the camera
    position ``vel_ned_m_s * latency`` further on (the attitude change is not modelled)."""
    boresight_file: Path | None = None
    """JSON written by ``payload-app calibrate boresight``; its ``boresight_roll_deg``,
    ``boresight_pitch_deg``, ``boresight_yaw_deg`` and ``exposure_latency_ms`` replace the values
    above (also ``PAYLOAD_GEO__BORESIGHT_FILE``). None: use the values above."""
    inflight_refit_s: float = Field(0.0, ge=0, le=3600)
    """While detection is on, refit the boresight and exposure latency on this flight's own record
    every this many seconds (``calibrate boresight`` in a background process at low priority) and
    locate with each accepted estimate from then on; 0: off. The estimate absorbs this flight's
    autopilot attitude biases, which a calibration from another flight cannot."""
    inflight_refit_min_objects: int = Field(15, ge=5, le=10_000)
    """Vehicles (tracks or parked vehicles seen 3 times or more) a refit needs; fewer: wait."""

    # Error model used for h_acc / v_acc and the tracker's measurement covariance.
    sigma_pixel_px: float = Field(1.0, ge=0)
    sigma_attitude_deg: float = Field(0.5, ge=0)
    """Roll and pitch error (and yaw unless ``sigma_yaw_deg`` is given)."""
    sigma_yaw_deg: float | None = Field(None, ge=0)
    sigma_altitude_m: float = Field(1.0, ge=0)
    """Vehicle height error relative to the ground model."""
    sigma_timing_ms: float = Field(10.0, ge=0)
    """Frame timestamp error, mapped through vehicle velocity (and angular rate when known)."""
    sigma_ground_height_m: float = Field(1.0, ge=0)
    """Error of the ground height itself; reported as v_acc."""

    # Which point of a box is located.
    box_anchor: Literal["centroid", "bottom_centre"] = "centroid"
    """``centroid``: the box centre's ray meets the plane ``target_height_m / 2`` above the ground
    (the vehicle's 3-D centre), then drops vertically: unbiased from nadir to oblique views.
    ``bottom_centre``: the box's bottom centre on the ground (classic; biased by about half a
    vehicle length when looking down)."""
    target_height_m: float = Field(1.5, ge=0, le=10)

    # Acceptance.
    max_range_m: float = Field(1500.0, gt=0)
    """Largest accepted slant range camera -> target."""
    min_depression_deg: float = Field(2.0, ge=0, lt=90)
    """Rays less than this far below the horizon are rejected (grazing rays explode errors)."""
    reject_stale_state: bool = True
    """Reject when the interpolated vehicle state is stale (``VehicleState.stale``)."""

    # Heights.
    geoid_height_m: float = Field(0.0, ge=-120, le=120)
    """Geoid undulation N (ellipsoid = AMSL + N) for pymap3d; 0 uses AMSL as the ellipsoid."""
    ground_alt_amsl_m: float | None = None
    """Flat ground height (AMSL); None = the home altitude (``alt_amsl_m - alt_rel_home_m``)."""
    terrain_grid_file: Path | None = None
    """``.npz`` with ``lat_deg`` (H,), ``lon_deg`` (W,), ``height_amsl_m`` (H, W); None = flat at home."""
    terrain_file: Path | None = None
    """DEM GeoTIFF (first band: heights in metres AMSL, nodata = unknown; any CRS rasterio reads,
    north-up); the ray is intersected with it. None (and no ``terrain_grid_file``): the flat plane
    at home (or ``ground_alt_amsl_m``), with ``flat_ground_sigma_m`` in the uncertainty.
    ``payload-app sitl run`` points this at the world's own ``DIR/terrain.tif``."""
    flat_ground_sigma_m: float = Field(3.0, ge=0, le=500)
    """1-sigma height of the true ground against the flat plane where no terrain source knows it
    (the unknown relief: about a third of its peak-to-peak height). Added to ``sigma_altitude_m``
    in h_acc and to ``sigma_ground_height_m`` in v_acc whenever the flat plane is used."""
    terrain_report_radius_m: float = Field(60.0, gt=0)
    """TERRAIN_REPORT heights are used within this distance of the reported position."""
    range_sensor: Literal["off", "check", "ground"] = "check"
    """DISTANCE_SENSOR use: ignore; cross-check (mismatch inflates the uncertainty); or set the
    ground height under the vehicle from it."""
    range_max_tilt_deg: float = Field(20.0, ge=0, le=60)
    """The range sensor is used only while the body down axis is within this angle of vertical."""
    range_tolerance_m: float = Field(3.0, gt=0)

    @field_validator("terrain_file")
    @classmethod
    def _terrain_file_is_a_tiff(cls, path: Path | None) -> Path | None:
        """Cheap check at load time (exit 2 naming the key); the full read happens at start-up."""
        if path is None:
            return None
        from payload_app.geo.dem import looks_like_tiff

        try:
            ok = looks_like_tiff(path)
        except OSError as exc:
            raise ValueError(f"cannot read the DEM file: {exc.strerror or exc}") from None
        if not ok:
            raise ValueError("not a GeoTIFF (no TIFF signature)")
        return path

    @model_validator(mode="after")
    def _one_terrain_source(self) -> GeoSettings:
        if self.terrain_file is not None and self.terrain_grid_file is not None:
            raise ValueError("terrain_file and terrain_grid_file are both set; give one terrain source")
        return self

    @model_validator(mode="after")
    def _apply_boresight_file(self) -> GeoSettings:
        if self.boresight_file is None:
            return self
        from payload_app.geo.boresight_data import read_boresight_file

        values = read_boresight_file(self.boresight_file)  # ValueError naming the file and key
        for name, value in values.items():
            limit = 500.0 if name == "exposure_latency_ms" else 10.0
            if not -limit <= value <= limit:
                raise ValueError(f"boresight_file {self.boresight_file}: {name} = {value} outside +-{limit:g}")
            object.__setattr__(self, name, value)
        return self
