"""FleetTracker and the filter on real stub flights with known truth: NEES, errors, ranges to points.

The stub is driven in process (`sitl_stub.sim.Simulation`, as tests/test_sim.py does): deterministic
per seed, every message packed and parsed back, no sockets.  Test code reads the stub's truth (the
vehicle state at each tick); gcs never does.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see tests/test_sim.py

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from scipy.stats import chi2

from gcs.estimation.ekf import (
    IVZ,
    IZ,
    EkfSettings,
    HeadingMeasurement,
    PositionMeasurement,
    VehicleEkf,
)
from gcs.estimation.frames import LocalFrame
from gcs.estimation.ingest import Reason
from gcs.estimation.tracker import FastEnu, FleetTracker, TrackerSettings, replay
from gcs.protocol.dialect import mavlink as GM
from sitl_stub.sensors import NoiseConfig
from sitl_stub.sim import SimConfig, Simulation
from tests.test_sim import WORLD, Gcs, M, build_mission

HOME = LocalFrame(*WORLD.home)
RATE = 50.0
# a racetrack south of the default world's obstacles, flown over and over
RACETRACK = [(0.0, 60.0), (350.0, 60.0), (350.0, 150.0), (-350.0, 150.0), (-350.0, 60.0)]


@dataclass
class Flight:
    log: list  # (sim t, sysid, decoded message)
    truth: dict[int, tuple[float, float, float]]  # tick -> (x, y, psi math)
    crashes: int
    alt: dict[int, float] = field(default_factory=dict)  # tick -> true altitude above home, m


def fly(seed: int, seconds: float, vehicles: int = 1, noise: NoiseConfig | None = None) -> Flight:
    noise = noise if noise is not None else NoiseConfig()
    sim = Simulation(WORLD, SimConfig(autopilot="px4", frame="plane", noise=noise, seed=seed, streams=True,
                                      vehicles=vehicles))
    gcs = Gcs(sim)
    rows = [(M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 30.0, {"p1": 10.0})]
    rows += [(M.MAV_CMD_NAV_WAYPOINT, x, y, 30.0, {}) for x, y in RACETRACK]
    rows.append((M.MAV_CMD_DO_JUMP, 0, 0, 0, {"p1": 2, "p2": 50, "frame": M.MAV_FRAME_MISSION}))
    for v in sim.vehicles:
        gcs.upload(build_mission("px4", rows, ) if v.sysid == 1 else
                   [_retarget(i, v.sysid) for i in build_mission("px4", rows)], v.sysid)
        gcs.arm(v.sysid)
        gcs.command(M.MAV_CMD_MISSION_START, 0, 0, sysid=v.sysid)
    truth: dict[int, tuple[float, float, float]] = {}
    alt: dict[int, float] = {}

    def each() -> None:
        k = round(sim.t * RATE)
        for v in sim.vehicles:
            s = v.state
            truth[k * 1000 + v.sysid] = (s.x, s.y, math.pi / 2 - s.yaw)
            alt[k * 1000 + v.sysid] = s.alt

    start = len(gcs.log)
    gcs.run(seconds, each=each)
    return Flight(gcs.log[start:], truth, sim.counters.crashes, alt)


def _retarget(item, sysid: int):
    item.target_system = sysid
    return item


def msg_time(m) -> float | None:
    if hasattr(m, "time_boot_ms"):
        return m.time_boot_ms / 1000
    if hasattr(m, "time_usec"):
        return m.time_usec / 1e6
    return None


def truth_at(f: Flight, t: float, sysid: int = 1) -> tuple[float, float, float]:
    # message stamps are int(t * 1000) ms: up to a millisecond below the tick time
    return f.truth[round(t * RATE) * 1000 + sysid]


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def errors(f: Flight, settings: TrackerSettings | None = None, sysid: int = 1):
    """(errors (k, 3), covariances (k, 3, 3), raw GPS errors (j, 2), tracker) at every GLOBAL_POSITION_INT time.

    The pose at time t is taken once every message of t is in (when the first later message arrives).
    """
    tr = FleetTracker(HOME, settings)
    enu = FastEnu(HOME)
    pending: float | None = None
    E, C, R = [], [], []
    for _, sid, m in f.log:
        tm = msg_time(m)
        if sid == sysid and pending is not None and tm is not None and tm > pending + 0.01:
            p = tr.pose(sid, pending)
            if p is not None:
                x, y, psi = truth_at(f, pending, sysid)
                E.append((p.x - x, p.y - y, wrap(p.psi - psi)))
                C.append(p.cov)
            pending = None
        tr.feed(sid, m)
        if sid != sysid:
            continue
        kind = m.get_type()
        if kind == "GLOBAL_POSITION_INT":
            pending = m.time_boot_ms / 1000
        elif kind == "GPS_RAW_INT":
            x, y = enu(m.lat / 1e7, m.lon / 1e7)
            tx, ty, _ = truth_at(f, m.time_usec / 1e6, sysid)
            R.append((x - tx, y - ty))
    return np.array(E), np.array(C), np.array(R), tr


def nees(E: np.ndarray, C: np.ndarray, dims: list[int]) -> np.ndarray:
    e = E[:, dims]
    c = C[np.ix_(range(len(C)), dims, dims)]
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(c), e)


def consistency(seeds: range, seconds: float, noise: NoiseConfig | None = None) -> dict[str, float]:
    runs = [fly(s, seconds, noise=noise) for s in seeds]
    assert all(f.crashes == 0 for f in runs)
    per_run = [errors(f) for f in runs]
    k = min(len(E) for E, _, _, _ in per_run)
    npos = np.array([nees(E[:k], C[:k], [0, 1]) for E, C, _, _ in per_run])  # (M, k)
    nall = np.array([nees(E[:k], C[:k], [0, 1, 2]) for E, C, _, _ in per_run])
    m = len(runs)
    out = {"runs": m, "steps": k, "nees_pos": float(npos.mean()), "nees_pose": float(nall.mean())}
    for name, arr, dof in (("pos", npos, 2), ("pose", nall, 3)):
        lo, hi = chi2.ppf([0.025, 0.975], m * dof) / m
        out[f"band_{name}"] = (float(lo), float(hi))
        avg = arr.mean(axis=0)  # over runs, per time step
        out[f"in_band_{name}"] = float(np.mean((avg >= lo) & (avg <= hi)))
    out["rms_ekf"] = float(np.sqrt(np.mean([np.mean(np.sum(E[:, :2] ** 2, 1)) for E, _, _, _ in per_run])))
    out["rms_raw"] = float(np.sqrt(np.mean([np.mean(np.sum(R ** 2, 1)) for _, _, R, _ in per_run])))
    out["rms_heading_deg"] = float(np.degrees(np.sqrt(np.mean([np.mean(E[:, 2] ** 2) for E, _, _, _ in per_run]))))
    out["paired_better"] = float(np.mean([np.mean(np.sum(E[:, :2] ** 2, 1)) < np.mean(np.sum(R ** 2, 1))
                                          for E, _, R, _ in per_run]))
    return out


# ---------------------------------------------------------------- consistency


def test_nees_and_error_on_short_stub_flights(capsys):
    r = consistency(range(12), 10.0)
    with capsys.disabled():
        print(f"\n  short: {r}")
    # the time-and-run average (samples within a run are correlated: M x n dof is the conservative band)
    assert r["band_pos"][0] <= r["nees_pos"] <= r["band_pos"][1]
    assert r["band_pose"][0] <= r["nees_pose"] <= r["band_pose"][1]
    assert r["rms_ekf"] < r["rms_raw"] and r["paired_better"] == 1.0
    assert r["rms_heading_deg"] < 0.5  # ATTITUDE yaw has 1 degree of white noise


@pytest.mark.e2e
def test_nees_consistency_over_thirty_seeded_flights(capsys):
    r = consistency(range(30), 30.0)
    with capsys.disabled():
        print(f"\n  30 x 30 s: {r}")
    assert r["band_pos"][0] <= r["nees_pos"] <= r["band_pos"][1]
    assert r["band_pose"][0] <= r["nees_pose"] <= r["band_pose"][1]
    # over all runs; in a few single runs the bias estimate wanders the wrong way (it is all but
    # unobservable) and the filter ends up no better than the raw fix (docs/estimation.md)
    assert r["rms_ekf"] < r["rms_raw"] and r["paired_better"] >= 0.8


# ---------------------------------------------------------------- ranges on a real flight


def test_range_points_against_the_true_hits(capsys):
    """Points of DISTANCE_SENSOR returns against the true boundary: Mahalanobis distances of the
    true hit points fall within the chi-square(2) range the point covariances promise."""
    sim = Simulation(WORLD, SimConfig(autopilot="px4", frame="plane", noise=NoiseConfig(), seed=5, streams=True))
    gcs = Gcs(sim)
    rows = [(M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 30.0, {"p1": 10.0})]
    # the racetrack the other way round: north first, then east along the obstacles' side
    rows += [(M.MAV_CMD_NAV_WAYPOINT, x, y, 30.0, {}) for x, y in [(0.0, 150.0), (350.0, 150.0), (350.0, 60.0)]]
    gcs.upload(build_mission("px4", rows))
    gcs.arm()
    gcs.command(M.MAV_CMD_MISSION_START, 0, 0)
    v = gcs.vehicle()
    true_hits: dict[tuple[int, int], tuple[float, float]] = {}
    beams = sim._beam_rad

    def each() -> None:
        if v.last_ranges is None:
            return
        k = round(sim.t * RATE)
        s = v.state
        for j, r in enumerate(v.last_ranges):
            if math.isfinite(r):
                g = s.yaw + beams[j]  # compass; the stored range is the noisy one, the noise is 5 cm
                true_hits[(k, j)] = (s.x + r * math.sin(g), s.y + r * math.cos(g))

    start = len(gcs.log)
    gcs.run(50.0, each=each)
    tr = FleetTracker(HOME, TrackerSettings(min_batch=10_000))
    got = []
    ids = []
    for _, sid, m in gcs.log[start:]:
        out = tr.feed(sid, m)
        if out is not None:
            got.append(out)
        if m.get_type() == "DISTANCE_SENSOR":
            ids.append((round(m.time_boot_ms / 1000 * RATE), m.id))
    got.append(tr.flush())
    from gcs.estimation.range_points import RangeReturns

    rr = RangeReturns.concat(got)
    assert tr.counters.superseded.get("obstacle_distance", 0) > 0  # the stub sends both from one scan
    hits = rr.hits
    assert len(hits) > 100
    # match each returned hit with the true one of its tick and beam (order is preserved per group)
    ds = [(k, j) for (k, j) in ids]
    assert len(ds) == len(rr)
    keys = [ds[i] for i in np.flatnonzero(rr.hit)]
    truth = np.array([true_hits[k] for k in keys])
    d = hits.points - truth
    m2 = np.einsum("ni,nij,nj->n", d, np.linalg.inv(hits.cov), d)
    with capsys.disabled():
        print(f"\n  {len(hits)} hits: mean Mahalanobis^2 {m2.mean():.2f} (2 expected), "
              f"median error {np.median(np.hypot(*d.T)):.2f} m")
    # the common GPS bias makes the errors of one run correlated: only a loose check of the scale
    assert 0.05 < m2.mean() < 10.0
    assert np.all(rr.range[~rr.hit] == pytest.approx(120.0))


# ---------------------------------------------------------------- tracker mechanics


def _gpi(ms: int, x: float, y: float, hdg_deg: float | None = None, sysid: int = 1):
    lon, lat = HOME.to_lonlat(x, y)
    return GM.MAVLink_global_position_int_message(ms, round(float(lat) * 1e7), round(float(lon) * 1e7),
                                                  440000, 30000, 0, 0, 0, 65535 if hdg_deg is None else int(hdg_deg * 100) % 36000)


def _att(ms: int, yaw: float = 0.0):
    return GM.MAVLink_attitude_message(ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)


def _ds(ms: int, d_cm: int, orient: int = 0, sid: int = 0):
    return GM.MAVLink_distance_sensor_message(ms, 20, 12000, d_cm, 0, sid, orient, 25, 0.0, 0.0, [0.0] * 4, 100)


def test_fast_enu_agrees_with_local_frame():
    enu = FastEnu(HOME)
    rng = np.random.default_rng(0)
    xy = rng.uniform(-5000, 5000, (200, 2))
    ll = HOME.lonlat(xy)
    back = np.array([enu(lat, lon) for lon, lat in ll])
    assert np.abs(back - xy).max() < 1e-6


def test_frame_from_first_home_position_or_first_fix():
    tr = FleetTracker()
    lon, lat, alt = WORLD.home
    tr.feed(1, GM.MAVLink_home_position_message(int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 0, 0, 0,
                                                [1, 0, 0, 0], 0, 0, 0, 0))
    assert tr.frame is not None and tr.frame.lat == pytest.approx(lat) and tr.frame.alt == pytest.approx(alt)
    tr2 = FleetTracker()
    tr2.feed(3, _gpi(1000, 100.0, 50.0))
    assert tr2.frame is not None and tr2.frame.lat != pytest.approx(lat)  # the fix itself
    tr2.feed(3, _att(1000))
    p = tr2.pose(3)
    assert p is not None and abs(p.x) < 1e-6 and abs(p.y) < 1e-6


def test_grouping_by_time_pose_conventions_and_batches():
    tr = FleetTracker(HOME)
    assert tr.feed(1, _ds(900, 1000)) is None  # before any pose
    assert tr.feed(1, _gpi(1000, 10.0, 20.0)) is None  # closes the 0.9 s group: no pose then
    assert tr.rejects(1)[Reason.NO_POSE] == 1
    tr.feed(1, _att(1000, yaw=0.0))  # nose north
    for i, orient in enumerate((0, 2)):  # forward and 90 deg right
        assert tr.feed(1, _ds(1000, 5000, orient, sid=i)) is None  # the group stays open for t = 1.0 s
    out = tr.feed(1, _gpi(1100, 10.0, 20.0))  # a later message closes it
    assert out is not None and len(out) == 2
    assert np.allclose(out.points, [[10.0, 70.0], [60.0, 20.0]], atol=0.05)
    assert np.allclose(out.t, 1.0) and out.sysid.tolist() == [1, 1]
    sig = np.sqrt(np.linalg.eigvalsh(out.cov[0]))
    assert 2.0 < sig.max() < 4.0  # the GPS bias (2.5 m) dominates a 50 m return
    p = tr.pose(1, 1.05)
    assert p is not None and p.cov.shape == (3, 3) and p.cov_rel[0, 0] < 0.2 * p.cov[0, 0]
    # min_batch: returns wait until enough are collected; flush hands them over
    tr = FleetTracker(HOME, TrackerSettings(min_batch=100))
    tr.feed(1, _gpi(1000, 0.0, 0.0))
    tr.feed(1, _att(1000))
    tr.feed(1, _ds(1000, 5000))
    assert tr.feed(1, _gpi(1100, 0.0, 0.0)) is None
    assert len(tr.flush()) == 1 and len(tr.flush()) == 0


def test_stale_late_and_reboot():
    tr = FleetTracker(HOME)
    tr.feed(1, _gpi(10_000, 0.0, 0.0))
    tr.feed(1, _att(10_000))
    tr.feed(1, _gpi(10_100, 1.0, 0.0))
    lon, lat = HOME.to_lonlat(0.0, 0.0)
    late = GM.MAVLink_gps_raw_int_message(8_600_000, 3, int(float(lat) * 1e7), int(float(lon) * 1e7), 440000, 100, 100,
                                          0, 0, 10, 0, 1000, 1000, 100, 0, 0)
    assert tr.feed(1, late) is None and tr.rejects(1)[Reason.STALE] == 1  # a new stream, 1.5 s behind the filter
    tr.feed(1, _att(10_100 - 3))  # 3 ms late: fused at the filter's time
    assert tr.vehicles[1].ekf.counters.updates["attitude"] == 2
    # a reboot: clock far back twice -> the filter restarts from the new fixes
    for ms in range(10_200, 30_000, 100):
        tr.feed(1, _gpi(ms, 0.0, 0.0))
    tr.feed(1, _gpi(500, 200.0, 0.0))
    tr.feed(1, _gpi(600, 200.0, 0.0))
    tr.feed(1, _att(600))
    assert tr.vehicles[1].ingest.counters.reboots == 1
    p = tr.pose(1)
    assert p is not None and p.t == pytest.approx(0.6) and p.x == pytest.approx(200.0, abs=0.5)


def test_replay_of_a_recorded_two_vehicle_flight_is_deterministic(tmp_path):
    from gcs.link.tlog import TlogWriter, decode_tlog

    f = fly(11, 15.0, vehicles=2)
    assert f.crashes == 0
    # through a real tlog: packed per vehicle, written by gcs.link.tlog, decoded by gcs's FrameDecoder
    path = tmp_path / "flight.tlog"
    encs: dict[int, object] = {}
    with TlogWriter(path) as w:
        for t, sid, m in f.log:
            enc = encs.setdefault(sid, GM.MAVLink(None, sid, GM.MAV_COMP_ID_AUTOPILOT1))
            w.write(m.pack(enc), 1.7e9 + t)
            enc.seq = (enc.seq + 1) % 256
    a_tr, a = replay(m for _, _, m in f.log)
    b_tr, b = replay(decode_tlog(path), frame=HOME)
    assert a_tr.sysids() == [1, 2] and len(a) == len(b) > 0
    # origin from the first fix vs the mission home: the same returns, shifted by the origin's offset
    off = np.array(HOME.to_enu(a_tr.frame.lon, a_tr.frame.lat))
    assert np.abs((a.points + off) - b.points).max() < 0.01
    assert b_tr.rejects(1).total == b_tr.rejects(2).total == 0


@pytest.mark.parametrize("lag_ms", [40, 200, 900])
def test_a_late_receiver_fix_is_carried_forward_not_refused(lag_ms: int) -> None:
    # ArduPilot stamps GPS_RAW_INT with its fix's time: behind the ATTITUDE and GLOBAL_POSITION_INT
    # already fused, and every one had been refused as stale.  East at 10 m/s.
    tr = FleetTracker(HOME)
    for ms in range(10_000, 20_001, 100):
        gpi = _gpi(ms, 0.01 * ms, 0.0)
        gpi.vy = 1000  # east, cm/s
        tr.feed(1, gpi)
        tr.feed(1, _att(ms, yaw=math.pi / 2))
        if ms % 200 == 0 and ms - lag_ms > 10_000:
            fix = ms - lag_ms
            lon, lat = HOME.to_lonlat(0.01 * fix, 0.0)
            tr.feed(1, GM.MAVLink_gps_raw_int_message(fix * 1000, 3, round(float(lat) * 1e7), round(float(lon) * 1e7),
                                                      440000, 100, 100, 1000, 9000, 10, 0, 1500, 2000, 100, 0, 0))
    ekf = tr.vehicles[1].ekf
    n = len([ms for ms in range(10_000, 20_001, 200) if ms - lag_ms > 10_000])
    assert tr.counters.late_fixes == n and not tr.rejects(1).as_dict()
    assert ekf.counters.updates["gps_raw"] == n and not ekf.counters.gated.get("gps_raw")
    assert tr.pose(1).x == pytest.approx(200.0, abs=0.5)


def test_ekf_gate_and_track_reset():
    ekf = VehicleEkf(EkfSettings(gate_reset_after=3))
    ekf.update_position(PositionMeasurement(0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.1))
    ekf.update_heading(HeadingMeasurement(0.0, 0.0, 0.02))
    for i in range(1, 10):
        assert ekf.update_position(PositionMeasurement(i * 0.1, 0.0, 0.0, 0.3, 0.0, 0.0, 0.1))
    assert not ekf.update_position(PositionMeasurement(1.0, 500.0, 0.0, 0.3, 0.0, 0.0, 0.1))  # a glitch
    assert ekf.pose().x == pytest.approx(0.0, abs=0.1)
    for i in range(2):
        ekf.update_position(PositionMeasurement(1.1 + 0.1 * i, 500.0, 0.0, 0.3, 0.0, 0.0, 0.1))
    ekf.update_position(PositionMeasurement(1.3, 500.0, 0.0, 0.3, 0.0, 0.0, 0.1))  # lost: restart here
    assert ekf.pose().x == pytest.approx(500.0) and ekf.counters.resets == 1
    assert sum(ekf.counters.gated.values()) == 3
    # heading wraps the short way round
    ekf = VehicleEkf()
    ekf.update_position(PositionMeasurement(0.0, 0.0, 0.0, 0.3))
    ekf.update_heading(HeadingMeasurement(0.0, math.pi - 0.01, 0.02, 0.0, 0.005))
    assert ekf.update_heading(HeadingMeasurement(0.1, -math.pi + 0.01, 0.02, 0.0, 0.005))
    assert abs(wrap(ekf.pose().psi - math.pi)) < 0.011 and -math.pi <= ekf.pose().psi < math.pi
    with pytest.raises(ValueError):
        ekf.predict_to(0.05)  # the filter does not go back


@pytest.mark.parametrize("origin_east", [None, 100.0])
def test_local_position_ned_is_placed_from_the_vehicles_gps_global_origin(origin_east: float | None) -> None:
    # LOCAL frames are from the autopilot's EKF origin (common.xml), which GPS_GLOBAL_ORIGIN announces;
    # ArduPilot's is where its EKF first had GPS, not our mission home.  Without one: the settings' origin.
    tr = FleetTracker(HOME)
    if origin_east is not None:
        lon, lat = HOME.to_lonlat(origin_east, 0.0)
        tr.feed(1, GM.MAVLink_gps_global_origin_message(round(float(lat) * 1e7), round(float(lon) * 1e7),
                                                        round((HOME.alt + 5.0) * 1000), 0))
    for ms in range(1000, 3001, 100):
        tr.feed(1, GM.MAVLink_local_position_ned_message(ms, 0.0, 300.0, -20.0, 0.0, 0.0, 0.0))
        tr.feed(1, _att(ms))
    p = tr.pose(1)
    assert p.x == pytest.approx(300.0 + (origin_east or 0.0), abs=0.01) and p.y == pytest.approx(0.0, abs=0.01)
    assert p.z == pytest.approx(20.0 + (5.0 if origin_east is not None else 0.0), abs=0.05)


def test_gps_global_origin_gives_the_frame_when_nothing_else_does() -> None:
    # LOCAL_POSITION_NED and GPS_GLOBAL_ORIGIN alone: the map had no frame (no lon/lat), though the
    # tlog held the origin.
    tr = FleetTracker()
    tr.feed(1, GM.MAVLink_gps_global_origin_message(474000000, 85500000, 440000, 0))
    tr.feed(1, GM.MAVLink_local_position_ned_message(1000, 10.0, 20.0, -5.0, 0.0, 0.0, 0.0))
    tr.feed(1, _att(1000))
    assert tr.frame is not None and (tr.frame.lon, tr.frame.lat) == pytest.approx((8.55, 47.4))
    assert tr.pose(1).x == pytest.approx(20.0, abs=1e-6) and tr.pose(1).y == pytest.approx(10.0, abs=1e-6)


def _od(us: int, sectors: dict[int, int], frame: int = GM.MAV_FRAME_BODY_FRD):
    d = [65535] * 72
    for i, v in sectors.items():
        d[i] = v
    return GM.MAVLink_obstacle_distance_message(us, 0, d, 5, 20, 12000, 0.0, 0.0, frame)


def test_one_source_per_quantity():
    # LOCAL_POSITION_NED and GLOBAL_POSITION_INT.hdg only stand in while the preferred source is silent
    tr = FleetTracker(HOME)
    tr.feed(1, GM.MAVLink_local_position_ned_message(1000, 20.0, 10.0, -30.0, 0.0, 0.0, 0.0))
    tr.feed(1, _gpi(1000, 10.0, 20.0, hdg_deg=90.0))  # heading east = math 0
    p = tr.pose(1)
    assert p is not None and p.x == pytest.approx(10.0, abs=0.01) and p.psi == pytest.approx(0.0, abs=1e-9)
    tr.feed(1, _att(1100, yaw=math.pi / 2))
    tr.feed(1, _gpi(1200, 10.0, 20.0, hdg_deg=90.0))
    tr.feed(1, GM.MAVLink_local_position_ned_message(1200, 20.0, 10.0, -30.0, 0.0, 0.0, 0.0))
    assert tr.counters.superseded == {"hdg": 1, "local_position_ned": 1}
    u = tr.vehicles[1].ekf.counters.updates
    assert u["local"] == 1 and u["hdg"] == 1 and u["attitude"] == 1 and u["global"] == 2


@pytest.mark.parametrize("mode,expect", [("fallback", 1), ("always", 3), ("never", 1)])
def test_obstacle_distance_modes_and_frames(mode, expect):
    tr = FleetTracker(HOME, TrackerSettings(obstacle_distance=mode))
    tr.feed(1, _gpi(1000, 0.0, 0.0))
    tr.feed(1, _att(1000, yaw=math.pi / 2))  # nose east
    tr.feed(1, _ds(1000, 5000))
    tr.feed(1, _od(1_000_000, {0: 3000, 18: 12001}))  # nose: hit at 30 m; right (south): free
    out = tr.feed(1, _gpi(1100, 0.0, 0.0))
    assert out is not None and len(out) == expect
    if mode == "always":
        assert np.allclose(out.points[1], [30.0, 0.0], atol=0.05) and out.hit[1]
        assert np.allclose(out.points[2], [0.0, -120.0], atol=0.05) and not out.hit[2]
    # a north-aligned sector ignores the heading: element 0 points north
    tr = FleetTracker(HOME, TrackerSettings(obstacle_distance="always"))
    tr.feed(1, _gpi(1000, 0.0, 0.0))
    tr.feed(1, _att(1000, yaw=math.pi / 2))
    tr.feed(1, _od(1_000_000, {0: 3000}, frame=GM.MAV_FRAME_LOCAL_NED))
    out = tr.flush()
    assert np.allclose(out.points, [[0.0, 30.0]], atol=0.05)


def fly_copter(seed: int, seconds: float) -> Flight:
    """A copter on the same racetrack: it snaps its yaw at full rate (90 deg/s) at every corner."""
    sim = Simulation(WORLD, SimConfig(autopilot="px4", frame="copter", noise=NoiseConfig(), seed=seed, streams=True))
    gcs = Gcs(sim)
    rows = [(M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 20.0, {})]
    rows += [(M.MAV_CMD_NAV_WAYPOINT, x, y, 20.0, {}) for x, y in RACETRACK]
    gcs.upload(build_mission("px4", rows))
    gcs.arm()
    gcs.command(M.MAV_CMD_MISSION_START, 0, 0)
    v = gcs.vehicle()
    truth: dict[int, tuple[float, float, float]] = {}

    def each() -> None:
        s = v.state
        truth[round(sim.t * RATE) * 1000 + 1] = (s.x, s.y, math.pi / 2 - s.yaw)

    start = len(gcs.log)
    gcs.run(seconds, each=each)
    return Flight(gcs.log[start:], truth, sim.counters.crashes)


def test_copter_yaw_snaps_keep_the_heading_consistent(capsys):
    """A copter's yaw rate jumps from 0 to 90 deg/s within one 20 ms step: the rate-jump term keeps
    the filter with the measurements (without it: heading NEES 22, 32 gated updates, 3 resets)."""
    m = 4
    vals, rms = [], []
    for seed in range(m):
        f = fly_copter(seed, 30.0)
        assert f.crashes == 0
        E, C, _, tr = errors(f)
        n = nees(E, C, [2])
        vals.append(n.mean())
        rms.append(np.degrees(np.sqrt(np.mean(E[:, 2] ** 2))))
        assert tr.vehicles[1].ekf.counters.gated == {} and tr.vehicles[1].ekf.counters.resets == 0
        assert n.max() < 30.0
    lo, hi = chi2.ppf([0.025, 0.975], m) / m  # one dof per run: the most conservative count
    with capsys.disabled():
        print(f"\n  copter heading NEES {np.mean(vals):.2f} (band [{lo:.2f}, {hi:.2f}]), rms {np.mean(rms):.2f} deg")
    assert lo <= np.mean(vals) <= hi and max(rms) < 0.5


# ---------------------------------------------------------------- altitude


@pytest.mark.parametrize("sigma_vz", [math.nan, 0.3])
def test_altitude_block_is_consistent_on_its_own_model(sigma_vz):
    # Truth drawn from the filter's own vertical model (white acceleration), measured at 5 Hz with
    # sigma 2 m (and the climb rate with 0.3 m/s): the mean NEES of (z, vz) over seeded runs must sit
    # in its chi-square band (an error in the block's update, or a wrong Q, moves it out).
    s = EkfSettings()
    q, dt, sz, steps, runs = s.vert_accel_sigma ** 2, 0.2, 2.0, 150, 40
    Q = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    F = np.array([[1.0, dt], [0.0, 1.0]])
    L = np.linalg.cholesky(Q)
    total = 0.0
    for seed in range(runs):
        rng = np.random.default_rng(seed)
        ekf = VehicleEkf(s)
        xz = np.array([30.0, 1.0])
        for k in range(steps):
            if k:
                xz = F @ xz + L @ rng.standard_normal(2)
            t = k * dt
            vz = xz[1] + sigma_vz * rng.standard_normal()
            ekf.update_position(PositionMeasurement(t, 0.0, 0.0, 0.3, z=xz[0] + sz * rng.standard_normal(),
                                                    sigma_z=sz, vz=vz, sigma_vz=sigma_vz))
            ekf.update_heading(HeadingMeasurement(t, 0.0, 0.02))
            if k >= 10:  # past the first fix's prior (velocity unknown)
                e = ekf.x[[IZ, IVZ]] - xz
                total += float(e @ np.linalg.solve(ekf.P[np.ix_([IZ, IVZ], [IZ, IVZ])], e))
    # The band of an average over the runs (each run's steps are correlated: not n independent draws).
    lo, hi = chi2.ppf([0.025, 0.975], 2 * runs) / runs
    n = runs * (steps - 10)
    assert lo <= total / n <= hi, (total / n, lo, hi)


def _raw_at(ms: int, alt_m: float, *, epv: int = 0, v_acc_mm: int = 0):
    lon, lat = HOME.to_lonlat(0.0, 0.0)
    return GM.MAVLink_gps_raw_int_message(ms * 1000, 3, round(float(lat) * 1e7), round(float(lon) * 1e7),
                                          round((HOME.alt + alt_m) * 1000), 100, epv or 65535, 0, 0, 14, 0,
                                          1000, v_acc_mm, 0, 0, 0)


@pytest.mark.parametrize("epv,v_acc_mm,sigma", [(100, 0, 1.0), (400, 0, 4.0), (400, 1000, 1.0)])
def test_gps_raw_int_v_acc_or_else_epv_sets_the_altitude_noise(epv, v_acc_mm, sigma):
    # v_acc is the receiver's own figure; without it VDOP (epv / 100) times the UERE (1 m).  One fix
    # initialises the altitude with that variance exactly.
    tr = FleetTracker(HOME)
    tr.feed(1, _raw_at(1000, 30.0, epv=epv, v_acc_mm=v_acc_mm))
    tr.feed(1, _att(1000))
    p = tr.pose(1)
    assert p is not None and p.z == pytest.approx(30.0, abs=1e-3) and p.var_z == pytest.approx(sigma ** 2)
    tr.feed(1, _raw_at(1200, 30.0, epv=epv, v_acc_mm=v_acc_mm))
    assert tr.pose(1).var_z < sigma ** 2  # a second fix of the same noise narrows it
    assert tr.vehicles[1].ekf.counters.updates["gps_raw_alt"] == 2


def test_no_altitude_yet_reads_nan_and_an_altitude_off_datum_never_costs_the_horizontal_fix():
    tr = FleetTracker(HOME)
    tr.feed(1, _att(1000))
    tr.feed(1, GM.MAVLink_local_position_ned_message(1000, 0.0, 0.0, math.nan, 0.0, 0.0, 0.0))  # z NaN
    p = tr.pose(1)
    assert p is not None and math.isnan(p.z) and math.isnan(p.vz) and math.isnan(p.var_z)  # the fix, no altitude
    assert tr.vehicles[1].ingest.counters.altitudes_dropped == 1 and not tr.rejects(1).as_dict()
    tr.feed(1, GM.MAVLink_local_position_ned_message(1100, 0.0, 0.0, -30.0, 0.0, 0.0, 0.0))
    assert tr.pose(1).z == pytest.approx(30.0) and math.isnan(tr.pose(1, 1.05).z)  # none before the first
    tr2 = FleetTracker(HOME, TrackerSettings(use_gps_raw=False))
    tr2.feed(1, _att(1000))
    tr2.feed(1, GM.MAVLink_local_position_ned_message(1000, 5.0, 5.0, 0.0, 0.0, 0.0, 0.0))
    assert tr2.pose(1).z == pytest.approx(0.0)
    for k in range(1, 30):  # a jump of 400 m: the other datum (MSL against the local origin)
        tr2.feed(1, GM.MAVLink_local_position_ned_message(1000 + 100 * k, 5.0, 5.0, -400.0, 0.0, 0.0, 0.0))
    ekf = tr2.vehicles[1].ekf
    assert ekf.counters.updates["local"] == 30  # every horizontal fix used
    assert ekf.counters.gated["local_alt"] == ekf.settings.gate_reset_after  # the altitudes refused ...
    assert tr2.pose(1).z == pytest.approx(400.0, abs=0.5)  # ... until the run restarted the altitude
    assert ekf.counters.alt_resets == 1 and ekf.counters.resets == 0  # the track itself never restarted


def test_the_altitude_datum_is_the_first_altitude_heard_when_the_frame_had_none():
    no_alt = _raw_at(1000, 0.0, epv=100)
    no_alt.alt = 2**31 - 1  # "unknown": the frame is taken from this fix, at altitude 0
    tr = FleetTracker()
    tr.feed(1, no_alt)
    tr.feed(1, _att(1000))
    assert math.isnan(tr.pose(1).z)
    tr.feed(1, _raw_at(1200, 0.0, epv=100))  # HOME.alt + 0 m: the datum, not z = HOME.alt
    assert tr.pose(1).z == pytest.approx(0.0)
    tr.feed(1, _raw_at(1400, 12.0, epv=100))
    assert 0.0 < tr.pose(1).z < 12.0


def test_the_altitude_update_is_the_kalman_update_of_its_block():
    # The scalar update against a generic Kalman update of the (z, vz) block: mean, covariance and
    # NIS to rounding, with and without the climb rate, and the pose history keeps the altitude when
    # the same message's horizontal fix is refused.
    rng = np.random.default_rng(7)
    for _ in range(200):
        ekf = VehicleEkf()
        ekf.update_position(PositionMeasurement(0.0, 0.0, 0.0, 0.3, z=rng.normal(0, 5), sigma_z=rng.uniform(0.3, 3)))
        ekf.update_heading(HeadingMeasurement(0.0, 0.0, 0.02))
        ekf.predict_to(rng.uniform(0.05, 2.0))
        x0, P0 = ekf.x[[IZ, IVZ]], ekf.P[np.ix_([IZ, IVZ], [IZ, IVZ])]
        with_vz = bool(rng.integers(2))
        m = PositionMeasurement(ekf.t, 0.0, 0.0, 0.3, z=float(x0[0] + rng.normal(0, 2)), sigma_z=rng.uniform(0.3, 3),
                                vz=float(x0[1] + rng.normal(0, 1)) if with_vz else math.nan,
                                sigma_vz=rng.uniform(0.1, 1) if with_vz else math.nan)
        H = np.eye(2) if with_vz else np.array([[1.0, 0.0]])
        z = np.array([m.z, m.vz][:len(H)])
        R = np.diag([m.sigma_z ** 2, m.sigma_vz ** 2][:len(H)])
        S = H @ P0 @ H.T + R
        K = P0 @ H.T @ np.linalg.inv(S)
        y = z - H @ x0
        nis = ekf.counters.nis_sum.get("position_alt", 0.0)
        assert ekf.update_altitude(m)
        assert np.allclose(ekf.x[[IZ, IVZ]], x0 + K @ y, rtol=1e-9, atol=1e-9)
        # (the generic form cancels digits: the prior's velocity is 20 m/s wide)
        assert np.allclose(ekf.P[np.ix_([IZ, IVZ], [IZ, IVZ])], (np.eye(2) - K @ H) @ P0, rtol=1e-9,
                           atol=1e-10 * np.abs(P0).max())
        assert ekf.counters.nis_sum["position_alt"] - nis == pytest.approx(float(y @ np.linalg.solve(S, y)))
        assert ekf.pose(ekf.t).z == pytest.approx(float(ekf.x[IZ]))  # in the history at once
    ekf = VehicleEkf()
    ekf.update_position(PositionMeasurement(0.0, 0.0, 0.0, 0.3, z=0.0, sigma_z=1.0))
    ekf.update_heading(HeadingMeasurement(0.0, 0.0, 0.02))
    assert not ekf.update_position(PositionMeasurement(1.0, 900.0, 0.0, 0.3, z=1.0, sigma_z=1.0))  # gated
    assert ekf.pose(1.0).z == pytest.approx(float(ekf.x[IZ])) and ekf.pose(1.0).z > 0.3
    with pytest.raises(ValueError):
        ekf.update_altitude(PositionMeasurement(2.0, 0.0, 0.0, 0.3, z=math.nan, sigma_z=1.0))


def test_altitude_from_gps_raw_int_alone_is_consistent_and_beats_the_raw_altitude():
    # The stub's GPS altitude error is white (sigma 2 m, sent as v_acc): fed GPS_RAW_INT and ATTITUDE
    # only, the filter's altitude must be consistent (mean NEES inside the band of an average over
    # the runs, as `consistency` takes it) and closer to the truth than the raw altitudes.
    nees_z, err, raw_err = [], [], []
    runs = 6
    for seed in range(runs):
        f = fly(seed, 20.0)
        tr = FleetTracker(HOME)
        pending = None
        for _, sid, m in f.log:
            kind = m.get_type()
            if kind not in ("GPS_RAW_INT", "ATTITUDE"):
                continue
            tm = msg_time(m)
            if pending is not None and tm > pending + 0.01:
                p = tr.pose(1, pending)
                if p is not None and not math.isnan(p.z) and pending > 3.0:
                    e = p.z - f.alt[round(pending * RATE) * 1000 + 1]
                    nees_z.append(e * e / p.var_z)
                    err.append(e)
                pending = None
            tr.feed(sid, m)
            if kind == "GPS_RAW_INT":
                pending = m.time_usec / 1e6
                raw_err.append(m.alt / 1000 - HOME.alt - f.alt[round(pending * RATE) * 1000 + 1])
    n = len(nees_z)
    lo, hi = chi2.ppf([0.025, 0.975], runs) / runs
    rms, rms_raw = float(np.sqrt(np.mean(np.square(err)))), float(np.sqrt(np.mean(np.square(raw_err))))
    print(f"\n  altitude: NEES {np.mean(nees_z):.2f} over {n} (band [{lo:.2f}, {hi:.2f}]), rms {rms:.2f} m "
          f"against {rms_raw:.2f} m raw")
    assert lo <= np.mean(nees_z) <= hi
    assert rms < 0.8 * rms_raw


@pytest.mark.e2e
@pytest.mark.parametrize(("name", "noise"), [
    ("bias 1.25 m", NoiseConfig(gps_bias_walk_m_per_sqrt_s=0.2041 / 2)),
    ("bias 5 m", NoiseConfig(gps_bias_walk_m_per_sqrt_s=0.2041 * 2)),
    ("bias tau 60 s", NoiseConfig(gps_bias_walk_m_per_sqrt_s=2.5 * math.sqrt(2 / 60), gps_bias_tau_s=60.0)),
])
def test_a_receiver_whose_bias_is_not_the_filters_model(capsys, name, noise):
    # The filter's bias prior (2.5 m, 300 s) is the stub's default model, which makes the consistency
    # tests above favourable by construction.  A real receiver's bias is not known that well: with
    # half or twice the bias, or one that wanders five times faster, the filter must still beat raw
    # GPS, and claim no more than the mismatch explains: a bias of k times the prior's sigma can
    # make the position NEES k^2 times its 2 dof, not more (with a factor 2 for 8 short runs).
    r = consistency(range(8), 30.0, noise)
    k2 = max(1.0, (noise.gps_bias_steady_sigma_m / EkfSettings().bias_sigma_m) ** 2)
    with capsys.disabled():
        print(f"\n  {name}: NEES {r['nees_pos']:.2f} (consistent: 2), rms {r['rms_ekf']:.2f} m against "
              f"{r['rms_raw']:.2f} m raw, better in {r['paired_better']:.0%} of runs")
    assert r["rms_ekf"] < r["rms_raw"] and r["paired_better"] >= 0.75
    assert r["nees_pos"] <= 2.0 * 2 * k2
