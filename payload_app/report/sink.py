"""The MAVLink report sink: tracks and frame sets in, budgeted report messages out.

Per call of :meth:`ReportSink.on_tracks` (every processed frame) and every tick of its own
timer, the sink sends, within the token bucket (``bandwidth_bytes_s - reserved_bytes_s``):

1. CAMERA_IMAGE_CAPTURED (263) for each captured frame set (geotagged with its pose), queued by
   :meth:`on_frame_set`;
2. CAMERA_TRACKING_GEO_STATUS (276) and CAMERA_TRACKING_IMAGE_STATUS (275) for the primary track
   at ``primary_track_rate_hz``, and CAMERA_FOV_STATUS (271) at ``fov_status_rate_hz``, from the
   camera component;
3. PAYLOAD_TRACK_REPORT for confirmed, coasting and just-lost tracks, new and changed first,
   the rest round-robin at ``report_rate_hz`` (from the supervisor component). A coasting track
   is reported while its h_acc stays within ``max_coast_h_acc_m``, then lost once.

What does not fit waits for the next tick. Every sent report is recorded in the flight record
when a store is given. Rates can be changed with SET_MESSAGE_INTERVAL (:meth:`set_message_interval`)
and by the parameters ``RPT_RATE_HZ`` / ``ADSB_MIRROR`` (:meth:`bind_parameters`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Callable, Sequence
from types import ModuleType, TracebackType
from typing import Any, Protocol

from payload_app.aio import cancel_and_wait
from payload_app.mavlink.protocols import MessageLink
from payload_app.report import encoders as enc
from payload_app.report.budget import TokenBucket, TrackScheduler
from payload_app.report.primary import PrimaryTrackSelector, track_at
from payload_app.report.settings import ReportSettings
from payload_app.types import FrameSet, Track

log = logging.getLogger(__name__)

MSG_CAMERA_IMAGE_CAPTURED = 263
MSG_CAMERA_FOV_STATUS = 271
MSG_CAMERA_TRACKING_IMAGE_STATUS = 275
MSG_CAMERA_TRACKING_GEO_STATUS = 276


class SentReportLog(Protocol):
    """Where sent reports are recorded (:class:`~payload_app.report.store.SessionStore`)."""

    def record_report(self, msg_name: str, msg_id: int, n_bytes: int, track_id: int | None = None) -> None: ...


class TrackMirror(Protocol):
    """An extra consumer of reported tracks (the ADS-B mirror)."""

    enabled: bool

    def publish(self, tracks: Sequence[Track]) -> None: ...


class _Periodic:
    """A message stream with a period in seconds (None: stopped)."""

    def __init__(self, rate_hz: float) -> None:
        self.default_period_s = 1.0 / rate_hz if rate_hz > 0 else None
        self.period_s = self.default_period_s
        self.last_s: float | None = None

    def due(self, now_s: float) -> bool:
        return self.period_s is not None and (self.last_s is None or now_s - self.last_s >= self.period_s)

    def set_interval_us(self, interval_us: float) -> None:
        self.period_s = None if interval_us < 0 else self.default_period_s if interval_us == 0 else interval_us / 1e6


class ReportSink:
    """Sends reports over ``link`` within the bandwidth budget (async context manager for its timer).

    ``dialect`` must define PAYLOAD_TRACK_REPORT (``load_dialect("payload_app")``). ``signed``:
    the link signs (13 more bytes per message). ``fov_deg``: horizontal and vertical field of
    view of the common image plane for CAMERA_FOV_STATUS.
    """

    def __init__(
        self, settings: ReportSettings, link: MessageLink, dialect: ModuleType, *,
        store: SentReportLog | None = None, mirror: TrackMirror | None = None, signed: bool = False,
        fov_deg: tuple[float, float] = (enc.NAN, enc.NAN), clock: Callable[[], float] = time.monotonic,
        tick_hz: float = 20.0,
    ) -> None:
        if settings.reserved_bytes_s >= settings.bandwidth_bytes_s:
            raise ValueError(f"reserved_bytes_s {settings.reserved_bytes_s:g} must be below bandwidth_bytes_s "
                             f"{settings.bandwidth_bytes_s:g}")
        self.settings = settings
        self._link = link
        self._d = dialect
        self._store = store
        self.mirror = mirror
        self._signed = signed
        self._fov_deg = fov_deg
        self._clock = clock
        self._tick_s = 1.0 / tick_hz
        self.bucket = TokenBucket(settings.bandwidth_bytes_s - settings.reserved_bytes_s, settings.burst_bytes,
                                  clock=clock)
        self.scheduler = TrackScheduler(settings.report_rate_hz, settings.max_coast_h_acc_m,
                                        settings.coast_report_rate_hz, settings.coast_in_view)
        self._primary = PrimaryTrackSelector()
        self._primary_stream = _Periodic(settings.primary_track_rate_hz)
        self._fov_stream = _Periodic(settings.fov_status_rate_hz)
        self._tracks: list[Track] = []
        self._last_frame_set: FrameSet | None = None
        self._image_centre: enc.GroundPoint | None = None
        self._captured: deque[Any] = deque(maxlen=256)
        self._t_unix_s: float | None = None
        self.images_captured = 0
        self.sent: dict[str, int] = {}
        self.sent_bytes = 0
        self._task: asyncio.Task[None] | None = None

    # ---- inputs -----------------------------------------------------------------------------
    def on_tracks(self, tracks: Sequence[Track], *, t_unix_s: float | None = None) -> None:
        """The tracker's full output for one frame (any states); sends what the budget allows now."""
        now = self._clock()
        self.scheduler.update(tracks, now)
        self._tracks = self.scheduler.reportable(tracks)  # primary, mirror, image picks: no stale coasting
        self._t_unix_s = t_unix_s
        if self.mirror is not None and self.mirror.enabled:
            try:
                self.mirror.publish([t for t in self._tracks if t.state in ("confirmed", "coasting")])
            except Exception:
                log.exception("track mirror failed")
        self.pump()

    def on_frame_set(
        self, frame_set: FrameSet, *, file_url: str = "", image_centre: enc.GroundPoint | None = None
    ) -> int:
        """Queue CAMERA_IMAGE_CAPTURED for a captured frame set; returns its image index.

        ``image_centre``: where the optical axis meets the ground (from geolocation), for
        CAMERA_FOV_STATUS.
        """
        index = self.images_captured
        self.images_captured += 1
        self._last_frame_set = frame_set
        self._image_centre = image_centre
        try:
            self._captured.append(enc.camera_image_captured(self._d, frame_set, image_index=index, file_url=file_url))
        except ValueError as exc:
            log.warning("frame set %d: no CAMERA_IMAGE_CAPTURED (%s)", frame_set.seq, exc)
        return index

    # ---- rates ------------------------------------------------------------------------------
    def set_message_interval(self, message_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL for our streams (-1 stop, 0 default, > 0 period us); False: not ours."""
        if message_id in (MSG_CAMERA_TRACKING_GEO_STATUS, MSG_CAMERA_TRACKING_IMAGE_STATUS):
            self._primary_stream.set_interval_us(interval_us)
        elif message_id == MSG_CAMERA_FOV_STATUS:
            self._fov_stream.set_interval_us(interval_us)
        elif message_id == getattr(self._d, "MAVLINK_MSG_ID_PAYLOAD_TRACK_REPORT", -1):
            rate = self.settings.report_rate_hz if interval_us <= 0 else 1e6 / interval_us
            self.scheduler.set_rate_hz(rate)
        else:
            return False
        return True

    # ---- operator's choice of the primary track (camera tracking commands) --------------------
    def track_point(self, x: float, y: float, radius: float) -> bool:
        """Pin the track nearest to image point ``(x, y)`` (0..1) within ``radius``; False: none there."""
        track = track_at(self._tracks, x, y, radius)
        if track is None:
            return False
        self._primary.pin(track.track_id)
        self._primary_stream.last_s = None  # report the new primary at once
        return True

    def track_rectangle(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        """Pin the track nearest to the centre of the rectangle (0..1) whose box it touches."""
        half_diag = 0.5 * ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5
        return self.track_point((x0 + x1) / 2, (y0 + y1) / 2, half_diag)

    def stop_tracking(self) -> None:
        """Release the pinned track (the best confirmed track becomes primary again)."""
        self._primary.release()

    def bind_parameters(self, params: Any) -> Callable[[], None]:
        """Follow ``RPT_RATE_HZ`` and ``ADSB_MIRROR`` of a :class:`~payload_app.control.parameters.ParameterTable`."""

        def apply(name: str, value: float) -> None:
            if name == "RPT_RATE_HZ":
                self.scheduler.set_rate_hz(value)
            elif name == "ADSB_MIRROR" and self.mirror is not None:
                self.mirror.enabled = bool(value)

        for name, value in params:
            apply(name, value)
        unsubscribe: Callable[[], None] = params.on_change(apply)
        return unsubscribe

    # ---- sending ----------------------------------------------------------------------------
    def _send(self, msg: Any, component_id: int, track_id: int | None = None) -> bool:
        n_bytes = enc.wire_bytes(msg, self._signed)
        if not self.bucket.try_consume(n_bytes):
            return False
        if not self._link.send(msg, component_id=component_id):
            return False
        name = msg.get_type()
        self.sent[name] = self.sent.get(name, 0) + 1
        self.sent_bytes += n_bytes
        if self._store is not None:
            with contextlib.suppress(RuntimeError):  # store already closed at shutdown
                self._store.record_report(name, msg.get_msgId(), n_bytes, track_id)
        return True

    def pump(self) -> None:
        """Send everything due that fits in the budget now (called on every input and tick)."""
        now = self._clock()
        cam = self.settings.camera_component_id
        while self._captured:
            if not self._send(self._captured[0], cam):
                return
            self._captured.popleft()
        if self._primary_stream.due(now):
            primary = self._primary.select(self._tracks)
            geo = enc.tracking_geo_status(self._d, primary)
            image = enc.tracking_image_status(self._d, primary)
            if not (self._send(geo, cam, None if primary is None else primary.track_id) and self._send(image, cam)):
                return
            self._primary_stream.last_s = now
        if self._fov_stream.due(now) and self._last_frame_set is not None:
            fov = enc.camera_fov_status(self._d, self._last_frame_set, hfov_deg=self._fov_deg[0],
                                        vfov_deg=self._fov_deg[1], image_centre=self._image_centre)
            if fov is not None and not self._send(fov, cam):
                return
            self._fov_stream.last_s = now
        sup = self._link.supervisor_component_id
        for track in self.scheduler.due(now):
            try:
                state = enc.track_report_state(track, self.scheduler.is_first_report(track.track_id))
                msg = enc.payload_track_report(self._d, track, state=state, t_unix_s=self._t_unix_s)
            except ValueError as exc:
                log.warning("track %d not reported: %s", track.track_id, exc)
                self.scheduler.mark_sent(track, now)
                continue
            if not self._send(msg, sup, track.track_id):
                return
            self.scheduler.mark_sent(track, now)

    # ---- lifecycle --------------------------------------------------------------------------
    async def __aenter__(self) -> ReportSink:
        self._task = asyncio.get_running_loop().create_task(self._tick_loop(), name="report-sink")
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await cancel_and_wait(self._task)
        self._task = None

    async def _tick_loop(self) -> None:
        while True:
            await asyncio.sleep(self._tick_s)
            try:
                self.pump()
            except Exception:
                log.exception("report sink tick failed")
