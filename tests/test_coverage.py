"""Kershner lattice and hex cover: counts, no holes, and a hole check that catches real holes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from scipy.spatial import cKDTree
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.geometry.coverage import (
    coverage_gap,
    hex_cells,
    hex_cover,
    is_covered,
    kershner_count_asymptotic,
    kershner_counts,
    kershner_rectangle,
)

SQ3 = math.sqrt(3.0)
FAST = settings(max_examples=int(__import__("os").environ.get("HYP_N", "25")), deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------- counts


def expected_count(w: float, h: float, r: float) -> int:
    """DESIGN.md's rule, written out again.  The inputs are rounded floats, so a
    value within rounding (1e-12) of a threshold counts as the threshold."""
    eps = 1e-12
    q = w / (1.5 * r)
    fq = q - math.floor(q + eps)
    m = math.floor(q + eps) + (1 if fq <= 2 / 3 + eps else 2)
    p = h / (SQ3 * r)
    fp = p - math.floor(p + eps)
    even = math.ceil(p - eps)
    odd = math.floor(p + eps) + (1 if fp <= 0.5 + eps else 2)
    n_even_cols = (m + 1) // 2
    return n_even_cols * even + (m - n_even_cols) * odd


@pytest.mark.parametrize(
    "q, p, m, even, odd",
    [
        (2.5, 2.25, 3, 3, 3),  # frac(q) <= 2/3: floor + 1; frac(p) <= 1/2: floor + 1
        (2.8, 2.75, 4, 3, 4),  # frac(q) > 2/3: floor + 2; frac(p) > 1/2: floor + 2
        (3.0, 3.0, 4, 3, 4),  # integers: m = q + 1, odd columns p + 1, even ceil(p) = p
        (0.5, 0.4, 1, 1, 1),
    ],
)
def test_counts_follow_design(q: float, p: float, m: int, even: int, odd: int) -> None:
    r = 7.0
    assert kershner_counts(q * 1.5 * r, p * SQ3 * r, r) == (m, even, odd)


@FAST
@given(
    w=st.floats(1.0, 30.0), h=st.floats(1.0, 30.0), r=st.floats(0.5, 100.0),
    ox=st.floats(-1e4, 1e4), oy=st.floats(-1e4, 1e4),
)
def test_rectangle_lattice_count_and_no_holes(w: float, h: float, r: float, ox: float, oy: float) -> None:
    W, H = w * r, h * r
    c = kershner_rectangle(W, H, r, origin=(ox, oy))
    assert len(c) == expected_count(W, H, r)
    # Column abscissae x_j = R/2 + 1.5 R j.
    xs = np.unique(np.round((c[:, 0] - ox) / r, 9))
    np.testing.assert_allclose(xs, 0.5 + 1.5 * np.arange(len(xs)), atol=1e-9)
    box = shapely.box(ox, oy, ox + W, oy + H)
    assert is_covered(box, c, r)
    # hex_cover of the rectangle is the same lattice, minus any circle whose cell
    # misses the box: when the last column is there only for its zigzag edge
    # (frac(q) small), its top circle's cell can lie wholly above the box.
    hc = hex_cover(box, r)
    d, _ = cKDTree(c).query(hc)
    assert len(hc) <= len(c) and d.max() < 1e-9 * r
    assert len(hc) >= len(c) - 1
    assert is_covered(box, hc, r)


def seed_variant(w: float, h: float, r: float) -> np.ndarray:
    """The seed's rule: one row count (ceil(p)) for every column, shifted or not."""
    m, even, _ = kershner_counts(w, h, r)
    pts = []
    for j in range(m):
        y0 = 0.5 * SQ3 * r if j % 2 == 0 else 0.0
        pts += [(0.5 * r + 1.5 * r * j, y0 + k * SQ3 * r) for k in range(even)]
    return np.array(pts)


