"""UdpHub: real UDP sockets on 127.0.0.1."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from sitl.hub import UdpHub


def _client() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    return s


def _drain(s: socket.socket, wait_s: float = 0.3) -> list[bytes]:
    out: list[bytes] = []
    s.settimeout(wait_s)
    try:
        while True:
            out.append(s.recv(65535))
    except TimeoutError:
        return out


@pytest.fixture
def hub(free_udp_port: Callable[[], int]) -> Iterator[UdpHub]:
    with UdpHub("127.0.0.1", free_udp_port(), peer_timeout_s=5.0) as h:
        yield h


@pytest.fixture
def short_memory_hub(free_udp_port: Callable[[], int]) -> Iterator[UdpHub]:
    with UdpHub("127.0.0.1", free_udp_port(), peer_timeout_s=0.5) as h:
        yield h


def test_every_datagram_reaches_every_other_peer(hub: UdpHub) -> None:
    peers = [_client() for _ in range(3)]
    dest = ("127.0.0.1", hub.port)
    for i, s in enumerate(peers):  # register all three
        s.sendto(f"hello {i}".encode(), dest)
    time.sleep(0.1)
    for s in peers:
        _drain(s, 0.1)
    for i, s in enumerate(peers):
        s.sendto(f"msg {i}".encode(), dest)
    received = [sorted(_drain(s)) for s in peers]
    for i, got in enumerate(received):
        expected = sorted(f"msg {j}".encode() for j in range(3) if j != i)
        assert got == expected, f"peer {i} got {got}"
    counters = hub.peers()
    assert len(counters) == 3
    for s in peers:
        c = counters[s.getsockname()]
        assert c.rx_datagrams == 2
        assert c.tx_datagrams >= 2
        s.close()


def test_silent_peers_are_forgotten(short_memory_hub: UdpHub) -> None:
    hub = short_memory_hub
    a, b = _client(), _client()
    dest = ("127.0.0.1", hub.port)
    b.sendto(b"b joins", dest)
    time.sleep(0.7)  # longer than peer_timeout_s
    a.sendto(b"a talks", dest)
    assert _drain(b, 0.2) == []
    assert set(hub.peers()) == {a.getsockname()}
    a.close()
    b.close()


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="port=70000"):
        UdpHub(port=70000)
    with pytest.raises(ValueError, match="peer_timeout_s=0"):
        UdpHub(port=0, peer_timeout_s=0)


def test_port_in_use_raises(hub: UdpHub) -> None:
    with pytest.raises(OSError):
        UdpHub("127.0.0.1", hub.port).start()


def test_asyncio_use_and_port_zero() -> None:
    async def main() -> list[bytes]:
        async with UdpHub("127.0.0.1", 0) as h:
            assert h.port != 0
            a, b = _client(), _client()
            a.setblocking(False)
            b.sendto(b"join", ("127.0.0.1", h.port))
            await asyncio.sleep(0.05)
            a.sendto(b"x", ("127.0.0.1", h.port))
            await asyncio.sleep(0.05)
            got = _drain(b, 0.1)
            a.close()
            b.close()
            return got

    assert asyncio.run(main()) == [b"x"]


def test_peer_list_expires_without_traffic(short_memory_hub: UdpHub) -> None:
    hub = short_memory_hub
    a = _client()
    a.sendto(b"hi", ("127.0.0.1", hub.port))
    time.sleep(0.1)
    assert set(hub.peers()) == {a.getsockname()}
    time.sleep(0.6)
    assert hub.peers() == {}
    a.close()


@pytest.mark.skipif(not Path("/proc/net/udp").is_file(),
                    reason="the kernel's per-socket drop count is Linux's /proc/net/udp; elsewhere it reads 0")
@pytest.mark.parametrize("rx_buffer_bytes", [64 * 1024, 4 * 1024 * 1024])
def test_the_hub_counts_what_the_kernel_drops_on_its_full_buffer(free_udp_port: Callable[[], int],
                                                                  rx_buffer_bytes: int) -> None:
    """3,000 datagrams sent while the hub's loop is blocked: every one is either read or counted
    dropped; a 64 KiB buffer drops some, the default 4 MiB none where the kernel grants it
    (net.core.rmem_max >= 2 MiB; a capped kernel grants about 416 KiB, which drops some)."""
    holds_all = rx_buffer_bytes > 1024 * 1024 and int(Path("/proc/sys/net/core/rmem_max").read_text()) >= 2 << 20

    async def main() -> tuple[int, int]:
        async with UdpHub("127.0.0.1", free_udp_port(), rx_buffer_bytes=rx_buffer_bytes) as h:
            with _client() as c:
                for i in range(3000):  # the hub's loop reads none of them meanwhile
                    c.sendto(i.to_bytes(4, "little") * 8, ("127.0.0.1", h.port))
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                read = sum(p.rx_datagrams for p in h.peers().values())
                if read + h.kernel_drops >= 3000:
                    break
                await asyncio.sleep(0.05)
            return sum(p.rx_datagrams for p in h.peers().values()), h.kernel_drops

    read, drops = asyncio.run(main())
    assert read + drops == 3000
    assert (drops == 0) == holds_all, (read, drops)
