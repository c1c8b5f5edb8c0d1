"""Mission file formats: round trips (hypothesis), real-looking files, and errors that say where."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.formats import MissionFileError
from gcs.formats._common import NAN_XY
from gcs.formats.qgc_plan import (
    FenceCircle,
    FencePolygon,
    QgcPlan,
    dump_plan,
    parse_plan,
)
from gcs.formats.waypoints import dump_waypoints, parse_waypoints
from gcs.protocol.mission import MissionItemInt

FAST = settings(max_examples=int(os.environ.get("HYP_N", "25")) * 4, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])

GLOBAL = (0, 3, 5, 6, 10, 11)
LOCAL = (1, 4, 7)
OTHER = (2, 13)


def key(items: tuple[MissionItemInt, ...]) -> list[tuple]:
    """Items as comparable tuples (NaN equal to NaN)."""
    out = []
    for it in items:
        row = []
        for f in ("seq", "frame", "command", "current", "autocontinue", "param1", "param2", "param3", "param4",
                  "x", "y", "z", "mission_type"):
            v = getattr(it, f)
            row.append("nan" if isinstance(v, float) and math.isnan(v) else v)
        out.append(tuple(row))
    return out


f32_finite_or_nan = st.floats(width=32, allow_nan=True, allow_infinity=False)


@st.composite
def xy(draw: st.DrawFn, frame: int, degrees: int = 180) -> int:
    if draw(st.integers(0, 9)) == 0:
        return NAN_XY
    if frame in GLOBAL:  # a latitude (degrees 90) or a longitude
        return draw(st.integers(-degrees * 10_000_000, degrees * 10_000_000))
    return draw(st.integers(-(2**31), 2**31 - 2))


@st.composite
def items(draw: st.DrawFn, first: int = 0, plan: bool = False) -> tuple[MissionItemInt, ...]:
    n = draw(st.integers(0, 12))
    fl = f32_finite_or_nan  # neither format holds an infinite parameter (check_file_item)
    out = []
    for k in range(n):
        frame = draw(st.sampled_from(GLOBAL + LOCAL + OTHER))
        out.append(MissionItemInt(
            first + k, frame, draw(st.integers(0, 65535)), 0 if plan else draw(st.integers(0, 1)),
            draw(st.integers(0, 1)), draw(fl), draw(fl), draw(fl), draw(fl), draw(xy(frame, 90)), draw(xy(frame)), draw(fl),
        ))
    return tuple(out)


# --------------------------------------------------------------------------- .waypoints


@FAST
@given(items())
def test_waypoints_round_trip(its: tuple[MissionItemInt, ...]) -> None:
    text = dump_waypoints(its)
    assert text.startswith("QGC WPL 110\n")
    assert key(parse_waypoints(text)) == key(its)


def test_waypoints_mission_planner_file() -> None:
    # As Mission Planner writes it: CRLF, home on line 0 in frame 0, frame 3 waypoints, a DO command.
    text = (
        "QGC WPL 110\r\n"
        "0\t1\t0\t16\t0\t0\t0\t0\t-35.363262\t149.165237\t584.090027\t1\r\n"
        "1\t0\t3\t22\t15.00000000\t0.00000000\t0.00000000\t0.00000000\t-35.36287460\t149.16517920\t40.000000\t1\r\n"
        "2\t0\t3\t16\t0 0 0 0 -35.36 149.16 100 1\r\n"  # spaces, as some tools write
        "\r\n"
        "3\t0\t0\t178\t0\t20\t-1\t0\t0\t0\t0\t1\r\n"
    )
    its = parse_waypoints(text)
    assert [i.seq for i in its] == [0, 1, 2, 3]
    assert its[0].frame == 0 and its[0].current == 1 and its[0].x == -353632620 and its[0].y == 1491652370
    assert its[1].frame == 3 and its[1].command == 22 and its[1].x == -353628746  # frame kept, degE7
    assert its[2].x == -353600000 and its[2].z == 100.0
    assert its[3].command == 178 and its[3].param2 == 20.0
    out = dump_waypoints(its)
    assert "\t-35.36287460\t149.16517920\t" in out  # 8 decimals
    assert key(parse_waypoints(out)) == key(its)


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("", 1, "empty"),
        ("QGC WPL 120\n", 1, "unsupported version"),
        ("hello\n", 1, "first line"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\n", 2, "11 fields"),
        ("QGC WPL 110\n0\t1\t0\t16\tx\t0\t0\t0\t1\t2\t3\t1\n", 2, "param1"),
        ("QGC WPL 110\n0\t1\t0.5\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", 2, "frame"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n# c\n2\t0\t3\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", 4, "out of order"),
        ("QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t250\t2\t3\t1\n", 2, "does not fit"),
        ("QGC WPL 110\n0\t1\t2\t178\t0\t0\t0\t0\t1.5\t0\t0\t1\n", 2, "not an integer"),
        ("QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\tinf\t2\t3\t1\n", 2, "not finite"),
        ("QGC WPL 110\n0\t1\t3\t70000\t0\t0\t0\t0\t1\t2\t3\t1\n", 2, "command"),
    ],
)
def test_waypoints_errors_name_the_line(text: str, line: int, words: str) -> None:
    with pytest.raises(MissionFileError) as exc:
        parse_waypoints(text)
    assert exc.value.line == line
    assert f"line {line}:" in str(exc.value) and words in str(exc.value)


def test_waypoints_dump_refuses_gaps() -> None:
    it = MissionItemInt(1, 3, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(MissionFileError, match="numbers its lines"):
        dump_waypoints((it,))


# --------------------------------------------------------------------------- .plan

latlon = st.tuples(st.floats(-90, 90), st.floats(-180, 180))


@st.composite
def plans(draw: st.DrawFn) -> QgcPlan:
    return QgcPlan(
        items=draw(items(first=1, plan=True)),
        planned_home=(*draw(latlon), draw(st.floats(-500, 9000))),
        firmware_type=draw(st.sampled_from([0, 3, 12])),
        vehicle_type=draw(st.sampled_from([1, 2, 20])),
        cruise_speed=draw(st.floats(0.5, 60)),
        hover_speed=draw(st.floats(0.5, 30)),
        ground_station=draw(st.text(max_size=12)),
        fence_circles=tuple(FenceCircle(c, r, inc) for c, r, inc in draw(
            st.lists(st.tuples(latlon, st.floats(1, 1e5), st.booleans()), max_size=2))),
        fence_polygons=tuple(FencePolygon(tuple(v), inc) for v, inc in draw(
            st.lists(st.tuples(st.lists(latlon, min_size=3, max_size=6), st.booleans()), max_size=2))),
        rally_points=tuple((*ll, a) for ll, a in draw(st.lists(st.tuples(latlon, st.floats(0, 500)), max_size=3))),
    )


@FAST
@given(plans())
def test_plan_round_trip(plan: QgcPlan) -> None:
    text = dump_plan(plan)
    back = parse_plan(text)
    assert key(back.items) == key(plan.items)
    assert back.planned_home == plan.planned_home
    assert (back.firmware_type, back.vehicle_type, back.cruise_speed, back.hover_speed, back.ground_station) == (
        plan.firmware_type, plan.vehicle_type, plan.cruise_speed, plan.hover_speed, plan.ground_station)
    assert back.fence_circles == plan.fence_circles and back.fence_polygons == plan.fence_polygons
    assert back.rally_points == plan.rally_points


def test_plan_layout_follows_qgc() -> None:
    it = (MissionItemInt(1, 3, 22, 0, 1, 15, 0, 0, math.nan, 473977419, 85455938, 50.0),
          MissionItemInt(2, 6, 16, 0, 1, 0, 10, 0, math.nan, 473980000, 85460000, 50.0),
          MissionItemInt(3, 2, 20, 0, 1, 0, 0, 0, 0, 0, 0, 0.0))
    doc = json.loads(dump_plan(QgcPlan(it, (47.3977419, 8.5455938, 488.0))))
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    m = doc["mission"]
    assert m["version"] == 2 and m["firmwareType"] == 3 and m["plannedHomePosition"] == [47.3977419, 8.5455938, 488.0]
    first = m["items"][0]
    assert first["type"] == "SimpleItem" and first["autoContinue"] is True and first["doJumpId"] == 1
    assert first["params"] == [15, 0, 0, None, 47.3977419, 8.5455938, 50]  # NaN -> null, lat/lon in 4..5
    assert first["AltitudeMode"] == 1 and first["Altitude"] == 50
    assert "AltitudeMode" not in m["items"][2]  # RTL has no position
    assert doc["geoFence"]["version"] == 2 and doc["rallyPoints"]["version"] == 2


def test_plan_reads_qgc_v2_items_with_coordinate() -> None:
    doc = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
           "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 15, "hoverSpeed": 5,
                       "plannedHomePosition": [48.1351, 11.582, 120],
                       "items": [{"type": "SimpleItem", "autoContinue": True, "command": 16, "frame": 3,
                                  "params": [5, 0, 0, None], "coordinate": [48.1451, 11.592, 100]}]}}
    p = parse_plan(json.dumps(doc))
    assert p.items[0].seq == 1 and p.items[0].x == 481451000 and p.items[0].z == 100.0
    assert math.isnan(p.items[0].param4) and p.firmware_type == 12 and p.rally_points == ()


def _doc(**mission: object) -> dict:
    base = {"version": 2, "firmwareType": 3, "vehicleType": 1, "cruiseSpeed": 15, "hoverSpeed": 5,
            "plannedHomePosition": [47.0, 8.0, 400.0], "items": []}
    base.update(mission)
    return {"fileType": "Plan", "version": 1, "groundStation": "x", "mission": base}


ITEM = {"type": "SimpleItem", "autoContinue": True, "command": 16, "frame": 3, "params": [0, 0, 0, 0, 47, 8, 50]}


@pytest.mark.parametrize(
    "doc, path, words",
    [
        ({"fileType": "Mission", "version": 1}, "fileType", "Plan"),
        ({**_doc(), "version": 2}, "version", "unsupported version"),
        ({"fileType": "Plan", "version": 1}, "$", "missing key 'mission'"),
        (_doc(version=1), "mission.version", "unsupported"),
        (_doc(plannedHomePosition=[8.0]), "mission.plannedHomePosition", "[lat, lon, alt]"),
        (_doc(plannedHomePosition=[120.0, 8.0, 1.0]), "mission.plannedHomePosition", "lat first"),
        (_doc(items={}), "mission.items", "list"),
        (_doc(items=[{**ITEM, "type": "ComplexItem", "complexItemType": "survey"}]), "mission.items[0]", "ComplexItem"),
        (_doc(items=[ITEM, {**ITEM, "params": [0, 0, 0]}]), "mission.items[1].params", "7 values"),
        (_doc(items=[{**ITEM, "params": [0, "a", 0, 0, 47, 8, 50]}]), "mission.items[0].params[1]", "number or null"),
        (_doc(items=[{**ITEM, "params": [0, 0, 0, 0, 470, 8, 50]}]), "mission.items[0].params[4]", "does not fit"),
        (_doc(items=[{**ITEM, "autoContinue": 1}]), "mission.items[0].autoContinue", "true or false"),
        (_doc(items=[{k: v for k, v in ITEM.items() if k != "command"}]), "mission.items[0]", "missing key 'command'"),
        ({**_doc(), "geoFence": {"version": 2, "circles": [{"circle": {"center": [1, 2], "radius": -1}}]}},
         "geoFence.circles[0].circle.radius", "> 0"),
    ],
)
def test_plan_errors_name_the_path(doc: dict, path: str, words: str) -> None:
    with pytest.raises(MissionFileError) as exc:
        parse_plan(json.dumps(doc))
    assert exc.value.path == path, str(exc.value)
    assert str(exc.value).startswith(f"{path}: ") and words in str(exc.value)


def test_plan_bad_json_names_the_line() -> None:
    with pytest.raises(MissionFileError, match=r"line 3: not JSON") as exc:
        parse_plan('{\n "fileType": "Plan",\n oops}')
    assert exc.value.line == 3


def test_plan_dump_refuses_infinity() -> None:
    it = MissionItemInt(1, 3, 16, 0, 1, math.inf, 0, 0, 0, 0, 0, 0)
    with pytest.raises(MissionFileError, match=r"params\[0\].*infinity"):
        dump_plan(QgcPlan((it,), (0.0, 0.0, 0.0)))


def test_float32_text_is_exact() -> None:
    from gcs.formats._common import float32_text

    for v in np.float32([0.1, 1e-9, 3.4e38, -2.5, 1 / 3, 123456.789]):
        assert np.float32(float(float32_text(float(v), 8))) == v


# --------------------------------------------------------------------------- fence and rally items


def test_a_files_item_rules_name_the_broken_one() -> None:
    head = "QGC WPL 110\n"
    for line, want in (("0\t2\t0\t16\t0\t0\t0\t0\t47\t8\t40\t1", "current must be 0 or 1"),
                       ("0\t0\t0\t16\t0\t0\t0\t0\t47\t8\t40\t7", "autocontinue must be 0 or 1"),
                       ("0\t0\t0\t16\tinf\t0\t0\t0\t47\t8\t40\t1", "param1 inf is infinite"),
                       ("0\t0\t3\t16\t0\t0\t0\t0\t47\t8\t-inf\t1", "param7 -inf is infinite"),
                       ("0\t0\t3\t16\t0\t0\t0\t0\t91\t8\t40\t1", "latitude 91.0 is outside"),
                       ("0\t0\t6\t16\t0\t0\t0\t0\t47\t181\t40\t1", "longitude 181.0 is outside")):
        with pytest.raises(MissionFileError, match=f"line 2: {want}"):
            parse_waypoints(head + line + "\n")
    # A local frame's x/y are metres, not degrees; NaN is "unset" anywhere.
    (it,) = parse_waypoints(head + "0\t0\t1\t16\tnan\t0\t0\t0\t500\t-900\t40\t1\n")
    assert it.x == 5_000_000 and math.isnan(it.param1)


def test_fence_and_rally_items_round_trip_with_their_shapes() -> None:
    from gcs.formats.fence_rally import (
        fence_from_items,
        fence_items,
        rally_from_items,
        rally_items,
    )
    from gcs.formats.qgc_plan import FenceCircle, FencePolygon
    from gcs.protocol.dialect import mavlink as M

    polygons = (FencePolygon(((47.0, 8.0), (47.0, 8.1), (47.1, 8.1)), True),
                FencePolygon(((47.02, 8.02), (47.02, 8.03), (47.03, 8.03), (47.03, 8.02)), False))
    circles = (FenceCircle((47.05, 8.05), 25.0, False),)
    breach = (47.01, 8.01, 60.0)
    items = fence_items(circles, polygons, breach)
    assert [it.seq for it in items] == list(range(9)) and {it.mission_type for it in items} == {1}
    assert [it.command for it in items].count(M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION) == 4
    assert items[0].param1 == 3 and items[3].param1 == 4 and items[7].param1 == 25.0
    assert items[8].command == M.MAV_CMD_NAV_FENCE_RETURN_POINT and items[8].frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert fence_from_items(items) == (circles, polygons, breach)
    assert fence_from_items(items[:8]) == (circles, polygons, None)
    with pytest.raises(MissionFileError, match="polygon of 4 vertices"):
        fence_from_items(items[:6])  # the exclusion cut short
    from dataclasses import replace

    with pytest.raises(MissionFileError, match="no vertex count or radius"):
        fence_from_items([replace(items[0], param1=float("nan"))])
    with pytest.raises(MissionFileError, match="not relative to home"):
        fence_from_items([replace(items[8], frame=M.MAV_FRAME_GLOBAL)])
    points = ((47.0, 8.0, 30.0), (47.5, 8.5, 45.5))
    rally = rally_items(points)
    assert {it.mission_type for it in rally} == {2} and rally_from_items(rally) == points
    with pytest.raises(MissionFileError, match="not a rally point"):
        rally_from_items(items[:1])
    with pytest.raises(MissionFileError, match="rally point 0 is in frame 0"):
        rally_from_items([replace(rally[0], frame=M.MAV_FRAME_GLOBAL)])  # AMSL: a .plan would misread it


def test_a_plans_fence_is_read_past_a_survey_and_keeps_its_return_point() -> None:
    from gcs.formats.qgc_plan import dump_plan, parse_plan

    doc = {"fileType": "Plan", "version": 1,
           "mission": {"version": 2, "plannedHomePosition": [47.0, 8.0, 400.0],
                       "items": [{"type": "ComplexItem", "complexItemType": "survey"}]},
           "geoFence": {"version": 2, "breachReturn": [47.01, 8.01, 50.0], "circles": [],
                        "polygons": [{"inclusion": True, "version": 1, "polygon": [[47, 8], [47, 8.1], [47.1, 8.1]]}]}}
    with pytest.raises(MissionFileError, match="ComplexItem"):
        parse_plan(json.dumps(doc))
    plan = parse_plan(json.dumps(doc), items=False)
    assert plan.breach_return == (47.01, 8.01, 50.0) and len(plan.fence_polygons) == 1
    assert parse_plan(dump_plan(plan)).breach_return == plan.breach_return
    with pytest.raises(MissionFileError, match="not a plan"):
        parse_plan('{"fileType": "Plan", "version": 1' + "9" * 5000 + "}")


def test_a_non_positional_commands_params_are_not_taken_for_a_position() -> None:
    # Mission Planner writes frame 3 for every line: a gimbal command's flags (92) in PARAM5 are no latitude.
    (it,) = parse_waypoints("QGC WPL 110\n0\t0\t3\t1000\t10\t0\t0\t0\t92\t0\t0\t1\n")
    assert it.command == 1000 and it.x == 920_000_000
