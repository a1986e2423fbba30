"""How things look: illumination per time of day (visible light) and apparent temperatures (LWIR).

Visible: scene radiance = reflectance (linear, 0..1) x light; the camera multiplies by its gain,
adds noise and applies an sRGB-like gamma. At night sunlight is gone: only a faint ambient, the
street-light pools and vehicle lamps remain, at high gain (noisy).

Thermal: every surface gets an *apparent* temperature in degrees C (what a radiometric LWIR
camera reports, emissivity and sky reflection folded in): asphalt stays warm after sunset, roofs
and car bodies radiate to the cold sky at night, glass mirrors the sky (cold), running engines
and exhausts are hot and cool exponentially after the engine stops. Rain washes the contrasts
out (:func:`washed_out_c`): the LWIR camera's failure case, where the other cameras must carry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TIMES_OF_DAY: tuple[str, ...] = ("day", "dusk", "night")


@dataclass(frozen=True)
class Illumination:
    """Visible-light conditions of one time of day.

    ``scene_light`` scales reflectance to radiance (1 = daylight); ``gain`` is the camera's
    exposure gain (auto exposure runs out of range at night); ``exposure_s`` sets motion blur;
    ``lamps`` scales street lights and vehicle lamps (0 in daylight).
    """

    name: str
    scene_light: float
    gain: float
    exposure_s: float
    lamps: float
    sky_rgb: tuple[float, float, float]
    ambient_c: float
    sun_elevation_deg: float = 90.0
    shadow_strength: float = 0.0


ILLUMINATION: dict[str, Illumination] = {
    "day": Illumination("day", 1.0, 4.0, 0.002, 0.0, (0.60, 0.72, 0.90), 24.0, 52.0, 0.72),
    "dusk": Illumination("dusk", 0.16, 10.0, 0.012, 0.6, (0.35, 0.25, 0.30), 18.0, 14.0, 0.45),
    "night": Illumination("night", 0.0008, 10.0, 0.03, 1.0, (0.01, 0.01, 0.02), 11.0),
}


def illumination(time_of_day: str) -> Illumination:
    try:
        return ILLUMINATION[time_of_day]
    except KeyError:
        raise ValueError(f"time_of_day {time_of_day!r} is unknown; allowed: {', '.join(TIMES_OF_DAY)}") from None


# Ground materials of the orthographic rasters (uint8 ids).
GRASS, ASPHALT, CONCRETE, PAINT, SOIL, LOT = 0, 1, 2, 3, 4, 5
GROUND_TEMP_C: dict[str, tuple[float, ...]] = {
    #        grass asphalt concrete paint soil  lot
    "day": (27.0, 43.0, 36.0, 38.0, 33.0, 45.0),
    "dusk": (18.0, 29.0, 25.0, 26.0, 21.0, 30.0),
    "night": (8.0, 16.5, 14.0, 14.0, 10.0, 16.0),
}
SHADOW_COOLING_C = {"day": 9.0, "dusk": 2.0, "night": 0.0}

ENGINE_TAU_S = 1200.0
BODY_TAU_S = 1800.0
BODY_WARMTH_C = {"day": 2.0, "dusk": 5.0, "night": 9.0}
"""Heat of a driven vehicle's panels above their sky-cooled equilibrium (fades after parking)."""
EXHAUST_TAU_S = 300.0
TYRE_HEAT_C = 9.0
"""Tyres and brakes of a driving vehicle above its body (seen on its sides in oblique views)."""
TYRE_TAU_S = 600.0


def tyre_heat_c(engine_off_s: float) -> float:
    """Warmth of tyres and wheel arches: full while driving, fading after parking."""
    return TYRE_HEAT_C if engine_off_s <= 0.0 else TYRE_HEAT_C * float(np.exp(-engine_off_s / TYRE_TAU_S))


def building_temp_c(time_of_day: str, roof_dark: bool) -> tuple[float, float]:
    """(roof, wall) apparent temperature of a building."""
    roof = {"day": (52.0, 38.0), "dusk": (24.0, 19.0), "night": (4.0, 3.0)}[time_of_day]
    wall = {"day": 31.0, "dusk": 22.0, "night": 14.0}[time_of_day]
    return (roof[0] if roof_dark else roof[1]), wall


