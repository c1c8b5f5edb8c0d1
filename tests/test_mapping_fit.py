"""Outline and splinegon fit on range returns: synthetic stub scans of the bundled worlds (tests/scenes.py)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.mapping.fit import FitSettings, fit_pieces, refine_vertices
from gcs.mapping.outline import outline
from sitl_stub.sensors import RayCaster
from sitl_stub.world import load_world
from tests.scenes import barn_and_silo, orbit, scan_world


def iou(a: shapely.Geometry, b: shapely.Geometry) -> float:
    return a.intersection(b).area / a.union(b).area


@pytest.fixture(scope="module")
def convex() -> tuple:
    w = load_world("convex")
    return w, scan_world(w, seed=4, bias_sigma=0.0)


def test_every_convex_world_obstacle_is_fitted_with_twenty_vertices_and_beats_the_polygon(convex) -> None:
    w, s = convex
    for k, ob in enumerate(w.obstacles):
        m = s.obstacle == k
        shapes = fit_pieces(s.points[m], s.origin[m])
        f = shapes[0]
        assert f.kind == "splinegon" and f.splinegon is not None
        assert len(f.vertices) == 20
        assert f.splinegon.is_simple()
        sg, poly = iou(f.polygon, ob.polygon), iou(shapely.Polygon(f.vertices), ob.polygon)
        assert sg >= 0.97, (ob.name, sg)
        assert sg > poly, (ob.name, sg, poly)  # the arcs buy accuracy on curved shapes


def _orbit_scan(poly: shapely.Polygon, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Returns and sensor positions of one orbit 15 m out, 16 beams every 2 m of path."""
    rng = np.random.default_rng(seed)
    path = orbit(poly, 15.0, 2.0)
    nxt = np.roll(path, -1, axis=0)
    yaw = np.arctan2(nxt[:, 0] - path[:, 0], nxt[:, 1] - path[:, 1])
    bearing = yaw[:, None] + np.arange(16)[None, :] * (2 * np.pi / 16)
    d, _ = RayCaster([poly]).scan(path[:, 0], path[:, 1], yaw, np.arange(16) * (2 * np.pi / 16), 120.0)
    hit = np.isfinite(d) & (d > 0)
    r = np.where(hit, d, 0.0) + rng.normal(0, 0.05, d.shape)
    pts = np.stack([path[:, 0, None] + r * np.sin(bearing), path[:, 1, None] + r * np.cos(bearing)], axis=-1)
    return pts[hit], np.broadcast_to(path[:, None, :], d.shape + (2,))[hit]


@pytest.mark.parametrize("poly", [shapely.box(0, 0, 60, 10), shapely.Point(0, 0).buffer(4, quad_segs=64),
                                  shapely.Polygon([(0, 0), (60, 0), (30, 50)]), shapely.box(0, 0, 50, 50)],
                         ids=["box 60x10", "disc r4", "triangle", "square 50"])
def test_a_shape_with_few_corners_still_gets_twenty_vertices_spread_along_it(poly: shapely.Polygon) -> None:
    # Their outlines thin to a handful of points (13-18 were kept): the rest are spread along the
    # boundary, halving its longest runs between vertices.
    f = fit_pieces(*_orbit_scan(poly))[0]
    assert len(f.vertices) == FitSettings().vertices and shapely.Polygon(f.vertices).is_valid
    at = np.sort(shapely.line_locate_point(f.polygon.exterior, shapely.points(f.vertices)))
    gaps = np.diff(np.concatenate([at, [at[0] + f.polygon.exterior.length]]))
    assert gaps.max() < 0.25 * f.polygon.exterior.length, gaps
    assert iou(f.polygon, poly) > 0.97, iou(f.polygon, poly)