@FAST
@given(w=st.floats(2.0, 30.0), n=st.integers(0, 15), f=st.floats(0.55, 1.0), r=st.floats(0.5, 100.0))
def test_seed_row_rule_leaves_a_hole(w: float, n: int, f: float, r: float) -> None:
    # frac(p) > 1/2 (or p an integer, f = 1): the shifted columns need one more circle.
    W, H = w * r, (n + f) * SQ3 * r
    area = shapely.box(0, 0, W, H)
    assert coverage_gap(area, seed_variant(W, H, r), r) > 0.05 * r
    assert is_covered(area, kershner_rectangle(W, H, r), r)


def test_first_column_at_R_leaves_a_hole() -> None:
    r, W, H = 10.0, 200.0, 150.0
    c = kershner_rectangle(W, H, r) + [0.5 * r, 0.0]  # x_0 = R instead of R/2
    gap = coverage_gap(shapely.box(0, 0, W, H), c, r)
    assert gap > 0.3 * r  # the corner strip x < R/2 between circles: sqrt(R^2 + 3R^2/4) - R = 0.32 R


# --------------------------------------------------------------------------- arbitrary areas


def convex(rng: np.random.Generator, size: float) -> shapely.Polygon:
    pts = rng.uniform(0, size, (int(rng.integers(3, 20)), 2))
    hull = shapely.MultiPoint(pts).convex_hull
    return hull if hull.geom_type == "Polygon" and hull.area > 1e-3 * size * size else shapely.box(0, 0, size, size / 3)


def star(rng: np.random.Generator, size: float, centre=(0.0, 0.0)) -> shapely.Polygon:
    k = int(rng.integers(5, 30))
    ang = np.sort(rng.uniform(0, 2 * np.pi, k))
    rad = rng.uniform(0.15, 0.5, k) * size
    return shapely.Polygon(np.column_stack([centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang)]))


def holed(rng: np.random.Generator, size: float) -> shapely.Polygon:
    """A rectangle with a star-shaped hole strictly inside it (a Polygon with an interior ring)."""
    outer = shapely.box(0, 0, size, size * rng.uniform(0.5, 1.0))
    cx, cy = outer.centroid.x, outer.centroid.y
    hole = shapely.make_valid(star(rng, size * 0.5, (cx, cy)))
    return outer.difference(hole)


KINDS = {"convex": convex, "star": star, "holed": holed}


def area_for(kind: str, seed: int, size_r: float, r: float) -> shapely.Geometry:
    rng = np.random.default_rng(seed)
    return shapely.make_valid(KINDS[kind](rng, size_r * r))


@FAST
@given(kind=st.sampled_from(sorted(KINDS)), seed=st.integers(0, 2**32 - 1), size=st.floats(1.0, 30.0),
       r=st.floats(0.5, 100.0))
def test_hex_cover_has_no_holes(kind: str, seed: int, size: float, r: float) -> None:
    area = area_for(kind, seed, size, r)
    c = hex_cover(area, r)
    assert len(c) >= 1
    assert is_covered(area, c, r)
    # Every kept cell meets the area.
    assert shapely.intersects(area, hex_cells(c, r)).all()


def test_multipolygon_and_empty() -> None:
    r = 5.0
    area = shapely.MultiPolygon([shapely.box(0, 0, 40, 30), shapely.box(100, 100, 130, 160)])
    c = hex_cover(area, r)
    assert is_covered(area, c, r)
    assert hex_cover(shapely.Polygon(), r).shape == (0, 2)
    with pytest.raises(TypeError):
        hex_cover(shapely.LineString([(0, 0), (1, 1)]), r)


@FAST
@given(kind=st.sampled_from(sorted(KINDS)), seed=st.integers(0, 2**32 - 1), size=st.floats(8.0, 30.0),
       r=st.floats(0.5, 100.0), pick=st.integers(0, 10**6))
