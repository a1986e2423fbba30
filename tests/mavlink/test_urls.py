"""Connection URL parsing."""

from __future__ import annotations

import pytest

from payload_app.mavlink.urls import LinkUrl, parse_url


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:127.0.0.1:14550", LinkUrl("udpin", host="127.0.0.1", port=14550)),
        ("udpin::14550", LinkUrl("udpin", host="0.0.0.0", port=14550)),
        ("udpout:127.0.0.1:14555", LinkUrl("udpout", host="127.0.0.1", port=14555)),
        ("udpout://127.0.0.1:14555", LinkUrl("udpout", host="127.0.0.1", port=14555)),
        ("tcp:localhost:5760", LinkUrl("tcp", host="localhost", port=5760)),
        ("/dev/ttyTHS1", LinkUrl("serial", device="/dev/ttyTHS1", baud=921600)),
        ("serial:/dev/ttyUSB0:57600", LinkUrl("serial", device="/dev/ttyUSB0", baud=57600)),
        ("serial:/dev/serial/by-id/usb-Cube", LinkUrl("serial", device="/dev/serial/by-id/usb-Cube", baud=921600)),
    ],
)
def test_good_urls(url: str, expected: LinkUrl) -> None:
    assert parse_url(url) == expected


@pytest.mark.parametrize(
    "url", ["", "udp:1.2.3.4:1", "udpin:127.0.0.1", "tcp::5760", "udpout:127.0.0.1:70000", "ttyUSB0", "serial:"]
)
def test_bad_urls_name_the_url_and_the_allowed_forms(url: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_url(url)
    assert repr(url) in str(info.value) and "udpout:HOST:PORT" in str(info.value)


def test_default_baud_from_settings() -> None:
    assert parse_url("/dev/ttyACM0", default_baud=115200).baud == 115200
