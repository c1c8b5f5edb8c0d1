"""What the simulated vehicles say: streams, requested messages, range sensor and GPS.

Driven in simulated time through the scripted GCS of tests/test_sim.py (every
message packed and parsed back), with fixed seeds.
"""

from __future__ import annotations

import os

# Before numpy loads: OpenBLAS worker threads busy-wait around every tiny lstsq (the stub fits a lon/lat
# polynomial per Simulation), which on a shared 2-core box more than doubles this file's run time.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import math
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point

from sitl_stub import telemetry as tm
from sitl_stub.mavlink_ext import mavlink as M
from sitl_stub.sensors import NoiseConfig
from sitl_stub.streams import DEFAULT_RATES_HZ
from tests.test_sim import HYP, HYP_SIM, NAN, PROFILES, WORLD, Gcs, degE7, enu, make_sim

UINT16_MAX = 65535
POSITION_MSGS = ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "LOCAL_POSITION_NED")


def counts(msgs) -> Counter:
    return Counter(m.get_type() for _, _, m in msgs)


# ---------------------------------------------------------------- streams


@pytest.mark.parametrize("frame", ["plane", "copter"])
def test_px4_streams_by_default(frame):
    sim, gcs = make_sim("px4", frame)
    c = counts(gcs.run(10.0))
    for msg_id, hz in DEFAULT_RATES_HZ.items():
        name = M.mavlink_map[msg_id].msgname
        n = c[name] / (16 if name == "DISTANCE_SENSOR" else 1)  # one DISTANCE_SENSOR per beam
        assert abs(n - 10.0 * hz) <= 1, (name, c[name])
    assert c["GLOBAL_POSITION_INT"] >= 99 and c["HEARTBEAT"] >= 10


@pytest.mark.parametrize("frame", ["plane", "copter"])
def test_ardupilot_sends_only_heartbeat_until_asked(frame):
    sim, gcs = make_sim("ardupilot", frame)
    assert set(counts(gcs.run(5.0))) == {"HEARTBEAT"}
    gcs.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 4, 1))
    c = counts(gcs.run(5.0))
    assert set(c) == {"HEARTBEAT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"}
    assert abs(c["GLOBAL_POSITION_INT"] - 20) <= 1
    gcs.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 2, 1))
    c = counts(gcs.run(5.0))
    assert {"SYS_STATUS", "GPS_RAW_INT", "ATTITUDE", "VFR_HUD", "OBSTACLE_DISTANCE", "DISTANCE_SENSOR"} <= set(c)
    assert abs(c["ATTITUDE"] - 10) <= 1
    gcs.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 0, 0))  # stop
    assert set(counts(gcs.run(3.0))) == {"HEARTBEAT"}


def test_ardupilot_set_message_interval_starts_one_stream():
    sim, gcs = make_sim("ardupilot", "copter")
    gcs.run(1.0)
    result, _ = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 100_000)
    assert result == M.MAV_RESULT_ACCEPTED
    c = counts(gcs.run(10.0))
    assert set(c) == {"HEARTBEAT", "ATTITUDE"} and abs(c["ATTITUDE"] - 100) <= 1


@settings(HYP_SIM, max_examples=8)
@given(interval_us=st.integers(1, 2_000_000), msg=st.sampled_from(["GLOBAL_POSITION_INT", "VFR_HUD", "SYS_STATUS"]))
def test_set_message_interval_sets_the_rate(interval_us, msg):
    sim, gcs = make_sim("px4", "copter")
    msg_id = getattr(M, f"MAVLINK_MSG_ID_{msg}")
    gcs.run(0.5)
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)[0] == M.MAV_RESULT_ACCEPTED
    seconds = 8.0
    got = counts(gcs.run(seconds))[msg]
    interval = max(interval_us * 1e-6, 1.0 / 50.0)  # never faster than one per physics step
    assert abs(got - seconds / interval) <= 1.5, (got, interval)


def test_set_message_interval_disable_default_and_refusals():
    sim, gcs = make_sim("px4", "copter")
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1)[0] == M.MAV_RESULT_ACCEPTED
    assert counts(gcs.run(3.0))["GLOBAL_POSITION_INT"] == 0
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0)[0] == M.MAV_RESULT_ACCEPTED  # default again
    assert abs(counts(gcs.run(5.0))["GLOBAL_POSITION_INT"] - 50) <= 1
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -7)[0] == M.MAV_RESULT_DENIED
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, NAN)[0] == M.MAV_RESULT_DENIED
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 100_000)[0] == M.MAV_RESULT_DENIED


# ---------------------------------------------------------------- requested messages


