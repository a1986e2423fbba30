"""Live synthetic cameras: the payload's :class:`~payload_app.sensors.camera.Camera` protocol,
rendered from the autopilot stub's TRUE trajectory.

One :class:`SyntheticScene` renders the world once per trigger time (cached) and the three
:class:`SyntheticCamera` objects (RGB, thermal, event) cut their modality out of it, so all
three are exactly aligned and exposed at the same instant. Time: the caller supplies
``sim_time_of(t_mono_ns) -> t_s``, the mapping from local ``time.monotonic_ns()`` to the stub's
sim time; the camera pose at a trigger is ``trajectory.state_at(t_s)`` (position + attitude)
through the TRUE camera model (:mod:`sitl.world.true_camera`: the payload's nominal camera with
the scenario's mount misalignment, focal and principal point errors). The exposure happens the
true latency (plus jitter) after the trigger; frames are stamped with the trigger or the
exposure time (:class:`~sitl.world.settings.LiveSettings`). Images are in the common plane
(301 x 391), so the synthetic source needs identity calibration.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Protocol

import numpy as np

from payload_app.geo.frames import GeoOrigin
from payload_app.geo.geolocate import build_camera
from payload_app.geo.settings import GeoSettings
from payload_app.sensors.camera import CameraError, RawFrame
from payload_app.types import Modality
from sitl.autopilot.trajectory import Trajectory, TrueState
from sitl.scenario import ErrorSettings, Scenario
from sitl.world.poses import TrajectoryPoses
from sitl.world.rasterize import CameraPose
from sitl.world.renderer import RenderedFrame, Renderer
from sitl.world.settings import LiveSettings
from sitl.world.true_camera import ExposureLatency, true_camera
from sitl.world.world import VehicleTruth, World


class TrueTrajectory(Protocol):
    """What the cameras need of :class:`sitl.autopilot.trajectory.Trajectory`."""

    def state_at(self, t_s: float) -> TrueState: ...


class SyntheticScene:
    """Renders the world along the true trajectory, once per trigger time, for three cameras.

    ``renderer`` should be built with the payload's nominal camera model; the true camera (the
    misalignment of ``settings`` and the camera errors of ``errors``) is applied here, and the
    exposure latency of both. ``renders`` counts the renders actually done.
    """

    def __init__(self, renderer: Renderer, trajectory: TrueTrajectory, sim_time_of: Callable[[int], float],
                 settings: LiveSettings | None = None, time_of_day: str | None = None, seed: int = 0,
                 errors: ErrorSettings | None = None) -> None:
        self.settings = settings or renderer.world.settings.live
        self.errors = errors or ErrorSettings()
        self.nominal_camera = renderer.camera
        self.true_camera = true_camera(renderer.camera, self.errors, self.settings)
        self.latency = ExposureLatency(self.errors, self.settings, seed)
        self.renderer = renderer.with_camera(self.true_camera)
        self.trajectory = trajectory
        self.poses = TrajectoryPoses(trajectory, self.true_camera)
        """The true camera pose source (one batched trajectory call per rendered frame)."""
        self.sim_time_of = sim_time_of
        self.time_of_day = time_of_day or renderer.world.settings.time_of_day
        self.thermal_washout = renderer.world.settings.thermal_washout
        """Rain on the cameras now (``WorldSettings.thermal_washout``; a fault script may change it in flight)."""
        self.seed = seed
        self.renders = 0
        self._cache: OrderedDict[int, RenderedFrame] = OrderedDict()
        self._lock = threading.Lock()

    @property
    def world(self) -> World:
        return self.renderer.world

    def pose_at(self, t_s: float) -> CameraPose:
        """True camera pose at sim time ``t_s`` (lever arm included)."""
        return self.poses(t_s)

    def exposure_time_s(self, t_trigger_mono_ns: int) -> float:
        """Sim time of the exposure belonging to a trigger (trigger + true latency)."""
        return float(self.sim_time_of(int(t_trigger_mono_ns))) + self.latency.latency_ms(t_trigger_mono_ns) / 1000.0

    def exposure_mono_ns(self, t_trigger_mono_ns: int) -> int:
        """Local monotonic time of the true exposure of a trigger."""
        return int(t_trigger_mono_ns) + round(self.latency.latency_ms(t_trigger_mono_ns) * 1e6)

    def stamp_ns(self, t_trigger_mono_ns: int) -> int:
        """``RawFrame.t_mono_ns`` for a trigger: the trigger time or the true exposure time."""
        if self.settings.stamp == "trigger":
            return int(t_trigger_mono_ns)
        return self.exposure_mono_ns(t_trigger_mono_ns)

    def frame_for(self, t_trigger_mono_ns: int) -> RenderedFrame:
        """The rendered frame of a trigger (rendered on first request, then cached)."""
        key = int(t_trigger_mono_ns)
        with self._lock:
            frame = self._cache.get(key)
            if frame is None:
                t_s = self.exposure_time_s(key)
                rng = np.random.default_rng([self.seed, 4001, key & 0x7FFFFFFFFFFFFFFF])
                frame = self.renderer.render(self.poses, t_s, self.time_of_day, rng, self.thermal_washout)
                self.renders += 1
                self._cache[key] = frame
                while len(self._cache) > self.settings.cache_frames:
                    self._cache.popitem(last=False)
            return frame

    def truth_at(self, t_s: float) -> list[VehicleTruth]:
        """Every vehicle's true position (local NED and lat/lon/alt AMSL) at sim time ``t_s``."""
        return self.world.truth_at(t_s)


