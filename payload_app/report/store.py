"""The flight record: one session directory per flight, written by exactly one thread.

Layout of a session directory (``<state_dir>/sessions/<UTC start>_<pid>``)::

    record.sqlite    SQLite in WAL mode (tables in :mod:`payload_app.report.record_schema`)
    manifest.json    config, model, time-sync quality, UTC source; rewritten atomically at the end

Callers on any thread (asyncio loop, detector worker) only enqueue rows; the writer thread
commits them in batched transactions. A transaction that committed survives ``kill -9`` of the
process (WAL with ``synchronous=NORMAL`` is durable against application crashes; use
``durability="full"`` to survive power loss as well). :meth:`SessionStore.flush` returns once
every row queued before it is committed. A full queue drops rows and counts them instead of
blocking the caller.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

from payload_app.atomic_file import write_json_atomic
from payload_app.report import record_schema as schema
from payload_app.report.settings import ReportSettings
from payload_app.types import Detection, FrameSet, GeoTarget, Track

log = logging.getLogger(__name__)

DB_NAME = "record.sqlite"
MANIFEST_NAME = "manifest.json"


def new_session_dir(state_dir: Path, now_unix_s: float | None = None) -> Path:
    """Create and return a fresh ``<state_dir>/sessions/<YYYYmmddTHHMMSSZ>_<pid>[_n]`` directory."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(time.time() if now_unix_s is None else now_unix_s))
    root = Path(state_dir) / "sessions"
    root.mkdir(parents=True, exist_ok=True)
    base = f"{stamp}_{os.getpid()}"
    for n in range(1000):
        candidate = root / (base if n == 0 else f"{base}_{n}")
        try:
            candidate.mkdir()
        except FileExistsError:
            continue
        return candidate
    raise RuntimeError(f"cannot create a session directory under {root}")


@dataclass(frozen=True)
class StoreStats:
    """Counters of the writer: rows committed per table, rows dropped (queue full), transactions."""

    committed: dict[str, int]
    dropped: int
    transactions: int
    queued: int
    error: str | None


class _Flush:
    def __init__(self) -> None:
        self.done = threading.Event()


_STOP = object()


