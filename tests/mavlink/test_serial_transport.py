"""The serial transport never blocks the event loop: a pty pair stands in for the device.

``os.openpty()`` gives a real tty (pyserial opens and configures it like a USB adapter); the
test holds the other end. While nobody reads it, the kernel takes about 16 KB and then the
device stalls, as a serial link with flow control or a slow baud rate does: ``write`` must
still return at once, queue at most ``tx_buffer_max_bytes`` and count the rest as dropped,
and once the other end reads, exactly the accepted packets arrive, in order.
"""

from __future__ import annotations

import asyncio
import os
import threading
import time

from payload_app.mavlink.transport import SerialTransport, make_transport
from payload_app.mavlink.urls import parse_url

PACKETS = 2000
PACKET_BYTES = 64
BUFFER_BYTES = 8192


def _packet(i: int) -> bytes:
    return i.to_bytes(4, "big") * (PACKET_BYTES // 4)


def _drain(fd: int, want: int, timeout_s: float) -> bytes:
    """Read the pty's other end until ``want`` bytes came or ``timeout_s`` passed."""
    got = bytearray()
    deadline = time.monotonic() + timeout_s
    while len(got) < want and time.monotonic() < deadline:
        try:
            got += os.read(fd, 65536)
        except BlockingIOError:
            time.sleep(0.005)
    return bytes(got)


def test_a_stalled_serial_device_neither_blocks_the_loop_nor_queues_without_bound() -> None:
    master, slave = os.openpty()
    os.set_blocking(master, False)
    url = parse_url(f"serial:{os.ttyname(slave)}:115200")
    transport = make_transport(url, tx_buffer_max_bytes=BUFFER_BYTES)
    assert isinstance(transport, SerialTransport)

    async def main() -> tuple[list[bytes], float, float, int]:
        await transport.open(lambda data, is_datagram: True)
        accepted: list[bytes] = []
        t0 = time.perf_counter()
        slowest_s = 0.0
        for i in range(PACKETS):  # 128 KB while the other end reads nothing
            t_call = time.perf_counter()
            if transport.write(_packet(i)):
                accepted.append(_packet(i))
            slowest_s = max(slowest_s, time.perf_counter() - t_call)
            if i % 100 == 99:
                await asyncio.sleep(0)  # the loop runs between bursts, as the link's tx loop does
        burst_s = time.perf_counter() - t0
        queued = transport.tx_buffered_bytes
        want = sum(len(p) for p in accepted)
        received = await asyncio.to_thread(_drain, master, want, 10.0)
        assert received == b"".join(accepted)  # every accepted packet, whole and in order
        await transport.close()
        return accepted, burst_s, slowest_s, queued

    try:
        accepted, burst_s, slowest_s, queued = asyncio.run(main())
    finally:
        os.close(master)
        os.close(slave)
    # A blocking write would wait up to its timeout (was 50 ms) on every packet past the kernel's ~16 KB.
    assert burst_s < 0.5 and slowest_s < 0.05, (burst_s, slowest_s)
    assert queued <= BUFFER_BYTES
    assert transport.tx_dropped > 0 and len(accepted) + transport.tx_dropped == PACKETS
    assert len(accepted) * PACKET_BYTES >= BUFFER_BYTES  # the buffer filled before anything dropped
    assert transport.write_errors == 0


def test_the_serial_queue_holds_at_most_one_second_of_line_time() -> None:
    slow = SerialTransport(parse_url("serial:/dev/ttyS9:57600"), tx_buffer_max_bytes=256 * 1024)
    fast = SerialTransport(parse_url("serial:/dev/ttyS9:921600"), tx_buffer_max_bytes=8192)
    assert (slow.tx_buffer_max_bytes, fast.tx_buffer_max_bytes) == (5760, 8192)


def test_close_flushes_what_was_queued_and_later_writes_are_refused() -> None:
    master, slave = os.openpty()
    os.set_blocking(master, False)
    transport = SerialTransport(parse_url(f"serial:{os.ttyname(slave)}:115200"))
    packets = [_packet(i) for i in range(100)]
    reader: list[bytes] = []
    drain = threading.Thread(target=lambda: reader.append(_drain(master, len(packets) * PACKET_BYTES, 10.0)))

    async def main() -> None:
        await transport.open(lambda data, is_datagram: True)
        assert all(transport.write(p) for p in packets)
        drain.start()
        await transport.close()  # waits for the writer to hand the queue to the device
        assert transport.tx_buffered_bytes == 0
        assert not transport.write(packets[0])

    try:
        asyncio.run(main())
        drain.join(10.0)
    finally:
        os.close(master)
        os.close(slave)
    assert reader == [b"".join(packets)]
