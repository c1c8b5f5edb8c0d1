"""Dubins paths: endpoints, curvature, optimality against OMPL and an independent scalar reference."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.geometry import dubins as D
from gcs.geometry.coverage import hex_cover

FAST = settings(max_examples=int(os.environ.get("HYP_N", "25")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow])
TAU = 2 * math.pi


def random_pairs(
    rng: np.random.Generator, n: int, span: float = 200.0, radii: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random pairs, with a share of the hard ones: close, goal on a turning circle, straight ahead.

    Turn radii uniform in [1, 100], or drawn from `radii`."""
    s = np.column_stack([rng.uniform(-span, span, (n, 2)), rng.uniform(-3 * np.pi, 3 * np.pi, n)])
    g = np.column_stack([rng.uniform(-span, span, (n, 2)), rng.uniform(-3 * np.pi, 3 * np.pi, n)])
    rho = rng.uniform(1.0, 100.0, n) if radii is None else rng.choice(radii, n)
    k = n // 8
    # Close pairs (CCC territory: within 4 rho).
    g[:k, :2] = s[:k, :2] + rng.uniform(-3, 3, (k, 2)) * rho[:k, None]
    # Goal on the start's left or right turning circle, heading tangent (a single arc).
    turn = rng.choice([-1.0, 1.0], k)
    phi = rng.uniform(0, TAU, k)
    h0 = s[k : 2 * k, 2]
    cx = s[k : 2 * k, 0] - turn * rho[k : 2 * k] * np.sin(h0)
    cy = s[k : 2 * k, 1] + turn * rho[k : 2 * k] * np.cos(h0)
    h1 = h0 + turn * phi
    g[k : 2 * k, 0] = cx + turn * rho[k : 2 * k] * np.sin(h1)
    g[k : 2 * k, 1] = cy - turn * rho[k : 2 * k] * np.cos(h1)
    g[k : 2 * k, 2] = h1
    # Goal straight ahead.
    ahead = rng.uniform(0, 5, k) * rho[2 * k : 3 * k]
    g[2 * k : 3 * k, 0] = s[2 * k : 3 * k, 0] + ahead * np.cos(s[2 * k : 3 * k, 2])
    g[2 * k : 3 * k, 1] = s[2 * k : 3 * k, 1] + ahead * np.sin(s[2 * k : 3 * k, 2])
    g[2 * k : 3 * k, 2] = s[2 * k : 3 * k, 2]
    return s, g, rho


# --------------------------------------------------------------------------- a slow scalar reference


def _arc(h_from: float, h_to: float, turn: int) -> float:
    a = ((h_to - h_from) * turn) % TAU
    return 0.0 if a > TAU - 1e-9 else a


def reference_shortest(s: np.ndarray, g: np.ndarray, rho: float) -> float:
    """Tangent-line construction in world coordinates, written apart from the module.

    CSC: the circle centres c0, c1 and their outer (same turn) or inner
    (opposite turns) tangent.  CCC: a middle circle tangent to both, on
    either side (both candidates tried).
    """
    x0, y0, h0 = s
    x1, y1, h1 = g

    def centre(x: float, y: float, h: float, t: int) -> np.ndarray:
        return np.array([x - t * rho * math.sin(h), y + t * rho * math.cos(h)])

    best = math.inf
    for t0 in (1, -1):
        for t1 in (1, -1):
            c0, c1 = centre(x0, y0, h0, t0), centre(x1, y1, h1, t1)
            dx, dy = c1 - c0
            dist = math.hypot(dx, dy)
            th = math.atan2(dy, dx)
            if t0 == t1:
                if dist < 1e-9 * rho:
                    best = min(best, rho * _arc(h0, h1, t0))
                else:
                    best = min(best, rho * (_arc(h0, th, t0) + _arc(th, h1, t0)) + dist)
                if dist <= 4 * rho:  # CCC with the middle circle turning the other way
                    half = math.sqrt(max(4 * rho * rho - dist * dist / 4, 0.0))
                    mid = (c0 + c1) / 2
                    nrm = np.array([-dy, dx]) / dist if dist > 0 else np.array([1.0, 0.0])
                    for side in (1, -1):
                        cm = mid + side * half * nrm
                        a = math.atan2(*(cm - c0)[::-1]) + t0 * math.pi / 2
                        b = math.atan2(*(c1 - cm)[::-1]) - t0 * math.pi / 2
                        L = rho * (_arc(h0, a, t0) + _arc(a, b, -t0) + _arc(b, h1, t0))
                        best = min(best, L)
            elif dist >= 2 * rho - 1e-9 * rho:
                ell = math.sqrt(max(dist * dist - 4 * rho * rho, 0.0))
                hs = th + t0 * math.atan2(2 * rho, ell)
                best = min(best, rho * (_arc(h0, hs, t0) + _arc(hs, h1, t1)) + ell)
    return best


