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
        link = await router.open(f"serial:{name}:57600")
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
