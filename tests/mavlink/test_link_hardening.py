"""Issue 13, link layer: reply hijack, unknown ids under signing, tlog cap, signing timestamps,
bounded TCP send buffer and ``udpout:localhost`` - each through real sockets and pymavlink packets."""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from pathlib import Path
from typing import Any

import pytest

from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.mavlink.signing_clock import (
    RESTART_MARGIN_TICKS,
    TICKS_PER_S,
    read_timestamp_file,
    ticks_from_unix_s,
)
from payload_app.mavlink.tlog import TlogWriter
from tests.mavlink.peers import FakeAutopilot, UdpPeer, mavcommon, wait_for

KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))


def _settings(url: str, **kw: Any) -> LinkSettings:
    base: dict[str, Any] = {"url": url, "heartbeat_hz": 10.0, "message_rates_hz": {}}
    base.update(kw)
    return LinkSettings(**base)


def _key_file(tmp_path: Path) -> Path:
    path = tmp_path / "signing.key"
    path.write_bytes(KEY)
    return path


def _signer(key: bytes, sysid: int = 255, compid: int = 190, t_unix_s: float | None = None) -> Any:
    mav = mavcommon.MAVLink(None, sysid, compid)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = ticks_from_unix_s(time.time() if t_unix_s is None else t_unix_s)
    return mav


def _verifier(key: bytes, t_unix_s: float) -> Any:
    """A freshly started signed receiver whose clock reads ``t_unix_s``."""
    mav = mavcommon.MAVLink(None)
    mav.signing.secret_key = key
    mav.signing.timestamp = ticks_from_unix_s(t_unix_s)
    mav.robust_parsing = True
    return mav


def _stamp(raw: bytes) -> int:
    """Signing timestamp of a signed MAVLink 2 packet (ticks)."""
    return int.from_bytes(raw[-12:-6], "little")


def _gcs_heartbeat() -> Any:
    return mavcommon.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID


class _Counting(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.bytes = 0
        self.datagrams = 0

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.bytes += len(data)
        self.datagrams += 1


# ----------------------------------------------------------------------------- 1. reply hijack
def test_udpin_stranger_with_one_byte_datagrams_cannot_take_the_replies(tmp_path: Path, free_udp_port: Any) -> None:
    """The issue's black-box attack: a signed GCS at 5 Hz, a stranger sending 1-byte datagrams at
    100 Hz (then well-formed unsigned and wrongly signed heartbeats). The GCS keeps getting our
    heartbeats; the stranger gets nothing."""

    async def main() -> None:
        port = free_udp_port()
        loop = asyncio.get_running_loop()
        settings = _settings(f"udpin:127.0.0.1:{port}", signing_key_file=_key_file(tmp_path))
        async with MavlinkLink(settings) as link:
            gcs = await UdpPeer(255, 190, remote=("127.0.0.1", port)).start()
            gcs.mav = _signer(KEY)
            stranger_t, stranger = await loop.create_datagram_endpoint(_Counting, local_addr=("127.0.0.1", 0))
            unsigned = mavcommon.MAVLink(None, 250, 190)
            forger = _signer(WRONG_KEY, 250, 190)
            stop = asyncio.Event()

            async def gcs_loop() -> None:
                while not stop.is_set():
                    gcs.send(_gcs_heartbeat())
                    await asyncio.sleep(0.2)

            async def stranger_loop() -> None:
                i = 0
                while not stop.is_set():
                    well_formed = bytes(_gcs_heartbeat().pack(unsigned if i % 2 else forger))
                    data = b"\x00" if i < 150 else well_formed
                    stranger_t.sendto(data, ("127.0.0.1", port))
                    i += 1
                    await asyncio.sleep(0.01)

            tasks = [asyncio.create_task(gcs_loop()), asyncio.create_task(stranger_loop())]
            await asyncio.sleep(0.5)
            gcs.received.clear()
            await asyncio.sleep(2.5)
            stop.set()
            await asyncio.gather(*tasks)
            h = link.health()
            stranger_t.close()
            gcs.close()
        beats = [m for m in gcs.received if m.get_type() == "HEARTBEAT"]
        assert stranger.bytes == 0, f"the stranger got {stranger.bytes} bytes"
        assert len(beats) >= 4 * 10 * 2.5 * 0.6, len(beats)  # 4 components at 10 Hz, with slack for a busy host
        assert {m.get_srcComponent() for m in beats} == {100, 101, 102, 191}
        assert h.unsigned_dropped > 0 and h.bad_signature > 0 and h.garbage_bytes >= 100

    asyncio.run(main())


def test_udpin_allow_list_drops_other_networks_unparsed(free_udp_port: Any) -> None:
    """Without signing, a sender outside ``allowed_peers`` (here 127.0.0.2) is never parsed nor
    answered, even with valid packets; one inside is."""

    async def main() -> None:
        port = free_udp_port()
        settings = _settings(f"udpin:127.0.0.1:{port}", allowed_peers=["127.0.0.1/32"])
        async with MavlinkLink(settings) as link:
            outsider = UdpPeer(7, 1, remote=("127.0.0.1", port))
            outsider.transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
                lambda: _OutsiderProto(outsider), local_addr=("127.0.0.2", 0)
            )
            for _ in range(5):
                outsider.heartbeat()
                await asyncio.sleep(0.05)
            assert not await link.wait_autopilot(0.3)
            assert link.health().rx_rejected_peers == 5 and link.health().rx_packets == 0
            ap = await FakeAutopilot(sysid=3, remote=("127.0.0.1", port)).start()
            try:
                assert await link.wait_autopilot(2.0)
                assert await wait_for(lambda: len(ap.of_type("HEARTBEAT")) >= 4, 2.0)
            finally:
                ap.close()
                outsider.close()
        assert outsider.received == []

    asyncio.run(main())


