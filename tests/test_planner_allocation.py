"""Allocation: every circle once, contiguous shares of the sweep, honest costs, balance, 2-opt and DP never worse."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from gcs.geometry.coverage import hex_cover
from gcs.geometry.dubins import shortest_length
from gcs.planner.allocation import (
    AllocationSettings,
    allocate,
    dp_headings_from,
    sweep_order,
    tour_headings,
    two_opt,
)

FAST = settings(max_examples=int(os.environ.get("HYP_N", "25")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow])
QUICK = AllocationSettings(rounds=2, polish_evals=10)


@st.composite
def problems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, float, float]:
    r = draw(st.floats(20, 60))
    w, h = draw(st.floats(2 * r, 12 * r)), draw(st.floats(2 * r, 12 * r))
    area = shapely.box(0, 0, w, h)
    if draw(st.booleans()):  # a concave area: an L
        area = area.difference(shapely.box(w / 2, h / 2, w + 1, h + 1))
    c = hex_cover(area, r)
    nv = draw(st.integers(1, 7))
    starts = np.column_stack([
        [draw(st.floats(-200, w + 200)) for _ in range(nv)],
        [draw(st.floats(-200, h + 200)) for _ in range(nv)],
        [draw(st.floats(-math.pi, math.pi)) for _ in range(nv)],
    ])
    rho = draw(st.floats(10, 80))
    return c, starts, rho, r


@FAST
@given(problems(), st.sampled_from(["dp", "bisector"]))
def test_every_circle_once_in_contiguous_shares(prob: tuple, headings: str) -> None:
    c, starts, rho, r = prob
    a = allocate(c, starts, rho, r, AllocationSettings(headings=headings, rounds=2, polish_evals=10))
    allc = np.concatenate(a.tours)
    assert sorted(allc.tolist()) == list(range(len(c)))  # exactly once
    assert np.array_equal(np.sort(a.sweep), np.arange(len(c)))
    # Contiguous: each vehicle's circles are one run sweep[cuts[p]:cuts[p+1]] of the global sweep.
    pos = np.empty(len(c), dtype=int)
    pos[a.sweep] = np.arange(len(c))
    assert a.cuts[0] == 0 and a.cuts[-1] == len(c) and np.all(np.diff(a.cuts) >= 1)
    for v, t in enumerate(a.tours):
        if a.piece[v] < 0:
            assert len(t) == 0
            continue
        p = a.piece[v]
        assert sorted(pos[t].tolist()) == list(range(a.cuts[p], a.cuts[p + 1]))
    # Costs are the Dubins lengths through the poses, from the vehicle's own start pose.
    for v in range(len(starts)):
        ps = a.poses[v]
        assert np.allclose(ps[0], starts[v])
        if len(a.tours[v]):
            assert np.allclose(ps[1:, :2], c[a.tours[v]])
            legs = shortest_length(ps[:-1], ps[1:], rho)
            assert math.isclose(a.transit[v], legs[0], rel_tol=1e-9, abs_tol=1e-9)
            assert math.isclose(a.tour_length[v], legs[1:].sum(), rel_tol=1e-9, abs_tol=1e-9)
            assert math.isclose(a.paths(v).length.sum(), a.cost[v], rel_tol=1e-9)
    assert np.all(a.owner >= 0)


def _connected(points: np.ndarray, step: float) -> bool:
    """True when the points form one piece of the graph joining points at most `step` apart."""
    if len(points) <= 1:
        return True
    pairs = cKDTree(points).query_pairs(1.01 * step, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points), len(points)))
    return connected_components(g, directed=False)[0] == 1


@FAST
@given(
    st.floats(20, 60), st.floats(3, 16), st.floats(3, 30), st.integers(1, 9), st.floats(10, 80),
    st.sampled_from(["spread", "home", "random"]), st.integers(0, 10_000),
)
def test_shares_are_connected_and_disjoint(r: float, wr: float, hr: float, nv: int, rho: float, kind: str, seed: int) -> None:
    """On a rectangle every share is one connected patch of lattice neighbours, and the shares partition the circles.

    A sweep run, even one cut inside a column: consecutive circles of a
    column sweep are lattice neighbours (sqrt(3) R apart) on a convex area.
    A zigzag-row sweep steps 3 R along a row left with one half at the
    area's edge (see `test_row_sweep_steps_between_neighbours`), so there
    the neighbour distance is 3 R.  Starts spread along an edge, all at one
    home, or anywhere around the area.
    """
    w, h = wr * r, hr * r
    c = hex_cover(shapely.box(0, 0, w, h), r)
    rng = np.random.default_rng(seed)
    if kind == "spread":
        starts = np.column_stack([np.linspace(0, w, nv), np.full(nv, -50.0), np.full(nv, math.pi / 2)])
    elif kind == "home":
        starts = np.tile([w / 2, -100.0, math.pi / 2], (nv, 1))
    else:
        starts = np.column_stack([rng.uniform(-200, w + 200, nv), rng.uniform(-200, h + 200, nv), rng.uniform(-np.pi, np.pi, nv)])
    a = allocate(c, starts, rho, r, QUICK)
    owner = a.owner
    assert np.all(owner >= 0) and sorted(np.concatenate(a.tours).tolist()) == list(range(len(c)))
    by_columns = np.array_equal(a.sweep, sweep_order(c, r, "x"))
    step = math.sqrt(3.0) * r if by_columns else 3.0 * r
    for v, t in enumerate(a.tours):
        assert np.array_equal(np.flatnonzero(owner == v), np.sort(t))
        assert _connected(c[t], step), (v, kind, by_columns)


def test_spread_starts_balanced() -> None:
    """Vehicles spread along the columns' ends: 17 long columns for 8 vehicles.

    Whole columns used to be the grain of a share here (six vehicles with two
    columns, two with three: max/min 1.31); with the mid-piece entry and the
    min-max partition a cut inside a column costs no transit (1.04).
    """
    r = 50.0
    c = hex_cover(shapely.box(0, 0, 1250, 2000), r)
    n = 8
    starts = np.column_stack([np.linspace(0, 1250, n), np.full(n, -50.0), np.full(n, math.pi / 2)])
    a = allocate(c, starts, 60.0, r)
    assert a.balance <= 1.15, a.cost
    # Not bought by making the cheap shares dearer: the largest share is below two and a half columns' sweep.
    column = 2000.0 + 2 * math.pi * 60.0  # one column and a turn
    assert a.cost.max() < 2.5 * column, a.cost
    # Deterministic: the same plan again.
    b = allocate(c, starts, 60.0, r)
    assert np.array_equal(a.cuts, b.cuts) and all(np.array_equal(x, y) for x, y in zip(a.tours, b.tours))


def test_sweep_is_boustrophedon() -> None:
    c = hex_cover(shapely.box(0, 0, 400, 300), 30.0)
    s = c[sweep_order(c, 30.0)]
    cols = np.rint((s[:, 0] - s[:, 0].min()) / 45.0)
    assert np.all(np.diff(cols) >= 0)  # column by column
    ups = [np.all(np.diff(s[cols == k, 1]) > 0) for k in np.unique(cols)]
    assert ups == [k % 2 == 0 for k in range(len(ups))]  # alternately up and down


@FAST
@given(st.integers(0, 10_000), st.floats(10, 80))
def test_two_opt_and_dp_never_worse(seed: int, rho: float) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 600, (int(rng.integers(4, 30)), 2))
    h0 = float(rng.uniform(-np.pi, np.pi))
    hb = tour_headings(pts, h0)
    base = shortest_length(np.column_stack([pts, hb])[:-1], np.column_stack([pts, hb])[1:], rho).sum()
    order, h = two_opt(pts, hb, rho)
    assert order[0] == 0 and sorted(order.tolist()) == list(range(len(pts)))
    q = np.column_stack([pts[order], h])
    assert q[0, 2] == h0
    after = shortest_length(q[:-1], q[1:], rho).sum()
    assert after <= base + 1e-6
    hd = dp_headings_from(pts[order], h0, rho, 12)
    d = np.column_stack([pts[order], hd])
    assert hd[0] == h0
    assert shortest_length(d[:-1], d[1:], rho).sum() <= shortest_length(
        np.column_stack([pts[order], tour_headings(pts[order], h0)])[:-1],
        np.column_stack([pts[order], tour_headings(pts[order], h0)])[1:], rho).sum() + 1e-6


def test_balance_goal_1000_circles_16_vehicles() -> None:
    """The issue's goal: max/min share cost <= 1.15 for 1,000 circles and 16 vehicles (home at the edge)."""
    r = 50.0
    c = hex_cover(shapely.box(0, 0, 2500, 2500), r)
    assert 950 <= len(c) <= 1100
    starts = np.tile([1250.0, -100.0, math.pi / 2], (16, 1))
    t0 = time.perf_counter()
    a = allocate(c, starts, 60.0, r)
    dt = time.perf_counter() - t0
    assert a.balance <= 1.15, a.cost
    assert dt < 5.0  # the benchmark holds the < 1 s goal; a loaded CI machine gets slack here


