"""Builders for tracker tests: GeoTargets straight from ground truth with Gaussian noise."""

from __future__ import annotations

import numpy as np
import pymap3d

from payload_app.types import Detection, GeoTarget, Modality

LAT0, LON0, HOME_AMSL = 47.3977, 8.5456, 488.0


def target_at(
    north_m: float,
    east_m: float,
    t_boot_ms: float,
    sigma_m: float = 1.0,
    score: float = 0.9,
    rng: np.random.Generator | None = None,
    modalities: Modality = Modality.ALL,
    class_id: int = 1,
) -> GeoTarget:
    """A target measured at (north, east) + N(0, sigma^2 I) with covariance sigma^2 I."""
    if rng is not None:
        north_m += float(rng.normal(0.0, sigma_m))
        east_m += float(rng.normal(0.0, sigma_m))
    lat, lon, _ = pymap3d.ned2geodetic(north_m, east_m, 0.0, LAT0, LON0, HOME_AMSL)
    var = sigma_m**2
    return GeoTarget(
        detection=Detection((0.0, 0.0, 10.0, 10.0), score, class_id=class_id, modalities=modalities),
        t_boot_ms=t_boot_ms,
        lat_deg=float(lat),
        lon_deg=float(lon),
        alt_amsl_m=HOME_AMSL,
        pos_ned_m=(north_m, east_m, 0.0),
        cov_ne_m2=((var, 0.0), (0.0, var)),
        h_acc_m=float(np.sqrt(2 * var)),
        v_acc_m=1.0,
        ground_range_m=50.0,
    )


class HalfPlane:
    """A footprint: everything with north below ``max_north_m`` is in view."""

    def __init__(self, max_north_m: float) -> None:
        self.max_north_m = max_north_m

    def contains(self, points_ne_m: np.ndarray) -> np.ndarray:
        return np.asarray(points_ne_m)[:, 0] < self.max_north_m