def test_removing_an_interior_circle_is_caught(kind: str, seed: int, size: float, r: float, pick: int) -> None:
    area = area_for(kind, seed, size, r)
    c = hex_cover(area, r)
    deep = shapely.contains_xy(area.buffer(-2.0 * r), c[:, 0], c[:, 1])
    if not deep.any():
        area = shapely.box(0, 0, size * r, size * r)  # star shapes can be thin: fall back to a square
        c = hex_cover(area, r)
        deep = shapely.contains_xy(area.buffer(-2.0 * r), c[:, 0], c[:, 1])
    i = np.flatnonzero(deep)[pick % int(deep.sum())]
    gap = coverage_gap(area, np.delete(c, i, axis=0), r)
    # The removed centre is sqrt(3) R from its six neighbours.
    assert gap == pytest.approx((SQ3 - 1.0) * r, rel=1e-9)
    assert not is_covered(area, np.delete(c, i, axis=0), r)


# --------------------------------------------------------------------------- the gap itself


def test_gap_is_exact_on_boundary_between_samples() -> None:
    # The farthest point is where the Voronoi edge x = 2 crosses y = +-1,
    # not a vertex; a coarse sampling (0.77) would miss it, the Voronoi crossings do not.
    area = shapely.box(-1, -1, 5, 1)
    centres = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 30.0]])
    assert coverage_gap(area, centres, 1.0, resolution=0.77) == pytest.approx(math.sqrt(5) - 1, abs=1e-12)


def test_gap_interior_voronoi_vertex() -> None:
    # Three centres on a big triangle: the worst point is their circumcentre.
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 8.0]])
    area = shapely.Polygon(centres).buffer(0.5)
    ux = 5.0
    uy = 39.0 / 16.0  # circumcentre: 25 + uy^2 = (8 - uy)^2
    expected = math.hypot(ux, uy) - 1.0
    assert coverage_gap(area, centres, 1.0, resolution=3.0) == pytest.approx(expected, abs=1e-12)


def test_gap_trivial_cases() -> None:
    sq = shapely.box(0, 0, 2, 2)
    assert coverage_gap(sq, [[1.0, 1.0]], 1.0) == pytest.approx(math.sqrt(2) - 1, abs=1e-12)
    assert coverage_gap(sq, np.empty((0, 2)), 1.0) == math.inf
    assert is_covered(sq, [[1.0, 1.0]], 1.5)


def test_asymptotic_count() -> None:
    assert kershner_count_asymptotic(2.598076211353316, 1.0) == pytest.approx(1.0)
    r = 60.0
    big = len(hex_cover(shapely.box(0, 0, 20_000, 20_000), r))
    assert big / kershner_count_asymptotic(20_000**2, r) == pytest.approx(1.0, abs=0.02)


@FAST
@given(side=st.floats(3.0, 80.0), r=st.floats(0.5, 100.0), fx=st.floats(0.0, 1.0), fy=st.floats(0.0, 1.0))
def test_square_count_obeys_the_lattice_bound(side: float, r: float, fx: float, fy: float) -> None:
    """docs/algorithms.md: a lattice cover of an L x L square has at least
    (L/(1.5R) + 1/3) (L/(sqrt(3)R) + 1/2) circles, whatever the lattice's offset,
    which is why 5 % over Kershner's asymptote is out of reach at 1 km for R = 60 m."""
    L = side * r
    bound = (L / (1.5 * r) + 1.0 / 3.0) * (L / (SQ3 * r) + 0.5)
    area = shapely.box(0, 0, L, L)
    assert len(hex_cover(area, r)) >= bound - 1e-9
    # The same lattice shifted by a fraction of its period (3R along x, sqrt(3)R along y) against the square.
    cand = kershner_rectangle(L + 3.0 * r, L + SQ3 * r, r, origin=(-3.0 * r * fx, -SQ3 * r * fy))
    cells = hex_cells(cand, r)
    hit = shapely.intersects(area, cells)
    hit[hit] = ~shapely.touches(area, cells[hit])
    assert is_covered(area, cand[hit], r)
    assert hit.sum() >= bound - 1e-9