def test_points_on_a_circle_give_the_circle_back() -> None:
    rng = np.random.default_rng(1)
    a = np.sort(rng.uniform(0, 2 * np.pi, 900))
    pts = np.column_stack([40 * np.cos(a) + 5, 40 * np.sin(a) - 3])
    origins = np.column_stack([90 * np.cos(a) + 5, 90 * np.sin(a) - 3])
    f = fit_pieces(pts, origins)[0]
    assert f.kind == "splinegon"
    r = f.splinegon.arcs.radius
    assert np.all(np.abs(r[np.isfinite(r)] - 40) < 0.4)
    truth = shapely.Point(5, -3).buffer(40, quad_segs=256)
    assert iou(f.polygon, truth) > 0.997


def test_the_horseshoe_keeps_its_bay() -> None:
    w = load_world("concave")
    k = [o.name for o in w.obstacles].index("horseshoe")
    s = scan_world(w, seed=2, bias_sigma=0.0, obstacles=[k])
    m = s.obstacle == k
    f = fit_pieces(s.points[m], s.origin[m])[0]
    assert iou(f.polygon, w.obstacles[k].polygon) > 0.93
    # a concave hull of the points or a convex hull would fill the bay
    assert iou(shapely.MultiPoint(s.points[m]).convex_hull, w.obstacles[k].polygon) < 0.7


def test_two_clouds_are_two_pieces_and_strays_join_neither() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 2 * np.pi, 600)
    c1 = np.column_stack([20 * np.cos(a), 20 * np.sin(a)])
    c2 = c1 + [70.0, 0.0]
    strays = np.array([[35.0, 40.0], [36.0, -41.0]])
    pts = np.vstack([c1, c2, strays])
    origins = pts * 2.0 - np.vstack([np.zeros_like(c1), np.tile([[70.0, 0.0]], (600, 1)), strays])
    out = outline(pts, origins)
    assert len(out.rings) == 2
    assert set(out.labels[:600]) == {out.labels[0]} and set(out.labels[600:1200]) == {out.labels[600]}
    assert out.labels[0] != out.labels[600]
    assert (out.labels[-2:] == -1).all()


def test_two_obstacles_seen_from_their_far_sides_are_two_pieces_however_the_pair_was_seen() -> None:
    # Judged as one, the pair was seen from all round, and the fill 15 m round its returns bridged
    # the unseen 12 m gap: one piece over both (IoU 0.40 and 0.31).
    pts, org, barn, silo = barn_and_silo()
    pieces = fit_pieces(pts, org)
    assert len(pieces) == 2
    by_area = sorted(pieces, key=lambda f: -f.polygon.area)
    assert iou(by_area[0].polygon, barn) > 0.95
    assert iou(by_area[1].polygon, silo) > 0.75  # its west cap was never seen
    assert not by_area[0].polygon.intersects(by_area[1].polygon)


@pytest.mark.parametrize("deg", [0.0, 30.0, 45.0, 90.0, 135.0])
def test_two_walls_on_one_line_seen_face_on_stay_two_whichever_way_the_line_runs(deg: float) -> None:
    # 14 m each, 12 m apart, seen from 30 m off one side: no ray enters the gap.  A cut one cell
    # wide along a diagonal touched itself at corners only, and the hole filling closed it.
    rng = np.random.default_rng(0)
    t = np.concatenate([np.arange(-20.0, -6.0, 0.2), np.arange(6.0, 20.0, 0.2)])
    u = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))])
    pts = t[:, None] * u + rng.normal(0.0, 0.03, (len(t), 2))
    assert len(outline(pts, t[:, None] * u + 30.0 * np.array([-u[1], u[0]])).rings) == 2


def test_refined_vertices_move_onto_the_middle_of_the_noise() -> None:
    rng = np.random.default_rng(5)
    a = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    r = 30 + rng.normal(0, 0.5, len(a))
    pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
    va = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    v = 31.5 * np.column_stack([np.cos(va), np.sin(va)])  # outlines sit on the outer envelope
    vf, tf = refine_vertices(v, pts, FitSettings())
    assert np.abs(np.hypot(*vf.T) - 30).max() < 0.25
    truth_t = np.column_stack([-np.sin(va), np.cos(va)])
    assert np.degrees(np.arccos(np.clip(np.sum(tf * truth_t, axis=1), -1, 1))).max() < 5.0


