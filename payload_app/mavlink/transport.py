"""Byte transports under the MAVLink link: UDP (in/out), TCP client and serial.

Every transport delivers received bytes to ``on_bytes(data, is_datagram) -> accepted`` on the
event loop thread (``is_datagram`` tells the parser a packet cannot continue past ``data``;
``accepted`` is True when the bytes held at least one packet that parsed and, with signing
on, verified) and offers a non-blocking ``write(data) -> bool`` that returns False when the
bytes could not be handed to the OS (no peer yet, disconnected, device error) or were dropped
because the OS-side send buffer (serial: the writer thread's queue) already holds
``tx_buffer_max_bytes`` (counted in ``tx_dropped``). None of them raises on network trouble:
they log, count and retry.

A UDP socket asks the kernel for a ``rx_buffer_bytes`` receive buffer (4 MiB: about four
thousand small datagrams, seconds of a flood queued while a busy host does not read), and counts
the datagrams the kernel still dropped on a full buffer (``rx_overflows``, from
``/proc/net/udp``; 0 where that is not readable).

``udpin`` answers the latest sender whose datagram was *accepted*: a datagram that does not
parse (or, with signing on, does not verify) never moves the reply address, and with an
allow-list (:mod:`.peer_filter`) senders outside it are dropped before parsing
(``rx_rejected``).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import fcntl
import ipaddress
import logging
import socket
import sys
import termios
import threading
from collections.abc import Callable
from typing import Any, Protocol

from payload_app.aio import cancel_and_wait
from payload_app.mavlink.peer_filter import PeerFilter
from payload_app.mavlink.udp_buffer import grow_receive_buffer, socket_inode, udp_kernel_drops
from payload_app.mavlink.urls import LinkUrl

_log = logging.getLogger(__name__)

OnBytes = Callable[[bytes, bool], "bool | None"]
"""``on_bytes(data, is_datagram) -> accepted`` (see the module docstring). The link always says
True or False; None (a tool that authenticates nothing, such as the ground tool) accepts."""

RECONNECT_DELAY_S = 1.0
DEFAULT_TX_BUFFER_MAX_BYTES = 256 * 1024
DEFAULT_RX_BUFFER_BYTES = 4 * 1024 * 1024


class Transport(Protocol):
    """What :class:`~payload_app.mavlink.link.MavlinkLink` needs from a byte transport."""

    write_errors: int
    tx_dropped: int
    """Packets dropped because the OS-side send buffer was full."""
    rx_rejected: int
    """Datagrams dropped unparsed because their sender is not allowed."""

    @property
    def rx_overflows(self) -> int:
        """Datagrams the OS dropped before we read them (a full receive buffer); 0 for streams."""
        ...

    @property
    def rx_backlog(self) -> bool:
        """Whether received datagrams wait unread in the OS (the event loop reads one a turn, so a
        heartbeat may sit behind a flood); False for streams."""
        ...

    async def open(self, on_bytes: OnBytes) -> None: ...

    def write(self, data: bytes) -> bool: ...

    async def close(self) -> None: ...


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self._owner._received(data, addr)

    def error_received(self, exc: Exception) -> None:
        self._owner.write_errors += 1
        _log.debug("UDP error on %s: %s", self._owner.url, exc)


class UdpTransport:
    """``udpin``: bind HOST:PORT and answer the latest sender of an accepted datagram, optionally
    only senders in ``allowed_peers``. ``udpout``: send to HOST:PORT (resolved once at open) from
    an ephemeral port (a hub or router learns us from the first datagram we send) and listen
    only to that address."""

    def __init__(
        self,
        url: LinkUrl,
        *,
        allowed_peers: PeerFilter | None = None,
        tx_buffer_max_bytes: int = DEFAULT_TX_BUFFER_MAX_BYTES,
        rx_buffer_bytes: int = DEFAULT_RX_BUFFER_BYTES,
    ) -> None:
        if url.kind not in ("udpin", "udpout"):
            raise ValueError(f"UdpTransport cannot serve {url}")
        self.url = url
        self.peer: tuple[str, int] | None = None
        self.allowed_peers = allowed_peers if allowed_peers is not None else PeerFilter()
        self.tx_buffer_max_bytes = tx_buffer_max_bytes
        self.write_errors = 0
        self.tx_dropped = 0
        self.rx_rejected = 0
        self.rx_buffer_bytes_asked = rx_buffer_bytes
        self.rx_buffer_bytes: int | None = None
        """The receive buffer the kernel granted (Linux reports twice the bytes asked, capped by
        ``net.core.rmem_max``); None until open."""
        self._transport: asyncio.DatagramTransport | None = None
        self._on_bytes: OnBytes | None = None
        self._inode: int | None = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._transport is None:
            return None
        host, port = self._transport.get_extra_info("sockname")[:2]
        return str(host), int(port)

    async def _resolve_remote(self) -> tuple[int, tuple[str, int]]:
        """(address family, (ip, port)) of the udpout remote; ``OSError`` names the URL."""
        loop = asyncio.get_running_loop()
        try:
            infos = await loop.getaddrinfo(self.url.host, self.url.port, type=socket.SOCK_DGRAM)
        except OSError as exc:
            raise OSError(f"MAVLink {self.url}: cannot resolve {self.url.host!r}: {exc}") from None
        if not infos:
            raise OSError(f"MAVLink {self.url}: {self.url.host!r} resolves to no address")
        infos.sort(key=lambda info: info[0] != socket.AF_INET)  # IPv4 first, as "localhost" users mean
        family, _, _, _, sockaddr = infos[0]
        return family, (str(sockaddr[0]), int(sockaddr[1]))

    async def open(self, on_bytes: OnBytes) -> None:
        self._on_bytes = on_bytes
        loop = asyncio.get_running_loop()
        if self.url.kind == "udpin":
            local: tuple[str, int] = (self.url.host, self.url.port)
        else:
            family, self.peer = await self._resolve_remote()
            loopback = ipaddress.ip_address(self.peer[0]).is_loopback
            if family == socket.AF_INET6:
                local = ("::1" if loopback else "::", 0)
            else:
                local = ("127.0.0.1" if loopback else "0.0.0.0", 0)
        transport, _ = await loop.create_datagram_endpoint(lambda: _DatagramProtocol(self), local_addr=local)
        self._transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            self.rx_buffer_bytes = grow_receive_buffer(sock, self.rx_buffer_bytes_asked, f"MAVLink {self.url}")
            self._inode = socket_inode(sock)


    @property
    def rx_overflows(self) -> int:
        """Datagrams the kernel dropped on this socket (its receive buffer full), from
        ``/proc/net/udp`` and ``udp6``; 0 when closed or where those are not readable."""
        if self._inode is None or self._transport is None:
            return 0
        return udp_kernel_drops(self._inode) or 0

    @property
    def rx_backlog(self) -> bool:
        """A datagram waits unread in the socket (``FIONREAD``: the size of the next one; an empty
        datagram reads 0 and is missed, which costs nothing here); False when closed."""
        sock = None if self._transport is None else self._transport.get_extra_info("socket")
        if sock is None:
            return False
        try:
            pending = fcntl.ioctl(sock.fileno(), termios.FIONREAD, b"\0\0\0\0")
        except OSError:
            return False
        return bool(int.from_bytes(pending, sys.byteorder))

    def _received(self, data: bytes, addr: tuple[Any, int]) -> None:
        sender = (str(addr[0]), int(addr[1]))
        if self.url.kind == "udpout":
            if sender != self.peer:
                self.rx_rejected += 1
                return  # udpout: only the configured remote talks to us
            if self._on_bytes is not None:
                self._on_bytes(data, True)
            return
        if not self.allowed_peers.allows(sender[0]):
            self.rx_rejected += 1
            return
        if self._on_bytes is not None and self._on_bytes(data, True) is not False and sender != self.peer:
            if self.peer is not None:
                _log.info("MAVLink %s: answering %s:%d (was %s:%d)", self.url, *sender, *self.peer)
            self.peer = sender

    def write(self, data: bytes) -> bool:
        if self._transport is None or self.peer is None or self._transport.is_closing():
            return False
        buffered = getattr(self._transport, "get_write_buffer_size", lambda: 0)()  # selector transports have it
        if buffered + len(data) > self.tx_buffer_max_bytes:
            self.tx_dropped += 1
            return False
        try:
            self._transport.sendto(data, self.peer)
        except OSError as exc:
            self.write_errors += 1
            _log.debug("UDP send to %s failed: %s", self.peer, exc)
            return False
        return True

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class TcpTransport:
    """TCP client to HOST:PORT that reconnects every second while the server is away. At most
    ``tx_buffer_max_bytes`` wait in the send buffer (a peer that stops reading): above it new
    packets are dropped and counted in ``tx_dropped``."""

    def __init__(self, url: LinkUrl, *, tx_buffer_max_bytes: int = DEFAULT_TX_BUFFER_MAX_BYTES) -> None:
        if url.kind != "tcp":
            raise ValueError(f"TcpTransport cannot serve {url}")
        self.url = url
        self.tx_buffer_max_bytes = tx_buffer_max_bytes
        self.write_errors = 0
        self.tx_dropped = 0
        self.rx_rejected = 0
        self.rx_overflows = 0  # a stream loses nothing before we read it
        self.rx_backlog = False  # read in chunks of up to 64 KiB a turn, not one datagram
        self.connects = 0
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None
        self._connected = asyncio.Event()

    async def open(self, on_bytes: OnBytes) -> None:
        self._task = asyncio.create_task(self._run(on_bytes), name=f"mavlink-tcp-{self.url.port}")

    async def wait_connected(self, timeout_s: float) -> bool:
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(self._connected.wait(), timeout_s)
        return self._connected.is_set()

    async def _run(self, on_bytes: OnBytes) -> None:
        while True:
            try:
                reader, writer = await asyncio.open_connection(self.url.host, self.url.port)
            except OSError as exc:
                _log.debug("TCP connect to %s failed: %s", self.url, exc)
                await asyncio.sleep(RECONNECT_DELAY_S)
                continue
            self._writer = writer
            self.connects += 1
            self._connected.set()
            _log.info("MAVLink TCP connected to %s:%d", self.url.host, self.url.port)
            try:
                while data := await reader.read(65536):
                    on_bytes(data, False)
            except OSError as exc:
                _log.warning("MAVLink TCP %s: %s", self.url, exc)
            finally:
                self._connected.clear()
                self._writer = None
                writer.close()
            _log.warning("MAVLink TCP %s closed; reconnecting", self.url)
            await asyncio.sleep(RECONNECT_DELAY_S)

    def write(self, data: bytes) -> bool:
        if self._writer is None or self._writer.is_closing():
            return False
        if self._writer.transport.get_write_buffer_size() + len(data) > self.tx_buffer_max_bytes:
            self.tx_dropped += 1
            return False
        self._writer.write(data)
        return True

    async def close(self) -> None:
        await cancel_and_wait(self._task)
        self._task = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None


class SerialTransport:
    """Serial device (pyserial): a daemon thread reads and hands bytes to the event loop, another
    writes, so the loop never waits on the device; reopens the device every second after a read
    error (e.g. a USB adapter unplugged).

    :meth:`write` only queues: at most ``tx_buffer_max_bytes`` wait for the writer thread (a
    device that stalls, flow control, a slow baud rate); above it new packets are dropped whole
    and counted in ``tx_dropped``, as the UDP and TCP transports do. The queue holds at most one
    second of line time (``baud / 10`` bytes), so what waits is never older than that. A write the
    device does not take within ``WRITE_STALL_S`` (or that fails) is counted in ``write_errors``.
    """

    WRITE_STALL_S = 2.0
    """The writer thread's pyserial write timeout: a device stalled this long is an error."""
    WRITE_CHUNK_BYTES = 4096
    """Queued packets are joined into device writes of up to this many bytes."""

    def __init__(self, url: LinkUrl, *, tx_buffer_max_bytes: int = DEFAULT_TX_BUFFER_MAX_BYTES) -> None:
        if url.kind != "serial":
            raise ValueError(f"SerialTransport cannot serve {url}")
        self.url = url
        self.tx_buffer_max_bytes = min(tx_buffer_max_bytes, max(1024, url.baud // 10))
        self.write_errors = 0
        self.tx_dropped = 0
        self.rx_rejected = 0
        self.rx_overflows = 0  # UART overruns are the driver's; pyserial does not report them
        self.rx_backlog = False  # a reader thread drains the port
        self._port: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._tx: collections.deque[bytes] = collections.deque()
        self._tx_bytes = 0
        """Bytes queued or being written (guarded by ``_tx_ready``)."""
        self._tx_ready = threading.Condition()
        self._writer: threading.Thread | None = None

    @property
    def tx_buffered_bytes(self) -> int:
        """Bytes accepted by :meth:`write` that the device has not taken yet."""
        with self._tx_ready:
            return self._tx_bytes

    def _open_port(self) -> Any:
        import serial  # pyserial

        return serial.Serial(self.url.device, self.url.baud, timeout=0.1, write_timeout=self.WRITE_STALL_S)

    async def open(self, on_bytes: OnBytes) -> None:
        loop = asyncio.get_running_loop()
        try:
            port = self._open_port()
        except Exception as exc:  # device absent: keep trying in the thread
            _log.warning("serial %s: %s; retrying", self.url.device, exc)
            port = None
        with self._lock:
            self._port = port
        self._thread = threading.Thread(
            target=self._read_loop, args=(loop, on_bytes), name=f"mavlink-serial-{self.url.device}", daemon=True
        )
        self._thread.start()
        self._writer = threading.Thread(
            target=self._write_loop, name=f"mavlink-serial-tx-{self.url.device}", daemon=True
        )
        self._writer.start()

    def _read_loop(self, loop: asyncio.AbstractEventLoop, on_bytes: OnBytes) -> None:
        while not self._stop.is_set():
            with self._lock:
                port = self._port
            if port is None:
                try:
                    port = self._open_port()
                except Exception:
                    self._stop.wait(RECONNECT_DELAY_S)
                    continue
                with self._lock:
                    self._port = port
            try:
                data = port.read(max(1, port.in_waiting))
            except Exception as exc:
                _log.warning("serial %s read failed: %s; reopening", self.url.device, exc)
                with self._lock:
                    self._port = None
                with contextlib.suppress(Exception):
                    port.close()
                self._stop.wait(RECONNECT_DELAY_S)
                continue
            if data:
                with contextlib.suppress(RuntimeError):  # the loop closed under us: we are stopping
                    loop.call_soon_threadsafe(on_bytes, bytes(data), False)

    def write(self, data: bytes) -> bool:
        """Queue ``data`` for the writer thread (never blocks); False: no device, or the queue is full."""
        with self._lock:
            if self._port is None:
                return False
        with self._tx_ready:
            if self._tx_bytes + len(data) > self.tx_buffer_max_bytes:
                self.tx_dropped += 1
                return False
            self._tx.append(bytes(data))
            self._tx_bytes += len(data)
            self._tx_ready.notify()
        return True

    def _next_chunk(self) -> bytes | None:
        """Queued packets joined up to ``WRITE_CHUNK_BYTES`` (whole packets); None once stopped and drained."""
        with self._tx_ready:
            while not self._tx and not self._stop.is_set():
                self._tx_ready.wait()
            if not self._tx:
                return None
            parts = [self._tx.popleft()]
            size = len(parts[0])
            while self._tx and size + len(self._tx[0]) <= self.WRITE_CHUNK_BYTES:
                parts.append(self._tx.popleft())
                size += len(parts[-1])
            return b"".join(parts)

    def _write_loop(self) -> None:
        while (chunk := self._next_chunk()) is not None:
            with self._lock:
                port = self._port
            try:
                if port is None:
                    raise OSError("device not open")
                port.write(chunk)
            except Exception as exc:
                self.write_errors += 1
                _log.debug("serial %s write of %d bytes failed: %s", self.url.device, len(chunk), exc)
            finally:
                with self._tx_ready:
                    self._tx_bytes -= len(chunk)

    async def close(self) -> None:
        """Stop both threads (the writer first drains what is queued, for up to ``WRITE_STALL_S``)."""
        self._stop.set()
        with self._tx_ready:
            self._tx_ready.notify_all()
        if self._writer is not None:
            await asyncio.to_thread(self._writer.join, self.WRITE_STALL_S + 0.5)
            self._writer = None
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 1.0)
            self._thread = None
        with self._lock:
            port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()


def make_transport(
    url: LinkUrl,
    *,
    allowed_peers: PeerFilter | None = None,
    tx_buffer_max_bytes: int = DEFAULT_TX_BUFFER_MAX_BYTES,
    rx_buffer_bytes: int = DEFAULT_RX_BUFFER_BYTES,
) -> UdpTransport | TcpTransport | SerialTransport:
    """The transport for a parsed URL (``allowed_peers`` and ``rx_buffer_bytes`` apply to UDP only)."""
    if url.kind in ("udpin", "udpout"):
        return UdpTransport(url, allowed_peers=allowed_peers, tx_buffer_max_bytes=tx_buffer_max_bytes,
                            rx_buffer_bytes=rx_buffer_bytes)
    if url.kind == "tcp":
        return TcpTransport(url, tx_buffer_max_bytes=tx_buffer_max_bytes)
    return SerialTransport(url, tx_buffer_max_bytes=tx_buffer_max_bytes)
