"""The tri-modal renderer: one frame time -> aligned RGB, thermal and event images plus truth.

For a frame at sim time ``t_s`` the scene is rendered at ``events.substeps`` sub-times spanning
the event window centred at ``t_s`` (the middle one, at ``t_s``, is a full pass with
temperatures and vehicle ids). Then, as the three sensors would:

* RGB: radiance through the optics (motion blur along the image motion during the exposure:
  the camera's own over the whole frame, each moving vehicle's over it and its lamps, by
  :mod:`sitl.world.motion_blur`; a slight defocus), auto exposure (the analogue gain that
  brings the mean level to a target, capped per time of day, so night frames stay dark), shot
  noise (sqrt of the photo-electrons) and read noise scaled by that gain, a square-root tone
  curve (close to sRGB gamma, cheaper) and a little readout noise; uint8 (H, W, 3).
* Thermal: apparent temperature through the LWIR optics (blur, bolometer lag), then the core's
  own non-uniformities: fixed-pattern noise (columns and pixels), vignetting (warm housing:
  offset growing to the corners), the residual non-uniformity that drifts after each shutter
  NUC, and temporal noise (NETD); Y16 counts in centi-kelvin (``(T + 273.15) * 100``, as
  radiometric FLIR cores report) and 8 bits through the payload's percentile AGC.
* Event: log-luminance change over the sub-steps (:mod:`sitl.world.event_sim`), continuing the
  sensor's per-pixel state from the previous render (a mission or a dataset sequence is one
  continuous recording): the events themselves (what a live event camera streams) and, on first
  use, their frame binned with the payload's encoding (128 neutral, ON brighter, OFF darker).

All images are in the common plane of the camera model (301 x 391 by default).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from payload_app.geo.camera import CameraModel
from payload_app.sensors.agc import agc_linear, percentile_limits
from payload_app.sensors.events import EventArrays, bin_polarity
from payload_app.types import FRAME_CHANNELS
from sitl.world import appearance as ap
from sitl.world.event_sim import EventSimulator
from sitl.world.motion_blur import MovingLayer, blur_moving_layers, line_kernel
from sitl.world.ortho import OrthoRasters
from sitl.world.rasterize import CameraPose, PassResult, PoseAt, Rasterizer, poses_at
from sitl.world.scene import LightPool, SceneObject
from sitl.world.settings import RenderSettings
from sitl.world.traffic import VehiclePose
from sitl.world.truth import TruthBox, truth_boxes
from sitl.world.world import World

LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
BOLOMETER_LAG_S = 0.008
VEHICLE_MID_HEIGHT_M = 0.8
"""Height above the ground of the point whose image motion a moving vehicle's blur follows."""


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One tri-modal frame at sim time ``t_s``.

    ``rgb`` (H, W, 3) uint8; ``thermal_counts`` (H, W) uint16 centi-kelvin; ``thermal`` (H, W)
    uint8 after AGC; ``events`` the DVS events of the window around ``t_s`` (``t_us``: sim
    microseconds) and :attr:`event` their (H, W) uint8 polarity frame; ``truth`` every vehicle
    drawn; ``pose`` the camera pose at ``t_s``.
    """

    t_s: float
    time_of_day: str
    rgb: np.ndarray
    thermal_counts: np.ndarray
    thermal: np.ndarray
    events: EventArrays
    truth: tuple[TruthBox, ...]
    pose: CameraPose
    thermal_washout: float = 0.0
    """Rain's wash-out of the LWIR contrasts in this frame (:func:`sitl.world.appearance.washed_out_c`)."""
    thermal_span_counts: float = 0.0
    """High less low percentile of ``thermal_counts`` (the AGC's, before it stretches them)."""

    @cached_property
    def event(self) -> np.ndarray:
        """(H, W) uint8 polarity frame of :attr:`events` (the payload's binning), made on first use
        (a live event camera streams the events themselves)."""
        return bin_polarity(self.events, self.rgb.shape[:2])

    def events_about_exposure(self) -> EventArrays:
        """:attr:`events` with ``t_us`` relative to the exposure mid-time ``t_s`` (signed microseconds)."""
        e = self.events
        return EventArrays(e.x, e.y, e.p, e.t_us - round(self.t_s * 1e6))

    def stacked(self) -> np.ndarray:
        """The paper's 5-channel array (H, W, 5) uint8: RGB 0-2, thermal 3, event 4."""
        out = np.empty((*self.rgb.shape[:2], FRAME_CHANNELS), np.uint8)
        out[..., :3] = self.rgb
        out[..., 3] = self.thermal
        out[..., 4] = self.event
        return out