class _OutsiderProto(asyncio.DatagramProtocol):
    def __init__(self, peer: UdpPeer) -> None:
        self.peer = peer

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.peer._datagram(data, addr)


@pytest.mark.parametrize("bad", ["10.0.0.1/8", "not-an-ip", "300.1.1.1"])
def test_allowed_peers_must_be_cidr(bad: str) -> None:
    with pytest.raises(ValueError, match="CIDR form"):
        LinkSettings(allowed_peers=[bad])
    assert LinkSettings(allowed_peers=["192.168.1.10", "fd00::/8"]).allowed_peers == ("192.168.1.10/32", "fd00::/8")


# ----------------------------------------------------------------------------- 2. unknown ids, tlog cap
def test_unknown_ids_with_signing_are_dropped_never_tlogged_nor_dispatched(tmp_path: Path) -> None:
    tlog = tmp_path / "link.tlog"

    links: list[MavlinkLink] = []

    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        ap.mav = _signer(KEY, 1, 1)
        seen: list[str] = []
        settings = _settings(f"udpout:127.0.0.1:{ap.port}", signing_key_file=_key_file(tmp_path), tlog_file=tlog)
        link = MavlinkLink(settings)
        links.append(link)
        try:
            async with link:
                assert await link.wait_autopilot(2.0)
                link.subscribe("*", lambda m: seen.append(m.get_type()), promiscuous=True)
                text = mavcommon.MAVLink_statustext_message(6, b"x" * 40, 0, 0)
                template = bytearray(ap.pack(text, mavcommon.MAVLink(None, 1, 1)))
                for i in range(3000):
                    frame = bytearray(template)
                    frame[7:10] = (60_000 + i % 900).to_bytes(3, "little")  # ids no dialect defines
                    ap.send_raw(bytes(frame))
                    if i % 50 == 49:  # paced so that the kernel's socket buffer never overflows
                        assert await wait_for(lambda n=i + 1: link.health().unknown_dropped >= n, 2.0)
        finally:
            ap.close()
        assert not [t for t in seen if t.startswith("UNKNOWN_")]

    asyncio.run(main())
    h = links[0].health()
    assert h.unknown_ids == 3000 and h.unknown_dropped == 3000
    legit = h.rx_packets + h.tx_packets
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog), dialect="common")
    types: list[str] = []
    while (m := conn.recv_match()) is not None:
        types.append(m.get_type())
    conn.close()
    assert not [t for t in types if t.startswith("UNKNOWN")]
    assert len(types) == legit  # the tlog holds exactly what was sent and accepted
    assert tlog.stat().st_size < 77_000


