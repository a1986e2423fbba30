"""QGroundControl plan files (``.plan``, JSON): read them into mission items, write them.

Reading follows QGroundControl's format (``fileType`` "Plan", ``mission.items``): a
``SimpleItem`` is one item (``command``, ``frame``, ``params`` = param1..param7 with ``null`` for
NaN, ``autoContinue``); a ``ComplexItem`` (``complexItemType`` "survey", "CorridorScan"...)
contributes the items it generated, ``TransectStyleComplexItem.Items``. Items are numbered from 0
in file order; ``plannedHomePosition`` (lat, lon, alt AMSL) is kept apart. Latitude and longitude
of position frames become degE7 (``x``, ``y``); in the MISSION frame param5/param6 are kept as
integers (as MAVSDK's importer does). Any problem raises :class:`PlanError` with the file, the
line and column for JSON syntax (from :class:`json.JSONDecodeError`) or the JSON path of the bad
value, and the reason.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from payload_app.missions.items import MavCmd, MavFrame, MissionItem

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2


class PlanError(ValueError):
    """A plan file that cannot be used; the message names the file, where, and why."""


@dataclass(frozen=True)
class Plan:
    """A mission plan: ``items`` numbered from 0 (no home item), the planned home (deg, m AMSL)."""

    items: tuple[MissionItem, ...]
    home_lat_deg: float
    home_lon_deg: float
    home_alt_amsl_m: float
    firmware_type: int = MAV_AUTOPILOT_ARDUPILOTMEGA
    vehicle_type: int = MAV_TYPE_QUADROTOR
    cruise_speed_m_s: float = 15.0
    hover_speed_m_s: float = 5.0

    def for_autopilot(self, autopilot: int | None) -> list[MissionItem]:
        """The items to upload, the first flown one marked current: ArduPilot keeps home at item 0
        (QGroundControl and MAVSDK insert it, frame GLOBAL_INT, AMSL), PX4 does not."""
        items = [replace(it, current=int(k == 0)) for k, it in enumerate(self.items)]
        if autopilot == MAV_AUTOPILOT_PX4:
            return items
        home = MissionItem(0, MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL_INT, x=round(self.home_lat_deg * 1e7),
                           y=round(self.home_lon_deg * 1e7), z=self.home_alt_amsl_m)
        return [home, *(it.renumbered(i + 1) for i, it in enumerate(items))]


def _fail(path: Path, where: str, reason: str) -> PlanError:
    return PlanError(f"{path}: {where}: {reason}")


def _number(value: Any, path: Path, where: str) -> float:
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(path, where, f"{value!r} is not a number")
    return float(value)


def _simple_item(raw: Any, seq: int, path: Path, where: str) -> MissionItem:
    if not isinstance(raw, dict):
        raise _fail(path, where, "a mission item must be a JSON object")
    for key in ("command", "params"):
        if key not in raw:
            raise _fail(path, where, f"missing {key!r}")
    command = raw["command"]
    if isinstance(command, bool) or not isinstance(command, int) or not 0 <= command <= 65535:
        raise _fail(path, f"{where}.command", f"{command!r}: allowed an integer MAV_CMD 0..65535")
    frame = raw.get("frame", MavFrame.MISSION)
    if isinstance(frame, bool) or not isinstance(frame, int) or not 0 <= frame <= 255:
        raise _fail(path, f"{where}.frame", f"{frame!r}: allowed an integer MAV_FRAME")
    params = raw["params"]
    if not isinstance(params, list) or len(params) != 7:
        raise _fail(path, f"{where}.params", "allowed a list of 7 numbers or nulls (param1..param7)")
    p = [_number(v, path, f"{where}.params[{i}]") for i, v in enumerate(params)]
    if frame == MavFrame.MISSION:
        x, y = (0 if math.isnan(v) else round(v) for v in p[4:6])
    else:
        for i, limit in ((4, 90.0), (5, 180.0)):
            if not (math.isnan(p[i]) or abs(p[i]) <= limit):
                raise _fail(path, f"{where}.params[{i}]", f"{p[i]}: a latitude/longitude within +-{limit:g} deg")
        x, y = (0 if math.isnan(v) else round(v * 1e7) for v in p[4:6])
    z = 0.0 if math.isnan(p[6]) else p[6]
    return MissionItem(seq=seq, command=command, frame=frame, param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                       x=x, y=y, z=z, autocontinue=int(bool(raw.get("autoContinue", True))))


def parse_plan(text: str, path: Path | str = "<plan>") -> Plan:
    """Parse plan-file text (see the module doc); raises :class:`PlanError`."""
    path = Path(path)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanError(f"{path}: line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise _fail(path, "fileType", 'not a QGroundControl plan (expected "fileType": "Plan")')
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise _fail(path, "mission.items", "missing (a plan needs a mission with a list of items)")
    home = mission.get("plannedHomePosition")
    if not isinstance(home, list) or len(home) != 3:
        raise _fail(path, "mission.plannedHomePosition", "allowed [lat_deg, lon_deg, alt_amsl_m]")
    h = [_number(v, path, f"mission.plannedHomePosition[{i}]") for i, v in enumerate(home)]
    if not (abs(h[0]) <= 90 and abs(h[1]) <= 180 and math.isfinite(h[2])):
        raise _fail(path, "mission.plannedHomePosition", f"{home}: not a valid lat/lon/alt")
    items: list[MissionItem] = []
    for i, raw in enumerate(mission["items"]):
        where = f"mission.items[{i}]"
        kind = raw.get("type") if isinstance(raw, dict) else None
        if kind == "SimpleItem":
            items.append(_simple_item(raw, len(items), path, where))
        elif kind == "ComplexItem":
            transect = raw.get("TransectStyleComplexItem")
            generated = transect.get("Items") if isinstance(transect, dict) else None
            if not isinstance(generated, list):
                raise _fail(path, where, f"complex item {raw.get('complexItemType')!r} without "
                                         "TransectStyleComplexItem.Items (only survey-style items are supported)")
            for k, sub in enumerate(generated):
                items.append(_simple_item(sub, len(items), path, f"{where}.TransectStyleComplexItem.Items[{k}]"))
        else:
            raise _fail(path, f"{where}.type", f"{kind!r}: allowed 'SimpleItem' or 'ComplexItem'")

    def number_or(key: str, default: float) -> float:
        value = mission.get(key, default)
        return default if value is None else _number(value, path, f"mission.{key}")

    return Plan(tuple(items), h[0], h[1], h[2], int(number_or("firmwareType", MAV_AUTOPILOT_ARDUPILOTMEGA)),
                int(number_or("vehicleType", MAV_TYPE_QUADROTOR)), number_or("cruiseSpeed", 15.0),
                number_or("hoverSpeed", 5.0))


def read_plan(path: Path | str) -> Plan:
    """Read a ``.plan`` file; raises :class:`PlanError` (also for a file that cannot be read)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PlanError(f"{path}: cannot read: {exc}") from None
    return parse_plan(text, path)


