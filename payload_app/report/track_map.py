"""A PNG map of received tracks (matplotlib, Agg backend; no display needed)."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

from payload_app.report.received import ReceivedReport


def plot_tracks(reports: Sequence[ReceivedReport], path: Path, *, title: str = "payload tracks") -> None:
    """Draw one line per track id (lon on x, lat on y, equal-distance aspect) and its last position."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    by_track: dict[int | None, list[ReceivedReport]] = defaultdict(list)
    for r in reports:
        by_track[r.track_id].append(r)
    fig = Figure(figsize=(7, 7), dpi=100)
    ax = fig.subplots()
    lats = [r.lat_deg for r in reports]
    for tid, group in sorted(by_track.items(), key=lambda kv: -1 if kv[0] is None else kv[0]):
        xs, ys = [r.lon_deg for r in group], [r.lat_deg for r in group]
        (line,) = ax.plot(xs, ys, "-", linewidth=1.2)
        ax.plot(xs[-1:], ys[-1:], "o", color=line.get_color())
        ax.annotate(str(tid), (xs[-1], ys[-1]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    if lats:
        ax.set_aspect(1.0 / max(math.cos(math.radians(sum(lats) / len(lats))), 1e-6))
    ax.set_xlabel("longitude [deg]")
    ax.set_ylabel("latitude [deg]")
    ax.set_title(f"{title} ({len(by_track)} tracks, {len(reports)} reports)")
    ax.grid(True, alpha=0.3)
    ax.ticklabel_format(useOffset=False)
    fig.savefig(path)
