"""When detection was on, and by whose command, from a flight record's ``mission_events``.

A switch is a received MAV_CMD_USER_1 with param1 1 (on) or 0 (off), or VIDEO_START_CAPTURE /
VIDEO_STOP_CAPTURE (continuous capture is continuous detection), that the payload accepted
(ACCEPTED, or IN_PROGRESS while the model warms up). Repeats that change nothing are dropped.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path

USER_1, VIDEO_START, VIDEO_STOP = 31010, 2500, 2501
ACCEPTED, IN_PROGRESS = 0, 5


@dataclass(frozen=True)
class DetectionSwitch:
    """Detection switched ``on`` (or off) at ``t_unix_s`` by ``source`` ("mission" / "ground station")."""

    t_unix_s: float
    on: bool
    source: str
    sender: str
    """``system/component`` of the sender."""
    command: int


@dataclass(frozen=True)
class DetectionInterval:
    """Detection on from ``on_unix_s`` to ``off_unix_s`` (None: still on at the end of the record)."""

    on_unix_s: float
    off_unix_s: float | None
    on_by: str
    off_by: str | None


def detection_switches(db_path: Path) -> list[DetectionSwitch]:
    """The accepted detection switches in the record at ``db_path``, oldest first (state changes only)."""
    with contextlib.closing(sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)) as db:
        try:
            rows = db.execute(
                "SELECT t_unix_s, command, params, source, source_system, source_component, result "
                "FROM mission_events WHERE kind = 'command' AND command IN (?, ?, ?) ORDER BY t_mono_ns",
                (USER_1, VIDEO_START, VIDEO_STOP)).fetchall()
        except sqlite3.OperationalError:  # a record written before mission events existed
            return []
    out: list[DetectionSwitch] = []
    state = False
    for t, command, params, source, sys_id, comp_id, result in rows:
        if result not in (ACCEPTED, IN_PROGRESS):
            continue
        if command == USER_1:
            action = json.loads(params)[0]
            if action not in (0, 1):
                continue
            on = action == 1
        else:
            on = command == VIDEO_START
        if on != state:
            out.append(DetectionSwitch(float(t), on, str(source), f"{sys_id}/{comp_id}", int(command)))
            state = on
    return out


def detection_intervals(switches: list[DetectionSwitch]) -> list[DetectionInterval]:
    out: list[DetectionInterval] = []
    for s in switches:
        if s.on:
            out.append(DetectionInterval(s.t_unix_s, None, s.source, None))
        elif out and out[-1].off_unix_s is None:
            last = out[-1]
            out[-1] = DetectionInterval(last.on_unix_s, s.t_unix_s, last.on_by, s.source)
    return out
