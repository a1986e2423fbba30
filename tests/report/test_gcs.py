"""Ground tool: every report type decoded over real UDP; GeoJSON, PNG map, live table, CLI."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings
from payload_app.report.adsb_mirror import AdsbMirror
from payload_app.report.encoders import GroundPoint
from payload_app.report.gcs import GroundTool
from payload_app.report.received import ReceivedReport
from payload_app.report.settings import ReportSettings
from payload_app.report.sink import ReportSink
from payload_app.report.store import SessionStore, read_rows
from tests.ports import free_udp_port
from tests.report.factories import LAT0_DEG, make_frame_set, make_track
from tests.report.rig import D, report_rig


def test_ground_tool_receives_and_decodes_every_report_type(tmp_path: Path) -> None:
    mirror_port = free_udp_port()
    settings = ReportSettings(primary_track_rate_hz=5.0, fov_status_rate_hz=5.0, adsb_mirror_enabled=True,
                              adsb_mirror_url=f"udpout:127.0.0.1:{mirror_port}")

    async def scenario() -> None:
        store = SessionStore(settings, tmp_path / "session").open()
        async with GroundTool(f"udpin:127.0.0.1:{mirror_port}", dialect=D) as map_gcs:
            mirror_link = MavlinkLink(LinkSettings(url=settings.adsb_mirror_url or "", message_rates_hz={},
                                                   camera_component_ids=()), dialect=D)
            async with mirror_link:
                mirror = AdsbMirror(settings, mirror_link, D, autopilot_url="udpout:127.0.0.1:14550")
                async with report_rig(settings, store=store, mirror=mirror) as rig:
                    for k in range(6):
                        rig.sink.on_frame_set(make_frame_set(k), image_centre=GroundPoint(LAT0_DEG, 8.5456, 488.0))
                        tracks = [make_track(1, north_m=5.0 * k), make_track(2, east_m=3.0 * k),
                                  make_track(3, state="tentative")]
                        if k >= 3:
                            tracks[0] = make_track(1, state="coasting", north_m=5.0 * k)
                        if k == 5:
                            tracks[1] = make_track(2, state="lost")
                        rig.sink.on_tracks(tracks, t_unix_s=1_765_000_000.0 + k)
                        await asyncio.sleep(0.25)
                    await asyncio.sleep(0.3)
                    gcs = rig.gcs
                    counts = gcs.message_counts
                    assert counts["CAMERA_IMAGE_CAPTURED"] == 6 and counts["CAMERA_FOV_STATUS"] >= 3
                    assert counts["CAMERA_TRACKING_GEO_STATUS"] >= 3 and counts["CAMERA_TRACKING_IMAGE_STATUS"] >= 3
                    assert counts["ADSB_VEHICLE"] == 0  # never on the autopilot path
                    states = [(r.track_id, r.state) for r in gcs.reports if r.msg_type == "PAYLOAD_TRACK_REPORT"]
                    assert (1, "new") in states and (1, "coasting") in states and (2, "lost") in states
                    assert all(tid != 3 for tid, _ in states)  # tentative tracks are not reported
                    assert set(gcs.vehicles()) == {1}  # 2 was lost
                    geo = [r for r in gcs.reports if r.msg_type == "CAMERA_TRACKING_GEO_STATUS"]
                    assert geo[0].lat_deg == pytest.approx(LAT0_DEG, abs=1e-3) and geo[-1].state == "coasting"
                    images = [r for r in gcs.reports if r.msg_type == "CAMERA_IMAGE_CAPTURED"]
                    assert [r.state for r in images] == [f"image {k}" for k in range(6)]
                    assert images[0].alt_amsl_m == pytest.approx(588.0)
                    assert gcs.message_counts["CAMERA_FOV_STATUS"] >= 1
                    table = gcs.table()
                    assert "h_acc_m" in table.splitlines()[0] and any(ln.split()[0] == "1" for ln in table.splitlines())
                    gcs.write_geojson(tmp_path / "reports.geojson")
                    gcs.write_map(tmp_path / "map.png")
                await map_gcs.wait_for("ADSB_VEHICLE", 2)
                adsb = [r for r in map_gcs.reports if r.msg_type == "ADSB_VEHICLE"]
                assert {r.track_id for r in adsb} <= {0xF00001, 0xF00002}
        store.close()
        assert len(read_rows(tmp_path / "session", "reports")) == sum(rig.sink.sent.values())

    asyncio.run(scenario())
    doc = json.loads((tmp_path / "reports.geojson").read_text())
    props = [f["properties"] for f in doc["features"]]
    assert props and all({"track_id", "t_unix_s", "h_acc_m"} <= set(p) for p in props)
    track_props = [p for p in props if p["msg_type"] == "PAYLOAD_TRACK_REPORT"]
    assert track_props[0]["t_unix_s"] == pytest.approx(1_765_000_000.0)
    assert math.isclose(track_props[0]["h_acc_m"], 2.0329, rel_tol=1e-3)
    assert (tmp_path / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow  # a subprocess importing the whole CLI (torch): ~15 s on 2 shared cores
def test_gcs_cli_writes_geojson_and_map(tmp_path: Path) -> None:
    port = free_udp_port()
    gj, png = tmp_path / "reports.geojson", tmp_path / "tracks.png"
    proc = subprocess.Popen(
        [sys.executable, "-m", "payload_app", "gcs", "--listen", f"udpin:127.0.0.1:{port}", "--duration", "4",
         "--geojson", str(gj), "--map", str(png), "--refresh", "0.5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )

    async def send() -> None:
        link = MavlinkLink(LinkSettings(url=f"udpout:127.0.0.1:{port}", message_rates_hz={}), dialect=D)
        async with link:
            sink = ReportSink(ReportSettings(report_rate_hz=10.0), link, D)
            t0 = time.monotonic()
            k = 0
            while time.monotonic() - t0 < 2.0:
                sink.on_tracks([make_track(5, north_m=2.0 * k), make_track(6, east_m=2.0 * k)], t_unix_s=time.time())
                k += 1
                await asyncio.sleep(0.1)

    assert proc.stdout is not None
    first = proc.stdout.readline()  # the first table: the tool is listening
    asyncio.run(send())
    out, err = proc.communicate(timeout=30)
    out = first + out
    assert proc.returncode == 0, err
    assert "reports" in out and "lat_deg" in out
    features = json.loads(gj.read_text())["features"]
    track_ids = {f["properties"]["track_id"] for f in features if f["properties"]["msg_type"] == "PAYLOAD_TRACK_REPORT"}
    assert track_ids == {5, 6}
    assert png.stat().st_size > 1000


def test_gcs_cli_refuses_bad_arguments() -> None:
    from tests.report.cli_runner import run_cli as main

    assert main(["gcs", "--listen", "carrier-pigeon:1", "--duration", "1"]) == 2
    assert main(["gcs", "--listen", "udpin:127.0.0.1:14999", "--duration", "0"]) == 2
    assert main(["gcs", "--listen", "udpin:127.0.0.1:14999", "--max-age", "-1"]) == 2
    assert main(["gcs", "--listen", "udpin:127.0.0.1:14999", "--roads", "/nonexistent/roads.geojson"]) == 2


def _unknown_id_frame(msg_id: int, seq: int) -> bytes:
    """A MAVLink 2 frame with an id outside the dialect (pymavlink returns it before any CRC check)."""
    payload = bytes([seq & 0xFF, 1, 2, 3])
    header = bytes([0xFD, len(payload), 0, 0, seq & 0xFF, 42, 1]) + msg_id.to_bytes(3, "little")
    return header + payload + b"\x00\x00"


def test_ground_tool_counts_unknown_ids_in_one_bucket() -> None:
    port = free_udp_port()
    n_frames = 20_000

    async def scenario() -> tuple[dict[str, int], int]:
        async with GroundTool(f"udpin:127.0.0.1:{port}", dialect=D) as gcs:
            loop = asyncio.get_running_loop()
            transport, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol,
                                                               remote_addr=("127.0.0.1", port))
            try:
                for start in range(0, n_frames, 100):  # 200 datagrams of 100 frames, distinct ids
                    transport.sendto(b"".join(_unknown_id_frame(0x100000 + i, i) for i in range(start, start + 100)))
                    await asyncio.sleep(0.002)
                await gcs.wait_for("UNKNOWN", n_frames, timeout_s=20)
            finally:
                transport.close()
            return dict(gcs.message_counts), len(gcs.message_counts)

    counts, n_keys = asyncio.run(scenario())
    assert counts.get("UNKNOWN") == n_frames, counts
    assert n_keys == 1  # was 20,001 keys: one per made-up id


def test_ground_tool_strips_control_characters_from_statustext() -> None:
    port = free_udp_port()
    hostile = b"\x1b[2J\x1b]0;owned\x07GPS\r\nlost\x7f\x9b31m"  # clear, set title, bell, CR/LF, DEL, 8-bit CSI

    async def scenario() -> tuple[list[str], str]:
        async with GroundTool(f"udpin:127.0.0.1:{port}", dialect=D) as gcs:
            mav = D.MAVLink(None, 1, 191)
            loop = asyncio.get_running_loop()
            transport, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol,
                                                               remote_addr=("127.0.0.1", port))
            try:
                for i in range(3):
                    transport.sendto(bytes(D.MAVLink_statustext_message(4, hostile, i, 0).pack(mav)))
                assert await gcs.wait_for("STATUSTEXT", 3)
            finally:
                transport.close()
            return list(gcs.statustexts), gcs.table()

    texts, table = asyncio.run(scenario())
    assert texts[-1].startswith("?[2J?]0;owned?GPS??lost?"), texts  # every control character replaced
    assert all(c.isprintable() for text in texts for c in text), texts
    assert all(c.isprintable() for line in table.splitlines() for c in line), repr(table)
    assert f"last STATUSTEXT: {texts[-1]}" in table



def _report(track_id: int, t_rx: float, state: str, north_m: float, east_m: float = 0.0) -> ReceivedReport:
    return ReceivedReport(msg_type="PAYLOAD_TRACK_REPORT", track_id=track_id, t_unix_s=t_rx, t_rx_unix_s=t_rx,
                          lat_deg=LAT0_DEG + north_m / 111_195.0, lon_deg=8.5456 + east_m / 75_000.0,
                          alt_amsl_m=488.0, h_acc_m=2.0, vel_n_m_s=1.0, vel_e_m_s=0.0, state=state,
                          confidence=0.9, class_id=1, system_id=1, component_id=191)


def test_table_and_map_age_tracks_out_and_draw_coasting_apart(tmp_path: Path) -> None:
    from payload_app.report.track_map import _runs, read_road_lines

    t0 = 1_765_000_000.0
    gcs = GroundTool("udpin:127.0.0.1:14998", max_age_s=10.0)
    gcs.reports += [_report(1, t0 + k, "updated" if k < 5 else "coasting", 2.0 * k) for k in range(8)]
    gcs.reports += [_report(2, t0 + k, "updated", 50.0, 3.0 * k) for k in range(20)]
    assert set(gcs.vehicles(now_unix_s=t0 + 17.0)) == {1, 2}  # track 1 last heard at t0 + 7
    assert set(gcs.vehicles(now_unix_s=t0 + 18.0)) == {2}  # 11 s of silence: aged out
    table = gcs.table(now_unix_s=t0 + 18.0)
    assert [ln.split()[0] for ln in table.splitlines()[1:-1]] == ["2"]
    assert set(GroundTool("udpin:127.0.0.1:14998", max_age_s=None).vehicles(now_unix_s=t0 + 1e6)) == set()
    # Observed runs solid, coasting runs dashed, joined at the last observed report.
    assert _runs(["new", "updated", "coasting", "coasting", "updated"]) == [(0, 3, False), (1, 4, True), (4, 5, False)]
    roads = tmp_path / "roads.geojson"
    roads.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {"type": "LineString",
                                                           "coordinates": [[8.5450, LAT0_DEG], [8.5470, LAT0_DEG]]}},
        {"type": "Feature", "properties": {}, "geometry": {"type": "MultiLineString", "coordinates": [
            [[8.5456, LAT0_DEG - 0.001], [8.5456, LAT0_DEG + 0.001]]]}}]}))
    assert len(read_road_lines(roads)) == 2
    gcs.write_map(tmp_path / "map.png", roads=roads, now_unix_s=t0 + 18.0)
    assert (tmp_path / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "bad.geojson").write_text("{oops")
    with pytest.raises(ValueError, match=r"bad\.geojson"):
        gcs.write_map(tmp_path / "map2.png", roads=tmp_path / "bad.geojson")
    with pytest.raises(ValueError, match="max_age_s"):
        GroundTool("udpin:127.0.0.1:14998", max_age_s=0.0)
