"""Connection URLs of the MAVLink link.

Accepted forms (MAVProxy/mavutil style, also ``scheme://`` as MAVSDK writes them):

* ``udpin:HOST:PORT``  - listen on HOST:PORT, reply to whoever sent the latest datagram
* ``udpout:HOST:PORT`` - send to HOST:PORT (a router or hub) from an ephemeral port
* ``tcp:HOST:PORT``    - connect to a TCP server
* ``/dev/ttyX`` or ``serial:/dev/ttyX[:BAUD]`` - serial device (BAUD from settings otherwise)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

UrlKind = Literal["udpin", "udpout", "tcp", "serial"]

ALLOWED_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyX, serial:/dev/ttyX[:BAUD]"

_NET_RE = re.compile(r"^(udpin|udpout|tcp)(?::|://)(?P<host>[^:/\s]*):(?P<port>\d+)$")
_SERIAL_RE = re.compile(r"^(?:serial(?::|://))?(?P<device>/[^:\s]+)(?::(?P<baud>\d+))?$")


@dataclass(frozen=True)
class LinkUrl:
    """A parsed connection URL; ``host``/``port`` for network kinds, ``device``/``baud`` for serial."""

    kind: UrlKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_url(url: str, *, default_baud: int = 921600) -> LinkUrl:
    """Parse ``url``; raise ``ValueError`` naming the URL and the allowed forms when it is bad."""
    text = url.strip() if isinstance(url, str) else ""
    net = _NET_RE.match(text)
    if net:
        kind: UrlKind = net.group(1)  # type: ignore[assignment]
        host = net.group("host") or ("0.0.0.0" if kind == "udpin" else "")
        port = int(net.group("port"))
        if not host:
            raise ValueError(f"bad MAVLink URL {url!r}: missing host; allowed: {ALLOWED_FORMS}")
        if not 1 <= port <= 65535:
            raise ValueError(f"bad MAVLink URL {url!r}: port {port} not in 1..65535; allowed: {ALLOWED_FORMS}")
        return LinkUrl(kind=kind, host=host, port=port)
    serial = _SERIAL_RE.match(text)
    if serial:
        baud = int(serial.group("baud")) if serial.group("baud") else default_baud
        if baud <= 0:
            raise ValueError(f"bad MAVLink URL {url!r}: baud must be > 0; allowed: {ALLOWED_FORMS}")
        return LinkUrl(kind="serial", device=serial.group("device"), baud=baud)
    raise ValueError(f"bad MAVLink URL {url!r}; allowed: {ALLOWED_FORMS}")
