"""The demo's mavutil client reads whole datagrams (sitl_stub/demo.py `Client.pump`), each on its own."""

from __future__ import annotations

import socket

import pytest

from sitl_stub.demo import Client, M
from sitl_stub.mavlink_ext import mavlink
from tests.conftest import free_udp_port


def _frames(*msgs: object) -> bytes:
    enc = mavlink.MAVLink(None, 3, 1)
    return b"".join(m.pack(enc) for m in msgs)  # type: ignore[attr-defined]


def test_a_datagram_of_many_frames_is_read_whole_and_replies_go_to_its_sender() -> None:
    port = free_udp_port()
    client = Client(f"udpin:127.0.0.1:{port}")
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.settimeout(2.0)
    try:
        gpi = mavlink.MAVLink_global_position_int_message(5000, 474000000, 85500000, 440000, 30000, 0, 0, 0, 0)
        ack = mavlink.MAVLink_command_ack_message(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED)
        hb = mavlink.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3)
        vehicle.sendto(_frames(hb, gpi, ack, hb), ("127.0.0.1", port))
        got = client.pump(2.0, ["COMMAND_ACK"])
        assert got is not None and got.get_type() == "COMMAND_ACK"
        assert client.pos[3] == pytest.approx((47.4, 8.55, 30.0)) and client.sim_s == 5.0  # the frames before it: tracked
        assert client.pump(0.2, ["HEARTBEAT"]) is not None  # the one after it was kept, not dropped
        assert client.pump(0.05) is None  # nothing left: returns after its timeout
        client.conn.mav.command_long_send(3, 1, M.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
        data, _ = vehicle.recvfrom(4096)  # the reply went to where the datagrams came from
        (msg,) = mavlink.MAVLink(None).parse_buffer(data)
        assert msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_MISSION_START
    finally:
        vehicle.close()
        client.conn.close()


def test_a_damaged_datagram_never_costs_the_next_datagrams_frames() -> None:
    # Over UDP a datagram holds whole frames, so what is left of one at its end is dropped, not joined
    # with the next: fed on into mavutil's parser, a cut frame took the next datagram's first frame.
    port = free_udp_port()
    client = Client(f"udpin:127.0.0.1:{port}")
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ack = _frames(mavlink.MAVLink_command_ack_message(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED))
        hb = _frames(mavlink.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3))
        lying = bytearray(hb)
        lying[1] += 40  # a corrupted length byte: the frame claims more bytes than the datagram holds
        damaged = [[hb + ack[:7]],  # a whole frame, then one cut short
                   [bytes(lying)],
                   [ack[:7], ack[7:]]]  # a frame split across two datagrams: not MAVLink over UDP, both dropped
        for i, datagrams in enumerate(damaged):
            for bad in datagrams:
                vehicle.sendto(bad, ("127.0.0.1", port))
            good = mavlink.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, f"good {i}".encode(), 0, 0)
            vehicle.sendto(_frames(good, mavlink.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3)), ("127.0.0.1", port))
        last = client.pump(2.0, ["STATUSTEXT"], lambda m: m.text == "good 2")
        assert last is not None
        assert [text for _, text in client.texts] == ["good 0", "good 1", "good 2"]  # none lost
        assert client.rx_bad >= 4  # each damaged datagram counted (the split's tail may be more than one piece)
        assert client.conn.mav.buf_len() == 0
    finally:
        vehicle.close()
        client.conn.close()


def test_a_lying_length_inside_a_datagram_costs_only_its_own_frame() -> None:
    # pymavlink waits for the bytes a frame's length claims, so a corrupted length byte in a datagram of
    # many frames (the stub packs up to 1200 bytes) lost every frame after it.
    from sitl_stub.datagrams import parse_datagram

    enc = mavlink.MAVLink(None, 1, 1)
    frames = []
    for k in range(5):
        frames.append(mavlink.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, f"frame {k}".encode(), 0, 0).pack(enc))
        enc.seq = (enc.seq + 1) & 0xFF
    lying = bytearray(frames[1])
    lying[1] = 255  # claims more than the datagram holds
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    msgs, cut = parse_datagram(parser, b"".join([frames[0], bytes(lying), *frames[2:]]))
    assert [m.text for m in msgs if m.get_type() == "STATUSTEXT"] == ["frame 0", "frame 2", "frame 3", "frame 4"]
    assert cut and parser.buf_len() == 0
    msgs, cut = parse_datagram(parser, b"".join(frames))  # a sound datagram: nothing cut
    assert len(msgs) == 5 and not cut
