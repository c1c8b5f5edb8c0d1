"""Splinegon: continuity, circles, and area / inclusion / distance / polygons checked against shapely."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
import shapely
import shapely.geometry
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from gcs.geometry.biarc import biarc_parts, vertex_tangents
from gcs.geometry.splinegon import MAP_TOL, MAX_SWEEP, Splinegon

FAST = settings(max_examples=int(os.environ.get("HYP_N", "40")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow])
TAU = 2 * math.pi


def star(rng: np.random.Generator, n: int, r0: float = 20.0, r1: float = 50.0,
         centre: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """n vertices of a star-shaped set: sorted angles (gaps at least a fifth of the mean), random radii."""
    gaps = rng.uniform(0.2, 1.0, n)
    ang = rng.uniform(0, TAU) + np.cumsum(gaps) / gaps.sum() * TAU
    r = rng.uniform(r0, r1, n)
    return np.asarray(centre) + r[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])


def convex(rng: np.random.Generator, n: int) -> np.ndarray:
    """Vertices of a random convex polygon (the hull of random points, at least 3)."""
    while True:
        hull = shapely.MultiPoint(rng.uniform(-50, 50, (max(n, 3) * 3, 2))).convex_hull
        v = np.asarray(hull.exterior.coords)[:-1]
        if len(v) >= 3:
            return v


def dense_curve(sg: Splinegon, per_arc: int = 400) -> np.ndarray:
    """Points of the true curve, many per arc (independent of the chord rule)."""
    n = len(sg.arcs)
    i = np.repeat(np.arange(n), per_arc)
    u = np.tile(np.linspace(0, 1, per_arc), n)
    return sg.arcs.point_at(i, u)


# --------------------------------------------------------------------------- construction


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 30))
def test_tangent_continuous_at_every_joint_and_vertex(seed: int, n: int) -> None:
    sg = Splinegon.from_vertices(star(np.random.default_rng(seed), n))
    a = sg.arcs
    assert len(a) == 2 * n and a.is_closed_chain
    assert np.array_equal(a.start[0::2], sg.vertices) and np.array_equal(sg.carrier, a.start)
    nxt = np.roll(np.arange(2 * n), -1)
    jump = np.abs(a.end_tangent - a.start_tangent[nxt]).max(axis=1)
    assert jump[0::2].max() < 1e-9  # at every joint
    # At vertex i+1 (end of edge i): continuous unless the guard replaced edge i or i+1 by its chord.
    fb = sg.fallback
    smooth = ~(fb | np.roll(fb, -1))
    assert jump[1::2][smooth].max(initial=0) < 1e-9
    # Each biarc leaves vertex i along tangent i and arrives at i+1 along tangent i+1.
    ok = ~fb
    assert np.abs(a.start_tangent[0::2][ok] - sg.tangents[ok]).max(initial=0) < 1e-9
    assert np.abs(a.end_tangent[1::2][ok] - np.roll(sg.tangents, -1, axis=0)[ok]).max(initial=0) < 1e-9
    assert sg.max_sweep <= MAX_SWEEP + 1e-9


def test_clockwise_input_is_reversed() -> None:
    v = star(np.random.default_rng(1), 9)
    ccw, cw = Splinegon.from_vertices(v), Splinegon.from_vertices(v[::-1])
    assert ccw.area > 0 and cw.area == pytest.approx(ccw.area, rel=1e-12)
    assert np.array_equal(cw.vertices[0], v[-1])  # vertex 0 stays first
    np.testing.assert_allclose(np.sort(cw.vertices, axis=0), np.sort(v, axis=0))
    np.testing.assert_allclose(cw.tangents, vertex_tangents(cw.vertices), atol=1e-12)


def test_bad_input_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="at least 3"):
        Splinegon.from_vertices([[0, 0], [1, 0]])
    with pytest.raises(ValueError, match="zero-length"):
        Splinegon.from_vertices([[0, 0], [1, 0], [1, 0], [0, 1]])
    with pytest.raises(ValueError, match="tangents"):
        Splinegon.from_vertices([[0, 0], [1, 0], [0, 1]], [[1, 0], [0, 1]])


def test_equal_length_halves_never_sweep_more_than_a_half_turn() -> None:
    # Why the default guard (pi) rarely fires: a half of an equal-length biarc
    # tends to a half turn only as its edge tends to a cusp.
    rng = np.random.default_rng(0)
    a1, a2 = rng.uniform(0, TAU, 100_000), rng.uniform(0, TAU, 100_000)
    *_, sweep, bad = biarc_parts([0, 0], np.column_stack([np.cos(a1), np.sin(a1)]),
                                 [10, 0], np.column_stack([np.cos(a2), np.sin(a2)]))
    assert np.abs(sweep).max() <= np.pi + 1e-9 and not bad.any()


def _chords_replace(sg: Splinegon, v: np.ndarray) -> None:
    n = len(v)
    for e in np.flatnonzero(sg.fallback):
        assert sg.arcs.is_segment[2 * e] and sg.arcs.is_segment[2 * e + 1]
        np.testing.assert_allclose(sg.arcs.end[2 * e], (v[e] + v[(e + 1) % n]) / 2)


def test_guard_replaces_a_ballooning_edge_by_its_chord() -> None:
    # A square whose tangent at vertex 1 points back: both its edges loop almost a half turn.
    v = np.array([[0, 0], [10, 0], [10, 10], [0, 10.0]])
    t = vertex_tangents(v)
    t[1] = [-1.0, -0.8]
    raw = Splinegon.from_vertices(v, t)
    assert raw.max_sweep > 3.0 and not raw.fallback.any()
    sg = Splinegon.from_vertices(v, t, sweep_limit=0.75 * np.pi)
    assert sg.max_sweep <= 0.75 * np.pi
    assert sg.fallback.tolist() == [True, True, False, False]  # both edges at vertex 1
    _chords_replace(sg, v)
    assert sg.is_simple()
    # Exactly backwards along edge 1 (a cusp): no biarc at all, the default guard takes the chord.
    t[1] = -(v[2] - v[0]) / np.hypot(*(v[2] - v[0]))
    sg = Splinegon.from_vertices(v, t)
    assert sg.fallback.tolist() == [True, True, False, False]
    _chords_replace(sg, v)


# --------------------------------------------------------------------------- circles


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 40), log_r=st.floats(-1.0, 3.0),
       cx=st.floats(-1e3, 1e3), cy=st.floats(-1e3, 1e3))
def test_circle_is_reproduced(seed: int, n: int, log_r: float, cx: float, cy: float) -> None:
    rng = np.random.default_rng(seed)
    R, c = 10.0 ** log_r, np.array([cx, cy])
    gaps = rng.uniform(0.05, 1.0, n)
    ang = np.cumsum(gaps) / gaps.sum() * TAU
    sg = Splinegon.from_vertices(c + R * np.column_stack([np.cos(ang), np.sin(ang)]))
    scale = (R + np.abs(c).max()) / R
    assert np.abs(sg.arcs.radius - R).max() <= 1e-9 * R * scale
    assert np.abs(sg.arcs.center - c).max() <= 1e-9 * R * scale
    assert sg.area == pytest.approx(math.pi * R * R, rel=1e-9 * scale)
    assert sg.perimeter == pytest.approx(TAU * R, rel=1e-9 * scale)
    np.testing.assert_allclose(sg.bounds, [cx - R, cy - R, cx + R, cy + R], atol=1e-9 * R * scale)
    np.testing.assert_allclose(sg.centroid, c, atol=1e-8 * R * scale)
    p = c + rng.uniform(-3 * R, 3 * R, (500, 2))
    rho = np.hypot(*(p - c).T)
    keep = np.abs(rho - R) > 1e-6 * R * scale
    np.testing.assert_allclose(sg.distance(p), np.abs(rho - R), atol=1e-9 * R * scale)
    assert np.array_equal(sg.contains(p)[keep], (rho < R)[keep])
    np.testing.assert_allclose(sg.signed_distance(p)[keep], (rho - R)[keep], atol=1e-9 * R * scale)


# --------------------------------------------------------------------------- against shapely


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 24))
def test_area_inclusion_distance_agree_with_shapely(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    sg = Splinegon.from_vertices(star(rng, n, centre=tuple(rng.uniform(-500, 500, 2))))
    assume(sg.is_simple())
    tol = 1e-3
    poly = sg.to_polygon(tol)
    assert poly.is_valid
    # Area: the polygon's chords cut at most a sagitta-high sliver along every arc.
    assert abs(sg.area - poly.area) <= sg.perimeter * tol
    x0, y0, x1, y1 = sg.bounds
    p = np.column_stack([rng.uniform(x0 - 10, x1 + 10, 1500), rng.uniform(y0 - 10, y1 + 10, 1500)])
    p = np.r_[p, sg.sample(1.0) + rng.normal(0, 0.3, (len(sg.sample(1.0)), 2))]  # many near the boundary
    ref_d = shapely.distance(poly.exterior, shapely.points(p))
    d = sg.distance(p)
    assert np.abs(d - ref_d).max() <= tol * (1 + 1e-9)
    clear = ref_d > 2 * tol  # not within tol of either boundary
    assert np.array_equal(sg.contains(p)[clear], shapely.contains_xy(poly, p[clear, 0], p[clear, 1]))
    sd = sg.signed_distance(p)
    np.testing.assert_array_equal(np.abs(sd), d)
    assert np.array_equal((sd < 0)[clear], sg.contains(p)[clear])
    # Exact bounds and centroid against the fine polygon.
    np.testing.assert_allclose(sg.bounds, poly.bounds, atol=2 * tol)
    np.testing.assert_allclose(sg.centroid, np.asarray(poly.centroid.coords[0]), atol=1e-2)


def test_points_on_carrier_edges_and_vertices() -> None:
    sg = Splinegon.from_vertices(star(np.random.default_rng(4), 11))
    c = sg.carrier
    p = np.r_[0.5 * (c + np.roll(c, -1, axis=0)), 0.3 * c + 0.7 * np.roll(c, -1, axis=0)]  # on the chords
    ref = shapely.contains_xy(sg.to_polygon(1e-6), p[:, 0], p[:, 1])
    assert np.array_equal(sg.contains(p), ref)
    assert np.all(sg.distance(c) < 1e-9)  # the carrier's vertices are on the curve


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 24), tol=st.sampled_from([1e-3, 0.01, MAP_TOL, 0.5]))
def test_to_polygon_deviation_within_tol(seed: int, n: int, tol: float) -> None:
    sg = Splinegon.from_vertices(star(np.random.default_rng(seed), n))
    poly = sg.to_polygon(tol)
    ring = np.asarray(poly.exterior.coords)
    assert np.array_equal(ring[0], ring[-1])
    # Polygon vertices are on the curve, and every curve point is within tol of the polygon.
    assert sg.distance(ring).max() < 1e-9
    curve = dense_curve(sg)
    assert shapely.distance(poly.exterior, shapely.points(curve)).max() <= tol * (1 + 1e-9)


# --------------------------------------------------------------------------- simplicity, intersection


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 20))
def test_convex_and_star_shaped_sets_are_simple(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    assert Splinegon.from_vertices(convex(rng, n)).is_simple()
    assert Splinegon.from_vertices(star(rng, n, 35.0, 50.0)).is_simple()


def test_bow_tie_is_not_simple() -> None:
    bow = np.array([[0, 0], [10, 10], [10, 0], [0, 10.0]])
    assert not Splinegon.from_vertices(bow).is_simple()
    # A figure eight through six points.
    eight = np.array([[0, 0], [5, 4], [10, 0], [15, -4], [20, 0], [15, 4], [10, 0.5], [5, -4]])
    assert not Splinegon.from_vertices(eight).is_simple()


def _circle(c: tuple[float, float], r: float, n: int = 8) -> Splinegon:
    a = np.linspace(0, TAU, n, endpoint=False) + 0.1
    return Splinegon.from_vertices(np.asarray(c) + r * np.column_stack([np.cos(a), np.sin(a)]))


def test_intersects_disjoint_overlapping_nested() -> None:
    a = _circle((0, 0), 10)
    assert not a.intersects(_circle((25, 0), 10))  # 5 m apart
    assert not a.intersects(_circle((20.01, 0), 10))  # 1 cm apart (tolerance 1 mm)
    assert a.intersects(_circle((19.99, 0), 10))  # 1 cm overlap
    assert a.intersects(_circle((5, 5), 10))
    assert a.intersects(_circle((1, 1), 3)) and _circle((1, 1), 3).intersects(a)  # nested both ways
    assert not _circle((0, 0), 3).intersects(_circle((30, 30), 3))


@FAST
@given(seed=st.integers(0, 2**32 - 1))
def test_intersects_agrees_with_fine_polygons(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = Splinegon.from_vertices(star(rng, int(rng.integers(3, 15))))
    b = Splinegon.from_vertices(star(rng, int(rng.integers(3, 15)), 5, 30, tuple(rng.uniform(-100, 100, 2))))
    pa, pb = a.to_polygon(1e-4), b.to_polygon(1e-4)
    assume(shapely.distance(pa.exterior, pb.exterior) > 0.01)  # clear of the tolerance
    assert a.intersects(b) == bool(shapely.intersects(pa, pb))


# --------------------------------------------------------------------------- sampling and GeoJSON


def test_sample_is_evenly_spaced() -> None:
    sg = Splinegon.from_vertices(star(np.random.default_rng(8), 14))
    p = sg.sample(2.0)
    assert len(p) == math.ceil(sg.perimeter / 2.0 - 1e-9)
    assert sg.distance(p).max() < 1e-9
    step = np.hypot(*np.diff(np.r_[p, p[:1]], axis=0).T)
    assert step.max() <= sg.perimeter / len(p) + 1e-9  # chords never longer than the arc step
    assert step.min() > 0.9 * sg.perimeter / len(p)


def local_to_lonlat(xy: np.ndarray) -> np.ndarray:
    """Equirectangular about (8.5 E, 47.4 N): enough for a test of the GeoJSON shape."""
    lat0, lon0 = 47.4, 8.5
    lat = lat0 + np.degrees(xy[:, 1] / 6_371_000.0)
    lon = lon0 + np.degrees(xy[:, 0] / (6_371_000.0 * math.cos(math.radians(lat0))))
    return np.column_stack([lon, lat])


def test_to_feature_is_valid_geojson() -> None:
    v = star(np.random.default_rng(9), 12)
    sg = Splinegon.from_vertices(v, sweep_limit=0.3)  # a tight guard, so that some edges are chords
    assert sg.fallback.any() and not sg.fallback.all()
    f = sg.to_feature(local_to_lonlat, id=7, observed_by=[1, 3], updated=12.5)
    f = json.loads(json.dumps(f))  # plain JSON types only
    assert f["type"] == "Feature" and f["geometry"]["type"] == "Polygon"
    geom = shapely.geometry.shape(f["geometry"])
    assert geom.is_valid and geom.exterior.is_ccw  # RFC 7946: CCW exterior
    ring = f["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1]
    pr = f["properties"]
    assert pr["vertices"] == 12 and pr["id"] == 7 and pr["observed_by"] == [1, 3] and pr["updated"] == 12.5
    assert pr["area_m2"] == pytest.approx(sg.area)
    assert len(pr["arcs"]) == 24
    seg = sg.arcs.is_segment
    for k, arc in enumerate(pr["arcs"]):
        assert set(arc) == {"start", "end", "radius_m", "ccw"}
        assert arc["end"] == pr["arcs"][(k + 1) % 24]["start"]
        assert (arc["radius_m"] is None) == bool(seg[k])
        assert arc["ccw"] == bool(sg.arcs.sweep[k] > 0)
    np.testing.assert_allclose(pr["arcs"][0]["start"], local_to_lonlat(sg.vertices[:1])[0])
    # The lon/lat polygon is the 0.05 m polygon carried over.
    back = shapely.Polygon(sg.to_polygon(MAP_TOL).exterior.coords)
    assert len(ring) == len(back.exterior.coords)


def test_to_feature_keeps_ccw_under_a_mirroring_projection() -> None:
    sg = Splinegon.from_vertices(star(np.random.default_rng(10), 7))
    f = sg.to_feature(lambda xy: local_to_lonlat(xy * np.array([-1.0, 1.0])))
    assert shapely.geometry.shape(f["geometry"]).exterior.is_ccw


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 24))
def test_nearest_arc_matches_the_full_matrix(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    sg = Splinegon.from_vertices(star(rng, n), sweep_limit=float(rng.choice([np.pi, 0.4])))  # some chords too
    p = np.r_[rng.uniform(-80, 80, (500, 2)), sg.sample(2.0) + rng.normal(0, 1.0, (len(sg.sample(2.0)), 2))]
    d, i = sg.nearest_arc(p)
    full = sg.arcs.distance(p)
    np.testing.assert_allclose(d, full.min(axis=1), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(full[np.arange(len(p)), i], d, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(sg.distance(p), d)


def test_translated_is_the_same_curve_moved() -> None:
    a = np.linspace(0, 2 * np.pi, 17, endpoint=False)
    sg = Splinegon.from_vertices(np.column_stack([(30 + 6 * np.cos(3 * a)) * np.cos(a), (30 + 6 * np.cos(3 * a)) * np.sin(a)]))
    off = np.array([3.25, -1.5])
    moved = sg.translated(off)
    rebuilt = Splinegon(sg.vertices + off, sg.tangents, sg.sweep_limit)
    np.testing.assert_allclose(moved.vertices, rebuilt.vertices)
    for name in ("start", "end", "center", "radius", "sweep"):
        np.testing.assert_allclose(getattr(moved.arcs, name), getattr(rebuilt.arcs, name), atol=1e-9)
    np.testing.assert_array_equal(moved.fallback, rebuilt.fallback)
    assert moved.area == pytest.approx(sg.area, rel=1e-12)
    p = np.random.default_rng(0).uniform(-40, 40, (500, 2))
    np.testing.assert_allclose(moved.signed_distance(p + off), sg.signed_distance(p), atol=1e-9)
    assert not sg.translated((0.0, 0.0)).vertices.flags.writeable
    with pytest.raises(ValueError, match="finite"):
        sg.translated((np.nan, 0.0))
    # With edges the guard turned into chords (NaN centres): moved the same way, the fallback kept.
    sq = Splinegon(np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]]),
                   np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]]), sweep_limit=0.05)
    assert sq.fallback.all()
    moved_sq = sq.translated(off)
    np.testing.assert_array_equal(moved_sq.fallback, sq.fallback)
    np.testing.assert_allclose(moved_sq.to_polygon().bounds, np.array(sq.to_polygon().bounds) + np.r_[off, off])
