"""Enclosed unexplored regions join the fragments of one obstacle (gcs.mapping.holes), on synthetic lanes."""

from __future__ import annotations

import numpy as np
import shapely

from gcs.mapping.free_space import FreeSpace
from gcs.mapping.global_map import GlobalMap
from gcs.mapping.holes import HoleSettings, enclosed_holes
from gcs.mapping.local_map import LocalMap, MapSettings

RADIUS = 50.0
EYE = np.eye(2) * 0.04


def lanes(reach: float, sides: tuple[str, ...] = ("n", "s", "e", "w"), gap: float = 100.0,
          seed: int = 0, centre: tuple[float, ...] = (0.0, 0.0), radius: float = RADIUS,
          step: float = 3.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A search round the origin: straight lanes ``gap`` m from it on ``sides``, 36 beams every ``step`` m,
    range ``reach``, and discs of ``radius`` at ``centre`` (x, y, x, y, ...).  (hits, their origins, free ray ends,
    their origins)."""
    rng = np.random.default_rng(seed)
    s = np.arange(-150.0, 150.0, step)
    along = {"n": (s, np.full_like(s, gap)), "s": (s, np.full_like(s, -gap)),
             "e": (np.full_like(s, gap), s), "w": (np.full_like(s, -gap), s)}
    org = np.vstack([np.column_stack(along[k]) for k in sides])
    a = np.arange(36) * (2 * np.pi / 36)
    o = np.repeat(org, len(a), axis=0)
    u = np.tile(np.column_stack([np.cos(a), np.sin(a)]), (len(org), 1))
    # The ray's first crossing of a circle: |o - c + t u| = r; the nearest of the discs.
    t = np.full(len(o), np.inf)
    for c in np.reshape(centre, (-1, 2)):
        oc = o - c
        b = np.einsum("ij,ij->i", oc, u)
        disc = b * b - (np.einsum("ij,ij->i", oc, oc) - radius**2)
        tc = -b - np.sqrt(np.maximum(disc, 0.0))
        t = np.where((disc > 0) & (tc > 0) & (tc < t), tc, t)
    hit = t <= reach
    pts = o[hit] + t[hit, None] * u[hit] + rng.normal(0, 0.05, (int(hit.sum()), 2))
    return pts, o[hit], o[~hit] + reach * u[~hit], o[~hit]


def local_map(reach: float, sides: tuple[str, ...] = ("n", "s", "e", "w"), **kw: object) -> LocalMap:
    pts, org, ends, free_org = lanes(reach, sides, **kw)
    lm = LocalMap(1)
    lm.add(pts, np.repeat(EYE[None], len(pts), axis=0), org, 1.0)
    lm.add_free(free_org, ends)
    lm.update(1.0, force=True)
    return lm


def iou(a: shapely.Geometry, b: shapely.Geometry) -> float:
    return a.intersection(b).area / a.union(b).area


def test_a_disc_seen_in_four_fragments_from_its_lanes_is_mapped_whole() -> None:
    # Lanes 100 m from the centre of a 50 m disc, range 60 m: each sees a 74 degree cap, and its
    # inside (and the corners between the caps, no more than 40 m from the centre) is the one place
    # no ray went.
    truth = shapely.Point(0, 0).buffer(RADIUS, quad_segs=64)
    lm = local_map(60.0)
    assert len(lm.obstacles()) == 4  # four caps, far apart
    whole, parts = GlobalMap(), GlobalMap(MapSettings(holes=None))
    whole.fuse({1: lm}, 1.0, polish=True)
    parts.fuse({1: lm}, 1.0, polish=True)
    (g,) = whole.obstacles.values()
    assert iou(g.shape.polygon, truth) > 0.9, iou(g.shape.polygon, truth)
    assert len(g.shape.vertices) <= 20
    assert len(parts.obstacles) == 4 and max(iou(p.shape.polygon, truth) for p in parts.obstacles.values()) < 0.5


def test_a_region_open_to_unexplored_space_joins_nothing() -> None:
    # Without the east lane the inside runs out east into space no ray reached: not enclosed.
    lm = local_map(60.0, ("n", "s", "w"))
    arrays = [t.arrays() for t in lm.tracks.values() if len(t.arrays()[0])]
    assert enclosed_holes([a[0] for a in arrays], [a[2] for a in arrays], [lm.free]) == []
    gm = GlobalMap()
    gm.fuse({1: lm}, 1.0, polish=True)
    assert len(gm.obstacles) == 3


def test_the_region_is_found_with_the_fragments_that_border_it() -> None:
    lm = local_map(60.0)
    arrays = [t.arrays() for t in lm.tracks.values() if len(t.arrays()[0])]
    (hole,) = enclosed_holes([a[0] for a in arrays], [a[2] for a in arrays], [lm.free])
    assert hole.members == (0, 1, 2, 3)
    # Its area: the disc, less the caps' 1 m margin, and the four corners no lane reached.
    area = hole.mask.sum() * hole.cell**2
    assert 0.9 * np.pi * RADIUS**2 < area < 1.1 * np.pi * RADIUS**2
    inside = shapely.Point(0, 0).buffer(RADIUS - 2.0)
    assert hole.share_in(inside) > 0.85
    # A cluster's raster over max_cells is built one obstacle's at a time: each of those is too small
    # to hold the disc's inside (it runs out of it), and one over the limit is not built at all.
    for cells in (40_000, 10):
        assert enclosed_holes([a[0] for a in arrays], [a[2] for a in arrays], [lm.free],
                              HoleSettings(max_cells=cells)) == []
    # Gaps between far rays are no inside: a region under min_area_m2 is not reported.
    assert enclosed_holes([a[0] for a in arrays], [a[2] for a in arrays], [lm.free],
                          HoleSettings(min_area_m2=1e5)) == []


def test_a_region_reaching_far_past_its_faces_is_not_their_inside() -> None:
    # Range 60 m and no big disc: the lanes leave an 80 m square unexplored in the middle.  A pillar
    # at its north edge, seen from the north lane, borders it; the square is not the pillar's inside.
    # (Within 60 m of the pillar's returns the square is not even enclosed: it runs out of the raster.)
    lm = local_map(60.0, centre=(0.0, 40.0), radius=12.0, step=0.5)
    arrays = [t.arrays() for t in lm.tracks.values() if len(t.arrays()[0])]
    assert len(arrays) == 1
    wide = HoleSettings(margin_m=100.0)
    assert enclosed_holes([a[0] for a in arrays], [a[2] for a in arrays], [lm.free]) == []
    loose = enclosed_holes([a[0] for a in arrays], [a[2] for a in arrays], [lm.free],
                           HoleSettings(margin_m=100.0, within=0.0))
    assert len(loose) == 1 and loose[0].mask.sum() * loose[0].cell**2 > 5000
    assert enclosed_holes([a[0] for a in arrays], [a[2] for a in arrays], [lm.free], wide) == []
    gm = GlobalMap(MapSettings(holes=wide))
    gm.fuse({1: lm}, 1.0, polish=True)
    (g,) = gm.obstacles.values()
    assert g.shape.polygon.area < 1000  # the pillar's 452 m2 and a one-sided view's fill (~700), not the square
    # No rays at all: nothing is enclosed.
    assert enclosed_holes([a[0] for a in arrays], [a[2] for a in arrays], [FreeSpace()]) == []


def test_two_obstacles_whose_gap_no_ray_entered_stay_two() -> None:
    # Two 20 m discs 6 m apart, seen from lanes on all four sides 60 m off: the rays reach 10 m short
    # of the middle, and the gap's middle is unexplored, one region with both insides.  Each disc is
    # seen from all round, so neither looks for a region; made to, their fits already fill 90 % of
    # it, so it joins nothing either way: the gap is not taken for an obstacle.
    lm = local_map(50.0, gap=60.0, centre=(-23.0, 0.0, 23.0, 0.0), radius=20.0, step=1.0)
    arrays = [t.arrays() for t in lm.tracks.values() if len(t.arrays()[0])]
    pts, org = [a[0] for a in arrays], [a[2] for a in arrays]
    assert enclosed_holes(pts, org, [lm.free]) == []
    looking = HoleSettings(surround=1.01)
    assert any(len(h.members) > 1 for h in enclosed_holes(pts, org, [lm.free], looking))  # one region, both
    fits = [o.shape.polygon for o in lm.obstacles()]
    assert len(fits) == len(pts) and enclosed_holes(pts, org, [lm.free], looking, shapes=fits) == []
    gm, plain = GlobalMap(), GlobalMap(MapSettings(holes=None))
    gm.fuse({1: lm}, 1.0, polish=True)
    plain.fuse({1: lm}, 1.0, polish=True)
    discs = [shapely.Point(x, 0).buffer(20.0, quad_segs=64) for x in (-23.0, 23.0)]
    assert len(gm.obstacles) == 2
    for g, p in zip(gm.obstacles.values(), plain.obstacles.values(), strict=True):
        assert g.shape.polygon.equals(p.shape.polygon)
        assert max(iou(g.shape.polygon, d) for d in discs) > 0.8  # each fills some of the unseen gap


def test_a_raster_whose_obstacles_and_rays_are_unchanged_is_reused() -> None:
    lm = local_map(60.0)
    arrays = [t.arrays() for t in lm.tracks.values() if len(t.arrays()[0])]
    pts, org = [a[0] for a in arrays], [a[2] for a in arrays]
    keys = [(1, k, 1) for k in range(len(pts))]
    first: dict = {}
    (a,) = enclosed_holes(pts, org, [lm.free], keys=keys, memo=({}, first))
    second: dict = {}
    (b,) = enclosed_holes(pts, org, [lm.free], keys=keys, memo=(first, second))
    assert b.mask is a.mask and b.members == a.members and second.keys() == first.keys()
    # A ray through the middle changes the crossed cells there: looked at again, and the region is cut.
    lm.add_free(np.array([[-150.0, 0.0]]), np.array([[150.0, 0.0]]))
    third: dict = {}
    got = enclosed_holes(pts, org, [lm.free], keys=keys, memo=(second, third))
    fresh = enclosed_holes(pts, org, [lm.free])
    assert [h.mask.sum() for h in got] == [h.mask.sum() for h in fresh]
    assert all(h.mask is not a.mask for h in got) and sum(h.mask.sum() for h in got) < a.mask.sum()
    # An obstacle whose returns changed (a new key) is looked at again too.
    fourth: dict = {}
    enclosed_holes(pts, org, [lm.free], keys=[(1, k, 2) for k in range(len(pts))], memo=(third, fourth))
    assert not fourth.keys() & third.keys()


def test_returns_added_since_the_last_refit_are_what_the_next_fusion_reads() -> None:
    # A pass north of a disc, fused; then an orbit whose returns join its track without a refit (an
    # obstacle is refitted only once it has grown 15 %).  The reused raster must not be the pass's: seen
    # from all round now, the disc looks for no region.
    lm = local_map(60.0, ("n",), gap=70.0, radius=20.0, step=1.0)
    gm = GlobalMap()
    gm.fuse({1: lm}, 1.0)
    (track,) = [t for t in lm.tracks.values() if len(t.arrays()[0])]
    fitted = track.fitted_version
    a = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    orbit = np.column_stack([40 * np.cos(a), 40 * np.sin(a)])
    towards = -orbit / 40.0
    hits = orbit + towards * 20.0
    lm.add(hits, np.repeat(EYE[None], len(hits), axis=0), orbit, 2.0)
    assert track.fitted_version == fitted  # no refit yet
    entries = [(1, ob) for ob in lm.obstacles()]
    polys = np.array([ob.shape.polygon for _, ob in entries], dtype=object)
    fresh = GlobalMap()._enclosed(entries, polys, {1: lm})
    assert [h.mask.sum() for h in gm._enclosed(entries, polys, {1: lm})] == [h.mask.sum() for h in fresh]


def _lane_views(maps: dict[int, LocalMap], views: dict[int, tuple[tuple[str, ...], float]], t: float) -> None:
    for sysid, (sides, reach) in views.items():
        pts, org, ends, free_org = lanes(reach, sides, seed=sysid)
        lm = maps.setdefault(sysid, LocalMap(sysid))
        if len(pts):
            lm.add(pts, np.repeat(EYE[None], len(pts), axis=0), org, t)
        lm.add_free(free_org, ends)
        lm.update(t, force=True)


def test_a_region_closed_later_by_another_vehicle_refits_the_group_it_borders() -> None:
    # Three vehicles see the north, east and south caps of the disc (one group at once); a fourth
    # flies the west lane later and sees nothing, but its rays close the region inside.  The group's
    # members have not changed: a cache keyed on them alone kept the open fit (IoU 0.70, refitted 0.93).
    truth = shapely.Point(0, 0).buffer(RADIUS, quad_segs=64)
    maps: dict[int, LocalMap] = {}
    _lane_views(maps, {1: (("n",), 60.0), 2: (("e",), 60.0), 3: (("s",), 60.0)}, 1.0)
    maps[4] = LocalMap(4)
    maps[4].add_free(np.full((1, 2), 900.0), np.full((1, 2), 901.0))  # known, nowhere near yet
    gm = GlobalMap()
    gm.fuse(maps, 1.0)
    (before,) = gm.obstacles.values()
    _lane_views(maps, {4: (("w",), 45.0)}, 2.0)
    changed = gm.fuse(maps, 2.0)
    (after,) = gm.obstacles.values()
    fresh = GlobalMap()
    fresh.fuse(maps, 2.0)
    (whole,) = fresh.obstacles.values()
    assert changed == [after.id] and after.members == before.members
    assert iou(after.shape.polygon, truth) == iou(whole.shape.polygon, truth) > iou(before.shape.polygon, truth) + 0.1
    refits = gm.counters["group_refits"]
    assert gm.fuse(maps, 3.0) == [] and gm.counters["group_refits"] == refits  # the same region: from the cache


def test_an_obstacle_that_borders_a_region_alone_fills_it_in_a_live_fusion() -> None:
    # One vehicle's three caps, associated into one track (range 70 m), and its west lane closing the
    # region: a group of one, which the live fusion took as the local fit, the region left to the polish.
    truth = shapely.Point(0, 0).buffer(RADIUS, quad_segs=64)
    pts, org, _, _ = lanes(70.0, ("n", "e", "s"), seed=7)
    _, _, ends, free_org = lanes(45.0, ("w",), seed=8)
    _, _, ends2, free_org2 = lanes(70.0, ("n", "e", "s"), seed=7)
    lm = LocalMap(1)
    lm.add(pts, np.repeat(EYE[None], len(pts), axis=0), org, 1.0)
    lm.add_free(np.vstack([free_org, free_org2]), np.vstack([ends, ends2]))
    lm.update(1.0, force=True)
    (local,) = lm.obstacles()
    gm = GlobalMap()
    gm.fuse({1: lm}, 1.0)
    (fused,) = gm.obstacles.values()
    assert gm.counters["group_refits"] == 1
    assert iou(fused.shape.polygon, truth) > iou(local.shape.polygon, truth) + 0.005
    assert iou(fused.shape.polygon, truth) > 0.92
