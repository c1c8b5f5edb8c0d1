"""Discrete Curve Evolution: what it keeps, and that it never makes a ring cross itself."""

from __future__ import annotations

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.mapping.vertices import relevance, select_vertices, spread_vertices


def star_ring(seed: int, n: int, noise: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = np.sort(rng.uniform(0, 2 * np.pi, n))
    a = np.unique(a)
    lobes = rng.integers(2, 7)
    r = 50 + 15 * np.sin(lobes * a + rng.uniform(0, 6)) + rng.normal(0, noise, len(a))
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def test_relevance_is_zero_on_a_straight_run_and_grows_with_turn_and_length() -> None:
    p = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    v = np.array([[1.0, 0.0], [1.0, 1.0], [10.0, 10.0]])
    n = np.array([[2.0, 0.0], [2.0, 0.0], [20.0, 0.0]])
    k = relevance(p, v, n)
    assert k[0] == 0.0
    assert 0 < k[1] < k[2]


def test_a_densified_square_keeps_its_corners() -> None:
    sq = shapely.segmentize(shapely.box(0, 0, 10, 10), 0.5)
    ring = np.asarray(sq.exterior.coords)[:-1]
    kept = ring[select_vertices(ring, 4)]
    assert sorted(map(tuple, np.round(kept, 9))) == [(0, 0), (0, 10), (10, 0), (10, 10)]


def test_small_rings_come_back_whole_and_keep_must_be_at_least_three() -> None:
    ring = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert select_vertices(ring, 20).tolist() == [0, 1, 2, 3]
    try:
        select_vertices(ring, 2)
    except ValueError:
        pass
    else:
        raise AssertionError("keep=2 accepted")


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(25, 300), noise=st.floats(0.0, 3.0),
       keep=st.integers(16, 20))
def test_selected_vertices_never_self_intersect(seed: int, n: int, noise: float, keep: int) -> None:
    ring = star_ring(seed, n, noise)
    if not shapely.Polygon(ring).is_valid:
        return  # the noise folded the input itself; DCE promises to keep a simple ring simple
    idx = select_vertices(ring, keep)
    assert np.all(np.diff(idx) > 0)
    assert len(idx) >= keep
    assert shapely.Polygon(ring[idx]).is_valid


def test_the_kept_vertices_are_spread_and_sit_where_the_boundary_bends() -> None:
    ring = star_ring(3, 400, 0.0)
    idx = select_vertices(ring, 20)
    assert len(idx) == 20
    gaps = np.diff(np.concatenate([idx, [idx[0] + len(ring)]]))
    assert gaps.max() < 0.25 * len(ring)  # no quarter of the boundary without a vertex
    poly = shapely.Polygon(ring[idx])
    assert poly.symmetric_difference(shapely.Polygon(ring)).area / shapely.Polygon(ring).area < 0.06


@settings(max_examples=60, deadline=None)
@given(st.integers(3, 200), st.lists(st.integers(0, 400), max_size=30), st.integers(3, 40))
def test_spread_vertices_keep_the_kept_and_halve_the_longest_runs(m: int, kept: list[int], target: int) -> None:
    idx = spread_vertices(m, kept, target).tolist()
    assert idx == sorted(set(idx)) and all(0 <= i < m for i in idx)
    assert {k % m for k in kept} <= set(idx)
    assert len(idx) == max(min(target, m), len({k % m for k in kept}))
    if kept and len(idx) > len({k % m for k in kept}):
        # Added points only ever split the longest run: no run is longer than the longest kept one.
        base = sorted({k % m for k in kept})
        longest = max(((base[(j + 1) % len(base)] - base[j]) % m or m) for j in range(len(base)))
        runs = [((idx[(j + 1) % len(idx)] - idx[j]) % m or m) for j in range(len(idx))]
        assert max(runs) <= longest
