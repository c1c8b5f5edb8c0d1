"""A ``.plan``'s geofence and rally points as the items the mission protocol carries, and back.

The dev guide sends a fence and rally points with the mission protocol
(``mission_type`` FENCE and RALLY), one MISSION_ITEM_INT each:

* a polygon is one item per vertex, MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
  (or _EXCLUSION), ``param1`` the polygon's vertex count, the vertices of
  one polygon consecutive;
* a circle is one MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION (or _EXCLUSION) item,
  ``param1`` its radius in metres;
* the breach return point (QGC's ``breachReturn``, where ArduPilot's
  FENCE_ACTION RTL flies) is one MAV_CMD_NAV_FENCE_RETURN_POINT item, last;
* a rally point is one MAV_CMD_NAV_RALLY_POINT item.

Polygons and circles are written in MAV_FRAME_GLOBAL (they have no
altitude), the return point and rally points in
MAV_FRAME_GLOBAL_RELATIVE_ALT, as QGroundControl sends them. Items numbered
from 0: neither PX4 nor ArduPilot keeps a home item in front of a fence or
the rally points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from gcs.protocol.dialect import mavlink as M
from gcs.protocol.mission import FENCE, RALLY, MissionItemInt

from ._common import MissionFileError, xy_from_file, xy_to_file
from .qgc_plan import FenceCircle, FencePolygon

__all__ = ["check_items", "fence_from_items", "fence_items", "rally_from_items", "rally_items"]

_VERTEX = {True: M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, False: M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION}
_CIRCLE = {True: M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, False: M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION}
_RETURN = M.MAV_CMD_NAV_FENCE_RETURN_POINT
_RELATIVE = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


def _item(seq: int, frame: int, command: int, param1: float, lat: float, lon: float, alt: float,
          mission_type: int) -> MissionItemInt:
    try:  # the files' own degrees -> degE7 conversion, with its range check
        x, y = xy_from_file(lat, frame, "latitude"), xy_from_file(lon, frame, "longitude")
    except ValueError as err:
        raise MissionFileError(f"item {seq}: {err}") from None
    return MissionItemInt(seq, frame, command, 0, 1, param1, 0.0, 0.0, 0.0, x, y, alt, mission_type)


def fence_items(circles: Sequence[FenceCircle], polygons: Sequence[FencePolygon],
                breach_return: tuple[float, float, float] | None = None) -> list[MissionItemInt]:
    """The fence's items: every polygon's vertices, then the circles, then the return point."""
    out: list[MissionItemInt] = []
    for poly in polygons:
        for lat, lon in poly.vertices:
            out.append(_item(len(out), M.MAV_FRAME_GLOBAL, _VERTEX[poly.inclusion], float(len(poly.vertices)),
                             lat, lon, 0.0, FENCE))
    for c in circles:
        out.append(_item(len(out), M.MAV_FRAME_GLOBAL, _CIRCLE[c.inclusion], c.radius, *c.center, 0.0, FENCE))
    if breach_return is not None:
        out.append(_item(len(out), M.MAV_FRAME_GLOBAL_RELATIVE_ALT, _RETURN, 0.0, *breach_return, FENCE))
    return out


def rally_items(points: Sequence[tuple[float, float, float]]) -> list[MissionItemInt]:
    return [_item(k, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_RALLY_POINT, 0.0, lat, lon, alt, RALLY)
            for k, (lat, lon, alt) in enumerate(points)]


def _lat_lon(it: MissionItemInt) -> tuple[float, float]:
    lat, lon = xy_to_file(it.x, it.frame), xy_to_file(it.y, it.frame)
    if math.isnan(lat) or math.isnan(lon):
        raise MissionFileError(f"item {it.seq} has no position: a fence vertex, circle or rally point needs one")
    return lat, lon


def fence_from_items(items: Sequence[MissionItemInt]) -> tuple[
        tuple[FenceCircle, ...], tuple[FencePolygon, ...], tuple[float, float, float] | None]:
    """A downloaded fence as a ``.plan`` holds it: circles, polygons, return point (or None).
    `MissionFileError` for what a fence cannot hold (another command, a polygon whose vertex count
    disagrees with its items, a second return point, or one in a frame that is not relative)."""
    circles: list[FenceCircle] = []
    polygons: list[FencePolygon] = []
    breach: tuple[float, float, float] | None = None
    k = 0
    while k < len(items):
        it = items[k]
        if not math.isfinite(it.param1):
            raise MissionFileError(f"fence item {it.seq} has param1 {it.param1}: no vertex count or radius")
        inclusion = it.command in (M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION)
        if it.command in _CIRCLE.values():
            circles.append(FenceCircle(_lat_lon(it), float(it.param1), inclusion))
            k += 1
        elif it.command in _VERTEX.values():
            n = int(it.param1)
            run = items[k:k + n]
            if n < 3 or len(run) < n or any(r.command != it.command or r.param1 != it.param1 for r in run):
                raise MissionFileError(f"fence item {it.seq} starts a polygon of {it.param1:g} vertices that its "
                                       "items do not hold")
            polygons.append(FencePolygon(tuple(_lat_lon(r) for r in run), inclusion))
            k += n
        elif it.command == _RETURN and breach is None:
            breach = (*_lat_lon(it), _relative_alt(it, "fence return point"))
            k += 1
        else:
            raise MissionFileError(f"fence item {it.seq} is command {it.command}: a fence holds polygon vertices, "
                                   "circles and one return point")
    return tuple(circles), tuple(polygons), breach


def _relative_alt(it: MissionItemInt, what: str) -> float:
    """A .plan holds these altitudes above home; a vehicle's AMSL one would be read wrong, so it is refused."""
    if it.frame not in _RELATIVE:
        raise MissionFileError(f"{what} {it.seq} is in frame {it.frame}, not relative to home: a .plan holds "
                               "altitudes above home (save it as .waypoints to keep its frame)")
    return float(it.z)


def rally_from_items(items: Sequence[MissionItemInt]) -> tuple[tuple[float, float, float], ...]:
    out = []
    for it in items:
        if it.command != M.MAV_CMD_NAV_RALLY_POINT:
            raise MissionFileError(f"rally item {it.seq} is command {it.command}, not a rally point")
        out.append((*_lat_lon(it), _relative_alt(it, "rally point")))
    return tuple(out)


def check_items(items: Sequence[MissionItemInt], mission_type: int) -> None:
    """A fence's or rally points' items hold only their own commands (a mission's waypoints sent as a
    fence would be refused by the vehicle, or worse, taken); `MissionFileError` names the first other."""
    allowed = {FENCE: {*_VERTEX.values(), *_CIRCLE.values(), _RETURN}, RALLY: {M.MAV_CMD_NAV_RALLY_POINT}}.get(mission_type)
    if allowed is None:
        return
    for it in items:
        if it.command not in allowed:
            kind = "fence" if mission_type == FENCE else "rally"
            raise MissionFileError(f"item {it.seq} is command {it.command}, which a {kind} does not hold "
                                   f"(is this a mission file? --type mission)")
