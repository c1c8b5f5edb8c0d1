"""The ``QGC WPL 110`` waypoint text format (``.waypoints``: Mission Planner, MAVProxy, QGC's legacy export).

Layout: the header line ``QGC WPL 110``, then one item a line, twelve
tab-separated fields::

    seq  current  frame  command  param1  param2  param3  param4  lat  lon  alt  autocontinue

(``lat``/``lon``/``alt`` are PARAM5/6/7: x, y, z.)  By Mission Planner's
habit line ``seq 0`` is the home position (frame 0, MAV_FRAME_GLOBAL,
``current`` 1, absolute altitude); the mission proper is seq 1 on, which is
also how ArduPilot numbers it on board.  This module does not treat line
0 specially: it is an item like the others, and a caller that builds a
file from a mission numbered from 1 puts its home item in front.

Conversion to `MissionItemInt` (see `_common`): a file stores x/y as
floats -- degrees for the global frames -- whatever its frame number says:
Mission Planner writes frame 3 (MAV_FRAME_GLOBAL_RELATIVE_ALT), not the
``_INT`` frame 6.  The frame number is kept as the file has it and x/y are
converted to the MISSION_ITEM_INT integers for that frame (degE7 for global
frames, 1e-4 m for local ones, unscaled integers otherwise); dumping
converts back.  ``nan`` in lat/lon (unset) becomes `NAN_XY`.

Text written: lat/lon with 8 decimals (degE7 has 7, so the text reads back
to the same integers), params and altitude with Mission Planner's 8 and 6
decimals when those read back to the same float32, else the shortest text
that does.  So ``parse_waypoints(dump_waypoints(items)) == items`` for every
item with ``mission_type`` MISSION.

Reading is lenient where the writers differ (any whitespace between
fields, CRLF, blank lines and ``#`` comments skipped) and strict where a
guess would change the mission (the field count, numbers, int ranges,
``seq`` counting 0, 1, 2, ... in file order).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Final

from gcs.protocol.mission import MISSION, MissionItemInt

from ._common import (
    MissionFileError,
    check_file_item,
    float32_text,
    xy_from_file,
    xy_scale,
    xy_to_file,
)

__all__ = ["HEADER", "parse_waypoints", "dump_waypoints"]

HEADER: Final = "QGC WPL 110"
_FIELDS: Final = (
    "seq", "current", "frame", "command", "param1", "param2", "param3", "param4", "lat", "lon", "alt", "autocontinue",
)
_INT_FIELDS: Final = frozenset({0, 1, 2, 3, 11})


def parse_waypoints(text: str, mission_type: int = MISSION) -> tuple[MissionItemInt, ...]:
    """Items of a ``QGC WPL 110`` text, in file order, of ``mission_type`` (MAVProxy saves fences and
    rally points in the same format: their items, numbered from 0, with no home line)."""
    lines = text.removeprefix("\ufeff").splitlines()  # a BOM from a Windows editor is no part of the header
    first = next((k for k, ln in enumerate(lines) if ln.strip()), None)
    if first is None:
        raise MissionFileError(f"empty file (a .waypoints file starts with {HEADER!r})", line=1)
    head = " ".join(lines[first].split())
    if head != HEADER:
        if head.startswith("QGC WPL"):
            raise MissionFileError(f"unsupported version {head!r} (only {HEADER!r} is read)", line=first + 1)
        raise MissionFileError(f"first line must be {HEADER!r}, got {lines[first][:40]!r}", line=first + 1)
    items: list[MissionItemInt] = []
    for k in range(first + 1, len(lines)):
        raw = lines[k].strip()
        if not raw or raw.startswith("#"):
            continue
        items.append(_parse_line(raw, k + 1, len(items), mission_type))
    return tuple(items)


def _parse_line(raw: str, lineno: int, expected_seq: int, mission_type: int) -> MissionItemInt:
    fields = raw.split()
    if len(fields) != len(_FIELDS):
        raise MissionFileError(
            f"{len(fields)} fields, a waypoint line has {len(_FIELDS)}: {' '.join(_FIELDS)}", line=lineno
        )
    vals: list[float | int] = []
    for i, (name, text) in enumerate(zip(_FIELDS, fields)):
        if i in _INT_FIELDS:
            try:
                vals.append(int(text))
            except ValueError:
                raise MissionFileError(f"field {i + 1} ({name}) {_shown(text)} is not an integer", line=lineno) from None
        else:
            try:
                vals.append(float(text))
            except ValueError:
                raise MissionFileError(f"field {i + 1} ({name}) {_shown(text)} is not a number", line=lineno) from None
    seq, current, frame, command = (int(v) for v in vals[:4])
    p1, p2, p3, p4, lat, lon, alt = (float(v) for v in vals[4:11])
    autocontinue = int(vals[11])
    if seq != expected_seq:
        raise MissionFileError(
            f"seq {seq} out of order: items must be numbered 0, 1, 2, ... in file order (expected {expected_seq})",
            line=lineno,
        )
    try:
        x = xy_from_file(lat, frame, "lat (field 9)")
        y = xy_from_file(lon, frame, "lon (field 10)")
        check_file_item(current, autocontinue, (p1, p2, p3, p4, lat, lon, alt), x, y, frame, command)
        return MissionItemInt(seq, frame, command, current, autocontinue, p1, p2, p3, p4, x, y, alt, mission_type)
    except ValueError as err:
        raise MissionFileError(str(err), line=lineno) from None


def dump_waypoints(items: Iterable[MissionItemInt]) -> str:
    """``QGC WPL 110`` text for `items` (numbered 0, 1, 2, ...; one mission_type), tab-separated, LF."""
    out = [HEADER]
    kind: int | None = None
    for k, it in enumerate(items):
        if it.seq != k:
            raise MissionFileError(f"item {k} has seq {it.seq}: a .waypoints file numbers its lines 0, 1, 2, ...")
        if kind is not None and it.mission_type != kind:
            raise MissionFileError(f"item {k} has mission_type {it.mission_type}, item 0 {kind}: a .waypoints "
                                   "file holds one of mission, fence or rally")
        kind = it.mission_type
        xy = [_xy_text(v, it.frame) for v in (it.x, it.y)]
        params = [float32_text(p, 8) for p in (it.param1, it.param2, it.param3, it.param4)]
        out.append(
            "\t".join(
                [str(it.seq), str(it.current), str(it.frame), str(it.command), *params, *xy,
                 float32_text(it.z, 6), str(it.autocontinue)]
            )
        )
    return "\n".join(out) + "\n"


def _shown(text: str) -> str:
    """A field quoted in an error, cut short: a 5000-digit field must not make a 5 KB line."""
    return repr(text) if len(text) <= 40 else repr(text[:40]) + f"... ({len(text)} characters)"


def _xy_text(value: int, frame: int) -> str:
    v = xy_to_file(value, frame)
    if math.isnan(v):
        return "nan"
    if xy_scale(frame) == 1.0:
        return str(value)
    return f"{v:.8f}"
