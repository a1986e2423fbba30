"""Mission items reach the payload's components: the stub -> hub -> the payload's real link and control server.

No detector here (a stand-in that is warm at once), so many items can be timed quickly: every
DO_DIGICAM_CONTROL goes to the camera found by its heartbeat and takes one shot, MAV_CMD_USER_1
switches detection, and from reaching an item to the payload's COMMAND_ACK takes < 200 ms (p95).
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from payload_app.control.parameters import ParameterTable, payload_parameters
from payload_app.control.server import ControlServer
from payload_app.control.settings import ControlSettings
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.missions.items import MavCmd, MavFrame, MissionItem
from payload_app.missions.upload import MissionClient
from payload_app.report.gcs import GroundTool
from payload_app.report.settings import ReportSettings
from sitl.autopilot.stub import AutopilotStub
from sitl.hub import UdpHub
from tests.control.harness import D, WarmingDetector
from tests.control.timed_capture import TimedCapture
from tests.sitl.test_mission_protocol import plan_scenario, waypoint

ITEM_TO_ACK_P95_MS = 200.0


class RecordingDetector(WarmingDetector):
    """Warm at once; remembers every switch."""

    def __init__(self) -> None:
        super().__init__()
        self.switches: list[bool] = []

    def set_detection_enabled(self, enabled: bool) -> None:
        super().set_detection_enabled(enabled)
        if not self.switches or self.switches[-1] != enabled:
            self.switches.append(enabled)


def _mission(stub: AutopilotStub, shots: int) -> list[MissionItem]:
    sc = stub.scenario
    items = [waypoint(sc, 0, 0, 0, 0), MissionItem(1, MavCmd.NAV_TAKEOFF, z=86.0)]
    for k in range(shots):
        items.append(waypoint(sc, 0, 6.0 * (k + 1), 0.0, 86.0))
        if k == 0:
            items.append(MissionItem(0, MavCmd.USER_1, frame=MavFrame.MISSION, param1=1))
        items.append(MissionItem(0, MavCmd.DO_DIGICAM_CONTROL, frame=MavFrame.MISSION, x=1))  # param5 1: shoot
    items.append(MissionItem(0, MavCmd.USER_1, frame=MavFrame.MISSION, param1=0))
    items.append(waypoint(sc, 0, 6.0 * (shots + 1), 6.0, 86.0))
    items += [MissionItem(0, MavCmd.IMAGE_START_CAPTURE, frame=MavFrame.MISSION, param2=0.0, param3=1.0),  # one image
              MissionItem(0, MavCmd.VIDEO_START_CAPTURE, frame=MavFrame.MISSION)]  # continuous = detection on
    items.append(waypoint(sc, 0, 6.0 * (shots + 1), 12.0, 86.0))
    items += [MissionItem(0, MavCmd.VIDEO_STOP_CAPTURE, frame=MavFrame.MISSION),
              MissionItem(0, MavCmd.IMAGE_STOP_CAPTURE, frame=MavFrame.MISSION)]
    return [it.renumbered(i) for i, it in enumerate(items)]


async def _fly(stub: AutopilotStub, port: int, state_dir: Path, shots: int) -> tuple[list[int], RecordingDetector]:
    link = MavlinkLink(LinkSettings(url=f"udpout:127.0.0.1:{port}", message_rates_hz={}), dialect=D)
    control = ControlSettings()
    taken: list[int] = []
    capture = TimedCapture(lambda index, t_ns: taken.append(index))
    detector = RecordingDetector()
    params = ParameterTable(payload_parameters(control, ReportSettings()), state_dir / control.parameters_file)
    async with link:
        server = ControlServer(control, link, D, capture=capture, detector=detector, params=params,
                               storage_dir=state_dir, images_captured=lambda: len(taken))
        async with server, GroundTool(f"udpout:127.0.0.1:{port}") as gcs:
            client = MissionClient(gcs.send, D)
            gcs.listeners.append(client.on_message)
            await asyncio.sleep(1.5)  # heartbeats: the stub learns the camera components
            await client.upload(_mission(stub, shots))
            await client.start()
            for _ in range(300):
                if stub.missions.mission_state == 5:  # complete
                    break
                await asyncio.sleep(0.1)
            await asyncio.sleep(0.5)
        await capture.aclose()
    return taken, detector


@pytest.mark.slow
def test_mission_items_reach_the_payload_and_are_acked_fast(tmp_path: Path, free_udp_port: Any) -> None:
    sc = plan_scenario()
    shots = 10
    with UdpHub("127.0.0.1", free_udp_port()) as hub, \
            AutopilotStub(sc, port=hub.port, seed=2, hold_until_mission=True) as stub:
        taken, detector = asyncio.run(_fly(stub, hub.port, tmp_path, shots))
    actions = stub.missions.actions
    assert stub.missions.mission_state == 5
    assert stub.missions.cameras >= {100, 101, 102}
    digicam = [a for a in actions if a.command == MavCmd.DO_DIGICAM_CONTROL]
    assert len(digicam) == shots and {a.component_id for a in digicam} == {100}
    assert all(a.result == 0 for a in actions)
    assert len(taken) >= shots + 2, "a shot per DO_DIGICAM_CONTROL, one for IMAGE_START_CAPTURE, then video"
    assert [a.command for a in actions if a.command == MavCmd.USER_1] == [MavCmd.USER_1] * 2
    commands = [a.command for a in actions]
    assert commands[-4:] == [MavCmd.IMAGE_START_CAPTURE, MavCmd.VIDEO_START_CAPTURE, MavCmd.VIDEO_STOP_CAPTURE,
                             MavCmd.IMAGE_STOP_CAPTURE]
    assert detector.switches[-2:] == [True, False], "VIDEO_START/STOP_CAPTURE switched detection on and off"
    assert detector.enabled is False
    ack_ms = np.array([a.ack_ms for a in actions])
    p95 = float(np.percentile(ack_ms, 95))
    print(f"item reached -> payload ACK over {len(ack_ms)} items: median {np.median(ack_ms):.1f} ms, p95 {p95:.1f} ms")
    assert p95 < ITEM_TO_ACK_P95_MS