class SessionStore:
    """Writer of one session's flight record (thread-safe enqueue, one writer thread).

    Constructing it does no I/O; :meth:`open` (or entering it as a sync or async context manager)
    creates the session directory, writes ``manifest.json`` and starts the writer thread. Rows
    queued before that are written once it runs. ``manifest`` is the initial content of
    ``manifest.json`` (config, model, time-sync, UTC source...); :meth:`update_manifest` merges
    more keys, written at :meth:`close` together with ``ended_utc`` and row counts.
    """

    def __init__(
        self,
        settings: ReportSettings,
        session_dir: Path | None = None,
        *,
        state_dir: Path | None = None,
        manifest: Mapping[str, Any] | None = None,
        durability: Literal["normal", "full"] = "normal",
    ) -> None:
        """``session_dir``: this directory; or ``state_dir``: a new ``sessions/<UTC start>_<pid>``
        directory under it, chosen at :meth:`open`."""
        if durability not in ("normal", "full"):
            raise ValueError(f"durability {durability!r}: allowed 'normal' or 'full'")
        if (session_dir is None) == (state_dir is None):
            raise ValueError("SessionStore needs exactly one of session_dir and state_dir")
        self.settings = settings
        self._session_dir = None if session_dir is None else Path(session_dir)
        self._state_dir = None if state_dir is None else Path(state_dir)
        self._durability = durability
        self._manifest: dict[str, Any] = {
            "schema_version": schema.SCHEMA_VERSION,
            "started_utc": None,
            "ended_utc": None,
            **dict(manifest or {}),
        }
        self._manifest_lock = threading.Lock()
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=settings.store_queue_size)
        self._committed = dict.fromkeys(schema.COLUMNS, 0)
        self._dropped = 0
        self._transactions = 0
        self._error: str | None = None
        self.last_row_error: str | None = None
        """Why the latest row was dropped (bad value or constraint), for health reports."""
        self._closed = False
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None

    @classmethod
    def create(
        cls, settings: ReportSettings, state_dir: Path, *, manifest: Mapping[str, Any] | None = None
    ) -> SessionStore:
        """A store in a new session directory under ``state_dir`` (created at :meth:`open`)."""
        return cls(settings, state_dir=Path(state_dir), manifest=manifest)

    def open(self) -> SessionStore:
        """Create the session directory, write the manifest, start the writer (idempotent).

        Raises ``OSError`` when the directory or the database cannot be created."""
        if self._thread is not None:
            return self
        if self._closed:
            raise RuntimeError("flight record closed before it was opened")
        if self._session_dir is None:
            assert self._state_dir is not None
            self._session_dir = new_session_dir(self._state_dir)
        self._session_dir.mkdir(parents=True, exist_ok=True)
        with self._manifest_lock:
            self._manifest["started_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
            write_json_atomic(self.manifest_path, self._manifest)
        self._thread = threading.Thread(
            target=self._run, args=(self._durability,), name="flight-record-writer", daemon=True
        )
        self._thread.start()
        self._ready.wait(timeout=10.0)
        if self._error is not None:
            raise OSError(f"cannot open flight record {self.db_path}: {self._error}")
        return self

    @property
    def session_dir(self) -> Path:
        """The session directory (known once opened, or from the start when given)."""
        if self._session_dir is None:
            raise RuntimeError("the flight record's session directory is chosen when it is opened")
        return self._session_dir

    @property
    def db_path(self) -> Path:
        return self.session_dir / DB_NAME

    @property
    def manifest_path(self) -> Path:
        return self.session_dir / MANIFEST_NAME

    # ---- enqueue (any thread) ---------------------------------------------------------------
    def record_frame_set(self, frame_set: FrameSet) -> None:
        """Queue the pose of one frame set (its image is not stored)."""
        self._put("frame_sets", schema.frame_set_row, frame_set)

    def record_detections(
        self, items: Iterable[Detection | GeoTarget], *, frame_seq: int | None = None,
        t_boot_ms: float | None = None,
    ) -> None:
        """Queue detections (pixels) or geolocated targets of one frame set."""
        for item in items:
            self._put("detections", schema.detection_row, item, frame_seq, t_boot_ms)

    def record_tracks(self, tracks: Iterable[Track]) -> None:
        """Queue one snapshot row per track."""
        for track in tracks:
            self._put("tracks", schema.track_row, track)

    def record_report(self, msg_name: str, msg_id: int, n_bytes: int, track_id: int | None = None) -> None:
        """Queue one sent report (MAVLink message name, id, bytes on the wire)."""
        self._put("reports", schema.report_row, time.monotonic_ns(), time.time(), msg_name, msg_id, n_bytes,
                  track_id)

    def record_item_reached(self, seq: int) -> None:
        """Queue a MISSION_ITEM_REACHED of the autopilot."""
        self._put("mission_events", schema.mission_event_row, time.monotonic_ns(), time.time(), "item_reached", seq,
                  None, None, None, None, None, None, None)

    def record_command(self, command: int, params: Sequence[float], source_system: int, source_component: int,
                       source: str, component: int, result: int) -> None:
        """Queue a command the payload received (who sent it, which component handled it, its MAV_RESULT)."""
        params_json = json.dumps([p if math.isfinite(p) else None for p in params])
        self._put("mission_events", schema.mission_event_row, time.monotonic_ns(), time.time(), "command", None,
                  command, params_json, source_system, source_component, source, component, result)

    def _put(self, table: str, make_row: Callable[..., tuple[Any, ...]], *args: Any) -> None:
        """Build the row here (caller's thread) and queue it; a value that cannot be stored is
        dropped and counted, never raised into the pipeline. Raises only when the store is closed."""
        if self._closed:
            raise RuntimeError(f"flight record {self._session_dir or self._state_dir} is closed")
        try:
            row = make_row(*args)
        except (TypeError, ValueError, AttributeError) as exc:
            self._dropped += 1
            self.last_row_error = f"{table}: {exc}"
            return
        try:
            self._queue.put_nowait((table, row))
        except queue.Full:
            self._dropped += 1

    # ---- control ----------------------------------------------------------------------------
    def flush(self, timeout_s: float = 10.0) -> bool:
        """Block until every row queued so far is committed; False on timeout or writer failure."""
        if self._thread is None or not self._thread.is_alive():
            return self._queue.empty()
        marker = _Flush()
        self._queue.put(marker)
        return marker.done.wait(timeout_s) and self._error is None

    def update_manifest(self, **fields: Any) -> None:
        """Merge ``fields`` into the manifest and rewrite it atomically."""
        with self._manifest_lock:
            self._manifest.update(fields)
            if self._thread is not None:  # before open the manifest is written at open
                write_json_atomic(self.manifest_path, self._manifest)

    @property
    def manifest(self) -> dict[str, Any]:
        with self._manifest_lock:
            return dict(self._manifest)

    def stats(self) -> StoreStats:
        return StoreStats(dict(self._committed), self._dropped, self._transactions, self._queue.qsize(),
                          self._error)

    def close(self, timeout_s: float = 30.0) -> None:
        """Drain the queue, stop the writer and write the final manifest (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._thread is None:  # never opened: nothing on disk to finish
            return
        self._queue.put(_STOP)
        self._thread.join(timeout_s)
        st = self.stats()
        self.update_manifest(
            ended_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            rows=st.committed, rows_dropped=st.dropped, writer_error=st.error,
        )

    def __enter__(self) -> SessionStore:
        return self.open()

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    async def __aenter__(self) -> SessionStore:
        import asyncio

        return await asyncio.to_thread(self.open)

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        import asyncio

        await asyncio.to_thread(self.close)

    # ---- writer thread ----------------------------------------------------------------------
    def _run(self, durability: str) -> None:
        try:
            db = sqlite3.connect(self.db_path, isolation_level=None, check_same_thread=True)
            db.execute("PRAGMA journal_mode=WAL")
            db.execute(f"PRAGMA synchronous={'FULL' if durability == 'full' else 'NORMAL'}")
            for ddl in schema.DDL:
                db.execute(ddl)
            for table, added in schema.ADDED_COLUMNS.items():
                have = {r[1] for r in db.execute(f"PRAGMA table_info({table})")}
                for column in added:
                    if column.split()[0] not in have:
                        db.execute(f"ALTER TABLE {table} ADD COLUMN {column}")
        except sqlite3.Error as exc:
            self._error = str(exc)
            self._ready.set()
            return
        self._ready.set()
        try:
            self._loop(db)
        finally:
            db.close()

    def _loop(self, db: sqlite3.Connection) -> None:
        stop = False
        while not stop:
            item = self._queue.get()
            batch: dict[str, list[tuple[Any, ...]]] = {}
            markers: list[_Flush] = []
            deadline = time.monotonic() + self.settings.store_flush_interval_s
            n = 0
            while True:
                if item is _STOP:
                    stop = True
                elif isinstance(item, _Flush):
                    markers.append(item)
                else:
                    table, row = item
                    batch.setdefault(table, []).append(row)
                    n += 1
                if stop or markers or n >= self.settings.store_batch_rows:
                    break
                try:
                    item = self._queue.get(timeout=max(0.0, deadline - time.monotonic()))
                except queue.Empty:
                    break
            if stop:  # drain everything still queued before stopping
                while True:
                    try:
                        item = self._queue.get_nowait()
                    except queue.Empty:
                        break
                    if isinstance(item, _Flush):
                        markers.append(item)
                    elif item is not _STOP:
                        batch.setdefault(item[0], []).append(item[1])
            self._commit(db, batch)
            for marker in markers:
                marker.done.set()

    def _commit(self, db: sqlite3.Connection, batch: dict[str, list[tuple[Any, ...]]]) -> None:
        if not batch:
            return
        try:
            db.execute("BEGIN")
            for table, rows in batch.items():
                db.executemany(schema.insert_sql(table), rows)
            db.execute("COMMIT")
        except sqlite3.Error as exc:
            if db.in_transaction:
                db.execute("ROLLBACK")
            log.warning("flight record %s: batch failed (%s); retrying row by row", self.db_path, exc)
            self._commit_rows(db, batch)
            return
        self._transactions += 1
        for table, rows in batch.items():
            self._committed[table] += len(rows)

    def _commit_rows(self, db: sqlite3.Connection, batch: dict[str, list[tuple[Any, ...]]]) -> None:
        """Salvage a failed batch: commit every row that can be, count the others as dropped."""
        for table, rows in batch.items():
            for row in rows:
                try:
                    with db:
                        db.execute(schema.insert_sql(table), row)
                except sqlite3.Error as exc:
                    self._dropped += 1
                    self.last_row_error = f"{table}: {exc}"
                    continue
                self._committed[table] += 1


def read_rows(session_dir: Path, table: str) -> list[sqlite3.Row]:
    """All rows of one table of a finished (or live) session, as ``sqlite3.Row`` (read-only)."""
    if table not in schema.COLUMNS:
        raise ValueError(f"unknown flight-record table {table!r}; allowed: {', '.join(schema.COLUMNS)}")
    db_path = Path(session_dir) / DB_NAME
    if not db_path.is_file():
        raise FileNotFoundError(f"{session_dir}: no {DB_NAME}; is this a session directory?")
    db = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    try:
        db.row_factory = sqlite3.Row
        return list(db.execute(f"SELECT * FROM {table}"))
    finally:
        db.close()


def flown_config(session_dir: Path) -> dict[str, Any] | None:
    """The profile a session was flown with (its manifest's ``config``, one dict per section);
    None when the manifest is missing, unreadable or has none."""
    try:
        doc = json.loads((Path(session_dir) / MANIFEST_NAME).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    config = doc.get("config") if isinstance(doc, dict) else None
    return config if isinstance(config, dict) else None

