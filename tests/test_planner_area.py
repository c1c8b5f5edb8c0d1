"""Search area loading (gcs's own reader) and the local frame."""

from __future__ import annotations

import copy
import json
import math
import os
from pathlib import Path

import numpy as np
import shapely
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.estimation.frames import LocalFrame
from gcs.geometry.coverage import hex_cover, kershner_counts
from gcs.planner.area import MAX_CIRCLES, MAX_LATTICE_CELLS, AreaError, check_radius, circle_counts, parse_area

ROOT = Path(__file__).resolve().parent.parent
WORLD = json.loads((ROOT / "sitl_stub" / "worlds" / "default.geojson").read_text())
FAST = settings(max_examples=int(os.environ.get("HYP_N", "25")) * 2, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


def area_only() -> dict:
    f = next(f for f in WORLD["features"] if f["properties"].get("role") == "area")
    return {"type": "FeatureCollection", "features": [copy.deepcopy(f)]}


def test_world_file_accepted_obstacles_ignored() -> None:
    a = parse_area(WORLD, radius=40.0)
    b = parse_area(area_only())
    assert a.home == (8.55, 47.4, 440.0) and a.name == "default"
    assert a.polygon.equals_exact(b.polygon, 1e-9)
    assert 0.8e6 < a.area_m2 < 0.9e6  # about 1.1 km x 0.9 km
    x, y = a.frame.to_enu(8.55, 47.4)
    assert abs(x) < 1e-9 and abs(y) < 1e-9
    # Projected vertices agree with the degrees read.
    back = a.frame.geom_to_lonlat(a.polygon)
    assert np.allclose(np.asarray(back.exterior.coords), np.asarray(a.polygon_lonlat.exterior.coords), atol=1e-10)


def _with(geometry: object = None, props: dict | None = None) -> dict:
    d = area_only()
    f = d["features"][0]
    if geometry is not None:
        f["geometry"] = geometry
    if props is not None:
        f["properties"] = props
    return d


SQ = [[8.54, 47.39], [8.56, 47.39], [8.56, 47.41], [8.54, 47.41], [8.54, 47.39]]


@pytest.mark.parametrize(
    "data, words",
    [
        ([1, 2], "FeatureCollection"),
        ({"type": "Polygon", "coordinates": [SQ]}, "must be a GeoJSON FeatureCollection holding the role 'area' feature"),
        ({"type": "FeatureCollection", "features": []}, 'no feature with "role": "area"'),
        ({"type": "FeatureCollection", "features": [area_only()["features"][0]] * 2}, "both have role 'area'"),
        (_with({"type": "MultiPolygon", "coordinates": [[SQ], [SQ]]}), "area's polygons overlap"),
        (_with({"type": "MultiPolygon", "coordinates": [[SQ], [[[8.6, 47.4], [8.61, 47.4], [8.6, 47.4]]]]}),
         "polygon 1 ring 0 has fewer than 3"),
        (_with({"type": "Point", "coordinates": [8.5, 47.4]}), "must be a Polygon or MultiPolygon, got 'Point'"),
        (_with({"type": "Polygon", "coordinates": [[[8.54, 47.39], [8.56, 47.41], [8.56, 47.39], [8.54, 47.41], [8.54, 47.39]]]}),
         "not simple"),
        (_with({"type": "Polygon", "coordinates": [[[8.54, 47.39], [8.56, 47.39], [8.54, 47.39]]]}), "fewer than 3"),
        (_with({"type": "Polygon", "coordinates": [[[847000, 4739000], [1, 2], [3, 4], [847000, 4739000]]]}), "not lon/lat"),
        (_with(props={"role": "area", "name": "x"}), 'no "home"'),
        (_with(props={"role": "area", "home": [8.55, 47.4]}), '"home" must be'),
        (_with(props={"role": "area", "home": [47.4, 200.0, 1.0]}), "not lon/lat"),
    ],
)
def test_bad_areas_name_the_rule(data: object, words: str) -> None:
    with pytest.raises(AreaError, match=None) as exc:
        parse_area(data, source="a.geojson")
    assert words in str(exc.value)
    assert str(exc.value).startswith("a.geojson")


def test_area_smaller_than_one_circle() -> None:
    tiny = [[8.55, 47.4], [8.5501, 47.4], [8.5501, 47.4001], [8.55, 47.4001], [8.55, 47.4]]
    d = _with({"type": "Polygon", "coordinates": [tiny]})
    parse_area(d)  # fine without a radius
    with pytest.raises(AreaError, match=r"smaller than one sensor circle"):
        parse_area(d, radius=20.0)
    with pytest.raises(AreaError, match="radius must be > 0"):
        check_radius(parse_area(d), 0.0)


def _deep(depth: int) -> list:
    v: list = [1.0]
    for _ in range(depth):
        v = [v]
    return v


@pytest.mark.parametrize(
    "data, words",
    [
        # json reads 1e400 as inf, but 10**400 written without a point as an int no float holds.
        (_with({"type": "Polygon", "coordinates": [[[10**400, 47.39], *SQ[1:]]]}), "position 0 must be [lon, lat]"),
        (_with(props={"role": "area", "home": [8.55, 10**400, 1.0]}), '"home" must be'),
        (_with(props={"role": "area", "home": [8.55, 47.4, -(10**309)]}), '"home" must be'),
    ],
)
def test_integers_too_large_for_a_float_name_the_rule(data: object, words: str) -> None:
    with pytest.raises(AreaError) as exc:
        parse_area(data, source="a.geojson")
    msg = str(exc.value)
    assert words in msg and len(msg) < 200  # the 400 digits are cut short


def test_deeply_nested_values_are_quoted_short() -> None:
    for data in (_with(props={"role": "area", "home": _deep(5000)}),
                 _with({"type": "Polygon", "coordinates": [[_deep(5000), *SQ[1:]]]}),
                 {"type": _deep(5000)}):
        with pytest.raises(AreaError) as exc:
            parse_area(data, source="a.geojson")
        assert "[[[" in str(exc.value) and len(str(exc.value)) < 200


def test_circle_counts_match_the_covering() -> None:
    a = parse_area(area_only())
    for r in (40.0, 10.0):
        circles, cells = circle_counts(a, r)
        assert abs(circles - len(hex_cover(a.polygon, r))) < 0.03 * circles
        minx, miny, maxx, maxy = a.polygon.bounds
        m, n_even, n_odd = kershner_counts(maxx - minx, maxy - miny, r)
        assert m * max(n_even, n_odd) <= cells < 1.2 * m * max(n_even, n_odd)


def test_too_many_circles_refused_with_the_smallest_radius_that_fits() -> None:
    a = parse_area(area_only())
    check_radius(a, 5.0)  # about 13,500 circles: a plan
    for r in (0.01, 1e-300):  # 3.3e9 circles (26 GiB of lattice before); a radius whose count overflows
        with pytest.raises(AreaError, match=f"more than the {MAX_CIRCLES:,}") as exc:
            check_radius(a, r, label="a.geojson")
        msg = str(exc.value)
        assert msg.startswith("a.geojson: at R = ") and "sensor circles" in msg
        fits = float(msg.rsplit("the smallest radius that fits is ", 1)[1].removesuffix(" m"))
        check_radius(a, fits)  # the radius offered fits ...
        with pytest.raises(AreaError):
            check_radius(a, fits * 0.995)  # ... and is the smallest (to 3 digits)
    said = str(pytest.raises(AreaError, check_radius, a, 0.01).value).split(" sensor circles")[0].rsplit(" ", 1)[1]
    assert int(said.replace(",", "")) == round(circle_counts(a, 0.01)[0]) > 3e9


def test_a_thin_area_across_its_box_is_refused_by_its_lattice() -> None:
    # 35 km along the diagonal, 10 m wide: few circles, but the covering would build a hexagon per cell of the box.
    f = LocalFrame(8.0, 47.0, 0.0)
    s = 35_000.0
    x, y = zip(*[(0, 0), (10, 0), (s, s - 10), (s, s), (s - 10, s), (0, 10), (0, 0)])
    lon, lat = f.to_lonlat(np.array(x, float), np.array(y, float))
    a = parse_area(_with({"type": "Polygon", "coordinates": [[[float(p), float(q)] for p, q in zip(lon, lat)]]},
                         {"role": "area", "home": [8.0, 47.0, 0.0]}))
    assert circle_counts(a, 13.0)[0] < MAX_CIRCLES
    with pytest.raises(AreaError, match=f"lattice of about 2,7.* cells .* more than {MAX_LATTICE_CELLS:,}") as exc:
        check_radius(a, 13.0)
    fits = float(str(exc.value).rsplit(" ", 2)[1])
    check_radius(a, fits)
    assert circle_counts(a, fits)[1] <= MAX_LATTICE_CELLS


def test_home_outside_area_allowed_and_holes_kept() -> None:
    hole = [[8.545, 47.395], [8.546, 47.395], [8.546, 47.396], [8.545, 47.396], [8.545, 47.395]]
    d = _with({"type": "Polygon", "coordinates": [SQ, hole]}, {"role": "area", "home": [8.53, 47.38, 400]})
    a = parse_area(d, radius=30.0)
    assert len(a.polygon.interiors) == 1 and not a.polygon.contains(__import__("shapely").Point(0, 0))


@FAST
@given(st.floats(-179, 179), st.floats(-80, 80), st.floats(-100, 3000),
       st.lists(st.tuples(st.floats(-20000, 20000), st.floats(-20000, 20000)), min_size=1, max_size=20))
def test_frame_round_trip(lon0: float, lat0: float, alt0: float, pts: list) -> None:
    f = LocalFrame(lon0, lat0, alt0)
    xy = np.array(pts)
    ll = f.lonlat(xy)
    assert np.allclose(f.xy(ll), xy, atol=1e-6)
    x, y, z = f.from_geodetic(*f.to_geodetic(xy[:, 0], xy[:, 1], np.full(len(xy), 12.5)))
    assert np.allclose(x, xy[:, 0], atol=1e-6) and np.allclose(z, 12.5)


def test_frame_axes_and_scale() -> None:
    f = LocalFrame(8.55, 47.4, 440.0)
    x, y = f.to_enu(8.55, 47.41)  # 0.01 deg north
    assert abs(x) < 1e-6 and abs(y - 1111.9) < 1.0
    x, y = f.to_enu(8.56, 47.4)  # 0.01 deg east: ~ 1113 cos(47.4) m
    assert abs(x - 111319.5 * 0.01 * math.cos(math.radians(47.4))) < 3.0 and abs(y) < 0.1
    with pytest.raises(ValueError, match="lat"):
        LocalFrame(8.0, 95.0)


def test_fields_apart_are_one_area_a_multipolygon() -> None:
    # Two fields 400 m apart: one search, its circles over both, none between.
    east = [[8.5525, 47.3995], [8.5565, 47.3995], [8.5565, 47.4025], [8.5525, 47.4025], [8.5525, 47.3995]]
    west = [[8.5435, 47.3995], [8.5475, 47.3995], [8.5475, 47.4025], [8.5435, 47.4025], [8.5435, 47.3995]]
    a = parse_area(_with({"type": "MultiPolygon", "coordinates": [[east], [west]]}), radius=40.0)
    assert a.polygon.geom_type == "MultiPolygon" and len(a.polygon.geoms) == 2
    from gcs.geometry.coverage import coverage_gap, hex_cover

    centres = hex_cover(a.polygon, 40.0)
    assert coverage_gap(a.polygon, centres, 40.0) <= 1e-6  # both covered
    gap = a.frame.geom_to_enu(shapely.box(8.5480, 47.3995, 8.5520, 47.4025))
    assert not shapely.contains_xy(gap.buffer(-40.0 * 0.87), centres[:, 0], centres[:, 1]).any()  # no circle between


def test_the_area_feature_alone_is_read_as_its_collection() -> None:
    feature = area_only()["features"][0]
    assert parse_area(feature).polygon.equals_exact(parse_area(area_only()).polygon, 1e-9)
