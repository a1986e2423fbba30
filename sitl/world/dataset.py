"""Dataset writer: synthetic tri-modal frames in the paper's exact layout.

::

    DIR/images/frame_NNNNN.npy   (301, 391, 5) uint8: RGB 0-2, thermal 3 (AGC), event 4
    DIR/labels/frame_NNNNN.txt   "0 xc yc w h" per visible vehicle, normalised to [0, 1]
    DIR/train.txt, val.txt, test.txt   image paths ("images/frame_NNNNN.npy"), contiguous
                                 blocks of whole sequences (80/10/10), so no near-duplicate
                                 neighbours leak across splits
    DIR/manifest.json            per frame: stem, sequence, split, t_s, time_of_day, night,
                                 thermal_washout (rain; 0 dry), thermal_span_k (the AGC's
                                 percentile span of the Y16 counts), camera pose, vehicle ids
                                 and full truth boxes

Frames come in sequences (``seq_len`` frames ``frame_interval_s`` apart, one camera pass and one
time of day each). A sequence is one continuous recording: its frames are rendered in order by
one process, and the event sensor keeps its per-pixel state from frame to frame (reset at each
sequence start). Everything is derived from ``seed``, the sequence and the frame index (each
frame has its own random generator), so the output is byte-identical for the same arguments,
with any number of worker processes.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from payload_app.geo.frames import ned_to_geodetic
from payload_app.types import FRAME_HEIGHT_PX, FRAME_WIDTH_PX
from sitl.world.camera_paths import SequencePlan, random_passes, times_of_day, trajectory_passes, wet_washouts
from sitl.world.renderer import RenderedFrame, Renderer
from sitl.world.world import World

SPLIT_FRACTIONS = (0.8, 0.1, 0.1)
SPLITS = ("train", "val", "test")
BOX_CONVENTION = "pixel edges: pixel (u, v) covers [u, u+1) x [v, v+1); whole image = (0, 0, W, H)"
EVENT_ENCODING = "128 = no event; 128 + 127 * net/scale: ON (brighter) > 128, OFF (darker) < 128"


@dataclass(frozen=True)
class DatasetSummary:
    """What :func:`write_dataset` wrote: frame count, labelled boxes, night frames, speed, wet frames."""

    out_dir: Path
    frames: int
    boxes: int
    night_frames: int
    wall_s: float
    cpu_s: float
    wet_frames: int = 0

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else float("inf")


def frame_stem(index: int) -> str:
    return f"frame_{index:05d}"


def yolo_lines(frame: RenderedFrame, width_px: int, height_px: int) -> list[str]:
    """YOLO ``0 xc yc w h`` lines (normalised) of the labelled truth boxes of ``frame``."""
    lines = []
    for box in frame.truth:
        if not box.labelled:
            continue
        x0, y0, x1, y1 = box.box_xyxy_px
        lines.append(f"0 {(x0 + x1) / 2 / width_px:.6f} {(y0 + y1) / 2 / height_px:.6f} "
                     f"{(x1 - x0) / width_px:.6f} {(y1 - y0) / height_px:.6f}")
    return lines


def _r(x: float, nd: int = 4) -> float:
    return round(float(x), nd)


def manifest_entry(frame: RenderedFrame, stem: str, sequence: int, split: str, world: World) -> dict[str, Any]:
    """The manifest record of one frame (scalar tags first, then nested pose and truth)."""
    pose = frame.pose
    lat, lon, alt = ned_to_geodetic(np.asarray(pose.pos_ned_m), world.origin)
    labelled = [b for b in frame.truth if b.labelled]
    return {
        "stem": stem,
        "sequence": sequence,
        "split": split,
        "t_s": _r(frame.t_s, 4),
        "time_of_day": frame.time_of_day,
        "night": frame.time_of_day == "night",
        "thermal_washout": frame.thermal_washout,
        "thermal_span_k": _r(frame.thermal_span_counts / 100.0, 2),
        "camera": {
            "pos_ned_m": [_r(x, 3) for x in pose.pos_ned_m],
            "lat_deg": _r(float(lat), 8), "lon_deg": _r(float(lon), 8), "alt_amsl_m": _r(float(alt), 3),
            "q_ned_frd": [_r(x, 7) for x in pose.q_ned_frd],
            "gimbal_q_ned_cam": None if pose.gimbal_q_ned_cam is None else [_r(x, 7) for x in pose.gimbal_q_ned_cam],
        },
        "vehicle_ids": [b.vehicle_id for b in labelled],
        "vehicles": [
            {
                "vehicle_id": b.vehicle_id, "kind": b.kind, "labelled": b.labelled,
                "box_xyxy_px": [_r(x, 2) for x in b.box_xyxy_px],
                "amodal_box_xyxy_px": [_r(x, 2) for x in b.amodal_box_xyxy_px],
                "visible_px": b.visible_px, "occlusion": _r(b.occlusion, 3), "truncation": _r(b.truncation, 3),
                "pos_ned_m": [_r(x, 3) for x in b.truth.pos_ned_m],
                "lat_deg": _r(b.truth.lat_deg, 8), "lon_deg": _r(b.truth.lon_deg, 8),
                "alt_amsl_m": _r(b.truth.alt_amsl_m, 3), "heading_deg": _r(b.truth.heading_deg, 2),
                "speed_m_s": _r(float(np.hypot(*b.truth.vel_ned_m_s[:2])), 2), "moving": b.truth.moving,
            }
            for b in frame.truth
        ],
    }


def split_of_sequences(n_sequences: int) -> list[str]:
    """Contiguous blocks of sequences: the first 80 % train, then 10 % val, then 10 % test."""
    if n_sequences <= 2:
        return ["train"] * n_sequences
    n_val = max(1, round(n_sequences * SPLIT_FRACTIONS[1]))
    n_test = max(1, round(n_sequences * SPLIT_FRACTIONS[2]))
    n_train = n_sequences - n_val - n_test
    return ["train"] * n_train + ["val"] * n_val + ["test"] * n_test


# ---- frame jobs (run in this process or in forked workers) --------------------------------------

_JOB: dict[str, Any] = {}


def _render_sequence(sequence: int) -> list[tuple[int, dict[str, Any], int]]:
    """Render the frames of one sequence in time order (one continuous event recording)."""
    frames: int = _JOB["frames"]
    seq_len: int = _JOB["seq_len"]
    renderer: Renderer = _JOB["renderer"]
    renderer.events.reset()
    first = sequence * seq_len
    return [_render_one(index) for index in range(first, min(first + seq_len, frames))]


def _render_one(index: int) -> tuple[int, dict[str, Any], int]:
    renderer: Renderer = _JOB["renderer"]
    plans: list[SequencePlan] = _JOB["plans"]
    splits: list[str] = _JOB["splits"]
    out: Path = _JOB["out"]
    seq_len: int = _JOB["seq_len"]
    seed: int = _JOB["seed"]
    plan = plans[index // seq_len]
    t_s = plan.times_s[index % seq_len]
    rng = np.random.default_rng([seed, 3001, index])
    frame = renderer.render(plan.pose_at, t_s, plan.time_of_day, rng, plan.thermal_washout)
    stem = frame_stem(index)
    np.save(out / "images" / f"{stem}.npy", frame.stacked())
    lines = yolo_lines(frame, renderer.shape_hw[1], renderer.shape_hw[0])
    (out / "labels" / f"{stem}.txt").write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    return index, manifest_entry(frame, stem, plan.index, splits[plan.index], renderer.world), len(lines)


def write_dataset(
    out_dir: str | Path,
    frames: int,
    renderer: Renderer,
    *,
    seed: int = 0,
    night_fraction: float = 0.39,
    dusk_fraction: float = 0.15,
    wet_fraction: float = 0.0,
    seq_len: int = 20,
    frame_interval_s: float = 0.5,
    trajectory: object | None = None,
    workers: int = 1,
    progress: bool = True,
    on_frame: Callable[[int], None] | None = None,
) -> DatasetSummary:
    """Render ``frames`` frames into ``out_dir`` (layout in the module doc).

    Without ``trajectory`` the camera flies random passes (:func:`random_passes`); with one (a
    scenario's :class:`~sitl.autopilot.trajectory.Trajectory`) frames follow its true flight.
    ``workers > 1`` renders in that many forked processes (same bytes as one). ``wet_fraction``
    of the sequences are rained on: their LWIR contrasts washed out (:func:`wet_washouts`; 0
    leaves every other byte as without it).
    """
    if frames < 1:
        raise ValueError(f"frames = {frames}: must be >= 1")
    if seq_len < 1:
        raise ValueError(f"seq_len = {seq_len}: must be >= 1")
    if workers < 1:
        raise ValueError(f"workers = {workers}: must be >= 1")
    if renderer.shape_hw != (FRAME_HEIGHT_PX, FRAME_WIDTH_PX):
        raise ValueError(f"renderer image is {renderer.shape_hw}; the dataset layout needs "
                         f"({FRAME_HEIGHT_PX}, {FRAME_WIDTH_PX})")
    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    n_seq = (frames + seq_len - 1) // seq_len
    tods = times_of_day(n_seq, night_fraction, dusk_fraction, np.random.default_rng([seed, 2000]))
    washouts = wet_washouts(n_seq, wet_fraction, np.random.default_rng([seed, 2001]))
    if trajectory is None:
        plans = random_passes(renderer.world, frames, seq_len, frame_interval_s, tods, seed)
    else:
        plans = trajectory_passes(trajectory, renderer.camera, frames, seq_len, tods)
    plans = [dataclasses.replace(plan, thermal_washout=w) for plan, w in zip(plans, washouts, strict=True)]
    splits = split_of_sequences(n_seq)
    _JOB.update(renderer=renderer, plans=plans, splits=splits, out=out, seq_len=seq_len, seed=seed, frames=frames)
    entries: list[dict[str, Any] | None] = [None] * frames
    n_boxes = 0
    t_wall, t_cpu, t_children = time.perf_counter(), time.process_time(), os.times()
    bar = tqdm(total=frames, desc="dataset synth", unit="frame", disable=not progress)
    try:
        results: Iterator[list[tuple[int, dict[str, Any], int]]]
        if workers == 1:
            results = map(_render_sequence, range(n_seq))
            pool = None
        else:
            pool = multiprocessing.get_context("fork").Pool(workers)
            results = pool.imap(_render_sequence, range(n_seq), chunksize=1)
        for batch in results:
            for index, entry, n in batch:
                entries[index] = entry
                n_boxes += n
                bar.update(1)
                if on_frame is not None:
                    on_frame(index)
        if pool is not None:
            pool.close()
            pool.join()
    finally:
        bar.close()
        _JOB.clear()
    cpu = time.process_time() - t_cpu
    if workers > 1:
        now = os.times()
        cpu += (now.children_user - t_children.children_user) + (now.children_system - t_children.children_system)
    wall = time.perf_counter() - t_wall
    done = [e for e in entries if e is not None]
    for split in SPLITS:
        stems = [e["stem"] for e in done if e["split"] == split]
        (out / f"{split}.txt").write_text("".join(f"images/{s}.npy\n" for s in stems), encoding="utf-8")
    cam = renderer.camera
    manifest = {
        "generator": "sitl.world",
        "seed": seed,
        "frames_total": frames,
        "image_shape": [FRAME_HEIGHT_PX, FRAME_WIDTH_PX, 5],
        "channels": ["r", "g", "b", "thermal", "event"],
        "box_convention": BOX_CONVENTION,
        "event_encoding": EVENT_ENCODING,
        "thermal": "Y16 centi-kelvin counts through the payload's percentile AGC (payload_app.sensors.agc)",
        "origin": {"lat_deg": renderer.world.origin.lat_deg, "lon_deg": renderer.world.origin.lon_deg,
                   "alt_amsl_m": renderer.world.origin.alt_amsl_m},
        "camera_intrinsics": {"fx_px": cam.intrinsics.fx_px, "fy_px": cam.intrinsics.fy_px,
                              "cx_px": cam.intrinsics.cx_px, "cy_px": cam.intrinsics.cy_px,
                              "dist": list(cam.intrinsics.dist)},
        "world": renderer.world.settings.model_dump(mode="json"),
        "frames": done,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    night = sum(1 for e in done if e["night"])
    wet = sum(1 for e in done if e["thermal_washout"] > 0)
    return DatasetSummary(out, len(done), n_boxes, night, wall, cpu, wet)
