"""The payload's parameters: definitions, validation, persistence and change listeners.

All values are REAL32 on the wire (MAVSDK mis-reads integer parameters sent as floats), so the
table stores floats; integer-valued parameters are checked to be whole numbers. Each default
comes from the configuration section that owns the value (:func:`payload_parameters`). Values
set by a ground station persist in a JSON file in the state directory (atomic write) and win
over the configured defaults at the next start; parameters never set follow the configuration
(only set values are written, so a changed profile default takes effect).

Persisting never blocks the caller (the event loop): :class:`CoalescingSaver` writes from a
worker thread, at most once per ``min_interval_s`` (a burst of PARAM_SET costs one or two
writes, each with its two fsyncs), always the newest values, and :meth:`ParameterTable.close`
writes whatever is still pending, so nothing set before shutdown is lost.
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from payload_app.atomic_file import write_json_atomic
from payload_app.control.settings import ControlSettings
from payload_app.detect.settings import DetectorSettings
from payload_app.report.settings import ReportSettings
from payload_app.track.settings import TrackerSettings

log = logging.getLogger(__name__)

PARAM_MIN_CONFIDENCE = "DET_MIN_CONF"
"""Tunes the detector's score floor; default ``[detector] score_threshold``."""
PARAM_CONFIRM_HITS = "TRK_CONFIRM_HITS"
"""Tunes the tracker's confirmation count; default ``[tracker] confirm_hits``."""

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


def payload_parameters(
    control: ControlSettings | None = None, report: ReportSettings | None = None,
    detector: DetectorSettings | None = None, tracker: TrackerSettings | None = None,
) -> tuple[ParameterSpec, ...]:
    """The payload's parameter set; each default comes from the one section that owns the value
    (a section left out: its model defaults)."""
    control = control or ControlSettings()
    report = report or ReportSettings()
    detector = detector or DetectorSettings()
    tracker = tracker or TrackerSettings()
    return (
        ParameterSpec("DET_ENABLE", float(control.detection_enabled_at_start), 0, 1, True,
                      "Detection on (1) or off (0)"),
        ParameterSpec(PARAM_MIN_CONFIDENCE, detector.score_threshold, 0.0, 1.0, False,
                      "Detector score floor: detections scoring below are dropped"),
        ParameterSpec(PARAM_CONFIRM_HITS, float(tracker.confirm_hits), 1, 50, True,
                      "Detections before a track is confirmed and reported"),
        ParameterSpec("RPT_RATE_HZ", report.report_rate_hz, 0.1, 50.0, False,
                      "Per-track report rate (Hz)"),
        ParameterSpec("ADSB_MIRROR", float(report.adsb_mirror_enabled), 0, 1, True,
                      "Mirror tracks as simulated ADSB_VEHICLE on the GCS-only endpoint"),
    )


ChangeListener = Callable[[str, float], None]

SAVE_MIN_INTERVAL_S = 1.0
"""Parameters are written at most once per this interval (the newest values; none lost)."""


class CoalescingSaver:
    """Writes the newest version of a JSON document to ``path`` from a worker thread.

    :meth:`save` only records the document and returns; a worker thread (alive only while there
    is something to write) writes it at once, then at most once per ``min_interval_s``, always
    the newest version. :meth:`close` waits for the worker and writes what is still pending; a
    :meth:`save` after close writes in the caller. A failed write is logged and the values stay
    in memory (the next save retries). ``writes`` counts completed writes.
    """

    def __init__(self, path: Path, min_interval_s: float = SAVE_MIN_INTERVAL_S) -> None:
        self.path = path
        self.min_interval_s = min_interval_s
        self.writes = 0
        self._cond = threading.Condition()
        self._pending: dict[str, float] | None = None
        self._worker: threading.Thread | None = None
        self._closed = False

    def save(self, document: Mapping[str, float]) -> None:
        with self._cond:
            self._pending = dict(document)
            if self._closed:
                write_now = True
            else:
                write_now = False
                if self._worker is None:
                    self._worker = threading.Thread(target=self._run, name="parameter-saver")
                    self._worker.start()
        if write_now:
            self._write_pending()

    def _run(self) -> None:
        while True:
            if self._write_pending():
                with self._cond:  # coalesce: later saves wait out the interval (close cuts it short)
                    self._cond.wait_for(lambda: self._closed, timeout=self.min_interval_s)
                continue
            with self._cond:
                if self._pending is None:  # else a save slipped in after the last check: write it
                    self._worker = None
                    return

    def _write_pending(self) -> bool:
        """Write the pending document, if any; returns whether there was one."""
        with self._cond:
            document, self._pending = self._pending, None
        if document is None:
            return False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(self.path, document)
            self.writes += 1
        except OSError as exc:  # keep flying with the value in memory
            log.error("cannot persist parameters to %s: %s", self.path, exc)
        return True

    def close(self) -> None:
        """Write everything pending (waits for the worker); later saves write synchronously."""
        with self._cond:
            self._closed = True
            worker = self._worker
            self._cond.notify_all()
        if worker is not None:
            worker.join()
        self._write_pending()


class ParameterTable:
    """Current values of a fixed parameter set, persisted to ``path`` (None: not persisted).

    Not thread-safe: use from the asyncio loop. Writes go through a :class:`CoalescingSaver`
    (never on the caller's thread); call :meth:`close` at shutdown.
    """

    def __init__(self, specs: Sequence[ParameterSpec], path: Path | None = None, *,
                 save_min_interval_s: float = SAVE_MIN_INTERVAL_S) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate parameter names in {names}")
        self._specs = {s.name: s for s in specs}
        self._order = names
        self._values = {s.name: float(s.default) for s in specs}
        self._overridden: set[str] = set()
        """Names set by a ground station (now or in an earlier session): only these persist."""
        self._listeners: list[ChangeListener] = []
        self.path = path
        self.saver = CoalescingSaver(path, save_min_interval_s) if path is not None else None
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
                self._overridden.add(name)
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
        first = name not in self._overridden
        self._overridden.add(name)
        if new == self._values[name]:
            if first:
                self._persist()
            return new
        self._values[name] = new
        self._persist()
        self._announce(name, new)
        return new

    def overridden(self, name: str) -> bool:
        """True when a ground station has set ``name`` (its value wins over the configuration)."""
        self.spec(name)
        return name in self._overridden

    def set_default(self, name: str, value: float) -> float:
        """A new configured default (SIGHUP reload). It becomes the value unless a ground station
        has set the parameter; returns the value in force. Not persisted."""
        spec = self.spec(name)
        new = spec.check(value)
        self._specs[name] = ParameterSpec(spec.name, new, spec.min_value, spec.max_value, spec.integer,
                                          spec.description)
        if name not in self._overridden and new != self._values[name]:
            self._values[name] = new
            self._announce(name, new)
        return self._values[name]

    def _announce(self, name: str, new: float) -> None:
        for listener in list(self._listeners):
            try:
                listener(name, new)
            except Exception:  # a listener bug must not break the parameter protocol
                log.exception("parameter listener failed for %s = %g", name, new)

    def on_change(self, listener: ChangeListener) -> Callable[[], None]:
        """Call ``listener(name, value)`` after every change; returns the unsubscribe function."""
        self._listeners.append(listener)
        return lambda: self._listeners.remove(listener) if listener in self._listeners else None

    def _persist(self) -> None:
        if self.saver is not None:
            self.saver.save({n: self._values[n] for n in self._order if n in self._overridden})

    def close(self) -> None:
        """Write any change not yet persisted (blocks until written); idempotent."""
        if self.saver is not None:
            self.saver.close()
