"""Lockstep accuracy run: the payload's own detector, geolocator, tracker and report scheduler in sim time.

``sitl run`` is real time: on a loaded machine the detector falls behind and frame sets are
dropped, so its accuracy numbers then describe the load, not the payload. This runs the same
stages on every frame set of a fixed trigger rate, in sim time, independent of the machine, in
two steps:

1. :func:`detect_frames` renders the world through the TRUE camera at the TRUE exposure instant,
   runs the detector (:class:`~payload_app.detect.runtime.DetectorRuntime` of the profile) and
   keeps, per frame set, the detections, the telemetry the stub would send at the stamped trigger
   instant (the scenario's ``[errors]``; one realisation, seed ``seed``) and the complete truth.
   This is the slow part (render + detector, ~0.5 s a frame set on one core), so the result is
   cached as an ``.npz`` under ``out/lockstep_cache/`` keyed by the scenario file, seed, rate,
   duration, the detector settings and the checkpoint's SHA-256 (:func:`cache_key`).
2. :func:`replay` feeds the cached frame sets through the production stages that come after the
   detector: :class:`~payload_app.geo.geolocate.Geolocator` (with the world's DEM),
   :class:`~payload_app.track.tracker.Tracker` and :class:`~payload_app.report.sink.ReportSink`
   (its :class:`~payload_app.report.budget.TrackScheduler`, token bucket and coasting rules, ticked
   at 20 Hz on a sim clock, every message encoded with the real dialect). The
   PAYLOAD_TRACK_REPORT messages it sends are what a ground station would receive; they are scored
   against the truth with :func:`payload_app.track.evaluate.score_run` (the same metrics as a
   ``sitl run``'s GeoJSON) and the misses are explained by
   :func:`payload_app.track.evaluate.recall_breakdown`. A replay takes seconds, so tracker and
   report settings can be swept (``--set tracker.confirm_hits=1``: profile overrides as
   ``PAYLOAD_*`` environment variables would give them).

What lockstep does not model: frame sets dropped by a detector slower than the trigger, the
trigger-to-report latency (reports carry the frame time either way), MAVLink time sync.

``python -m sitl.lockstep --scenario config/scenarios/field.toml --seed 0 --rate 4 --duration 150``
prints the metrics (``--json FILE`` writes them).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.config import PayloadConfig, load_config
from payload_app.geo.frames import GeoOrigin
from payload_app.geo.geolocate import Geolocator, build_camera
from payload_app.mavlink.dialect import load_dialect
from payload_app.report.settings import ReportSettings
from payload_app.report.sink import ReportSink
from payload_app.track import evaluate as ev
from payload_app.track import run_files as rf
from payload_app.track.tracker import Tracker
from payload_app.track.truth_index import TruthIndex
from payload_app.types import Detection, FrameSet, Modality, VehicleState
from sitl.paths import DEFAULT_CONFIG, DEFAULT_SCENARIO, REPO_ROOT
from sitl.scenario import load_scenario
from sitl.world.dem import write_dem
from sitl.world.renderer import RenderedFrame, Renderer
from sitl.world.world import World

CACHE_VERSION = 1
"""Bump when the cached arrays change meaning, or when the renderer, the world or the stub's error
model changes what is drawn or told: the key covers the scenario, seed, rate, duration and the
detector, not the simulator's code (deleting ``out/lockstep_cache`` does the same)."""
DEFAULT_CACHE_DIR = REPO_ROOT / "out" / "lockstep_cache"
EPOCH_UNIX_S = 1_700_000_000.0
"""UNIX time of sim time 0 (reports and truth carry UNIX seconds, as in a ``sitl run``)."""
SINK_TICK_HZ = 20.0
"""The report sink's own timer (``ReportSink`` default)."""


