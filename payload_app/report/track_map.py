"""A PNG map of received tracks (matplotlib, Agg backend; no display needed).

The map is drawn in local north/east metres about the first report (pymap3d), at equal aspect,
over the roads when a GeoJSON file of them is given (``LineString``/``MultiLineString``
features; ``sitl run`` writes the world's as ``roads.geojson``). Each track is one colour:
observed stretches (new/updated reports) solid, coasting stretches (predictions without a
detection) dashed and thin. Tracks still current (in the ground tool's table) end in a dot
with their id; tracks that were lost or aged out are faded and end in a cross.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from payload_app.report.received import ReceivedReport


def read_road_lines(path: Path) -> list[np.ndarray]:
    """``(K, 2)`` arrays of ``[lon_deg, lat_deg]`` for every (Multi)LineString in a GeoJSON file.

    Raises ValueError naming the file when it is not readable GeoJSON.
    """
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"roads {path}: not readable GeoJSON: {exc}") from None
    lines: list[np.ndarray] = []
    features = doc.get("features", []) if isinstance(doc, dict) else []
    for feat in features:
        geom = (feat or {}).get("geometry") or {}
        coords: Any = geom.get("coordinates")
        kind = geom.get("type")
        parts = [coords] if kind == "LineString" else coords if kind == "MultiLineString" else []
        for part in parts or []:
            arr = np.asarray(part, dtype=float)
            if arr.ndim == 2 and arr.shape[0] >= 2 and arr.shape[1] >= 2:
                lines.append(arr[:, :2])
    return lines


def _runs(states: Sequence[str]) -> list[tuple[int, int, bool]]:
    """``(start, stop, coasting)`` index runs of one kind; a coasting run starts at the report
    before it so that the line stays connected."""
    out: list[tuple[int, int, bool]] = []
    start = 0
    for k in range(1, len(states) + 1):
        if k == len(states) or (states[k] == "coasting") != (states[start] == "coasting"):
            coasting = states[start] == "coasting"
            out.append((max(start - 1, 0) if coasting else start, k + 1 if k < len(states) and not coasting else k,
                        coasting))
            start = k
    return out


def plot_tracks(reports: Sequence[ReceivedReport], path: Path, *, title: str = "payload tracks",
                current: Collection[int] | None = None, roads: Path | None = None) -> None:
    """Draw every track (see the module doc). ``current``: ids still in the table (None: all)."""
    import matplotlib
    import pymap3d

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    pts = [r for r in reports if np.isfinite(r.lat_deg) and np.isfinite(r.lon_deg)]
    fig = Figure(figsize=(8, 8), dpi=100)
    ax = fig.subplots()
    lat0, lon0 = (pts[0].lat_deg, pts[0].lon_deg) if pts else (0.0, 0.0)

    def ne(lat: Sequence[float], lon: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        n, e, _ = pymap3d.geodetic2ned(np.asarray(lat), np.asarray(lon), np.zeros(len(lat)), lat0, lon0, 0.0)
        return np.atleast_1d(n), np.atleast_1d(e)

    by_track: dict[int | None, list[ReceivedReport]] = defaultdict(list)
    for r in pts:
        by_track[r.track_id].append(r)
    cmap = matplotlib.colormaps["tab10"]
    all_n: list[np.ndarray] = []
    all_e: list[np.ndarray] = []
    for k, (tid, group) in enumerate(sorted(by_track.items(), key=lambda kv: -1 if kv[0] is None else kv[0])):
        n, e = ne([r.lat_deg for r in group], [r.lon_deg for r in group])
        all_n.append(n)
        all_e.append(e)
        live = group[-1].state != "lost" and (current is None or tid in current)
        colour, alpha = cmap(k % 10), (1.0 if live else 0.35)
        for a, b, coasting in _runs([r.state for r in group]):
            ax.plot(e[a:b], n[a:b], "--" if coasting else "-", lw=0.8 if coasting else 1.6, color=colour, alpha=alpha)
        if live:
            ax.plot(e[-1:], n[-1:], "o", color=colour)
            ax.annotate(str(tid), (e[-1], n[-1]), textcoords="offset points", xytext=(4, 4), fontsize=8)
        else:
            ax.plot(e[-1:], n[-1:], "x", color=colour, alpha=alpha)
    if all_n:
        n_all, e_all = np.concatenate(all_n), np.concatenate(all_e)
        pad = 30.0
        ax.set_xlim(e_all.min() - pad, e_all.max() + pad)
        ax.set_ylim(n_all.min() - pad, n_all.max() + pad)
    if roads is not None:
        xlim, ylim = ax.get_xlim(), ax.get_ylim()
        for line in read_road_lines(roads):
            rn, re_ = ne(line[:, 1].tolist(), line[:, 0].tolist())
            ax.plot(re_, rn, "-", color="0.85", lw=4, zorder=0, solid_capstyle="round")
        if all_n:
            ax.set_xlim(xlim)
            ax.set_ylim(ylim)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(f"east [m] of {lat0:.6f}, {lon0:.6f}")
    ax.set_ylabel("north [m]")
    ax.set_title(f"{title} ({len(by_track)} tracks, {len(reports)} reports)")
    ax.grid(True, alpha=0.3)
    ax.legend(handles=[Line2D([], [], color="k", lw=1.6, label="observed"),
                       Line2D([], [], color="k", lw=0.8, ls="--", label="coasting"),
                       Line2D([], [], color="k", marker="o", ls="", label="current"),
                       Line2D([], [], color="k", marker="x", ls="", alpha=0.35, label="lost / aged out")],
              loc="upper right", fontsize=8)
    fig.savefig(path)
