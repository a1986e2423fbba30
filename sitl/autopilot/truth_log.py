"""The stub's record of its TRUE state, in memory and optionally as a JSON-lines file.

Each :class:`TruthSample` ties the three clocks together at one instant: sim time ``t_s``,
local ``t_mono_ns`` and the autopilot's ``t_boot_ms`` (of the boot epoch at that instant).
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO

from sitl.autopilot.trajectory import TrueState


@dataclass(frozen=True)
class TruthSample:
    """True pose at one instant: geodetic (deg, m AMSL), local NED (m) and ``q_ned_frd`` (w, x, y, z)."""

    t_s: float
    t_mono_ns: int
    t_boot_ms: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_home_m: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    q_ned_frd: tuple[float, float, float, float]

    @classmethod
    def of(cls, state: TrueState, t_mono_ns: int, t_boot_ms: float) -> TruthSample:
        return cls(
            state.t_s,
            t_mono_ns,
            t_boot_ms,
            state.lat_deg,
            state.lon_deg,
            state.alt_amsl_m,
            state.alt_rel_home_m,
            state.pos_ned_m,
            state.vel_ned_m_s,
            state.q_ned_frd,
        )


class TruthLog:
    """Bounded in-memory log (newest ``max_samples``) plus an optional ``truth.jsonl`` file."""

    def __init__(self, path: str | Path | None = None, max_samples: int = 360_000) -> None:
        self._samples: deque[TruthSample] = deque(maxlen=max_samples)
        self.path = Path(path) if path is not None else None
        self._file: IO[str] | None = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("w", encoding="utf-8")

    def append(self, sample: TruthSample) -> None:
        self._samples.append(sample)
        if self._file is not None:
            self._file.write(json.dumps(asdict(sample)) + "\n")

    def samples(self) -> list[TruthSample]:
        return list(self._samples)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_truth_jsonl(path: str | Path) -> list[TruthSample]:
    """Read a ``truth.jsonl`` written by :class:`TruthLog`."""
    out: list[TruthSample] = []
    with Path(path).open(encoding="utf-8") as f:
        for line in f:
            d = json.loads(line)
            for key in ("pos_ned_m", "vel_ned_m_s", "q_ned_frd"):
                d[key] = tuple(d[key])
            out.append(TruthSample(**d))
    return out
