"""QGroundControl's ``.plan`` JSON: mission, geofence and rally points.

The layout QGC writes (``fileType`` "Plan", ``version`` 1)::

    {"fileType": "Plan", "version": 1, "groundStation": "...",
     "mission": {"version": 2, "firmwareType": 3, "vehicleType": 1,
                 "cruiseSpeed": 15, "hoverSpeed": 5, "globalPlanAltitudeMode": 1,
                 "plannedHomePosition": [lat, lon, alt],
                 "items": [{"type": "SimpleItem", "autoContinue": true, "command": 16,
                            "doJumpId": 1, "frame": 3,
                            "params": [p1, p2, p3, p4, lat, lon, alt],
                            "Altitude": 50, "AltitudeMode": 1, "AMSLAltAboveTerrain": null}, ...]},
     "geoFence": {"version": 2, "circles": [...], "polygons": [...]},
     "rallyPoints": {"version": 2, "points": [[lat, lon, alt], ...]}}

Note the **lat, lon** order of ``plannedHomePosition``, ``params[4:6]``,
fence vertices and rally points (GeoJSON is lon, lat).  ``null`` in
``params`` is NaN (QGC's ``possibleNaNJsonValue``).

Choices, where the format leaves room:

* Sequence numbers: QGC numbers the mission from 1 (seq 0 is the planned
  home; ``doJumpId`` is the item's sequence number).  `parse_plan` gives
  items ``seq = first_seq + index`` (default 1); `dump_plan` writes the
  items in order with ``doJumpId = seq``.  The file has no ``current``
  flag: dumping drops it, parsing gives 0.
* x/y: as in `.waypoints` (see `_common`), the frame number is kept and
  ``params[4:6]`` converted to MISSION_ITEM_INT integers for that frame.
* ``Altitude``/``AltitudeMode``/``AMSLAltAboveTerrain`` are QGC's editor
  state: written for items that carry a position (so QGC shows the
  altitude mode), ignored on reading -- ``params[6]`` is what is flown
  (with "calculated above terrain" the two differ on purpose).
* ``ComplexItem`` (survey, corridor and structure scans) is refused:
  its waypoints exist only after QGC's own generator has run.
* The legacy item form with ``coordinate: [lat, lon, alt]`` and four
  params (QGC's V2 item) is read, as QGC does.

So ``parse_plan(dump_plan(plan)) == plan`` for items numbered from 1 with
``current`` 0 and finite floats (JSON has no inf; NaN becomes ``null``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from gcs.protocol.mission import MISSION, MissionItemInt

from ._common import (
    GLOBAL_FRAMES,
    MissionFileError,
    check_file_item,
    xy_from_file,
    xy_to_file,
)

__all__ = ["FenceCircle", "FencePolygon", "QgcPlan", "parse_plan", "dump_plan", "FIRMWARE", "VEHICLE"]

#: ``firmwareType`` is a MAV_AUTOPILOT value.
FIRMWARE: Final = {"generic": 0, "ardupilot": 3, "px4": 12}
#: ``vehicleType`` is a MAV_TYPE value.
VEHICLE: Final = {"fixed_wing": 1, "quadrotor": 2}

# Commands whose PARAM7 is an altitude QGC shows with an altitude mode.
_ALT_COMMANDS: Final = frozenset({16, 17, 18, 19, 21, 22, 31, 84, 85})
# QGroundControlQmlGlobal::AltMode: 1 relative, 2 absolute (AMSL), 4 terrain frame.
_ALT_MODE: Final = {0: 2, 5: 2, 3: 1, 6: 1, 10: 4, 11: 4}


@dataclass(frozen=True, slots=True)
class FenceCircle:
    """A geofence circle: ``center`` (lat, lon) degrees, ``radius`` m; inclusion or exclusion."""

    center: tuple[float, float]
    radius: float
    inclusion: bool = True


@dataclass(frozen=True, slots=True)
class FencePolygon:
    """A geofence polygon: ``vertices`` ((lat, lon), ...) degrees, not closed; inclusion or exclusion."""

    vertices: tuple[tuple[float, float], ...]
    inclusion: bool = True


@dataclass(frozen=True, slots=True)
class QgcPlan:
    """The content of a ``.plan`` file.

    ``planned_home`` is (lat, lon, alt m AMSL) -- QGC's order.
    ``firmware_type`` is MAV_AUTOPILOT (3 ArduPilot, 12 PX4),
    ``vehicle_type`` MAV_TYPE (1 fixed wing, 2 quadrotor); speeds m/s.
    """

    items: tuple[MissionItemInt, ...]
    planned_home: tuple[float, float, float]
    firmware_type: int = FIRMWARE["ardupilot"]
    vehicle_type: int = VEHICLE["fixed_wing"]
    cruise_speed: float = 15.0
    hover_speed: float = 5.0
    ground_station: str = "gcs"
    fence_circles: tuple[FenceCircle, ...] = field(default=())
    fence_polygons: tuple[FencePolygon, ...] = field(default=())
    rally_points: tuple[tuple[float, float, float], ...] = field(default=())
    #: The fence's breach return point (lat, lon, alt m above home): where ArduPilot's FENCE_ACTION
    #: RTL goes; QGC's geoFence ``breachReturn``.
    breach_return: tuple[float, float, float] | None = None


# --------------------------------------------------------------------------- parse


def parse_plan(text: str, *, first_seq: int = 1, items: bool = True) -> QgcPlan:
    """A `QgcPlan` from ``.plan`` text; `MissionFileError` with the JSON path on the first broken rule.

    ``items`` False leaves the mission's items unread (an empty tuple): a fence or the rally points
    are taken from a plan whose survey (a ComplexItem) this reader refuses.
    """
    try:
        doc = json.loads(text.removeprefix("\ufeff"))  # a BOM from a Windows editor is not JSON
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"not JSON: {exc.msg} (line {exc.lineno} column {exc.colno})", line=exc.lineno) from None
    except RecursionError:
        raise MissionFileError("not a plan: JSON nested too deeply to read") from None
    except ValueError as exc:  # an integer of more digits than Python converts (sys.get_int_max_str_digits)
        raise MissionFileError(f"not a plan: {str(exc)[:80]}") from None
    top = _obj(doc, "$")
    if top.get("fileType") != "Plan":
        raise MissionFileError(f'fileType must be "Plan", got {top.get("fileType")!r}', path="fileType")
    _version(top, "version", 1, "")
    gs = top.get("groundStation", "")
    if not isinstance(gs, str):
        raise MissionFileError(f"must be a string, got {gs!r}", path="groundStation")
    mission = _obj(_key(top, "mission", ""), "mission")
    _version(mission, "version", 2, "mission")
    firmware = _int(mission.get("firmwareType", FIRMWARE["generic"]), "mission.firmwareType")
    vehicle = _int(mission.get("vehicleType", 0), "mission.vehicleType")
    cruise = _num(mission.get("cruiseSpeed", 15.0), "mission.cruiseSpeed")
    hover = _num(mission.get("hoverSpeed", 5.0), "mission.hoverSpeed")
    home = _position(_key(mission, "plannedHomePosition", "mission"), "mission.plannedHomePosition", 3)
    raw_items = _key(mission, "items", "mission")
    if not isinstance(raw_items, list):
        raise MissionFileError("must be a list of items", path="mission.items")
    got = tuple(_item(it, f"mission.items[{k}]", first_seq + k) for k, it in enumerate(raw_items)) if items else ()
    circles: tuple[FenceCircle, ...] = ()
    polygons: tuple[FencePolygon, ...] = ()
    breach: tuple[float, float, float] | None = None
    if "geoFence" in top:
        gf = _obj(top["geoFence"], "geoFence")
        circles, polygons = _fence(gf)
        if gf.get("breachReturn") is not None:
            breach = _position(gf["breachReturn"], "geoFence.breachReturn", 3)  # type: ignore[assignment]
    rally: tuple[tuple[float, float, float], ...] = ()
    if "rallyPoints" in top:
        rp = _obj(top["rallyPoints"], "rallyPoints")
        _version(rp, "version", 2, "rallyPoints")
        pts = rp.get("points", [])
        if not isinstance(pts, list):
            raise MissionFileError("must be a list of [lat, lon, alt]", path="rallyPoints.points")
        rally = tuple(_position(p, f"rallyPoints.points[{k}]", 3) for k, p in enumerate(pts))  # type: ignore[misc]
    return QgcPlan(
        items=got,
        planned_home=home,  # type: ignore[arg-type]
        firmware_type=firmware,
        vehicle_type=vehicle,
        cruise_speed=cruise,
        hover_speed=hover,
        ground_station=gs,
        fence_circles=circles,
        fence_polygons=polygons,
        rally_points=rally,
        breach_return=breach,
    )


def _item(raw: Any, path: str, seq: int) -> MissionItemInt:
    it = _obj(raw, path)
    kind = it.get("type")
    if kind == "ComplexItem":
        what = it.get("complexItemType", "complex item")
        raise MissionFileError(
            f"{what!s} is a ComplexItem: only SimpleItems are read (let QGC generate the survey's waypoints and "
            "save them as simple items)", path=path,
        )
    if kind != "SimpleItem":
        raise MissionFileError(f'type must be "SimpleItem", got {kind!r}', path=f"{path}.type")
    command = _int(_key(it, "command", path), f"{path}.command")
    frame = _int(_key(it, "frame", path), f"{path}.frame")
    auto = _key(it, "autoContinue", path)
    if not isinstance(auto, bool):
        raise MissionFileError(f"must be true or false, got {auto!r}", path=f"{path}.autoContinue")
    if "doJumpId" in it:
        _int(it["doJumpId"], f"{path}.doJumpId")
    params = _key(it, "params", path)
    if not isinstance(params, list):
        raise MissionFileError("must be a list of 7 numbers (or null)", path=f"{path}.params")
    if len(params) == 4 and "coordinate" in it:
        # QGC's V2 item: the position apart, as [lat, lon, alt].
        coord = it["coordinate"]
        if not isinstance(coord, list) or len(coord) != 3:
            raise MissionFileError("must be [lat, lon, alt]", path=f"{path}.coordinate")
        params = [*params, *coord]
    if len(params) != 7:
        raise MissionFileError(f"must hold 7 values, has {len(params)}", path=f"{path}.params")
    p = [_param(v, f"{path}.params[{k}]") for k, v in enumerate(params)]
    try:
        x = xy_from_file(p[4], frame, "latitude")
    except ValueError as err:
        raise MissionFileError(str(err), path=f"{path}.params[4]") from None
    try:
        y = xy_from_file(p[5], frame, "longitude")
    except ValueError as err:
        raise MissionFileError(str(err), path=f"{path}.params[5]") from None
    try:
        check_file_item(0, int(auto), tuple(p), x, y, frame, command)
        return MissionItemInt(seq, frame, command, 0, int(auto), p[0], p[1], p[2], p[3], x, y, p[6], MISSION)
    except ValueError as err:
        raise MissionFileError(str(err), path=path) from None


def _fence(gf: dict[str, Any]) -> tuple[tuple[FenceCircle, ...], tuple[FencePolygon, ...]]:
    _version(gf, "version", 2, "geoFence")
    circles: list[FenceCircle] = []
    raw_c = gf.get("circles", [])
    if not isinstance(raw_c, list):
        raise MissionFileError("must be a list", path="geoFence.circles")
    for k, c in enumerate(raw_c):
        path = f"geoFence.circles[{k}]"
        co = _obj(c, path)
        inner = _obj(_key(co, "circle", path), f"{path}.circle")
        center = _position(_key(inner, "center", f"{path}.circle"), f"{path}.circle.center", 2)
        radius = _num(_key(inner, "radius", f"{path}.circle"), f"{path}.circle.radius")
        if not radius > 0.0:
            raise MissionFileError(f"must be > 0, got {radius!r}", path=f"{path}.circle.radius")
        circles.append(FenceCircle(center, radius, _bool(co.get("inclusion", True), f"{path}.inclusion")))  # type: ignore[arg-type]
    polygons: list[FencePolygon] = []
    raw_p = gf.get("polygons", [])
    if not isinstance(raw_p, list):
        raise MissionFileError("must be a list", path="geoFence.polygons")
    for k, pg in enumerate(raw_p):
        path = f"geoFence.polygons[{k}]"
        po = _obj(pg, path)
        verts = _key(po, "polygon", path)
        if not isinstance(verts, list) or len(verts) < 3:
            raise MissionFileError("must be a list of at least 3 [lat, lon]", path=f"{path}.polygon")
        vv = tuple(_position(v, f"{path}.polygon[{i}]", 2) for i, v in enumerate(verts))
        polygons.append(FencePolygon(vv, _bool(po.get("inclusion", True), f"{path}.inclusion")))  # type: ignore[arg-type]
    return tuple(circles), tuple(polygons)


def _obj(v: Any, path: str) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise MissionFileError(f"must be a JSON object, got {type(v).__name__}", path=path)
    return v


def _key(obj: dict[str, Any], key: str, path: str) -> Any:
    if key not in obj:
        raise MissionFileError(f"missing key {key!r}", path=path or "$")
    return obj[key]


def _version(obj: dict[str, Any], key: str, want: int, path: str) -> None:
    full = f"{path}.{key}" if path else key
    got = _key(obj, key, path)
    if got != want or isinstance(got, bool):
        raise MissionFileError(f"unsupported version {got!r} (this reader knows {want})", path=full)


def _float(v: Any, path: str) -> float:
    """A JSON number as a float; JSON integers have no bound, floats do."""
    try:
        return float(v)
    except OverflowError:
        raise MissionFileError(f"{str(v)[:20]}... is too large for a number", path=path) from None


def _int(v: Any, path: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not _float(v, path).is_integer():
        raise MissionFileError(f"must be an integer, got {v!r}", path=path)
    return int(v)


def _num(v: Any, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(_float(v, path)):
        raise MissionFileError(f"must be a finite number, got {v!r}", path=path)
    return float(v)


def _bool(v: Any, path: str) -> bool:
    if not isinstance(v, bool):
        raise MissionFileError(f"must be true or false, got {v!r}", path=path)
    return v


def _param(v: Any, path: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MissionFileError(f"must be a number or null, got {v!r}", path=path)
    return _float(v, path)


def _position(v: Any, path: str, n: int) -> tuple[float, ...]:
    names = "[lat, lon, alt]" if n == 3 else "[lat, lon]"
    if not isinstance(v, list) or len(v) != n:
        raise MissionFileError(f"must be {names}, got {v!r}", path=path)
    out = tuple(_num(c, f"{path}[{i}]") for i, c in enumerate(v))
    if abs(out[0]) > 90.0 or abs(out[1]) > 180.0:
        raise MissionFileError(f"{list(out[:2])} is not [lat, lon] in degrees (lat first in a .plan)", path=path)
    return out


# --------------------------------------------------------------------------- dump


def dump_plan(plan: QgcPlan) -> str:
    """``.plan`` JSON text (keys sorted and indented as QGC writes them)."""
    items = []
    for k, it in enumerate(plan.items):
        path = f"mission.items[{k}]"
        if k and it.seq != plan.items[k - 1].seq + 1:
            raise MissionFileError(f"seq {it.seq} after {plan.items[k - 1].seq}: items must be numbered consecutively", path=path)
        if it.mission_type != MISSION:
            raise MissionFileError(f"mission_type {it.mission_type}: a .plan mission holds mission items only", path=path)
        params = [
            _json_float(v, f"{path}.params[{i}]")
            for i, v in enumerate((it.param1, it.param2, it.param3, it.param4))
        ]
        params += [_json_xy(it.x, it.frame), _json_xy(it.y, it.frame), _json_float(it.z, f"{path}.params[6]")]
        obj: dict[str, Any] = {
            "autoContinue": bool(it.autocontinue),
            "command": it.command,
            "doJumpId": it.seq,
            "frame": it.frame,
            "params": params,
            "type": "SimpleItem",
        }
        if it.command in _ALT_COMMANDS and it.frame in _ALT_MODE:
            obj |= {"AMSLAltAboveTerrain": None, "Altitude": params[6], "AltitudeMode": _ALT_MODE[it.frame]}
        items.append(obj)
    doc = {
        "fileType": "Plan",
        "geoFence": {
            "circles": [
                {"circle": {"center": list(c.center), "radius": c.radius}, "inclusion": c.inclusion, "version": 1}
                for c in plan.fence_circles
            ],
            "polygons": [
                {"inclusion": p.inclusion, "polygon": [list(v) for v in p.vertices], "version": 1}
                for p in plan.fence_polygons
            ],
            "version": 2,
            **({"breachReturn": list(plan.breach_return)} if plan.breach_return is not None else {}),
        },
        "groundStation": plan.ground_station,
        "mission": {
            "cruiseSpeed": _plain(plan.cruise_speed),
            "firmwareType": plan.firmware_type,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": _plain(plan.hover_speed),
            "items": items,
            "plannedHomePosition": [float(v) for v in plan.planned_home],
            "vehicleType": plan.vehicle_type,
            "version": 2,
        },
        "rallyPoints": {"points": [list(p) for p in plan.rally_points], "version": 2},
        "version": 1,
    }
    try:
        return json.dumps(doc, indent=4, sort_keys=True, allow_nan=False) + "\n"
    except ValueError as err:  # a non-finite home, speed or fence number
        raise MissionFileError(f"cannot write a non-finite number into JSON: {err}") from None


def _json_float(v: float, path: str) -> float | int | None:
    """A float32 field as JSON: null for NaN, the shortest decimal that reads back to the same float32."""
    if math.isnan(v):
        return None
    if math.isinf(v):
        raise MissionFileError(f"{v} cannot be written: JSON has no infinity", path=path)
    return _plain(float(np.format_float_positional(np.float32(v), unique=True, trim="-")))


def _json_xy(v: int, frame: int) -> float | int | None:
    f = xy_to_file(v, frame)
    if math.isnan(f):
        return None
    if frame in GLOBAL_FRAMES:
        return f  # degE7 / 1e7: repr reads back to the same integer after * 1e7 and rounding
    return _plain(f)


def _plain(v: float) -> float | int:
    # QGC writes 15, not 15.0; both read back as the same number.
    return int(v) if float(v).is_integer() and abs(v) < 2**53 else float(v)

