"""An independent vehicle side: MAVSDK (C++, `mavsdk` 4.x) acting as the autopilot.

MAVSDK runs as an AUTOPILOT component: `MissionRawServer` answers mission
uploads, `TelemetryServer` publishes position and home so it looks like a
vehicle. Its heartbeat says MAV_TYPE_GENERIC / MAV_AUTOPILOT_GENERIC (the
Python wrapper does not expose the MAV type), which `gcs.fleet` discovers
with the "unknown" profile (dev-guide mission protocol, no firmware habits).
`gcs` then uploads a 50-item mission and MAVSDK's incoming-mission callback
must report the same items (seq, frame, command, x, y, z and the rest).
"""

from __future__ import annotations

import asyncio
import math
import threading

import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.mission_raw_server import MissionRawServer, MissionRawServerResult  # noqa: E402
from mavsdk.plugins.telemetry_server import Heading, Position, TelemetryServer, VelocityNed  # noqa: E402

from gcs.fleet import Fleet, FleetSettings  # noqa: E402
from gcs.protocol.dialect import mavlink as M  # noqa: E402
from gcs.protocol.mission import MissionItemInt  # noqa: E402

from .conftest import free_udp_port  # noqa: E402

pytestmark = pytest.mark.peer

LAT0, LON0 = 47.397742, 8.545594


def mission(n: int) -> list[MissionItemInt]:
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n
        lat = LAT0 + 200 * math.cos(a) / 111_320.0
        lon = LON0 + 200 * math.sin(a) / (111_320.0 * math.cos(math.radians(LAT0)))
        cmd = M.MAV_CMD_NAV_LOITER_TIME if i % 10 == 9 else M.MAV_CMD_NAV_WAYPOINT
        out.append(MissionItemInt(i, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 1 if i == 0 else 0, 1,
                                  float(i % 4), 5.0 + i % 3, 0.0, float(i * 7 % 360), int(round(lat * 1e7)),
                                  int(round(lon * 1e7)), 30.0 + i % 9 + 0.25))
    return out


class MavsdkVehicle:
    """MAVSDK as the vehicle, on `udpout` to the ground station's `udpin`."""

    def __init__(self, url: str) -> None:
        self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        self.sdk.add_any_connection_with_handle(url)
        self.component = self.sdk.server_component()
        self.missions: list[tuple[MissionRawServerResult, list]] = []
        self.got_mission = threading.Event()
        self.mission_server = MissionRawServer(self.component)
        self.mission_server.subscribe_incoming_mission(self._incoming)
        self.telemetry = TelemetryServer(self.component)
        self._stop = threading.Event()
        self.published = 0
        self._thread = threading.Thread(target=self._publish, name="mavsdk-vehicle-telemetry", daemon=True)
        self._thread.start()

    def _incoming(self, result, plan, _user_data) -> None:  # on a MAVSDK thread
        self.missions.append((result, list(plan.mission_items)))
        self.got_mission.set()

    def _publish(self) -> None:
        home = Position(LAT0, LON0, 488.0, 0.0)
        while not self._stop.is_set():
            try:
                self.telemetry.publish_home(home)
                self.telemetry.publish_position(Position(LAT0 + 1e-5, LON0, 498.0, 10.0), VelocityNed(1.0, 0.0, 0.0),
                                                Heading(90.0))
                self.published += 1
            except Exception:  # noqa: BLE001 - before a ground station is known MAVSDK may refuse
                pass
            self._stop.wait(0.1)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sdk.destroy()


@pytest.fixture
def mavsdk_vehicle():
    made: list[MavsdkVehicle] = []

    def make(url: str) -> MavsdkVehicle:
        v = MavsdkVehicle(url)
        made.append(v)
        return v

    yield make
    for v in made:
        v.close()


def test_gcs_uploads_a_50_item_mission_to_mavsdk_mission_raw_server(mavsdk_vehicle) -> None:
    port = free_udp_port()
    items = mission(50)

    async def main() -> None:
        async with Fleet(FleetSettings(connect=(f"udpin:127.0.0.1:{port}",))) as fleet:
            peer = mavsdk_vehicle(f"udpout://127.0.0.1:{port}")
            v = await fleet.vehicle(1, timeout=10)
            assert v.profile.name == "unknown"  # MAV_AUTOPILOT_GENERIC: no firmware habits assumed
            # It looks like a vehicle: the published position reaches the Vehicle state.
            for _ in range(100):
                t = v.telemetry()
                if math.isfinite(t.lat):
                    break
                await asyncio.sleep(0.05)
            t = v.telemetry()
            assert abs(t.lat - (LAT0 + 1e-5)) < 1e-6 and abs(t.lon - LON0) < 1e-6
            assert abs(t.alt_rel - 10.0) < 0.01

            done = await v.upload_mission(items)
            assert done.count == 50
            loop = asyncio.get_running_loop()
            assert await loop.run_in_executor(None, peer.got_mission.wait, 10.0), "MAVSDK reported no mission"
            result, got = peer.missions[-1]
            assert result == MissionRawServerResult.SUCCESS
            key_gcs = [(i.seq, i.frame, i.command, i.current, i.autocontinue, i.param1, i.param2, i.param3,
                        i.param4, i.x, i.y, i.z, i.mission_type) for i in items]
            key_sdk = [(i.seq, i.frame, i.command, i.current, i.autocontinue, i.param1, i.param2, i.param3,
                        i.param4, i.x, i.y, i.z, i.mission_type) for i in got]
            assert key_sdk == key_gcs

    asyncio.run(main())
