"""Sensor models of the stub (sitl_stub.sensors): ray casting, contact, GPS."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, MultiPolygon, Point, Polygon, box

from sitl_stub.kinematics import VehicleState
from sitl_stub.sensors import (
    GpsModel,
    NoiseConfig,
    ObstacleContact,
    RangeSensorConfig,
    RayCaster,
    add_range_noise,
    heading_noise,
)

# --------------------------------------------------------------------------
# Worlds
# --------------------------------------------------------------------------


def dense_world() -> list[Polygon]:
    """Six curved obstacles resampled at 2 m spacing (~1500 edges in all),
    plus nothing else: the benchmark world of the brief."""
    specs = [
        ((130, 130), 100, 64, 0.3), ((520, 156), 76, 76, 0.0), ((325, 455), 114, 51, 1.0),
        ((650, 585), 64, 89, 0.5), ((156, 624), 89, 70, 2.0), ((546, 364), 57, 57, 0.0),
    ]
    out = []
    th = np.linspace(0.0, 2.0 * np.pi, 2000, endpoint=False)
    for (cx, cy), a, b, rot in specs:
        r = 1.0 + 0.15 * np.sin(3.0 * th + rot)
        x = a * r * np.cos(th)
        y = b * r * np.sin(th)
        ring = shapely.LinearRing(np.c_[cx + x * np.cos(rot) - y * np.sin(rot), cy + x * np.sin(rot) + y * np.cos(rot)])
        n = int(ring.length / 2.0)
        pts = shapely.line_interpolate_point(ring, np.linspace(0.0, ring.length, n, endpoint=False))
        out.append(Polygon(shapely.get_coordinates(pts)))
    return out


def mixed_world() -> list[Polygon | MultiPolygon]:
    """A polygon with a hole, a MultiPolygon, a circle and a triangle."""
    ring = Point(0.0, 0.0).buffer(40.0, quad_segs=16).difference(Point(5.0, 0.0).buffer(15.0, quad_segs=16))
    multi = MultiPolygon([box(100.0, 100.0, 130.0, 120.0), box(150.0, 80.0, 170.0, 140.0)])
    circle = Point(-100.0, 80.0).buffer(25.0, quad_segs=32)
    tri = Polygon([(60.0, -80.0), (120.0, -60.0), (70.0, -20.0)])
    return [ring, multi, circle, tri]


def brute_force(geoms, origin: np.ndarray, heading: float, max_range: float) -> tuple[float, int]:
    end = origin + max_range * np.array([math.sin(heading), math.cos(heading)])
    ray = LineString([origin, end])
    best, idx = math.inf, -1
    for i, g in enumerate(geoms):
        hit = shapely.intersection(ray, g.boundary)
        if not hit.is_empty:
            d = shapely.distance(Point(origin), hit)
            if d < best:
                best, idx = d, i
    return best, idx


# --------------------------------------------------------------------------
# Range sensor geometry
# --------------------------------------------------------------------------


def test_beam_angles() -> None:
    a = RangeSensorConfig().beam_angles()
    assert len(a) == 16
    assert np.all(np.diff(a) == pytest.approx(2 * math.pi / 16))
    assert 0.0 in a and math.pi in a and -math.pi not in a
    assert np.all((a > -math.pi) & (a <= math.pi))
    odd = RangeSensorConfig(beams=3).beam_angles()
    assert odd == pytest.approx(np.radians([-120.0, 0.0, 120.0]))
    front = RangeSensorConfig(beams=5, fov_deg=90.0).beam_angles()
    assert front == pytest.approx(np.radians([-45.0, -22.5, 0.0, 22.5, 45.0]))
    assert RangeSensorConfig(beams=1, fov_deg=30.0).beam_angles() == pytest.approx([0.0])
    with pytest.raises(ValueError):
        RangeSensorConfig(fov_deg=400.0)
    with pytest.raises(ValueError):
        RangeSensorConfig(min_range_m=200.0)


def test_circle_head_on() -> None:
    q = 32
    circle = Point(0.0, 50.0).buffer(20.0, quad_segs=q)
    rc = RayCaster([circle])
    sag = 20.0 * (1.0 - math.cos(math.pi / (4 * q)))  # max chord sagitta
    d, k = rc.cast(np.array([[0.0, 0.0], [50.0, 50.0], [0.0, 100.0]]), np.radians([0.0, 270.0, 180.0]), 120.0)
    assert d == pytest.approx([30.0, 30.0, 30.0], abs=sag + 1e-9)
    assert list(k) == [0, 0, 0]
    # at an angle: the ray grazes off-centre, compare with the exact circle
    off = 10.0
    d, _ = rc.cast(np.array([[off, 0.0]]), np.array([0.0]), 120.0)
    assert d[0] == pytest.approx(50.0 - math.sqrt(20.0**2 - off**2), abs=2 * sag)


def test_square_exact_distances() -> None:
    rc = RayCaster([box(10.0, 10.0, 30.0, 30.0)])
    cases = [
        ((0.0, 20.0), 90.0, 10.0),  # east, head on to the west face
        ((20.0, 0.0), 0.0, 10.0),  # north onto the south face
        ((20.0, 50.0), 180.0, 20.0),  # south onto the north face
        ((0.0, 0.0), 45.0, 10.0 * math.sqrt(2.0)),  # exactly onto the corner
        ((0.0, 20.0), 60.0, 10.0 / math.sin(math.radians(60.0))),
        # x = 40 - t/2, y = 0.866 t: passes east of the south face (x = 34.2
        # at y = 10) and meets the east face x = 30 at t = 20 (y = 17.3)
        ((40.0, 0.0), -30.0, 20.0),
    ]
    o = np.array([c[0] for c in cases])
    h = np.radians([c[1] for c in cases])
    d, k = rc.cast(o, h, 120.0)
    assert d == pytest.approx([c[2] for c in cases], abs=1e-12)
    assert np.all(k == 0)
    # along the line of the south face from outside: collinear edge skipped,
    # the corner is still hit
    d, _ = rc.cast(np.array([[0.0, 10.0]]), np.radians([90.0]), 120.0)
    assert d[0] == pytest.approx(10.0, abs=1e-12)


def test_misses_range_and_inside() -> None:
    rc = RayCaster([box(10.0, 10.0, 30.0, 30.0), box(-50.0, -50.0, -40.0, -40.0)])
    o = np.array([[0.0, 20.0]] * 4 + [[20.0, 20.0], [-45.0, -45.0]])
    h = np.radians([270.0, 90.0, 90.0, 90.0, 0.0, 123.0])
    rng = np.array([120.0, 9.99, 10.0, 10.01, 5.0, 1.0])
    d, k = rc.cast(o, h, rng)
    assert d[0] == np.inf and k[0] == -1  # away from everything
    assert d[1] == np.inf and k[1] == -1  # just short
    assert d[2] == 10.0 and k[2] == 0  # exactly at max range counts
    assert d[3] == 10.0 and k[3] == 0
    assert d[4] == 0.0 and k[4] == 0  # starts inside obstacle 0
    assert d[5] == 0.0 and k[5] == 1  # starts inside obstacle 1
    d, k = rc.cast(np.zeros((0, 2)), np.zeros(0), 120.0)
    assert d.shape == (0,) and k.shape == (0,)
    d, k = RayCaster([]).cast(np.array([[0.0, 0.0]]), np.array([0.0]), 120.0)
    assert d[0] == np.inf and k[0] == -1


def test_hole_and_multipolygon() -> None:
    geoms = mixed_world()
    rc = RayCaster(geoms)
    # from the centre of the hole (inside the ring's hole, so not inside it)
    d, k = rc.cast(np.array([[5.0, 0.0]]), np.radians([0.0]), 120.0)
    assert k[0] == 0 and d[0] == pytest.approx(15.0, abs=0.1)
    # through the gap between the two parts of the MultiPolygon
    d, k = rc.cast(np.array([[140.0, 0.0], [115.0, 0.0]]), np.radians([0.0, 0.0]), 200.0)
    assert d[0] == np.inf and d[1] == pytest.approx(100.0) and k[1] == 1


@pytest.mark.parametrize("world", ["dense", "mixed"])
def test_agrees_with_shapely_brute_force(world: str) -> None:
    geoms = dense_world() if world == "dense" else mixed_world()
    rc = RayCaster(geoms)
    rng = np.random.default_rng(7)
    lo, hi = (0.0, 750.0) if world == "dense" else (-150.0, 200.0)
    o = rng.uniform(lo, hi, (1500, 2))
    outside = ObstacleContact(geoms).inside(o[:, 0], o[:, 1]) < 0
    o = o[outside][:500]
    assert len(o) == 500
    h = rng.uniform(-math.pi, math.pi, len(o))
    # aim half the rays at a random obstacle's centre, so many of them hit
    c = shapely.get_coordinates(shapely.centroid(geoms))[rng.integers(0, len(geoms), 250)]
    h[:250] = np.arctan2(c[:, 0] - o[:250, 0], c[:, 1] - o[:250, 1]) + rng.normal(0.0, 0.2, 250)
    r = rng.uniform(20.0, 150.0, len(o))
    # ... with ranges from well short of the obstacle to past its centre
    r[:250] = np.hypot(*(c - o[:250]).T) * rng.uniform(0.3, 1.2, 250)
    d, k = rc.cast(o, h, r)
    hits = 0
    for i in range(len(o)):
        bd, bk = brute_force(geoms, o[i], h[i], r[i])
        if math.isinf(bd):
            assert d[i] == np.inf and k[i] == -1
        else:
            hits += 1
            assert abs(d[i] - bd) <= 1e-9, (i, d[i], bd)
            assert k[i] == bk
    print(f"\n{world}: {hits} of 500 rays hit")
    assert hits > 150  # the test exercised hits, not only misses


def test_scan_matches_cast() -> None:
    geoms = dense_world()
    rc = RayCaster(geoms)
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 750.0, 20)
    y = rng.uniform(0.0, 750.0, 20)
    x[0], y[0] = 130.0, 130.0  # inside an obstacle: all beams read 0
    yaw = rng.uniform(-math.pi, math.pi, 20)
    ang = RangeSensorConfig().beam_angles()
    d, k = rc.scan(x, y, yaw, ang, 120.0)
    assert d.shape == (20, 16)
    o = np.c_[np.repeat(x, 16), np.repeat(y, 16)]
    d2, k2 = rc.cast(o, (yaw[:, None] + ang[None, :]).ravel(), 120.0)
    assert np.array_equal(d.ravel(), d2) and np.array_equal(k.ravel(), k2)
    assert np.all(d[0] == 0.0) and np.all(k[0] == 0)


def test_ray_cast_rate_report() -> None:
    geoms = dense_world()
    rc = RayCaster(geoms)
    print(f"\nray caster: {len(geoms)} obstacles, {rc.n_edges} edges, 120 m rays")
    rng = np.random.default_rng(0)
    for n in (64, 800, 8000):
        o = rng.uniform(0.0, 750.0, (n, 2))
        h = rng.uniform(-math.pi, math.pi, n)
        rc.cast(o, h, 120.0)
        reps = max(1, 16000 // n)
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(reps):
                rc.cast(o, h, 120.0)
            best = min(best, (time.perf_counter() - t0) / reps)
        print(f"  {n:5d} rays/call: {n / best:10,.0f} rays/s ({best * 1e3:.2f} ms/call)")
    x = rng.uniform(0.0, 750.0, 50)
    y = rng.uniform(0.0, 750.0, 50)
    yaw = rng.uniform(-math.pi, math.pi, 50)
    ang = RangeSensorConfig().beam_angles()
    t0 = time.perf_counter()
    for _ in range(50):
        rc.scan(x, y, yaw, ang, 120.0)
    dt = (time.perf_counter() - t0) / 50
    print(f"  scan of 50 vehicles x 16 beams: {dt * 1e3:.2f} ms ({800 / dt:,.0f} rays/s)")


# --------------------------------------------------------------------------
# Contact
# --------------------------------------------------------------------------


def test_obstacle_contact() -> None:
    geoms = mixed_world()
    oc = ObstacleContact(geoms)
    x = np.array([30.0, 5.0, 115.0, 160.0, 140.0, -100.0, 80.0, 500.0])
    y = np.array([0.0, 0.0, 110.0, 100.0, 110.0, 80.0, -55.0, 500.0])
    assert list(oc.inside(x, y)) == [0, -1, 1, 1, -1, 2, 3, -1]
    assert oc.inside(np.array([]), np.array([])).shape == (0,)
    grid = oc.inside(np.full((2, 3), 30.0), np.zeros((2, 3)))
    assert grid.shape == (2, 3) and np.all(grid == 0)
    with pytest.raises(TypeError):
        ObstacleContact([LineString([(0, 0), (1, 1)])])


# --------------------------------------------------------------------------
# GPS and other noise
# --------------------------------------------------------------------------


def truth() -> VehicleState:
    return VehicleState(x=100.0, y=-50.0, alt=30.0, ve=3.0, vn=-4.0, vu=0.5, on_ground=False)


def test_gps_noise_statistics_without_bias() -> None:
    cfg = NoiseConfig().without_bias()
    gps = GpsModel(np.random.default_rng(1), cfg)
    s = truth()
    fixes = [gps.sample(s, 0.1 * i) for i in range(20000)]
    ex = np.array([f.x - s.x for f in fixes])
    ey = np.array([f.y - s.y for f in fixes])
    ez = np.array([f.alt - s.alt for f in fixes])
    ev = np.array([f.vn - s.vn for f in fixes])
    for err, sigma in ((ex, cfg.gps_sigma_m), (ey, cfg.gps_sigma_m), (ez, cfg.gps_vertical_sigma_m),
                       (ev, cfg.gps_velocity_sigma_mps)):
        assert abs(err.std() / sigma - 1.0) < 0.1
        assert abs(err.mean()) < 0.05 * sigma
    assert fixes[-1].bias == (0.0, 0.0)
    assert fixes[-1].eph_m == pytest.approx(1.0) and fixes[-1].epv_m == pytest.approx(2.0)


def test_gps_bias_walk_is_bounded() -> None:
    cfg = NoiseConfig()
    assert cfg.gps_bias_steady_sigma_m == pytest.approx(2.5, rel=0.01)
    rng = np.random.default_rng(2)
    s = truth()
    # across vehicles: the bias starts from its stationary law (a receiver powered up already has its
    # error) and keeps that spread; consecutive samples are correlated as the Gauss-Markov model says
    at_0, at_60, at_600 = [], [], []
    for _ in range(2000):
        g = GpsModel(rng, cfg)
        at_0.append(g.sample(s, 0.0).bias)
        at_60.append(g.sample(s, 60.0).bias[0])
        at_600.append(g.sample(s, 600.0).bias[0])
    b0 = np.array(at_0)
    steady = cfg.gps_bias_steady_sigma_m
    for spread in (b0[:, 0].std(), b0[:, 1].std(), np.std(at_60), np.std(at_600)):
        assert abs(spread / steady - 1.0) < 0.1
    assert abs(np.mean(b0)) < 0.1 * steady and abs(np.corrcoef(b0.T)[0, 1]) < 0.1  # zero mean, axes independent
    rho = np.corrcoef(b0[:, 0], at_60)[0, 1]
    assert rho == pytest.approx(math.exp(-60.0 / cfg.gps_bias_tau_s), abs=0.05)
    # a pure random walk has no stationary law: it starts at zero
    walk = GpsModel(rng, NoiseConfig(gps_bias_tau_s=0.0))
    assert walk.sample(s, 0.0).bias == (0.0, 0.0)
    # one vehicle for three hours at 1 Hz: wanders but stays bounded
    g = GpsModel(rng, cfg)
    b = np.array([g.sample(s, float(t)).bias for t in range(3 * 3600)])
    assert np.abs(b).max() < 5 * cfg.gps_bias_steady_sigma_m
    assert 1.2 < b.std() < 4.0
    # the bias is the same whatever the sampling rate in between (exact steps)
    assert np.abs(np.diff(b[:, 0])).max() < 1.0


def test_gps_determinism_and_off() -> None:
    s = truth()
    times = [0.0, 0.2, 0.2, 1.0, 7.5, 60.0]
    first = GpsModel(np.random.default_rng(5)).sample(s, 0.0)
    g1 = GpsModel(np.random.default_rng(5))
    g2 = GpsModel(np.random.default_rng(5))
    g3 = GpsModel(np.random.default_rng(6))
    f1 = [g1.sample(s, t) for t in times]
    f2 = [g2.sample(s, t) for t in times]
    f3 = [g3.sample(s, t) for t in times]
    assert f1 == f2 and f1 != f3 and first == f1[0]
    with pytest.raises(ValueError):
        g1.sample(s, 30.0)
    off = GpsModel(np.random.default_rng(5), NoiseConfig.off())
    off.sample(s, 0.0)
    f = off.sample(s, 10.0)
    assert (f.x, f.y, f.alt, f.ve, f.vn, f.vu, f.bias) == (s.x, s.y, s.alt, s.ve, s.vn, s.vu, (0.0, 0.0))
    assert NoiseConfig.off().gps_bias_steady_sigma_m == 0.0


def test_heading_and_range_noise() -> None:
    rng = np.random.default_rng(9)
    h = np.array([heading_noise(rng) for _ in range(20000)])
    assert abs(h.std() / math.radians(1.0) - 1.0) < 0.1
    assert heading_noise(rng, NoiseConfig.off()) == 0.0
    sensor = RangeSensorConfig()
    d = np.full(20000, 50.0)
    d[:10] = np.inf
    d[10:20] = 0.0
    d[20:30] = 119.99
    nd = add_range_noise(rng, d, sensor)
    assert np.all(np.isinf(nd[:10]))
    assert np.all(nd[10:20] == sensor.min_range_m)
    assert np.all(np.isinf(nd[20:30]) | (nd[20:30] <= 120.0))
    assert abs((nd[30:] - 50.0).std() / 0.05 - 1.0) < 0.1
    assert np.array_equal(add_range_noise(rng, d, sensor, NoiseConfig.off())[30:], d[30:])
    with pytest.raises(ValueError):
        NoiseConfig(gps_sigma_m=-1.0)