@pytest.mark.parametrize("autopilot,frame", PROFILES)
def test_request_message_answered_after_the_ack(autopilot, frame):
    sim, gcs = make_sim(autopilot, frame)
    gcs.run(0.5)
    replies = gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                      M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    assert [m.get_type() for m in replies] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    assert replies[0].result == M.MAV_RESULT_ACCEPTED
    caps = replies[1].capabilities
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
        assert caps & bit
    replies = gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                      M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))
    assert [m.get_type() for m in replies] == ["COMMAND_ACK", "HOME_POSITION"]
    home = replies[1]
    assert (home.latitude, home.longitude) == (int(round(WORLD.home[1] * 1e7)), int(round(WORLD.home[0] * 1e7)))
    assert home.altitude == int(WORLD.home[2] * 1000)
    # the legacy ways
    result, extra = gcs.command(M.MAV_CMD_GET_HOME_POSITION)
    assert result == M.MAV_RESULT_ACCEPTED and [m.get_type() for m in extra] == ["HOME_POSITION"]
    result, extra = gcs.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert result == M.MAV_RESULT_ACCEPTED and [m.get_type() for m in extra] == ["AUTOPILOT_VERSION"]
    # something it cannot send
    result, extra = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_CAMERA_INFORMATION)
    assert result == M.MAV_RESULT_UNSUPPORTED and extra == []


def test_timesync_answered():
    sim, gcs = make_sim("px4", "copter")
    gcs.run(1.0)
    replies = gcs.send(M.MAVLink_timesync_message(0, 123456789))
    assert len(replies) == 1 and replies[0].ts1 == 123456789 and replies[0].tc1 == pytest.approx(1e9, rel=1e-3)


# ---------------------------------------------------------------- range sensor


def true_range(x: float, y: float, heading: float, max_range: float) -> float:
    ray = LineString([(x, y), (x + max_range * math.sin(heading), y + max_range * math.cos(heading))])
    hit = ray.intersection(WORLD.obstacle_union)
    if hit.is_empty:
        return math.inf
    return Point(x, y).distance(hit)


def place(v, x: float, y: float, yaw: float) -> None:
    v.state.x, v.state.y, v.state.yaw = x, y, yaw


def scan_messages(gcs: Gcs):
    """One tick's DISTANCE_SENSOR (by id) and OBSTACLE_DISTANCE."""
    msgs = gcs.run(1.0 / gcs.sim.config.rate_hz)
    ds = {m.id: m for _, _, m in msgs if m.get_type() == "DISTANCE_SENSOR"}
    od = [m for _, _, m in msgs if m.get_type() == "OBSTACLE_DISTANCE"]
    return ds, od[0] if od else None


_SCAN_SIM: list = []


@settings(HYP_SIM, max_examples=30)
@given(x=st.floats(-150.0, 150.0), y=st.floats(150.0, 400.0), yaw=st.floats(-math.pi, math.pi))
def test_distance_sensor_matches_the_true_distance(x, y, yaw):
    if WORLD.obstacle_union.distance(Point(x, y)) < 1.0:
        return  # inside or touching an obstacle: that is a crash, not a reading
    if not _SCAN_SIM:
        _SCAN_SIM.append(make_sim("px4", "copter"))  # one parked copter, moved around between scans
    sim, gcs = _SCAN_SIM[0]
    v = gcs.vehicle()
    place(v, x, y, yaw)
    ds, od = {}, None
    for _ in range(10):
        ds, od = scan_messages(gcs)
        if ds and od is not None:
            break
    assert not v.state.crashed and od is not None
    angles = v.sensor.beam_angles()
    assert sorted(ds) == list(range(len(angles)))
    max_cm = int(round(v.range_max * 100))
    for i, a in enumerate(angles):
        m = ds[i]
        assert (m.min_distance, m.max_distance) == (20, max_cm)
        assert m.type == M.MAV_DISTANCE_SENSOR_LASER and m.covariance == 0  # noise off
        d = true_range(x, y, yaw + a, v.range_max)
        if math.isinf(d):
            assert m.current_distance == max_cm  # free space reads max_distance
        else:
            assert abs(m.current_distance - d * 100) <= 0.5 + 1e-6, (i, m.current_distance, d)
            assert m.current_distance < max_cm
        # OBSTACLE_DISTANCE carries the same scan
        idx = int(round((math.degrees(a) % 360.0) / 5.0)) % 72
        assert od.distances[idx] == (max_cm + 1 if math.isinf(d) else m.current_distance)