def test_fewer_than_three_returns_give_nothing() -> None:
    assert fit_pieces(np.zeros((2, 2)), np.ones((2, 2))) == []


def test_a_ring_that_touches_itself_at_a_corner_is_made_simple() -> None:
    from gcs.mapping.outline import _simple

    bowtie_ish = np.array([[0, 0], [2, 0], [2, 2], [4, 2], [4, 4], [2, 4], [2, 2], [0, 2]], dtype=float)
    fixed = _simple(bowtie_ish)
    assert fixed is not None and shapely.Polygon(fixed).is_valid and abs(shapely.Polygon(fixed).area - 4) < 1e-9


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 40), st.integers(2, 40), st.floats(0.05, 0.95), st.integers(0, 2**32 - 1))
def test_holes_are_filled_as_scipy_fills_them(ny: int, nx: int, density: float, seed: int) -> None:
    from scipy import ndimage

    from gcs.mapping.outline import _fill_holes

    mask = np.random.default_rng(seed).random((ny, nx)) < density
    assert np.array_equal(_fill_holes(mask), ndimage.binary_fill_holes(mask))


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 30), st.integers(1, 30), st.floats(0.05, 0.95), st.integers(0, 4), st.integers(0, 2**32 - 1))
def test_dilation_and_erosion_by_the_cross_are_scipys(ny: int, nx: int, density: float, k: int, seed: int) -> None:
    from scipy import ndimage

    from gcs.mapping.outline import _dilate, _erode

    cross = ndimage.generate_binary_structure(2, 1)
    mask = np.random.default_rng(seed).random((ny, nx)) < density
    # scipy reads iterations < 1 as "until nothing changes": k = 0 is the mask itself here.
    want_d = ndimage.binary_dilation(mask, cross, k) if k else mask
    want_e = ndimage.binary_erosion(mask, cross, k) if k else mask
    assert np.array_equal(_dilate(mask, k), want_d)
    assert np.array_equal(_erode(mask, k), want_e)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 50), st.integers(1, 50), st.integers(0, 3), st.integers(0, 4), st.integers(0, 2**32 - 1))
def test_a_few_blobs_anywhere_are_dilated_eroded_and_filled_as_scipy_does(ny: int, nx: int, blobs: int, k: int,
                                                                          seed: int) -> None:
    # Sparse masks, their set cells' box anywhere (at an edge too): the box the morphology works in.
    from scipy import ndimage

    from gcs.mapping.outline import _dilate, _erode, _fill_holes

    rng = np.random.default_rng(seed)
    mask = np.zeros((ny, nx), dtype=bool)
    for _ in range(blobs):
        y, x = int(rng.integers(0, ny)), int(rng.integers(0, nx))
        part = mask[max(0, y - 6):y + 6, max(0, x - 6):x + 6]
        part |= rng.random(part.shape) < 0.8
    cross = ndimage.generate_binary_structure(2, 1)
    assert np.array_equal(_fill_holes(mask), ndimage.binary_fill_holes(mask))
    assert np.array_equal(_dilate(mask, k), ndimage.binary_dilation(mask, cross, k) if k else mask)
    assert np.array_equal(_erode(mask, k), ndimage.binary_erosion(mask, cross, k) if k else mask)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 60), st.integers(1, 60), st.sampled_from([0.0, 0.002, 0.02, 0.2]),
       st.sampled_from([0.0, 1.0, 2.5, 8.0, 16.0, 30.0, 2**0.5, 50**0.5, 1e9]), st.integers(0, 2**32 - 1))
