"""ADS-B mirror: opt-in, never on the autopilot link, SIMULATED, private ICAO range, 1 Hz per track."""

from __future__ import annotations

import asyncio

import pytest

from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.report.adsb_mirror import AdsbMirror, check_mirror_endpoint
from payload_app.report.settings import ReportSettings
from tests.ports import free_udp_port
from tests.report.factories import make_track
from tests.report.rig import D

AUTOPILOT_URL = "udpout:127.0.0.1:14550"


@pytest.mark.parametrize(
    ("mirror_url", "message"),
    [
        (None, "needs report.adsb_mirror_url"),
        ("udpout:127.0.0.1:14550", "is the autopilot link"),
        ("udpout:localhost:14550", "is the autopilot link"),
        ("/dev/ttyTHS1", "serial port may lead to the autopilot"),
    ],
)
def test_mirror_refuses_the_autopilot_path(mirror_url: str | None, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        check_mirror_endpoint(mirror_url, AUTOPILOT_URL)


def test_settings_refuse_bad_mirror_url_and_icao_range() -> None:
    with pytest.raises(ValueError, match="allowed forms"):
        ReportSettings(adsb_mirror_url="http://qgc")
    with pytest.raises(ValueError):
        ReportSettings(adsb_icao_base=0x400000)  # a real (allocated) ICAO block


def test_mirror_sends_simulated_private_addresses_at_most_1_hz_per_track() -> None:
    port = free_udp_port()
    settings = ReportSettings(adsb_mirror_enabled=True, adsb_mirror_url=f"udpout:127.0.0.1:{port}")

    async def scenario() -> None:
        link = MavlinkLink(LinkSettings(url=f"udpout:127.0.0.1:{port}", message_rates_hz={}), dialect=D)
        with pytest.raises(ValueError, match="autopilot link object"):
            AdsbMirror(settings, link, D, autopilot_url=AUTOPILOT_URL, autopilot_link=link)
        mirror = AdsbMirror(settings, link, D, autopilot_url=AUTOPILOT_URL)
        assert mirror.icao_address(4097) == 0xF00001
        async with link:
            for _ in range(5):
                mirror.publish([make_track(1), make_track(2)])
            assert mirror.sent == 2
            mirror.enabled = False
            mirror.publish([make_track(3)])
            assert mirror.sent == 2
        assert mirror.message(make_track(1)).flags & D.ADSB_FLAGS_SIMULATED
        assert not ReportSettings().adsb_mirror_enabled  # off by default

    asyncio.run(scenario())
