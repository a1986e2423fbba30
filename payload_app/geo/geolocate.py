"""Detections -> ground positions (:class:`~payload_app.types.GeoTarget`) with uncertainty.

Chain per detection: box anchor pixel -> undistorted ray (optical) -> camera FRD -> body FRD
(mount) or the gimbal's reported attitude -> NED with the frame's interpolated attitude ->
intersection with the ground -> geodetic (pymap3d).

Local frame: NED about a :class:`~payload_app.geo.frames.GeoOrigin`; given at construction or
latched at the first located state (the vehicle's latitude/longitude at the home altitude).

Heights: the flat ground is at the home altitude AMSL (``home_alt_amsl_m`` or
``alt_amsl_m - alt_rel_home_m``), or at ``ground_alt_amsl_m`` when configured; a terrain source
(DEM GeoTIFF ``terrain_file``, height grid, TERRAIN_REPORT heights) replaces it where it knows the
height; where the flat plane is used, ``flat_ground_sigma_m`` (the unknown relief) adds to the
height error in h_acc and v_acc. A downward range
sensor cross-checks (or sets) the height above ground. Reported ``alt_amsl_m`` is the ground
height (AMSL); NED down 0 is the origin's AMSL height (the plane's curvature drop, d^2 / 2R,
is 8 cm at 1 km and ignored).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from payload_app.geo.build import build_camera, error_model
from payload_app.geo.camera import CameraModel
from payload_app.geo.dem import DemGrid
from payload_app.geo.footprint import GroundFootprint, camera_footprint
from payload_app.geo.frames import GeoOrigin, geodetic_to_ned, ned_to_geodetic, rotation_from_quat
from payload_app.geo.settings import GeoSettings
from payload_app.geo.terrain import (
    GroundChain,
    GroundModel,
    TerrainGrid,
    TerrainReports,
    intersect_ray_with_surface,
    intersect_rays_with_surface,
)
from payload_app.geo.uncertainty import ErrorModel, horizontal_covariance
from payload_app.types import Detection, GeoTarget, VehicleState

log = logging.getLogger(__name__)


class GeoRejectReason(str, Enum):
    STALE_STATE = "stale_state"
    ABOVE_HORIZON = "above_horizon"
    BEYOND_MAX_RANGE = "beyond_max_range"
    CAMERA_BELOW_GROUND = "camera_below_ground"
    BAD_INPUT = "bad_input"


class GeoRejected(Exception):
    """A detection that cannot be located sensibly; ``reason`` is machine-readable."""

    def __init__(self, reason: GeoRejectReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


def _point_box(uv: np.ndarray) -> tuple[float, float, float, float]:
    """A zero-size box at a pixel (for :meth:`Geolocator.locate_pixel` without a detection)."""
    u, v = float(uv[0]), float(uv[1])
    return (u, v, u, v)


@dataclass(frozen=True)
class CameraPose:
    """Everything of one vehicle state the geometry needs, in the geolocator's NED frame.

    ``ground_down_m`` is the flat ground (home or configured altitude, or from the range sensor);
    ``extra_alt_var_m2`` is added to the altitude variance after a range-sensor mismatch.
    """

    cam_pos_ned_m: np.ndarray
    r_ned_frd: np.ndarray
    r_ned_optical: np.ndarray
    q_ned_frd: tuple[float, float, float, float]
    gimbal_q_ned_cam: tuple[float, float, float, float] | None
    ground_down_m: float
    vel_ned_m_s: np.ndarray
    rate_frd_rad_s: np.ndarray | None
    extra_alt_var_m2: float = 0.0


class Geolocator:
    """Locates detections on the ground; one instance per camera, one NED origin per flight.

    ``terrain`` replaces the source configured by ``terrain_file`` / ``terrain_grid_file`` (a bad
    file raises ValueError naming it); TERRAIN_REPORT heights
    arrive through :meth:`add_terrain_report`. Thread-compatible, not thread-safe.
    """

    def __init__(
        self,
        settings: GeoSettings,
        camera: CameraModel | None = None,
        *,
        origin: GeoOrigin | None = None,
        terrain: GroundModel | None = None,
    ) -> None:
        self.settings = settings
        self.camera = camera if camera is not None else build_camera(settings)
        self.errors = error_model(settings)
        self._origin = origin
        self._ne_jacobian: tuple[GeoOrigin, float, float, np.ndarray] | None = None
        self.terrain_reports = TerrainReports(settings.terrain_report_radius_m)
        sources: list[GroundModel] = []
        if terrain is not None:
            sources.append(terrain)
        elif settings.terrain_file is not None:
            sources.append(DemGrid(settings.terrain_file))
        elif settings.terrain_grid_file is not None:
            sources.append(TerrainGrid.from_file(settings.terrain_grid_file))
        self._has_grid = bool(sources)
        sources.append(self.terrain_reports)
        self._ground = GroundChain(sources)

    def recalibrate(self, values: Mapping[str, float]) -> None:
        """Locate with other calibrated values from now on (``boresight_roll_deg``, ``boresight_pitch_deg``,
        ``boresight_yaw_deg``, ``exposure_latency_ms``: an in-flight refit); ValueError when out of range."""
        names = {"boresight_roll_deg", "boresight_pitch_deg", "boresight_yaw_deg", "exposure_latency_ms"}
        unknown = set(values) - names
        if unknown:
            raise ValueError(f"recalibrate: not calibrated values: {', '.join(sorted(unknown))}")
        # validated (ranges); the boresight file's values are already in and these replace them
        settings = GeoSettings(**{**self.settings.model_dump(), **values, "boresight_file": None})
        self.camera = build_camera(settings)
        self.settings = settings

    # ---- frame and ground -------------------------------------------------------------------
    @property
    def origin(self) -> GeoOrigin | None:
        """The local NED origin (None until the first state was seen)."""
        return self._origin

    def add_terrain_report(self, lat_deg: float, lon_deg: float, terrain_height_amsl_m: float) -> None:
        """Hook for MAVLink TERRAIN_REPORT (``lat``/``lon`` in degE7 -> deg, ``terrain_height`` AMSL)."""
        self.terrain_reports.add(lat_deg, lon_deg, terrain_height_amsl_m)

    def _uses_terrain(self) -> bool:
        return self._has_grid or len(self.terrain_reports) > 0

    def _latlon_of_ne(self, ne_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Latitude/longitude of (K, 2) north/east points for terrain look-ups: the origin's exact
        (pymap3d) Jacobian, linear; within 1 km of the origin it is off by under 0.2 m, a height
        error of centimetres on a 10 % slope, at a fraction of pymap3d's cost per ray step."""
        assert self._origin is not None
        if self._ne_jacobian is None or self._ne_jacobian[0] is not self._origin:
            lat, lon, _ = ned_to_geodetic(np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 100.0, 0.0]]),
                                          self._origin)
            jac = np.array([[lat[1] - lat[0], lat[2] - lat[0]], [lon[1] - lon[0], lon[2] - lon[0]]]) / 100.0
            self._ne_jacobian = (self._origin, float(lat[0]), float(lon[0]), jac)
        _, lat0, lon0, j = self._ne_jacobian
        return lat0 + ne_m[:, 0] * j[0, 0] + ne_m[:, 1] * j[0, 1], lon0 + ne_m[:, 0] * j[1, 0] + ne_m[:, 1] * j[1, 1]

    def _terrain_down_at(self, ne_m: np.ndarray, flat_down_m: float) -> np.ndarray:
        """NED down of the terrain at (K, 2) north/east points; the flat plane where unknown."""
        assert self._origin is not None
        lat, lon = self._latlon_of_ne(np.asarray(ne_m, dtype=float).reshape(-1, 2))
        h = self._ground.height_amsl_m(lat, lon)
        return np.where(np.isfinite(h), self._origin.alt_amsl_m - h, flat_down_m)

    def pose(self, state: VehicleState) -> CameraPose:
        """Validate a vehicle state and express the camera in the local NED frame."""
        s = self.settings
        if s.reject_stale_state and state.stale:
            raise GeoRejected(GeoRejectReason.STALE_STATE, f"vehicle state is {state.age_ms:.0f} ms old")
        numbers = (state.lat_deg, state.lon_deg, state.alt_amsl_m, state.alt_rel_home_m, *state.vel_ned_m_s)
        if not all(np.isfinite(numbers)):
            raise GeoRejected(GeoRejectReason.BAD_INPUT, f"non-finite vehicle state {numbers}")
        home_alt = state.home_alt_amsl_m if state.home_alt_amsl_m is not None else (
            state.alt_amsl_m - state.alt_rel_home_m)
        ground_alt = s.ground_alt_amsl_m if s.ground_alt_amsl_m is not None else home_alt
        if self._origin is None:
            self._origin = GeoOrigin(state.lat_deg, state.lon_deg, home_alt, geoid_height_m=s.geoid_height_m)
            log.info("geolocation origin latched at %.7f, %.7f, %.1f m AMSL", state.lat_deg, state.lon_deg,
                     home_alt)
        try:
            r_ned_frd = rotation_from_quat(state.q_ned_frd, "q_ned_frd").as_matrix()
            r_ned_optical = self.camera.r_ned_optical(state.q_ned_frd, state.gimbal_q_ned_cam)
        except ValueError as exc:
            raise GeoRejected(GeoRejectReason.BAD_INPUT, str(exc)) from None
        veh_ned = geodetic_to_ned(state.lat_deg, state.lon_deg, state.alt_amsl_m, self._origin)
        if s.exposure_latency_ms:  # where the vehicle was when the exposure really happened
            veh_ned = veh_ned + np.asarray(state.vel_ned_m_s, dtype=float) * (s.exposure_latency_ms / 1000.0)
        cam = self.camera.camera_position_ned(veh_ned, state.q_ned_frd)
        ground_down = self._origin.alt_amsl_m - ground_alt
        if self._uses_terrain():
            ground_down = float(self._terrain_down_at(veh_ned[None, :2], ground_down)[0])
        ground_down, extra_var = self._apply_range_sensor(state, r_ned_frd, veh_ned, ground_down)
        rate = getattr(state, "rate_frd_rad_s", None)  # optional body rate, when telemetry offers it
        return CameraPose(
            cam_pos_ned_m=cam,
            r_ned_frd=r_ned_frd,
            r_ned_optical=r_ned_optical,
            q_ned_frd=state.q_ned_frd,
            gimbal_q_ned_cam=state.gimbal_q_ned_cam,
            ground_down_m=ground_down,
            vel_ned_m_s=np.asarray(state.vel_ned_m_s, dtype=float),
            rate_frd_rad_s=None if rate is None else np.asarray(rate, dtype=float),
            extra_alt_var_m2=extra_var,
        )

    def _apply_range_sensor(
        self, state: VehicleState, r_ned_frd: np.ndarray, veh_ned: np.ndarray, ground_down_m: float
    ) -> tuple[float, float]:
        """DISTANCE_SENSOR (downward): cross-check or set the height above ground under the vehicle."""
        s = self.settings
        rng = state.range_to_ground_m
        if s.range_sensor == "off" or rng is None or not np.isfinite(rng) or rng <= 0:
            return ground_down_m, 0.0
        cos_tilt = float(r_ned_frd[2, 2])  # body down axis vs NED down
        if cos_tilt < np.cos(np.radians(s.range_max_tilt_deg)):
            return ground_down_m, 0.0
        height_from_range = rng * cos_tilt
        if s.range_sensor == "ground":
            return float(veh_ned[2] + height_from_range), 0.0
        mismatch = height_from_range - (ground_down_m - veh_ned[2])
        if abs(mismatch) > s.range_tolerance_m:
            log.debug("range sensor says %.1f m above ground, ground model %.1f m", height_from_range,
                      ground_down_m - veh_ned[2])
            return ground_down_m, float(mismatch**2)
        return ground_down_m, 0.0

    # ---- locating ---------------------------------------------------------------------------
    def anchor_pixel(self, detection: Detection) -> tuple[tuple[float, float], float]:
        """The pixel to locate for a box and the height of its 3-D point above the ground (m)."""
        x0, y0, x1, y1 = detection.box_xyxy_px
        if self.settings.box_anchor == "bottom_centre":
            return detection.bottom_centre_px, 0.0
        return ((x0 + x1) / 2.0, (y0 + y1) / 2.0), self.settings.target_height_m / 2.0

    def locate(self, detection: Detection, state: VehicleState) -> GeoTarget:
        """Locate one detection; raises :class:`GeoRejected` with a reason instead of nonsense."""
        uv, height_m = self.anchor_pixel(detection)
        return self.locate_pixel(uv, state, detection=detection, point_height_m=height_m)

    def locate_pixel(
        self,
        uv_px: tuple[float, float],
        state: VehicleState,
        *,
        detection: Detection | None = None,
        point_height_m: float = 0.0,
        pose: CameraPose | None = None,
    ) -> GeoTarget:
        """Locate the ground point under pixel ``uv_px`` whose 3-D point is ``point_height_m`` high."""
        if len(uv_px) != 2 or not all(np.isfinite(uv_px)):
            raise GeoRejected(GeoRejectReason.BAD_INPUT, f"pixel {uv_px!r} is not two finite numbers")
        p = pose if pose is not None else self.pose(state)
        assert self._origin is not None
        s = self.settings
        uv = np.asarray(uv_px, dtype=float)
        ray = self.camera.optical_rays(uv[None, :])[0] @ p.r_ned_optical.T
        depression_deg = float(np.degrees(np.arcsin(np.clip(ray[2], -1.0, 1.0))))
        if depression_deg < s.min_depression_deg:
            raise GeoRejected(GeoRejectReason.ABOVE_HORIZON,
                              f"ray is {depression_deg:.1f} deg below the horizon (< {s.min_depression_deg})")
        cam = p.cam_pos_ned_m
        slant, plane_down, known = self._intersect(ray, p, point_height_m)
        point = cam + slant * ray
        pos_ned = np.array([point[0], point[1], plane_down])
        flat_var = 0.0 if known else s.flat_ground_sigma_m**2
        cov = horizontal_covariance(self.camera, uv, cam, p.r_ned_frd, p.r_ned_optical,
                                    plane_down - point_height_m, self._errors_with(p, flat_var), p.vel_ned_m_s,
                                    p.rate_frd_rad_s)
        if not np.all(np.isfinite(cov)):
            raise GeoRejected(GeoRejectReason.ABOVE_HORIZON, "ray too close to the horizon for an error bound")
        lat, lon, _ = ned_to_geodetic(pos_ned, self._origin)
        alt_amsl = self._origin.alt_amsl_m - plane_down
        v_acc = float(np.sqrt(s.sigma_ground_height_m**2 + p.extra_alt_var_m2 + flat_var))
        return GeoTarget(
            detection=detection if detection is not None else Detection(_point_box(uv), 1.0),
            t_boot_ms=state.t_boot_ms,
            lat_deg=float(lat),
            lon_deg=float(lon),
            alt_amsl_m=float(alt_amsl),
            pos_ned_m=(float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2])),
            cov_ne_m2=((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
            h_acc_m=float(np.sqrt(np.trace(cov))),
            v_acc_m=v_acc,
            ground_range_m=float(np.hypot(point[0] - cam[0], point[1] - cam[1])),
        )

    def ground_points(self, uv_px: np.ndarray, pose: CameraPose, point_height_m: float = 0.0) -> np.ndarray:
        """(K, 2) pixels of one pose -> (K, 3) NED ground points (NaN where rejected); no uncertainty
        (for calibration, which locates the same pixels many times)."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        return self.ground_points_of_poses(uv, [pose], np.zeros(len(uv), dtype=int), point_height_m)

    def ground_points_of_poses(self, uv_px: np.ndarray, poses: Sequence[CameraPose], pose_index: np.ndarray,
                               point_height_m: float = 0.0) -> np.ndarray:
        """(N, 2) pixels, each of ``poses[pose_index[n]]`` -> (N, 3) NED ground points (NaN where
        rejected), every ray through the terrain in one batch (:func:`intersect_rays_with_surface`)."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        index = np.asarray(pose_index, dtype=int)
        out = np.full((len(uv), 3), np.nan)
        if not len(uv):
            return out
        r_ned_optical = np.stack([p.r_ned_optical for p in poses])[index]  # (N, 3, 3)
        rays = np.einsum("nij,nj->ni", r_ned_optical, self.camera.optical_rays(uv))
        cams = np.stack([p.cam_pos_ned_m for p in poses])[index]
        ground = np.array([p.ground_down_m for p in poses])[index]
        steep = np.degrees(np.arcsin(np.clip(rays[:, 2], -1.0, 1.0))) >= self.settings.min_depression_deg
        ok = steep & (ground - cams[:, 2] > 0.0)  # a camera not above its ground model locates nothing
        max_range = self.settings.max_range_m
        if not self._uses_terrain():  # flat: one division per ray
            with np.errstate(divide="ignore", invalid="ignore"):
                slant = (ground - point_height_m - cams[:, 2]) / rays[:, 2]
            ok &= np.isfinite(slant) & (slant > 0) & (slant <= max_range)
            out[ok, :2] = cams[ok, :2] + slant[ok, None] * rays[ok, :2]
            out[ok, 2] = ground[ok]
            return out
        rows = np.flatnonzero(ok)
        flat = ground[rows]

        def surface(ne: np.ndarray, ray: np.ndarray) -> np.ndarray:  # each ray's flat plane where unknown
            down = self._terrain_down_at(ne, np.nan)
            return np.where(np.isfinite(down), down, flat[ray]) - point_height_m

        slant = intersect_rays_with_surface(cams[rows], rays[rows], surface, max_range)
        hit = np.isfinite(slant) & (slant > 0) & (slant <= max_range)
        rows, slant = rows[hit], slant[hit]
        pts = cams[rows] + slant[:, None] * rays[rows]
        down = self._terrain_down_at(pts[:, :2], np.nan)
        out[rows, :2] = pts[:, :2]
        out[rows, 2] = np.where(np.isfinite(down), down, ground[rows])
        return out

    def _intersect(self, ray: np.ndarray, p: CameraPose, point_height_m: float) -> tuple[float, float, bool]:
        """``(slant_range_m, ground_down_m at the hit, terrain known there)`` of a unit NED ray whose
        3-D point lies ``point_height_m`` above the ground; raises :class:`GeoRejected` when there is
        no sensible hit. ``known`` is False where the flat plane stood in for the terrain."""
        s = self.settings
        cam = p.cam_pos_ned_m
        if p.ground_down_m - cam[2] <= 0.0:
            raise GeoRejected(GeoRejectReason.CAMERA_BELOW_GROUND,
                              f"camera is {cam[2] - p.ground_down_m:.1f} m below the ground model")
        slant = (p.ground_down_m - point_height_m - cam[2]) / ray[2]
        plane_down = p.ground_down_m
        known = False
        if self._uses_terrain():
            def surface(ne: np.ndarray) -> np.ndarray:
                return self._terrain_down_at(ne, p.ground_down_m) - point_height_m

            hit = intersect_ray_with_surface(cam, ray, surface, s.max_range_m)
            if hit is None:
                raise GeoRejected(GeoRejectReason.BEYOND_MAX_RANGE,
                                  f"ray meets no terrain within {s.max_range_m:.0f} m")
            slant = hit
            hit_ne = (cam + hit * ray)[None, :2]
            plane_down = float(surface(hit_ne)[0]) + point_height_m
            known = bool(np.isfinite(self._terrain_down_at(hit_ne, np.nan)[0]))
        if not np.isfinite(slant) or slant <= 0 or slant > s.max_range_m:
            raise GeoRejected(GeoRejectReason.BEYOND_MAX_RANGE,
                              f"slant range {slant:.0f} m exceeds max_range_m = {s.max_range_m:.0f}")
        return float(slant), float(plane_down), known

    def _errors_with(self, pose: CameraPose, flat_var_m2: float = 0.0) -> ErrorModel:
        """The error model with the pose's range-sensor mismatch and the unknown relief (m^2) added
        to the height variance."""
        extra = pose.extra_alt_var_m2 + flat_var_m2
        if extra <= 0.0:
            return self.errors
        e = self.errors
        return ErrorModel(e.sigma_pixel_px, e.sigma_roll_deg, e.sigma_pitch_deg, e.sigma_yaw_deg,
                          float(np.sqrt(e.sigma_altitude_m**2 + extra)), e.sigma_timing_ms)

    def locate_all(
        self, detections: Sequence[Detection], state: VehicleState
    ) -> tuple[list[GeoTarget], list[tuple[Detection, GeoRejected]]]:
        """Locate every detection of one frame set; never raises for a single bad one."""
        targets: list[GeoTarget] = []
        rejected: list[tuple[Detection, GeoRejected]] = []
        if not detections:
            return targets, rejected
        try:
            pose = self.pose(state)
        except GeoRejected as exc:
            return targets, [(d, exc) for d in detections]
        for det in detections:
            try:
                uv, height_m = self.anchor_pixel(det)
                targets.append(self.locate_pixel(uv, state, detection=det, point_height_m=height_m, pose=pose))
            except GeoRejected as exc:
                rejected.append((det, exc))
        return targets, rejected

    def footprint(self, state: VehicleState, margin_px: float = 0.0) -> GroundFootprint | None:
        """The camera's ground footprint for the tracker (None when no ground is in view)."""
        try:
            p = self.pose(state)
        except GeoRejected:
            return None
        return camera_footprint(self.camera, p.cam_pos_ned_m, p.q_ned_frd, p.ground_down_m,
                                p.gimbal_q_ned_cam, self.settings.max_range_m, margin_px=margin_px)