def test_the_cells_within_a_distance_are_those_of_scipys_distance_transform(ny: int, nx: int, density: float,
                                                                           r: float, seed: int) -> None:
    from scipy import ndimage

    from gcs.mapping.outline import _within

    occ = np.random.default_rng(seed).random((ny, nx)) < density
    assert np.array_equal(_within(occ, r), ndimage.distance_transform_edt(~occ) <= r)


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 300), st.sampled_from([1.0, 5.0, 30.0, 1000.0]), st.booleans(), st.integers(1, 5),
       st.sampled_from([0.0, 1.0, 2.5, 4.0]), st.integers(0, 2**32 - 1))
def test_strays_are_those_of_a_nearest_neighbour_query_of_every_return(n: int, spread: float, on_grid: bool, k: int,
                                                                       radius: float, seed: int) -> None:
    # On a grid: duplicates and neighbours exactly radius away.
    from scipy.spatial import cKDTree

    from gcs.mapping.outline import _solid

    pts = np.random.default_rng(seed).random((n, 2)) * spread
    if on_grid:
        pts = np.round(pts)
    d, _ = cKDTree(pts).query(pts, k=k + 1, distance_upper_bound=np.nextafter(radius, np.inf))
    assert np.array_equal(_solid(pts, k, radius), d[:, k] <= radius)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 40), st.integers(1, 8), st.floats(5.0, 100.0), st.integers(0, 2**32 - 1))
def test_vertex_windows_hold_the_returns_within_them_round_the_ring(n: int, k: int, length: float, seed: int) -> None:
    from gcs.mapping.fit import _windows

    rng = np.random.default_rng(seed)
    s_pts = rng.uniform(0.0, length, n)
    centre = rng.uniform(0.0, length, k)
    radius = rng.uniform(0.0, 0.6 * length, k)
    order = np.argsort(s_pts)
    idx, vid = _windows(s_pts[order], order, centre - radius, centre + radius, length)
    for i in range(k):
        want = []
        for shift in (0.0, length, -length):  # the ring's positions, half-open windows, wrapping
            lo, hi = centre[i] - radius[i] + shift, centre[i] + radius[i] + shift
            want += sorted(np.flatnonzero((s_pts >= lo) & (s_pts < hi)).tolist(), key=lambda j: (s_pts[j], j))
        got = idx[vid == i].tolist()
        assert sorted(got) == sorted(want)


def _bar_and_returns() -> tuple[shapely.Polygon, np.ndarray, np.ndarray]:
    """A 200 m x 10 m wall, 4000 returns on it (0.1 m noise), and 20 DCE vertices of its outline."""
    from gcs.mapping.vertices import select_vertices

    bar = shapely.LineString([(0, 0), (200, 0)]).buffer(5.0, quad_segs=16)
    s = np.linspace(0, bar.exterior.length, 4000, endpoint=False)
    pts = shapely.get_coordinates(shapely.line_interpolate_point(bar.exterior, s))
    pts = pts + np.random.default_rng(1).normal(0, 0.1, pts.shape)
    dense = shapely.get_coordinates(shapely.line_interpolate_point(bar.exterior, np.linspace(0, bar.exterior.length, 400, endpoint=False)))
    if not shapely.LinearRing(dense).is_ccw:
        dense = dense[::-1]
    return bar, pts, dense[select_vertices(dense, 20)]


def test_the_polish_pulls_a_wall_whose_ends_balloon_back_onto_its_returns() -> None:
    from gcs.geometry.biarc import vertex_tangents
    from gcs.geometry.splinegon import Splinegon
    from gcs.mapping.fit import polish_splinegon

    bar, pts, v = _bar_and_returns()
    t = vertex_tangents(v)
    ends = np.argsort(np.abs(v[:, 0] - 100))[-4:]  # the vertices at the wall's two ends
    turn = np.array([[np.cos(1.0), np.sin(1.0)], [-np.sin(1.0), np.cos(1.0)]])
    t[ends] = t[ends] @ turn  # tangents a radian off: the start balloons (IoU 0.36)
    out = polish_splinegon(Splinegon(v, t), pts)
    assert out is not None and out.is_simple()
    poly = out.to_polygon(0.05)
    assert poly.intersection(bar).area / poly.union(bar).area > 0.98


