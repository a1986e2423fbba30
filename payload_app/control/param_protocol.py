"""The MAVLink parameter protocol on the supervisor component (PARAM_REQUEST_LIST/READ/SET).

Every value goes out as PARAM_VALUE with type REAL32. A refused PARAM_SET (unknown id, NaN, out
of range, unsigned while signing is required) is answered with the current value, as the
protocol asks, so the ground station sees that nothing changed.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from types import ModuleType
from typing import Any

from payload_app.control.parameters import ParameterError, ParameterTable

log = logging.getLogger(__name__)

MAV_PARAM_TYPE_REAL32 = 9


def param_id_text(raw: Any) -> str:
    """PARAM_* ``param_id`` (char[16], NUL-padded; bytes or str) as a Python string."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()


class ParameterProtocol:
    """Turns parameter-protocol messages into :class:`ParameterTable` reads and writes.

    ``send(msg)`` sends from the supervisor component. ``refused`` counts refused sets.
    """

    def __init__(self, table: ParameterTable, dialect: ModuleType, send: Callable[[Any], None]) -> None:
        self.table = table
        self._d = dialect
        self._send = send
        self.refused = 0
        self.last_error = ""

    def value_message(self, name: str) -> Any:
        return self._d.MAVLink_param_value_message(
            param_id=name.encode("ascii"), param_value=self.table.get(name), param_type=MAV_PARAM_TYPE_REAL32,
            param_count=len(self.table), param_index=self.table.index(name),
        )

    def on_request_list(self, msg: Any) -> None:
        for name in self.table.names:
            self._send(self.value_message(name))

    def on_request_read(self, msg: Any) -> None:
        name = param_id_text(msg.param_id)
        try:
            if int(msg.param_index) >= 0:
                name = self.table.name_at(int(msg.param_index))
            self._send(self.value_message(self.table.spec(name).name))
        except ParameterError as exc:
            log.info("PARAM_REQUEST_READ from %d/%d: %s", msg.get_srcSystem(), msg.get_srcComponent(), exc)

    def on_set(self, msg: Any, *, allowed: bool = True) -> bool:
        """Apply a PARAM_SET; always echoes the (new or unchanged) value. True when applied."""
        name = param_id_text(msg.param_id)
        if name not in self.table:
            self.refused += 1
            self.last_error = f"unknown parameter {name!r}"
            log.warning("PARAM_SET refused: %s", self.last_error)
            return False
        applied = False
        if not allowed:
            self.refused += 1
            self.last_error = f"PARAM_SET {name} refused: not signed"
        else:
            try:
                self.table.set(name, float(msg.param_value))
                applied = True
            except ParameterError as exc:
                self.refused += 1
                self.last_error = str(exc)
        if not applied:
            log.warning("PARAM_SET refused: %s", self.last_error)
        self._send(self.value_message(name))
        return applied
