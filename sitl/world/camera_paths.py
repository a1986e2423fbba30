"""Where the dataset writer's camera is: random passes over the world, or a scenario's true flight.

A :class:`CameraPath` yields, per dataset sequence, a pose function ``pose_at(t_s)`` (the pose
must be known inside the exposure / event window around each frame time) and the sim times of
the sequence's frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from payload_app.geo.camera import CameraModel
from sitl.world.appearance import WET_WASHOUT_RANGE
from sitl.world.poses import TrajectoryPoses, random_pass
from sitl.world.rasterize import PoseAt
from sitl.world.world import World


@dataclass(frozen=True)
class SequencePlan:
    """One contiguous block of dataset frames: pose function, frame times (s), time of day, and
    how much rain washes out its LWIR contrasts (0: dry)."""

    index: int
    pose_at: PoseAt
    times_s: tuple[float, ...]
    time_of_day: str
    thermal_washout: float = 0.0


def times_of_day(n_sequences: int, night_fraction: float, dusk_fraction: float, rng: np.random.Generator) -> list[str]:
    """Exactly ``round(n * night_fraction)`` night sequences, about ``dusk_fraction`` of the rest dusk."""
    if not 0.0 <= night_fraction <= 1.0:
        raise ValueError(f"night_fraction = {night_fraction}: allowed range is [0, 1]")
    n_night = round(n_sequences * night_fraction)
    n_dusk = round((n_sequences - n_night) * dusk_fraction)
    tods = ["night"] * n_night + ["dusk"] * n_dusk + ["day"] * (n_sequences - n_night - n_dusk)
    return [tods[i] for i in rng.permutation(n_sequences)]


def wet_washouts(n_sequences: int, wet_fraction: float, rng: np.random.Generator) -> list[float]:
    """Per sequence its LWIR wash-out: exactly ``round(n * wet_fraction)`` wet sequences, at random
    (any time of day), each drawn from :data:`~sitl.world.appearance.WET_WASHOUT_RANGE`; 0 elsewhere."""
    if not 0.0 <= wet_fraction <= 1.0:
        raise ValueError(f"wet_fraction = {wet_fraction}: allowed range is [0, 1]")
    n_wet = round(n_sequences * wet_fraction)
    out = [0.0] * n_sequences
    low, high = WET_WASHOUT_RANGE
    for i in rng.permutation(n_sequences)[:n_wet]:
        out[int(i)] = round(float(rng.uniform(low, high)), 4)
    return out


def random_passes(world: World, n_frames: int, seq_len: int, frame_interval_s: float, tods: Sequence[str],
                  seed: int) -> list[SequencePlan]:
    """Passes at 60-150 m, 0-30 deg off nadir, random headings, centred near streets."""
    plans = []
    horizon = world.settings.traffic.horizon_s
    edges = world.roads.edges
    n_seq = len(tods)
    for s in range(n_seq):
        rng = np.random.default_rng([seed, 2001, s])
        n = min(seq_len, n_frames - s * seq_len)
        duration = max(n - 1, 0) * frame_interval_s
        t0 = float(rng.uniform(30.0, max(horizon - duration - 30.0, 31.0)))
        edge = edges[int(rng.integers(len(edges)))]
        k = int(rng.integers(len(edge.centre_ne_m) - 1))
        f = float(rng.random())
        centre = edge.centre_ne_m[k] * (1 - f) + edge.centre_ne_m[k + 1] * f + rng.normal(0, 25.0, 2)
        fp = random_pass(rng, world.settings.size_m, t0, duration, centre_ne_m=centre)
        plans.append(SequencePlan(s, fp.pose_at, tuple(t0 + j * frame_interval_s for j in range(n)), tods[s]))
    return plans


def trajectory_passes(trajectory: object, camera: CameraModel, n_frames: int, seq_len: int, tods: Sequence[str],
                      min_alt_m: float = 30.0) -> list[SequencePlan]:
    """Frames evenly spread over the survey phase of a scenario's true flight (without one: over
    the part above ``min_alt_m``).

    ``trajectory`` is a :class:`sitl.autopilot.trajectory.Trajectory` (``duration_s`` and
    ``state_at(t_s)`` returning ``pos_ned_m`` and ``q_ned_frd``); the camera pose adds the mount
    lever arm of ``camera``.
    """
    duration = float(getattr(trajectory, "duration_s"))  # noqa: B009
    survey = [p for p in getattr(trajectory, "phases", ()) if p.name == "survey"]
    if survey:
        start, end = survey[0].t_start_s, survey[-1].t_end_s
    else:
        grid = np.arange(0.0, duration, 0.1)
        states = [trajectory.state_at(float(t)) for t in grid]  # type: ignore[attr-defined]
        airborne = grid[[-s.pos_ned_m[2] >= min_alt_m for s in states]]
        if airborne.size == 0:
            raise ValueError(f"the scenario never flies above {min_alt_m} m; no frames to render")
        start, end = float(airborne[0]), float(airborne[-1])
    times = np.linspace(start, end, n_frames)

    pose_at = TrajectoryPoses(trajectory, camera)
    return [SequencePlan(s, pose_at, tuple(float(t) for t in times[s * seq_len:(s + 1) * seq_len]), tods[s])
            for s in range(len(tods))]