@dataclass(frozen=True)
class DetectedRun:
    """The cached output of :func:`detect_frames` (F frame sets, D detections, T truth points).

    ``t_s`` (F,) stamped trigger times, sim seconds; ``state`` (F, 16) the told telemetry
    (:func:`_state_row`: t_boot_ms, lat/lon deg, alt AMSL/rel m, NED velocity m/s, q_ned_frd, unused,
    FRD rates rad/s); ``det_frame`` (D,) frame index, ``det_box_px`` (D, 4) xyxy in the common
    image plane, ``det_score``/``det_class``/``det_modalities`` (D,); ``truth_*`` (T,) one row per
    vehicle near the footprint per frame: frame index, UNIX time of the true exposure, vehicle id,
    lat/lon (deg), ``visible`` and, for visible ones, the box's ``truncation``, ``occlusion`` and
    ``visible_px`` (NaN otherwise).
    """

    scenario: str
    seed: int
    rate_hz: float
    duration_s: float
    t_s: np.ndarray
    state: np.ndarray
    det_frame: np.ndarray
    det_box_px: np.ndarray
    det_score: np.ndarray
    det_class: np.ndarray
    det_modalities: np.ndarray
    truth_frame: np.ndarray
    truth_t_unix_s: np.ndarray
    truth_vid: np.ndarray
    truth_lat_deg: np.ndarray
    truth_lon_deg: np.ndarray
    truth_visible: np.ndarray
    truth_truncation: np.ndarray
    truth_occlusion: np.ndarray
    truth_visible_px: np.ndarray

    _ARRAYS = ("t_s", "state", "det_frame", "det_box_px", "det_score", "det_class", "det_modalities",
               "truth_frame", "truth_t_unix_s", "truth_vid", "truth_lat_deg", "truth_lon_deg", "truth_visible",
               "truth_truncation", "truth_occlusion", "truth_visible_px")

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = json.dumps({"scenario": self.scenario, "seed": self.seed, "rate_hz": self.rate_hz,
                           "duration_s": self.duration_s, "version": CACHE_VERSION})
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, meta=np.array(meta), **{k: getattr(self, k) for k in self._ARRAYS})
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> DetectedRun:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("version") != CACHE_VERSION:
                raise ValueError(f"{path}: cache version {meta.get('version')} != {CACHE_VERSION}")
            return cls(meta["scenario"], int(meta["seed"]), float(meta["rate_hz"]), float(meta["duration_s"]),
                       **{k: z[k] for k in cls._ARRAYS})

    def detections(self, i: int) -> list[Detection]:
        rows = np.flatnonzero(self.det_frame == i)
        return [Detection(tuple(float(v) for v in self.det_box_px[k]), float(self.det_score[k]),  # type: ignore[arg-type]
                          int(self.det_class[k]), Modality(int(self.det_modalities[k]))) for k in rows]

    def vehicle_state(self, i: int, home_alt_amsl_m: float) -> VehicleState:
        s = self.state[i].tolist()
        return VehicleState(t_boot_ms=s[0], lat_deg=s[1], lon_deg=s[2], alt_amsl_m=s[3], alt_rel_home_m=s[4],
                            vel_ned_m_s=(s[5], s[6], s[7]), q_ned_frd=(s[8], s[9], s[10], s[11]),
                            home_alt_amsl_m=home_alt_amsl_m, rate_frd_rad_s=(s[13], s[14], s[15]))


def _state_row(state: VehicleState) -> list[float]:
    rates = state.rate_frd_rad_s or (math.nan, math.nan, math.nan)
    return [state.t_boot_ms, state.lat_deg, state.lon_deg, state.alt_amsl_m, state.alt_rel_home_m,
            *state.vel_ned_m_s, *state.q_ned_frd, math.nan, *rates]


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _detector_settings(cfg: PayloadConfig) -> Any:
    det_cfg = cfg.detector
    if det_cfg.checkpoint is not None and not Path(det_cfg.checkpoint).is_absolute():
        det_cfg = det_cfg.model_copy(update={"checkpoint": REPO_ROOT / det_cfg.checkpoint})
    return det_cfg