def test_reference_on_known_cases() -> None:
    r = 2.0
    assert reference_shortest(np.array([0, 0, 0.0]), np.array([5, 0, 0.0]), r) == pytest.approx(5.0)
    # Half a turn left on the left circle.
    assert reference_shortest(np.array([0, 0, 0.0]), np.array([0, 4, np.pi]), r) == pytest.approx(np.pi * r)


def test_matches_independent_reference() -> None:
    rng = np.random.default_rng(7)
    s, g, rho = random_pairs(rng, 400)
    ours = D.dubins_shortest(s, g, rho).length
    ref = np.array([reference_shortest(s[i], g[i], rho[i]) for i in range(len(s))])
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-9)


# --------------------------------------------------------------------------- OMPL


def test_matches_ompl_10000_queries() -> None:
    ob = pytest.importorskip("ompl.base")
    rng = np.random.default_rng(11)
    n = 10_000
    s, g, rho = random_pairs(rng, n, radii=np.array([5.0, 20.0, 60.0, 150.0]))  # a space per radius
    ours = D.shortest_length(s, g, rho)
    spaces = {r: ob.DubinsStateSpace(float(r)) for r in np.unique(rho)}
    a, b = next(iter(spaces.values())).allocState(), next(iter(spaces.values())).allocState()
    ref = np.empty(n)
    for i in range(n):
        a.setX(s[i, 0]), a.setY(s[i, 1]), a.setYaw(s[i, 2])
        b.setX(g[i, 0]), b.setY(g[i, 1]), b.setYaw(g[i, 2])
        ref[i] = spaces[rho[i]].distance(a, b)
    np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-9)


# --------------------------------------------------------------------------- paths


def heading_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs((a - b + np.pi) % TAU - np.pi)


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 200))
def test_paths_start_and_end_where_asked(seed: int, n: int) -> None:
    s, g, rho = random_pairs(np.random.default_rng(seed), n, span=1000.0)
    p = D.dubins_shortest(s, g, rho)
    e = D.endpoints_of(p)
    assert np.abs(e[:, :2] - g[:, :2]).max() < 1e-9
    assert heading_diff(e[:, 2], g[:, 2]).max() < 1e-9
    np.testing.assert_array_equal(D.end_pose(s, p), e)
    pts, idx = D.sample_all(p, step=float(np.median(rho)) / 3)
    first = np.r_[0, np.flatnonzero(np.diff(idx)) + 1]
    last = np.r_[np.flatnonzero(np.diff(idx)), len(idx) - 1]
    assert np.abs(pts[first, :2] - s[:, :2]).max() < 1e-9
    assert heading_diff(pts[first, 2], s[:, 2]).max() < 1e-9
    assert np.abs(pts[last, :2] - g[:, :2]).max() < 1e-9
    assert heading_diff(pts[last, 2], g[:, 2]).max() < 1e-9


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 200))
def test_shortest_is_the_minimum_of_the_feasible_words(seed: int, n: int) -> None:
    s, g, rho = random_pairs(np.random.default_rng(seed), n)
    L = D.dubins_lengths(s, g, rho)
    p = D.dubins_shortest(s, g, rho)
    assert L.shape == (n, 6)
    assert np.isfinite(L[:, :2]).all()  # LSL and RSR always exist
    assert (p.length[:, None] <= L + 1e-12).all()
    # Equal to the minimum up to the 8-ulp tie-break of the vectorised argmin (dubins._argmin6).
    np.testing.assert_allclose(p.length, L.min(axis=1), rtol=4e-15, atol=0)
    np.testing.assert_allclose(p.segments.sum(axis=1), p.length, rtol=1e-12, atol=1e-9)
    assert (p.segments >= 0).all()
    # The middle arc of a chosen CCC word is longer than pi rho (Dubins' classification),
    # or empty: coinciding end circles make C(0)C a tie with the single-arc CSC.
    ccc = p.word >= 4
    mid = p.segments[ccc, 1]
    tie = np.isclose(L[ccc, :4].min(axis=1), p.length[ccc], rtol=1e-9)
    assert ((mid >= np.pi * p.rho[ccc] * (1 - 1e-9)) | ((mid < 1e-9) & tie)).all()


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 50), frac=st.floats(0.05, 1.5))
def test_never_tighter_than_rho_and_evenly_spaced(seed: int, n: int, frac: float) -> None:
    s, g, rho = random_pairs(np.random.default_rng(seed), n)
    p = D.dubins_shortest(s, g, rho)
    k = p.curvatures
    turns = D.WORD_TURNS[p.word]
    np.testing.assert_allclose(k * p.rho[:, None], turns, rtol=0, atol=1e-15)
    for i in range(min(n, 10)):
        step = frac * p.rho[i]
        pts = D.sample(p, i, step)
        assert len(pts) == math.floor(p.length[i] / step) + 1 + (p.length[i] % step > 1e-9 * step)
        dh = heading_diff(pts[1:, 2], pts[:-1, 2])
        assert (dh <= step / p.rho[i] + 1e-9).all()
        chord = np.hypot(*np.diff(pts[:, :2], axis=0).T)
        assert (chord <= step + 1e-9).all()
        # Schur: a curve of curvature <= 1/rho spans at least the chord of a rho-circle arc.
        lo = 2 * p.rho[i] * math.sin(min(step, math.pi * p.rho[i]) / (2 * p.rho[i]))
        assert (chord[:-1] >= lo - 1e-9).all()


