"""UDP endpoint of the autopilot stub, from a pymavlink-style URL.

``udpout:HOST:PORT`` sends to HOST:PORT (e.g. the hub) from an ephemeral local port and accepts
datagrams from anyone; ``udpin:HOST:PORT`` (or ``udp:``) binds HOST:PORT and answers the last
sender. ``//`` after the scheme is accepted (MAVSDK style). Only datagrams, no MAVLink parsing.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

MODES = ("udpout", "udpin", "udp")


@dataclass(frozen=True)
class UdpUrl:
    """A parsed connection URL: ``mode`` is ``udpout`` or ``udpin``."""

    mode: str
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> UdpUrl:
        scheme, sep, rest = url.partition(":")
        rest = rest.removeprefix("//")
        host, _, port_text = rest.rpartition(":")
        if not sep or scheme not in MODES or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
            raise ValueError(
                f"connection url {url!r}: allowed udpout:HOST:PORT, udpin:HOST:PORT or udp:HOST:PORT (PORT 1..65535)"
            )
        return cls("udpin" if scheme == "udp" else scheme, host, int(port_text))

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


class UdpEndpoint:
    """A non-blocking UDP socket following :class:`UdpUrl` semantics."""

    MAX_DATAGRAM = 65535

    def __init__(self, url: UdpUrl) -> None:
        self.url = url
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        if url.mode == "udpin":
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind((url.host, url.port))
            self._peer: tuple[str, int] | None = None
        else:
            self._sock.bind((url.host, 0))
            self._peer = (url.host, url.port)
        self.send_errors = 0

    def fileno(self) -> int:
        return self._sock.fileno()

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def send(self, data: bytes) -> bool:
        """Send one datagram; False (counted in ``send_errors``) when there is nobody to send to
        or the OS refused it."""
        if self._peer is None:
            return False
        try:
            self._sock.sendto(data, self._peer)
        except OSError:
            self.send_errors += 1
            return False
        return True

    def receive_all(self) -> list[bytes]:
        """Every datagram waiting now (never blocks)."""
        out: list[bytes] = []
        while True:
            try:
                data, addr = self._sock.recvfrom(self.MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # e.g. ICMP port unreachable reported on the socket
                continue
            if self.url.mode == "udpin":
                self._peer = (str(addr[0]), int(addr[1]))
            out.append(data)

    def close(self) -> None:
        self._sock.close()
