"""Vehicle catalogue: kinds (car, van, truck, bus), their dimensions, paint and part layout.

A vehicle is drawn as a few boxes ("parts") in its own frame: x forward, y right, z up, metres,
origin at the centre of the footprint on the ground. Each part has a thermal role that the
thermal model turns into a temperature (engine hot while running, glass reflecting the cold sky,
cargo boxes near ambient, ...).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS: tuple[str, ...] = ("car", "van", "truck", "bus")

PAINTS_RGB: tuple[tuple[float, float, float], ...] = (
    (0.92, 0.92, 0.90),  # white
    (0.08, 0.08, 0.09),  # black
    (0.62, 0.63, 0.65),  # silver
    (0.36, 0.37, 0.39),  # grey
    (0.65, 0.08, 0.07),  # red
    (0.10, 0.22, 0.55),  # blue
    (0.06, 0.10, 0.25),  # dark blue
    (0.15, 0.32, 0.18),  # green
    (0.72, 0.64, 0.48),  # beige
    (0.85, 0.65, 0.10),  # yellow
)
PAINT_WEIGHTS = np.array([0.24, 0.2, 0.16, 0.14, 0.08, 0.06, 0.04, 0.03, 0.03, 0.02])

GLASS_RGB = (0.05, 0.07, 0.09)
TYRE_RGB = (0.04, 0.04, 0.04)


@dataclass(frozen=True)
class Part:
    """One box of a vehicle in its own frame: x in [x0, x1], |y| <= half_width, z in [z0, z1].

    ``role`` is one of ``body``, ``glass``, ``roof``, ``engine``, ``exhaust``, ``cargo``,
    ``unit`` (roof equipment); ``top_rgb``/``side_rgb`` are linear reflectances in 0..1, ``None``
    meaning the vehicle's paint.
    """

    x0: float
    x1: float
    half_width: float
    z0: float
    z1: float
    role: str
    top_rgb: tuple[float, float, float] | None = None
    side_rgb: tuple[float, float, float] | None = None
    chamfer_m: float = 0.0


@dataclass(frozen=True)
class VehicleSpec:
    """A vehicle's fixed description: kind, footprint (m), paint and parts."""

    vehicle_id: int
    kind: str
    length_m: float
    width_m: float
    height_m: float
    paint_rgb: tuple[float, float, float]
    parts: tuple[Part, ...]


def _car(length: float, width: float) -> tuple[Part, ...]:
    hl, hw = length / 2, width / 2
    return (
        Part(-hl, hl, hw, 0.0, 0.85, "body", chamfer_m=0.35),
        Part(-0.30 * length, 0.14 * length, hw - 0.06, 0.85, 1.45, "glass", top_rgb=GLASS_RGB, side_rgb=GLASS_RGB,
             chamfer_m=0.2),
        Part(-0.25 * length, 0.06 * length, hw - 0.16, 1.45, 1.47, "roof", chamfer_m=0.15),
        Part(0.18 * length, hl - 0.1, hw - 0.1, 0.85, 0.87, "engine", chamfer_m=0.2),
        Part(-hl - 0.15, -hl + 0.05, 0.12, 0.15, 0.35, "exhaust", top_rgb=TYRE_RGB, side_rgb=TYRE_RGB),
    )


def _van(length: float, width: float) -> tuple[Part, ...]:
    hl, hw = length / 2, width / 2
    return (
        Part(-hl, hl, hw, 0.0, 1.0, "body", chamfer_m=0.25),
        Part(-hl, 0.28 * length, hw - 0.02, 1.0, 2.05, "cargo", chamfer_m=0.1),
        Part(0.2 * length, 0.28 * length, hw - 0.05, 1.0, 1.9, "glass", top_rgb=GLASS_RGB, side_rgb=GLASS_RGB),
        Part(0.28 * length, hl - 0.1, hw - 0.1, 1.0, 1.02, "engine", chamfer_m=0.2),
        Part(-hl - 0.15, -hl + 0.05, 0.12, 0.15, 0.35, "exhaust", top_rgb=TYRE_RGB, side_rgb=TYRE_RGB),
    )


