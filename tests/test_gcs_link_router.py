"""Links against real sockets: 20 stub vehicles on one UDP link, TCP both ways, a serial pty."""

from __future__ import annotations

import asyncio
import os
import pty
import time

import pytest

from gcs.link.router import Router
from gcs.link.transport import TransportError
from gcs.protocol.dialect import mavlink as M


async def _until(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        await asyncio.sleep(0.02)
    raise AssertionError(f"timed out: {what}")


@pytest.mark.e2e
def test_twenty_vehicles_on_one_link_replies_go_to_the_right_one(stub) -> None:
    s = stub("--autopilot", "px4", vehicles=20, mode="gcs")

    async def main() -> None:
        router = Router()
        link = await router.open(f"udpin:127.0.0.1:{s.port}")
        got: list = []
        router.subscribe(lambda msg, link: got.append(msg))
        await _until(lambda: len(router.routes) == 20, 10, "20 vehicles heard")
        cmd = M.MAVLink_command_long_message(7, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                             0, 0, 0, 0, 0, 0)
        assert router.send(cmd, 7)
        await _until(lambda: any(m.get_type() == "AUTOPILOT_VERSION" for m in got), 5, "AUTOPILOT_VERSION")
        versions = [m for m in got if m.get_type() == "AUTOPILOT_VERSION"]
        assert {m.get_srcSystem() for m in versions} == {7}
        assert link.counters.received > 100 and link.counters.unaccounted == 0
        assert not router.send(cmd, 99)  # never heard: not sent anywhere
        await router.close()

    asyncio.run(main())


def test_tcp_server_and_client_exchange_frames() -> None:
    async def main() -> None:
        server = Router()
        srv_link = await server.open("tcpin:127.0.0.1:0")
        port = srv_link.transport.local_address[1]
        vehicle = Router()  # plays a vehicle with sysid 255? give it its own ids
        vehicle.settings = type(vehicle.settings)(sysid=9, compid=1)
        cli = await vehicle.open(f"tcp:127.0.0.1:{port}")
        heard: list = []
        server.subscribe(lambda m, link: heard.append(m))
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
        for _ in range(5):
            cli.send_frame(cli.encode(hb, None), None)
        await _until(lambda: len(heard) == 5, 3, "5 heartbeats over TCP")
        assert server.routes[9][0] is srv_link
        back: list = []
        vehicle.subscribe(lambda m, link: back.append(m))
        assert server.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3), 9)
        await _until(lambda: len(back) == 1, 3, "reply over TCP")
        await vehicle.close()
        await server.close()

    asyncio.run(main())


def test_tcp_connect_refused_is_a_clear_error() -> None:
    async def main() -> None:
        with pytest.raises(TransportError, match="tcp:127.0.0.1:1"):
            await Router().open("tcp:127.0.0.1:1")

    asyncio.run(main())


def test_serial_link_over_a_pty() -> None:
    master, slave = pty.openpty()
    name = os.ttyname(slave)

    async def main() -> None:
        router = Router()
        await router.open(f"serial:{name}:57600")
        heard: list = []
        router.subscribe(lambda m, link: heard.append(m))
        enc = M.MAVLink(None, 4, 1)
        data = b"".join(M.MAVLink_heartbeat_message(1, 3, 0, 0, 3, 3).pack(enc) for _ in range(3))
        os.write(master, data[:20])
        await asyncio.sleep(0.05)
        os.write(master, data[20:])  # a frame split across reads arrives whole
        await _until(lambda: len(heard) == 3, 3, "3 heartbeats over serial")
        assert router.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), 4)
        await asyncio.sleep(0.05)
        assert os.read(master, 1024)[0] == 0xFD
        await router.close()

    asyncio.run(main())
    os.close(master)
    os.close(slave)


def test_express_lane_takes_sound_frames_and_books_them() -> None:
    async def main() -> None:
        router = Router()
        link = await router.open("udpin:127.0.0.1:0")
        got: list = []
        taken: list = []
        router.subscribe(lambda m, link: got.append(m.get_type()))
        router.express[(1, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT)] = lambda f, frame: taken.append(f) or []
        enc = M.MAVLink(None, 1, 1)
        req = M.MAVLink_mission_request_int_message(255, 190, 7, 0).pack(enc)
        enc.seq += 2  # one frame lost on the way: a sequence gap
        req2 = M.MAVLink_mission_request_int_message(255, 190, 8, 0).pack(enc)
        bad = bytearray(req2)
        bad[-1] ^= 1
        hb = M.MAVLink_heartbeat_message(1, 12, 0, 0, 3, 3).pack(enc)
        peer = ("127.0.0.1", 9)
        for frame in (req, req2, bytes(bad), hb):
            link._on_data(bytes(frame), peer)
        names = M.mavlink_map[M.MAVLINK_MSG_ID_MISSION_REQUEST_INT].ordered_fieldnames
        assert [dict(zip(names, f))["seq"] for f in taken] == [7, 8]
        assert got == ["HEARTBEAT"]  # the bad frame went to the decoder, which refused it
        c = link.counters
        assert c.received == 3 and c.bad_crc == 1 and c.seq_gaps == 1 and c.unaccounted == 0
        assert router.routes[1] == (link, peer)
        # A handler that declines leaves the frame to the decoder and the subscribers.
        router.express[(1, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT)] = lambda f, frame: None
        link._on_data(bytes(req), peer)
        assert got[-1] == "MISSION_REQUEST_INT" and c.received == 4 and c.unaccounted == 0
        await router.close()

    asyncio.run(main())


