"""The camera half of the error budget: the TRUE camera and the TRUE exposure instant.

The payload geolocates with its calibrated (nominal) camera model and the stamped trigger time;
the simulated hardware differs from it by the scenario's ``[errors]`` (mount misalignment, focal
length, principal point, exposure latency and jitter) and by the older ``[world.live]``
misalignment and latency (both add up). The renderer and the truth use what this module returns.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from payload_app.geo.camera import CameraModel
from sitl.scenario import ErrorSettings
from sitl.world.settings import LiveSettings


def true_camera(nominal: CameraModel, errors: ErrorSettings, live: LiveSettings) -> CameraModel:
    """``nominal`` with the true boresight (mount misalignment [roll, pitch, yaw] deg, applied after
    the mount), focal length ``f (1 + focal_error)`` and principal point shifted by [du, dv] px."""
    m = nominal.mount
    d_roll, d_pitch, d_yaw = errors.mount_misalignment_deg
    mount = replace(
        m,
        boresight_roll_deg=m.boresight_roll_deg + live.misalignment_roll_deg + d_roll,
        boresight_pitch_deg=m.boresight_pitch_deg + live.misalignment_pitch_deg + d_pitch,
        boresight_yaw_deg=m.boresight_yaw_deg + live.misalignment_yaw_deg + d_yaw,
    )
    k = nominal.intrinsics
    du, dv = errors.principal_point_error_px
    intrinsics = replace(k, fx_px=k.fx_px * (1.0 + errors.focal_error), fy_px=k.fy_px * (1.0 + errors.focal_error),
                         cx_px=k.cx_px + du, cy_px=k.cy_px + dv)
    return CameraModel(intrinsics, mount)


class ExposureLatency:
    """Per-trigger latency of the true exposure after the stamped trigger, milliseconds.

    ``latency_ms(key)`` = ``world.live.latency_ms + errors.exposure_latency_ms`` + N(0, jitter),
    clipped at 0; the jitter is a pure function of ``seed`` and the trigger ``key`` (its stamp in
    ns), so all three cameras of one trigger share one exposure.
    """

    def __init__(self, errors: ErrorSettings, live: LiveSettings, seed: int = 0) -> None:
        self.mean_ms = float(live.latency_ms + errors.exposure_latency_ms)
        self.jitter_ms = float(errors.exposure_jitter_ms)
        self.seed = seed

    def latency_ms(self, key: int) -> float:
        if self.jitter_ms == 0:
            return self.mean_ms
        rng = np.random.default_rng([self.seed, 4002, int(key) & 0x7FFFFFFFFFFFFFFF])
        return max(0.0, self.mean_ms + float(rng.normal(0.0, self.jitter_ms)))
