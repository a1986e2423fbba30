"""Optional ADSB_VEHICLE mirror of the tracks, so stock QGC and Mission Planner draw them on a map.

ADSB_VEHICLE that reaches an autopilot can trigger its ADS-B avoidance (ArduPilot, PX4), so the
mirror is off by default and only ever sends on its own GCS-only endpoint: it refuses to start
without one, or on an endpoint equal to the autopilot link's. Every message carries the
SIMULATED flag and an ICAO address from the private range
``adsb_icao_base + track_id % 4096``. Each track is mirrored at most once per second.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

from payload_app.mavlink.protocols import MessageLink
from payload_app.mavlink.urls import LinkUrl, parse_url
from payload_app.report.encoders import adsb_vehicle
from payload_app.report.settings import ReportSettings
from payload_app.types import Track

log = logging.getLogger(__name__)

ICAO_RANGE_SIZE = 4096
_LOCAL_NAMES = {"localhost": "127.0.0.1", "0.0.0.0": "127.0.0.1"}


def _endpoint(url: LinkUrl) -> tuple[str, str | int]:
    if url.kind == "serial":
        return ("serial", url.device)
    return (_LOCAL_NAMES.get(url.host, url.host), url.port)


def check_mirror_endpoint(mirror_url: str | None, autopilot_url: str) -> LinkUrl:
    """The parsed mirror URL; ``ValueError`` when it is missing, serial, or the autopilot's endpoint."""
    if not mirror_url:
        raise ValueError("ADS-B mirror needs report.adsb_mirror_url: a GCS-only endpoint (udpout:HOST:PORT), "
                         "never the autopilot link")
    mirror = parse_url(mirror_url)
    if mirror.kind == "serial":
        raise ValueError(f"ADS-B mirror URL {mirror_url!r}: a serial port may lead to the autopilot; "
                         "use a network endpoint of the ground station")
    if _endpoint(mirror) == _endpoint(parse_url(autopilot_url)):
        raise ValueError(f"ADS-B mirror URL {mirror_url!r} is the autopilot link ({autopilot_url!r}); "
                         "ADSB_VEHICLE there can trigger ADS-B avoidance. Use a GCS-only endpoint")
    return mirror


class AdsbMirror:
    """Sends ADSB_VEHICLE for each published track on ``link`` (the GCS-only link).

    ``autopilot_link`` is the main link: passing the same object is refused too. ``enabled``
    can be toggled at run time (parameter ``ADSB_MIRROR``).
    """

    def __init__(
        self, settings: ReportSettings, link: MessageLink, dialect: ModuleType, *, autopilot_url: str,
        autopilot_link: MessageLink | None = None, clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.url = check_mirror_endpoint(settings.adsb_mirror_url, autopilot_url)
        if autopilot_link is not None and autopilot_link is link:
            raise ValueError("ADS-B mirror must not send on the autopilot link object")
        self.enabled = settings.adsb_mirror_enabled
        self._settings = settings
        self._link = link
        self._d = dialect
        self._clock = clock
        self._last_sent_s: dict[int, float] = {}
        self.sent = 0

    def icao_address(self, track_id: int) -> int:
        return self._settings.adsb_icao_base + track_id % ICAO_RANGE_SIZE

    def message(self, track: Track) -> Any:
        return adsb_vehicle(self._d, track, icao_address=self.icao_address(track.track_id))

    def publish(self, tracks: Sequence[Track]) -> None:
        if not self.enabled:
            return
        now = self._clock()
        for track in tracks:
            last = self._last_sent_s.get(track.track_id)
            if last is not None and now - last < 1.0:
                continue
            try:
                msg = self.message(track)
            except ValueError as exc:
                log.warning("track %d not mirrored: %s", track.track_id, exc)
                continue
            if self._link.send(msg, component_id=self._link.supervisor_component_id):
                self._last_sent_s[track.track_id] = now
                self.sent += 1
        live = {t.track_id for t in tracks}
        for track_id in [t for t in self._last_sent_s if t not in live]:
            del self._last_sent_s[track_id]
