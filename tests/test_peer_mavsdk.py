"""Conformance with a real third-party ground-station implementation: MAVSDK (C++, `mavsdk` 4.x).

MAVSDK connects to a stub vehicle, reads position and heading, uploads a
100-item mission with mission_raw, downloads it back identical, arms,
takes off, starts the mission and sees progress.  With 10 % loss on the
link its own retries still get the upload through, which needs the stub to
answer re-requests correctly.
"""

from __future__ import annotations

import math
import time

import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

from sitl_stub.world import load_world  # noqa: E402

pytestmark = pytest.mark.peer

MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_CMD_NAV_WAYPOINT = 16


def circuit(n: int, radius_m: float = 30.0, alt: float = 20.0) -> list[MissionItem]:
    """n waypoints on a small circle around home (clear of every bundled obstacle)."""
    lon0, lat0, _ = load_world("default").home
    items = []
    for i in range(n):
        a = 2 * math.pi * i / n
        lat = lat0 + radius_m * math.cos(a) / 111_320.0
        lon = lon0 + radius_m * math.sin(a) / (111_320.0 * math.cos(math.radians(lat0)))
        items.append(MissionItem(seq=i, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=MAV_CMD_NAV_WAYPOINT,
                                 current=1 if i == 0 else 0, autocontinue=1, param1=0.0, param2=5.0,
                                 param3=0.0, param4=float("nan"), x=int(round(lat * 1e7)),
                                 y=int(round(lon * 1e7)), z=alt + (i % 7), mission_type=0))
    return items


def key(item: MissionItem) -> tuple:
    p4 = item.param4
    return (item.seq, item.frame, item.command, item.autocontinue, item.param1, item.param2, item.param3,
            "nan" if isinstance(p4, float) and math.isnan(p4) else p4, item.x, item.y, round(item.z, 3),
            item.mission_type)


class Peer:
    def __init__(self, url: str) -> None:
        self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self.sdk.add_any_connection_with_handle(url)
        self.system = self.sdk.first_autopilot(15.0)
        assert self.system is not None, "MAVSDK saw no autopilot"

    def close(self) -> None:
        self.sdk.destroy()


@pytest.fixture
def peer_factory():
    peers: list[Peer] = []

    def make(url: str) -> Peer:
        p = Peer(url)
        peers.append(p)
        return p

    yield make
    for p in peers:
        p.close()


def wait_for(pred, timeout: float, what: str, step: float = 0.1):
    end = time.monotonic() + timeout
    last = None
    while time.monotonic() < end:
        last = pred()
        if last:
            return last
        time.sleep(step)
    raise AssertionError(f"timed out waiting for {what} (last: {last!r})")


def test_mavsdk_telemetry_mission_roundtrip_and_flight(stub, peer_factory) -> None:
    s = stub("--frame", "copter", "--autopilot", "px4", "--speedup", "4")
    peer = peer_factory(f"udpin://127.0.0.1:{s.port}")
    telemetry = Telemetry(peer.system)
    lon0, lat0, _ = load_world("default").home

    pos = wait_for(lambda: (p := telemetry.position()) and math.isfinite(p.latitude_deg) and p, 10, "position")
    # The vehicle reports its estimate (GPS bias included): within a few metres of home.
    assert abs(pos.latitude_deg - lat0) * 111_320 < 15
    assert abs(pos.longitude_deg - lon0) * 111_320 * math.cos(math.radians(lat0)) < 15
    heading = telemetry.heading()
    assert 0.0 <= heading.heading_deg <= 360.0

    mission = MissionRaw(peer.system)
    items = circuit(100)
    mission.upload_mission(items)
    back = mission.download_mission()
    assert [key(i) for i in back] == [key(i) for i in items]

    action = Action(peer.system)
    action.arm()
    wait_for(lambda: telemetry.armed(), 10, "armed")
    action.takeoff()
    wait_for(lambda: telemetry.position().relative_altitude_m > 5.0, 30, "climb after takeoff")
    mission.start_mission()
    progress = wait_for(lambda: (p := mission.mission_progress()) and p.current >= 5 and p, 60,
                        "mission progress")
    assert progress.total == 100

    summary = s.stop()
    assert summary["crashes"] == 0
    assert summary["vehicles"][0]["uploads_ok"] >= 1


def test_mavsdk_upload_survives_10_percent_loss(stub, peer_factory) -> None:
    s = stub("--frame", "plane", "--autopilot", "px4", "--loss", "0.1", "--seed", "7")
    peer = peer_factory(f"udpin://127.0.0.1:{s.port}")
    mission = MissionRaw(peer.system)
    items = circuit(100)
    # MAVSDK gives up on an item the vehicle has re-requested a few times (its
    # log: "In mission_request_int: retries exceeded"). At 20 % loss each way a
    # round trip fails 36 % of the time: about one 100-item upload in ten ran
    # out of that budget here, and a failed attempt was often followed by
    # another (CI once saw three in a row). At 10 % a round trip fails 19 % of
    # the time: still about 19 re-requests per upload for the stub to answer
    # right, with the budget far less often exhausted. An operator would
    # press upload again.
    for attempt in range(3):
        try:
            mission.upload_mission(items)
            break
        except Exception:
            if attempt == 2:
                raise
    # Reading it back over the same lossy link, retried whole as an operator would.
    for attempt in range(5):
        try:
            back = mission.download_mission()
            break
        except Exception:
            if attempt == 4:
                raise
    assert [key(i) for i in back] == [key(i) for i in items]
    summary = s.stop()
    link = summary["links"][0]
    assert link["faults_out"]["lost"] > 0 and link["faults_in"]["lost"] > 0  # the loss was real
