"""Replay of a recorded session or of the paper's dataset directory as three cameras.

Both are the same layout (:mod:`payload_app.sensors.frame_recorder`): ``images/*.npy`` holding
uint8 (H, W, 5) arrays already in the common plane (pair with
:func:`payload_app.sensors.calibration.identity_rig`). Each trigger takes the next array, in
file-name order (or ``frames.jsonl`` order when present); the three replay cameras split it
into RGB, thermal and event RawFrames stamped with the trigger time. Modalities a recorded
frame set lacked (``frames.jsonl`` ``modalities``) are reported as unavailable again, so a
replayed session degrades exactly where the flight did.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from payload_app.sensors.camera import CameraError, FrameUnavailable, RawFrame
from payload_app.types import Modality

_CHANNELS = {Modality.RGB: slice(0, 3), Modality.THERMAL: slice(3, 4), Modality.EVENT: slice(4, 5)}
_REMEMBERED_TRIGGERS = 32


class DatasetReplay:
    """The shared reader behind the three :class:`ReplayCamera` s of one directory."""

    def __init__(self, directory: str | Path, *, loop: bool = False) -> None:
        self.directory = Path(directory)
        images = self.directory / "images"
        if not images.is_dir():
            raise ValueError(f"replay directory {self.directory} has no images/ folder")
        self._present: dict[str, Modality] = {}
        index = self.directory / "frames.jsonl"
        if index.exists():
            self.files = []
            for lineno, line in enumerate(index.read_text(encoding="utf-8").splitlines(), start=1):
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                    self.files.append(self.directory / rec["file"])
                    self._present[rec["file"]] = Modality.parse(rec.get("modalities", ["rgb", "thermal", "event"]))
                except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                    raise ValueError(f"{index}:{lineno}: bad record: {exc}") from None
        else:
            self.files = sorted(images.glob("*.npy"))
        if not self.files:
            raise ValueError(f"replay directory {images} holds no .npy frames")
        self.loop = loop
        self._lock = threading.Lock()
        self._next = 0
        self._by_trigger: OrderedDict[int, tuple[np.ndarray | None, Modality, str]] = OrderedDict()

    @property
    def exhausted(self) -> bool:
        return not self.loop and self._next >= len(self.files)

    def cameras(self) -> list[ReplayCamera]:
        return [ReplayCamera(self, m) for m in _CHANNELS]

    def _load(self, path: Path) -> tuple[np.ndarray | None, Modality, str]:
        rel = path.relative_to(self.directory).as_posix() if path.is_relative_to(self.directory) else str(path)
        try:
            arr = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            return None, Modality.NONE, f"cannot load {path}: {exc}"
        if arr.ndim != 3 or arr.shape[2] != 5 or arr.dtype != np.uint8:
            return None, Modality.NONE, f"{path}: shape {arr.shape} dtype {arr.dtype}; expected (H, W, 5) uint8"
        return arr, self._present.get(rel, Modality.ALL), ""

    def frame_for(self, t_trigger_mono_ns: int) -> tuple[np.ndarray | None, Modality, str]:
        """The 5-channel array for this trigger (the same for all three cameras), or an error text."""
        with self._lock:
            if t_trigger_mono_ns in self._by_trigger:
                return self._by_trigger[t_trigger_mono_ns]
            if self._next >= len(self.files):
                if not self.loop:
                    return None, Modality.NONE, f"replay of {self.directory} ended after {len(self.files)} frames"
                self._next = 0
            entry = self._load(self.files[self._next])
            self._next += 1
            self._by_trigger[t_trigger_mono_ns] = entry
            while len(self._by_trigger) > _REMEMBERED_TRIGGERS:
                self._by_trigger.popitem(last=False)
            return entry


class ReplayCamera:
    """One modality of a :class:`DatasetReplay` (implements the Camera protocol)."""

    def __init__(self, replay: DatasetReplay, modality: Modality) -> None:
        self._replay = replay
        self.modality = modality
        self.name = f"replay-{modality.names()[0]}"
        self._seq = 0

    def open(self) -> None:
        self._seq = 0

    def close(self) -> None:
        pass

    def read(self, t_trigger_mono_ns: int) -> RawFrame:
        arr, present, error = self._replay.frame_for(t_trigger_mono_ns)
        if arr is None:
            raise CameraError(error)
        if self.modality not in present:
            raise FrameUnavailable(f"{self.name}: modality absent in the recorded frame set")
        image = arr[:, :, _CHANNELS[self.modality]]
        if self.modality != Modality.RGB:
            image = image[:, :, 0]
        frame = RawFrame(self.modality, t_trigger_mono_ns, np.ascontiguousarray(image), self._seq)
        self._seq += 1
        return frame
