"""The UDP receive buffer: sized as asked, and the datagrams the kernel drops on a full one are
counted (``rx_overflows``), so a flood on a starved host loses nothing silently."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from tests.mavlink.peers import mavcommon, wait_for

pytestmark = pytest.mark.skipif(
    not Path("/proc/net/udp").is_file(),
    reason="the kernel's drop counts and SO_RCVBUF grant rules tested here are Linux's (/proc/net/udp); "
           "elsewhere rx_overflows is 0 by design")


def _bad_crc_datagram() -> bytes:
    packet = bytearray(mavcommon.MAVLink(None, 9, 9).statustext_encode(6, b"flood", 0, 0).pack(
        mavcommon.MAVLink(None, 9, 9)))
    packet[-1] ^= 0xFF
    return bytes(packet)


def _rmem_max() -> int:
    return int(Path("/proc/sys/net/core/rmem_max").read_text())


def _flood_while_blocked(port: int, rx_buffer_bytes: int, n: int) -> tuple[int, int, int]:
    """Send ``n`` bad-CRC datagrams to a ``udpin`` link while its event loop is blocked (nothing
    reads), then let it read what the kernel kept: (granted buffer, bad_crc, rx_overflows)."""

    async def main() -> tuple[int, int, int]:
        settings = LinkSettings(url=f"udpin:127.0.0.1:{port}", message_rates_hz={}, rx_buffer_bytes=rx_buffer_bytes)
        async with MavlinkLink(settings) as link:
            granted = link.transport.rx_buffer_bytes  # type: ignore[attr-defined]
            data = _bad_crc_datagram()
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                for _ in range(n):  # the loop runs none of the link's reads meanwhile
                    tx.sendto(data, ("127.0.0.1", port))
            time.sleep(0.2)  # loopback delivery is synchronous; this only makes it certain

            def settled() -> bool:
                h = link.health()
                return h.bad_crc + h.rx_overflows >= n

            await wait_for(settled, 10.0)
            h = link.health()
            return granted, h.bad_crc, h.rx_overflows

    return asyncio.run(main())


def test_a_small_buffer_overflows_and_every_dropped_datagram_is_counted(free_udp_port: Callable[[], int]) -> None:
    granted, bad_crc, overflows = _flood_while_blocked(free_udp_port(), 64 * 1024, 3000)
    assert granted >= 64 * 1024
    assert overflows > 0, "3,000 datagrams fitted in a 64 KiB buffer"
    assert bad_crc + overflows == 3000  # each one either parsed (and counted bad) or counted dropped


def test_the_default_buffer_holds_seconds_of_a_flood_or_says_why_not(
        free_udp_port: Callable[[], int], caplog: pytest.LogCaptureFixture) -> None:
    """Linux grants twice the bytes asked, capped at net.core.rmem_max: where that allows the
    default 4 MiB, 2,000 unread datagrams (two seconds of the fault test's flood) all arrive; where
    the kernel caps it, the link says so in a warning that names the fix."""
    default_bytes = LinkSettings(url="udpin:0.0.0.0:1").rx_buffer_bytes
    with caplog.at_level("WARNING", logger="payload_app.mavlink.udp_buffer"):
        granted, bad_crc, overflows = _flood_while_blocked(free_udp_port(), default_bytes, 2000)
    assert granted == 2 * min(default_bytes, _rmem_max())
    capped = [r.getMessage() for r in caplog.records if "net.core.rmem_max" in r.getMessage()]
    if _rmem_max() >= default_bytes:
        assert (bad_crc, overflows) == (2000, 0)
        assert not capped
    else:  # e.g. the 208 KiB most kernels default to
        assert bad_crc + overflows == 2000
        assert capped and "60-payload.conf" in capped[0], capped
