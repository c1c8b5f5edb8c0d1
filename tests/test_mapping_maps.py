"""Association, local maps and global fusion, on synthetic returns (no sockets, no clock)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.mapping.association import AssociationSettings, CellTable, associate
from gcs.mapping.builder import MapBuilder
from gcs.mapping.global_map import GlobalMap, _contradicted
from gcs.mapping.local_map import LocalMap, MapSettings
from sitl_stub.score import score_map
from sitl_stub.world import load_world
from tests.scenes import barn_and_silo, scan_world

EYE = np.eye(2) * 0.04


def ring_points(cx: float, cy: float, r: float, n: int, a0: float = 0.0, a1: float = 2 * np.pi,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.uniform(a0, a1, n)
    pts = np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)]) + rng.normal(0, 0.1, (n, 2))
    org = np.column_stack([cx + (r + 40) * np.cos(a), cy + (r + 40) * np.sin(a)])
    return pts, np.repeat(EYE[None], n, axis=0), org


def test_gating_is_mahalanobis_a_confident_return_far_from_every_cell_is_new() -> None:
    table = CellTable(2.0)
    p, c, _ = ring_points(0, 0, 20, 400)
    table.add(p, c, np.full(len(p), 7))
    near = np.array([[20.3, 0.0]])
    far = np.array([[23.5, 0.0]])  # inside the 3x3 block of a cell, but many sigmas off its points
    s = AssociationSettings()
    _, gated = associate(table, near, EYE[None], s)
    assert gated == [{7}]
    _, gated = associate(table, far, EYE[None] * 0.01, s)
    assert gated == [set()]
    _, gated = associate(table, far, EYE[None] * 100.0, s)  # a vague return may belong
    assert gated == [{7}]


def test_two_obstacles_that_grow_together_merge() -> None:
    lm = LocalMap(1)
    a = ring_points(0, 0, 10, 300, 0.3, np.pi)  # two arcs of one circle, seen apart
    b = ring_points(0, 0, 10, 300, np.pi + 0.6, 2 * np.pi - 0.3, seed=1)
    lm.add(*a, t=1.0)
    lm.add(*b, t=2.0)
    assert len(lm.tracks) == 2
    gap = ring_points(0, 0, 10, 200, np.pi - 0.05, np.pi + 0.65, seed=2)
    lm.add(*gap, t=3.0)
    assert len(lm.tracks) == 1 and lm.counters["merges"] == 1
    lm.add(*ring_points(0, 0, 10, 100, -0.35, 0.35, seed=3), t=3.0)  # the other side's gap: no new merge
    assert len(lm.tracks) == 1 and lm.counters["merges"] == 1
    lm.update(3.0)
    (ob,) = lm.obstacles()
    assert abs(ob.shape.polygon.area - np.pi * 100) / (np.pi * 100) < 0.05


def test_one_obstacle_that_turns_out_to_be_two_splits() -> None:
    lm = LocalMap(1, MapSettings())
    p1 = ring_points(0, 0, 10, 500, seed=3)
    p2 = ring_points(34, 0, 10, 500, seed=4)  # 14 m apart, but a line of stray returns links them
    bridge_pts = np.array([[10.5 + 1.0 * i, 0.0] for i in range(14)])
    pts = np.vstack([p1[0], p2[0], bridge_pts])
    cov = np.vstack([p1[1], p2[1], np.repeat(EYE[None] * 25, len(bridge_pts), axis=0)])
    org = np.vstack([p1[2], p2[2], bridge_pts + [0.0, 40.0]])
    lm.add(pts, cov, org, t=1.0)
    assert len(lm.tracks) == 1  # one batch, linked through the strays
    lm.update(1.0)
    obs = lm.obstacles()
    assert len(obs) == 2 and lm.counters["splits"] == 1
    centres = sorted(round(o.shape.polygon.centroid.x) for o in obs)
    assert abs(centres[0]) <= 1 and abs(centres[1] - 34) <= 1
    for ob in obs:  # each fit's points index its own track's returns, the ones it was fitted to
        mine = lm.tracks[ob.id].arrays()[0][ob.shape.points]
        near = shapely.contains_xy(ob.shape.polygon.buffer(1.0), mine[:, 0], mine[:, 1])
        assert ob.shape.points.max() < ob.points and near.mean() > 0.95


def test_a_merge_keeps_the_older_tracks_first_sighting() -> None:
    lm = LocalMap(1)
    a = ring_points(0, 0, 10, 300, 0.3, np.pi)
    b = ring_points(0, 0, 10, 300, np.pi + 0.6, 2 * np.pi - 0.3, seed=1)
    lm.add(*b, t=5.0)
    lm.add(*a, t=0.0)  # the arcs' tracks: the newer id holds the older returns (as a split leaves them)
    lm.tracks[2].add(*ring_points(0, 0, 10, 20, 0.4, 0.5, seed=4), t=40.0)
    lm.add(*ring_points(0, 0, 10, 200, np.pi - 0.05, np.pi + 0.65, seed=2), t=41.0)
    (track,) = lm.tracks.values()
    assert lm.counters["merges"] == 1 and track.first_seen == 0.0 and track.updated == 41.0


def test_bad_values_are_counted_and_lose_nothing_else() -> None:
    lm = LocalMap(1)
    p, c, o = ring_points(0, 0, 10, 200)
    p[5] = [np.nan, 1.0]
    c[6] = np.nan
    o[7] = [np.inf, 0.0]
    lm.add(p, c, o, t=1.0)
    assert lm.counters["rejected"] == 3 and lm.counters["returns"] == 197


def test_refits_wait_for_enough_new_returns_and_force_refits_the_rest() -> None:
    lm = LocalMap(1, MapSettings(refit_growth=0.5, refit_min_new=10))
    lm.add(*ring_points(0, 0, 10, 200), t=1.0)
    assert lm.update(1.0) == [1]
    lm.add(*ring_points(0, 0, 10, 20, seed=9), t=2.0)
    assert lm.update(2.0) == []  # 10 % more returns: not worth a refit
    assert lm.update(2.0, force=True) == [1]


def test_global_fusion_joins_halves_seen_by_two_vehicles_and_is_incremental() -> None:
    mb = MapBuilder()
    from gcs.estimation.range_points import RangeReturns

    def returns(sysid: int, a0: float, a1: float, seed: int) -> RangeReturns:
        p, c, o = ring_points(100, 50, 25, 700, a0, a1, seed)
        n = len(p)
        return RangeReturns(np.full(n, 1.0), np.full(n, sysid), o, p, c, np.ones(n, bool),
                            np.hypot(*(p - o).T), np.zeros(n))

    mb.add(returns(1, -0.2, np.pi + 0.2, 1))
    mb.add(returns(2, np.pi - 0.2, 2 * np.pi + 0.2, 2))
    changed = mb.fuse(1.0, final=True)
    assert len(changed) == 1
    (g,) = mb.global_map.obstacles.values()
    assert g.observed_by == {1, 2}
    truth = shapely.Point(100, 50).buffer(25, quad_segs=128)
    assert g.shape.polygon.intersection(truth).area / g.shape.polygon.union(truth).area > 0.97
    refits = mb.global_map.counters["group_refits"]
    assert mb.fuse(2.0) == [] and mb.global_map.counters["group_refits"] == refits  # nothing changed
    mb.add(returns(2, 0.0, 2 * np.pi, 3))
    changed = mb.fuse(3.0, final=True)
    assert changed == [g.id]  # the same obstacle, refitted, keeps its id


def test_a_waypoint_refit_that_meets_another_vehicles_obstacle_is_fused_at_once() -> None:
    from gcs.estimation.range_points import RangeReturns

    def returns(sysid: int, x: float, a0: float, a1: float, seed: int) -> RangeReturns:
        p, c, o = ring_points(x, 50, 25, 700, a0, a1, seed)
        n = len(p)
        return RangeReturns(np.full(n, 1.0), np.full(n, sysid), o, p, c, np.ones(n, bool),
                            np.hypot(*(p - o).T), np.zeros(n))

    mb = MapBuilder()
    mb.add(returns(1, 100, -0.2, np.pi + 0.2, 1))
    assert mb.waypoint(1, 1.0, fuse=True) == [1]
    assert mb.counters["fusions_on_update"] == 0 and not mb.global_map.obstacles  # nothing else to meet
    mb.add(returns(2, 1000, 0.0, 2 * np.pi, 3))  # vehicle 2, far from vehicle 1's obstacle
    mb.waypoint(2, 2.0, fuse=True)
    assert mb.counters["fusions_on_update"] == 0
    mb.add(returns(2, 100, np.pi - 0.2, 2 * np.pi + 0.2, 2))  # and now the other half of 1's
    mb.waypoint(2, 3.0, fuse=True)
    assert mb.counters["fusions_on_update"] == 1 and mb.global_map.counters["fusions"] == 1
    shared = [g for g in mb.global_map.obstacles.values() if g.observed_by == {1, 2}]
    assert len(shared) == 1 and len(mb.global_map.obstacles) == 2
    mb.waypoint(2, 4.0, fuse=True)  # nothing refitted: nothing to fuse
    assert mb.global_map.counters["fusions"] == 1


@pytest.mark.parametrize("gap,fused", [(2.0, True), (4.5, False)])
def test_obstacles_meet_within_the_link_distance(gap: float, fused: bool) -> None:
    from gcs.estimation.range_points import RangeReturns

    def disc(sysid: int, x: float) -> RangeReturns:  # seen whole: its fit is the disc, 25 m round
        p, c, o = ring_points(x, 50, 25, 700, 0.0, 2 * np.pi, sysid)
        n = len(p)
        return RangeReturns(np.full(n, 1.0), np.full(n, sysid), o, p, c, np.ones(n, bool),
                            np.hypot(*(p - o).T), np.zeros(n))

    mb = MapBuilder()
    mb.add(disc(1, 100.0))
    mb.waypoint(1, 1.0, fuse=True)
    mb.add(disc(2, 150.0 + gap))  # link_m is 3 m
    mb.waypoint(2, 2.0, fuse=True)
    a, b = (lm.obstacles()[0].shape.polygon for lm in (mb.local[1], mb.local[2]))
    assert a.distance(b) == pytest.approx(gap, abs=0.5)
    assert mb.counters["fusions_on_update"] == int(fused)


def test_the_session_asks_for_fusions_at_waypoints_as_its_settings_say() -> None:
    from gcs.mapping.session import MappingSession, SessionSettings
    from gcs.protocol.dialect import mavlink as GM

    class Recorder:
        def __init__(self) -> None:
            self.fuse_flags: list[bool] = []

        def add(self, returns: object) -> None:
            pass

        def waypoint(self, sysid: int, t: float, *, fuse: bool = False) -> None:
            self.fuse_flags.append(fuse)

        def fuse(self, t: float, *, final: bool = False) -> list[int]:
            return []

    enc, dec = GM.MAVLink(None, 1, 1), GM.MAVLink(None)
    msgs = [GM.MAVLink_global_position_int_message(1000, 474000000, 85500000, 440000, 30000, 0, 0, 0, 0),
            GM.MAVLink_attitude_message(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            GM.MAVLink_mission_item_reached_message(1)]
    wire = [dec.decode(bytearray(m.pack(enc))) for m in msgs]
    for flag in (True, False):
        session = MappingSession(settings=SessionSettings(fuse_on_update=flag))
        rec = Recorder()
        session.builder = rec  # type: ignore[assignment]
        for m in wire:
            session.feed(1, m)
        assert rec.fuse_flags == [flag]


def test_one_vehicles_obstacles_that_touch_stay_as_its_local_map_holds_them() -> None:
    # Its two fits touch (their unseen fills meet in the gap), so they are one group; a refit of
    # their union decided across nothing and joined them.
    pts, org, _, _ = barn_and_silo()
    lm = LocalMap(1)
    lm.add(pts, np.repeat(EYE[None], len(pts), axis=0), org, 1.0)
    lm.update(1.0, force=True)
    local = lm.obstacles()
    assert len(local) == 2 and local[0].shape.polygon.distance(local[1].shape.polygon) < 3.0
    gm = GlobalMap()
    gm.fuse({1: lm}, 1.0)
    assert sorted(round(g.shape.polygon.area) for g in gm.obstacles.values()) == \
        sorted(round(o.shape.polygon.area) for o in local)
    assert gm.counters["group_refits"] == 0


def test_a_sliver_track_beside_a_vehicles_obstacle_joins_it() -> None:
    # A few returns its association left on a track of their own are a fragment, not an obstacle.
    p, c, o = ring_points(0, 0, 20, 1500, 0.0, np.pi, 1)  # half a disc, seen from outside
    lm = LocalMap(1)
    lm.add(p, c, o, 1.0)
    q, qc, qo = ring_points(0, 0, 20, 60, 3.6, 3.9, 2)  # 9 m on round its edge: too far to gate to it
    lm.add(q, qc, qo, 1.0)
    lm.update(1.0, force=True)
    assert [ob.points for ob in lm.obstacles()] == [1500, 60]
    gm = GlobalMap()
    gm.fuse({1: lm}, 1.0)
    assert len(gm.obstacles) == 1


def test_the_map_file_is_what_the_scorer_reads_and_finds_every_obstacle() -> None:
    w = load_world("convex")
    s = scan_world(w, seed=7, bias_sigma=0.0)
    maps = {}
    for v in np.unique(s.vehicle):
        lm = maps[int(v)] = LocalMap(int(v))
        for tk in np.unique(s.t[s.vehicle == v])[::5]:
            m = (s.vehicle == v) & (s.t >= tk) & (s.t < tk + 0.5)
            lm.add(s.points[m], s.cov[m], s.origin[m], float(tk))
        lm.update(0.0, force=True)
    gm = GlobalMap()
    gm.fuse(maps, 9.0)
    fc = gm.to_geojson(w.frame.lonlat if hasattr(w.frame, "lonlat") else
                       (lambda a: np.column_stack(w.frame.to_lonlat(a[:, 0], a[:, 1]))))
    for f in fc["features"]:
        p = f["properties"]
        assert {"id", "vertices", "arcs", "area_m2", "observed_by", "updated"} <= set(p)
        assert 16 <= p["vertices"] <= 20 and len(p["arcs"]) == 2 * p["vertices"]
        assert shapely.geometry.shape(f["geometry"]).is_valid
    rep = score_map(w, fc)
    assert rep.found == rep.total and rep.false_positives == 0
    assert rep.mean_iou > 0.97


@settings(max_examples=80, deadline=None)
@given(n=st.integers(1, 80), data=st.data())
def test_batch_components_match_scipy(n: int, data: st.DataObject) -> None:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from gcs.mapping.association import components

    m = data.draw(st.integers(0, 120))
    pairs = np.array(data.draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)),
                                        min_size=m, max_size=m)), dtype=np.int64).reshape(-1, 2)
    k, comp = components(n, pairs)
    k2, comp2 = connected_components(coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)),
                                     directed=False)
    assert k == k2 and len(set(zip(comp.tolist(), comp2.tolist()))) == k


def test_a_wall_seen_from_one_side_is_outlined_behind_its_returns_not_in_the_free_space() -> None:
    from gcs.mapping.outline import outline

    x = np.linspace(0, 60, 400)
    pts = np.column_stack([x, np.zeros_like(x)])
    origins = np.column_stack([x * 0.5 + 15, np.full_like(x, 40.0)])  # seen from y = +40
    (ring,) = outline(pts, origins).rings
    poly = shapely.Polygon(ring)
    # Nothing in the free space the rays crossed (beyond the wall's ends, unseen space may be filled)...
    assert poly.intersection(shapely.box(10, 1, 50, 40)).area < 1.0
    # ...and the unseen fill lies behind the wall.
    assert poly.intersection(shapely.box(10, -20, 50, 0)).area > 40 * 5


def test_a_disc_seen_from_one_side_is_filled_behind_its_face_not_beside_it() -> None:
    # A search pass sees one side of an obstacle. What its face hides from the sensors (each ray
    # continued past its hit) is where the rest of it is; filling all round the returns instead grew
    # the outline sideways (two obstacles 12 m apart met in the gap) and left it 15 m deep.
    from gcs.mapping.outline import outline

    rng = np.random.default_rng(0)
    a = rng.uniform(np.pi / 2, 3 * np.pi / 2, 500)  # the west half of a disc of radius 30
    pts = np.column_stack([30 * np.cos(a), 30 * np.sin(a)]) + rng.normal(0, 0.05, (500, 2))
    origins = pts + np.column_stack([np.full(500, -40.0), rng.uniform(-20, 20, 500)])  # seen from the west
    (ring,) = outline(pts, origins).rings
    poly = shapely.Polygon(ring)
    truth = shapely.Point(0, 0).buffer(30, quad_segs=64)
    assert poly.intersection(truth).area / poly.union(truth).area > 0.6  # 0.36 filling 15 m round the returns
    assert max(abs(poly.bounds[1]), abs(poly.bounds[3])) < 40.0  # 45 that way: 15 m past the disc's sides


def test_only_a_one_sided_view_is_filled_from_the_rays_shadows() -> None:
    # An orbit's seen boundary closes by itself; its unseen fill stays the 15 m round the returns,
    # so the shadow of a neighbour's returns held in its track cannot run on into the gap between
    # them (session 3: a lobe on the silo, toward the barn).
    from gcs.mapping.outline import OutlineSettings, outline
    from gcs.mapping.rays import surround as _surround

    rng = np.random.default_rng(1)
    th = rng.uniform(0, 2 * np.pi, 1500)
    sensor = np.column_stack([30 * np.cos(th), 30 * np.sin(th)])
    pts = 15 * sensor / 30 + rng.normal(0, 0.05, (1500, 2))  # a disc of radius 15, orbited at 30 m
    assert _surround(pts, sensor) == 1.0
    half = sensor[:, 0] < 0
    assert 0.4 <= _surround(pts[half], sensor[half]) < 0.75  # (the half-disc's centre is west of the disc's)
    west = th % (2 * np.pi)
    side = (west > 0.8 * np.pi) & (west < 1.2 * np.pi)
    assert _surround(pts[side], sensor[side]) < 0.5
    truth = shapely.Point(0, 0).buffer(15, quad_segs=64)
    for st in (OutlineSettings(), OutlineSettings(surround=1.01)):  # the 15 m fill, and shadows forced
        (ring,) = outline(pts, sensor, st).rings
        assert shapely.Polygon(ring).symmetric_difference(truth).area < 0.05 * truth.area


def test_a_shadow_stops_at_the_far_side_and_in_open_space() -> None:
    from gcs.mapping.outline import _hidden, _running_count

    assert _running_count(np.array([1, 0, 1, 1, 1, 0, 1], dtype=bool), np.array([0, 3])).tolist() == [1, 1, 2, 1, 2, 2, 3]
    c, lo = 0.5, np.array([0.0, 0.0])
    occb = np.zeros((20, 100), dtype=bool)
    occb[:, 10] = occb[:, 60] = True  # the near face (x 5 m) and the far one (x 30 m)
    freeb = np.zeros_like(occb)
    freeb[10:, 70:80] = True  # open space behind the far face in the upper rows
    pts = np.column_stack([np.full(20, 5.25), 0.25 + 0.5 * np.arange(20)])
    org = pts - (5.0, 0.0)  # rays heading +x
    hid = _hidden(pts, org, lo, c, occb, freeb, reach=120.0, free_run=2.0)
    assert hid[:, 11:60].all()  # hidden between the faces
    assert not hid[:10, 61:].any()  # the far side stops it
    occb[:, 60] = False  # no far face seen: on through the open space, stopped 2 m into it
    hid = _hidden(pts, org, lo, c, occb, freeb, reach=120.0, free_run=2.0)
    assert hid[:10, 11:].all() and hid[10:, 11:70].all()
    assert not hid[10:, 75:].any()


def test_an_obstacle_at_max_points_is_still_refitted() -> None:
    lm = LocalMap(1, MapSettings(max_points=500))
    lm.add(*ring_points(0, 0, 10, 600), t=1.0)
    assert lm.update(1.0) == [1]
    for k in range(3):
        lm.add(*ring_points(0, 0, 10, 400, seed=10 + k), t=2.0 + k)
        assert lm.update(2.0 + k) == [1]


def test_a_merge_of_two_fitted_obstacles_is_refitted_at_the_next_update() -> None:
    lm = LocalMap(1)
    lm.add(*ring_points(0, 0, 10, 2000, 0.3, np.pi), t=1.0)
    lm.add(*ring_points(0, 0, 10, 200, np.pi + 0.6, 2 * np.pi - 0.3, seed=1), t=1.0)
    assert sorted(lm.update(1.0)) == [1, 2]
    lm.add(*ring_points(0, 0, 10, 60, np.pi - 0.05, np.pi + 0.65, seed=2), t=2.0)
    assert lm.update(2.0) == [1]
    (ob,) = lm.obstacles()
    assert ob.points == 2260


def test_strays_that_never_become_an_obstacle_are_forgotten() -> None:
    lm = LocalMap(1, MapSettings(stray_after_s=10.0))
    rng = np.random.default_rng(0)
    strays = rng.uniform(-1000, 1000, (300, 2))
    lm.add(strays, np.repeat(EYE[None], 300, axis=0), strays + [0.0, 50.0], t=0.0)
    assert len(lm.tracks) == 300
    lm.update(5.0)
    assert len(lm.tracks) == 300
    lm.update(11.0)
    assert len(lm.tracks) == 0 and len(lm.cells) == 0 and lm.counters["strays_dropped"] == 300


def test_an_indefinite_covariance_is_refused() -> None:
    lm = LocalMap(1)
    p, c, o = ring_points(0, 0, 10, 50)
    c[0] = [[1.0, 50.0], [50.0, 1.0]]
    c[1] = [[1.0, 0.2], [0.0, 1.0]]  # not symmetric
    lm.add(p, c, o, t=0.0)
    assert lm.counters["rejected"] == 2


def test_a_split_keeps_the_id_on_the_bigger_piece() -> None:
    from gcs.mapping.fit import FittedShape

    gm = GlobalMap()
    wall = shapely.box(0, 0, 100, 20)
    gm.obstacles = {1: type("G", (), {"id": 1, "shape": FittedShape(None, np.zeros((4, 2)), wall, "polygon",
                                                                    np.zeros(0, np.int64))})()}
    stub = FittedShape(None, np.zeros((4, 2)), shapely.box(95, 0, 100, 20), "polygon", np.zeros(0, np.int64))
    main = FittedShape(None, np.zeros((4, 2)), shapely.box(0, 0, 94, 20), "polygon", np.zeros(0, np.int64))
    from gcs.mapping.global_map import _Fused

    a, b = (((1, 1, 1),), (), False), (((1, 2, 1),), (), False)
    gm._assign_ids([_Fused(stub, frozenset({1}), 1.0, a, None, ((1, 1),)),
                    _Fused(main, frozenset({1}), 1.0, b, None, ((1, 2),))], {a: [], b: []})
    assert gm.obstacles[1].shape is main


def test_a_failing_message_is_counted_by_the_live_mapper_and_said_once(caplog) -> None:
    from gcs.fleet.mapping import LiveMapper
    from gcs.mapping.session import MappingSession

    class Broken:
        def get_srcSystem(self) -> int:
            return 1

        def get_srcComponent(self) -> int:
            return 1

        def get_type(self) -> str:
            raise RuntimeError("hostile message object")

    m = LiveMapper(MappingSession(), thread=False)
    for _ in range(3):
        m._on_message(Broken(), None)
    assert m.errors == 3
    assert sum("live mapping failed" in r.message for r in caplog.records) == 1


def test_two_vehicles_displaced_by_their_gps_bias_are_aligned_before_fusion() -> None:
    from gcs.estimation.range_points import RangeReturns

    def returns(sysid: int, offset: float, a0: float, a1: float, seed: int) -> RangeReturns:
        p, c, o = ring_points(100, 50, 25, 900, a0, a1, seed)
        p, o = p + [offset, 0.0], o + [offset, 0.0]  # every return of this vehicle shifted alike
        n = len(p)
        return RangeReturns(np.full(n, 1.0), np.full(n, sysid), o, p, c, np.ones(n, bool),
                            np.hypot(*(p - o).T), np.zeros(n))

    truth = shapely.Point(100, 50).buffer(25, quad_segs=128)
    ious = {}
    for align in (0, 3):
        mb = MapBuilder(MapSettings(align_iterations=align))
        mb.add(returns(1, +2.0, -0.5, np.pi + 0.5, 1))  # the two views overlap on both sides
        mb.add(returns(2, -2.0, np.pi - 0.5, 2 * np.pi + 0.5, 2))
        mb.fuse(1.0, final=True)
        (g,) = mb.global_map.obstacles.values()
        ious[align] = g.shape.polygon.intersection(truth).area / g.shape.polygon.union(truth).area
    assert ious[3] > 0.985 and ious[3] > ious[0] + 0.01, ious


def test_a_live_refit_of_two_biased_views_moves_each_by_its_estimated_offset() -> None:
    # Each vehicle saw a different two thirds of the obstacle, 4 m apart (their biases): neither view
    # explains the other, so the group is refitted, from returns moved by the offsets the decision
    # estimated, to sit between the two.  Unmoved, the union was a blurred double outline.
    truth = shapely.Point(100, 50).buffer(25, quad_segs=128)
    maps = {}
    for sysid, dx, a0 in ((1, 2.0, 0.0), (2, -2.0, np.pi)):
        p, c, o = ring_points(100, 50, 25, 900, a0, a0 + 4 * np.pi / 3, seed=sysid)
        maps[sysid] = LocalMap(sysid)
        maps[sysid].add(p + (dx, 0.0), c, o + (dx, 0.0), 1.0)
        maps[sysid].update(1.0, force=True)
    gm = GlobalMap()
    gm.fuse(maps, 1.0)
    (g,) = gm.obstacles.values()
    assert gm.counters["group_refits"] == 1
    members = [(sysid, oid) for sysid, oid, _ in g.members]
    (blurred, *_) = gm._refit(members, maps)

    def iou(p: shapely.Polygon) -> float:
        return p.intersection(truth).area / p.union(truth).area

    # Over five pairs of seeds and both decision samplings (400/150, 200/100 returns) the moved refit scored
    # 0.957-0.996 (its raster's cells fall differently with shifts of a few cm), the blur 0.936-0.943;
    # the centre is right in every one.
    assert iou(g.shape.polygon) > 0.955 and iou(g.shape.polygon) > iou(blurred.polygon) + 0.02, \
        (iou(g.shape.polygon), iou(blurred.polygon))
    assert abs(g.shape.polygon.centroid.x - 100.0) < 0.5


def test_two_whole_views_offset_by_their_biases_fuse_without_a_refit_at_their_mean() -> None:
    # Both vehicles orbited the obstacle whole; their GPS biases differ by 3 m. The best-observed view
    # explains the other once the offset is estimated, so the live fusion costs no refit, and the
    # shape sits between the two (at the mean of the biases), not on either vehicle's.
    truth = shapely.Point(100, 50).buffer(25, quad_segs=128)
    maps = {}
    for sysid, offset, n in ((1, (1.5, 0.0), 1000), (2, (-1.5, 0.0), 900)):
        p, c, o = ring_points(100, 50, 25, n, seed=sysid)
        maps[sysid] = LocalMap(sysid)
        maps[sysid].add(p + offset, c, o + offset, 1.0)
        maps[sysid].update(1.0, force=True)
    gm = GlobalMap()
    gm.fuse(maps, 1.0)
    (g,) = gm.obstacles.values()
    assert gm.counters["group_refits"] == 0 and g.observed_by == {1, 2}
    centre = g.shape.polygon.centroid
    assert abs(centre.x - 100.0) < 0.3 and abs(centre.y - 50.0) < 0.3, (centre.x, centre.y)
    iou = g.shape.polygon.intersection(truth).area / g.shape.polygon.union(truth).area
    one_view = maps[1].obstacles()[0].shape.polygon
    assert iou > one_view.intersection(truth).area / one_view.union(truth).area + 0.02, iou
    # Views that agree need no offset: the best member's shape comes through unmoved.
    maps[2] = LocalMap(2)
    p, c, o = ring_points(100, 50, 25, 900, seed=5)
    maps[2].add(p + (1.5, 0.0), c, o + (1.5, 0.0), 1.0)
    maps[2].update(1.0, force=True)
    gm = GlobalMap()
    gm.fuse(maps, 1.0)
    (g,) = gm.obstacles.values()
    assert gm.counters["group_refits"] == 0 and g.shape is maps[1].obstacles()[0].shape


def test_an_offset_past_what_a_bias_can_be_is_refitted_not_slid() -> None:
    maps = {}
    for sysid, offset in ((1, 0.0), (2, 12.0)):
        p, c, o = ring_points(100, 50, 25, 900, seed=sysid)
        maps[sysid] = LocalMap(sysid)
        maps[sysid].add(p + (offset, 0.0), c, o + (offset, 0.0), 1.0)
        maps[sysid].update(1.0, force=True)
    gm = GlobalMap()
    assert gm.settings.explain_max_shift_m < 12.0
    gm.fuse(maps, 1.0)
    assert gm.counters["group_refits"] == 1
    # Within the cap the same pair is one explained obstacle between the two.
    gm = GlobalMap(MapSettings(explain_max_shift_m=15.0))
    gm.fuse(maps, 1.0)
    (g,) = gm.obstacles.values()
    assert gm.counters["group_refits"] == 0 and abs(g.shape.polygon.centroid.x - 106.0) < 0.5


def test_groups_decided_together_are_decided_as_each_alone() -> None:
    # The fusion decides every group in shared numpy passes (one tree over all the best curves):
    # a group's result must not depend on the others.  An explained pair, a pair offset past the
    # cap (refitted), a half seen by one vehicle only, and a part of an orbit that the orbit explains.
    scenes = {  # centre: per vehicle, (offset, arc start, arc end, returns)
        (0.0, 0.0): {1: ((1.5, 0.0), 0.0, 2 * np.pi, 900), 2: ((-1.5, 0.0), 0.0, 2 * np.pi, 800)},
        (400.0, 0.0): {1: ((0.0, 0.0), 0.0, 2 * np.pi, 900), 2: ((12.0, 0.0), 0.0, 2 * np.pi, 900)},
        (0.0, 400.0): {2: ((0.0, 0.0), 0.0, np.pi, 500)},
        (400.0, 400.0): {1: ((0.0, 1.0), 0.0, 2 * np.pi, 900), 2: ((0.5, 0.0), 0.2, np.pi - 0.2, 300)},
    }

    def build(which: list[tuple[float, float]]) -> dict[int, LocalMap]:
        maps = {1: LocalMap(1), 2: LocalMap(2)}
        for cx, cy in which:
            for sysid, (off, a0, a1, n) in scenes[cx, cy].items():
                p, c, o = ring_points(cx, cy, 25, n, a0, a1, seed=int(cx + cy) + sysid)
                maps[sysid].add(p + off, c, o + off, 1.0)
        for lm in maps.values():
            lm.update(1.0, force=True)
        return maps

    def _where(p: shapely.Polygon) -> tuple[int, int]:
        return round(p.centroid.x), round(p.centroid.y)

    together = GlobalMap()
    together.fuse(build(list(scenes)), 1.0)
    refits = 0
    alone: list[shapely.Polygon] = []
    for centre in scenes:
        gm = GlobalMap()
        gm.fuse(build([centre]), 1.0)
        refits += gm.counters["group_refits"]
        alone.extend(g.shape.polygon for g in gm.obstacles.values())
    assert together.counters["group_refits"] == refits >= 1
    got = sorted((g.shape.polygon for g in together.obstacles.values()), key=_where)
    alone.sort(key=_where)
    assert len(got) == len(alone) == len(scenes)
    for a, b in zip(got, alone, strict=True):
        assert shapely.hausdorff_distance(a, b) < 1e-9


def test_a_best_member_fitted_as_a_plain_polygon_registers_the_others_too() -> None:
    # Where the guards fell back to the polygon through the vertices, that polygon is the curve the
    # other vehicle's view is registered on: the pair is explained and sits between the two biases
    # (before, such a group was refitted from the unaligned union).
    maps = {}
    for sysid, offset, n in ((1, 1.5, 1000), (2, -1.5, 900)):
        p, c, o = ring_points(100, 50, 25, n, seed=sysid)
        maps[sysid] = LocalMap(sysid)
        maps[sysid].add(p + (offset, 0.0), c, o + (offset, 0.0), 1.0)
        maps[sysid].update(1.0, force=True)
        track = maps[sysid].tracks[maps[sysid].obstacles()[0].id]
        fit = track.fit[0]
        track.fit = [replace(fit, splinegon=None, kind="polygon", polygon=shapely.Polygon(fit.vertices))]
    gm = GlobalMap()
    gm.fuse(maps, 1.0)
    (g,) = gm.obstacles.values()
    assert gm.counters["group_refits"] == 0 and g.shape.kind == "polygon"
    assert abs(g.shape.polygon.centroid.x - 100.0) < 0.3, g.shape.polygon.centroid.x
    # In the map file its edges are the format's arcs too: straight segments, end to start, closed.
    (feature,) = gm.to_geojson(lambda xy: xy)["features"]
    arcs = feature["properties"]["arcs"]
    assert len(arcs) == feature["properties"]["vertices"] == len(g.shape.vertices)
    assert all(a["radius_m"] is None and a["end"] == b["start"] for a, b in zip(arcs, arcs[1:] + arcs[:1]))


def test_a_wrong_offset_puts_one_vehicles_returns_where_anothers_rays_went() -> None:
    # Two orbits of one disc, 3 m apart (their GPS biases).  Moved by the right offsets, hardly any
    # return of either lies in a cell the other's rays crossed; unmoved, many do, and moved the
    # wrong way more.  The final polish keeps the offsets that contradict the rays least.
    maps = {}
    for sysid, dx in ((1, 1.5), (2, -1.5)):
        p, c, o = ring_points(100, 50, 25, 900, seed=sysid)
        maps[sysid] = LocalMap(sysid)
        maps[sysid].add(p + (dx, 0.0), c, o + (dx, 0.0), 1.0)
        maps[sysid].update(1.0, force=True)
    arrays = {v: lm.tracks[lm.obstacles()[0].id].arrays()[0] for v, lm in maps.items()}
    p = np.concatenate(list(arrays.values()))
    who = np.concatenate([np.full(len(a), v) for v, a in arrays.items()])

    def contradicted(d: float) -> float:
        return _contradicted(p, who, maps, {1: np.array([-d, 0.0]), 2: np.array([d, 0.0])})

    right, none, wrong = contradicted(1.5), contradicted(0.0), contradicted(-1.5)
    assert right < 0.05 and none > right + 0.2 and wrong > none, (right, none, wrong)


def test_a_vehicle_without_global_position_int_still_gets_its_periodic_refits() -> None:
    # The schedule ticked on GLOBAL_POSITION_INT alone: a vehicle sending GPS_RAW_INT (or
    # LOCAL_POSITION_NED) only was refitted at its waypoints and never fused on time.
    from gcs.mapping.session import MappingSession, SessionSettings
    from gcs.protocol.dialect import mavlink as GM

    class Recorder:
        def __init__(self) -> None:
            self.waypoints: list[tuple[int, float]] = []
            self.fusions = 0

        def add(self, returns: object) -> None:
            pass

        def waypoint(self, sysid: int, t: float, *, fuse: bool = False) -> None:
            self.waypoints.append((sysid, t))

        def fuse(self, t: float, *, final: bool = False) -> list[int]:
            self.fusions += 1
            return []

    enc, dec = GM.MAVLink(None, 1, 1), GM.MAVLink(None)
    session = MappingSession(settings=SessionSettings(update_every_s=10.0, fuse_every_s=10.0))
    rec = Recorder()
    session.builder = rec  # type: ignore[assignment]
    for k in range(301):  # 30 s at 10 Hz (time_usec + 1: a time_usec of 0 is no stamp)
        for msg in (GM.MAVLink_attitude_message(k * 100, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                    GM.MAVLink_gps_raw_int_message(k * 100_000 + 1, 3, 474000000 + 100 * k, 85500000, 440000, 100, 100,
                                                   1500, 0, 12)):
            session.feed(1, dec.decode(bytearray(msg.pack(enc))))
            enc.seq = (enc.seq + 1) & 0xFF
    assert [round(t, 1) for _, t in rec.waypoints] == [10.0, 20.0, 30.0]
    assert rec.fusions == 3 and session.t_end == pytest.approx(30.0)


def test_a_global_obstacle_names_the_returns_its_shape_indexes() -> None:
    # Two vehicles orbit one disc; the better-observed member's fit explains the other's returns, so
    # the map takes it as it is: its points index that member's returns alone, not the two joined.
    rng = np.random.default_rng(5)
    maps = {}
    for sysid, n in ((1, 300), (2, 900)):
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        lm = LocalMap(sysid)
        ring = np.column_stack([np.cos(a), np.sin(a)])
        lm.add(10 * ring + rng.normal(0, 0.03, (n, 2)), np.repeat(np.eye(2)[None] * 0.01, n, axis=0), 25 * ring, 1.0)
        lm.update(1.0, force=True)
        maps[sysid] = lm
    gm = GlobalMap()
    gm.fuse(maps, 1.0)
    (g,) = gm.obstacles.values()
    (best,) = maps[2].obstacles()
    assert gm.counters["group_refits"] == 0 and len(g.members) == 2
    assert g.fitted_from == ((2, best.id),) and np.array_equal(g.shape.points, best.shape.points)
    # Refitted, its points index the members' returns joined in the order it names.
    every = GlobalMap(MapSettings(explain_fraction=1.01))
    every.fuse(maps, 1.0)
    (h,) = every.obstacles.values()
    joined = np.concatenate([maps[s].tracks[o].arrays()[0] for s, o in h.fitted_from])
    assert sorted(h.fitted_from) == [(1, 1), (2, 1)] and len(joined) == 1200
    assert h.shape.points.max() < len(joined) and len(h.shape.points) > 0.9 * len(joined)


def test_the_sessions_fusions_go_on_every_10_s_across_a_vehicles_reboot() -> None:
    # The schedule's clock was the latest vehicle time heard: a vehicle flown for 120 s and rebooted
    # got no fusion until its new clock passed 120 s (one flown an hour, none for an hour).
    from gcs.mapping.session import MappingSession
    from gcs.protocol.dialect import mavlink as GM

    fused: list[float] = []

    class Recorder:
        def add(self, returns: object) -> None:
            pass

        def waypoint(self, sysid: int, t: float, *, fuse: bool = False) -> None:
            pass

        def fuse(self, t: float, *, final: bool = False) -> list[int]:
            fused.append(t)
            return []

    enc, dec = GM.MAVLink(None, 1, 1), GM.MAVLink(None)
    session = MappingSession()
    session.builder = Recorder()  # type: ignore[assignment]
    boots = [range(0, 120_000, 500), range(200, 60_000, 500)]  # ms since boot: 120 s, a reboot, 60 s
    for t_ms in (t for boot in boots for t in boot):
        m = GM.MAVLink_global_position_int_message(t_ms, 474000000, 85500000, 440000, 30000, 0, 0, 0, 0)
        session.feed(1, dec.decode(bytearray(m.pack(enc))))
    after = [t for t in fused if t > 120.0]
    assert len(fused) >= 16 and len(after) >= 5  # a fusion every 10 s before the reboot and after it
    assert all(b > a for a, b in zip(fused, fused[1:], strict=False)) and session.t_end > 175.0
    # Two vehicles on one sysid, their boot clocks an hour apart, two messages each in turn: each
    # swing was a confirmed reboot, and the clock gained an hour at each (a fusion each time).
    fused.clear()
    session = MappingSession()
    session.builder = Recorder()  # type: ignore[assignment]
    for k in range(0, 300, 2):
        for t_ms in (3_600_000 + 200 * k, 3_600_000 + 200 * (k + 1), 200 * k, 200 * (k + 1)):
            m = GM.MAVLink_global_position_int_message(t_ms, 474000000, 85500000, 440000, 30000, 0, 0, 0, 0)
            session.feed(1, dec.decode(bytearray(m.pack(enc))))
    assert session.tracker.vehicles[1].ingest.counters.reboots > 100
    assert 3600.0 < session.t_end < 3700.0 and len(fused) <= 7