def cache_key(scenario_path: Path, cfg: PayloadConfig, seed: int, rate_hz: float, duration_s: float) -> str:
    """Hex key of a detection run: scenario file bytes, seed, rate, duration, detector settings and
    checkpoint SHA-256 (a retrained model or another scenario never reuses a stale cache)."""
    det_cfg = _detector_settings(cfg)
    parts = {
        "version": CACHE_VERSION,
        "scenario_sha256": hashlib.sha256(Path(scenario_path).read_bytes()).hexdigest(),
        "seed": int(seed), "rate_hz": float(rate_hz), "duration_s": float(duration_s),
        "detector": det_cfg.model_dump(mode="json", exclude={"checkpoint"}),
        "checkpoint_sha256": _file_sha256(Path(det_cfg.checkpoint)) if det_cfg.checkpoint is not None else None,
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:20]


def detect_frames(scenario_path: Path, cfg: PayloadConfig, seed: int, rate_hz: float, duration_s: float,
                  detect: Callable[[RenderedFrame], list[Detection]] | None = None) -> DetectedRun:
    """Render and detect every frame set from the start of the survey (slow; see the module doc).

    ``detect`` replaces the profile's detector (tests: an oracle on the frame's truth boxes)."""
    from payload_app.detect.runtime import DetectorRuntime
    from sitl.autopilot.errors import TelemetryErrors
    from sitl.autopilot.trajectory import Trajectory
    from sitl.run_truth import TruthRecordingScene

    scenario = load_scenario(scenario_path)
    o = scenario.origin
    world = World(scenario.world, GeoOrigin(o.lat_deg, o.lon_deg, o.alt_amsl_m))
    traj = Trajectory(scenario, seed)
    scene = TruthRecordingScene(Renderer(world, build_camera(cfg.geo)), traj, lambda ns: ns / 1e9,
                                errors=scenario.errors, seed=seed, unix_of_mono_ns=lambda ns: EPOCH_UNIX_S + ns / 1e9)
    telemetry = TelemetryErrors(scenario.errors, scenario.autopilot, o, np.random.default_rng(seed))
    detector = None
    if detect is None:
        detector = DetectorRuntime(_detector_settings(cfg))
        detector.start()
        runtime = detector

        def detect(frame: RenderedFrame) -> list[Detection]:
            return runtime.detect_sync(frame.stacked(), Modality.ALL)
    t0 = traj.phase_named("survey").t_start_s
    times = t0 + np.arange(0.0, duration_s, 1.0 / rate_hz)
    states: list[list[float]] = []
    det_rows: list[tuple[int, tuple[float, ...], float, int, int]] = []
    truth_rows: list[tuple[Any, ...]] = []
    try:
        for i, t in enumerate(times):
            frame = scene.frame_for(round(float(t) * 1e9))
            state = telemetry.told_state(traj.state_at(float(t)), float(t))
            states.append(_state_row(state))
            for d in detect(frame):
                det_rows.append((i, d.box_xyxy_px, d.score, d.class_id, int(d.modalities)))
            boxes = {b.vehicle_id: b for b in frame.truth if b.labelled}
            tf = scene.truth_frames[-1]
            for v in tf.vehicles:
                b = boxes.get(v.vehicle_id)
                truth_rows.append((i, tf.t_unix_s, v.vehicle_id, v.lat_deg, v.lon_deg, v.visible,
                                   b.truncation if b else math.nan, b.occlusion if b else math.nan,
                                   b.visible_px if b else math.nan))
    finally:
        if detector is not None:
            detector.close()
    det: list[Sequence[Any]] = list(zip(*det_rows, strict=True)) if det_rows else [() for _ in range(5)]
    tr: list[Sequence[Any]] = list(zip(*truth_rows, strict=True)) if truth_rows else [() for _ in range(9)]
    return DetectedRun(
        str(scenario_path), seed, rate_hz, duration_s, np.asarray(times, dtype=float),
        np.asarray(states, dtype=float).reshape(-1, 16), np.asarray(det[0], dtype=int),
        np.asarray(det[1], dtype=float).reshape(-1, 4), np.asarray(det[2], dtype=float), np.asarray(det[3], dtype=int),
        np.asarray(det[4], dtype=int), np.asarray(tr[0], dtype=int), np.asarray(tr[1], dtype=float),
        np.asarray(tr[2], dtype=int), np.asarray(tr[3], dtype=float), np.asarray(tr[4], dtype=float),
        np.asarray(tr[5], dtype=bool), np.asarray(tr[6], dtype=float), np.asarray(tr[7], dtype=float),
        np.asarray(tr[8], dtype=float))


