"""The payload service end to end over real UDP: hub, autopilot stub, service, ground client.

Real parts throughout: the UDP hub and the pymavlink autopilot stub from ``sitl/``, the service
built by ``build_service`` (link, time sync, telemetry, control, reports, flight record, the
shipped SITL detector), generated-frame cameras, a pymavlink ground client, and a
notify socket standing in for systemd.
"""

from __future__ import annotations

import asyncio
import json
import socket
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil

from payload_app.config import load_config
from payload_app.sensors.pattern_camera import PatternCamera
from payload_app.service.payload_service import build_service
from payload_app.types import Modality
from sitl.autopilot.stub import AutopilotStub
from sitl.hub import UdpHub
from sitl.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
MAV_CMD_USER_1 = 31010


@pytest.fixture
def hub_port(free_udp_port) -> Iterator[int]:
    port = free_udp_port()
    hub = UdpHub(port=port).start()
    stub = AutopilotStub(load_scenario(REPO / "config/scenarios/demo.toml"), url=f"udpout:127.0.0.1:{port}").start()
    yield port
    stub.stop()
    hub.stop()


def _service(port: int, state_dir: Path, **env: str):
    environ = {
        "PAYLOAD_LINK__URL": f"udpout:127.0.0.1:{port}",
        "PAYLOAD_SERVICE__STATE_DIR": str(state_dir),
        "PAYLOAD_SENSORS__TRIGGER__RATE_HZ": "5",
        **env,
    }
    cfg = load_config(REPO / "config/sitl.toml", environ=environ)
    cams = [PatternCamera(m, (391, 301)) for m in (Modality.RGB, Modality.THERMAL, Modality.EVENT)]
    return build_service(cfg, cameras=cams)


class GroundClient:
    """A pymavlink ground station on the hub, polled from the event loop."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250, dialect="common")
        self.heartbeats: dict[int, float] = {}
        self.acks: list[tuple[int, int]] = []
        self.statustexts: list[str] = []

    def poll(self) -> None:
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcComponent() in (191, 100, 101, 102):
                self.heartbeats.setdefault(msg.get_srcComponent(), time.monotonic())
            elif kind == "COMMAND_ACK":
                self.acks.append((msg.command, msg.result))
            elif kind == "STATUSTEXT":
                self.statustexts.append(msg.text)

    def hello(self) -> None:
        self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def detection(self, on: bool) -> None:
        self.conn.mav.command_long_send(1, 191, MAV_CMD_USER_1, 0, float(on), 0, 0, 0, 0, 0, 0)


def test_service_heartbeats_switches_detection_records_and_stops(
    hub_port: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    notify_path = tmp_path / "notify.sock"
    monkeypatch.setenv("NOTIFY_SOCKET", str(notify_path))
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(notify_path))
    notify.setblocking(False)
    gcs = GroundClient(hub_port)

    messages: list[bytes] = []

    def drain() -> None:  # read the notify socket as systemd does (its queue holds ~10 datagrams)
        while True:
            try:
                messages.append(notify.recv(4096))
            except BlockingIOError:
                break

    async def scenario() -> tuple[list[bytes], int]:
        t_start = time.monotonic()
        service = _service(hub_port, tmp_path / "state", PAYLOAD_GEO__INFLIGHT_REFIT_S="1.0")
        async with service:
            runner = asyncio.create_task(service.run(duration_s=40))
            deadline = time.monotonic() + 30
            sent_on = False
            while time.monotonic() < deadline:
                gcs.hello()
                gcs.poll()
                drain()
                if len(gcs.heartbeats) == 4 and not sent_on:
                    gcs.detection(True)
                    sent_on = True
                # the in-flight refit's first try spawns its worker process (imports numpy, scipy)
                if sent_on and service.pipeline.stats.detected >= 3 and service.refit and service.refit.history:
                    break
                await asyncio.sleep(0.2)
            service.request_stop()
            await runner
        drain()
        assert all(t - t_start < 10 for t in gcs.heartbeats.values()), gcs.heartbeats
        return messages, service.pipeline.stats.detected

    messages, detected = asyncio.run(scenario())
    notify.close()
    gcs.poll()
    assert set(gcs.heartbeats) == {191, 100, 101, 102}
    assert (MAV_CMD_USER_1, 0) in gcs.acks, gcs.acks  # ACCEPTED (after IN_PROGRESS while warming, if any)
    assert any(m.startswith(b"READY=1") for m in messages)
    assert any(b"WATCHDOG=1" in m for m in messages)
    assert any(m.startswith(b"STOPPING=1") for m in messages)
    sessions = list((tmp_path / "state" / "sessions").iterdir())
    assert len(sessions) == 1
    db = sqlite3.connect(sessions[0] / "record.sqlite")
    frames = db.execute("select count(*) from frame_sets").fetchone()[0]
    assert frames >= 3 and detected >= 3  # every frame set recorded; the detector ran once switched on
    # geo.inflight_refit_s: refitted on the live record; test patterns leave too few vehicles to apply
    refits = json.loads((sessions[0] / "manifest.json").read_text())["inflight_boresight"]
    assert refits and refits[0]["applied"] is None, refits
    assert "no associated detections" in refits[0]["reason"] or "too few to calibrate" in refits[0]["reason"]
