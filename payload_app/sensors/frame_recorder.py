"""Recording frame sets in the paper's dataset layout, with time stamps and poses.

A session directory gets::

    images/frame_NNNNN.npy   uint8 (301, 391, 5), RGB 0-2, thermal 3, event 4 (NNNNN = frame-set seq)
    labels/                  empty (for annotation tools; the dataset reader expects it)
    frames.jsonl             one JSON object per frame set, in order:
        {"file", "seq", "t_mono_ns", "t_boot_ms", "t_unix_s", "modalities": [...],
         "state": {"lat_deg", "lon_deg", "alt_amsl_m", "alt_rel_home_m", "vel_ned_m_s",
                   "q_ned_frd", "t_boot_ms", "stale"} | null}

``state`` is the vehicle state interpolated at the frame set's own time (``FrameSet.state``).
Writing happens on a writer thread behind a bounded queue (full: the frame set is dropped
and counted). Before every write the free space is checked; below ``min_free_mb`` (or on any
``OSError``) recording stops for good, the reason is kept in :attr:`FrameRecorder.status`, and the
service carries on.
"""

from __future__ import annotations

import json
import logging
import queue
import shutil
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from payload_app.sensors.settings import RecordSettings
from payload_app.types import FrameSet, VehicleState

log = logging.getLogger(__name__)


def free_bytes(path: Path) -> int:
    """Free space available to this process on the file system holding ``path``."""
    return int(shutil.disk_usage(path).free)


def state_record(state: VehicleState | None) -> dict[str, Any] | None:
    if state is None:
        return None
    return {
        "t_boot_ms": state.t_boot_ms,
        "lat_deg": state.lat_deg,
        "lon_deg": state.lon_deg,
        "alt_amsl_m": state.alt_amsl_m,
        "alt_rel_home_m": state.alt_rel_home_m,
        "vel_ned_m_s": list(state.vel_ned_m_s),
        "q_ned_frd": list(state.q_ned_frd),
        "stale": state.stale,
    }


def frame_record(fs: FrameSet, file: str) -> dict[str, Any]:
    return {
        "file": file,
        "seq": fs.seq,
        "t_mono_ns": fs.t_mono_ns,
        "t_boot_ms": fs.t_boot_ms,
        "t_unix_s": fs.t_unix_s,
        "modalities": fs.modalities.names(),
        "state": state_record(fs.state),
    }


@dataclass(frozen=True)
class FrameRecorderStatus:
    recording: bool
    directory: str
    written: int
    dropped: int
    stopped_reason: str | None


class FrameRecorder:
    """Writes frame sets into ``directory`` (see module doc). ``free_space`` is injectable for tests."""

    def __init__(
        self,
        settings: RecordSettings,
        directory: str | Path,
        *,
        free_space: Callable[[Path], int] = free_bytes,
    ) -> None:
        self._s = settings
        self.directory = Path(directory)
        self._free_space = free_space
        self._queue: queue.Queue[FrameSet | None] = queue.Queue(maxsize=settings.queue_frames)
        self._thread: threading.Thread | None = None
        self._index: IO[str] | None = None
        self._written = self._dropped = 0
        self._stopped_reason: str | None = None
        self._lock = threading.Lock()

    @property
    def status(self) -> FrameRecorderStatus:
        with self._lock:
            recording = self._thread is not None and self._stopped_reason is None
            return FrameRecorderStatus(recording, str(self.directory), self._written, self._dropped,
                                       self._stopped_reason)

    def _stop_recording(self, reason: str) -> None:
        with self._lock:
            if self._stopped_reason is None:
                self._stopped_reason = reason
                log.error("recording stopped: %s", reason)

    def start(self) -> None:
        try:
            (self.directory / "images").mkdir(parents=True, exist_ok=True)
            (self.directory / "labels").mkdir(exist_ok=True)
            self._index = open(self.directory / "frames.jsonl", "a", encoding="utf-8")  # noqa: SIM115
        except OSError as exc:
            self._stop_recording(f"cannot create {self.directory}: {exc}")
            return
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def submit(self, fs: FrameSet) -> bool:
        """Queue a frame set for writing (never blocks); False when dropped or not recording."""
        if self._thread is None or self._stopped_reason is not None:
            return False
        try:
            self._queue.put_nowait(fs)
        except queue.Full:
            with self._lock:
                self._dropped += 1
            return False
        return True

    def close(self) -> None:
        """Write what is queued, then stop the writer thread."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        if self._index is not None:
            self._index.close()
            self._index = None

    def _write(self, fs: FrameSet) -> None:
        free_mb = self._free_space(self.directory) / 1e6
        if free_mb < self._s.min_free_mb:
            self._stop_recording(f"free space {free_mb:.0f} MB is below min_free_mb {self._s.min_free_mb:.0f} MB")
            return
        name = f"images/frame_{fs.seq:05d}.npy"
        np.save(self.directory / name, np.ascontiguousarray(fs.image, np.uint8))
        assert self._index is not None
        self._index.write(json.dumps(frame_record(fs, name)) + "\n")
        self._index.flush()
        with self._lock:
            self._written += 1

    def _run(self) -> None:
        while True:
            fs = self._queue.get()
            if fs is None:
                return
            if self._stopped_reason is not None:
                continue  # drain without writing
            try:
                self._write(fs)
            except OSError as exc:
                self._stop_recording(f"write failed: {exc}")
