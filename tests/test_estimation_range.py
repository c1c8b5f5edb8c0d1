"""Range returns -> points: geometry, batched message fields, and the covariance against a Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from gcs.estimation.ingest import MessageIngest, orientation_bearing
from gcs.estimation.range_points import (
    RangeReturns,
    RangeSettings,
    distance_sensor_polar,
    obstacle_distance_polar,
    polar_to_points,
    quaternion_bearings,
)
from gcs.protocol.dialect import mavlink as M

U16 = 65535


def test_points_geometry_body_and_north_frames():
    P = np.zeros((3, 3, 3))
    r = polar_to_points(1.0, 7, [10.0, 10.0, 10.0], [5.0, 5.0, 5.0], math.pi / 2, P, [20.0, 20.0, 20.0],
                        [0.0, -math.pi / 2, 0.0], 0.0, 0.0, [True, True, False], body=[True, True, False])
    # heading north: the nose beam goes north, the right beam east; a north-aligned beta=0 goes east
    assert np.allclose(r.points, [[10.0, 25.0], [30.0, 5.0], [30.0, 5.0]])
    assert np.allclose(r.origin, [[10.0, 5.0]] * 3)
    assert np.allclose(r.bearing, [math.pi / 2, 0.0, 0.0])
    assert r.hit.tolist() == [True, True, False] and r.sysid.tolist() == [7, 7, 7] and len(r) == 3
    assert np.allclose(r.cov, 0.0)
    assert len(r.hits) == 2 and len(RangeReturns.concat([r, RangeReturns.empty(), r])) == 6


def test_covariance_exact_cases():
    # range noise only: along the beam; beam noise only: across it, r * sigma_beta
    r = polar_to_points(0.0, 1, 0.0, 0.0, 0.0, np.zeros((3, 3)), [50.0, 50.0], 0.0, [0.1, 0.0], [0.0, 0.01], True)
    assert np.allclose(r.cov[0], [[0.01, 0.0], [0.0, 0.0]])
    assert np.allclose(r.cov[1], [[0.0, 0.0], [0.0, 0.25]])
    # pose position only: passes straight through; heading of a north-aligned sector: no effect
    P = np.diag([4.0, 9.0, 0.01])
    r = polar_to_points(0.0, 1, 0.0, 0.0, 0.3, P, 80.0, 1.0, 0.0, 0.0, True, body=False)
    assert np.allclose(r.cov[0], [[4.0, 0.0], [0.0, 9.0]])


@pytest.mark.parametrize("case", range(4))
def test_covariance_matches_monte_carlo(case):
    """J diag(P, sr^2, sb^2) J^T against 200k sampled poses, ranges and beam angles."""
    rng = np.random.default_rng(case)
    A = rng.normal(size=(3, 3))
    s = np.sqrt([1.0, 1.0, 1e-4])  # D^1/2 A A^T D^1/2: metres for x, y, about a degree for psi
    P = s[:, None] * (A @ A.T) * s[None, :] + np.diag(
        [0.5, 0.5, 1e-5])
    mean = np.array([rng.uniform(-100, 100), rng.uniform(-100, 100), rng.uniform(-math.pi, math.pi)])
    r0, beta0 = rng.uniform(5.0, 120.0), rng.uniform(-math.pi, math.pi)
    sr, sb = 0.05, math.radians(0.5)
    analytic = polar_to_points(0.0, 1, mean[0], mean[1], mean[2], P, r0, beta0, sr, sb, True)
    n = 200_000
    pose = rng.multivariate_normal(mean, P, size=n)
    rs = r0 + sr * rng.standard_normal(n)
    bs = beta0 + sb * rng.standard_normal(n)
    mc = polar_to_points(0.0, 1, pose[:, 0], pose[:, 1], pose[:, 2], np.zeros((3, 3)), rs, bs, 0.0, 0.0, True)
    C_mc = np.cov(mc.points.T)
    C = analytic.cov[0]
    # sampling error of a covariance estimate ~ sqrt(2/n) relative; linearisation error ~ sigma_psi^2
    assert np.allclose(C_mc, C, rtol=0.02, atol=0.02 * np.sqrt(C[0, 0] * C[1, 1]))
    assert np.allclose(mc.points.mean(axis=0), analytic.points[0], atol=0.05 + 3 * np.sqrt(np.diag(C) / n).max()
                       + r0 * (P[2, 2] + sb * sb))
    # and the Mahalanobis distances of the samples are chi-square(2)
    d = mc.points - analytic.points[0]
    m2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(C), d)
    assert abs(np.mean(m2 <= chi2.ppf(0.95, 2)) - 0.95) < 0.01


def test_distance_sensor_polar_matches_the_ingest_per_message():
    rng = np.random.default_rng(3)
    n = 500
    orient = rng.choice([*range(16), 24, 25, 100], size=n)
    ang = rng.uniform(0, 2 * math.pi, n)
    q = np.stack([np.cos(ang / 2), np.zeros(n), np.zeros(n), np.sin(ang / 2)], axis=1)
    d = rng.integers(0, 13000, n)
    cov = rng.choice([0, 25, 100, 255], size=n)
    beta, r, hit, sigma_r, _, valid = distance_sensor_polar(d, 20, 12000, orient, q, cov)
    for i in range(n):
        msg = M.MAVLink_distance_sensor_message(1000, 20, 12000, int(d[i]), 0, 0, int(orient[i]), int(cov[i]), 0.0,
                                                0.0, q[i].tolist(), 100)
        o = MessageIngest().observe(msg)
        assert (o is not None) == bool(valid[i]), (i, d[i], orient[i])
        if o is not None:
            assert math.cos(o.bearing - beta[i]) == pytest.approx(1.0)
            assert o.hit == hit[i] and o.distance_m == pytest.approx(r[i])
            expect = (o.sigma_m if o.sigma_m == o.sigma_m else RangeSettings().range_sigma_m)
            assert sigma_r[i] == pytest.approx(math.hypot(expect, 0.01 / math.sqrt(12)))


def test_a_readings_horizontal_fov_widens_its_bearing_noise():
    # common.xml: "the angle where the distance measurement is valid", so the return lies anywhere
    # in it (PX4 sends its driver's; 0, as ArduPilot and the stub send it, leaves the beam's own 0.2 deg).
    fov = np.array([0.0, 0.04, 0.5, 30.0])  # 30: degrees in the radians field, no cone: ignored
    *_, sigma_beta, _ = distance_sensor_polar(np.full(4, 500), 20, 12000, np.zeros(4, dtype=int),
                                             horizontal_fov=fov)
    sb = math.radians(RangeSettings().beam_sigma_deg)
    assert sigma_beta == pytest.approx(np.sqrt(sb * sb + np.where(fov < math.pi, fov, 0.0) ** 2 / 12.0))
    o = MessageIngest().observe(M.MAVLink_distance_sensor_message(1000, 20, 12000, 500, 0, 0, 0, 0, 0.5, 0.0,
                                                                  [0.0] * 4, 100))
    assert o.fov == 0.5  # and the tracker's own rule is this one (`FleetTracker._distance`)
    o = MessageIngest().observe(M.MAVLink_distance_sensor_message(1000, 20, 12000, 500, 0, 0, 0, 0, 30.0, 0.0,
                                                                  [0.0] * 4, 100))
    assert o.fov == 0.0


def test_quaternion_bearings_batch_and_orientation_table():
    q = np.array([[1, 0, 0, 0], [0, 0, 0, 0], [math.cos(0.4), 0, 0, math.sin(0.4)], [np.nan, 0, 0, 1]], float)
    b = quaternion_bearings(q)
    assert b[0] == pytest.approx(0.0) and np.isnan(b[1]) and b[2] == pytest.approx(-0.8) and np.isnan(b[3])
    assert orientation_bearing(M.MAV_SENSOR_ROTATION_CUSTOM) is None


def test_obstacle_distance_polar_sector_rules():
    d = np.full(72, U16, dtype=float)
    d[[0, 1, 2, 3]] = [1000, 12001, 10, 12000]
    beta, r, hit, _, sigma_b, valid = obstacle_distance_polar(d, 5.0, 0.0, 20, 12000, body=True)
    assert valid[:4].tolist() == [True, True, False, True] and not valid[4:].any()
    assert hit[:4].tolist() == [True, False, False, True]  # max_distance itself is still a reading
    assert r[1] == 120.0 and beta[1] == pytest.approx(-math.radians(5.0))
    # the sector width enters the bearing sigma (uniform in the sector)
    assert sigma_b[0] == pytest.approx(math.hypot(math.radians(0.2), math.radians(5.0) / math.sqrt(12)))


def test_range_rate_report(capsys):
    """Throughput of the batched conversion (the benchmark has the careful figure)."""
    import time

    n = 200_000
    rng = np.random.default_rng(0)
    P = np.broadcast_to(np.diag([6.0, 6.0, 1e-4]), (n, 3, 3))
    t0 = time.perf_counter()
    beta, r, hit, sr, sb, _ = distance_sensor_polar(rng.integers(20, 13000, n), 20, 12000,
                                                        rng.integers(0, 8, n), None, 25)
    out = polar_to_points(0.0, 1, rng.normal(size=n), rng.normal(size=n), rng.normal(size=n), P, r, beta, sr, sb, hit)
    dt = time.perf_counter() - t0
    assert len(out) == n and np.all(np.isfinite(out.cov))
    with capsys.disabled():
        print(f"\n  range -> points: {n / dt / 1e6:.2f} M returns/s")