def test_sampled_length_integrates_to_the_length() -> None:
    rng = np.random.default_rng(3)
    s, g, rho = random_pairs(rng, 60)
    p = D.dubins_shortest(s, g, rho)
    pts, idx = D.sample_all(p, step=0.5)  # rho >= 1: chords lose < step^2 / (24 rho^2) of an arc
    seg = np.hypot(*np.diff(pts[:, :2], axis=0).T)
    same = np.diff(idx) == 0
    total = np.bincount(idx[1:][same], weights=seg[same], minlength=len(p))
    np.testing.assert_allclose(total, p.length, rtol=0.5**2 / 24 + 1e-9, atol=1e-9)
    assert (total <= p.length + 1e-9).all()


def test_degenerate_cases() -> None:
    r = 3.0
    z = np.array([[10.0, -4.0, 1.0]])
    p = D.dubins_shortest(z, z, r)
    assert p.length[0] == pytest.approx(0.0, abs=1e-12)
    assert len(D.sample(p, 0, 1.0)) == 1
    ahead = np.array([[10.0 + 7 * math.cos(1.0), -4.0 + 7 * math.sin(1.0), 1.0]])
    assert D.shortest_length(z, ahead, r)[0] == pytest.approx(7.0, rel=1e-12)
    # The goal a quarter turn round the left circle: one arc, no 2*pi loop from rounding.
    for h in np.linspace(-7, 7, 57):
        c = np.array([-r * math.sin(h), r * math.cos(h)])
        goal = [c[0] + r * math.sin(h + 0.5 * np.pi), c[1] - r * math.cos(h + 0.5 * np.pi), h + 0.5 * np.pi]
        assert D.shortest_length([0, 0, h], goal, r)[0] == pytest.approx(0.5 * np.pi * r, rel=1e-9)
    # Far apart: CCC words do not exist.
    L = D.dubins_lengths([0, 0, 0], [100, 0, 0], 1.0)
    assert np.isinf(L[0, 4:]).all() and np.isfinite(L[0, :4]).all()
    with pytest.raises(ValueError):
        D.dubins_shortest(z, z, 0.0)
    with pytest.raises(ValueError):
        D.dubins_shortest(np.zeros((2, 3)), np.zeros((3, 3)), 1.0)


def test_arrays_are_read_only() -> None:
    p = D.dubins_shortest([0, 0, 0], [5, 5, 1], 2.0)
    with pytest.raises(ValueError):
        p.length[0] = 1.0


def test_compass_and_math_headings() -> None:
    np.testing.assert_allclose(D.compass_to_math([0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi]),
                               [0.5 * np.pi, 0.0, 1.5 * np.pi, np.pi], atol=1e-15)
    h = np.random.default_rng(0).uniform(-10, 10, 100)
    np.testing.assert_allclose(D.compass_to_math(D.math_to_compass(h)), D.wrap_angle(h), atol=1e-12)
    w = D.wrap_angle(np.array([-1e-17, TAU, -TAU, 3 * TAU + 0.25]))
    assert ((w >= 0) & (w < TAU)).all() and w[3] == pytest.approx(0.25)


# --------------------------------------------------------------------------- headings along a tour


def test_bisector_headings() -> None:
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    h = D.bisector_headings(pts)
    np.testing.assert_allclose(h, [0.0, 0.25 * np.pi, 0.75 * np.pi, np.pi], atol=1e-12)
    line = np.column_stack([np.arange(5.0), 2 * np.arange(5.0)])
    np.testing.assert_allclose(D.bisector_headings(line), math.atan2(2, 1), atol=1e-12)


def hex_tour(seed: int, r: float) -> np.ndarray:
    """Hex lattice points of a random box, visited column by column, alternately up and down."""
    rng = np.random.default_rng(seed)
    area = shapely.box(0, 0, rng.uniform(3, 12) * r, rng.uniform(3, 10) * r)
    c = hex_cover(area, r)
    cols = np.round(c[:, 0] / (1.5 * r)).astype(int)
    order = np.lexsort((np.where(cols % 2 == 0, c[:, 1], -c[:, 1]), cols))
    return c[order][: int(rng.integers(3, 40))]


@FAST
@given(seed=st.integers(0, 2**32 - 1), r=st.floats(20.0, 100.0), rho_frac=st.floats(0.2, 1.5))
def test_dp_headings_never_longer_than_bisector(seed: int, r: float, rho_frac: float) -> None:
    pts = hex_tour(seed, r)
    rho = rho_frac * r
    bis = D.tour_length(pts, D.bisector_headings(pts), rho)
    dp = D.tour_length(pts, D.dp_headings(pts, rho, k=36), rho)
    assert dp <= bis + 1e-9
    assert dp >= 0.999 * np.hypot(*np.diff(pts, axis=0).T).sum()  # never shorter than the polyline
