"""Bad input on the wire, signing, tlog, TCP and serial transports."""

from __future__ import annotations

import asyncio
import contextlib
import os
from pathlib import Path
from typing import Any

import pytest

from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.mavlink.signing import read_key_file, signing_timestamp_now
from tests.mavlink.peers import FakeAutopilot, UdpPeer, mavcommon, wait_for

KEY = bytes(range(32))


def _settings(url: str, **kw: Any) -> LinkSettings:
    return LinkSettings(url=url, heartbeat_hz=10.0, message_rates_hz={}, **kw)


def _statustext(text: bytes) -> Any:
    return mavcommon.MAVLink_statustext_message(6, text, 0, 0)


def test_garbage_truncated_bad_crc_and_other_systems_are_counted() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        try:
            async with MavlinkLink(_settings(f"udpout:127.0.0.1:{ap.port}")) as link:
                assert await link.wait_autopilot(2.0)
                texts: list[str] = []
                link.subscribe("STATUSTEXT", lambda m: texts.append(m.text))
                good = ap.pack(_statustext(b"good"))
                ap.send_raw(b"\x00\x01garbage bytes that are not mavlink\xff" * 3)
                ap.send_raw(good[: len(good) // 2])  # truncated: must not swallow the next datagram
                corrupt = bytearray(ap.pack(_statustext(b"crc")))
                corrupt[-1] ^= 0xFF
                ap.send_raw(bytes(corrupt))
                ap.send_raw(os.urandom(0) + b"\xfd\xff\x00\x00")  # a header claiming 255 payload bytes
                unknown = bytearray(ap.pack(_statustext(b"x")))
                unknown[7:10] = (60_999).to_bytes(3, "little")  # an id no dialect defines
                ap.send_raw(bytes(unknown))
                other = UdpPeer(77, 1, remote=ap.remote)
                other.transport = ap.transport
                other.send(_statustext(b"other system"))
                other.send(mavcommon.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3))  # another autopilot
                ap.send_raw(good)
                assert await wait_for(lambda: "good" in texts, 2.0)
                h = link.health()
        finally:
            ap.close()
        assert h.garbage_bytes >= 3 * 20
        assert h.truncated >= 2
        assert h.bad_crc == 1
        assert h.unknown_ids == 1
        assert h.other_system_rx == 2
        assert h.autopilot_sysid == 1  # the second autopilot did not take over
        assert texts.count("good") == 1 and "crc" not in texts

    asyncio.run(main())


def test_signing_drops_unsigned_and_wrong_key(tmp_path: Path) -> None:
    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex() + "\n")

    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        signed = mavcommon.MAVLink(None, 1, 1)
        signed.signing.secret_key = KEY
        signed.signing.sign_outgoing = True
        signed.signing.timestamp = signing_timestamp_now()
        wrong = mavcommon.MAVLink(None, 1, 1)
        wrong.signing.secret_key = bytes(32)
        wrong.signing.sign_outgoing = True
        wrong.signing.timestamp = signing_timestamp_now()
        ap.mav = signed  # heartbeats from the autopilot are signed with the right key
        checker = mavcommon.MAVLink(None)
        checker.signing.secret_key = KEY
        try:
            async with MavlinkLink(_settings(f"udpout:127.0.0.1:{ap.port}", signing_key_file=key_file)) as link:
                assert await link.wait_autopilot(2.0)
                texts: list[str] = []
                link.subscribe("STATUSTEXT", lambda m: texts.append(m.text))
                ap.send_raw(ap.pack(_statustext(b"unsigned"), mavcommon.MAVLink(None, 1, 1)))
                ap.send(_statustext(b"wrong key"), wrong)  # newer timestamp: must not block the genuine stream
                ap.send(_statustext(b"signed"), signed)
                assert await wait_for(lambda: "signed" in texts, 2.0)
                h = link.health()
        finally:
            ap.close()
        assert texts == ["signed"]
        assert h.unsigned_dropped == 1 and h.bad_signature == 1 and h.signing
        heartbeats = ap.of_type("HEARTBEAT")
        assert heartbeats and all(m.get_msgbuf()[2] & 0x01 for m in heartbeats)  # MAVLINK_IFLAG_SIGNED
        raw = heartbeats[-1].get_msgbuf()
        assert checker.decode(bytearray(raw)).get_type() == "HEARTBEAT"  # verifies with the key

    asyncio.run(main())


