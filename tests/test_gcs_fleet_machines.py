"""The fleet's machine runner without a vehicle process: frames in by hand, frames out captured.

The link is bound (udpin on port 0) but nothing goes over the network: the
test feeds frames to the link as datagrams and reads what the fleet sends
from a stand-in for the transport's ``send``.
"""

from __future__ import annotations

import asyncio

from gcs.fleet import Fleet, FleetSettings
from gcs.link.codec import FrameDecoder
from gcs.protocol.dialect import mavlink as M, mission_ack
from gcs.protocol.mission import MissionItemInt

PEER = ("127.0.0.1", 9)
VEHICLE = M.MAVLink(None, 1, 1)


def _items(n: int) -> list[MissionItemInt]:
    return [MissionItemInt(i, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                           473977419 + i, 85455938, 30.0) for i in range(n)]


def _frame(msg: M.MAVLink_message) -> bytes:
    return bytes(msg.pack(VEHICLE))


async def _fleet_with_vehicle() -> tuple[Fleet, list[M.MAVLink_message], object]:
    fleet = Fleet(FleetSettings(connect=("udpin:127.0.0.1:0",)))
    await fleet.__aenter__()
    link = fleet.router.links[0]
    sent: list[M.MAVLink_message] = []
    dec = FrameDecoder(datagram=True)
    link.transport.send = lambda data, peer=None: bool(sent.extend(dec.feed(bytes(data)))) or True
    link._on_data(_frame(M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)), PEER)
    v = await fleet.vehicle(1, timeout=2)
    return fleet, sent, v


def test_a_cancelled_upload_tells_the_vehicle() -> None:
    async def main() -> None:
        fleet, sent, v = await _fleet_with_vehicle()
        link = fleet.router.links[0]
        task = asyncio.ensure_future(v.upload_mission(_items(5)))
        await asyncio.sleep(0)
        link._on_data(_frame(M.MAVLink_mission_request_int_message(255, 190, 0, 0)), PEER)
        assert [m.get_type() for m in sent if m.get_type().startswith("MISSION")] == ["MISSION_COUNT", "MISSION_ITEM_INT"]
        task.cancel()
        try:
            await task
        except asyncio.CancelledError:
            pass
        acks = [m for m in sent if m.get_type() == "MISSION_ACK"]
        assert len(acks) == 1 and acks[0].type == M.MAV_MISSION_OPERATION_CANCELLED
        assert (acks[0].target_system, acks[0].mission_type) == (1, 0)
        assert not fleet.router.express  # the express lane is closed with the transfer
        # A request arriving after the cancel is not answered.
        n = len(sent)
        link._on_data(_frame(M.MAVLink_mission_request_int_message(255, 190, 1, 0)), PEER)
        assert len(sent) == n
        await fleet.__aexit__(None, None, None)

    asyncio.run(main())


def test_closing_the_fleet_mid_download_cancels_it_on_the_vehicle() -> None:
    async def main() -> None:
        fleet, sent, v = await _fleet_with_vehicle()
        link = fleet.router.links[0]
        task = asyncio.ensure_future(v.download_mission())
        await asyncio.sleep(0)
        link._on_data(_frame(M.MAVLink_mission_count_message(255, 190, 3, 0)), PEER)
        await fleet.__aexit__(None, None, None)
        acks = [m for m in sent if m.get_type() == "MISSION_ACK"]
        assert [a.type for a in acks] == [M.MAV_MISSION_OPERATION_CANCELLED]
        try:
            await task
        except asyncio.CancelledError:
            pass
        assert task.cancelled()
        assert len([m for m in sent if m.get_type() == "MISSION_ACK"]) == 1  # not a second one on the way out

    asyncio.run(main())


def test_a_finished_upload_sends_no_cancel_and_counts_express_frames() -> None:
    async def main() -> None:
        fleet, sent, v = await _fleet_with_vehicle()
        link = fleet.router.links[0]
        task = asyncio.ensure_future(v.upload_mission(_items(3)))
        await asyncio.sleep(0)
        seen = v.messages_seen
        for seq in range(3):
            link._on_data(_frame(M.MAVLink_mission_request_int_message(255, 190, seq, 0)), PEER)
            VEHICLE.seq = (VEHICLE.seq + 2) & 0xFF  # one frame lost after each
        link._on_data(_frame(mission_ack(255, 190, 0, 0, 77)), PEER)
        done = await task
        assert done.count == 3 and done.opaque_id == 77
        items = [m for m in sent if m.get_type() == "MISSION_ITEM_INT"]
        assert [m.seq for m in items] == [0, 1, 2]
        assert not [m for m in sent if m.get_type() == "MISSION_ACK"]
        # Requests on the express lane still count for the vehicle's link quality.
        assert v.messages_seen == seen + 4 and v.telemetry().link_seq_gaps == 3
        await fleet.__aexit__(None, None, None)

    asyncio.run(main())
