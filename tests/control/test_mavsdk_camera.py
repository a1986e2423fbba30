"""Conformance: MAVSDK 4's camera client discovers and drives our camera components via a UDP hub."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import mavsdk.asyncio as mavsdk_asyncio
import mavsdk.asyncio.plugins.camera as camera_plugin

from payload_app.control.parameters import ParameterTable, payload_parameters
from payload_app.control.server import ControlServer
from payload_app.control.settings import ControlSettings
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.report.settings import ReportSettings
from sitl.hub import UdpHub
from tests.control.harness import D, WarmingDetector, camera_payload
from tests.control.timed_capture import TimedCapture
from tests.ports import free_udp_port


async def _first_system(sdk: object, timeout_s: float) -> object:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        systems = await sdk.get_systems()  # type: ignore[attr-defined]
        if systems:
            return systems[0]
        await asyncio.sleep(0.1)
    raise TimeoutError("MAVSDK found no system")


def test_mavsdk_discovers_cameras_reads_information_and_drives_capture(tmp_path: Path) -> None:
    async def scenario() -> None:
        port = free_udp_port()
        async with UdpHub("127.0.0.1", port):
            link = MavlinkLink(LinkSettings(url=f"udpout:127.0.0.1:{port}", message_rates_hz={}), dialect=D)
            async with link:
                server, sink, capture = camera_payload(link, tmp_path)
                config = mavsdk_asyncio.Configuration.create_with_component_type(
                    mavsdk_asyncio.ComponentType.GROUND_STATION)
                async with server, sink, mavsdk_asyncio.Mavsdk(config) as sdk:
                    await sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
                    camera = camera_plugin.CameraAsync(await _first_system(sdk, 10.0))
                    deadline = time.monotonic() + 10
                    while len((cams := await camera.camera_list()).cameras) < 3:
                        assert time.monotonic() < deadline, "MAVSDK did not list three cameras"
                        await asyncio.sleep(0.2)
                    models = {c.component_id: c.model_name for c in cams.cameras}
                    assert models == {100: "RGB", 101: "Thermal LWIR", 102: "Event"}
                    assert all(c.vendor_name == "payload_app" and c.horizontal_resolution_px == 391
                               for c in cams.cameras)

                    ok = camera_plugin.CameraResult.SUCCESS
                    assert await camera.take_photo(100) == ok
                    assert await camera.start_photo_interval(100, 0.25) == ok
                    await asyncio.sleep(1.0)
                    assert await camera.stop_photo_interval(100) == ok
                    shots = capture.shots
                    await asyncio.sleep(0.4)
                    assert capture.shots == shots >= 4  # 1 single + about 4 at 4 Hz, then stopped
                    assert await camera.start_video(101) == ok and capture.capturing
                    assert await camera.stop_video(101) == ok and not capture.capturing
                    assert server.counters.handler_failures == 0 and sink.images_captured == capture.shots

    asyncio.run(scenario())


class DelayProxy:
    """A UDP relay between one ground station and the hub that delays every datagram (a radio's latency)."""

    def __init__(self, hub_port: int, delay_s: float) -> None:
        self.hub_port = hub_port
        self.delay_s = delay_s
        self.client: tuple[str, int] | None = None
        self._down: asyncio.DatagramTransport | None = None
        self._up: asyncio.DatagramTransport | None = None

    async def start(self, port: int) -> DelayProxy:
        loop = asyncio.get_running_loop()
        proxy = self

        class Down(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                proxy.client = addr
                loop.call_later(proxy.delay_s, lambda: proxy._up and proxy._up.sendto(data))

        class Up(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                client = proxy.client
                if client is not None:
                    loop.call_later(proxy.delay_s, lambda: proxy._down and proxy._down.sendto(data, client))

        self._down, _ = await loop.create_datagram_endpoint(Down, local_addr=("127.0.0.1", port))
        self._up, _ = await loop.create_datagram_endpoint(Up, remote_addr=("127.0.0.1", self.hub_port))
        return self

    def close(self) -> None:
        for transport in (self._down, self._up):
            if transport is not None:
                transport.close()


def test_mavsdk_lists_all_three_cameras_over_a_link_with_latency(tmp_path: Path) -> None:
    """All four components heartbeat at once; MAVSDK asks each camera in turn (one request in flight at a
    time), so with 150 ms each way the three CAMERA_INFORMATION exchanges take about a second."""

    async def scenario() -> None:
        port, proxy_port = free_udp_port(), free_udp_port()
        async with UdpHub("127.0.0.1", port):
            proxy = await DelayProxy(port, 0.15).start(proxy_port)
            link = MavlinkLink(LinkSettings(url=f"udpout:127.0.0.1:{port}", message_rates_hz={}), dialect=D)
            requested: list[int] = []
            link.subscribe("COMMAND_LONG", lambda m: requested.append(m.target_component)
                           if m.command == 512 and m.param1 == 259 else None)
            try:
                async with link:
                    params = ParameterTable(payload_parameters(ControlSettings(), ReportSettings()), None)
                    server = ControlServer(ControlSettings(), link, D, capture=TimedCapture(lambda i, t: None),
                                           detector=WarmingDetector(), params=params, storage_dir=tmp_path)
                    config = mavsdk_asyncio.Configuration.create_with_component_type(
                        mavsdk_asyncio.ComponentType.GROUND_STATION)
                    async with server, mavsdk_asyncio.Mavsdk(config) as sdk:
                        await sdk.add_any_connection(f"udpout://127.0.0.1:{proxy_port}")
                        camera = camera_plugin.CameraAsync(await _first_system(sdk, 10.0))
                        deadline = time.monotonic() + 15
                        while len((cams := await camera.camera_list()).cameras) < 3:
                            assert time.monotonic() < deadline, f"MAVSDK listed {cams.cameras}; asked {requested}"
                            await asyncio.sleep(0.2)
                        assert sorted(c.component_id for c in cams.cameras) == [100, 101, 102]
                        assert {100, 101, 102} <= set(requested)
                        assert server.counters.handler_failures == 0
            finally:
                proxy.close()

    asyncio.run(scenario())
