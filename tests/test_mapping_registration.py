"""Point-to-plane registration of returns onto a curve (gcs.mapping.registration)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from gcs.geometry.splinegon import Splinegon
from gcs.mapping.registration import CurveIndex, Residuals


def _circle(r: float, cx: float = 0.0, cy: float = 0.0, n: int = 16) -> Splinegon:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return Splinegon.from_vertices(np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)]))


def _kidney() -> Splinegon:
    a = np.linspace(0, 2 * np.pi, 18, endpoint=False)
    rad = 30 + 8 * np.cos(2 * a) + 4 * np.sin(3 * a)
    return Splinegon.from_vertices(np.column_stack([rad * np.cos(a), rad * np.sin(a)]))


def _steps(curve: CurveIndex, pts: np.ndarray, n: int = 6) -> np.ndarray:
    """The offset ``n`` Gauss-Newton steps find for ``pts`` onto ``curve`` (each must exist)."""
    shift = np.zeros(2)
    for _ in range(n):
        step = curve.residuals(pts + shift).translation(gate=6.0, max_condition=30.0)
        assert step is not None
        shift += step
    return shift


def test_residuals_are_the_signed_distance_near_the_curve() -> None:
    sg = _kidney()
    rng = np.random.default_rng(1)
    on = sg.sample(0.37)
    pts = on + rng.normal(0, 1.0, on.shape)
    r = CurveIndex(sg).residuals(pts)
    # Outward normal, so the sign agrees with the splinegon's (negative inside); within 1 cm.
    np.testing.assert_allclose(r.signed, sg.signed_distance(pts), atol=0.01)
    assert np.all(r.dist >= np.abs(r.signed) - 1e-12)


@settings(max_examples=40, deadline=None)
@given(st.floats(10.0, 60.0), st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.integers(0, 10_000))
def test_steps_recover_a_whole_views_offset(r: float, dx: float, dy: float, seed: int) -> None:
    sg = _circle(r, 100.0, -50.0)
    rng = np.random.default_rng(seed)
    on = sg.sample(0.5)
    pts = on + (dx, dy) + rng.normal(0, 0.2, on.shape)
    curve = CurveIndex(sg)
    shift = _steps(curve, pts)
    # The estimate's own noise: 0.2 m over the returns, half of them fixing each axis; 5 sigma.
    np.testing.assert_allclose(shift, (-dx, -dy), atol=5 * 0.2 * np.sqrt(2 / len(pts)) + 0.01)
    assert curve.residuals(pts + shift).spread(6.0) < 0.25


def test_a_corner_keeps_each_faces_normal() -> None:
    # A square whose every edge the sweep guard turned into its chord: four straight faces.
    sq = Splinegon(np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]]),
                   np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]]), sweep_limit=0.05)
    assert sq.fallback.all()
    rng = np.random.default_rng(2)
    pts = sq.sample(0.3) + rng.normal(0, 1.0, (len(sq.sample(0.3)), 2))
    r = CurveIndex(sq).residuals(pts)
    err = np.abs(r.signed - sq.signed_distance(pts))
    # Off the corners the residual is the distance; a return beyond a corner sees one face's line.
    corner = np.min(np.hypot(*(pts[:, None, :] - sq.vertices[None]).transpose(2, 0, 1)), axis=1) < 3.0
    assert np.max(err[~corner]) < 1e-6
    assert np.percentile(err[corner], 90) < 0.5


def test_a_plain_polygon_is_a_curve_too() -> None:
    # A fit the guards left as the polygon through its vertices (clockwise here: orientation is the
    # index's job) registers a view like a splinegon does.
    poly = shapely.Polygon([(0.0, 0.0), (0.0, 30.0), (20.0, 45.0), (50.0, 30.0), (40.0, 0.0)])
    rng = np.random.default_rng(3)
    ring = poly.exterior
    on = np.array([ring.interpolate(d).coords[0] for d in np.arange(0.0, ring.length, 0.4)])
    r = CurveIndex(poly).residuals(on + rng.normal(0, 0.05, on.shape) + (0.0, 3.0))
    top = on[:, 1] < 1.0  # the bottom edge, moved 3 m up into the polygon: inside, 3 m off
    np.testing.assert_allclose(r.signed[top & (on[:, 0] > 5) & (on[:, 0] < 35)], -3.0, atol=0.2)
    pts = on + (1.5, -2.0) + rng.normal(0, 0.2, on.shape)
    shift = _steps(CurveIndex(poly), pts)
    np.testing.assert_allclose(shift, (-1.5, 2.0), atol=0.1)


def test_only_a_splinegon_or_a_polygon_without_holes_is_a_curve() -> None:
    ring = shapely.box(0.0, 0.0, 10.0, 10.0)
    for bad in (ring.difference(shapely.box(4.0, 4.0, 6.0, 6.0)), shapely.MultiPolygon([ring]), ring.exterior):
        with pytest.raises(TypeError, match="a curve is"):
            CurveIndex(bad)


def test_non_finite_returns_never_pull() -> None:
    sg = _circle(20.0)
    pts = np.vstack([sg.sample(1.0) + (0.5, 0.0), [[np.nan, 0.0], [np.inf, 1.0]]])
    r = CurveIndex(sg).residuals(pts)
    assert np.isinf(r.dist[-2:]).all() and np.isnan(r.signed[-2:]).all()
    step = r.translation(gate=3.0, max_condition=30.0)
    assert step is not None and np.all(np.isfinite(step))
    assert np.isfinite(r.spread(3.0))
    assert CurveIndex(sg).residuals(np.array([20.0, 0.0])).dist.shape == (1,)  # one point as (2,)


def test_a_straight_stretch_fixes_no_offset_along_itself() -> None:
    sg = _circle(500.0)
    arc = sg.sample(2.0)
    pts = arc[np.abs(arc[:, 1]) < 30] + (1.0, 0.0)  # 60 m of a 500 m circle: nearly straight
    assert CurveIndex(sg).residuals(pts).translation(gate=3.0, max_condition=30.0) is None


def test_too_few_returns_near_the_curve_move_nothing() -> None:
    sg = _circle(20.0)
    pts = np.array([[0.0, 0.0], [1.0, 1.0], [100.0, 0.0]])
    r = CurveIndex(sg).residuals(pts)
    assert r.translation(gate=3.0, max_condition=30.0) is None
    assert r.spread(3.0) == 3.0  # every one capped at the gate


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 60), st.floats(0.0, np.pi), st.floats(1.5, 100.0), st.integers(0, 2**32 - 1))
def test_a_translation_step_is_the_least_squares_one_and_refused_when_ill_conditioned(
        n: int, fan: float, max_condition: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    angle = rng.uniform(-fan / 2, fan / 2, n)  # normals within a fan: a narrow one is a straight wall
    normal = np.column_stack([np.cos(angle), np.sin(angle)])
    r = Residuals(rng.normal(0.0, 1.0, n), rng.uniform(0.0, 4.0, n), normal)
    near = r.dist < 3.0
    got = r.translation(3.0, max_condition, min_points=0)
    g = normal[near]
    a = g.T @ g
    cond = np.linalg.cond(a) if near.any() else np.inf
    if not np.isfinite(cond) or abs(cond - max_condition) < 1e-6 * max_condition:
        assume(False)  # a tie with the limit may go either way
    if cond > max_condition:
        assert got is None
    else:
        assert got is not None
        np.testing.assert_allclose(got, -np.linalg.solve(a, g.T @ r.signed[near]), rtol=1e-9, atol=1e-12)


def test_no_return_near_the_curve_fixes_nothing_even_when_none_are_required() -> None:
    empty = Residuals(np.zeros(0), np.zeros(0), np.zeros((0, 2)))
    assert empty.translation(1.0, 30.0, min_points=0) is None