def test_serial_link_comes_back_after_the_radio_is_unplugged(tmp_path) -> None:
    # A USB radio unplugged and plugged in again, played by a pty behind a stable
    # path (as /dev/serial/by-id/... is): the first pty is closed and the path
    # removed, then a new pty appears under the same path.
    path = tmp_path / "ttyRADIO"
    master, slave = pty.openpty()
    os.symlink(os.ttyname(slave), path)

    async def main() -> None:
        nonlocal master, slave
        router = Router()
        link = await router.open(f"serial:{path}:57600")
        tr = link.transport
        tr._retry_s, tr._max_retry_s = 0.05, 0.2
        heard: list = []
        router.subscribe(lambda m, link: heard.append(m))
        enc = M.MAVLink(None, 4, 1)
        hb = M.MAVLink_heartbeat_message(1, 3, 0, 0, 3, 3)
        os.write(master, hb.pack(enc))
        await _until(lambda: len(heard) == 1, 3, "a heartbeat before the unplug")
        os.close(master)  # unplugged: the port's reads fail
        os.close(slave)
        os.remove(path)
        await _until(lambda: not tr.connected.is_set(), 3, "the loss noticed")
        assert not router.send(hb, 4)  # nothing to send on while it is gone
        await asyncio.sleep(0.3)  # a few failed reopen attempts, with the pause growing
        assert tr.reconnects == 0
        master, slave = pty.openpty()  # plugged in again
        os.symlink(os.ttyname(slave), path)
        await _until(lambda: tr.connected.is_set(), 3, "reconnected")
        assert tr.reconnects == 1
        os.write(master, hb.pack(enc))
        await _until(lambda: len(heard) == 2, 3, "a heartbeat after the replug")
        assert router.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), 4)
        await asyncio.sleep(0.05)
        assert os.read(master, 1024)[0] == 0xFD
        await router.close()
        assert tr._reconnect is None

    asyncio.run(main())
    os.close(master)
    os.close(slave)


def test_serial_reopen_pauses_grow_to_the_cap() -> None:
    from gcs.link.address import parse_address
    from gcs.link.transport import SerialTransport

    async def main() -> None:
        tr = SerialTransport(parse_address("serial:/nonexistent/ttyX:57600"), lambda d, p: None,
                             retry_s=0.01, max_retry_s=0.04)
        pauses: list[float] = []
        real_sleep = asyncio.sleep

        async def sleep(d: float) -> None:
            pauses.append(d)
            if len(pauses) >= 6:
                tr._closing = True
            await real_sleep(0)

        asyncio.sleep = sleep  # type: ignore[assignment]
        try:
            await tr._reopen()
        finally:
            asyncio.sleep = real_sleep  # type: ignore[assignment]
        assert pauses == [0.01, 0.02, 0.04, 0.04, 0.04, 0.04] and tr.reconnects == 0

    asyncio.run(main())


def test_tcp_sends_past_the_high_water_mark_are_dropped_and_counted() -> None:
    from gcs.link.address import parse_address
    from gcs.link.transport import HIGH_WATER, TcpClientTransport, TcpServerTransport

    class StalledWriter:  # a peer that stopped reading: the buffer only grows
        def __init__(self) -> None:
            self.buffered = 0
            self.transport = self

        def get_write_buffer_size(self) -> int:
            return self.buffered

        def write(self, data: bytes) -> None:
            self.buffered += len(data)

        def is_closing(self) -> bool:
            return False

    frame = bytes(280)
    cli = TcpClientTransport(parse_address("tcp:127.0.0.1:1"), lambda d, p: None)
    cli._writer = StalledWriter()  # type: ignore[assignment]
    sent = sum(cli.send(frame) for _ in range(2000))
    assert sent == HIGH_WATER // len(frame) and cli.send_dropped == 2000 - sent
    assert cli._writer.buffered <= HIGH_WATER
    srv = TcpServerTransport(parse_address("tcpin:127.0.0.1:0"), lambda d, p: None)
    stalled, fine = StalledWriter(), StalledWriter()
    srv._writers = {1: stalled, 2: fine}  # type: ignore[assignment]
    stalled.buffered = HIGH_WATER
    assert srv.send(frame, None)  # broadcast: the stalled client is skipped, the other served
    assert fine.buffered == len(frame) and srv.send_dropped == 1
    assert not srv.send(frame, 1) and srv.send_dropped == 2


def test_a_broadcast_is_signed_with_the_key_of_the_vehicle_on_each_peer() -> None:
    # A vehicle that requires signing drops an unsigned heartbeat (and its GCS failsafe trips).
    async def main() -> None:
        gcs = Router()
        link = await gcs.open("udpin:127.0.0.1:0")
        port = link.transport.local_address[1]
        keyed, plain = Router(), Router()
        keyed.settings = type(keyed.settings)(sysid=7, compid=1)
        plain.settings = type(plain.settings)(sysid=8, compid=1)
        gcs.signing.keys[7] = bytes(32 * [0x33])
        gcs.signing.keys[9] = bytes(32 * [0x44])  # two keys in the fleet: each peer gets its own vehicle's
        frames: dict[int, list[bytes]] = {7: [], 8: []}
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
        for r in (keyed, plain):
            out = await r.open(f"udpout:127.0.0.1:{port}")
            r.subscribe(lambda m, link, s=r.settings.sysid: frames[s].append(bytes(m.get_msgbuf())))
            out.send_frame(out.encode(hb, None), None)
        await _until(lambda: {7, 8} <= set(gcs.routes), 3, "both vehicles heard")
        assert gcs.broadcast(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)) == 2
        await _until(lambda: frames[7] and frames[8], 3, "the broadcast at both")
        assert frames[7][0][2] & 0x01 and len(frames[7][0]) == 10 + 9 + 2 + 13  # header, payload, CRC, signature
        assert not frames[8][0][2] & 0x01  # no key for this one: unsigned
        for r in (gcs, keyed, plain):
            await r.close()

    asyncio.run(main())
