"""Bandwidth budget for reports: a token bucket and the order in which tracks get the bytes.

The radio budget (``ReportSettings.bandwidth_bytes_s``) covers everything the payload sends. The
link's own traffic (heartbeats of four components, ACKs, parameters, STATUSTEXT) is paid from a
fixed reserve (``reserved_bytes_s``); reports spend the rest through :class:`TokenBucket`.
:class:`TrackScheduler` decides which tracks go first: new and changed tracks (state change,
first report, loss, re-acquisition), then the others round-robin (least recently sent first), each
at most at ``report_rate_hz`` unless it changed (coasting tracks at ``coast_report_rate_hz``; the
change to coasting waits for the track's next periodic report, see :meth:`TrackScheduler._urgent`). A coasting
track is reported only while its h_acc stays within ``max_coast_h_acc_m``: then it is reported
lost once and dropped (a later re-acquisition as a confirmed track is reported as new). With
``coast_in_view`` off, a coasting track inside the camera view is held: not reported until it is
seen again, leaves the view or is lost (:meth:`TrackScheduler.held`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

from payload_app.report.encoders import h_acc_m
from payload_app.types import Track

REPORTED_STATES = ("confirmed", "coasting", "lost")


class TokenBucket:
    """Classic token bucket in bytes: ``rate_bytes_s`` refill, at most ``burst_bytes`` banked.

    ``clock`` returns seconds (monotonic). Not thread-safe; use from one asyncio loop.
    """

    def __init__(self, rate_bytes_s: float, burst_bytes: float, *, clock: Callable[[], float] = time.monotonic):
        if not rate_bytes_s > 0:
            raise ValueError(f"rate_bytes_s {rate_bytes_s!r}: must be > 0")
        if not burst_bytes > 0:
            raise ValueError(f"burst_bytes {burst_bytes!r}: must be > 0")
        self.rate_bytes_s = float(rate_bytes_s)
        self.burst_bytes = float(burst_bytes)
        self._clock = clock
        self._tokens = float(burst_bytes)
        self._t_s = clock()
        self.spent_bytes = 0
        self.refused = 0

    def _refill(self) -> None:
        now = self._clock()
        self._tokens = min(self.burst_bytes, self._tokens + (now - self._t_s) * self.rate_bytes_s)
        self._t_s = now

    def available(self) -> float:
        """Bytes that may be sent right now."""
        self._refill()
        return self._tokens

    def try_consume(self, n_bytes: int) -> bool:
        """Take ``n_bytes`` if they are available (True), else leave the bucket as is (False)."""
        if n_bytes < 0:
            raise ValueError(f"n_bytes {n_bytes!r}: must be >= 0")
        self._refill()
        if n_bytes > self._tokens:
            self.refused += 1
            return False
        self._tokens -= n_bytes
        self.spent_bytes += n_bytes
        return True


@dataclass
class _Entry:
    track: Track
    last_sent_s: float | None = None
    sent_state: str | None = None
    changed_s: float = 0.0

    @property
    def changed(self) -> bool:
        return self.sent_state != self.track.state


class TrackScheduler:
    """Which track reports are due, in priority order.

    Call :meth:`update` with the tracker's output every frame (tentative tracks are ignored), then
    iterate :meth:`due` and call :meth:`mark_sent` for each report actually sent. A lost track is
    reported once (if it was ever reported) and then forgotten; so is a track that vanishes from
    the tracker's output without being reported lost.
    """

    def __init__(self, report_rate_hz: float, max_coast_h_acc_m: float = math.inf,
                 coast_report_rate_hz: float | None = None, coast_in_view: bool = True) -> None:
        if coast_report_rate_hz is not None and not coast_report_rate_hz > 0:
            raise ValueError(f"coast_report_rate_hz {coast_report_rate_hz!r}: must be > 0")
        self.coast_report_rate_hz = coast_report_rate_hz
        self.coast_in_view = coast_in_view
        """False: a coasting track predicted inside the camera view is held (see :meth:`held`)."""
        self.set_rate_hz(report_rate_hz)
        self.max_coast_h_acc_m = max_coast_h_acc_m
        self._entries: dict[int, _Entry] = {}
        self._retired: set[int] = set()
        """Coasting tracks dropped for their h_acc; ignored until the tracker confirms them again."""
        self.coasts_ended = 0
        """Coasting tracks reported lost because their h_acc passed ``max_coast_h_acc_m``."""

    def too_uncertain(self, track: Track) -> bool:
        """A coasting track whose h_acc (1-sigma, m) exceeds ``max_coast_h_acc_m`` (or is not finite)."""
        if track.state != "coasting":
            return False
        h_acc = h_acc_m(track.cov_ne_m2)
        return not (math.isfinite(h_acc) and h_acc <= self.max_coast_h_acc_m)

    def held(self, track: Track) -> bool:
        """A coasting track the camera is looking at (the tracker's ``extra["in_view"]``), with
        ``coast_in_view`` off: it is not reported (nor lost) while it stays so; its last report
        stands until it is detected again (reported at once), leaves the view (then reported
        coasting) or is deleted (reported lost). In view, a missing detection more often means
        the track is already off the vehicle than that the vehicle hid, so such predictions are
        the least trustworthy reports there are."""
        return (not self.coast_in_view and track.state == "coasting"
                and float(track.extra.get("in_view", 0.0)) >= 1.0)

    def reportable(self, tracks: Iterable[Track]) -> list[Track]:
        """Confirmed tracks and the coasting ones still within ``max_coast_h_acc_m`` (and not dropped).
        Held tracks are among them: the primary track (an operator's pin) and the mirror keep a
        track the camera misses for a frame; only its PAYLOAD_TRACK_REPORT waits."""
        return [t for t in tracks if t.state == "confirmed"
                or (t.state == "coasting" and t.track_id not in self._retired and not self.too_uncertain(t))]

    def set_rate_hz(self, report_rate_hz: float) -> None:
        if not report_rate_hz > 0:
            raise ValueError(f"report_rate_hz {report_rate_hz!r}: must be > 0")
        self.period_s = 1.0 / report_rate_hz
        coast_hz = report_rate_hz if self.coast_report_rate_hz is None else min(report_rate_hz,
                                                                                 self.coast_report_rate_hz)
        self.coast_period_s = 1.0 / coast_hz
        """Re-report period of a coasting track (a prediction carries no new measurement)."""

    def __len__(self) -> int:
        return len(self._entries)

    def update(self, tracks: Iterable[Track], now_s: float) -> None:
        """Take the tracker's full current output; tracks absent from it are forgotten."""
        seen: set[int] = set()
        present: set[int] = set()
        for track in tracks:
            if track.state not in REPORTED_STATES:
                continue
            present.add(track.track_id)
            if track.track_id in self._retired:
                if track.state != "confirmed":
                    continue  # dropped: its lost report is out (or due) already
                self._retired.discard(track.track_id)  # re-acquired: reported as new
                self._entries.pop(track.track_id, None)
            elif self.too_uncertain(track):
                self._retired.add(track.track_id)
                self.coasts_ended += 1
                track = dataclasses.replace(track, state="lost")
            seen.add(track.track_id)
            entry = self._entries.get(track.track_id)
            if entry is None:
                if track.state == "lost" or self.held(track):
                    continue  # never reported: nothing to retract, nothing to hold
                self._entries[track.track_id] = _Entry(track, changed_s=now_s)
                continue
            if track.state != entry.track.state:
                entry.changed_s = now_s
            entry.track = track
        for track_id in [t for t, e in self._entries.items() if t not in seen and e.track.state != "lost"]:
            del self._entries[track_id]
        self._retired &= present

    def is_first_report(self, track_id: int) -> bool:
        entry = self._entries.get(track_id)
        return entry is None or entry.sent_state is None

    def _period_s(self, entry: _Entry) -> float:
        """Re-report period of an entry: ``period_s``, or ``coast_period_s`` once its coasting is out."""
        return self.coast_period_s if entry.track.state == entry.sent_state == "coasting" else self.period_s

    @staticmethod
    def _urgent(entry: _Entry) -> bool:
        """A change reported at once: a new track, a loss, a re-acquisition. A reported track that
        starts coasting is not urgent: it goes out when its next report is due anyway (within
        ``period_s``), so a detection missed for a frame or two, re-acquired before that, makes no
        coasting report at all (the ground station keeps the last observed one meanwhile)."""
        return entry.changed and not (entry.track.state == "coasting" and entry.sent_state is not None)

    def due(self, now_s: float) -> Iterator[Track]:
        """Tracks to report now: urgent changes (oldest first), then round-robin by age; held ones never."""
        entries = [e for e in self._entries.values() if not self.held(e.track)]
        changed = sorted((e for e in entries if self._urgent(e)), key=lambda e: e.changed_s)
        periodic = sorted(
            (e for e in entries
             if not self._urgent(e) and e.last_sent_s is not None and now_s - e.last_sent_s >= self._period_s(e)),
            key=lambda e: e.last_sent_s or 0.0,
        )
        for entry in (*changed, *periodic):
            yield entry.track

    def mark_sent(self, track: Track, now_s: float) -> None:
        entry = self._entries.get(track.track_id)
        if entry is None:
            return
        if track.state == "lost":
            del self._entries[track.track_id]
            return
        entry.last_sent_s = now_s
        entry.sent_state = track.state
