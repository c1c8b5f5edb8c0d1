"""Biarcs and arc batches: tangent continuity, circles reproduced exactly, distances and sampling."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.geometry.biarc import Arcs, biarc_parts, biarcs, chords_for, vertex_tangents

FAST = settings(max_examples=int(os.environ.get("HYP_N", "40")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow])
TAU = 2 * math.pi


def unit(a: np.ndarray) -> np.ndarray:
    return np.column_stack([np.cos(a), np.sin(a)])


def random_edges(rng: np.random.Generator, n: int, span: float = 100.0) -> tuple[np.ndarray, ...]:
    """Random edges with random tangents, plus a share of tangents near the chord direction."""
    p1 = rng.uniform(-span, span, (n, 2))
    p2 = p1 + rng.uniform(-span, span, (n, 2))
    t1, t2 = unit(rng.uniform(0, TAU, n)), unit(rng.uniform(0, TAU, n))
    k = n // 3
    chord = np.arctan2(*(p2 - p1)[:k].T[::-1])
    t1[:k] = unit(chord + rng.normal(0, 0.5, k))
    t2[:k] = unit(chord + rng.normal(0, 0.5, k))
    return p1, t1, p2, t2


def circle_points(rng: np.random.Generator, n: int, radius: float, centre: np.ndarray) -> np.ndarray:
    """n irregularly spaced points round a circle (gaps at least 1/20 of the mean)."""
    gaps = rng.uniform(0.05, 1.0, n)
    ang = rng.uniform(0, TAU) + np.cumsum(gaps) / gaps.sum() * TAU
    return centre + radius * unit(ang)


# --------------------------------------------------------------------------- biarcs


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 300))
def test_biarcs_start_end_and_are_tangent_continuous(seed: int, n: int) -> None:
    p1, t1, p2, t2 = random_edges(np.random.default_rng(seed), n)
    *_, bad = biarc_parts(p1, t1, p2, t2)
    ok = ~bad
    a = biarcs(p1[ok], t1[ok], p2[ok], t2[ok])
    assert len(a) == 2 * ok.sum()
    # Stored end points: exact, and the joint is shared bitwise.
    assert np.array_equal(a.start[0::2], p1[ok]) and np.array_equal(a.end[1::2], p2[ok])
    assert np.array_equal(a.end[0::2], a.start[1::2])
    # Tangents: t1 at the start, t2 at the end, one tangent at the joint.
    assert np.abs(a.start_tangent[0::2] - t1[ok]).max(initial=0) < 1e-9
    assert np.abs(a.end_tangent[1::2] - t2[ok]).max(initial=0) < 1e-9
    assert np.abs(a.end_tangent[0::2] - a.start_tangent[1::2]).max(initial=0) < 1e-9
    # Each arc really is an arc: start and end both at distance r from the centre.
    arc = ~a.is_segment
    for p in (a.start, a.end):
        r = np.hypot(*(p[arc] - a.center[arc]).T)
        assert np.abs(r - a.radius[arc]).max(initial=0) <= 1e-9 * np.maximum(a.radius[arc], 1.0).max(initial=1)
    # Equal lengths: |q1 - p1| = |p2 - q2| is the construction, so both halves' tangent
    # lines meet the joint tangent at the same distance d; check the halves' chords are finite.
    assert np.all(np.isfinite(a.length))


@FAST
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 40),
       log_r=st.floats(-1.0, 4.0), cx=st.floats(-1e4, 1e4), cy=st.floats(-1e4, 1e4))
def test_points_on_a_circle_give_the_circle_back(seed: int, n: int, log_r: float, cx: float, cy: float) -> None:
    rng = np.random.default_rng(seed)
    R, c = 10.0 ** log_r, np.array([cx, cy])
    v = circle_points(rng, n, R, c)
    t = vertex_tangents(v)
    # The exact circle tangent (CCW travel): perpendicular to the radius.
    exact = np.column_stack([-(v - c)[:, 1], (v - c)[:, 0]]) / R
    scale = (R + np.abs(c).max()) / R  # rounding of the inputs, relative to the radius
    assert np.abs(t - exact).max() < 1e-9 * scale
    a = biarcs(v, t, np.roll(v, -1, axis=0), np.roll(t, -1, axis=0))
    assert not np.any(a.is_segment)
    assert np.abs(a.radius - R).max() <= 1e-9 * R * scale
    assert np.abs(a.center - c).max() <= 1e-9 * R * scale
    assert np.all(a.ccw)
    assert abs(a.sweep.sum() - TAU) < 1e-9 * scale


def test_vertex_tangents_unit_and_errors() -> None:
    rng = np.random.default_rng(3)
    v = rng.uniform(-10, 10, (12, 2))
    t = vertex_tangents(v)
    assert np.allclose(np.hypot(*t.T), 1.0)
    with pytest.raises(ValueError, match="at least 3"):
        vertex_tangents(v[:2])
    with pytest.raises(ValueError, match="zero-length"):
        vertex_tangents(np.array([[0, 0], [1, 0], [1, 0], [0, 1.0]]))
    with pytest.raises(ValueError, match="straight back"):
        vertex_tangents(np.array([[0, 0], [1, 0], [2, 0], [1, 0.0]]))  # goes out and back along a line


# --------------------------------------------------------------------------- degenerate cases (DESIGN.md)


def test_t1_equals_t2_along_the_chord_gives_two_segments() -> None:
    a = biarcs([1, 2], [3, 4], [4, 6], [3, 4])  # tangents along v = (3, 4), not unit
    assert a.is_segment.all() and np.all(a.sweep == 0) and np.all(np.isnan(a.center))
    np.testing.assert_allclose(a.end[0], [2.5, 4.0])  # joint at the midpoint
    np.testing.assert_allclose(a.length.sum(), 5.0)


def test_t1_equals_t2_across_the_chord_gives_an_s_curve() -> None:
    # Parallel tangents, offset edge: two equal arcs turning opposite ways.
    a = biarcs([0, 0], [1, 0], [4, 2], [1, 0])
    assert not a.is_segment.any()
    assert a.sweep[0] == pytest.approx(-a.sweep[1]) and a.sweep[0] > 0
    assert a.radius[0] == pytest.approx(a.radius[1])
    np.testing.assert_allclose(a.end[0], [2, 1])
    assert np.abs(a.end_tangent[0] - a.start_tangent[1]).max() < 1e-12


def test_t1_opposite_t2_across_the_chord_gives_a_semicircle() -> None:
    a = biarcs([0, 0], [0, 1], [2, 0], [0, -1])
    np.testing.assert_allclose(a.radius, [1, 1])
    np.testing.assert_allclose(a.center, [[1, 0], [1, 0]], atol=1e-15)
    np.testing.assert_allclose(a.sweep, [-np.pi / 2, -np.pi / 2])
    np.testing.assert_allclose(a.end[0], [1, 1])


@pytest.mark.parametrize("args, why", [
    (([0, 0], [1, 0], [0, 0], [1, 0]), "zero-length edge"),
    (([0, 0], [-1, 0], [1, 0], [-1, 0]), "t1 = t2 pointing away from p2"),
    (([0, 0], [1, 0], [1, 0], [-1, 0]), "cusp: t1 = -t2 along the chord"),
    (([0, 0], [0, 0], [1, 0], [1, 0]), "zero tangent"),
])
def test_no_biarc_is_a_clear_error(args: tuple, why: str) -> None:
    with pytest.raises(ValueError, match=r"edge\(s\) \[0\]"):
        biarcs(*args)


def test_nearly_straight_half_is_a_segment_and_stays_accurate() -> None:
    eps = 1e-11  # tangent 1e-11 rad off the chord: radius ~ 5e10 x chord, taken as straight
    a = biarcs([0, 0], [1, eps], [10, 0], [1, -eps])
    assert a.is_segment.all()
    eps = 1e-7  # still an arc, radius ~ 5e7 m: distances must not lose the metre scale
    a = biarcs([0, 0], [1, eps], [10, 0], [1, -eps])
    assert not a.is_segment.any() and a.radius.min() > 1e7
    d = a.distance(np.array([[5.0, 1.0], [5.0, -2.0]])).min(axis=1)
    np.testing.assert_allclose(d, [1.0, 2.0], atol=1e-6)


# --------------------------------------------------------------------------- arcs: sampling, distance


def quarter() -> Arcs:
    return Arcs.from_arrays([[1, 0]], [[0, 1]], [[0, 0]], [1.0], [np.pi / 2])


def test_arc_basics() -> None:
    a = quarter()
    assert len(a) == 1 and a.ccw[0]
    assert a.length[0] == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(a.point_at(0, 0.5), [np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(a.start_tangent[0], [0, 1], atol=1e-15)
    np.testing.assert_allclose(a.end_tangent[0], [-1, 0], atol=1e-15)
    r = a.reversed()
    assert r.sweep[0] == -a.sweep[0] and np.array_equal(r.start, a.end)


@FAST
@given(seed=st.integers(0, 2**32 - 1), tol=st.floats(1e-4, 1.0))
def test_sample_sagitta_within_tol(seed: int, tol: float) -> None:
    p1, t1, p2, t2 = random_edges(np.random.default_rng(seed), 30)
    *_, bad = biarc_parts(p1, t1, p2, t2)
    a = biarcs(p1[~bad], t1[~bad], p2[~bad], t2[~bad])
    pts = a.sample(tol)
    k = chords_for(a.radius, a.sweep, tol)
    # Arcs of a biarc are chained inside each edge only: each edge adds its end point.
    assert len(pts) == k.sum() + (~bad).sum()
    # Every sampled point is on an arc, and the chords' midpoints are within tol of it.
    assert a.distance(pts).min(axis=1).max() < 1e-9 * (1 + np.abs(pts).max())
    arc = ~a.is_segment
    h = a.radius[arc] * (1 - np.cos(np.abs(a.sweep[arc]) / (2 * k[arc])))
    assert np.all(h <= tol * (1 + 1e-9))
    # The stated chord count is the least that meets tol (one fewer would not, unless 1).
    fewer = np.maximum(k[arc] - 1, 1)
    h1 = a.radius[arc] * (1 - np.cos(np.abs(a.sweep[arc]) / (2 * fewer)))
    assert np.all((k[arc] == 1) | (h1 > tol * (1 - 1e-9)))


@FAST
@given(seed=st.integers(0, 2**32 - 1))
def test_distance_matches_dense_sampling(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p1, t1, p2, t2 = random_edges(rng, 12, span=20.0)
    *_, bad = biarc_parts(p1, t1, p2, t2)
    p1, t1, p2, t2 = p1[~bad], t1[~bad], p2[~bad], t2[~bad]
    # Mix in straight edges.
    a0 = biarcs(np.r_[p1, [[0, 0]]], np.r_[t1, [[1, 0]]], np.r_[p2, [[5, 0]]], np.r_[t2, [[1, 0]]])
    pts = rng.uniform(-50, 50, (200, 2))
    d = a0.distance(pts)
    tol = 1e-4
    dense = [a0[i].sample(tol) for i in range(len(a0))]
    ref = np.column_stack([np.min(np.hypot(*(pts[:, None, :] - s[None]).transpose(2, 0, 1)), axis=1)
                           for s in dense])
    # Dense samples are on the arc: ref >= d; chord gaps of a tol-sampling are < sqrt(8 r tol).
    gap = np.array([np.max(np.hypot(*np.diff(s, axis=0).T)) for s in dense])
    assert np.all(ref >= d - 1e-9)
    assert np.all(ref - d <= gap[None, :] / 2 + 1e-9)
    dist, idx = a0.nearest(pts)
    np.testing.assert_array_equal(dist, d.min(axis=1))
    np.testing.assert_array_equal(idx, d.argmin(axis=1))


def test_distance_inside_and_outside_the_sweep() -> None:
    a = quarter()
    pts = np.array([[2, 2], [0.5, 0.5], [0, 0], [-1, 0], [1, -1], [3, 0]], dtype=float)
    d = a.distance(pts)[:, 0]
    np.testing.assert_allclose(d, [2 * np.sqrt(2) - 1, 1 - np.sqrt(0.5), 1, np.sqrt(2), 1, 2])
