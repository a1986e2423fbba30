"""Fuzz: 20,000 hostile datagrams at a signed ``udpin`` payload while a signed GCS talks to it.

Real sockets on 127.0.0.1, real pymavlink packets, the real link and control server
(:func:`tests.control.harness.control_rig`). A stranger sends, from its own socket, a seeded
mix of garbage, truncated packets, unknown ids (unsigned and signed), packets signed with a
wrong key, replays of the GCS's stream with old timestamps, unsigned commands and MAVLink 1
packets. Meanwhile the GCS sends heartbeats and COMMAND_LONGs. Afterwards: the GCS got every
packet the payload sent (heartbeats and every COMMAND_ACK), the stranger got nothing, memory
did not grow with the number of hostile packets, and the tlog holds only legitimate traffic.
"""

from __future__ import annotations

import asyncio
import random
import time
import tracemalloc
from pathlib import Path
from typing import Any

from tests.control.harness import D, control_rig
from tests.mavlink.peers import wait_for

KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
FUZZ_PACKETS = 20_000
BATCH = 50
MAV_CMD_REQUEST_MESSAGE = 512
GCS_SYSID, GCS_COMPID = 255, 190


def _signer(key: bytes, sysid: int, compid: int, t_unix_s: float, link_id: int = 0) -> Any:
    mav = D.MAVLink(None, sysid, compid)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = int((t_unix_s - 1420070400) * 100_000)
    return mav


def _hostile_packets(rng: random.Random, count: int) -> list[bytes]:
    """``count`` seeded hostile datagrams (see the module docstring)."""
    now = time.time()
    wrong = [_signer(WRONG_KEY, rng.randrange(1, 256), rng.randrange(1, 256), now, rng.randrange(256))
             for _ in range(8)]
    replay = _signer(KEY, GCS_SYSID, GCS_COMPID, now - 120.0)  # the GCS's own stream, 2 minutes old
    old_new_stream = _signer(KEY, 77, 1, now - 300.0)  # a new stream more than 60 s old
    unsigned = D.MAVLink(None, GCS_SYSID, GCS_COMPID)
    v1 = D.MAVLink(None, 1, 1)

    def message() -> Any:
        kind = rng.randrange(4)
        if kind == 0:
            return D.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
        if kind == 1:
            return D.MAVLink_command_long_message(1, rng.choice([0, 100, 101, 102, 191]), 2000, 0, 0, 0, 1, 0, 0, 0, 0)
        if kind == 2:
            return D.MAVLink_param_set_message(1, 191, b"DET_MIN_CONF", rng.random(), 9)
        return D.MAVLink_statustext_message(2, b"\x1b[2J" + bytes(rng.randrange(32, 127) for _ in range(30)), 0, 0)

    out: list[bytes] = []
    for _ in range(count):
        kind = rng.randrange(8)
        if kind == 0:  # garbage, sometimes with a start marker inside
            data = bytearray(rng.randbytes(rng.randrange(1, 300)))
            if data and rng.random() < 0.5:
                data[rng.randrange(len(data))] = 0xFD
        elif kind == 1:  # truncated signed packet
            full = bytes(message().pack(rng.choice(wrong)))
            data = bytearray(full[: rng.randrange(1, len(full))])
        elif kind == 2:  # unknown message id, unsigned or signed with either key
            mav = rng.choice([unsigned, replay, *wrong])
            data = bytearray(message().pack(mav))
            data[7:10] = rng.randrange(60_000, 1 << 24).to_bytes(3, "little")
        elif kind == 3:  # forged: signed with a wrong key, each from a new stream (link id, system, component)
            mav = rng.choice(wrong)
            mav.srcSystem, mav.srcComponent, mav.signing.link_id = (rng.randrange(256) for _ in range(3))
            data = bytearray(message().pack(mav))
        elif kind == 4:  # replay: right key, timestamps older than what the GCS already sent
            data = bytearray(message().pack(rng.choice([replay, old_new_stream])))
        elif kind == 5:  # unsigned, well formed
            data = bytearray(message().pack(unsigned))
        elif kind == 6:  # a forged packet with one bit flipped (bad CRC or bad signature)
            data = bytearray(message().pack(rng.choice(wrong)))
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        else:  # MAVLink 1 (cannot be signed)
            data = bytearray(D.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(v1, force_mavlink1=True))
        out.append(bytes(data))
    return out


