"""Mapping plans: orbit curvature and stand-off, the vehicle count rule, equal arcs, optimal assignment."""

from __future__ import annotations

import itertools
import math
import os

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.geometry.dubins import shortest_length
from gcs.planner.mapping_plan import MappingSettings, assign, plan_mapping, standoff_orbit, turn_radii, vehicles_needed

FAST = settings(max_examples=int(os.environ.get("HYP_N", "25")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


@st.composite
def regions(draw: st.DrawFn) -> shapely.Geometry:
    """Random star-shaped polygons (sharp corners, concavities), sometimes two apart."""
    k = draw(st.integers(3, 12))
    ang = np.sort(np.array([draw(st.floats(0, 2 * np.pi)) for _ in range(k)]))
    rad = np.array([draw(st.floats(10, 150)) for _ in range(k)])
    p = shapely.Polygon(np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])).buffer(0)
    if p.is_empty or p.area < 1:
        p = shapely.Point(0, 0).buffer(30)
    if draw(st.booleans()):
        p = p.union(shapely.Point(draw(st.floats(200, 600)), 0).buffer(draw(st.floats(5, 60))))
    return p


@FAST
@given(regions(), st.floats(5, 100), st.floats(5, 80), st.sampled_from(["ccw", "cw"]))
def test_orbit_never_tighter_than_rho_and_keeps_standoff(region, offset: float, rho: float, direction: str) -> None:
    orbit, d = standoff_orbit(region, offset, rho, step=5.0, direction=direction)
    assert d >= offset and d >= rho
    assert turn_radii(orbit).min() >= rho
    ring = shapely.LinearRing(orbit)
    assert ring.is_valid and ring.is_ccw == (direction == "ccw")
    # The stand-off holds for the sampled polygon itself (the chords are allowed for).
    assert shapely.distance(ring, region) >= d - 1e-6
    assert shapely.Polygon(orbit).contains(region) or shapely.Polygon(orbit).covers(region.convex_hull.buffer(-1e-6))


def test_vehicle_count_rule() -> None:
    assert vehicles_needed(1200.0, 20.0, 60.0, 10) == 1
    assert vehicles_needed(1201.0, 20.0, 60.0, 10) == 2
    assert vehicles_needed(10_000.0, 20.0, 60.0, 4) == 4  # capped by what is available
    assert vehicles_needed(1.0, 20.0, 60.0, 4) == 1
    with pytest.raises(ValueError):
        vehicles_needed(100.0, 1.0, 1.0, 0)


@FAST
@given(st.integers(0, 100_000), st.integers(1, 6), st.integers(0, 2))
def test_assignment_is_optimal_against_brute_force(seed: int, k: int, extra: int) -> None:
    rng = np.random.default_rng(seed)
    m = k + extra
    veh = np.column_stack([rng.uniform(-500, 500, (m, 2)), rng.uniform(-np.pi, np.pi, m)])
    tgt = np.column_stack([rng.uniform(-500, 500, (k, 2)), rng.uniform(-np.pi, np.pi, k)])
    rho = 40.0
    who, cost = assign(veh, tgt, rho)
    assert len(set(who.tolist())) == k
    assert np.allclose(cost, shortest_length(veh[who], tgt, rho))
    # Brute force over every injective vehicle -> target map, on the full cost matrix.
    full = shortest_length(np.repeat(veh, k, axis=0), np.tile(tgt, (m, 1)), rho).reshape(m, k)
    perms = np.array(list(itertools.permutations(range(m), k)))
    best = full[perms, np.arange(k)].sum(axis=1).min()
    assert math.isclose(cost.sum(), best, rel_tol=1e-12, abs_tol=1e-9)


def test_plan_splits_the_orbit_into_equal_arcs() -> None:
    region = shapely.Point(0, 0).buffer(120).union(shapely.box(100, -40, 260, 40))
    rng = np.random.default_rng(1)
    veh = np.column_stack([rng.uniform(-1500, 1500, (6, 2)), rng.uniform(-np.pi, np.pi, 6)])
    s = MappingSettings(offset_m=40.0, speed_mps=20.0, revisit_s=30.0)
    plan = plan_mapping(region, veh, 50.0, s)
    assert plan.vehicles == vehicles_needed(plan.length, 20.0, 30.0, 6) and plan.vehicles >= 2
    lens = [float(np.hypot(*np.diff(a, axis=0).T).sum()) for a in plan.arcs]
    assert np.allclose(lens, plan.length / plan.vehicles, rtol=2e-3)
    # Arcs join end to start, and every start heading follows the direction of travel.
    for i, a in enumerate(plan.arcs):
        assert np.allclose(a[0], plan.starts[i, :2], atol=1e-6)
        t = a[1] - a[0]
        assert math.cos(math.atan2(t[1], t[0]) - plan.starts[i, 2]) > 0.99
    assert np.allclose(plan.cost, shortest_length(veh[plan.vehicle], plan.starts, 50.0))
    assert len(set(plan.vehicle.tolist())) == plan.vehicles