def cached_detections(scenario_path: Path, cfg: PayloadConfig, seed: int, rate_hz: float, duration_s: float,
                      cache_dir: Path | None = DEFAULT_CACHE_DIR) -> DetectedRun:
    """:func:`detect_frames`, read from / written to ``cache_dir`` (None: no cache)."""
    if cache_dir is None:
        return detect_frames(scenario_path, cfg, seed, rate_hz, duration_s)
    path = Path(cache_dir) / f"{Path(scenario_path).stem}-s{seed}-{rate_hz:g}hz-{duration_s:g}s-" \
                             f"{cache_key(scenario_path, cfg, seed, rate_hz, duration_s)}.npz"
    if path.exists():
        return DetectedRun.load(path)
    run = detect_frames(scenario_path, cfg, seed, rate_hz, duration_s)
    run.save(path)
    return run


class _RecordingLink:
    """A :class:`~payload_app.mavlink.protocols.MessageLink` that keeps every message it is given."""

    system_id = 1

    def __init__(self, supervisor_component_id: int) -> None:
        self.supervisor_component_id = supervisor_component_id
        self.sent: list[Any] = []

    def subscribe(self, msg_type: str, callback: Any, *, component: int | None = None) -> Any:
        return lambda: None

    def send(self, msg: Any, *, component_id: int | None = None) -> bool:
        self.sent.append(msg)
        return True


@dataclass(frozen=True)
class Replay:
    """What :func:`replay` produced: the scored run, the tracker's own output and truth attributes."""

    run: rf.RunData
    tracks: ev.TrackStates
    detections_per_frame: float
    scheduler_coasts_ended: int
    bucket_refused: int
    truth_attrs: dict[str, np.ndarray]
    """Per truth point (aligned with ``run.truth`` order): ``truncation``, ``occlusion``, ``visible_px``."""


