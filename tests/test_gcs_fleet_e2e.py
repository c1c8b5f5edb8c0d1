"""The fleet against live stub vehicles: discovery, missions under loss, flight, lost vehicles."""

from __future__ import annotations

import asyncio
import math

import pytest

from gcs.fleet import Fleet, FleetSettings
from gcs.protocol.command import CommandLong
from gcs.protocol.dialect import mavlink as M
from gcs.protocol.mission import MissionItemInt, TransferSettings
from sitl_stub.world import load_world

pytestmark = pytest.mark.e2e
HOME = load_world("default").home


def circle_items(n: int, first_seq: int = 0, radius: float = 30.0) -> list[MissionItemInt]:
    lon0, lat0, _ = HOME
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n
        lat = lat0 + radius * math.cos(a) / 111_320.0
        lon = lon0 + radius * math.sin(a) / (111_320.0 * math.cos(math.radians(lat0)))
        out.append(MissionItemInt(first_seq + i, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                  0.0, 5.0, 0.0, 0.0, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                  20.0 + i % 5))
    return out


def same(a: list[MissionItemInt], b: list[MissionItemInt]) -> bool:
    key = lambda i: (i.seq, i.frame, i.command, i.autocontinue, i.param1, i.param2, i.param3, i.x, i.y, i.z)
    return [key(i) for i in a] == [key(i) for i in b]


@pytest.mark.parametrize("loss", [0.0, 0.1, 0.3])
def test_500_items_up_and_down_identical_under_loss_dup_reorder(stub, loss: float) -> None:
    faults = [] if loss == 0 else ["--loss", str(loss), "--dup", "0.05", "--reorder", "0.05"]
    # Loopback answers in a millisecond: 40 ms item timeouts on both sides keep the
    # test short; the retry budget is what the loss calls for. A round trip fails
    # with q = 1 - (1 - loss)^2 and an item is lost with q^(retries + 1): at 30 %
    # (q = 0.51) the dev guide's 5 retries lose 1.8 % of items, 20 lose 1e-6.
    s = stub("--autopilot", "px4", "--seed", "11", "--mission-retry-ms", "40", *faults)

    async def main() -> None:
        retries = {0.0: 5, 0.1: 10, 0.3: 20}[loss]
        settings = TransferSettings(timeout_s=0.5, item_timeout_s=0.04, retries=retries)
        async with Fleet(FleetSettings(connect=(f"udpin:127.0.0.1:{s.port}",), transfer=settings)) as fleet:
            v = await fleet.vehicle(1, timeout=10)
            items = circle_items(500)
            seen = []
            done = await v.upload_mission(items, progress=lambda a, b: seen.append(a))
            assert done.count == 500 and done.opaque_id != 0
            assert seen[-1] == 500
            back = await v.download_mission()
            assert same(list(back.items), items)
            assert back.opaque_id == done.opaque_id

    asyncio.run(main())


def test_ardupilot_copter_flies_a_mission_and_a_killed_vehicle_is_lost(stub) -> None:
    s = stub("--autopilot", "ardupilot", "--frame", "copter", "--speedup", "4", "--kill", "2@40:60", vehicles=2)

    async def main() -> None:
        async with Fleet(FleetSettings(connect=(f"udpin:127.0.0.1:{s.port}",), lost_after_s=2.0)) as fleet:
            vs = await fleet.wait_for_vehicles(2, timeout=10)
            assert [v.profile.name for v in vs] == ["arducopter", "arducopter"]
            v = vs[0]
            events = []

            async def collect() -> None:
                async for ev in fleet.events():
                    events.append(ev)

            collector = asyncio.create_task(collect())
            items = circle_items(20, first_seq=1)  # ArduPilot: item 0 is home, the gcs fills it
            await v.upload_mission(items)
            back = await v.download_mission()
            assert same(list(back.items), items)
            await v.arm()  # refused during the pre-arm window, retried until accepted
            await v.takeoff(15.0)
            for _ in range(200):
                if v.telemetry().alt_rel > 10:
                    break
                await asyncio.sleep(0.05)
            assert v.telemetry().alt_rel > 10, "streams were requested (ArduPilot sends none unasked)"
            await v.set_mode("AUTO")
            for _ in range(200):
                if any(e.kind == "mission_item_reached" and e.sysid == 1 for e in events):
                    break
                await asyncio.sleep(0.05)
            assert any(e.kind == "mission_item_reached" for e in events)
            assert v.telemetry().mode == "AUTO"
            for _ in range(200):  # vehicle 2 goes silent at 40 s simulated = 10 s wall
                if any(e.kind == "lost" and e.sysid == 2 for e in events):
                    break
                await asyncio.sleep(0.1)
            assert any(e.kind == "lost" and e.sysid == 2 for e in events)
            assert not any(e.kind == "lost" and e.sysid == 1 for e in events)
            for _ in range(200):  # its radio comes back at 60 s simulated
                if any(e.kind == "back" and e.sysid == 2 for e in events):
                    break
                await asyncio.sleep(0.1)
            assert any(e.kind == "back" and e.sysid == 2 for e in events)
            collector.cancel()

    asyncio.run(main())


def test_signing_installed_with_setup_signing_and_required_afterwards(stub) -> None:
    s = stub("--autopilot", "px4")
    key = bytes(range(1, 33))

    async def main() -> None:
        async with Fleet(FleetSettings(connect=(f"udpin:127.0.0.1:{s.port}",))) as fleet:
            v = await fleet.vehicle(1, timeout=10)
            link = fleet.router.links[0]
            await v.setup_signing(key)
            before = link.counters.received
            await asyncio.sleep(1.0)
            assert link.counters.received > before + 10  # the vehicle's signed frames verify with our key
            r = await v.command(CommandLong(M.MAV_CMD_REQUEST_MESSAGE,
                                            (float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 0, 0, 0, 0, 0, 0)))
            assert r.accepted  # our signed command was accepted
            assert link.counters.bad_signature == 0

    asyncio.run(main())
    summary = s.stop()
    assert summary["links"][0]["rx_bad_signature"] == 0


def test_a_gcs_with_the_wrong_key_is_refused(stub) -> None:
    s = stub("--autopilot", "px4", "--signing-key", "11" * 32)

    async def main() -> None:
        settings = FleetSettings(connect=(f"udpin:127.0.0.1:{s.port}",), signing_keys=((1, bytes(32 * [0x22])),),
                                 signing_required=(1,))
        async with Fleet(settings) as fleet:
            await asyncio.sleep(2.0)
            assert 1 not in fleet.vehicles  # nothing it says verifies with our key
            assert fleet.router.links[0].counters.bad_signature > 0

    asyncio.run(main())


def test_link_quality_from_sequence_gaps(stub) -> None:
    s = stub("--autopilot", "px4", "--loss", "0.2", "--seed", "4")

    async def main() -> None:
        async with Fleet(FleetSettings(connect=(f"udpin:127.0.0.1:{s.port}",))) as fleet:
            v = await fleet.vehicle(1, timeout=10)
            await asyncio.sleep(2.0)
            t = v.telemetry()
            assert t.link_received > 100 and t.link_seq_gaps > 0
            assert 0.1 < v.link_loss < 0.3  # 20 % of frames lost on the way

    asyncio.run(main())
