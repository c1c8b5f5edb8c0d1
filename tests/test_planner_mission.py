"""Mission items from Dubins tours: the straight legs stay within the stated distance of the curve."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.estimation.frames import LocalFrame
from gcs.geometry.dubins import bisector_headings, dubins_shortest
from gcs.planner.mission_items import (
    FRAME_GLOBAL_RELATIVE_ALT,
    NAV_LOITER_UNLIM,
    NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    MissionSettings,
    arc_step_for,
    home_item,
    item_positions,
    leg_deviation,
    mission_items,
    renumber,
    sagitta,
    tour_points,
)

FAST = settings(max_examples=int(os.environ.get("HYP_N", "25")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow])
FRAME = LocalFrame(8.55, 47.4, 440.0)


def random_tour(rng: np.random.Generator, n: int, span: float, rho: float):
    pts = rng.uniform(-span, span, (n, 2))
    h = bisector_headings(pts)
    h[0] = rng.uniform(0, 2 * np.pi)
    poses = np.column_stack([pts, h])
    return dubins_shortest(poses[:-1], poses[1:], rho)


@FAST
@given(st.integers(0, 10_000), st.floats(5, 120), st.floats(0.05, 10), st.booleans())
def test_legs_within_stated_deviation(seed: int, rho: float, dev: float, straights: bool) -> None:
    rng = np.random.default_rng(seed)
    paths = random_tour(rng, int(rng.integers(2, 9)), 800.0, rho)
    s = MissionSettings(max_deviation_m=dev, straight_spacing_m=50.0 if straights else None)
    items = mission_items(paths, FRAME, s)
    measured = leg_deviation(items, FRAME, paths, step=0.05)
    assert measured <= dev, (measured, dev, rho)


@FAST
@given(st.floats(1, 500), st.floats(1e-3, 0.99))
def test_sagitta_inverts_arc_step(rho: float, frac: float) -> None:
    eps = frac * rho * (1 - math.cos(math.pi / 4))  # below the 90-degree cap
    step = arc_step_for(rho, eps)
    chord = 2 * rho * math.sin(step / (2 * rho))
    assert math.isclose(float(sagitta(rho, chord)), eps, rel_tol=1e-6, abs_tol=1e-12)


def test_layout_of_the_mission() -> None:
    rng = np.random.default_rng(3)
    paths = random_tour(rng, 6, 500.0, 40.0)
    items = mission_items(paths, FRAME, MissionSettings(altitude_m=60.0, acceptance_radius_m=7.0))
    assert [it.seq for it in items] == list(range(1, len(items) + 1))
    assert items[0].command == NAV_TAKEOFF and items[-1].command == NAV_LOITER_UNLIM
    assert all(it.command == NAV_WAYPOINT for it in items[1:-1])
    assert all(it.frame == FRAME_GLOBAL_RELATIVE_ALT and it.z == 60.0 for it in items)
    assert all(it.param2 == 7.0 for it in items[1:-1])
    assert items[-1].param3 == 40.0 and (items[-1].x, items[-1].y) == (items[-2].x, items[-2].y)
    # Takeoff at the start pose, waypoints through every path end (the circle centres).
    pos = item_positions(items, FRAME)
    assert np.allclose(pos[0], paths.start[0, :2], atol=0.02)
    ends = np.column_stack([paths.start[1:, :2].T, pos[-1]]).T if len(paths) > 1 else pos[-1:]
    for e in ends:
        assert np.min(np.hypot(*(pos - e).T)) < 0.02
    rtl = mission_items(paths, FRAME, MissionSettings(end="rtl"))
    assert rtl[-1].command == NAV_RETURN_TO_LAUNCH and len(rtl) == len(items)
    px4 = renumber(items, 0)
    assert [it.seq for it in px4] == list(range(len(items)))
    assert home_item((8.55, 47.4, 440.0)).x == 474000000


def test_spacing_setting_checked_and_used() -> None:
    rng = np.random.default_rng(5)
    paths = random_tour(rng, 5, 400.0, 50.0)
    allowed = MissionSettings(max_deviation_m=1.0).arc_step(50.0)
    with pytest.raises(ValueError, match="strays"):
        MissionSettings(max_deviation_m=1.0, spacing_m=allowed * 1.5).arc_step(50.0)
    fine = MissionSettings(max_deviation_m=1.0, spacing_m=allowed / 3)
    coarse = MissionSettings(max_deviation_m=1.0)
    assert len(tour_points(paths, fine)) > len(tour_points(paths, coarse))
    assert leg_deviation(mission_items(paths, FRAME, fine), FRAME, paths, 0.05) <= 1.0 / 9 + 0.02
    with pytest.raises(ValueError, match="max_deviation_m"):
        MissionSettings(max_deviation_m=0.005)


def test_deviation_measure_sees_a_bad_leg() -> None:
    """The measure is not a tautology: dropping items on a turn makes it exceed the bound."""
    rng = np.random.default_rng(11)
    paths = random_tour(rng, 6, 300.0, 60.0)
    items = mission_items(paths, FRAME, MissionSettings(max_deviation_m=0.5))
    thin = (items[0], *items[1:-1:4], items[-2], items[-1])
    assert leg_deviation(thin, FRAME, paths) > 0.5