class _Stranger(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.bytes_received = 0

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.bytes_received += len(data)


def test_fuzzed_signed_udpin_link_keeps_serving_the_gcs(tmp_path: Path) -> None:
    rng = random.Random(13)
    hostile = _hostile_packets(rng, FUZZ_PACKETS)
    key_file = tmp_path / "signing.key"
    key_file.write_bytes(KEY)
    tlog = tmp_path / "link.tlog"
    t_start = time.monotonic()

    async def scenario() -> None:
        overrides = {"heartbeat_hz": 5.0, "tlog_file": tlog}
        async with control_rig(tmp_path, key_file=key_file, client_key=KEY, link_overrides=overrides) as rig:
            link, gcs = rig.link, rig.client
            port = gcs.port
            loop = asyncio.get_running_loop()
            stranger_t, stranger = await loop.create_datagram_endpoint(_Stranger, local_addr=("127.0.0.1", 0))
            await gcs.command(100, MAV_CMD_REQUEST_MESSAGE, 259)  # the GCS is the peer now
            await asyncio.sleep(0.3)
            tx0, rx0 = link.health().tx_packets, len(gcs.received)
            conf0 = rig.params.get("DET_MIN_CONF")
            acks: list[Any] = []
            done = asyncio.Event()
            talking = asyncio.Event()
            talking.set()
            idle = asyncio.Event()

            async def gcs_traffic() -> None:
                while not done.is_set():
                    if not talking.is_set():
                        idle.set()
                        await talking.wait()
                        idle.clear()
                    gcs.send(D.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
                    ack, _ = await gcs.command(100, MAV_CMD_REQUEST_MESSAGE, 259, timeout_s=3.0)
                    acks.append(ack)
                    await asyncio.sleep(0.05)

            async def fuzz(packets: list[bytes]) -> None:
                for i in range(0, len(packets), BATCH):
                    batch = packets[i : i + BATCH]
                    expected = link.health().rx_bytes + sum(map(len, batch))
                    for data in batch:
                        stranger_t.sendto(data, ("127.0.0.1", port))
                    # flow control: every hostile datagram is read by the link, none lost in the kernel
                    assert await wait_for(lambda e=expected: link.health().rx_bytes >= e, 5.0, step_s=0.0005)

            traffic = asyncio.create_task(gcs_traffic())
            third = FUZZ_PACKETS // 3
            await fuzz(hostile[:third])  # warm-up: caches and free lists reach their working size
            # Memory: the GCS pauses (it would keep what it receives; its socket holds our
            # heartbeats meanwhile and delivers them afterwards), the payload takes 1/3 of the fuzz.
            talking.clear()
            await idle.wait()
            gcs.transport.pause_reading()  # type: ignore[union-attr]
            tracemalloc.start()
            await fuzz(hostile[third : third + 200])
            mem_before = tracemalloc.get_traced_memory()[0]
            await fuzz(hostile[third + 200 : 2 * third])
            mem_after = tracemalloc.get_traced_memory()[0]
            tracemalloc.stop()
            gcs.transport.resume_reading()  # type: ignore[union-attr]
            talking.set()
            await fuzz(hostile[2 * third :])
            done.set()
            await traffic
            await asyncio.sleep(0.5)  # what is in flight arrives
            h = link.health()
            tx_sent = h.tx_packets - tx0
            gcs_got = len(gcs.received) - rx0
            stranger_t.close()
            server = rig.server
            params = rig.params.get("DET_MIN_CONF")

        assert stranger.bytes_received == 0
        assert gcs_got == tx_sent, (gcs_got, tx_sent)  # every heartbeat, ack and reply reached the GCS
        beats = [m for m in gcs.received[rx0:] if m.get_type() == "HEARTBEAT"]
        assert {m.get_srcComponent() for m in beats} == {100, 101, 102, 191}
        assert len(acks) >= 5 and all(a.result == 0 for a in acks)
        assert params == conf0 and rig.shots == []  # no forged command or PARAM_SET acted
        assert server.counters.unsigned_refused == 0
        # ~6,500 hostile packets between the two readings: less than 8 bytes each on average
        assert mem_after - mem_before < 50_000, (mem_before, mem_after)
        assert h.unknown_dropped > 0 and h.bad_signature > 0 and h.unsigned_dropped > 0
        assert h.garbage_bytes > 0 and h.truncated > 0
        legit = h.rx_packets + h.tx_packets
        _check_tlog(tlog, legit)

    asyncio.run(scenario())
    assert time.monotonic() - t_start < 120.0


def _check_tlog(tlog: Path, legit_packets: int) -> None:
    """Every record is a signed packet of the GCS (255) or of the payload (1), and there are
    exactly as many as the link accepted and sent."""
    data = tlog.read_bytes()
    parser = D.MAVLink(None)
    records = 0
    pos = 0
    while pos < len(data):
        pos += 8  # Unix time stamp
        length = data[pos + 1]
        signed = data[pos + 2] & 0x01
        size = 10 + length + 2 + (13 if signed else 0)
        raw = bytearray(data[pos : pos + size])
        pos += size
        records += 1
        assert signed, "an unsigned packet reached the tlog"
        msg = parser.decode(raw)
        assert msg.get_srcSystem() in (1, GCS_SYSID), msg
        assert not msg.get_type().startswith("UNKNOWN")
    assert records == legit_packets