def replay(detected: DetectedRun, cfg: PayloadConfig, report: ReportSettings | None = None) -> Replay:
    """Geolocate, track and report the cached frame sets through the production classes (module doc)."""
    scenario = load_scenario(Path(detected.scenario))
    o = scenario.origin
    origin = GeoOrigin(o.lat_deg, o.lon_deg, o.alt_amsl_m)
    world = World(scenario.world, origin)
    nominal = build_camera(cfg.geo)
    tracker = Tracker(cfg.tracker)
    clock = [0.0]
    link = _RecordingLink(cfg.link.supervisor_component_id)
    sink = ReportSink(report or cfg.report, link, load_dialect("payload_app"), clock=lambda: clock[0],
                      tick_hz=SINK_TICK_HZ)
    trk_rows: list[tuple[float, int, float, float, int]] = []
    tgt_rows: list[tuple[float, float, float]] = []
    period = 1.0 / detected.rate_hz
    with tempfile.TemporaryDirectory() as tmp:
        geo = cfg.geo.model_copy(update={"terrain_file": write_dem(world, Path(tmp) / "terrain.tif")})
        locator = Geolocator(geo, nominal, origin=origin)
        for i, t in enumerate(detected.t_s.tolist()):
            clock[0] = t
            state = detected.vehicle_state(i, o.alt_amsl_m)
            t_unix = EPOCH_UNIX_S + t
            sink.on_frame_set(FrameSet(seq=i, t_mono_ns=round(t * 1e9), image=np.zeros((1, 1, 5), np.uint8),
                                       t_boot_ms=state.t_boot_ms, t_unix_s=t_unix, state=state))
            targets, _ = locator.locate_all(detected.detections(i), state)
            tgt_rows += [(t_unix, g.lat_deg, g.lon_deg) for g in targets]
            tracks = tracker.update(targets, state.t_boot_ms, locator.footprint(state))
            trk_rows += [(t_unix, tr.track_id, tr.lat_deg, tr.lon_deg, ev.TRACK_STATE_CODES.get(tr.state, -1))
                         for tr in tracks]
            sink.on_tracks(tracks, t_unix_s=t_unix)
            for k in range(1, round(period * SINK_TICK_HZ)):
                clock[0] = t + k / SINK_TICK_HZ
                sink.pump()
    lat0, lon0 = o.lat_deg, o.lon_deg
    reports = [m for m in link.sent if m.get_type() == rf.REPORT_MSG_TYPE and int(m.state) != 3]
    rep = rf.make_series(
        t_unix_s=np.array([m.time_utc_us / 1e6 for m in reports]), ids=np.array([int(m.track_id) for m in reports]),
        lat_deg=np.array([m.lat / 1e7 for m in reports]), lon_deg=np.array([m.lon / 1e7 for m in reports]),
        h_acc_m=np.array([float(m.h_acc) for m in reports]), coasting=np.array([int(m.state) == 2 for m in reports]),
        origin_lat_lon=(lat0, lon0))
    truth = rf.make_series(t_unix_s=detected.truth_t_unix_s, ids=detected.truth_vid, lat_deg=detected.truth_lat_deg,
                           lon_deg=detected.truth_lon_deg, visible=detected.truth_visible, origin_lat_lon=(lat0, lon0))
    order = np.argsort(detected.truth_t_unix_s, kind="stable")
    tg = np.array(tgt_rows, dtype=float).reshape(-1, 3)
    dets = rf.make_series(t_unix_s=tg[:, 0], ids=np.full(len(tg), -1), lat_deg=tg[:, 1], lon_deg=tg[:, 2],
                          origin_lat_lon=(lat0, lon0))
    tr = np.array(trk_rows, dtype=float).reshape(-1, 5)
    states = rf.make_series(t_unix_s=tr[:, 0], ids=tr[:, 1].astype(int), lat_deg=tr[:, 2], lon_deg=tr[:, 3],
                            origin_lat_lon=(lat0, lon0))
    track_order = np.argsort(tr[:, 0], kind="stable")
    return Replay(
        run=rf.RunData(truth, rep, dets, (lat0, lon0)),
        tracks=ev.TrackStates(states, tr[track_order, 4].astype(int)),
        detections_per_frame=len(tg) / max(len(detected.t_s), 1),
        scheduler_coasts_ended=sink.scheduler.coasts_ended, bucket_refused=sink.bucket.refused,
        truth_attrs={"truncation": detected.truth_truncation[order], "occlusion": detected.truth_occlusion[order],
                     "visible_px": detected.truth_visible_px[order]},
    )


def _miss_causes(rp: Replay, breakdown: ev.RecallBreakdown) -> dict[str, int]:
    """Split the ``no_detection`` points by what truth says about the vehicle in that frame."""
    idx = breakdown.truth_index_of(rp.run.truth)
    sel = idx[breakdown.cause == "no_detection"]
    a = rp.truth_attrs
    trunc, occl, px = a["truncation"][sel], a["occlusion"][sel], a["visible_px"][sel]
    part = trunc > 0.05
    occluded = ~part & (occl > 0.3)
    small = ~part & ~occluded & (px < 120)
    return {"partly_out_of_frame": int(part.sum()), "occluded": int(occluded.sum()), "small": int(small.sum()),
            "clear_view": int((~part & ~occluded & ~small).sum())}