def test_the_polish_keeps_each_vertex_near_the_returns_it_started_near() -> None:
    # Where no return is, the distances pull nothing and a vertex could slide out past a wall's end
    # (8 m past the S-wall's in one flight): no polished vertex ends farther from every return than
    # it started, plus polish_leave_m (a penalty, so within a few centimetres more).  The ballooned
    # start of the test above is still pulled back.
    from scipy.spatial import cKDTree

    from gcs.geometry.biarc import vertex_tangents
    from gcs.geometry.splinegon import Splinegon
    from gcs.mapping.fit import polish_splinegon

    bar, pts, v = _bar_and_returns()
    keep = ~((pts[:, 0] > 190) & (np.abs(pts[:, 1]) < 4.0))  # the east end's cap unseen
    t = vertex_tangents(v)
    ends = np.argsort(np.abs(v[:, 0] - 100))[-4:]
    turn = np.array([[np.cos(1.0), np.sin(1.0)], [-np.sin(1.0), np.cos(1.0)]])
    t[ends] = t[ends] @ turn
    s = FitSettings(polish_leave_m=0.5)
    out = polish_splinegon(Splinegon(v, t), pts[keep], s)
    assert out is not None
    tree = cKDTree(pts[keep])
    before, after = tree.query(v)[0], tree.query(np.asarray(out.vertices))[0]
    assert np.all(after <= before + s.polish_leave_m + 0.05), np.max(after - before)
    poly = out.to_polygon(0.05)
    assert poly.intersection(bar).area / poly.union(bar).area > 0.97


def test_a_polish_that_folds_from_the_local_tangents_starts_again_from_chord_tangents(monkeypatch) -> None:
    from gcs.geometry.biarc import vertex_tangents
    from gcs.geometry.splinegon import Splinegon
    from gcs.mapping import fit

    _, pts, v = _bar_and_returns()
    starts = []
    real = fit._polish

    def first_folds(sg, p, s, before):
        starts.append(sg)
        return None if len(starts) == 1 else real(sg, p, s, before)

    monkeypatch.setattr(fit, "_polish", first_folds)
    out = fit.polish_splinegon(Splinegon(v, vertex_tangents(v)), pts)
    assert len(starts) == 2 and out is not None
    chord = np.roll(v, -1, axis=0) - np.roll(v, 1, axis=0)
    np.testing.assert_allclose(starts[1].vertices, v)
    np.testing.assert_allclose(starts[1].tangents, chord / np.linalg.norm(chord, axis=1, keepdims=True))


def test_an_outline_notched_by_rays_where_nothing_was_seen_still_fits_a_splinegon() -> None:
    # A demo flight's local fit (recorded): a face seen from one side, its unseen side the fill the
    # rays carved, notched at each ray's end.  Arcs through the notches' corners crossed each other at
    # the default smoothing, and the fit fell back to the plain polygon.
    from pathlib import Path

    from gcs.mapping.fit import FitSettings, _fit_ring

    data = np.load(Path(__file__).parent / "data" / "one_sided_outline.npz")
    ring, pts = data["ring"], data["returns"]
    once = _fit_ring(ring, pts, FitSettings(retry_windows_m=()))
    fit = _fit_ring(ring, pts, FitSettings())
    assert once is not None and once[3] == "polygon"
    assert fit is not None and fit[3] == "splinegon" and fit[0] is not None and fit[0].is_simple()
    assert 16 <= len(fit[1]) <= 20 and fit[2].is_valid
    # and it holds the face it saw: every return within 1 m of it (the polygon's chords cut off a quarter)
    near = shapely.contains_xy(fit[2].buffer(1.0), pts[:, 0], pts[:, 1])
    assert near.all() and shapely.contains_xy(once[2].buffer(1.0), pts[:, 0], pts[:, 1]).mean() < 0.9