def test_unknown_ids_without_signing_still_reach_wildcard_subscribers() -> None:
    link = MavlinkLink(LinkSettings(message_rates_hz={}))
    seen: list[str] = []
    link.subscribe("*", lambda m: seen.append(m.get_type()))
    frame = bytearray(mavcommon.MAVLink_statustext_message(6, b"x", 0, 0).pack(mavcommon.MAVLink(None, 1, 1)))
    frame[7:10] = (60_999).to_bytes(3, "little")
    assert link.feed(bytes(frame)) is False  # an unknown id never counts as an accepted packet
    assert seen == ["UNKNOWN_60999"] and link.health().unknown_dropped == 0


def test_tlog_rotates_at_its_size_limit_and_keeps_n_files(tmp_path: Path) -> None:
    path = tmp_path / "link.tlog"
    packet = bytes(mavcommon.MAVLink_statustext_message(6, b"y" * 50, 0, 0).pack(mavcommon.MAVLink(None, 1, 1)))
    writer = TlogWriter(path, max_bytes=64 * 1024, keep_files=2)
    for _ in range(10_000):  # ~0.7 MB offered
        writer.write(packet)
    writer.close()
    files = sorted(tmp_path.iterdir())
    assert [f.name for f in files] == ["link.tlog", "link.tlog.1", "link.tlog.2"]
    assert all(f.stat().st_size <= 64 * 1024 for f in files)
    assert writer.rotations >= 9
    from pymavlink import mavutil

    for f in files:  # every file, rotated or not, starts on a record boundary
        conn = mavutil.mavlink_connection(str(f), dialect="common")
        n = 0
        while (m := conn.recv_match()) is not None:
            assert m.get_type() == "STATUSTEXT"
            n += 1
        conn.close()
        assert n == f.stat().st_size // (8 + len(packet))


def test_tlog_settings_reach_the_writer(tmp_path: Path) -> None:
    tlog = tmp_path / "t.tlog"
    link = MavlinkLink(_settings("udpout:127.0.0.1:9", tlog_file=tlog, tlog_max_bytes=65536, tlog_keep_files=1))
    mav = mavcommon.MAVLink(None, 1, 1)
    packet = bytes(mavcommon.MAVLink_statustext_message(6, b"z" * 50, 0, 0).pack(mav))

    async def main() -> None:
        async with link:
            for _ in range(3000):
                link.feed(packet)

    asyncio.run(main())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.tlog", "t.tlog.1"]
    assert link.health().tlog_rotations >= 2
    assert all(p.stat().st_size <= 65536 for p in tmp_path.iterdir())


@pytest.mark.parametrize(
    ("key", "value"), [("tlog_max_bytes", 100), ("tlog_keep_files", 0), ("tx_buffer_max_bytes", 10)]
)
def test_tlog_and_buffer_limits_are_validated(key: str, value: int) -> None:
    with pytest.raises(ValueError, match=key):
        LinkSettings(**{key: value})


# ----------------------------------------------------------------------------- 4. signing timestamps
class _Clock:
    def __init__(self, t_unix_s: float) -> None:
        self.t = t_unix_s

    def __call__(self) -> float:
        return self.t


async def _signed_heartbeats(ap: FakeAutopilot, start: int, count: int, timeout_s: float = 2.0) -> list[bytes]:
    assert await wait_for(lambda: len(ap.of_type("HEARTBEAT")) >= start + count, timeout_s)
    return [bytes(m.get_msgbuf()) for m in ap.of_type("HEARTBEAT")[start:]]


