"""ONBOARD_COMPUTER_STATUS and health warnings, received by a real pymavlink ground station."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from payload_app.companion.probe import CompanionSnapshot, StorageUse, ThermalZone, read_thermal_zones
from payload_app.companion.settings import CompanionSettings
from payload_app.companion.status import (
    INT8_UNKNOWN,
    UINT8_UNKNOWN,
    UINT32_UNKNOWN,
    CompanionReporter,
    HealthWarnings,
    encode_status,
)
from payload_app.control.statustext import SEVERITY_WARNING, StatusTextOutbox
from payload_app.mavlink.dialect import load_dialect
from payload_app.mavlink.link import MavlinkLink
from payload_app.mavlink.settings import LinkSettings


def _zone(root: Path, i: int, name: str, milli_c: int | None, passive_milli_c: int | None = None) -> None:
    z = root / f"thermal_zone{i}"
    z.mkdir(parents=True)
    (z / "type").write_text(name + "\n")
    if milli_c is not None:
        (z / "temp").write_text(f"{milli_c}\n")
    if passive_milli_c is not None:
        (z / "trip_point_0_type").write_text("passive\n")
        (z / "trip_point_0_temp").write_text(f"{passive_milli_c}\n")
        (z / "trip_point_1_type").write_text("critical\n")
        (z / "trip_point_1_temp").write_text("105000\n")


def _jetson_sysfs(tmp_path: Path) -> tuple[Path, Path]:
    """A Jetson-like sysfs: CPU zone 91 C (passive trip 95 C), board 45 C, one zone without a sensor."""
    root = tmp_path / "thermal"
    _zone(root, 0, "CPU-therm", 91_000, 95_000)
    _zone(root, 1, "GPU-therm", 60_500)
    _zone(root, 2, "Tboard_tegra", 45_000)
    _zone(root, 10, "PMIC-Die", None)  # sensor absent: reading temp fails
    gpu = tmp_path / "gpu.0" / "load"
    gpu.parent.mkdir()
    gpu.write_text("473\n")  # per mille
    return root, gpu


def test_thermal_zones_are_read_with_their_passive_trip(tmp_path: Path) -> None:
    root, _ = _jetson_sysfs(tmp_path)
    zones = read_thermal_zones(root)
    assert [z.name for z in zones] == ["CPU-therm", "GPU-therm", "Tboard_tegra"]
    assert zones[0] == ThermalZone("CPU-therm", 91.0, 95.0)
    assert read_thermal_zones(tmp_path / "absent") == ()


def test_missing_sensors_are_sent_as_the_spec_unknown_values() -> None:
    dialect = load_dialect("payload_app")
    snap = CompanionSnapshot(1234, (12.4,), (), None, (), None, None, None)
    msg = encode_status(dialect, snap, computer_type=6, time_usec=1, link_type=10, link_tx_kib_s=None,
                        link_rx_kib_s=2.0)
    decoded = dialect.MAVLink(None).decode(bytearray(msg.pack(dialect.MAVLink(None, 1, 191))))
    assert decoded.cpu_cores == [12] + [UINT8_UNKNOWN] * 7
    assert decoded.cpu_combined == [UINT8_UNKNOWN] * 10
    assert decoded.gpu_cores == [UINT8_UNKNOWN] * 4
    assert decoded.temperature_board == INT8_UNKNOWN and decoded.temperature_core == [INT8_UNKNOWN] * 8
    assert decoded.ram_usage == UINT32_UNKNOWN and decoded.storage_total == [UINT32_UNKNOWN] * 4
    assert decoded.link_tx_rate[0] == UINT32_UNKNOWN and decoded.link_rx_rate[0] == 2


def test_warnings_fire_on_low_storage_and_near_trip_and_are_rate_limited() -> None:
    now = [0.0]
    warn = HealthWarnings(CompanionSettings(warn_repeat_s=60.0, storage_warn_free_mib=500.0), clock=lambda: now[0])
    cool = (ThermalZone("CPU-therm", 50.0, 95.0),)
    hot = (ThermalZone("CPU-therm", 91.0, 95.0),)  # within the 5 C margin of its passive trip
    full = StorageUse("/var/lib/payload", 9_800.0, 10_000.0, 200.0)
    roomy = StorageUse("/var/lib/payload", 1_000.0, 10_000.0, 9_000.0)

    def snap(zones: tuple[ThermalZone, ...], storage: StorageUse) -> CompanionSnapshot:
        return CompanionSnapshot(0, (), (), None, zones, None, None, storage)

    assert warn.check(snap(cool, roomy)) == []
    first = warn.check(snap(hot, full))
    assert len(first) == 2 and "storage low" in first[0] and "CPU-therm 91C" in first[1]
    now[0] = 30.0
    assert warn.check(snap(hot, full)) == []  # still true, but repeated only every 60 s
    now[0] = 61.0
    assert len(warn.check(snap(hot, full))) == 2
    now[0] = 62.0
    assert warn.check(snap(cool, roomy)) == []
    assert len(warn.check(snap(hot, roomy))) == 1  # cleared, then back: warns at once


def test_a_ground_station_receives_status_and_warnings_from_component_191(
    tmp_path: Path, free_udp_port: Callable[[], int]
) -> None:
    root, gpu = _jetson_sysfs(tmp_path)
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common", source_system=255)
    settings = CompanionSettings(thermal_root=str(root), gpu_load_files=(str(tmp_path / "nope"), str(gpu)),
                                 storage_warn_free_fraction=0.999999)  # any real disk is "low"
    dialect = load_dialect("payload_app")

    def receive(n_status: int, n_text: int, timeout_s: float) -> tuple[list[Any], list[Any], float]:
        statuses: list[Any] = []
        texts: list[Any] = []
        t_first = t_last = 0.0
        deadline = time.monotonic() + timeout_s
        while (len(statuses) < n_status or len(texts) < n_text) and time.monotonic() < deadline:
            msg = gcs.recv_match(type=["ONBOARD_COMPUTER_STATUS", "STATUSTEXT"], blocking=True, timeout=0.2)
            if msg is None or msg.get_srcComponent() != 191:
                continue
            if msg.get_type() == "STATUSTEXT":
                texts.append(msg)
            elif len(statuses) < n_status:
                statuses.append(msg)
                t_last = time.monotonic()
                t_first = t_first or t_last
        return statuses, texts, t_last - t_first

    async def main() -> tuple[list[Any], list[Any], float]:
        link_settings = LinkSettings(url=f"udpout:127.0.0.1:{port}", heartbeat_hz=5.0, message_rates_hz={})
        async with MavlinkLink(link_settings, dialect=dialect) as link:
            outbox = StatusTextOutbox(link, dialect, component_id=191)

            def link_bytes() -> tuple[int, int]:
                h = link.health()
                return h.tx_bytes, h.rx_bytes

            reporter = CompanionReporter(settings, link, dialect, component_id=191, storage_dir=tmp_path,
                                         post_warning=lambda t: outbox.post(t, SEVERITY_WARNING),
                                         link_bytes=link_bytes)

            async def pump() -> None:
                while True:
                    outbox.pump()
                    await asyncio.sleep(0.1)

            pumper = asyncio.create_task(pump())
            async with reporter:
                got = await asyncio.to_thread(receive, 3, 2, 10.0)
            pumper.cancel()
            return got

    try:
        statuses, texts, elapsed = asyncio.run(main())
    finally:
        gcs.close()
    assert len(statuses) == 3
    assert 1.5 < elapsed < 3.5  # 1 Hz: the third arrives about 2 s after the first
    last = statuses[-1]
    assert last.type == 6 and last.uptime > 0
    assert last.temperature_board == 45 and last.temperature_core[:2] == [91, INT8_UNKNOWN]
    assert last.gpu_cores[0] == 47 and last.gpu_combined[0] == 47
    assert 0 <= last.cpu_cores[0] <= 100 and any(v != UINT8_UNKNOWN for v in last.cpu_combined)
    assert 0 < last.ram_usage < last.ram_total < UINT32_UNKNOWN
    assert 0 < last.storage_usage[0] < last.storage_total[0] < UINT32_UNKNOWN
    assert last.link_type[0] == 10 and last.link_tx_rate[0] < UINT32_UNKNOWN  # a rate once two readings exist
    joined = " | ".join(t.text for t in texts)
    assert "storage low" in joined and "near throttling: CPU-therm 91C" in joined
    assert all(t.severity == SEVERITY_WARNING for t in texts)