def score_replay(rp: Replay, hold_s: float = 1.0) -> dict[str, Any]:
    """The ``sitl run`` metrics of a replay (observed / coasting / all), plus the recall breakdown."""
    metrics = ev.score_run(rp.run, hold_s=hold_s, mot=False)
    index = TruthIndex(rp.run.truth)
    bd = ev.recall_breakdown(rp.run, index, hold_s, tracks=rp.tracks)
    return {**metrics, "recall_breakdown": {**bd.counts(), "no_detection_by_truth": _miss_causes(rp, bd)},
            "detections_per_frame": round(rp.detections_per_frame, 3),
            "coasts_ended_by_h_acc": rp.scheduler_coasts_ended, "budget_refusals": rp.bucket_refused}


def summary(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The headline numbers of :func:`score_replay` (rounded) for before/after tables."""
    o, c = metrics["reports"], metrics["coasting"]

    def r(v: Any) -> Any:
        return round(v, 3) if isinstance(v, float) else v

    return {"recall": r(o["recall_5m"]), "recall_all": r(metrics["all_reports"]["recall_5m"]),
            "purity": r(o["purity"]), "cep50_m": r(o["cep50_m"]), "precision_5m": r(o["precision_5m"]),
            "h_acc_cal_obs": r(o["h_acc_calibration"]), "h_acc_cal_coast": r(c["h_acc_calibration"]),
            "coast_share": r(metrics["coasting_share"]), "n_obs": o["reports_total"], "n_coast": c["reports_total"],
            "tracks": metrics["counts"]["tracks"]}


def lockstep_accuracy(scenario_path: Path = DEFAULT_SCENARIO, profile_path: Path = DEFAULT_CONFIG,
                      duration_s: float = 150.0, rate_hz: float = 4.0, seed: int = 0,
                      overrides: Mapping[str, str] | None = None,
                      cache_dir: Path | None = DEFAULT_CACHE_DIR) -> dict[str, Any]:
    """Detect (cached), replay and score one scenario run (see the module docstring)."""
    cfg = load_config(profile_path, environ=dict(overrides or {}))
    detected = cached_detections(Path(scenario_path), cfg, seed, rate_hz, duration_s, cache_dir)
    metrics = score_replay(replay(detected, cfg))
    return {"scenario": str(scenario_path), "seed": seed, "rate_hz": rate_hz, "duration_s": duration_s,
            "overrides": dict(overrides or {}), "summary": summary(metrics), **metrics}


def _overrides(pairs: Sequence[str]) -> dict[str, str]:
    """``section.key=value`` -> ``{"PAYLOAD_SECTION__KEY": value}`` (the profile's environment overrides)."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or "." not in key:
            raise SystemExit(f"--set {pair!r}: expected SECTION.KEY=VALUE")
        out["PAYLOAD_" + key.replace(".", "__").upper()] = value
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.lockstep", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    p.add_argument("--seed", type=int, action="append", help="repeatable; default 0")
    p.add_argument("--rate", type=float, default=4.0, help="trigger rate, Hz")
    p.add_argument("--duration", type=float, default=150.0, help="seconds from the start of the survey")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--no-cache", action="store_true")
    p.add_argument("--json", type=Path, default=None, help="write the full metrics here")
    p.add_argument("--full", action="store_true", help="print every metric, not only the summary")
    args = p.parse_args(argv)
    results = []
    for seed in args.seed or [0]:
        t0 = time.process_time()
        res = lockstep_accuracy(args.scenario, args.config, args.duration, args.rate, seed, _overrides(args.sets),
                                None if args.no_cache else DEFAULT_CACHE_DIR)
        res["cpu_s"] = round(time.process_time() - t0, 1)
        results.append(res)
        shown = res if args.full else {"seed": seed, **res["summary"], "breakdown": res["recall_breakdown"],
                                       "cpu_s": res["cpu_s"]}
        print(json.dumps(shown, default=float))
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
