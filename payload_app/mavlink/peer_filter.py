"""Allow-list of peer networks for a listening (``udpin``) link.

An empty list allows every sender (signing, when on, still decides which packets count). A
non-empty list drops datagrams from any other address before they are parsed, so a stranger
outside those networks can neither feed the parser nor become the peer the link answers.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable
from typing import TypeAlias

Network: TypeAlias = "ipaddress.IPv4Network | ipaddress.IPv6Network"


def parse_network(text: str) -> Network:
    """One network in CIDR form (``"192.168.1.0/24"``, ``"10.0.0.7"`` = one host, IPv6 too);
    ``ValueError`` says what is allowed."""
    if not isinstance(text, str):
        raise ValueError(f"peer network must be a string in CIDR form like '127.0.0.0/8', got {text!r}")
    try:
        return ipaddress.ip_network(text.strip(), strict=True)
    except ValueError as exc:
        raise ValueError(
            f"{text!r} is not a network in CIDR form like '127.0.0.0/8' or '192.168.1.10' ({exc})"
        ) from None


class PeerFilter:
    """Decides whether a sender address may talk to the link."""

    def __init__(self, networks: Iterable[str | Network] = ()) -> None:
        self.networks: tuple[Network, ...] = tuple(
            n if isinstance(n, (ipaddress.IPv4Network, ipaddress.IPv6Network)) else parse_network(n)
            for n in networks
        )

    def __bool__(self) -> bool:
        return bool(self.networks)

    def allows(self, host: str) -> bool:
        """True when ``host`` (an IP address as the socket reports it) is in an allowed network,
        or when the list is empty. IPv4-mapped IPv6 addresses count as their IPv4 address."""
        if not self.networks:
            return True
        try:
            addr = ipaddress.ip_address(host.split("%", 1)[0])
        except ValueError:
            return False
        if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
            addr = addr.ipv4_mapped
        return any(addr in net for net in self.networks)
