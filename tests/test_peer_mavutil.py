"""Conformance with pymavlink's `mavutil`, speaking raw MAVLink messages to the stub.

The same round as with MAVSDK (telemetry, a 100-item mission up and down,
arm, takeoff, AUTO, progress), here against the ArduPilot habits: nothing
streamed until asked, items requested with MISSION_REQUEST, item 0 home.
Also parameters, message intervals, signing and the base-port mode.
"""

from __future__ import annotations

import math
import os
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from sitl_stub.world import load_world  # noqa: E402

pytestmark = pytest.mark.peer
M = mavutil.mavlink


def connect(url: str, **kw) -> mavutil.mavfile:
    conn = mavutil.mavlink_connection(url, source_system=255, source_component=190, **kw)
    return conn


def heartbeat(conn: mavutil.mavfile) -> None:
    conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)


def recv(conn: mavutil.mavfile, types: list[str], timeout: float = 5.0, cond=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if msg is not None and (cond is None or cond(msg)):
            return msg
    raise AssertionError(f"no {types} within {timeout} s")


def command(conn: mavutil.mavfile, sysid: int, cmd: int, *params: float, timeout: float = 3.0) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
    ack = recv(conn, ["COMMAND_ACK"], timeout, lambda m: m.command == cmd)
    return ack.result


def items_around_home(n: int, alt: float = 25.0) -> list[tuple[int, int, float]]:
    lon0, lat0, _ = load_world("default").home
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n
        lat = lat0 + 30 * math.cos(a) / 111_320.0
        lon = lon0 + 30 * math.sin(a) / (111_320.0 * math.cos(math.radians(lat0)))
        out.append((int(round(lat * 1e7)), int(round(lon * 1e7)), alt))
    return out


def upload(conn, sysid: int, points, request_type: str) -> tuple[int, int]:
    """Upload as a GCS does; returns (ack type, opaque id if the ACK carries one)."""
    n = len(points)
    conn.mav.mission_count_send(sysid, 1, n, M.MAV_MISSION_TYPE_MISSION)
    while True:
        msg = recv(conn, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], 5.0)
        if msg.get_type() == "MISSION_ACK":
            return msg.type, getattr(msg, "opaque_id", 0)
        assert msg.get_type() == request_type
        lat, lon, alt = points[msg.seq]
        conn.mav.mission_item_int_send(sysid, 1, msg.seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                       M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 5, 0, 0, lat, lon, alt,
                                       M.MAV_MISSION_TYPE_MISSION)