def clutter_temp_c(material: str, time_of_day: str, rng_value: float) -> float:
    """Apparent temperature of hot clutter (``unit``, ``pipe``, ``hotbox``); ``rng_value`` in [0, 1)."""
    ambient = ILLUMINATION[time_of_day].ambient_c
    if material == "unit":
        return ambient + 18.0 + 22.0 * rng_value
    if material == "pipe":
        return 50.0 + 25.0 * rng_value
    if material == "hotbox":
        return ambient + 15.0 + 25.0 * rng_value
    return ambient


def tree_temp_c(time_of_day: str) -> float:
    return {"day": 24.0, "dusk": 18.0, "night": 10.0}[time_of_day]


def paint_temp_c(time_of_day: str, paint_rgb: tuple[float, float, float]) -> float:
    """Body panels: sun-heated by day (dark paint more), below ambient at night (sky cooling)."""
    darkness = 1.0 - (paint_rgb[0] + paint_rgb[1] + paint_rgb[2]) / 3.0
    if time_of_day == "day":
        return 30.0 + 22.0 * darkness
    if time_of_day == "dusk":
        return 18.0 + 3.0 * darkness
    return 6.0


def glass_temp_c(time_of_day: str) -> float:
    """Windows reflect the cold sky in LWIR."""
    return {"day": 12.0, "dusk": 5.0, "night": -6.0}[time_of_day]


WET_WASHOUT_RANGE: tuple[float, float] = (0.96, 0.995)
"""Fraction of every apparent-temperature contrast that rain takes away (drawn per wet sequence).
A water film (emissivity ~0.96, the same on paint, glass and asphalt) that evaporates towards the
wet-bulb temperature pulls every passive surface towards the air, and rain in the path adds its
own radiance. A 20 degree C night contrast of glass against asphalt keeps 0.1-0.8 degrees C, a
parked van's 5.6 degrees C against grass 0.03-0.22: a few times the core's NETD (0.06) at most,
under its vignetting (0.8) and NUC drift (0.35), which the AGC then stretches as much as the
scene. (Measured on the van of ``tests/world/test_modalities.py``: after the AGC its contrast is
0.55 frame sigma dry, 0.57 / 0.50 / 0.11 at a wash-out of 0.95 / 0.97 / 0.99. Over whole
scenes most vehicles stay visible after the AGC, the moving ones at night least: numbers in
``config/models/README.md``.) Uniform: exhausts and engines, which keep more of their heat in
real rain, are scaled as much as the passive surfaces."""


def washed_out_c(temp_c: np.ndarray, ambient_c: float, washout: float) -> np.ndarray:
    """Apparent temperatures (degrees C, any shape) of a wet scene: each contrast to the air
    ``ambient_c`` scaled by ``1 - washout`` (0: dry, unchanged; 1: one uniform temperature)."""
    if not 0.0 <= washout <= 1.0:
        raise ValueError(f"thermal washout {washout} must lie in [0, 1]")
    if washout == 0.0:
        return temp_c
    air = np.float32(ambient_c)
    return (air + (temp_c - air) * np.float32(1.0 - washout)).astype(temp_c.dtype, copy=False)


def vehicle_part_temp_c(role: str, time_of_day: str, paint_rgb: tuple[float, float, float],
                        engine_off_s: float) -> float:
    """Apparent temperature of a vehicle part (see :class:`sitl.world.vehicles.Part` roles)."""
    running = engine_off_s <= 0.0
    warmth = 1.0 if running else float(np.exp(-engine_off_s / BODY_TAU_S))
    body = paint_temp_c(time_of_day, paint_rgb) + BODY_WARMTH_C[time_of_day] * warmth
    ambient = ILLUMINATION[time_of_day].ambient_c
    if role == "engine":
        heat = 38.0 if running else 38.0 * float(np.exp(-engine_off_s / ENGINE_TAU_S))
        return body + heat
    if role == "exhaust":
        heat = 95.0 if running else 95.0 * float(np.exp(-engine_off_s / EXHAUST_TAU_S))
        return ambient + heat
    if role == "glass":
        cabin = 6.0 if running else 6.0 * float(np.exp(-engine_off_s / ENGINE_TAU_S))
        return glass_temp_c(time_of_day) + cabin
    if role == "cargo":
        return ambient + {"day": 9.0, "dusk": 1.0, "night": -3.0}[time_of_day]
    if role == "unit":
        return ambient + (12.0 if running else 0.0)
    return body
