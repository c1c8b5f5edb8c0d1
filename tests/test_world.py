"""World file format: bundled worlds, local frame, and every validation rule."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Point

from sitl_stub.world import (
    LocalFrame,
    World,
    WorldError,
    bundled_worlds,
    diameter,
    load_world,
    parse_world,
    world_path,
)
from sitl_stub.worlds import generate

HOME = (8.55, 47.40, 440.0)
FRAME = LocalFrame(*HOME)

# --------------------------------------------------------------------------
# Builders: small worlds written in ENU metres, stored as lon/lat.


def ring(xy: list[tuple[float, float]], close: bool = True) -> list[list[float]]:
    arr = np.asarray(xy, dtype=float)
    lon, lat = FRAME.to_lonlat(arr[:, 0], arr[:, 1])
    out = [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]
    return out + [out[0]] if close else out


def square(x0: float, y0: float, x1: float, y1: float) -> list[list[list[float]]]:
    return [ring([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])]


def feature(role: str | None, geometry: Any, **props: Any) -> dict[str, Any]:
    properties: dict[str, Any] = dict(props)
    if role is not None:
        properties["role"] = role
    return {"type": "Feature", "properties": properties, "geometry": geometry}


def poly(coords: Any) -> dict[str, Any]:
    return {"type": "Polygon", "coordinates": coords}


def area_feature(**overrides: Any) -> dict[str, Any]:
    props: dict[str, Any] = {"name": "field", "home": list(HOME)}
    props.update(overrides)
    return feature("area", poly(square(-500, -100, 500, 900)), **props)


def obstacle(x0: float, y0: float, x1: float, y1: float, **props: Any) -> dict[str, Any]:
    return feature("obstacle", poly(square(x0, y0, x1, y1)), **props)


def fc(*features: dict[str, Any]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": list(features)}


def refused(data: Any, *fragments: str) -> WorldError:
    with pytest.raises(WorldError) as info:
        parse_world(data, "w", source="world.geojson")
    msg = str(info.value)
    assert msg.startswith("world.geojson: "), msg
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"
    return info.value


# --------------------------------------------------------------------------
# Bundled worlds


def test_bundled_world_names() -> None:
    assert set(bundled_worlds()) >= {"default", "convex", "concave", "thin"}
    assert world_path("default").name == "default.geojson"
    with pytest.raises(WorldError, match="no bundled world named 'nope'"):
        world_path("nope")


@pytest.mark.parametrize("name", ["default", "convex", "concave", "thin"])
def test_bundled_world_loads_and_is_flyable(name: str) -> None:
    w = load_world(name)
    assert isinstance(w, World) and w.name == name
    assert w.home == HOME
    assert 900 < diameter(w.area) < 1500  # about 1 km across
    home = Point(0.0, 0.0)
    assert w.area.exterior.distance(home) < 120  # home near an edge
    close = {frozenset({"barn", "silo"})} if name == "default" else set()
    for i, a in enumerate(w.obstacles):
        assert a.polygon.distance(w.area.exterior) >= 60
        assert a.polygon.distance(home) >= 50
        spacing = np.hypot(*np.diff(np.asarray(a.polygon.exterior.coords), axis=0).T)
        assert spacing.max() < 2.2  # dense boundary: curved shapes stay curved
        for b in w.obstacles[i + 1 :]:
            gap = a.polygon.distance(b.polygon)
            if frozenset({a.name, b.name}) in close:
                assert 8 <= gap <= 15
            else:
                assert gap >= 100, (a.name, b.name, gap)


def test_default_world_is_a_mix() -> None:
    w = load_world("default")
    assert 4 <= len(w.obstacles) <= 6
    solidity = {o.name: o.polygon.area / o.polygon.convex_hull.area for o in w.obstacles}
    assert min(solidity.values()) < 0.95  # at least one concave obstacle
    assert solidity["pond"] > 0.999
    assert 60 <= diameter(w.obstacles[0].polygon) <= 120


def test_thin_world_is_thin() -> None:
    for o in load_world("thin").obstacles:
        # Mean width ~ 2 * area / perimeter for a thin band.
        assert 2 * o.polygon.area / o.polygon.length < 16, o.name


def test_committed_worlds_match_the_generator() -> None:
    for name, expected in generate.build_all().items():
        stored = json.loads(world_path(name).read_text())
        assert [f["properties"] for f in stored["features"]] == [
            f["properties"] for f in expected["features"]
        ]
        for fs, fe in zip(stored["features"], expected["features"], strict=True):
            a = np.asarray(fs["geometry"]["coordinates"][0])
            b = np.asarray(fe["geometry"]["coordinates"][0])
            assert a.shape == b.shape
            assert np.abs(a - b).max() < 1e-7, f"regenerate: python -m sitl_stub.worlds.generate ({name})"


def test_load_world_from_a_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.geojson"
    path.write_text(json.dumps(fc(area_feature(), obstacle(100, 100, 150, 150, name="box"))))
    for source in (path, str(path)):
        w = load_world(source)
        assert w.name == "mine"
        assert [o.name for o in w.obstacles] == ["box"]
        assert w.obstacles[0].id == 1  # its feature index, having no id property
        assert w.obstacles[0].polygon.bounds == pytest.approx((100, 100, 150, 150), abs=1e-6)


def test_world_round_trips_through_geojson() -> None:
    w = load_world("concave")
    again = parse_world(json.loads(json.dumps(w.to_geojson())), "concave")
    assert [o.id for o in again.obstacles] == [o.id for o in w.obstacles]
    for a, b in zip(again.obstacles, w.obstacles, strict=True):
        assert shapely.hausdorff_distance(a.polygon, b.polygon) < 1e-6
    assert w.obstacle_union.area == pytest.approx(sum(o.polygon.area for o in w.obstacles))


# --------------------------------------------------------------------------
# Local frame


def test_frame_origin_and_scale() -> None:
    x, y = FRAME.to_enu(HOME[0], HOME[1])
    assert (float(x), float(y)) == pytest.approx((0.0, 0.0), abs=1e-9)
    _, y = FRAME.to_enu(HOME[0], HOME[1] + 0.01)
    assert float(y) == pytest.approx(1112.0, rel=2e-3)  # ~111 km per degree of latitude
    xs, ys = FRAME.to_enu(np.full((3, 4), HOME[0]), np.full((3, 4), HOME[1]))
    assert xs.shape == ys.shape == (3, 4) and xs.dtype == np.float64
    lon, lat, alt = FRAME.to_geodetic(10.0, 20.0, 100.0)
    assert float(alt) == pytest.approx(540.0)
    assert np.allclose(FRAME.from_geodetic(lon, lat, alt), (10.0, 20.0, 100.0), atol=1e-6)


origins = st.tuples(
    st.floats(-180, 180), st.floats(-80, 80), st.floats(-100, 5000)
).map(lambda t: LocalFrame(*t))
metres = st.floats(-5000, 5000)


@settings(max_examples=60, deadline=None)
@given(origins, st.lists(st.tuples(metres, metres), min_size=1, max_size=20))
def test_frame_round_trip_enu_lonlat_enu(frame: LocalFrame, pts: list[tuple[float, float]]) -> None:
    xy = np.asarray(pts)
    lon, lat = frame.to_lonlat(xy[:, 0], xy[:, 1])
    x, y = frame.to_enu(lon, lat)
    assert np.hypot(x - xy[:, 0], y - xy[:, 1]).max() < 1e-3


@settings(max_examples=60, deadline=None)
@given(origins, st.lists(st.tuples(st.floats(-0.04, 0.04), st.floats(-0.04, 0.04)), min_size=1, max_size=20))
def test_frame_round_trip_lonlat_enu_lonlat(frame: LocalFrame, offsets: list[tuple[float, float]]) -> None:
    d = np.asarray(offsets)
    lon0 = frame.lon + d[:, 0] / max(math.cos(math.radians(frame.lat)), 0.1)
    lat0 = frame.lat + d[:, 1]
    x, y = frame.to_enu(lon0, lat0)
    lon, lat = frame.to_lonlat(x, y)
    north = (lat - lat0) * 111_320.0
    dlon = (lon - lon0 + 180.0) % 360.0 - 180.0  # lon comes back in [-180, 180]
    east = dlon * 111_320.0 * math.cos(math.radians(frame.lat))
    assert np.hypot(north, east).max() < 1e-3


# --------------------------------------------------------------------------
# Validation rules: each names the feature and the rule


def test_minimal_world_is_accepted() -> None:
    w = parse_world(fc(area_feature()), "w")
    assert w.obstacles == () and w.area.contains(Point(0, 0))


def test_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(WorldError, match="world file not found.*bundled worlds: .*default"):
        load_world(tmp_path / "missing.geojson")
    with pytest.raises(WorldError, match="not found"):
        load_world("no_such_world")


def test_not_json_says_where(tmp_path: Path) -> None:
    path = tmp_path / "bad.geojson"
    path.write_text('{"type": "FeatureCollection",\n "features": [,]}')
    with pytest.raises(WorldError, match=r"bad.geojson: not JSON: .* at line 2 column \d+"):
        load_world(path)


@pytest.mark.parametrize("text, rule", [
    ("[" * 100_000 + "]" * 100_000, "JSON nested too deeply"),
    ('{"type": "FeatureCollection", "features": [], "n": ' + "9" * 5000 + "}", "not JSON we can read"),
])
def test_json_python_cannot_hold_is_refused(tmp_path: Path, text: str, rule: str) -> None:
    path = tmp_path / "deep.geojson"
    path.write_text(text)
    with pytest.raises(WorldError, match=f"deep.geojson: {rule}"):
        load_world(path)


@pytest.mark.parametrize(
    "data", [[], {"type": "Feature"}, {"features": []}, "FeatureCollection"]
)
def test_not_a_feature_collection(data: Any) -> None:
    refused(data, "must be a GeoJSON FeatureCollection")


def test_features_must_be_features() -> None:
    refused({"type": "FeatureCollection", "features": {}}, '"features" must be a list')
    err = refused(fc(area_feature(), {"type": "Point"}), "feature 1", "not a GeoJSON Feature")
    assert err.feature == 1
    bad = area_feature()
    bad["properties"] = ["role", "area"]
    refused(fc(bad), "feature 0", '"properties" must be an object')


def test_missing_area() -> None:
    refused(fc(obstacle(0, 100, 10, 110)), 'no feature with "role": "area"')


def test_two_areas() -> None:
    err = refused(
        fc(area_feature(), obstacle(100, 100, 150, 150), area_feature(name="second")),
        "feature 2 (name 'second')",
        "a second area",
        "feature 0 (name 'field') is already the area",
    )
    assert err.feature == 2


@pytest.mark.parametrize(
    "geometry, got",
    [
        ({"type": "MultiPolygon", "coordinates": [square(-500, -100, 500, 900)]}, "'MultiPolygon'"),
        ({"type": "Point", "coordinates": [8.55, 47.4]}, "'Point'"),
    ],
)
def test_area_must_be_a_polygon(geometry: dict[str, Any], got: str) -> None:
    f = area_feature()
    f["geometry"] = geometry
    refused(fc(f), "feature 0 (name 'field')", "area must be a Polygon", got)


def test_area_without_geometry() -> None:
    f = area_feature()
    f["geometry"] = None
    refused(fc(f), "feature 0 (name 'field')", "area has no geometry")


def test_home_missing() -> None:
    f = area_feature()
    del f["properties"]["home"]
    refused(fc(f), "feature 0 (name 'field')", 'area has no "home" property')


@pytest.mark.parametrize(
    "home", [[8.55, 47.4], ["8.55", 47.4, 440], [8.55, 47.4, float("nan")], [8.55, 47.4, True], "here",
             [8.55, 47.4, 10**400]]
)
def test_home_malformed(home: Any) -> None:
    refused(fc(area_feature(home=home)), "feature 0 (name 'field')", '"home" must be [lon, lat, alt_m]')


@pytest.mark.parametrize("alt", [1e300, -1e300, 1e6, -5000.0])
def test_home_altitude_out_of_range(alt: float) -> None:
    refused(fc(area_feature(home=[HOME[0], HOME[1], alt])), "feature 0", "home altitude", "out of range")


def test_home_not_lonlat() -> None:
    refused(fc(area_feature(home=[683_000.0, 247_000.0, 440.0])), "feature 0", "home", "projected metres")


def test_home_outside_area() -> None:
    lon, lat = FRAME.to_lonlat(0.0, -300.0)
    refused(
        fc(area_feature(home=[float(lon), float(lat), 440.0])),
        "feature 0 (name 'field')",
        "is not inside the area",
    )


def test_home_inside_obstacle() -> None:
    refused(
        fc(area_feature(), obstacle(-20, -20, 20, 20, name="shed")),
        "feature 1 (name 'shed')",
        "obstacle contains home",
    )


def test_obstacle_geometry_type() -> None:
    line = feature("obstacle", {"type": "LineString", "coordinates": ring([(0, 100), (50, 100)], close=False)}, name="fence")
    refused(fc(area_feature(), line), "feature 1 (name 'fence')", "obstacle must be a Polygon or MultiPolygon", "'LineString'")
    refused(fc(area_feature(), feature("obstacle", None, name="ghost")), "feature 1 (name 'ghost')", "obstacle has no geometry")


def test_multipolygon_obstacle_is_accepted() -> None:
    geom = {"type": "MultiPolygon", "coordinates": [square(100, 100, 150, 150), square(200, 100, 250, 150)]}
    w = parse_world(fc(area_feature(), feature("obstacle", geom, name="pair")), "w")
    assert w.obstacles[0].polygon.geom_type == "MultiPolygon"
    assert w.obstacles[0].polygon.area == pytest.approx(5000, rel=1e-6)


def test_coordinate_out_of_range() -> None:
    coords = square(100, 100, 150, 150)
    coords[0][2] = [8.55, 95.0]
    refused(fc(area_feature(), feature("obstacle", poly(coords), name="pond")), "feature 1 (name 'pond')",
            "ring 0 position 2", "is not lon/lat", "latitude out of [-90, 90]")
    coords[0][2] = [190.0, 47.4]
    refused(fc(area_feature(), feature("obstacle", poly(coords), name="pond")), "ring 0 position 2",
            "out of range (|lon| <= 180, |lat| <= 90)")


def test_coordinates_in_projected_metres() -> None:
    metres = [[[2683000.0, 1247000.0], [2683100.0, 1247000.0], [2683100.0, 1247100.0], [2683000.0, 1247000.0]]]
    refused(fc(area_feature(), feature("obstacle", poly(metres), id=7)), "feature 1 (id 7)",
            "ring 0 position 0", "looks like projected metres")


def test_coordinate_not_finite() -> None:
    coords = square(100, 100, 150, 150)
    coords[0][1] = [float("inf"), 47.4]
    refused(fc(area_feature(), feature("obstacle", poly(coords), name="pond")), "feature 1 (name 'pond')",
            "ring 0 position 1 is not finite")


def test_coordinate_too_large_for_a_float() -> None:
    coords = square(100, 100, 150, 150)
    coords[0][1] = [10**400, 47]
    refused(fc(area_feature(), feature("obstacle", poly(coords), name="pond")), "feature 1 (name 'pond')",
            "ring 0 position 1 is not finite")


@pytest.mark.parametrize("pos", [[8.55], ["8.55", 47.4], None, [True, 47.4]])
def test_position_not_numbers(pos: Any) -> None:
    coords = square(100, 100, 150, 150)
    coords[0][1] = pos
    refused(fc(area_feature(), feature("obstacle", poly(coords), name="pond")), "feature 1 (name 'pond')",
            "ring 0 position 1 must be [lon, lat] numbers")


def test_polygon_self_intersecting() -> None:
    bowtie = [ring([(100, 100), (200, 200), (200, 100), (100, 200)])]
    refused(fc(area_feature(), feature("obstacle", poly(bowtie), name="bowtie")), "feature 1 (name 'bowtie')",
            "polygon is not valid (rings must not self-intersect)", "Self-intersection")


def test_polygon_too_few_points() -> None:
    two = [ring([(100, 100), (200, 200), (100, 100)])]
    refused(fc(area_feature(), feature("obstacle", poly(two), name="sliver")), "feature 1 (name 'sliver')",
            "ring 0 has fewer than 3 distinct points")
    refused(fc(area_feature(), feature("obstacle", poly([]), name="empty")), "feature 1 (name 'empty')",
            "coordinates must be a non-empty list")


def test_polygon_without_area() -> None:
    flat = [ring([(100, 100), (150, 100), (200, 100)])]
    refused(fc(area_feature(), feature("obstacle", poly(flat), name="flat")), "feature 1 (name 'flat')",
            "less than 1 m2 (degenerate)")


def test_open_ring_is_closed_for_you() -> None:
    open_ring = [ring([(100, 100), (150, 100), (150, 150), (100, 150)], close=False)]
    w = parse_world(fc(area_feature(), feature("obstacle", poly(open_ring), name="open")), "w")
    assert w.obstacles[0].polygon.area == pytest.approx(2500, rel=1e-6)


def test_obstacle_outside_area() -> None:
    refused(fc(area_feature(), obstacle(600, 100, 650, 150, name="pond")), "feature 1 (name 'pond')",
            "obstacle is outside the area")


def test_obstacle_crossing_or_touching_area_boundary() -> None:
    refused(fc(area_feature(), obstacle(450, 100, 550, 150, name="pond")), "feature 1 (name 'pond')",
            "obstacle is not strictly inside the area")
    refused(fc(area_feature(), obstacle(450, 100, 500, 150, name="pond")), "not strictly inside the area")


def test_world_too_large() -> None:
    big = area_feature()
    big["geometry"] = poly(square(-30_000, -100, 30_000, 900))
    refused(fc(big), "feature 0 (name 'field')", "km across, more than the 50 km")


def test_obstacles_must_be_disjoint() -> None:
    refused(
        fc(area_feature(), obstacle(100, 100, 150, 150, name="a"), obstacle(140, 140, 190, 190, name="b")),
        "feature 2 (name 'b')", "overlaps or touches feature 1 (name 'a')", "obstacles must be disjoint",
    )
    refused(
        fc(area_feature(), obstacle(100, 100, 150, 150, name="a"), obstacle(150, 100, 200, 150, name="b")),
        "obstacles must be disjoint",
    )
    # Close is fine: 1 m apart.
    w = parse_world(fc(area_feature(), obstacle(100, 100, 150, 150), obstacle(151, 100, 200, 150)), "w")
    assert len(w.obstacles) == 2


def test_obstacle_ids_unique() -> None:
    refused(
        fc(area_feature(), obstacle(100, 100, 150, 150, id=3), obstacle(300, 100, 350, 150, id=3, name="dup")),
        "feature 2 (id 3, name 'dup')", "obstacle id 3 is already used by feature 1 (id 3)",
    )


def test_other_roles_and_roleless_features_are_ignored() -> None:
    junk = {"type": "Feature", "properties": {"role": "label"}, "geometry": {"type": "Point", "coordinates": [1e9, 0]}}
    bare = {"type": "Feature", "properties": None, "geometry": None}
    w = parse_world(fc(junk, area_feature(), bare, obstacle(100, 100, 150, 150, name="kept", colour="red")), "w")
    assert [(o.id, o.name) for o in w.obstacles] == [(3, "kept")]


def test_world_error_is_a_value_error() -> None:
    assert issubclass(WorldError, ValueError)