def test_fresh_receiver_accepts_packets_after_the_link_was_up_75_s(tmp_path: Path) -> None:
    """Issue 13 item 4: timestamps used to be set once at start; 75 s later a freshly started
    receiver saw them as more than 60 s old. The clock is driven, not slept."""

    async def main() -> None:
        clock = _Clock(time.time())
        ap = await FakeAutopilot(sysid=1).start()
        ap.mav = _signer(KEY, 1, 1)
        try:
            settings = _settings(f"udpout:127.0.0.1:{ap.port}", signing_key_file=_key_file(tmp_path))
            async with MavlinkLink(settings, unix_time_s=clock) as link:
                assert await link.wait_autopilot(2.0)
                ap.mav.signing.timestamp = ticks_from_unix_s(clock.t) - 10 * TICKS_PER_S  # a GCS clock behind ours
                clock.t += 75.0
                start = len(ap.of_type("HEARTBEAT"))
                raws = await _signed_heartbeats(ap, start + 4, 8)  # skip what was in flight
                fresh = _verifier(KEY, clock.t)
                for raw in raws:
                    assert fresh.decode(bytearray(raw)).get_type() == "HEARTBEAT"
                    assert _stamp(raw) >= ticks_from_unix_s(clock.t)
                assert link.health().signing and not link.health().signing_suspended
        finally:
            ap.close()

    asyncio.run(main())


def test_pre_2015_clock_sends_unsigned_says_so_once_then_signs(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    async def main() -> None:
        clock = _Clock(1_000_000_000.0)  # 2001-09-09: a Jetson without RTC, before NTP
        ap = await FakeAutopilot(sysid=1).start()
        try:
            settings = _settings(f"udpout:127.0.0.1:{ap.port}", signing_key_file=_key_file(tmp_path))
            with caplog.at_level(logging.WARNING, logger="payload_app.mavlink.signing_clock"):
                async with MavlinkLink(settings, unix_time_s=clock) as link:
                    link.send(link.dialect.MAVLink_statustext_message(6, b"hello", 0, 0))
                    assert await wait_for(lambda: len(ap.of_type("HEARTBEAT")) >= 12, 2.0)
                    h = link.health()
                    assert h.signing_suspended and h.unsigned_sent >= 12 and h.tx_failed == 0
                    assert ap.of_type("STATUSTEXT")
                    assert not any(m.get_msgbuf()[2] & 0x01 for m in ap.received)  # sent unsigned
                    clock.t = time.time()
                    start = len(ap.of_type("HEARTBEAT"))
                    raws = await _signed_heartbeats(ap, start + 4, 4)
                    assert all(r[2] & 0x01 for r in raws)
                    fresh = _verifier(KEY, clock.t)
                    assert all(fresh.decode(bytearray(r)).get_type() == "HEARTBEAT" for r in raws)
                    assert not link.health().signing_suspended
        finally:
            ap.close()

    asyncio.run(main())
    msgs = [r.getMessage() for r in caplog.records]
    assert sum("signing suspended" in m for m in msgs) == 1
    assert sum("signing resumed" in m for m in msgs) == 1


def test_timestamp_is_persisted_and_restart_with_a_clock_behind_never_goes_back(tmp_path: Path) -> None:
    """A receiver that kept its stream state across our restart accepts the new run's packets
    although our clock now reads a day earlier; a clock before 2015 signs from the saved value."""
    ts_file = tmp_path / "state" / "mavlink_signing_timestamp.json"
    key_file = _key_file(tmp_path)

    async def run(clock: _Clock, receiver: Any, advance_s: float = 0.0) -> list[bytes]:
        ap = await FakeAutopilot(sysid=1).start()
        try:
            settings = _settings(f"udpout:127.0.0.1:{ap.port}", signing_key_file=key_file)
            async with MavlinkLink(settings, unix_time_s=clock, signing_timestamp_file=ts_file):
                raws = await _signed_heartbeats(ap, 0, 8)
                clock.t += advance_s
                raws += await _signed_heartbeats(ap, len(raws), 8)
        finally:
            ap.close()
        for raw in raws:
            assert receiver.decode(bytearray(raw)).get_type() == "HEARTBEAT"
        return raws

    now = time.time()
    receiver = _verifier(KEY, now)
    first = asyncio.run(run(_Clock(now), receiver, advance_s=3600.0))
    saved = read_timestamp_file(ts_file)
    assert saved is not None and saved >= max(_stamp(r) for r in first)
    second = asyncio.run(run(_Clock(now - 86_400.0), receiver))  # the same receiver: stream state kept
    assert min(_stamp(r) for r in second) >= saved + RESTART_MARGIN_TICKS
    third = asyncio.run(run(_Clock(1_000_000_000.0), receiver))  # before 2015: signs from the saved value
    assert all(r[2] & 0x01 for r in third)


def test_timestamps_follow_the_newest_verified_received_one(tmp_path: Path) -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=1).start()
        ahead_s = time.time() + 3600.0
        ap.mav = _signer(KEY, 1, 1, t_unix_s=ahead_s)  # the autopilot's clock is an hour ahead
        try:
            settings = _settings(f"udpout:127.0.0.1:{ap.port}", signing_key_file=_key_file(tmp_path))
            async with MavlinkLink(settings) as link:
                assert await link.wait_autopilot(2.0)
                start = len(ap.of_type("HEARTBEAT"))
                raws = await _signed_heartbeats(ap, start + 4, 4)
                assert min(_stamp(r) for r in raws) >= ticks_from_unix_s(ahead_s)
                forged = _signer(WRONG_KEY, 1, 1, t_unix_s=ahead_s + 86_400.0)
                ap.send(_gcs_heartbeat(), forged)  # a forged packet must not drag our clock along
                await asyncio.sleep(0.2)
                start = len(ap.of_type("HEARTBEAT"))
                raws = await _signed_heartbeats(ap, start + 4, 4)
                assert max(_stamp(r) for r in raws) < ticks_from_unix_s(ahead_s + 60.0)
                assert link.health().bad_signature == 1
        finally:
            ap.close()

    asyncio.run(main())