# ---- writing --------------------------------------------------------------------------------
def _json_number(v: float) -> float | None:
    return None if math.isnan(v) else v


def simple_item_json(item: MissionItem, jump_id: int) -> dict[str, Any]:
    """One QGroundControl SimpleItem (``doJumpId`` ``jump_id``)."""
    if item.frame == MavFrame.MISSION:
        p5, p6 = float(item.x), float(item.y)
    else:
        p5, p6 = item.lat_deg, item.lon_deg
    params = [_json_number(v) for v in (item.param1, item.param2, item.param3, item.param4, p5, p6, item.z)]
    out: dict[str, Any] = {"autoContinue": bool(item.autocontinue), "command": int(item.command),
                           "doJumpId": jump_id, "frame": int(item.frame), "params": params, "type": "SimpleItem"}
    if item.frame in (MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT):
        out.update({"AMSLAltAboveTerrain": None, "Altitude": item.z, "AltitudeMode": 1})
    return out


def survey_item_json(items: Sequence[MissionItem], first_jump_id: int, *, polygon_deg: Sequence[tuple[float, float]],
                     angle_deg: float, spacing_m: float, alt_m: float, turnaround_m: float = 0.0) -> dict[str, Any]:
    """A QGroundControl survey ComplexItem whose generated ``Items`` are ``items``.

    ``polygon_deg`` is the surveyed area ((lat, lon) corners), ``angle_deg`` the transect
    heading, ``spacing_m`` the lane spacing and ``alt_m`` the altitude above home.
    """
    generated = [simple_item_json(it, first_jump_id + k) for k, it in enumerate(items)]
    visual = [[it.lat_deg, it.lon_deg] for it in items if it.command == MavCmd.NAV_WAYPOINT]
    return {
        "TransectStyleComplexItem": {
            "CameraCalc": {"AdjustedFootprintFrontal": spacing_m, "AdjustedFootprintSide": spacing_m,
                           "CameraName": "Manual (no camera specs)", "DistanceToSurface": alt_m,
                           "DistanceToSurfaceRelative": True, "version": 1},
            "CameraShots": 0, "CameraTriggerInTurnAround": False, "FollowTerrain": False, "HoverAndCapture": False,
            "Items": generated, "Refly90Degrees": False, "TurnAroundDistance": turnaround_m,
            "VisualTransectPoints": visual, "version": 1,
        },
        "angle": angle_deg, "complexItemType": "survey", "entryLocation": 0, "flyAlternateTransects": False,
        "polygon": [[lat, lon] for lat, lon in polygon_deg], "splitConcavePolygons": False,
        "type": "ComplexItem", "version": 5,
    }


def plan_json(entries: Sequence[dict[str, Any]], *, home: tuple[float, float, float],
              firmware_type: int = MAV_AUTOPILOT_ARDUPILOTMEGA, vehicle_type: int = MAV_TYPE_QUADROTOR,
              cruise_speed_m_s: float = 15.0, hover_speed_m_s: float = 5.0) -> dict[str, Any]:
    """A whole plan document from SimpleItem/ComplexItem ``entries``."""
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {"cruiseSpeed": cruise_speed_m_s, "firmwareType": firmware_type, "globalPlanAltitudeMode": 1,
                    "hoverSpeed": hover_speed_m_s, "items": list(entries), "plannedHomePosition": list(home),
                    "vehicleType": vehicle_type, "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def plan_of_items(items: Sequence[MissionItem], *, home: tuple[float, float, float], **kw: Any) -> dict[str, Any]:
    """A plan of SimpleItems only (tests, exports)."""
    return plan_json([simple_item_json(it, k + 1) for k, it in enumerate(items)], home=home, **kw)


def write_plan(path: Path | str, doc: dict[str, Any]) -> None:
    Path(path).write_text(json.dumps(doc, indent=4) + "\n", encoding="utf-8")