def test_fewer_circles_than_vehicles_and_bad_input() -> None:
    c = np.array([[0.0, 0.0], [100.0, 0.0]])
    a = allocate(c, np.tile([0.0, -100.0, 0.0], (4, 1)), 20.0, 30.0)
    assert sorted(len(t) for t in a.tours) == [0, 0, 1, 1] and (a.piece < 0).sum() == 2
    with pytest.raises(ValueError, match="no circles"):
        allocate(np.empty((0, 2)), [0, 0, 0], 20.0, 30.0)
    with pytest.raises(ValueError, match="starts"):
        allocate(c, np.zeros((2, 2)), 20.0, 30.0)
    with pytest.raises(ValueError, match="turn radius"):
        allocate(c, [0, 0, 0], -1.0, 30.0)


def test_per_vehicle_turn_radius() -> None:
    c = hex_cover(shapely.box(0, 0, 600, 600), 40.0)
    rho = np.array([20.0, 60.0, 40.0])
    a = allocate(c, np.tile([300.0, -50.0, math.pi / 2], (3, 1)), rho, 40.0, QUICK)
    for v in range(3):
        assert np.all(a.paths(v).rho == rho[v])


def test_row_sweep_steps_between_neighbours() -> None:
    r = 30.0
    c = hex_cover(shapely.box(0, 0, 400, 300), r)
    s = c[sweep_order(c, r, axis="y")]
    step = np.hypot(*np.diff(s, axis=0).T)
    rows = np.floor((s[:, 1] - s[:, 1].min()) / (math.sqrt(3) * r) + 1e-9)
    same = np.diff(rows) == 0
    # Zigzag row: neighbours sqrt(3) R apart; a row left with one half (the area's edge) steps 3 R.
    ok = np.isclose(step[same], math.sqrt(3) * r) | np.isclose(step[same], 3 * r)
    assert ok.all() and np.isclose(step[same], math.sqrt(3) * r).mean() > 0.8
    a = allocate(c, np.tile([200.0, -50.0, math.pi / 2], (3, 1)), 30.0, r, AllocationSettings(axes=("y",), rounds=1))
    assert sorted(np.concatenate(a.tours).tolist()) == list(range(len(c)))
