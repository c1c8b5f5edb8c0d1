"""A vehicle's ray grid: the counts an outline reads instead of sampling its returns' own rays."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.mapping.fit import fit_pieces
from gcs.mapping.free_space import TILE, FreeSpace, counts_at
from gcs.mapping.local_map import LocalMap
from gcs.mapping.outline import _fill_hull, _free_counts


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), x0=st.integers(-400, 400), y0=st.integers(-400, 400), n=st.integers(1, 60))
def test_a_window_holds_what_sampling_the_rays_on_that_raster_counts(seed: int, x0: int, y0: int, n: int) -> None:
    # Across tile borders and negative coordinates: the grid is the outline's own sampling, moved.
    rng = np.random.default_rng(seed)
    hits = rng.uniform(-80, 80, (n, 2)) + [x0, y0]
    org = hits + rng.uniform(-90, 90, (n, 2))
    grid = FreeSpace(0.5)
    d = hits - org
    length = np.hypot(*d.T)
    keep = length > 1.0
    grid.add(org[keep], (org + d * ((length - 1.0) / np.where(keep, length, 1.0))[:, None])[keep])
    lo = np.floor((hits.min(axis=0) - 20.0) / 0.5) * 0.5
    shape = (int(rng.integers(50, 400)), int(rng.integers(50, 400)))
    assert np.array_equal(grid.window(lo, shape), _free_counts(hits, org, lo, 0.5, shape, 1.0))


def test_batches_add_up_and_bad_rays_are_skipped() -> None:
    one, two = FreeSpace(), FreeSpace()
    a = np.array([[0.0, 0.0], [-5.0, 3.0]])
    b = np.array([[70.0, 10.0], [-200.0, 3.0]])
    one.add(a, b)
    two.add(a[:1], b[:1])
    two.add(a[1:], b[1:])
    two.add([[0.0, 0.0], [np.nan, 0.0], [0.0, 0.0]], [[0.0, 0.0], [1.0, 1.0], [5000.0, 0.0]])  # empty, NaN, 5 km
    lo = np.array([-210.0, -20.0])
    assert np.array_equal(one.window(lo, (60, 600)), two.window(lo, (60, 600)))
    assert one.rays == two.rays == 2 and one.cells == two.cells <= 8 * TILE * TILE  # where the rays went only


def test_a_window_off_the_lattice_is_refused_and_a_shift_moves_whole_cells() -> None:
    grid = FreeSpace(0.5)
    grid.add([[0.0, 0.25]], [[30.0, 0.25]])
    with pytest.raises(ValueError, match="lattice"):
        grid.window(np.array([0.2, 0.0]), (4, 4))
    moved = grid.shifted(np.array([1.1, -0.4]))  # 2 cells east, 1 south (rounded)
    assert np.array_equal(moved.window(np.array([-10.0, -10.0]), (40, 100)),
                          grid.window(np.array([-11.0, -9.5]), (40, 100)))
    assert grid.shifted(np.array([0.1, -0.2])) is grid


def test_rays_of_another_pass_carve_what_a_one_sided_view_filled() -> None:
    # A 40 m wall seen from the south only: its shadow fills north to the raster's edge.  The
    # vehicle's later pass north of it saw nothing there (max-range rays): that space is free.
    rng = np.random.default_rng(0)
    x = np.arange(-20.0, 20.0, 0.25)
    hits = np.column_stack([x, np.zeros_like(x)]) + rng.normal(0, 0.05, (len(x), 2))
    org = np.column_stack([x, np.full_like(x, -30.0)])
    alone = LocalMap(1)
    alone.add(hits, np.repeat((np.eye(2) * 0.01)[None], len(x), axis=0), org, 1.0)
    alone.update(1.0, force=True)
    (before,) = alone.obstacles()
    seen = LocalMap(1)
    seen.add(hits, np.repeat((np.eye(2) * 0.01)[None], len(x), axis=0), org, 1.0)
    y = np.arange(6.0, 40.0, 0.5)  # rays along the lane 6-40 m north of the wall, east to west
    seen.add_free(np.column_stack([np.full_like(y, 60.0), y]), np.column_stack([np.full_like(y, -60.0), y]))
    seen.update(1.0, force=True)
    (after,) = seen.obstacles()
    assert before.shape.polygon.bounds[3] > 12.0  # the shadow ran on north
    assert after.shape.polygon.bounds[3] < 7.5  # to the lane's rays, and no farther
    assert after.shape.polygon.area < 0.5 * before.shape.polygon.area


def test_an_orbited_obstacle_with_a_gap_in_its_seen_boundary_is_not_hollow() -> None:
    # 80 m across, 32 m of its edge never seen: the closing does not bridge the gap, and the cells
    # more than 15 m from every return were left out (IoU 0.54; the demo's copse: 0.51).
    rng = np.random.default_rng(1)
    a = rng.uniform(0.8, 2 * np.pi, 3000)
    pts = np.column_stack([40 * np.cos(a), 40 * np.sin(a)]) + rng.normal(0, 0.05, (len(a), 2))
    org = np.column_stack([70 * np.cos(a), 70 * np.sin(a)])
    (f,) = fit_pieces(pts, org)
    disc = shapely.Point(0, 0).buffer(40, quad_segs=64)
    assert f.polygon.intersection(disc).area / f.polygon.union(disc).area > 0.9


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 40))
def test_the_hull_fill_is_shapelys_point_in_hull_off_the_boundary(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-30, 30, (n, 2)) * rng.uniform(0.05, 1.0, 2)
    lo, c = np.array([-40.0, -40.0]), 0.5
    where = rng.random((160, 160)) < 0.7
    got = np.zeros_like(where)
    _fill_hull(got, pts, lo, c, where)
    rows, cols = np.nonzero(where)
    x, y = lo[0] + c * (cols + 0.5), lo[1] + c * (rows + 0.5)
    hull = shapely.MultiPoint(pts).convex_hull
    want = shapely.intersects_xy(hull, x, y)
    differ = got[rows, cols] != want
    assert shapely.dwithin(hull.boundary, shapely.points(np.column_stack([x[differ], y[differ]])), 1e-9).all()


def test_rays_kilometres_apart_are_counted_without_a_table_the_size_of_the_span() -> None:
    # A position glitch puts one scan 1000 km from the last: the tiles between are never allocated.
    grid = FreeSpace()
    grid.add([[0.0, 0.25], [1e6, 1e6 + 0.25]], [[10.0, 0.25], [1e6 + 10.0, 1e6 + 0.25]])
    assert grid.cells == 2 * TILE * TILE
    near, far = grid.window(np.array([0.0, 0.0]), (1, 20)), grid.window(np.array([1e6, 1e6]), (1, 20))
    assert np.array_equal(near, far) and near.sum() == np.ceil(10.0 / 0.35)  # a sample every 0.7 cell


def test_the_hull_fill_of_a_view_from_all_round_spans_its_own_cluster_only() -> None:
    # A disc orbited whole, and 150 returns of a wall 50 m east held in its track: the disc's hull
    # fill reached across the unseen 50 m to the wall (its piece's west edge moved from 49 to 25 m).
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 2 * np.pi, 1500)
    x = rng.uniform(62, 78, 150)
    pts = np.vstack([np.column_stack([12 * np.cos(a), 12 * np.sin(a)]), np.column_stack([x, np.zeros_like(x)])])
    org = np.vstack([np.column_stack([37 * np.cos(a), 37 * np.sin(a)]), np.column_stack([x, np.full_like(x, -25.0)])])
    pieces = fit_pieces(pts + rng.normal(0, 0.05, pts.shape), org)
    assert len(pieces) == 2
    assert min(f.polygon.bounds[0] for f in pieces if f.polygon.centroid.x > 30) > 45.0


def test_counts_saturate_at_a_byte() -> None:
    grid = FreeSpace()
    for _ in range(3):
        grid.add(np.tile([[0.1, 0.25]], (100, 1)), np.tile([[0.3, 0.25]], (100, 1)))  # one sample a ray
    assert grid.window(np.array([0.0, 0.0]), (1, 2)).tolist() == [[255, 0]]


def test_the_builder_hands_rays_that_hit_nothing_to_their_vehicles_grid() -> None:
    from gcs.estimation.range_points import RangeReturns
    from gcs.mapping.builder import MapBuilder

    n = 6
    org = np.zeros((n, 2))
    end = np.column_stack([np.arange(1, n + 1) * 10.0, np.zeros(n)])
    hit = np.array([False, False, False, True, True, True])
    sysid = np.array([1, 2, 1, 1, 1, 1])
    mb = MapBuilder()
    mb.add(RangeReturns(np.ones(n), sysid, org, end, np.repeat((np.eye(2) * 0.04)[None], n, axis=0), hit,
                        np.hypot(*end.T), np.zeros(n)))
    assert mb.counters["free"] == 3
    assert mb.local_map(1).free.rays == 2 + 3  # its free rays, and its hits' rays (1 m short)
    assert mb.local_map(2).free.rays == 1 and not mb.local_map(2).tracks


def test_marks_change_only_where_a_ray_crosses_a_cell_none_had() -> None:
    fs = FreeSpace()
    fs.add(np.array([[1.0, 1.0]]), np.array([[50.0, 1.0]]))
    lo, hi = np.array([0.0, 0.0]), np.array([60.0, 60.0])
    first = fs.marks(lo, hi)
    assert len(first) == 1  # one 64 m tile
    fs.add(np.array([[1.0, 1.0]]), np.array([[50.0, 1.0]]))  # the same cells again: counts, no new cell
    assert fs.marks(lo, hi) == first
    fs.add(np.array([[1.0, 30.0]]), np.array([[50.0, 30.0]]))
    assert fs.marks(lo, hi) != first
    assert fs.marks(np.array([500.0, 500.0]), np.array([600.0, 600.0])) == ()  # no rays there


def test_counts_at_points_read_a_tile_at_a_time_what_windows_hold() -> None:
    # Two grids, rays kilometres apart: each point gets its own cell's count, summed over the grids,
    # without a window over the whole span.
    a, b = FreeSpace(0.5), FreeSpace(0.5)
    a.add(np.array([[0.0, 10.0], [3000.0, -2000.0]]), np.array([[40.0, 10.0], [3000.0, -1960.0]]))
    b.add(np.array([[20.25, -5.0]]), np.array([[20.25, 30.0]]))
    pts = np.array([[10.1, 10.2], [20.3, 10.2], [3000.2, -1980.0], [500.0, 500.0], [-0.2, 10.2]])
    got = counts_at([a, b.shifted(np.array([0.0, 0.0]))], pts)
    lo = np.array([-1.0, 9.5])
    near = a.window(lo, (2, 44)) + b.window(lo, (2, 44))
    expect0 = near[int((10.2 - 9.5) // 0.5), int((10.1 + 1.0) // 0.5)]
    expect1 = near[int((10.2 - 9.5) // 0.5), int((20.3 + 1.0) // 0.5)]
    assert got[0] == expect0 > 0 and got[1] == expect1 > expect0  # two grids' rays cross there
    assert got[2] > 0 and got[3] == 0 and got[4] == 0  # far rays counted; no ray, or behind the origin
    assert counts_at([], pts).tolist() == [0] * 5 and len(counts_at([a], np.zeros((0, 2)))) == 0


def test_a_big_flush_is_counted_in_passes_that_add_up_to_one(monkeypatch: pytest.MonkeyPatch) -> None:
    # One pass over a vehicle's first 100,000 rays held 320 MB of temporaries; passes bound that.
    import gcs.mapping.free_space as fs

    rng = np.random.default_rng(5)
    starts = rng.uniform(-100, 100, (3000, 2))
    ends = starts + rng.normal(0, 40, (3000, 2))
    starts[::7] = starts[::7] + 1000.0  # a few far off, and the same cells crossed again and again
    windows = []
    for budget in (fs.MAX_COUNT_M, 500.0):  # one pass; about 250
        monkeypatch.setattr(fs, "MAX_COUNT_M", budget)
        grid = FreeSpace()
        for k in range(0, 3000, 1000):
            grid.add(starts[k:k + 1000], ends[k:k + 1000], margin=1.0)
        windows.append((grid.window(np.array([-200.0, -200.0]), (2800, 2800)), grid.rays, grid.cells))
    (one, rays1, cells1), (many, rays2, cells2) = windows
    assert one.sum() > 0 and np.array_equal(one, many) and rays1 == rays2 > 2500 and cells1 == cells2


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), k=st.integers(1, 5), band=st.integers(1, 5000))
def test_a_coarse_window_counts_the_cells_under_each_of_its_cells_per_coarse_step(seed: int, k: int,
                                                                                 band: int) -> None:
    from gcs.mapping.free_space import CoarseCounts

    rng = np.random.default_rng(seed)
    grid = FreeSpace(0.5)
    org = rng.uniform(-100, 100, (40, 2))
    grid.add(org, org + rng.uniform(-90, 90, (40, 2)))
    lo = np.floor(rng.uniform(-150, 50, 2) / (0.5 * k)) * (0.5 * k)
    ny, nx = int(rng.integers(1, 80)), int(rng.integers(1, 80))
    fine = grid.window(lo, (ny * k, nx * k))
    coarse = CoarseCounts(grid, k, band_cells=band)  # read in bands of rows: the same counts
    assert coarse.cell == 0.5 * k
    sums = fine.reshape(ny, k, nx, k).sum(axis=(1, 3))
    assert np.array_equal(coarse.window(lo, (ny, nx)), np.ceil(sums / k).astype(np.int64))


def test_an_outline_too_large_for_its_cells_is_carved_by_every_vehicles_rays_all_the_same() -> None:
    # A 60 x 20 m block seen from the north by vehicle A, whose fill would run 15 m on south of it;
    # vehicle B's rays (no hits) run east-west 9 m south of the block.  The coarse path (a raster over
    # `max_cells`) read the returns' own rays only, and kept the fill B's rays had crossed.
    from dataclasses import replace

    from gcs.mapping.outline import OutlineSettings, outline

    rng = np.random.default_rng(1)
    xs = np.arange(-60.0, 60.0, 1.0)
    beams = np.radians(np.arange(-60, 61, 5)) - np.pi / 2
    o = np.repeat(np.column_stack([xs, np.full_like(xs, 40.0)]), len(beams), axis=0)
    u = np.tile(np.column_stack([np.cos(beams), np.sin(beams)]), (len(xs), 1))
    t = (20.0 - o[:, 1]) / u[:, 1]  # the north face, y = 20
    hit = (t > 0) & (np.abs(o[:, 0] + t * u[:, 0]) <= 30.0)
    pts = o[hit] + t[hit, None] * u[hit] + rng.normal(0, 0.05, (int(hit.sum()), 2))
    a, b = FreeSpace(0.5), FreeSpace(0.5)
    a.add(o[hit], pts, 1.0)
    lane = np.column_stack([np.full(60, -80.0), 11.0 + 0.1 * np.arange(60) / 60])
    b.add(lane, lane + [160.0, 0.0])
    block = shapely.box(-30, 12, 30, 20)  # what the fill may hold: B's rays show the rest is free
    fine = OutlineSettings()
    coarse = replace(fine, max_cells=5_000)  # cells 2x coarser
    for s in (fine, coarse):
        alone = shapely.union_all([shapely.Polygon(r) for r in outline(pts, o[hit], s, free=(a,)).rings])
        both = shapely.union_all([shapely.Polygon(r) for r in outline(pts, o[hit], s, free=(a, b)).rings])
        assert alone.bounds[1] < 6.0  # the shadow, uncarved, runs on south past B's lane
        assert 10.0 < both.bounds[1] < 14.0 and both.intersection(block).area > 0.8 * block.area


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 80))
def test_a_batch_counted_on_one_raster_holds_what_counting_sample_by_sample_does(seed: int, n: int) -> None:
    # `_count` counts a batch's raster whole and cuts it into tiles; a batch too wide for that takes the
    # per-sample path: the two give the same tiles and the same marks.
    import gcs.mapping.free_space as fs

    rng = np.random.default_rng(seed)
    org = rng.uniform(-300, 300, (n, 2))
    end = org + rng.uniform(-130, 130, (n, 2))
    dense, sparse = FreeSpace(0.5), FreeSpace(0.5)
    for k in range(0, n, 7):  # several batches, each flushed: the marks see the tiles grow
        dense.add(org[k:k + 7], end[k:k + 7])
        _ = dense.rays
    limit = fs.MAX_DENSE_CELLS
    fs.MAX_DENSE_CELLS = 0
    try:
        for k in range(0, n, 7):
            sparse.add(org[k:k + 7], end[k:k + 7])
            _ = sparse.rays
    finally:
        fs.MAX_DENSE_CELLS = limit
    assert dense._tiles.keys() == sparse._tiles.keys()
    assert all(np.array_equal(dense._tiles[t], sparse._tiles[t]) for t in dense._tiles)
    assert dense._marks == sparse._marks


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 12), tile=st.integers(-3, 3))
def test_rays_on_the_lattice_and_at_tile_edges_count_as_the_outline_samples_them(seed: int, n: int, tile: int) -> None:
    # Ends on whole cells, and a hair under a tile's edge: the widened raster had no cell of margin past
    # the last, and a sample an ulp under the edge fell off it (15 of 101 counted).  Every sample is
    # counted; which of two cells one exactly on their border falls in depends on the raster's origin
    # in floats (it did before the widening too), so the totals are compared, not the cells.
    rng = np.random.default_rng(seed)
    edge = tile * TILE * 0.5
    starts = np.round(rng.uniform(-40, 40, (n, 2)) * 2) / 2 + edge
    ends = starts + np.round(rng.uniform(-30, 30, (n, 2)) * 2) / 2
    starts[0], ends[0] = (np.nextafter(edge, -np.inf), edge - 30.0), (np.nextafter(edge, -np.inf), edge)
    grid = FreeSpace(0.5)
    grid.add(starts, ends)
    lo = np.array([edge - 120.0, edge - 120.0])
    shape = (480, 480)
    assert grid.window(lo, shape).sum() == _free_counts(ends, starts, lo, 0.5, shape, 0.0).sum()
    one = FreeSpace(0.5)
    one.add(starts[:1], ends[:1])
    assert one.window(lo, shape).sum() == np.ceil(30.0 / 0.35)


def test_two_short_rays_far_apart_are_not_counted_on_a_raster_between_them() -> None:
    import gcs.mapping.free_space as fs

    calls = []
    grid = FreeSpace(0.5)
    sparse = grid._count_sparse
    grid._count_sparse = lambda *a: (calls.append(1), sparse(*a))  # type: ignore[method-assign]
    grid.add([[0.0, 0.0], [900.0, 900.0]], [[5.0, 0.0], [905.0, 900.0]])
    assert grid.rays == 2 and calls == [1]  # 1,800 x 1,800 cells for 30 samples: the per-sample path
    assert grid.window(np.array([0.0, 0.0]), (1, 12)).sum() == np.ceil(5.0 / 0.35)
    assert fs.MAX_DENSE_CELLS >= 4 * TILE * TILE
