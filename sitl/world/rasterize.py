"""One render pass: the ground by ray casting into the ortho rasters, then the solids by painter's order.

Ground: every pixel's ray (from the payload's own :class:`~payload_app.geo.camera.CameraModel`:
its undistorted ``optical_rays`` rotated by its ``r_ned_optical``) meets the terrain; the hit
points index the orthographic rasters through ``cv2.remap``. Solids: all vertices go through the
model's ``r_ned_optical`` and ``project_optical`` (i.e. ``project_ned``) in one call; each prism is filled as
its silhouette (convex hull of its 2K vertices, side colour) and then its top face, far objects
first. Outputs are linear radiance (H, W, 3) float32, and for a full pass also the apparent
temperature (H, W) float32 in degrees C and an id buffer (H, W) int32 (vehicle id + 1, 0 else).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from payload_app.geo.camera import CameraModel
from payload_app.geo.frames import R_FRD_FROM_OPTICAL, rotation_from_quat
from sitl.world import appearance as ap
from sitl.world.ortho import LUMA_WEIGHTS, OrthoRasters
from sitl.world.scene import LightPool, SceneObject, static_objects, vehicle_object, with_sun_shadows
from sitl.world.traffic import VehiclePose
from sitl.world.world import World

SHIFT = 3
HIT_STRIDE_PX = 8
"""Pixel stride of the exact ray/terrain solution on non-flat ground (interpolated between)."""
SCALE = float(1 << SHIFT)
SIDE_SHADE = 0.62
POOL_BLUR_SIGMA_PX = 2.5
"""Soft edge of the headlight beams on the ground (Gaussian sigma, pixels)."""
POOL_BLUR_MARGIN_PX = 14
"""Beyond the reach of OpenCV's kernel for that sigma (radius 10 px for float32)."""
SKY_TEMP_C = -30.0


@dataclass(frozen=True)
class CameraPose:
    """Where the camera is: ``pos_ned_m`` (camera position, local NED metres of the world origin)
    and the vehicle attitude ``q_ned_frd`` (w, x, y, z), or a gimbal's ``gimbal_q_ned_cam``
    (camera FRD -> NED) that replaces mount and attitude, as in :class:`CameraModel`."""

    pos_ned_m: tuple[float, float, float]
    q_ned_frd: tuple[float, float, float, float]
    gimbal_q_ned_cam: tuple[float, float, float, float] | None = None


PoseAt = Callable[[float], CameraPose]
"""Camera pose as a function of sim time ``t_s`` (needed inside the exposure / event window).

A pose source may also offer ``many(times_s) -> list[CameraPose]`` (all times in one batched
call, e.g. one trajectory evaluation); :func:`poses_at` uses it when it is there."""


def poses_at(pose_at: PoseAt, times_s: Sequence[float]) -> list[CameraPose]:
    """The poses at every time of ``times_s`` (seconds): ``pose_at.many`` if offered, else one call each."""
    many = getattr(pose_at, "many", None)
    if callable(many):
        poses = list(many(np.asarray(times_s, dtype=float)))
        if len(poses) != len(times_s):
            raise ValueError(f"pose source gave {len(poses)} poses for {len(times_s)} times")
        return poses
    return [pose_at(float(t)) for t in times_s]


@dataclass(eq=False)
class PassResult:
    """Buffers of one pass (see module doc); ``silhouettes`` maps vehicle id -> (M, 2) projected vertices
    (full passes only: they feed the truth boxes); ``centre_ground_ned_m`` (3,) is the ground point at
    the image centre (NaN if sky)."""

    radiance: np.ndarray
    centre_ground_ned_m: np.ndarray
    temperature_c: np.ndarray | None = None
    ids: np.ndarray | None = None
    silhouettes: dict[int, np.ndarray] = field(default_factory=dict)