@pytest.mark.parametrize(
    ("content", "error"),
    [(b"short", "got 5 bytes"), (b"zz" * 32, "64 hex digits")],
)
def test_bad_signing_key_file(tmp_path: Path, content: bytes, error: str) -> None:
    path = tmp_path / "key"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=error):
        read_key_file(path)
    with pytest.raises(ValueError, match="cannot read"):
        read_key_file(tmp_path / "missing")


def test_raw_key_file(tmp_path: Path) -> None:
    path = tmp_path / "key.bin"
    path.write_bytes(KEY)
    assert read_key_file(path) == KEY


def test_tlog_is_readable_by_mavutil(tmp_path: Path) -> None:
    tlog = tmp_path / "flight.tlog"

    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        try:
            async with MavlinkLink(_settings(f"udpout:127.0.0.1:{ap.port}", tlog_file=tlog)) as link:
                assert await link.wait_autopilot(2.0)
                link.send(link.dialect.MAVLink_statustext_message(6, b"to tlog", 0, 0), component_id=100)
                await asyncio.sleep(0.3)
        finally:
            ap.close()

    asyncio.run(main())
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog), dialect="common")
    seen: list[tuple[str, int, int]] = []
    while (m := conn.recv_match()) is not None:
        seen.append((m.get_type(), m.get_srcSystem(), m.get_srcComponent()))
        assert m._timestamp > 1.6e9  # Unix seconds from the 8-byte header
    conn.close()
    assert ("HEARTBEAT", 1, 1) in seen  # received
    assert ("HEARTBEAT", 1, 191) in seen and ("HEARTBEAT", 1, 102) in seen  # sent
    assert ("STATUSTEXT", 1, 100) in seen


def test_tcp_transport_reconnects(free_tcp_port: Any) -> None:
    port = free_tcp_port()

    async def main() -> None:
        received: list[Any] = []
        parser = mavcommon.MAVLink(None)
        mav = mavcommon.MAVLink(None, 1, 1)
        writers: list[asyncio.StreamWriter] = []

        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            writers.append(writer)
            writer.write(mavcommon.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav))
            while data := await reader.read(4096):
                received.extend(parser.parse_buffer(data) or [])

        async with MavlinkLink(_settings(f"tcp:127.0.0.1:{port}")) as link:
            await asyncio.sleep(0.3)  # server not up yet: link keeps retrying
            server = await asyncio.start_server(serve, "127.0.0.1", port)
            try:
                assert await link.wait_autopilot(3.0)
                assert await wait_for(lambda: any(m.get_srcComponent() == 191 for m in received), 2.0)
            finally:
                for w in writers:
                    w.close()
                server.close()
                await server.wait_closed()

    asyncio.run(main())


def test_serial_transport_over_a_pty() -> None:
    master, slave = os.openpty()
    os.set_blocking(master, False)
    device = os.ttyname(slave)

    async def main() -> None:
        parser = mavcommon.MAVLink(None)
        mav = mavcommon.MAVLink(None, 1, 1)
        seen: list[Any] = []
        async with MavlinkLink(_settings(f"serial:{device}:115200")) as link:
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 3.0
            while loop.time() < deadline and not (link.connected and any(m.get_srcComponent() == 191 for m in seen)):
                os.write(master, mavcommon.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav))
                await asyncio.sleep(0.1)
                with contextlib.suppress(BlockingIOError):
                    seen.extend(parser.parse_buffer(os.read(master, 65536)) or [])
            assert link.connected
            assert any(m.get_srcComponent() == 191 and m.get_type() == "HEARTBEAT" for m in seen)

    try:
        asyncio.run(main())
    finally:
        os.close(master)
        os.close(slave)