def download(conn, sysid: int) -> list:
    conn.mav.mission_request_list_send(sysid, 1, M.MAV_MISSION_TYPE_MISSION)
    count = recv(conn, ["MISSION_COUNT"]).count
    items = []
    for seq in range(count):
        conn.mav.mission_request_int_send(sysid, 1, seq, M.MAV_MISSION_TYPE_MISSION)
        items.append(recv(conn, ["MISSION_ITEM_INT"], cond=lambda m, s=seq: m.seq == s))
    conn.mav.mission_ack_send(sysid, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
    return items


def test_ardupilot_habits_mission_and_flight(stub) -> None:
    s = stub("--frame", "copter", "--autopilot", "ardupilot", "--speedup", "4")
    conn = connect(f"udpin:127.0.0.1:{s.port}")
    hb = recv(conn, ["HEARTBEAT"])
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == M.MAV_TYPE_QUADROTOR
    # ArduPilot streams nothing but HEARTBEAT until asked.
    with pytest.raises(AssertionError):
        recv(conn, ["GLOBAL_POSITION_INT"], 1.0)
    conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
    gpi = recv(conn, ["GLOBAL_POSITION_INT"], 3.0)
    lon0, lat0, _ = load_world("default").home
    assert abs(gpi.lat * 1e-7 - lat0) * 111_320 < 15

    # Item 0 is home on ArduPilot: the 100 items go to seq 1..99 after a dummy 0.
    points = items_around_home(100)
    ack, _ = upload(conn, 1, points, "MISSION_REQUEST")
    assert ack == M.MAV_MISSION_ACCEPTED
    back = download(conn, 1)
    assert len(back) == 100
    assert (back[0].x, back[0].y) == (int(round(lat0 * 1e7)), int(round(lon0 * 1e7)))  # home, not what we sent
    assert [(m.x, m.y, m.z) for m in back[1:]] == [(a, b, c) for a, b, c in points[1:]]

    # ArduPilot refuses to arm until its EKF is happy: retry, as a GCS must.
    deadline = time.monotonic() + 10
    while command(conn, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != M.MAV_RESULT_ACCEPTED:
        assert time.monotonic() < deadline, "never armed"
        time.sleep(0.2)
    assert command(conn, 1, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == M.MAV_RESULT_ACCEPTED
    assert command(conn, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20) == M.MAV_RESULT_ACCEPTED
    recv(conn, ["GLOBAL_POSITION_INT"], 30, lambda m: m.relative_alt > 15_000)
    assert command(conn, 1, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED
    reached = recv(conn, ["MISSION_ITEM_REACHED"], 30, lambda m: m.seq >= 3)
    assert reached.seq >= 3
    cur = recv(conn, ["MISSION_CURRENT"], 5, lambda m: m.seq >= 3)
    assert cur.total == 100
    summary = s.stop()
    assert summary["crashes"] == 0


def test_px4_requests_items_with_request_int_and_opaque_id(stub) -> None:
    s = stub("--autopilot", "px4")
    conn = connect(f"udpin:127.0.0.1:{s.port}")
    recv(conn, ["GLOBAL_POSITION_INT"], 5)  # PX4 streams by default
    ack, opaque = upload(conn, 1, items_around_home(20), "MISSION_REQUEST_INT")
    assert ack == M.MAV_MISSION_ACCEPTED
    back = download(conn, 1)
    assert [(m.x, m.y) for m in back] == [(a, b) for a, b, _ in items_around_home(20)]


def test_params_and_message_interval(stub) -> None:
    s = stub("--autopilot", "px4")
    conn = connect(f"udpin:127.0.0.1:{s.port}")
    recv(conn, ["HEARTBEAT"])
    conn.mav.param_request_list_send(1, 1)
    names = set()
    end = time.monotonic() + 3
    total = None
    while time.monotonic() < end and (total is None or len(names) < total):
        m = recv(conn, ["PARAM_VALUE"], 3)
        names.add(m.param_id)
        total = m.param_count
    assert {"SIM_SPEED", "SIM_TURN_RAD", "RNG_MAX_M", "RNG_SIGMA_M", "GPS_SIGMA_M"} <= names
    conn.mav.param_set_send(1, 1, b"SIM_TURN_RAD", 55.0, M.MAV_PARAM_TYPE_REAL32)
    m = recv(conn, ["PARAM_VALUE"], 3, lambda m: m.param_id == "SIM_TURN_RAD")
    assert m.param_value == pytest.approx(55.0)
    conn.mav.param_set_send(1, 1, b"SIM_TURN_RAD", -5.0, M.MAV_PARAM_TYPE_REAL32)  # out of range: refused
    m = recv(conn, ["PARAM_VALUE"], 3, lambda m: m.param_id == "SIM_TURN_RAD")
    assert m.param_value == pytest.approx(55.0)

    # ATTITUDE to 2 Hz: count over 2 s of wall time at speed-up 1.
    assert command(conn, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 500_000) == \
        M.MAV_RESULT_ACCEPTED
    time.sleep(0.3)
    conn.recv_match(type=["ATTITUDE"], blocking=False)
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 2.0:
        if conn.recv_match(type=["ATTITUDE"], blocking=True, timeout=0.1):
            n += 1
    assert 3 <= n <= 6
    assert command(conn, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    av = recv(conn, ["AUTOPILOT_VERSION"], 3)
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert command(conn, 1, 31999) == M.MAV_RESULT_UNSUPPORTED


def test_base_port_mode_each_vehicle_its_own_port(stub) -> None:
    s = stub("--autopilot", "px4", mode="base", vehicles=3)
    for i in range(3):
        conn = connect(f"udpout:127.0.0.1:{s.port + i}")
        heartbeat(conn)  # a listening vehicle answers whoever spoke to it last
        hb = recv(conn, ["HEARTBEAT"], 5, lambda m: m.get_srcSystem() == i + 1)
        assert hb.get_srcComponent() == 1
        conn.close()


def test_signing_refuses_unsigned_and_wrongly_signed(stub) -> None:
    key_hex = "42" * 32
    s = stub("--autopilot", "px4", "--signing-key", key_hex)
    good = connect(f"udpin:127.0.0.1:{s.port}")
    good.setup_signing(bytes.fromhex(key_hex), sign_outgoing=True)
    hb = recv(good, ["HEARTBEAT"])
    assert hb._signed, "the vehicle signs what it sends"
    assert command(good, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    # Unsigned and wrongly signed commands get no answer and are counted.
    good.setup_signing(bytes.fromhex("13" * 32), sign_outgoing=True)
    for _ in range(3):
        with pytest.raises(AssertionError):
            command(good, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout=0.5)
    good.disable_signing()
    for _ in range(2):
        with pytest.raises(AssertionError):
            command(good, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout=0.5)
    summary = s.stop()
    link = summary["links"][0]
    assert link["rx_bad_signature"] >= 3
    assert link["rx_unsigned_rejected"] >= 2