# ----------------------------------------------------------------------------- 7. TCP send buffer
def test_tcp_send_buffer_is_bounded_with_a_peer_that_never_reads(free_tcp_port: Any) -> None:
    port = free_tcp_port()

    async def main() -> None:
        writers: list[asyncio.StreamWriter] = []

        done = asyncio.Event()

        async def never_read(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            writers.append(writer)
            writer.transport.pause_reading()
            await done.wait()

        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # inherited by the accepted socket
        sock.bind(("127.0.0.1", port))
        server = await asyncio.start_server(never_read, sock=sock)
        limit = 64 * 1024
        try:
            settings = _settings(f"tcp:127.0.0.1:{port}", tx_buffer_max_bytes=limit, tx_queue_size=100_000)
            async with MavlinkLink(settings) as link:
                assert await link.transport.wait_connected(3.0)  # type: ignore[attr-defined]
                failed_before = link.health().tx_failed  # heartbeats sent before the connection
                msg = link.dialect.MAVLink_file_transfer_protocol_message(0, 0, 0, [7] * 251)
                for _ in range(40):
                    for _ in range(1000):  # 40,000 packets of 263 bytes: 10.5 MB offered, more than kernel buffers
                        assert link.send(msg)
                    await asyncio.sleep(0.001)
                await asyncio.sleep(0.1)
                h = link.health()
                writer = link.transport._writer  # type: ignore[attr-defined]
                assert writer is not None
                buffered = writer.transport.get_write_buffer_size()
        finally:
            done.set()
            for w in writers:
                w.close()
            server.close()
            await server.wait_closed()
        assert buffered <= limit, buffered
        assert h.tx_dropped > 0 and h.tx_failed == failed_before
        assert h.tx_packets + h.tx_dropped >= 40_000 and h.tx_bytes < 9_000_000

    asyncio.run(main())


# ----------------------------------------------------------------------------- 8. udpout:localhost
def test_udpout_localhost_receives_replies() -> None:
    async def main() -> None:
        ap = await FakeAutopilot(sysid=9).start()
        try:
            async with MavlinkLink(_settings(f"udpout:localhost:{ap.port}")) as link:
                assert await link.wait_autopilot(2.0)
                assert link.autopilot_sysid == 9
                assert link.transport.peer == ("127.0.0.1", ap.port)  # type: ignore[attr-defined]
        finally:
            ap.close()

    asyncio.run(main())


def test_udpout_unresolvable_host_is_a_clear_error() -> None:
    async def main() -> None:
        with pytest.raises(OSError, match=r"cannot resolve 'no-such-host\.invalid'"):
            async with MavlinkLink(_settings("udpout:no-such-host.invalid:14550")):
                pass

    asyncio.run(main())


def test_service_mirror_link_gets_its_own_tlog_file() -> None:
    from payload_app.config import load_config
    from payload_app.service.payload_service import PayloadService

    env = {
        "PAYLOAD_LINK__TLOG_FILE": "/var/lib/payload/link.tlog",
        "PAYLOAD_REPORT__ADSB_MIRROR_URL": "udpout:127.0.0.1:14560",
    }
    cfg = load_config(None, environ=env)
    mirror = PayloadService._mirror_link_settings(cfg)
    assert mirror.url == "udpout:127.0.0.1:14560"
    assert mirror.tlog_file == Path("/var/lib/payload/link.mirror.tlog") != cfg.link.tlog_file


@pytest.mark.parametrize("content", ["", "not json", '{"signing_timestamp": -5}', '{"signing_timestamp": true}', "[]"])
def test_a_bad_timestamp_file_is_ignored_with_a_warning(
    tmp_path: Path, content: str, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "ts.json"
    path.write_text(content)
    with caplog.at_level(logging.WARNING):
        assert read_timestamp_file(path) is None
    assert "starting from the clock" in caplog.text
    assert read_timestamp_file(tmp_path / "absent.json") is None


def test_the_service_persists_signing_timestamps_in_its_state_directory(tmp_path: Path) -> None:
    from payload_app.config import load_config
    from payload_app.mavlink.signing_clock import TIMESTAMP_FILE_NAME
    from payload_app.sensors.pattern_camera import PatternCamera
    from payload_app.service.payload_service import build_service
    from payload_app.types import Modality

    env = {
        "PAYLOAD_SERVICE__STATE_DIR": str(tmp_path / "state"),
        "PAYLOAD_LINK__SIGNING_KEY_FILE": str(_key_file(tmp_path)),
    }
    cfg = load_config(Path(__file__).resolve().parents[2] / "config" / "sitl.toml", environ=env)
    cams = [PatternCamera(m, (391, 301)) for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT)]
    service = build_service(cfg, cameras=cams).prepare()
    assert service.link.signing_timestamp_file == tmp_path / "state" / TIMESTAMP_FILE_NAME


def test_an_unprotected_udpin_link_warns(free_udp_port: Any, caplog: pytest.LogCaptureFixture) -> None:
    async def main(**kw: Any) -> None:
        async with MavlinkLink(_settings(f"udpin:127.0.0.1:{free_udp_port()}", **kw)):
            pass

    with caplog.at_level(logging.WARNING, logger="payload_app.mavlink.link"):
        asyncio.run(main())
        assert "without signing or allowed_peers" in caplog.text
        caplog.clear()
        asyncio.run(main(allowed_peers=["127.0.0.1"]))
        assert "without signing" not in caplog.text


def test_check_config_names_the_new_link_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from payload_app.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[link]\nallowed_peers = ["10.0.0.1/8"]\ntlog_keep_files = 0\ntx_buffer_max_bytes = 1\n')
    assert main(["check-config", str(bad)]) == 2
    err = capsys.readouterr()
    text = err.out + err.err
    for key in ("link.allowed_peers", "link.tlog_keep_files", "link.tx_buffer_max_bytes"):
        assert key in text