def test_distance_sensor_orientation_enum_or_custom_quaternion():
    sim, gcs = make_sim("px4", "copter")
    v = gcs.vehicle()
    ds, _ = scan_messages(gcs)
    angles = np.degrees(v.sensor.beam_angles())
    assert len(angles) == 16
    customs = 0
    for i, a in enumerate(angles):
        m = ds[i]
        a360 = a % 360.0
        if abs(a360 / 45.0 - round(a360 / 45.0)) < 1e-9:
            # MAV_SENSOR_ROTATION_NONE = forward, YAW_45 = 45 deg right, ..., YAW_315
            assert m.orientation == int(round(a360 / 45.0)) % 8
            assert m.orientation == getattr(M, f"MAV_SENSOR_ROTATION_YAW_{int(round(a360)) % 360}",
                                            M.MAV_SENSOR_ROTATION_NONE)
        else:
            customs += 1
            assert m.orientation == M.MAV_SENSOR_ROTATION_CUSTOM
            _check_yaw_quaternion(m.quaternion, a)
    assert customs == 8  # 22.5 deg steps: every other beam


def _check_yaw_quaternion(q, angle_deg: float) -> None:
    w, x, y, z = q
    assert math.isclose(w * w + x * x + y * y + z * z, 1.0, rel_tol=1e-6)
    assert abs(x) < 1e-7 and abs(y) < 1e-7  # a pure rotation about body z
    # body x (forward) rotated by q: (1 - 2z^2, 2wz) in FRD = forward, right
    fwd, right = 1 - 2 * z * z, 2 * w * z
    a = math.radians(angle_deg)
    assert fwd == pytest.approx(math.cos(a), abs=1e-6) and right == pytest.approx(math.sin(a), abs=1e-6)


@given(angle=st.one_of(st.floats(-720.0, 720.0), st.integers(-16, 16).map(lambda k: 45.0 * k)))
@HYP
def test_sensor_orientation_any_angle(angle):
    orient, q = tm.sensor_orientation(angle)
    k = (angle % 360.0) / 45.0
    if abs(k - round(k)) < 1e-9:
        assert orient == int(round(k)) % 8 and q == [0.0, 0.0, 0.0, 0.0]
    else:
        assert orient == M.MAV_SENSOR_ROTATION_CUSTOM
        _check_yaw_quaternion(q, angle)


def test_obstacle_distance_layout_and_free_space():
    sim, gcs = make_sim("px4", "copter")
    v = gcs.vehicle()
    place(v, -450.0, -50.0, 0.0)  # the empty south-west corner: no obstacle within range
    ds, od = scan_messages(gcs)
    max_cm = int(round(v.range_max * 100))
    assert len(od.distances) == 72 and od.increment == 5 and od.increment_f in (0.0, 5.0)
    assert od.angle_offset == 0.0 and od.frame == M.MAV_FRAME_BODY_FRD
    assert (od.min_distance, od.max_distance) == (20, max_cm)
    beams = {int(round((a % 360.0) / 5.0)) % 72 for a in np.degrees(v.sensor.beam_angles())}
    assert len(beams) == 16
    for i, d in enumerate(od.distances):
        assert d == (max_cm + 1 if i in beams else UINT16_MAX), i
    assert all(m.current_distance == max_cm for m in ds.values())


def test_range_noise_and_covariance_when_noise_is_on():
    sim, gcs = make_sim("px4", "copter", noise=NoiseConfig())
    v = gcs.vehicle()
    place(v, 0.0, 200.0, 0.0)  # the kidney 50 m ahead
    nose = int(np.argmin(np.abs(v.sensor.beam_angles())))
    d = true_range(0.0, 200.0, 0.0, v.range_max)
    readings = [m for m in gcs.of("DISTANCE_SENSOR", gcs.run(5.0)) if m.id == nose]
    assert len(readings) >= 50 and all(m.covariance == 25 for m in readings)  # (5 cm)^2
    errs = np.array([m.current_distance / 100 - d for m in readings])
    assert 0.02 < errs.std() < 0.1 and abs(errs.mean()) < 0.03


# ---------------------------------------------------------------- GPS and estimates


def _positions(gcs: Gcs, kind: str) -> dict[float, tuple[float, float, float]]:
    """time -> (x, y, alt above home) from one message type."""
    out = {}
    for t, _, m in gcs.log:
        if m.get_type() == kind == "GPS_RAW_INT":
            out[round(t, 4)] = (*enu(m.lat, m.lon), m.alt / 1000 - WORLD.home[2])
        elif m.get_type() == kind == "GLOBAL_POSITION_INT":
            out[round(t, 4)] = (*enu(m.lat, m.lon), m.relative_alt / 1000)
    return out


