"""A UDP hub on 127.0.0.1: every datagram from one peer is copied to every other peer.

It behaves like a MAVLink router's UDP server endpoint: any program that sends the hub a
datagram becomes a peer (keyed by its source address) and from then on receives every datagram
any other peer sends (never its own back). Peers silent for ``peer_timeout_s`` are forgotten.
The autopilot stub, the payload and ground tools (MAVProxy, MAVSDK, QGC, ``payload-app gcs``)
all connect with ``udpout:127.0.0.1:<port>``. The hub does not parse MAVLink, except in
``routing="targeted"`` mode, where it delivers like mavlink-router (:mod:`sitl.routing`):
targeted messages only to the peer that has shown the target, broadcasts to all.

Use it from asyncio (``await hub.start_async()`` ... ``hub.close()``, or ``async with``) or from
a thread (``hub.start()`` ... ``hub.stop()``, or ``with``).
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from payload_app.mavlink.udp_buffer import grow_receive_buffer, socket_inode, udp_kernel_drops

log = logging.getLogger(__name__)

Address = tuple[str, int]


@dataclass(frozen=True)
class PeerCounters:
    """Traffic of one peer as seen by the hub. ``rx`` is what the peer sent to the hub, ``tx``
    what the hub forwarded to it; ``last_seen_mono_ns`` is ``time.monotonic_ns()`` of its last
    datagram."""

    address: Address
    rx_datagrams: int
    rx_bytes: int
    tx_datagrams: int
    tx_bytes: int
    tx_errors: int
    last_seen_mono_ns: int


class _Peer:
    __slots__ = ("last_seen_mono_ns", "rx_bytes", "rx_datagrams", "tx_bytes", "tx_datagrams", "tx_errors")

    def __init__(self, now_ns: int) -> None:
        self.rx_datagrams = self.rx_bytes = self.tx_datagrams = self.tx_bytes = self.tx_errors = 0
        self.last_seen_mono_ns = now_ns


class _HubProtocol(asyncio.DatagramProtocol):
    def __init__(self, hub: UdpHub) -> None:
        self._hub = hub

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self._hub._forward(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        log.debug("hub: socket error %s", exc)


class UdpHub:
    """UDP datagram hub bound to ``host:port`` (``port=0`` picks a free port; see :attr:`port`).

    ``peer_timeout_s``: peers silent this long are dropped (a restarted program comes back as a
    new peer as soon as it sends again). ``rx_buffer_bytes``: the receive buffer asked of the
    kernel, as a router sized for bursts would (datagrams it still drops: :attr:`kernel_drops`).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 14550, *, peer_timeout_s: float = 10.0,
                 routing: str = "copy", rx_buffer_bytes: int = 4 * 1024 * 1024) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port={port}: allowed 0..65535")
        if peer_timeout_s <= 0:
            raise ValueError(f"peer_timeout_s={peer_timeout_s}: must be > 0")
        if routing not in ("copy", "targeted"):
            raise ValueError(f"routing={routing!r}: allowed copy, targeted")
        self.host = host
        self.port = port
        self.peer_timeout_s = peer_timeout_s
        self.rx_buffer_bytes = rx_buffer_bytes
        self._inode: int | None = None
        self._routing: Any = None
        if routing == "targeted":
            from sitl.routing import TargetedRouting

            self._routing = TargetedRouting()
        self._peers: dict[Address, _Peer] = {}
        self._lock = threading.Lock()
        self._transport: asyncio.DatagramTransport | None = None
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopped: asyncio.Event | None = None

    # -- forwarding ------------------------------------------------------------------------
    def _forward(self, data: bytes, source: Address) -> None:
        now = time.monotonic_ns()
        with self._lock:
            self._expire(now)
            peer = self._peers.get(source)
            if peer is None:
                log.info("hub: new peer %s:%d", *source)
                peer = self._peers[source] = _Peer(now)
            peer.rx_datagrams += 1
            peer.rx_bytes += len(data)
            peer.last_seen_mono_ns = now
            if self._routing is None:
                targets = [(a, p) for a, p in self._peers.items() if a != source]
            else:
                chosen = set(self._routing.destinations(source, data, list(self._peers)))
                targets = [(a, p) for a, p in self._peers.items() if a in chosen]
        assert self._transport is not None
        for addr, other in targets:
            try:
                self._transport.sendto(data, addr)
            except OSError:
                other.tx_errors += 1
                continue
            other.tx_datagrams += 1
            other.tx_bytes += len(data)

    def _expire(self, now_ns: int) -> None:
        """Forget peers silent for ``peer_timeout_s`` (caller holds the lock)."""
        expiry = now_ns - int(self.peer_timeout_s * 1e9)
        for addr in [a for a, p in self._peers.items() if p.last_seen_mono_ns < expiry]:
            log.info("hub: forgetting silent peer %s:%d", *addr)
            del self._peers[addr]
            if self._routing is not None:
                self._routing.forget(addr)

    def peers(self) -> dict[Address, PeerCounters]:
        """A snapshot of the peers heard from within ``peer_timeout_s`` and their counters."""
        with self._lock:
            self._expire(time.monotonic_ns())
            return {
                a: PeerCounters(
                    a, p.rx_datagrams, p.rx_bytes, p.tx_datagrams, p.tx_bytes, p.tx_errors, p.last_seen_mono_ns
                )
                for a, p in self._peers.items()
            }

    @property
    def kernel_drops(self) -> int:
        """Datagrams the kernel dropped at the hub's socket (its receive buffer full) since it
        was bound; 0 before, or where ``/proc/net/udp`` is not readable."""
        return (udp_kernel_drops(self._inode) or 0) if self._inode is not None else 0

    # -- asyncio lifecycle ------------------------------------------------------------------
    async def start_async(self) -> UdpHub:
        """Bind the socket on the running loop; afterwards :attr:`port` is the bound port."""
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _HubProtocol(self), local_addr=(self.host, self.port)
        )
        self._transport = transport
        self.port = int(transport.get_extra_info("sockname")[1])
        sock = transport.get_extra_info("socket")
        if sock is not None:
            grow_receive_buffer(sock, self.rx_buffer_bytes, f"hub {self.host}:{self.port}")
            self._inode = socket_inode(sock)
        log.info("hub: listening on udp %s:%d", self.host, self.port)
        return self

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    async def __aenter__(self) -> UdpHub:
        return await self.start_async()

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    async def serve_forever(self) -> None:
        """Start (if needed) and serve until cancelled."""
        if self._transport is None:
            await self.start_async()
        try:
            await asyncio.Event().wait()
        finally:
            self.close()

    # -- thread lifecycle -------------------------------------------------------------------
    def start(self) -> UdpHub:
        """Serve from a daemon thread; returns once the socket is bound (raises its OSError)."""
        if self._thread is not None:
            raise RuntimeError("hub already started")
        ready = threading.Event()
        failure: list[BaseException] = []

        async def main() -> None:
            self._stopped = asyncio.Event()
            try:
                await self.start_async()
            except OSError as exc:
                failure.append(exc)
                ready.set()
                return
            ready.set()
            await self._stopped.wait()
            self.close()

        def run() -> None:
            self._loop = asyncio.new_event_loop()
            try:
                self._loop.run_until_complete(main())
            finally:
                self._loop.close()

        self._thread = threading.Thread(target=run, name=f"udp-hub-{self.port}", daemon=True)
        self._thread.start()
        ready.wait(5.0)
        if failure:
            self._thread.join()
            self._thread = None
            raise failure[0]
        return self

    def stop(self) -> None:
        """Stop the thread started by :meth:`start` and close the socket."""
        if self._thread is None:
            return
        if self._loop is not None and self._stopped is not None:
            self._loop.call_soon_threadsafe(self._stopped.set)
        self._thread.join(5.0)
        self._thread = None

    def __enter__(self) -> UdpHub:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
