"""``payload-app dataset synth`` and ``payload-app dataset preview``."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from payload_app.geo.settings import GeoSettings
    from sitl.world.world import World

# Building the parser imports no world, renderer or plotting module: each handler imports them.

log = logging.getLogger(__name__)


def _camera_settings(config: Path | None) -> GeoSettings:
    """The ``[geo]`` camera of a payload profile (raises ConfigError), or the defaults."""
    from payload_app.config import load_config
    from payload_app.geo.settings import GeoSettings

    return GeoSettings() if config is None else load_config(config).geo


def _world_and_trajectory(scenario_path: Path | None, seed: int) -> tuple[World, object | None]:
    """The scenario's world at its origin and its true trajectory, or the default world (raises ScenarioError)."""
    from payload_app.geo.frames import GeoOrigin
    from sitl.world.settings import WorldSettings
    from sitl.world.world import World

    if scenario_path is None:
        return World(WorldSettings(seed=seed)), None
    from sitl.autopilot.trajectory import Trajectory
    from sitl.scenario import load_scenario

    scenario = load_scenario(scenario_path)
    origin = GeoOrigin(scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_amsl_m)
    world = World(scenario.world.model_copy(update={"seed": seed}), origin)
    return world, Trajectory(scenario, seed=seed)


def _synth(args: argparse.Namespace) -> int:
    from payload_app.config import ConfigError
    from payload_app.geo.geolocate import build_camera
    from sitl.scenario import ScenarioError
    from sitl.world.dataset import write_dataset
    from sitl.world.renderer import Renderer

    try:
        geo = _camera_settings(args.config)  # fail fast, before the world is built
        world, trajectory = _world_and_trajectory(args.scenario, args.seed)
    except (ConfigError, ScenarioError) as exc:
        log.error("%s", exc)
        return 2
    renderer = Renderer(world, build_camera(geo))
    try:
        summary = write_dataset(
            args.out, args.frames, renderer, seed=args.seed, night_fraction=args.night_fraction,
            wet_fraction=args.wet_fraction, seq_len=args.seq_len, trajectory=trajectory, workers=args.workers,
            progress=not args.no_progress,
        )
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    wet = f", {summary.wet_frames} wet" if summary.wet_frames else ""
    print(f"wrote {summary.frames} frames ({summary.night_frames} night{wet}, {summary.boxes} boxes) "
          f"to {summary.out_dir} in {summary.wall_s:.1f} s: {summary.frames_per_s:.1f} frames/s wall, "
          f"{summary.frames / max(summary.cpu_s, 1e-9):.1f} frames per CPU-second")
    return 0


def _preview(args: argparse.Namespace) -> int:
    from sitl.world.preview import write_preview

    out = args.out or Path(args.dir) / "preview.png"
    try:
        path = write_preview(args.dir, out, args.frames)
    except (ValueError, OSError) as exc:
        log.error("%s", exc)
        return 2
    print(f"wrote {path}")
    return 0


def _stats(args: argparse.Namespace) -> int:
    from sitl.world.sensor_stats import dataset_contrast_report

    try:
        report = dataset_contrast_report(args.dir, args.channel, args.min_sigma)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    print(json.dumps(report, indent=1))
    return 0


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{value} is outside [0, 1]")
    return value


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="synthetic tri-modal datasets: write, preview and measure")
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)

    s = dsub.add_parser("synth", help="render a synthetic dataset in the paper's layout")
    s.add_argument("--out", type=Path, required=True, help="output directory")
    s.add_argument("--frames", type=_positive, required=True, help="number of frames")
    s.add_argument("--seed", type=int, default=0, help="world and sampling seed (same seed: same bytes)")
    s.add_argument("--night-fraction", type=_fraction, default=0.39, help="fraction of night sequences (paper 0.39)")
    s.add_argument("--wet-fraction", type=_fraction, default=0.0,
                   help="fraction of sequences in rain, any time of day: their LWIR contrasts washed out "
                        "96-99.5 %% (the LWIR's hard case; default 0, dry)")
    s.add_argument("--scenario", type=Path, default=None, help="fly the scenario's true trajectory instead")
    s.add_argument("--config", type=Path, default=None,
                   help="payload profile whose [geo] camera renders the frames (default: GeoSettings defaults)")
    s.add_argument("--seq-len", type=_positive, default=20, help="frames per sequence (split unit)")
    s.add_argument("--workers", type=_positive, default=1,
                   help="render processes (same output for any number; 2 pays off only on idle cores)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(handler=_synth)

    v = dsub.add_parser("preview", help="PNG mosaic of RGB, thermal and event with boxes")
    v.add_argument("dir", type=Path, help="dataset directory")
    v.add_argument("--out", type=Path, default=None, help="PNG file (default DIR/preview.png)")
    v.add_argument("--frames", type=_positive, default=8, help="frames in the mosaic")
    v.set_defaults(handler=_preview)

    st = dsub.add_parser("stats", help="JSON: how well a channel shows the labelled vehicles (box contrast in "
                                       "frame sigmas, by day / night, wet / dry, moving / parked)")
    st.add_argument("dir", type=Path, help="dataset directory")
    st.add_argument("--channel", choices=("red", "green", "blue", "thermal", "event"), default="thermal",
                    help="channel of the 5-channel frames (default thermal)")
    st.add_argument("--min-sigma", type=float, default=0.3,
                    help="|contrast| at which a frame or box counts as showing its vehicles (default 0.3)")
    st.set_defaults(handler=_stats)