def test_gps_raw_int_and_global_position_int_error_statistics():
    sim, gcs = make_sim("ardupilot", "copter", noise=NoiseConfig())
    v = gcs.vehicle()
    for name in ("GPS_RAW_INT", "GLOBAL_POSITION_INT"):
        msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
        assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 20_000)[0] == M.MAV_RESULT_ACCEPTED
    gcs.run(80.0)
    truth = np.array([v.state.x, v.state.y, 0.0])  # parked on the ground the whole time
    raw, est = _positions(gcs, "GPS_RAW_INT"), _positions(gcs, "GLOBAL_POSITION_INT")
    ts = sorted(set(raw) & set(est))
    assert len(ts) > 3500
    e_raw = np.array([raw[t] for t in ts]) - truth
    e_est = np.array([est[t] for t in ts]) - truth
    white = e_raw - e_est  # same instant, same bias: what the estimate filtered out
    # white GPS noise: 1 m per horizontal axis, 2 m vertical, zero mean
    assert white[:, 0].std() == pytest.approx(1.0, rel=0.08) and white[:, 1].std() == pytest.approx(1.0, rel=0.08)
    assert white[:, 2].std() == pytest.approx(2.0, rel=0.08)
    assert np.all(np.abs(white[:, :2].mean(axis=0)) < 0.1)
    # the bias: both messages carry it; it is bounded, wanders slowly, and is not zero
    bias = e_est[:, :2]
    assert np.abs(bias).max() < 10.0
    assert np.hypot(bias[-1, 0], bias[-1, 1]) > 0.05
    step = np.diff(bias, axis=0)
    assert np.abs(step).max() < 0.2  # 20 ms apart: a walk, not noise (plus 1e-7 deg quantisation)
    assert step.std() < 0.1 * np.diff(e_raw[:, :2], axis=0).std()  # much less white noise than the raw fix
    assert np.all(np.abs(e_raw[:, :2].mean(axis=0) - bias.mean(axis=0)) < 0.1)
    # what the receiver claims
    last = gcs.latest("GPS_RAW_INT")
    expected_h = math.hypot(1.0, NoiseConfig().gps_bias_steady_sigma_m)
    assert last.h_acc == pytest.approx(expected_h * 1000, rel=0.01) and last.fix_type == M.GPS_FIX_TYPE_3D_FIX
    assert last.satellites_visible > 6


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_no_message_carries_the_true_position(autopilot):
    """The estimate must not be the truth, whichever streams are on (ArduPilot: POSITION only)."""
    sim, gcs = make_sim(autopilot, "copter", noise=NoiseConfig())
    v = gcs.vehicle()
    if autopilot == "ardupilot":
        gcs.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 10, 1))
        gcs.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 10, 1))
    gcs.takeoff(10.0)
    lat, lon = degE7(60.0, 80.0)
    gcs.command_int(M.MAV_CMD_DO_REPOSITION, lat, lon, 10.0, -1)
    truth: dict[float, tuple[float, float, float]] = {}
    gcs.run(30.0, each=lambda: truth.__setitem__(round(sim.t, 4), (v.state.x, v.state.y, v.state.yaw)))
    exact = total = 0
    yaw_err = []
    for t, _, m in gcs.log:
        key = round(t, 4)
        if key not in truth or t < 10.0:
            continue
        x, y, yaw = truth[key]
        if m.get_type() in ("GLOBAL_POSITION_INT", "GPS_RAW_INT"):
            tlat, tlon = degE7(x, y)
            total += 1
            exact += (m.lat, m.lon) == (tlat, tlon)
        elif m.get_type() == "LOCAL_POSITION_NED":
            total += 1
            exact += math.hypot(m.x - y, m.y - x) < 1e-3
        elif m.get_type() == "ATTITUDE":
            yaw_err.append(math.remainder(m.yaw - yaw, 2 * math.pi))
    assert total > 200 and exact / total < 0.02
    assert len(yaw_err) > 100 and 0.005 < np.std(yaw_err) < 0.05  # ~1 deg of heading noise
    texts = " ".join(m.text.lower() for m in gcs.of("STATUSTEXT"))
    assert not any(o.name.lower() in texts for o in WORLD.obstacles)


def test_positions_consistent_across_messages_with_noise_off():
    sim, gcs = make_sim("px4", "copter")
    v = gcs.vehicle()
    gcs.takeoff(12.0)
    lat, lon = degE7(40.0, -30.0)
    gcs.command_int(M.MAV_CMD_DO_REPOSITION, lat, lon, 12.0, -1)
    gcs.run(30.0)
    s = v.state
    gpi, raw, lpn = (gcs.latest(k) for k in POSITION_MSGS)
    assert math.dist(enu(gpi.lat, gpi.lon), (s.x, s.y)) < 0.02
    assert math.dist(enu(raw.lat, raw.lon), (s.x, s.y)) < 0.02
    assert (lpn.x, lpn.y, lpn.z) == pytest.approx((s.y, s.x, -s.alt), abs=1e-3)  # NED
    assert gpi.relative_alt == pytest.approx(12000, abs=50)
    assert gpi.hdg == pytest.approx(math.degrees(s.yaw % (2 * math.pi)) * 100, abs=1.5)
