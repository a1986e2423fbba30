"""The payload's parameters: definitions, validation, persistence and change listeners.

All values are REAL32 on the wire (MAVSDK mis-reads integer parameters sent as floats), so the
table stores floats; integer-valued parameters are checked to be whole numbers. Values set by a
ground station persist in a JSON file in the state directory (atomic write) and win over the
configured defaults at the next start.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from payload_app.atomic_file import write_json_atomic
from payload_app.control.settings import ControlSettings
from payload_app.report.settings import ReportSettings

log = logging.getLogger(__name__)

_NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


class ParameterError(ValueError):
    """A parameter set was refused; the message names the parameter, the value and what is allowed."""


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter: MAVLink id (<= 16 characters), default and allowed closed range."""

    name: str
    default: float
    min_value: float
    max_value: float
    integer: bool = False
    description: str = ""

    def __post_init__(self) -> None:
        if not _NAME_RE.match(self.name):
            raise ValueError(f"parameter name {self.name!r}: 1-16 characters A-Z, 0-9, _ starting with a letter")
        if not self.min_value <= self.max_value:
            raise ValueError(f"parameter {self.name}: min {self.min_value} > max {self.max_value}")
        self.check(self.default)

    def check(self, value: float) -> float:
        """Return ``value`` as float if allowed, else raise :class:`ParameterError`."""
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ParameterError(f"{self.name} = {value!r}: must be a finite number in "
                                 f"[{self.min_value:g}, {self.max_value:g}]")
        if not self.min_value <= value <= self.max_value:
            raise ParameterError(f"{self.name} = {value:g}: out of range [{self.min_value:g}, {self.max_value:g}]")
        if self.integer and value != round(value):
            raise ParameterError(f"{self.name} = {value:g}: must be a whole number")
        return float(value)


def payload_parameters(control: ControlSettings, report: ReportSettings) -> tuple[ParameterSpec, ...]:
    """The payload's parameter set, defaults taken from the configuration."""
    return (
        ParameterSpec("DET_ENABLE", float(control.detection_enabled_at_start), 0, 1, True,
                      "Detection on (1) or off (0)"),
        ParameterSpec("DET_MIN_CONF", control.min_confidence, 0.0, 1.0, False,
                      "Minimum detection confidence reported and tracked"),
        ParameterSpec("TRK_CONFIRM_HITS", float(control.track_confirm_hits), 1, 50, True,
                      "Detections before a track is confirmed and reported"),
        ParameterSpec("RPT_RATE_HZ", report.report_rate_hz, 0.1, 50.0, False,
                      "Per-track report rate (Hz)"),
        ParameterSpec("ADSB_MIRROR", float(control.adsb_mirror_at_start or report.adsb_mirror_enabled), 0, 1, True,
                      "Mirror tracks as simulated ADSB_VEHICLE on the GCS-only endpoint"),
    )


ChangeListener = Callable[[str, float], None]


class ParameterTable:
    """Current values of a fixed parameter set, persisted to ``path`` (None: not persisted).

    Not thread-safe: use from the asyncio loop.
    """

    def __init__(self, specs: Sequence[ParameterSpec], path: Path | None = None) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate parameter names in {names}")
        self._specs = {s.name: s for s in specs}
        self._order = names
        self._values = {s.name: float(s.default) for s in specs}
        self._listeners: list[ChangeListener] = []
        self.path = path
        if path is not None:
            self._load(path)

    def _load(self, path: Path) -> None:
        try:
            stored = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            log.warning("parameters file %s unreadable (%s); using defaults", path, exc)
            return
        if not isinstance(stored, dict):
            log.warning("parameters file %s: not a JSON object; using defaults", path)
            return
        for name, value in stored.items():
            spec = self._specs.get(name)
            if spec is None:
                log.warning("parameters file %s: unknown parameter %r ignored", path, name)
                continue
            try:
                self._values[name] = spec.check(value)
            except ParameterError as exc:
                log.warning("parameters file %s: %s; default kept", path, exc)

    def __len__(self) -> int:
        return len(self._order)

    def __iter__(self) -> Iterator[tuple[str, float]]:
        return ((name, self._values[name]) for name in self._order)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    @property
    def names(self) -> list[str]:
        return list(self._order)

    def spec(self, name: str) -> ParameterSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise ParameterError(f"unknown parameter {name!r}; known: {', '.join(self._order)}") from None

    def index(self, name: str) -> int:
        self.spec(name)
        return self._order.index(name)

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._order):
            raise ParameterError(f"parameter index {index}: allowed 0..{len(self._order) - 1}")
        return self._order[index]

    def get(self, name: str) -> float:
        self.spec(name)
        return self._values[name]

    def set(self, name: str, value: float) -> float:
        """Validate, store, persist and announce ``value``; returns the stored value.

        Raises :class:`ParameterError` (unknown name, non-finite, out of range, not whole) and leaves
        the current value unchanged. Setting the current value again is a no-op.
        """
        new = self.spec(name).check(value)
        if new == self._values[name]:
            return new
        self._values[name] = new
        self._persist()
        for listener in list(self._listeners):
            try:
                listener(name, new)
            except Exception:  # a listener bug must not break the parameter protocol
                log.exception("parameter listener failed for %s = %g", name, new)
        return new

    def on_change(self, listener: ChangeListener) -> Callable[[], None]:
        """Call ``listener(name, value)`` after every change; returns the unsubscribe function."""
        self._listeners.append(listener)
        return lambda: self._listeners.remove(listener) if listener in self._listeners else None

    def _persist(self) -> None:
        if self.path is None:
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(self.path, dict(self._values))
        except OSError as exc:  # keep flying with the value in memory
            log.error("cannot persist parameters to %s: %s", self.path, exc)
