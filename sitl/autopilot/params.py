"""The stub's parameter table for PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET.

All values are REAL32 (MAV_PARAM_TYPE_REAL32); the order of the table fixes the indices.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ParamValue:
    """One PARAM_VALUE answer: name, float32-rounded value, index, table size."""

    name: str
    value: float
    index: int
    count: int


class ParamTable:
    def __init__(self, initial: Mapping[str, float]) -> None:
        self._names = list(initial)
        self._values = {k: float(np.float32(v)) for k, v in initial.items()}

    def __len__(self) -> int:
        return len(self._names)

    def _value(self, name: str) -> ParamValue:
        return ParamValue(name, self._values[name], self._names.index(name), len(self._names))

    def all(self) -> list[ParamValue]:
        return [self._value(n) for n in self._names]

    def read(self, name: str, index: int) -> ParamValue | None:
        """PARAM_REQUEST_READ: by ``index`` when >= 0, else by ``name``; None when unknown."""
        if index >= 0:
            return self._value(self._names[index]) if index < len(self._names) else None
        return self._value(name) if name in self._values else None

    def set(self, name: str, value: float) -> ParamValue | None:
        """PARAM_SET: store (as float32) and return the new value; None for an unknown name
        (like ArduPilot, the stub does not create parameters)."""
        if name not in self._values:
            return None
        self._values[name] = float(np.float32(value))
        return self._value(name)

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)
