"""The renderer's look is pinned: statistics of fixed-seed frames against a stored reference.

The reference (``data/render_reference.json``) was written by the renderer as it was before the
speed work of issue 12 (commit 6ebf4ac), and written again for two intended changes of the
look: the event camera's dark floor at 94 dB instead of 48 dB (night events under ego-motion
doubled; by day +3 %, in the shadows), which detector rounds 5-7 were trained on, and
(2026-12-25) the frame camera's per-vehicle motion blur (:mod:`sitl.world.motion_blur`:
the day and dusk frames here unchanged, at night the lamps' streaks raise the RGB box contrast
from 1.46-1.82 to 1.54-1.89 frame sigma). A faster
renderer must give the same frames up to noise-level differences: per channel mean and standard
deviation, the contrast of the vehicle boxes against the frame (RGB luma and thermal, in frame
standard deviations), the event count and the event frame's activity, and the same labelled
boxes. Regenerate (only for an intended change of the look) with
``PYTHONPATH=$PWD .venv/bin/python tests/world/test_render_equivalence.py``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from payload_app.geo.geolocate import build_camera
from payload_app.geo.settings import GeoSettings
from sitl.world.poses import random_pass
from sitl.world.renderer import Renderer
from sitl.world.settings import TerrainSettings, TrafficSettings, WorldSettings
from sitl.world.world import World

REFERENCE = Path(__file__).parent / "data" / "render_reference.json"
FRAMES_PER_TOD = 3
LUMA = np.array([0.2126, 0.7152, 0.0722])


def _world() -> World:
    """A 300 m world with clutter, moving and parked traffic and 6 m of rolling terrain."""
    return World(WorldSettings(seed=5, size_m=300.0, terrain=TerrainSettings(kind="grid", grid_amplitude_m=3.0),
                               traffic=TrafficSettings(moving=30, parked=40, horizon_s=120.0)))


def _box_contrast(image: np.ndarray, boxes: list[tuple[int, int, int, int]]) -> float:
    """Mean over boxes of |box mean - frame mean| / frame std (either sign of contrast counts)."""
    std = float(image.std()) or 1.0
    values = [abs(float(image[y0:y1, x0:x1].mean()) - float(image.mean())) / std
              for x0, y0, x1, y1 in boxes if x1 > x0 and y1 > y0]
    return float(np.mean(values)) if values else 0.0


def render_statistics() -> dict[str, Any]:
    """Statistics of 3 consecutive frames (0.25 s apart) per time of day, one camera pass each."""
    world = _world()
    renderer = Renderer(world, build_camera(GeoSettings()))
    out: dict[str, Any] = {}
    for i, tod in enumerate(("day", "dusk", "night")):
        fp = random_pass(np.random.default_rng([7, i]), world.settings.size_m, 10.0, 4.0, alt_range_m=(70.0, 90.0),
                         centre_ne_m=np.zeros(2))
        renderer.events.reset()
        for k in range(FRAMES_PER_TOD):
            frame = renderer.render(fp.pose_at, 11.0 + 0.25 * k, tod, np.random.default_rng([11, i, k]))
            boxes = [tuple(round(v) for v in b.box_xyxy_px) for b in frame.truth if b.labelled]
            luma = frame.rgb.astype(np.float64) @ LUMA
            event = frame.event.astype(np.float64) - 128.0
            out[f"{tod}_{k}"] = {
                "rgb_mean": [float(frame.rgb[..., c].mean()) for c in range(3)],
                "rgb_std": [float(frame.rgb[..., c].std()) for c in range(3)],
                "thermal_counts_mean": float(frame.thermal_counts.mean()),
                "thermal_counts_std": float(frame.thermal_counts.std()),
                "thermal_mean": float(frame.thermal.mean()), "thermal_std": float(frame.thermal.std()),
                "event_count": len(frame.events.t_us),
                "event_active": float(np.mean(event != 0)), "event_abs_mean": float(np.abs(event).mean()),
                "boxes": len(boxes),
                "rgb_box_contrast": _box_contrast(luma, boxes),
                "thermal_box_contrast": _box_contrast(frame.thermal_counts.astype(np.float64), boxes),
                "event_box_active": float(np.mean([np.mean(event[y0:y1, x0:x1] != 0) for x0, y0, x1, y1 in boxes
                                                   if x1 > x0 and y1 > y0])) if boxes else 0.0,
            }
    return out


@pytest.fixture(scope="module")
def stats() -> dict[str, Any]:
    return render_statistics()


def test_rendered_frames_match_the_reference_look(stats: dict[str, Any]) -> None:
    ref = json.loads(REFERENCE.read_text(encoding="utf-8"))
    assert set(stats) == set(ref)
    for key, want in ref.items():
        got = stats[key]
        assert got["boxes"] == want["boxes"], key
        assert got["rgb_mean"] == pytest.approx(want["rgb_mean"], abs=0.15), key
        assert got["rgb_std"] == pytest.approx(want["rgb_std"], abs=0.15), key
        assert got["thermal_counts_mean"] == pytest.approx(want["thermal_counts_mean"], abs=2.0), key  # 0.02 K
        assert got["thermal_counts_std"] == pytest.approx(want["thermal_counts_std"], rel=0.005), key
        assert got["thermal_mean"] == pytest.approx(want["thermal_mean"], abs=0.3), key
        assert got["thermal_std"] == pytest.approx(want["thermal_std"], abs=0.3), key
        assert got["event_count"] == pytest.approx(want["event_count"], rel=0.005), key
        assert got["event_active"] == pytest.approx(want["event_active"], abs=0.002), key
        assert got["event_abs_mean"] == pytest.approx(want["event_abs_mean"], rel=0.01), key
        assert got["rgb_box_contrast"] == pytest.approx(want["rgb_box_contrast"], abs=0.01), key
        assert got["thermal_box_contrast"] == pytest.approx(want["thermal_box_contrast"], abs=0.01), key
        # vehicle shadows are hard-edged (OpenCV antialiases 8-bit images only): a polygon vertex
        # moved by 1/8 px flips whole pixels, and over the five event sub-frames the long dusk
        # shadows then change a few small boxes' event activity by up to ~0.015
        assert got["event_box_active"] == pytest.approx(want["event_box_active"], abs=0.02), key


def test_reference_frames_are_not_trivial(stats: dict[str, Any]) -> None:
    """The pinned frames exercise what matters: vehicles, events, shadows and night lamps."""
    assert all(s["boxes"] >= 1 for s in stats.values())
    assert all(s["event_count"] > 1000 for s in stats.values())
    night = [s for k, s in stats.items() if k.startswith("night")]
    day = [s for k, s in stats.items() if k.startswith("day")]
    assert np.mean([s["rgb_mean"][1] for s in night]) < 0.5 * np.mean([s["rgb_mean"][1] for s in day])


if __name__ == "__main__":
    REFERENCE.parent.mkdir(exist_ok=True)
    REFERENCE.write_text(json.dumps(render_statistics(), indent=1) + "\n", encoding="utf-8")
    print(f"wrote {REFERENCE}", file=sys.stderr)
