"""The truth a ``sitl run`` writes beside the payload's reports.

* ``truth.geojson``: at each rendered frame's true exposure time, one Point per vehicle within the
  TRUE camera's ground footprint plus :data:`TRUTH_MARGIN_M` (seen or not), coordinates
  ``[lon_deg, lat_deg, alt_amsl_m]`` (the ground under the vehicle's centre). Properties:
  ``vehicle_id``, ``t_unix_s`` (the exposure instant, UNIX seconds), ``visible`` (true when the
  vehicle is drawn in the frame and labelled: enough visible pixels, not too occluded), ``kind``
  (car, van, truck, bus), ``moving`` (false for parked and waiting vehicles), ``speed_m_s``,
  ``heading_deg`` (clockwise from north) and ``t_sim_s`` (sim seconds since the stub started).
  Readers that predate ``visible`` must count a feature without it as visible.
* ``terrain.tif``: the world's true DEM (:mod:`sitl.world.dem`: EPSG:4326, float32 metres AMSL).
* ``truth_errors.json``: the scenario's ``[errors]`` as configured and as realised (true camera
  intrinsics and boresight, per-frame exposure latencies, the telemetry bias series at 1 Hz).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sitl.autopilot.errors import TelemetryErrors
from sitl.scenario import Scenario
from sitl.world.live import SyntheticScene
from sitl.world.renderer import RenderedFrame
from sitl.world.truth import footprint_ne_m, vehicles_near_footprint

TRUTH_MARGIN_M = 100.0
"""Vehicles this far outside the camera footprint are still listed (as not visible)."""


@dataclass(frozen=True)
class TruthVehicle:
    """One vehicle near one frame's footprint (see the module docstring for the fields)."""

    vehicle_id: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    visible: bool
    kind: str
    moving: bool
    speed_m_s: float
    heading_deg: float


@dataclass(frozen=True)
class TruthFrame:
    """Every vehicle within the footprint plus margin of one rendered frame, at its exposure."""

    t_unix_s: float
    t_sim_s: float
    latency_ms: float
    """True exposure latency after the stamped trigger of this frame."""
    vehicles: tuple[TruthVehicle, ...]
    t_exposure_mono_ns: int
    """Host-clock time of the exposure (``time.monotonic_ns()``)."""
    t_trigger_mono_ns: int
    """Host-clock time of the trigger it belongs to (the scene's cache key)."""


class TruthRecordingScene(SyntheticScene):
    """A :class:`SyntheticScene` that keeps the complete truth of every frame it renders."""

    def __init__(self, *args: Any, unix_of_mono_ns: Callable[[int], float], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._unix_of_mono_ns = unix_of_mono_ns
        self._truth: dict[int, TruthFrame] = {}

    @property
    def truth_frames(self) -> list[TruthFrame]:
        """The truth of every frame rendered and not forgotten, in time order."""
        with self._lock:
            frames = list(self._truth.values())
        return sorted(frames, key=lambda f: f.t_sim_s)

    def frame_for(self, t_trigger_mono_ns: int) -> RenderedFrame:
        renders = self.renders
        frame = super().frame_for(t_trigger_mono_ns)
        if self.renders != renders:  # a new render, not a cached one
            record = self._truth_of(frame, int(t_trigger_mono_ns))
            with self._lock:
                self._truth[int(t_trigger_mono_ns)] = record
        return frame

    def forget(self, t_trigger_mono_ns: int) -> None:
        """Drop the truth of a frame rendered but never exposed (a camera rig's unused render ahead)."""
        with self._lock:
            self._truth.pop(int(t_trigger_mono_ns), None)

    def _truth_of(self, frame: RenderedFrame, t_trigger_mono_ns: int) -> TruthFrame:
        labelled = {b.vehicle_id for b in frame.truth if b.labelled}
        pose = frame.pose
        polygon = footprint_ne_m(self.world, self.true_camera, pose.pos_ned_m, pose.q_ned_frd, pose.gimbal_q_ned_cam)
        near = vehicles_near_footprint(self.world, frame.t_s, polygon, TRUTH_MARGIN_M)
        seen = {tr.vehicle_id for tr in near}
        # a labelled vehicle is always listed, even if its centre lies just beyond the margin
        near += [b.truth for b in frame.truth if b.labelled and b.vehicle_id not in seen]
        vehicles = tuple(
            TruthVehicle(tr.vehicle_id, tr.lat_deg, tr.lon_deg, tr.alt_amsl_m, tr.vehicle_id in labelled, tr.kind,
                         tr.moving, float(np.hypot(tr.vel_ned_m_s[0], tr.vel_ned_m_s[1])), tr.heading_deg)
            for tr in sorted(near, key=lambda tr: tr.vehicle_id)
        )
        exposure_ns = self.exposure_mono_ns(t_trigger_mono_ns)
        return TruthFrame(self._unix_of_mono_ns(exposure_ns), frame.t_s,
                          (exposure_ns - t_trigger_mono_ns) / 1e6, vehicles, exposure_ns, t_trigger_mono_ns)


def write_truth_geojson(frames: list[TruthFrame], path: Path) -> None:
    """``truth.geojson`` (see the module docstring)."""
    features = [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [v.lon_deg, v.lat_deg, v.alt_amsl_m]},
         "properties": {"vehicle_id": v.vehicle_id, "t_unix_s": f.t_unix_s, "visible": v.visible, "kind": v.kind,
                        "moving": v.moving, "speed_m_s": round(v.speed_m_s, 3), "heading_deg": round(v.heading_deg, 2),
                        "t_sim_s": round(f.t_sim_s, 4)}}
        for f in frames for v in f.vehicles
    ]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}) + "\n")


