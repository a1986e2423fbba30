"""Choice of the primary track: the one stock ground stations see in CAMERA_TRACKING_*_STATUS.

Sticky: the current primary stays primary while it is confirmed or coasting; otherwise the
confirmed track with the highest ``best_score`` (ties: lowest id) takes over.
"""

from __future__ import annotations

from collections.abc import Sequence

from payload_app.types import Track


class PrimaryTrackSelector:
    def __init__(self) -> None:
        self.track_id: int | None = None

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