RENDER_STAGES: tuple[str, ...] = ("scene", "full_pass", "event_subpasses", "event_sim", "rgb_sensor",
                                  "thermal_sensor", "truth")
"""Stages of :meth:`Renderer.render`: poses and vehicle solids; the full pass (RGB radiance,
temperature, ids; also the event camera's middle sub-frame); the event camera's other
sub-frames; the DVS simulation (its binning is :attr:`RenderedFrame.event`, on first use); the
RGB and LWIR sensor models (thermal with its AGC); the truth boxes."""


def _no_clock() -> float:
    return 0.0


def _luminance(radiance: np.ndarray) -> np.ndarray:
    """(H, W) linear luminance of an (H, W, 3) radiance (Rec. 709) or an (H, W) luminance as is."""
    if radiance.ndim == 2:
        return radiance
    return cv2.transform(radiance, LUMA[None, :])


class Renderer:
    """Renders ``world`` through ``camera``; deterministic given the ``rng`` passed to :meth:`render`."""

    def __init__(self, world: World, camera: CameraModel, settings: RenderSettings | None = None,
                 rasters: OrthoRasters | None = None) -> None:
        self.world = world
        self.camera = camera
        self.settings = settings or world.settings.render
        self.rasters = rasters or OrthoRasters(world, self.settings.raster_m_px)
        self.rasterizer = Rasterizer(world, camera, self.rasters)
        shape = (camera.intrinsics.height_px, camera.intrinsics.width_px)
        self.shape_hw = shape
        self.events = EventSimulator(self.settings.events, shape, world.settings.seed)
        fpn_rng = np.random.default_rng([world.settings.seed, 12])
        self._thermal_fpn = (0.12 * fpn_rng.standard_normal(shape[1])[None, :]
                             + 0.05 * fpn_rng.standard_normal(shape)).astype(np.float32)
        # temporal noise is cut at a random offset out of a bank twice the image size (cheap)
        self._noise_bank = fpn_rng.standard_normal((2 * shape[0], 2 * shape[1], 3), dtype=np.float32)
        v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float32)
        r2 = ((u - shape[1] / 2) ** 2 + (v - shape[0] / 2) ** 2) / ((shape[1] / 2) ** 2 + (shape[0] / 2) ** 2)
        self._vignette = r2.astype(np.float32)
        self._nuc_fields: dict[int, np.ndarray] = {}
        self.time_stages = False
        """Measure the CPU time of each render stage (benchmarks)."""
        self.last_stage_cpu_s: dict[str, float] = {}
        """CPU seconds per stage of the last :meth:`render` with :attr:`time_stages` (keys :data:`RENDER_STAGES`)."""

    def with_camera(self, camera: CameraModel) -> Renderer:
        """A renderer sharing this one's world rasters, for another camera model."""
        return Renderer(self.world, camera, self.settings, self.rasters)

    def nuc_residual_c(self, t_s: float) -> np.ndarray:
        """(H, W) degrees C: the low-frequency non-uniformity ``t_s`` after the last shutter NUC.

        Zero right after a NUC, growing linearly until the next; each NUC cycle has its own
        smooth pattern (from the world seed and the cycle number).
        """
        s = self.settings
        h, w = self.shape_hw
        cycle = int(np.floor(t_s / s.thermal_nuc_period_s))
        phase = t_s / s.thermal_nuc_period_s - cycle
        field = self._nuc_fields.get(cycle)
        if field is None:
            coarse = np.random.default_rng([self.world.settings.seed, 13, cycle & 0x7FFFFFFF]).standard_normal((4, 5))
            field = cv2.resize(coarse.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
            if len(self._nuc_fields) >= 4:
                self._nuc_fields.clear()
            self._nuc_fields[cycle] = field
        return field * np.float32(s.thermal_nuc_drift_c * phase)

    def auto_exposure_gain(self, radiance: np.ndarray, illum: ap.Illumination) -> float:
        """Analogue gain bringing the mean linear level of ``radiance`` to the target, in [1, max]."""
        mean = float(radiance[::4, ::4].mean())
        return float(np.clip(self.settings.rgb_exposure_target / max(mean, 1e-9), 1.0, illum.gain))

    def sub_times_s(self, t_s: float) -> np.ndarray:
        es = self.settings.events
        return t_s - es.window_s / 2 + np.arange(es.substeps) * (es.window_s / (es.substeps - 1))

    def render(self, pose_at: PoseAt, t_s: float, time_of_day: str, rng: np.random.Generator,
               thermal_washout: float = 0.0) -> RenderedFrame:
        """Render the frame at sim time ``t_s`` (the camera pose comes from ``pose_at``).

        ``thermal_washout`` in [0, 1]: a wet scene, whose LWIR contrasts to the air rain has cut
        by that fraction (:func:`sitl.world.appearance.washed_out_c`; RGB and events unchanged).

        With :attr:`time_stages` set, :attr:`last_stage_cpu_s` then holds the CPU seconds of
        each stage of this render (:data:`RENDER_STAGES`); off by default (reading the process
        CPU clock is a system call that can stall a loaded machine).
        """
        clock = time.process_time if self.time_stages else _no_clock
        c0 = clock()
        illum = ap.illumination(time_of_day)
        times = self.sub_times_s(t_s)
        mid = len(times) // 2 if len(times) % 2 else -1
        # every pose this frame needs, in one call (one batched trajectory evaluation in SITL):
        # the frame time, the event sub-times, and the ends of the RGB exposure and bolometer lag
        blur_times = [t_s - illum.exposure_s / 2, t_s + illum.exposure_s / 2,
                      t_s - BOLOMETER_LAG_S / 2, t_s + BOLOMETER_LAG_S / 2]
        all_poses = poses_at(pose_at, [t_s, *(float(t) for t in times), *blur_times])
        pose, sub_poses, blur_poses = all_poses[0], all_poses[1:1 + len(times)], all_poses[1 + len(times):]
        lo, hi = self.rasterizer.view_bounds(pose, margin_m=30.0)
        built = self.rasterizer.vehicle_objects(self.world.vehicles_in(t_s, lo, hi), time_of_day, lo, hi)
        c1 = clock()
        passes: list[PassResult] = []
        full_pass_s = 0.0
        for k, t in enumerate(times):
            c = clock()
            objects, pools = self._vehicles_moved(built, float(t) - t_s)
            passes.append(self.rasterizer.render_pass(sub_poses[k], objects, pools, time_of_day, k == mid))
            if k == mid:
                full_pass_s = clock() - c
        if mid >= 0:
            full = passes[mid]
        else:
            c = clock()
            objects, pools = self._vehicles_moved(built, 0.0)
            full = self.rasterizer.render_pass(pose, objects, pools, time_of_day, True)
            full_pass_s = clock() - c
        assert full.temperature_c is not None and full.ids is not None
        c2 = clock()

        log_frames = [self.events.log_intensity(_luminance(p.radiance)) for p in passes]
        times_us = np.round(times * 1e6).astype(np.int64)
        events = self.events.simulate(log_frames, times_us, rng, darkness=1.0 - min(illum.scene_light * 4, 1.0))
        c3 = clock()

        rgb = self._rgb(full, blur_poses[0], blur_poses[1], illum, rng, [p for _, _, p in built])
        c4 = clock()
        counts = self._thermal_counts(full, blur_poses[2], blur_poses[3], t_s, rng,
                                      illum.ambient_c, thermal_washout)
        agc = self.settings.agc
        low, high = percentile_limits(counts, agc.low_percentile, agc.high_percentile)
        thermal = agc_linear(counts, low, high, agc.min_span_counts)
        c5 = clock()

        truths = {tr.vehicle_id: tr for tr in self.world.truth_at(t_s, set(full.silhouettes))}
        boxes = truth_boxes(full.ids, full.silhouettes, truths, self.settings.min_visible_px,
                            self.settings.max_occlusion)
        c6 = clock()
        if self.time_stages:
            self.last_stage_cpu_s = {
                "scene": c1 - c0, "full_pass": full_pass_s, "event_subpasses": c2 - c1 - full_pass_s,
                "event_sim": c3 - c2, "rgb_sensor": c4 - c3, "thermal_sensor": c5 - c4, "truth": c6 - c5,
            }
        return RenderedFrame(t_s, time_of_day, rgb, counts, thermal, events, tuple(boxes), pose, thermal_washout,
                             high - low)

    @staticmethod
    def _vehicles_moved(built: list[tuple[SceneObject, list[LightPool], VehiclePose]], dt_s: float
                        ) -> tuple[list[SceneObject], list[LightPool]]:
        """Vehicle objects ``dt_s`` after they were built (constant velocity over the event window)."""
        objects: list[SceneObject] = []
        pools: list[LightPool] = []
        for obj, obj_pools, pose in built:
            if pose.speed_m_s > 0 and dt_s != 0.0:
                d = pose.speed_m_s * dt_s * np.array([np.cos(pose.heading_rad), np.sin(pose.heading_rad), 0.0])
                objects.append(obj.moved(d))
                pools.extend(pl.moved(d) for pl in obj_pools)
            else:
                objects.append(obj)
                pools.extend(obj_pools)
        return objects, pools

    def _motion_between(self, start: CameraPose, end: CameraPose, point: np.ndarray) -> np.ndarray:
        """Image displacement (du, dv) of the ground ``point`` (3,) NED from pose ``start`` to ``end``."""
        if not np.isfinite(point).all():
            return np.zeros(2)
        uv = []
        for p in (start, end):
            q, _ = self.camera.project_ned(point[None], p.pos_ned_m, p.q_ned_frd, p.gimbal_q_ned_cam)
            uv.append(q[0])
        d = uv[1] - uv[0]
        return d if np.isfinite(d).all() else np.zeros(2)

    def _noise(self, rng: np.random.Generator, channels: int) -> np.ndarray:
        """(H, W, channels) standard normal noise: a random window of the noise bank, randomly flipped."""
        h, w = self.shape_hw
        r0, c0 = int(rng.integers(h)), int(rng.integers(w))
        ch = int(rng.integers(4 - channels)) if channels < 3 else 0
        window = self._noise_bank[r0:r0 + h, c0:c0 + w, ch:ch + channels]
        return window[::-1] if rng.random() < 0.5 else window

    def _moving_layers(self, full: PassResult, vehicles: list[VehiclePose], start: CameraPose, end: CameraPose,
                       exposure_s: float) -> list[MovingLayer]:
        """The moving vehicles drawn in ``full``, each with its image motion over the exposure
        (from ``start`` to ``end``, ``exposure_s`` long; the camera's motion included)."""
        moving = [(v, uv) for v in vehicles
                  if v.speed_m_s > 0 and (uv := full.silhouettes.get(v.vehicle_id)) is not None
                  and np.isfinite(uv).all()]
        if not moving:
            return []
        north = np.array([v.north_m for v, _ in moving])
        east = np.array([v.east_m for v, _ in moving])
        heading = np.array([v.heading_rad for v, _ in moving])
        half = 0.5 * exposure_s * np.array([v.speed_m_s for v, _ in moving])
        centre = np.column_stack([north, east, np.asarray(self.world.ground_down_m(north, east), float)
                                  - VEHICLE_MID_HEIGHT_M])
        step = np.column_stack([half * np.cos(heading), half * np.sin(heading), np.zeros(len(moving))])
        uv0, _ = self.camera.project_ned(centre - step, start.pos_ned_m, start.q_ned_frd, start.gimbal_q_ned_cam)
        uv1, _ = self.camera.project_ned(centre + step, end.pos_ned_m, end.q_ned_frd, end.gimbal_q_ned_cam)
        layers = []
        for (v, uv), motion in zip(moving, uv1 - uv0, strict=True):
            lo, hi = np.floor(uv.min(axis=0)), np.ceil(uv.max(axis=0)) + 1
            layers.append(MovingLayer(v.vehicle_id + 1, (int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])), motion))
        return layers

    def _rgb(self, full: PassResult, exposure_start: CameraPose, exposure_end: CameraPose, illum: ap.Illumination,
             rng: np.random.Generator, vehicles: list[VehiclePose]) -> np.ndarray:
        s = self.settings
        lin: np.ndarray = full.radiance
        if s.motion_blur and illum.exposure_s > 0:
            frame_motion = self._motion_between(exposure_start, exposure_end, full.centre_ground_ned_m)
            kernel = line_kernel(frame_motion)
            if kernel is not None:
                lin = cv2.filter2D(lin, -1, kernel, borderType=cv2.BORDER_REFLECT)
            layers = self._moving_layers(full, vehicles, exposure_start, exposure_end, illum.exposure_s)
            if layers and full.ids is not None:
                lin = blur_moving_layers(lin if kernel is not None else lin.copy(), full.radiance, full.ids, layers,
                                         frame_motion)
        if s.rgb_defocus_px > 0:
            lin = cv2.GaussianBlur(lin, (0, 0), s.rgb_defocus_px)
        gain = self.auto_exposure_gain(lin, illum)
        # photo-electrons: radiance x full well; shot noise sqrt(e), read noise; both through the gain
        fw = np.float32(s.rgb_full_well_e)
        sigma = np.sqrt(np.maximum(lin, 0.0) * (1.0 / fw) + np.float32((s.rgb_read_noise_e / fw) ** 2))
        lin = (lin + sigma * self._noise(rng, 3)) * np.float32(gain)
        img = np.sqrt(np.clip(lin, 0.0, 1.0)) * np.float32(255.0)
        if s.rgb_noise_sigma > 0:
            img += self._noise(rng, 3) * np.float32(s.rgb_noise_sigma)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def _thermal_counts(self, full: PassResult, lag_start: CameraPose, lag_end: CameraPose, t_s: float,
                        rng: np.random.Generator, ambient_c: float, washout: float) -> np.ndarray:
        assert full.temperature_c is not None
        temp: np.ndarray = ap.washed_out_c(full.temperature_c, ambient_c, washout) + self._thermal_fpn
        if self.settings.thermal_blur_px > 0:
            temp = cv2.GaussianBlur(temp, (0, 0), self.settings.thermal_blur_px)
        if self.settings.motion_blur:
            kernel = line_kernel(self._motion_between(lag_start, lag_end, full.centre_ground_ned_m))
            if kernel is not None:
                temp = cv2.filter2D(temp, -1, kernel, borderType=cv2.BORDER_REFLECT)
        temp += self._vignette * np.float32(self.settings.thermal_vignetting_c) + self.nuc_residual_c(t_s)
        temp += self._noise(rng, 1)[..., 0] * np.float32(self.settings.thermal_netd_c)
        return np.clip((temp + 273.15) * 100.0 + 0.5, 0, 65535).astype(np.uint16)
