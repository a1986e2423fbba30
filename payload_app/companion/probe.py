"""Reading the companion computer's health: CPU, GPU, temperatures, RAM, storage (Linux).

CPU and RAM come from ``psutil``; temperatures from the kernel's thermal zones
(``<thermal_root>/thermal_zone*/{type,temp,trip_point_*_{type,temp}}``, millidegrees C), which on
a Jetson are its own CPU/GPU/SoC/board sensors (no tegrastats needed); GPU load from the Jetson
sysfs ``load`` file (per mille). Anything absent is ``None`` (the message's "unknown").
"""

from __future__ import annotations

import re
import shutil
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import psutil

_CORE_ZONE = re.compile(r"cpu|x86_pkg|core|tj", re.IGNORECASE)
_BOARD_ZONE = re.compile(r"board|acpitz|soc|ao-therm|aux|pch|tdiode", re.IGNORECASE)


@dataclass(frozen=True)
class ThermalZone:
    """One thermal zone: its ``type`` name, temperature and passive (throttling) trip, in deg C."""

    name: str
    temp_c: float
    passive_trip_c: float | None = None


@dataclass(frozen=True)
class StorageUse:
    """The file system holding a directory, in MiB."""

    path: str
    used_mib: float
    total_mib: float
    free_mib: float


@dataclass(frozen=True)
class CompanionSnapshot:
    """One reading. Loads in percent (0-100), temperatures in deg C, sizes in MiB; None: unknown."""

    uptime_ms: int
    cpu_cores_pct: tuple[float, ...]
    cpu_combined_pct: tuple[float, ...]
    """The newest 100 ms slices of total CPU load, oldest first (at most 10)."""
    gpu_pct: float | None
    zones: tuple[ThermalZone, ...]
    ram_used_mib: float | None
    ram_total_mib: float | None
    storage: StorageUse | None

    @property
    def core_temps_c(self) -> tuple[float, ...]:
        return tuple(z.temp_c for z in self.zones if _CORE_ZONE.search(z.name))

    @property
    def board_temp_c(self) -> float | None:
        board = [z.temp_c for z in self.zones if _BOARD_ZONE.search(z.name)]
        if board:
            return board[0]
        others = [z.temp_c for z in self.zones if not _CORE_ZONE.search(z.name)]
        return others[0] if others else None


def _read_float(path: Path) -> float | None:
    try:
        return float(path.read_text().strip())
    except (OSError, ValueError):
        return None


def read_thermal_zones(root: str | Path) -> tuple[ThermalZone, ...]:
    """Every readable zone under ``root`` (e.g. ``/sys/class/thermal``); a missing root gives ()."""
    zones: list[ThermalZone] = []
    base = Path(root)
    try:
        entries = sorted(base.glob("thermal_zone*"), key=lambda p: int(re.sub(r"\D", "", p.name) or 0))
    except OSError:
        return ()
    for zone in entries:
        milli = _read_float(zone / "temp")
        if milli is None:
            continue  # a zone whose sensor is off or absent reads as an I/O error
        try:
            name = (zone / "type").read_text().strip()
        except OSError:
            name = zone.name
        passive = None
        for trip_type in zone.glob("trip_point_*_type"):
            try:
                kind = trip_type.read_text().strip()
            except OSError:
                continue
            trip = _read_float(trip_type.with_name(trip_type.name.replace("_type", "_temp")))
            if kind == "passive" and trip is not None and trip > 0:
                passive = trip / 1000.0 if passive is None else min(passive, trip / 1000.0)
        zones.append(ThermalZone(name, milli / 1000.0, passive))
    return tuple(zones)


def read_gpu_load_pct(files: Sequence[str]) -> float | None:
    """GPU load in percent from the first readable Jetson ``load`` file (per mille), else None."""
    for name in files:
        value = _read_float(Path(name))
        if value is not None:
            return max(0.0, min(100.0, value / 10.0))
    return None


def read_storage(path: str | Path) -> StorageUse | None:
    """Use of the file system holding ``path`` (its nearest existing parent), None if unreadable."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        usage = shutil.disk_usage(p)
    except OSError:
        return None
    mib = 1024.0 * 1024.0
    return StorageUse(str(path), usage.used / mib, usage.total / mib, usage.free / mib)


class CompanionProbe:
    """Samples CPU load every ~100 ms (:meth:`tick`) and assembles a :class:`CompanionSnapshot`."""

    def __init__(self, *, thermal_root: str | Path, gpu_load_files: Sequence[str], storage_dir: str | Path) -> None:
        self.thermal_root = thermal_root
        self.gpu_load_files = tuple(gpu_load_files)
        self.storage_dir = storage_dir
        self._combined: deque[float] = deque(maxlen=10)
        psutil.cpu_percent(percpu=True)  # start the per-core interval
        psutil.cpu_percent()  # and the 100 ms slices

    def tick(self) -> None:
        """Record one 100 ms slice of total CPU load (call at 10 Hz)."""
        self._combined.append(float(psutil.cpu_percent()))

    def snapshot(self) -> CompanionSnapshot:
        try:
            vm = psutil.virtual_memory()
            ram_used, ram_total = (vm.total - vm.available) / 2**20, vm.total / 2**20
        except (OSError, RuntimeError):
            ram_used = ram_total = None
        try:
            uptime_ms = int((time.time() - psutil.boot_time()) * 1000)
        except (OSError, RuntimeError):
            uptime_ms = int(time.monotonic() * 1000)
        return CompanionSnapshot(
            uptime_ms=max(0, uptime_ms),
            cpu_cores_pct=tuple(float(v) for v in psutil.cpu_percent(percpu=True)),
            cpu_combined_pct=tuple(self._combined),
            gpu_pct=read_gpu_load_pct(self.gpu_load_files),
            zones=read_thermal_zones(self.thermal_root),
            ram_used_mib=ram_used,
            ram_total_mib=ram_total,
            storage=read_storage(self.storage_dir),
        )