class SyntheticCamera:
    """One modality of a :class:`SyntheticScene`, behind the payload's ``Camera`` protocol."""

    def __init__(self, scene: SyntheticScene, modality: Modality) -> None:
        if modality not in (Modality.RGB, Modality.THERMAL, Modality.EVENT):
            raise ValueError(f"synthetic camera modality must be RGB, THERMAL or EVENT, got {modality!r}")
        self.scene = scene
        self.modality: Modality = modality
        self._open = False
        self._seq = 0

    def open(self) -> None:
        self._open = True
        self._seq = 0

    def close(self) -> None:
        self._open = False

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        if not self._open:
            raise CameraError(f"synthetic {self.modality.name} camera is not open")
        try:
            frame = self.scene.frame_for(t_trigger_mono_ns)
        except (ValueError, ArithmeticError) as exc:
            raise CameraError(f"synthetic {self.modality.name} camera could not render: {exc}") from exc
        if self.modality == Modality.RGB:
            image = frame.rgb
        elif self.modality == Modality.THERMAL:
            image = frame.thermal_counts if self.scene.settings.thermal_output == "y16" else frame.thermal
        else:
            image = frame.event
        raw = RawFrame(self.modality, self.scene.stamp_ns(t_trigger_mono_ns), image, self._seq)
        self._seq += 1
        return raw


def synthetic_cameras(scene: SyntheticScene) -> tuple[SyntheticCamera, SyntheticCamera, SyntheticCamera]:
    """RGB, thermal and event cameras sharing ``scene``."""
    return (SyntheticCamera(scene, Modality.RGB), SyntheticCamera(scene, Modality.THERMAL),
            SyntheticCamera(scene, Modality.EVENT))


def scene_from_scenario(scenario: Scenario, sim_time_of: Callable[[int], float], geo: GeoSettings | None = None,
                        trajectory: TrueTrajectory | None = None) -> SyntheticScene:
    """The composition SITL needs: the scenario's world at its origin, the payload's nominal camera
    (from the ``[geo]`` settings it runs with) and the stub's true trajectory."""
    origin = GeoOrigin(scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_amsl_m)
    world = World(scenario.world, origin)
    renderer = Renderer(world, build_camera(geo or GeoSettings()))
    return SyntheticScene(renderer, trajectory or Trajectory(scenario), sim_time_of, seed=scenario.world.seed,
                          errors=scenario.errors)
