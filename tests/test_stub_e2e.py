"""The stub process on real sockets: hostile input, faults and a vehicle going silent."""

from __future__ import annotations

import os
import random
import socket
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink
pytestmark = pytest.mark.e2e


def _first_heartbeat(conn, timeout: float = 5.0):
    msg = conn.recv_match(type=["HEARTBEAT"], blocking=True, timeout=timeout)
    assert msg is not None, "no heartbeat"
    return msg


def test_garbage_and_hostile_frames_are_counted_and_the_stub_keeps_answering(stub) -> None:
    s = stub("--autopilot", "px4")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", s.port))
    sock.settimeout(5.0)
    _, vehicle_addr = sock.recvfrom(65536)
    rng = random.Random(1234)
    enc = M.MAVLink(None, 255, 190)
    good = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                          M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0).pack(enc)
    sent_garbage = 0
    for i in range(300):
        kind = i % 4
        if kind == 0:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 400)))
        elif kind == 1:  # a valid frame with one byte flipped (bad CRC)
            b = bytearray(good)
            b[rng.randrange(10, len(b))] ^= 0xFF
            data = bytes(b)
        elif kind == 2:  # truncated
            data = good[: rng.randint(1, len(good) - 1)]
        else:  # a header that claims a huge unknown message id, and NaN everywhere in a COMMAND_LONG
            nan = float("nan")
            data = M.MAVLink_command_long_message(1, 1, rng.randint(0, 65535), 0, nan, nan, nan, nan, nan, nan,
                                                  nan).pack(enc)
        sock.sendto(data, vehicle_addr)
        sent_garbage += 1
        if i % 25 == 0:
            time.sleep(0.002)  # a burst, not a flood: UDP drops what overflows the receive buffer
    # Good frames around the garbage still come through.
    sock.sendto(b"\xfd\xff\x00", vehicle_addr)  # a frame that claims 255 bytes and stops
    time.sleep(0.05)
    sock.sendto(good, vehicle_addr)
    parser = M.MAVLink(None, 255, 190)
    parser.robust_parsing = True
    end = time.monotonic() + 5
    seen: list[str] = []
    while time.monotonic() < end and "AUTOPILOT_VERSION" not in seen:
        data, _ = sock.recvfrom(65536)
        seen += [m.get_type() for m in parser.parse_buffer(data) or []]
    assert "AUTOPILOT_VERSION" in seen, sorted(set(seen))
    summary = s.stop()
    link = summary["links"][0]
    assert link["rx_bad"] > 0
    assert link["handler_errors"] == 0
    assert link["rx_datagrams"] >= 0.9 * sent_garbage


def test_kill_silences_one_vehicle_at_its_time(stub) -> None:
    s = stub("--autopilot", "px4", "--kill", "2@4", "--speedup", "4", vehicles=2)
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{s.port}", source_system=255, source_component=190)
    last: dict[int, float] = {}
    end = time.monotonic() + 3.5  # 14 s simulated
    while time.monotonic() < end:
        msg = conn.recv_match(type=["HEARTBEAT"], blocking=True, timeout=0.2)
        if msg is not None:
            last[msg.get_srcSystem()] = time.monotonic()
    now = time.monotonic()
    assert now - last[1] < 1.0, "vehicle 1 still talks"
    assert now - last[2] > 1.5, "vehicle 2 went silent at 4 s simulated (1 s wall)"
    summary = s.stop()
    assert [v["silent"] for v in summary["vehicles"]] == [False, True]


def test_corruption_reaches_the_peer_as_bad_crc(stub) -> None:
    s = stub("--autopilot", "px4", "--corrupt", "0.2", "--seed", "3", "--speedup", "4")
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{s.port}", source_system=255, source_component=190)
    conn.mav.robust_parsing = True
    good = bad = 0
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "BAD_DATA":
            bad += 1
        else:
            good += 1
    summary = s.stop()
    corrupted = summary["links"][0]["faults_out"]["corrupted"]
    assert corrupted > 0 and bad > 0 and good > 0
    # About a fifth of the frames were corrupted (one byte flip can still leave a parsable prefix).
    assert 0.1 < corrupted / summary["links"][0]["faults_out"]["submitted"] < 0.3


def test_the_summary_times_how_fast_the_ground_station_answers_item_requests(stub) -> None:
    # What an upload benchmark compares between clients: the stub's own share of the round trip is
    # the same for all of them. Here the client is mavutil, answering each request as it comes.
    s = stub("--autopilot", "px4")
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{s.port}", source_system=255, source_component=190)
    _first_heartbeat(conn)
    n = 30
    conn.mav.mission_count_send(1, 1, n, M.MAV_MISSION_TYPE_MISSION)
    deadline = time.monotonic() + 20
    ack = None
    while time.monotonic() < deadline and ack is None:
        msg = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=2)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ACK":
            ack = msg
            break
        conn.mav.mission_item_int_send(1, 1, msg.seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                                       0, 1, 0, 0, 0, 0, 473977420 + msg.seq * 100, 85455940, 40,
                                       M.MAV_MISSION_TYPE_MISSION)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    conn.close()
    answer = s.stop()["links"][0]["mission_answer_us"]
    assert answer is not None and answer["n"] >= n - 1  # (each request of an item is timed once, if answered)
    assert 0 < answer["median"] <= answer["p90"] < 1e6