def _truck(length: float, width: float, rng: np.random.Generator) -> tuple[Part, ...]:
    hl, hw = length / 2, width / 2
    cab = 2.3
    box_rgb = PAINTS_RGB[0] if rng.random() < 0.6 else PAINTS_RGB[2]
    return (
        Part(hl - cab, hl, hw, 0.0, 2.7, "engine", chamfer_m=0.2),
        Part(hl - 0.6, hl - 0.2, hw - 0.05, 1.6, 2.6, "glass", top_rgb=GLASS_RGB, side_rgb=GLASS_RGB),
        Part(-hl, hl - cab - 0.3, hw, 0.0, 3.4, "cargo", top_rgb=box_rgb, side_rgb=box_rgb),
        Part(hl - cab - 0.25, hl - cab - 0.05, 0.15, 2.5, 3.6, "exhaust", top_rgb=TYRE_RGB, side_rgb=TYRE_RGB),
    )


def _bus(length: float, width: float) -> tuple[Part, ...]:
    hl, hw = length / 2, width / 2
    return (
        Part(-hl, hl, hw, 0.0, 1.2, "body", chamfer_m=0.3),
        Part(-hl + 0.3, hl - 0.2, hw - 0.02, 1.2, 2.4, "glass", top_rgb=None, side_rgb=GLASS_RGB, chamfer_m=0.2),
        Part(-hl + 0.3, hl - 0.2, hw - 0.06, 2.4, 3.0, "roof", chamfer_m=0.25),
        Part(-0.15 * length, 0.15 * length, 0.85, 3.0, 3.35, "unit", top_rgb=(0.55, 0.56, 0.58),
             side_rgb=(0.45, 0.46, 0.48)),
        Part(-hl + 0.2, -hl + 1.8, hw - 0.2, 3.0, 3.1, "engine", top_rgb=(0.3, 0.3, 0.32)),
        Part(-hl - 0.15, -hl + 0.05, 0.12, 0.2, 0.4, "exhaust", top_rgb=TYRE_RGB, side_rgb=TYRE_RGB),
    )


def random_vehicle(vehicle_id: int, kind: str, rng: np.random.Generator) -> VehicleSpec:
    """A vehicle of ``kind`` with random dimensions within the kind's range and a random paint."""
    if kind not in KINDS:
        raise ValueError(f"vehicle kind {kind!r} is unknown; allowed: {', '.join(KINDS)}")
    paint = PAINTS_RGB[int(rng.choice(len(PAINTS_RGB), p=PAINT_WEIGHTS / PAINT_WEIGHTS.sum()))]
    if kind == "car":
        length, width = rng.uniform(3.9, 4.9), rng.uniform(1.72, 1.9)
        parts = _car(length, width)
    elif kind == "van":
        length, width = rng.uniform(4.9, 5.9), rng.uniform(1.95, 2.1)
        parts = _van(length, width)
    elif kind == "truck":
        length, width = rng.uniform(7.0, 10.0), 2.45
        parts = _truck(length, width, rng)
    else:
        length, width = rng.uniform(10.5, 12.5), 2.55
        paint = PAINTS_RGB[int(rng.choice([0, 4, 5, 9]))]
        parts = _bus(length, width)
    height = max(p.z1 for p in parts)
    paint = vary_paint(paint, vehicle_id)
    return VehicleSpec(vehicle_id, kind, float(length), float(width), float(height), paint, parts)


def vary_paint(paint_rgb: tuple[float, float, float], vehicle_id: int) -> tuple[float, float, float]:
    """The catalogue paint with this vehicle's own shade: brightness +-20 %, slight tint, fading.

    Drawn from the vehicle id (not the world's generator), so the world layout is unchanged.
    """
    rng = np.random.default_rng([vehicle_id, 97])
    bright = rng.uniform(0.8, 1.2)
    tint = 1.0 + rng.normal(0.0, 0.06, 3)
    rgb = np.clip(np.asarray(paint_rgb) * bright * tint, 0.02, 0.95)
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]))
