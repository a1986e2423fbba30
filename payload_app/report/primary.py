"""Choice of the primary track: the one stock ground stations see in CAMERA_TRACKING_*_STATUS.

Sticky: the current primary stays primary while it is confirmed or coasting; otherwise the
confirmed track with the highest ``best_score`` (ties: lowest id) takes over. An operator can
pin a track by pointing at it in the image (MAV_CMD_CAMERA_TRACK_POINT / _RECTANGLE) and
release it (MAV_CMD_CAMERA_STOP_TRACKING).
"""

from __future__ import annotations

from collections.abc import Sequence

from payload_app.types import FRAME_HEIGHT_PX, FRAME_WIDTH_PX, Track


def _normalized_box(track: Track) -> tuple[float, float, float, float] | None:
    if track.last_box_xyxy_px is None:
        return None
    x0, y0, x1, y1 = track.last_box_xyxy_px
    return (x0 / FRAME_WIDTH_PX, y0 / FRAME_HEIGHT_PX, x1 / FRAME_WIDTH_PX, y1 / FRAME_HEIGHT_PX)


def track_at(tracks: Sequence[Track], x: float, y: float, radius: float = 0.0) -> Track | None:
    """The live track whose last box (normalized image coordinates, 0..1) is nearest to ``(x, y)``
    among those within ``radius`` of it; None when no box is that close."""
    best: tuple[float, Track] | None = None
    for t in tracks:
        box = _normalized_box(t) if t.state in ("confirmed", "coasting") else None
        if box is None:
            continue
        dx = max(box[0] - x, 0.0, x - box[2])
        dy = max(box[1] - y, 0.0, y - box[3])
        dist = (dx * dx + dy * dy) ** 0.5
        if dist <= radius and (best is None or dist < best[0]):
            best = (dist, t)
    return None if best is None else best[1]


class PrimaryTrackSelector:
    def __init__(self) -> None:
        self.track_id: int | None = None

    def pin(self, track_id: int) -> None:
        """Make ``track_id`` primary (it stays primary while it is alive)."""
        self.track_id = track_id

    def release(self) -> None:
        """Forget the current primary; the best confirmed track is chosen at the next select."""
        self.track_id = None

    def select(self, tracks: Sequence[Track]) -> Track | None:
        live = {t.track_id: t for t in tracks if t.state in ("confirmed", "coasting")}
        if self.track_id in live:
            return live[self.track_id]
        confirmed = [t for t in live.values() if t.state == "confirmed"]
        if not confirmed:
            self.track_id = None
            return None
        best = min(confirmed, key=lambda t: (-t.best_score, t.track_id))
        self.track_id = best.track_id
        return best