class Rasterizer:
    """Draws ``world`` as seen by ``camera``; static solids are cached per time of day."""

    def __init__(self, world: World, camera: CameraModel, rasters: OrthoRasters) -> None:
        self.world = world
        self.camera = camera
        self.rasters = rasters
        self._static: dict[str, tuple[list[SceneObject], np.ndarray, np.ndarray]] = {}
        k = camera.intrinsics
        u, v = np.meshgrid(np.arange(k.width_px, dtype=float), np.arange(k.height_px, dtype=float))
        self._grid_optical = camera.optical_rays(np.column_stack([u.ravel(), v.ravel()])).astype(np.float32).reshape(
            k.height_px, k.width_px, 3)
        # the mount half of CameraModel.r_ned_optical is constant: computed once, not per pass
        self._r_frd_optical = camera.mount.r_frd_cam @ R_FRD_FROM_OPTICAL
        self._r_cam_optical = camera.mount.r_boresight @ R_FRD_FROM_OPTICAL
        # coarse grid of the ray/terrain solution and its bilinear upsampling maps (per image size)
        h, w = k.height_px, k.width_px
        self._hit_rows = np.unique(np.r_[np.arange(0, h, HIT_STRIDE_PX), h - 1])
        self._hit_cols = np.unique(np.r_[np.arange(0, w, HIT_STRIDE_PX), w - 1])
        map_r = np.interp(np.arange(h), self._hit_rows, np.arange(len(self._hit_rows))).astype(np.float32)
        map_c = np.interp(np.arange(w), self._hit_cols, np.arange(len(self._hit_cols))).astype(np.float32)
        self._hit_map_x, self._hit_map_y = np.meshgrid(map_c, map_r)
        self._hit_flat = (self._hit_rows[:, None] * w + self._hit_cols[None, :]).ravel()

    def r_ned_optical(self, pose: CameraPose) -> np.ndarray:
        """``CameraModel.r_ned_optical`` of ``pose`` (3x3, optical -> NED), the mount part cached."""
        if pose.gimbal_q_ned_cam is not None:
            return rotation_from_quat(pose.gimbal_q_ned_cam, "gimbal_q_ned_cam").as_matrix() @ self._r_cam_optical
        return rotation_from_quat(pose.q_ned_frd, "q_ned_frd").as_matrix() @ self._r_frd_optical

    def project(self, points_ned_m: np.ndarray, pose: CameraPose, r_ned_optical: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """``CameraModel.project_ned`` with the pass's rotation computed once (same maths:
        world -> optical by ``r_ned_optical``, then the model's own ``project_optical``)."""
        return self.camera.project_optical((np.asarray(points_ned_m) - np.asarray(pose.pos_ned_m)) @ r_ned_optical)

    def static_for(self, time_of_day: str) -> tuple[list[SceneObject], np.ndarray, np.ndarray]:
        """Static objects for ``time_of_day``, their centres (N, 3) and bounding radii (N,) in metres."""
        if time_of_day not in self._static:
            objs = static_objects(self.world, time_of_day)
            centres = np.array([o.centre_ned_m for o in objs]).reshape(-1, 3)
            radii = np.array([np.linalg.norm(o.verts_ned_m - o.centre_ned_m, axis=1).max() for o in objs])
            self._static[time_of_day] = (objs, centres, radii.reshape(-1))
        return self._static[time_of_day]

    def _visible_static(self, time_of_day: str, pose: CameraPose, r_ned_optical: np.ndarray, lo: np.ndarray,
                        hi: np.ndarray, gsd_m: float) -> list[SceneObject]:
        """Static objects whose bounding sphere may reach into the image."""
        objs, centres, radii = self.static_for(time_of_day)
        cand = np.flatnonzero(np.all((centres[:, :2] >= lo) & (centres[:, :2] <= hi), axis=1))
        if not cand.size:
            return []
        uv, front = self.project(centres[cand], pose, r_ned_optical)
        k = self.camera.intrinsics
        r_px = 2.0 * radii[cand] / max(gsd_m, 1e-3) + 4.0
        with np.errstate(invalid="ignore"):
            ok = front & (uv[:, 0] > -r_px) & (uv[:, 0] < k.width_px + r_px) & (uv[:, 1] > -r_px) & (
                uv[:, 1] < k.height_px + r_px)
        return [objs[i] for i in cand[ok]]

    def _sample(self, raster: np.ndarray, res_m: float, ne: np.ndarray) -> np.ndarray:
        px = self.rasters.to_px(ne, res_m)
        c = np.clip(np.round(px[..., 0]).astype(int), 0, raster.shape[1] - 1)
        r = np.clip(np.round(px[..., 1]).astype(int), 0, raster.shape[0] - 1)
        return raster[r, c]

    def _ground_hits(self, pos: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(H, W) float32 north and east of each pixel's ground hit, and its validity (below horizon)."""
        if self.world.terrain.is_flat:
            rd = rays[..., 2]
            valid = rd > 1e-6
            t = np.float32(-pos[2]) / np.where(valid, rd, np.float32(1.0))
            valid &= t > 0
            t = np.where(valid, t, np.float32(0.0))
            return np.float32(pos[0]) + t * rays[..., 0], np.float32(pos[1]) + t * rays[..., 1], valid
        h, w = rays.shape[:2]
        # The hit distance along the ray is smooth over the image: solve on every
        # HIT_STRIDE_PX-th pixel (plus the last row and column) and interpolate it bilinearly.
        rows, cols = self._hit_rows, self._hit_cols
        coarse_rays = rays.reshape(-1, 3)[self._hit_flat].astype(np.float64)
        pts = self.world.terrain.intersect(pos, coarse_rays)
        if not np.isfinite(pts[:, 0]).all():  # horizon in view: solve every pixel
            full = self.world.terrain.intersect(pos, rays.reshape(-1, 3))
            valid = np.isfinite(full[:, 0])
            full[~valid] = 0.0
            hits = full.astype(np.float32)
            return hits[:, 0].reshape(h, w), hits[:, 1].reshape(h, w), valid.reshape(h, w)
        dist = np.linalg.norm(pts - pos[None, :], axis=1) / np.linalg.norm(coarse_rays, axis=1)
        along = cv2.remap(dist.reshape(len(rows), len(cols)).astype(np.float32), self._hit_map_x, self._hit_map_y,
                          cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        north = np.float32(pos[0]) + along * rays[..., 0]
        east = np.float32(pos[1]) + along * rays[..., 1]
        return north.astype(np.float32, copy=False), east.astype(np.float32, copy=False), np.ones((h, w), bool)

    @staticmethod
    def _view_bounds(north: np.ndarray, east: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """North/east bounding box (lo, hi) of the ground seen, from the image border, plus a margin."""
        border = np.concatenate([
            np.stack([north[0], east[0], valid[0]], 1), np.stack([north[-1], east[-1], valid[-1]], 1),
            np.stack([north[:, 0], east[:, 0], valid[:, 0]], 1), np.stack([north[:, -1], east[:, -1], valid[:, -1]], 1),
        ])
        ok = border[border[:, 2] > 0, :2]
        if not len(ok):
            return np.zeros(2), np.zeros(2)
        return ok.min(axis=0) - 40.0, ok.max(axis=0) + 40.0

    def view_bounds(self, pose: CameraPose, margin_m: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
        """North/east box (lo, hi) around the ground seen from ``pose`` (from 40 border rays)."""
        k = self.camera.intrinsics
        u = np.linspace(0, k.width_px - 1, 10)
        v = np.linspace(0, k.height_px - 1, 10)
        border = np.concatenate([np.stack([u, np.zeros(10)], 1), np.stack([u, np.full(10, k.height_px - 1.0)], 1),
                                 np.stack([np.zeros(10), v], 1), np.stack([np.full(10, k.width_px - 1.0), v], 1)])
        rays = self.camera.pixel_rays_ned(border, pose.q_ned_frd, pose.gimbal_q_ned_cam)
        pts = self.world.terrain.intersect(np.asarray(pose.pos_ned_m, dtype=np.float64), rays)
        ok = pts[np.isfinite(pts[:, 0]), :2]
        if not len(ok):
            return np.zeros(2), np.zeros(2)
        return ok.min(axis=0) - margin_m, ok.max(axis=0) + margin_m

    def vehicle_objects(self, vehicles: list[VehiclePose], time_of_day: str, lo: np.ndarray, hi: np.ndarray
                        ) -> list[tuple[SceneObject, list[LightPool], VehiclePose]]:
        """Scene objects (and headlight pools) of the vehicles whose centre lies in the box lo..hi,
        with their sun shadows cast when the sun shines (they move with the objects)."""
        lamps = ap.illumination(time_of_day).lamps
        out = []
        for p in vehicles:
            if lo[0] <= p.north_m <= hi[0] and lo[1] <= p.east_m <= hi[1]:
                under = float(self.world.ground_down_m(p.north_m, p.east_m))
                obj, pools = vehicle_object(self.world.spec(p.vehicle_id), p, under, time_of_day, lamps)
                out.append((obj, pools, p))
        illum = ap.illumination(time_of_day)
        if out and illum.shadow_strength > 0:
            cast = with_sun_shadows([obj for obj, _, _ in out], self.rasters.sun_away_ne(), illum.sun_elevation_deg)
            out = [(obj, pools, p) for obj, (_, pools, p) in zip(cast, out, strict=True)]
        return out

    def render_pass(self, pose: CameraPose, dynamic: list[SceneObject], pools: list[LightPool], time_of_day: str,
                    full: bool) -> PassResult:
        """Render the static world plus the ``dynamic`` objects (vehicles) and headlight ``pools``.

        ``full``: linear RGB radiance (H, W, 3) plus temperature and ids; else only the
        luminance (H, W) (event-camera sub-frames).
        """
        cam, ras = self.camera, self.rasters
        illum = ap.illumination(time_of_day)
        h, w = cam.intrinsics.height_px, cam.intrinsics.width_px
        pos = np.asarray(pose.pos_ned_m, dtype=np.float64)
        r_ned_optical = self.r_ned_optical(pose)
        rays = cv2.transform(self._grid_optical, r_ned_optical.astype(np.float32))  # (H, W, 3) NED rays
        north, east, valid = self._ground_hits(pos, rays)
        # level of detail from the ground sampling distance at the image centre
        cy, cx = h // 2, w // 2
        gsd = float(np.hypot(north[cy, cx + 1] - north[cy, cx], east[cy, cx + 1] - east[cy, cx]))
        res = ras.res_m
        far = gsd > 1.6 * res
        if full:
            albedo_src, albedo_res = (ras.albedo_half, 2 * res) if far else (ras.albedo, res)
        else:
            albedo_src, albedo_res = (ras.luma_half, 2 * res) if far else (ras.luma, res)
        half = np.float32(ras.half_m)
        map_x = (east + half) * np.float32(1 / albedo_res) - np.float32(0.5)
        map_y = (half - north) * np.float32(1 / albedo_res) - np.float32(0.5)
        albedo = cv2.remap(albedo_src, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        albedo = albedo.astype(np.float32) * np.float32(1 / 255)
        map2_x = (east + half) * np.float32(0.5 / res) - np.float32(0.5)
        map2_y = (half - north) * np.float32(0.5 / res) - np.float32(0.5)
        light = np.full((h, w), illum.scene_light, np.float32)
        vehicle_shadow = None
        if illum.shadow_strength > 0:
            shadow = cv2.remap(ras.shadow_for(time_of_day), map2_x, map2_y, cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)
            if dynamic:
                vehicle_shadow = self._vehicle_shadows(dynamic, pose, r_ned_optical, (h, w), illum)
                shadow = np.maximum(shadow, vehicle_shadow)
            light *= 1.0 - np.float32(illum.shadow_strength) * shadow
        if illum.lamps > 0:
            lamps = cv2.remap(ras.lamps, map2_x, map2_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            light += illum.lamps * lamps
        if pools:
            light += self._pools(pools, pose, r_ned_optical, (h, w))
        radiance = albedo * (light[..., None] if full else light)
        sky = ~valid
        if sky.any():
            sky_rgb = np.array(illum.sky_rgb, np.float32) * max(illum.scene_light, 0.02)
            radiance[sky] = sky_rgb if full else float(sky_rgb @ LUMA_WEIGHTS)

        temperature = ids = None
        centre = np.full(3, np.nan)
        if full:
            temp_src = ras.temperature(time_of_day)
            temperature = np.asarray(cv2.remap(temp_src, map2_x, map2_y, cv2.INTER_LINEAR,
                                               borderMode=cv2.BORDER_REFLECT), np.float32)
            temperature[sky] = SKY_TEMP_C
            if vehicle_shadow is not None:  # ground shaded by a vehicle is cooler
                temperature -= np.float32(0.5 * ap.SHADOW_COOLING_C[time_of_day]) * vehicle_shadow
            ids = np.zeros((h, w), np.int32)
            if valid[cy, cx]:
                n_c, e_c = float(north[cy, cx]), float(east[cy, cx])
                centre = np.array([n_c, e_c, float(self.world.ground_down_m(n_c, e_c))])
        result = PassResult(radiance, centre, temperature, ids)
        lo, hi = self._view_bounds(north, east, valid)
        drawn = self._visible_static(time_of_day, pose, r_ned_optical, lo, hi, gsd) + dynamic
        self._draw_objects(drawn, pose, r_ned_optical, time_of_day, result)
        return result

    def _vehicle_shadows(self, dynamic: list[SceneObject], pose: CameraPose, r_ned_optical: np.ndarray,
                         shape_hw: tuple[int, int], illum: ap.Illumination) -> np.ndarray:
        """0 or 1 (H, W) sun shadow the vehicles cast on the ground around them (hard-edged: OpenCV
        antialiases 8-bit images only, so ``LINE_AA`` would fill this float buffer as ``LINE_8`` does).

        The shadows are the vehicles' ground polygons (:func:`~sitl.world.scene.with_sun_shadows`:
        cast once per frame by :meth:`vehicle_objects`, or here for objects built without), drawn
        under the vehicles (they are painted over it).
        """
        buf = np.zeros(shape_hw, np.float32)
        vehicles = [o for o in dynamic if o.label >= 0 and len(o.verts_ned_m)]
        if not vehicles:
            return buf
        if any(o.shadow_ned_m is None for o in vehicles):
            vehicles = with_sun_shadows(vehicles, self.rasters.sun_away_ne(), illum.sun_elevation_deg)
        polygons = [o.shadow_ned_m for o in vehicles if o.shadow_ned_m is not None]
        sizes = [len(p) for p in polygons]
        uv, _ = self.project(np.concatenate(polygons), pose, r_ned_optical)
        good = np.isfinite(uv).all(axis=1)
        good[good] = np.abs(uv[good]).max(axis=1) < 1e5
        ends = np.cumsum(sizes)
        good_polygon = np.logical_and.reduceat(good, ends - sizes).tolist()
        fixed = _fixed(np.nan_to_num(uv))
        for a, b, ok in zip((ends - sizes).tolist(), ends.tolist(), good_polygon, strict=True):
            if ok:  # the projection of a convex ground polygon in front of the camera is convex
                cv2.fillConvexPoly(buf, fixed[a:b], 1.0, cv2.LINE_8, SHIFT)
        return buf

    def _pools(self, pools: list[LightPool], pose: CameraPose, r_ned_optical: np.ndarray, shape_hw: tuple[int, int]
               ) -> np.ndarray:
        """Irradiance (H, W) of the headlight beams on the ground, soft-edged."""
        buf = np.zeros(shape_hw, np.float32)
        verts = np.concatenate([pl.polygon_ned_m for pl in pools])
        uv, _ = self.project(verts, pose, r_ned_optical)
        lo = np.array([np.inf, np.inf])
        hi = -lo
        for k, pl in enumerate(pools):
            q = uv[4 * k: 4 * k + 4]
            if np.isfinite(q).all() and np.abs(q).max() < 1e5:
                cv2.fillConvexPoly(buf, _fixed(q), float(pl.irradiance), cv2.LINE_AA, SHIFT)
                lo, hi = np.minimum(lo, q.min(axis=0)), np.maximum(hi, q.max(axis=0))
        # blur only the box around the beams drawn, with a margin beyond the kernel's reach over
        # zeros: the same values as blurring the whole buffer (outside it all stays 0)
        h, w = shape_hw
        m = POOL_BLUR_MARGIN_PX
        if not np.isfinite(lo).all() or hi[0] < -m or hi[1] < -m or lo[0] > w + m or lo[1] > h + m:
            return buf
        c0, r0 = max(int(lo[0]) - m, 0), max(int(lo[1]) - m, 0)
        c1, r1 = min(int(hi[0]) + m + 2, w), min(int(hi[1]) + m + 2, h)
        buf[r0:r1, c0:c1] = cv2.GaussianBlur(buf[r0:r1, c0:c1], (0, 0), POOL_BLUR_SIGMA_PX)
        return buf

    def _draw_objects(self, drawn: list[SceneObject], pose: CameraPose, r_ned_optical: np.ndarray, time_of_day: str,
                      out: PassResult) -> None:
        if not drawn:
            return
        ras = self.rasters
        illum = ap.illumination(time_of_day)
        luma = out.radiance.ndim == 2
        pos = np.asarray(pose.pos_ned_m, dtype=np.float64)
        centres = np.array([o.centre_ned_m for o in drawn])
        order = np.argsort(-np.linalg.norm(centres - pos, axis=1), kind="stable")
        verts = np.concatenate([o.verts_ned_m for o in drawn])
        uv, _ = self.project(verts, pose, r_ned_optical)
        base = np.cumsum([0] + [len(o.verts_ned_m) for o in drawn])
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(uv) <= 1e5).all(axis=1)  # behind the camera (NaN) or far outside
        bad_cum = np.concatenate([[0], np.cumsum(bad)])
        fixed_all = np.round(np.nan_to_num(uv) * SCALE).astype(np.int32)
        # light on each object: scene light, daytime shadow and street lamps at its position
        light = np.full(len(drawn), illum.scene_light, np.float32)
        if illum.shadow_strength > 0:
            light *= 1.0 - illum.shadow_strength * self._sample(ras.shadow_for(time_of_day), 2 * ras.res_m,
                                                                centres[:, :2])
        if illum.lamps > 0:
            light += illum.lamps * self._sample(ras.lamps, 2 * ras.res_m, centres[:, :2])
        sun = None
        if illum.shadow_strength > 0:  # direction to the sun (NED)
            el, az = np.radians(illum.sun_elevation_deg), ras.sun_azimuth_rad
            sun = np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), -np.sin(el)])
        glints: dict[tuple[int, int], float] = {}
        if sun is not None:  # every glass face's glint in one array operation
            keys = [(i, j) for i, o in enumerate(drawn) for j, sd in enumerate(o.solids)
                    if sd.mirror_normal_ned is not None]
            if keys:
                normals = np.array([drawn[i].solids[j].mirror_normal_ned for i, j in keys], dtype=np.float64)
                to_camera = pos[None, :] - centres[[i for i, _ in keys]]
                glints = dict(zip(keys, _glints(normals, sun, to_camera).tolist(), strict=True))
        # plain Python numbers in the loop (numpy scalar indexing costs more than the drawing)
        base_l, bad_l, light_l = base.tolist(), bad_cum.tolist(), light.tolist()
        radiance, temperature, ids = out.radiance, out.temperature_c, out.ids
        silhouettes = ids is not None  # the truth boxes come from full passes only
        line8 = cv2.LINE_8
        for i in order.tolist():
            obj = drawn[i]
            label = obj.label
            label_value = label + 1 if label >= 0 else 0
            hull_ranges = []
            b0 = base_l[i]
            offs = obj.offsets.tolist()
            for j, solid in enumerate(obj.solids):
                a, b = b0 + offs[j], b0 + offs[j + 1]
                if bad_l[b] != bad_l[a]:
                    continue
                fixed = fixed_all[a:b]
                hull = cv2.convexHull(fixed)
                top = fixed[(b - a) // 2:]
                emissive = solid.emissive
                gain = 1.0 if emissive else light_l[i]
                side_gain = gain if emissive else gain * SIDE_SHADE
                if luma:
                    top_rgb: tuple[float, ...] = (gain * solid.top_luma,)
                    side_rgb: tuple[float, ...] = (side_gain * solid.side_luma,)
                else:
                    top_rgb = tuple(c * gain for c in solid.top_rgb)
                    side_rgb = tuple(c * side_gain for c in solid.side_rgb)
                if glints and solid.mirror_normal_ned is not None:
                    glint = glints[(i, j)] * gain
                    if glint > 0.0:
                        top_rgb = tuple(c + glint for c in top_rgb)
                cv2.fillConvexPoly(radiance, hull, side_rgb, line8, SHIFT)
                cv2.fillConvexPoly(radiance, top, top_rgb, line8, SHIFT)
                if temperature is not None:
                    cv2.fillConvexPoly(temperature, hull, solid.side_temp_c, line8, SHIFT)
                    cv2.fillConvexPoly(temperature, top, solid.top_temp_c, line8, SHIFT)
                if ids is not None:
                    cv2.fillConvexPoly(ids, hull, label_value, line8, SHIFT)
                if silhouettes and label >= 0 and not emissive:
                    hull_ranges.append(uv[a:b])
            if hull_ranges:
                out.silhouettes[label] = np.concatenate(hull_ranges)


GLINT_WIDTH_DEG = 7.0
GLINT_PEAK = 3.0
"""Specular sun glint off glass: peak radiance (daylight white = 1) and angular width."""


def _glints(normals_ned: np.ndarray, sun_ned: np.ndarray, to_camera_ned: np.ndarray) -> np.ndarray:
    """(N,) radiance added by the sun (3,) mirrored in glass faces of unit ``normals_ned`` (N, 3)
    towards the camera (``to_camera_ned`` (N, 3), from each face's object to the camera)."""
    mirrored = 2.0 * (normals_ned @ sun_ned)[:, None] * normals_ned - sun_ned[None, :]
    dist = np.maximum(np.linalg.norm(to_camera_ned, axis=1), 1e-9)
    cos_a = np.clip(np.einsum("ij,ij->i", mirrored, to_camera_ned) / dist, -1.0, 1.0)
    angle_deg = np.degrees(np.arccos(cos_a))
    return np.where(angle_deg > 3 * GLINT_WIDTH_DEG, 0.0, GLINT_PEAK * np.exp(-((angle_deg / GLINT_WIDTH_DEG) ** 2)))


def _fixed(uv: np.ndarray) -> np.ndarray:
    """Float pixel coordinates -> int32 fixed point for OpenCV drawing with ``shift=SHIFT``."""
    return np.round(uv * SCALE).astype(np.int32)