def truth_errors(scenario: Scenario, scene: SyntheticScene, telemetry: TelemetryErrors,
                 frames: list[TruthFrame], t_end_sim_s: float) -> dict[str, Any]:
    """The ``truth_errors.json`` document: configured and realised errors of one run.

    Keys: ``configured`` (the scenario's ``[errors]`` table), ``camera`` (nominal and true
    intrinsics in pixels, the true boresight in degrees), ``exposure_latency_ms`` (mean, std and
    per-frame values with their sim times), ``telemetry`` (the bias series at 1 Hz: roll, pitch,
    heading in degrees; GPS north/east and altitude in metres) and ``terrain`` (relief, file, CRS).
    """
    nominal, true = scene.nominal_camera, scene.true_camera
    lat = np.array([f.latency_ms for f in frames], dtype=float)

    def intrinsics(cam: Any) -> dict[str, float]:
        k = cam.intrinsics
        return {"fx_px": k.fx_px, "fy_px": k.fy_px, "cx_px": k.cx_px, "cy_px": k.cy_px}

    m_true, m_nom = true.mount, nominal.mount
    terrain = scene.world.terrain
    return {
        "scenario": scenario.name,
        "configured": scenario.errors.model_dump(mode="json"),
        "camera": {
            "nominal": intrinsics(nominal),
            "true": intrinsics(true),
            "mount_misalignment_deg": [m_true.boresight_roll_deg - m_nom.boresight_roll_deg,
                                       m_true.boresight_pitch_deg - m_nom.boresight_pitch_deg,
                                       m_true.boresight_yaw_deg - m_nom.boresight_yaw_deg],
            "convention": "roll, pitch, yaw (deg) of the true camera FRD frame against the calibrated one, "
                          "applied after the mount (CameraMount.boresight_*)",
        },
        "exposure_latency_ms": {
            "mean": float(lat.mean()) if lat.size else None,
            "std": float(lat.std()) if lat.size else None,
            "per_frame": [round(float(x), 3) for x in lat],
            "t_sim_s": [round(f.t_sim_s, 4) for f in frames],
        },
        "telemetry": telemetry.series(0.0, t_end_sim_s, 1.0),
        "terrain": {"relief_m": scenario.errors.terrain_relief_m, "kind": terrain.settings.kind,
                    "file": "terrain.tif", "crs": "EPSG:4326", "units": "m AMSL"},
    }


def write_truth_errors(doc: dict[str, Any], path: Path) -> None:
    path.write_text(json.dumps(doc, indent=1) + "\n")
