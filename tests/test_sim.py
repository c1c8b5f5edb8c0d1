"""The simulated autopilot driven in simulated time by a scripted GCS.

No sockets and no sleeping: `Simulation.tick()` advances the world, and every
message crosses the wire format both ways (packed by one pymavlink MAVLink
instance, parsed back by another), so the vehicle sees what a real link
would deliver and the tests see what a real GCS would decode.

The helpers at the top (`Gcs`, `mission_item`, ...) are reused by
tests/test_telemetry.py.
"""

from __future__ import annotations

import os

# Before numpy loads: OpenBLAS worker threads busy-wait around every tiny lstsq (the stub fits a lon/lat
# polynomial per Simulation), which on a shared 2-core box more than doubles this file's run time.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import io
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, box

from sitl_stub.mavlink_ext import mavlink as M
from sitl_stub.sensors import NoiseConfig
from sitl_stub.sim import START_CLEARANCE_M, START_SPACING_M, SimConfig, Simulation, TruthLog
from sitl_stub.world import LocalFrame, Obstacle, World, WorldError, load_world

WORLD = load_world("default")
EMPTY = World("empty", WORLD.frame, WORLD.home, WORLD.area, ())  # the default area without obstacles
GCS = (255, 190)
NAN = float("nan")
PROFILES = [("px4", "plane"), ("px4", "copter"), ("ardupilot", "plane"), ("ardupilot", "copter")]
REL_INT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
FORCE = 21196

# Mode numbers as the firmware defines them (ArduPlane / ArduCopter Mode::Number,
# PX4 px4_custom_mode: main mode in bits 16-23, sub mode in bits 24-31) -- written
# out here independently of sitl_stub/profiles.py.
ARDUPLANE = {"MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "FBWA": 5, "AUTO": 10, "RTL": 11, "LOITER": 12,
             "TAKEOFF": 13, "GUIDED": 15}
ARDUCOPTER = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4}
PX4_AUTO_SUB = {"TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}

HYP = settings(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# Simulation-heavy properties: no shrinking (minutes of re-flying); a failure prints the example as found.
HYP_SIM = settings(HYP, phases=[Phase.explicit, Phase.generate])


def px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


# ---------------------------------------------------------------- the scripted GCS


class Gcs:
    """A ground station on a perfect link to a `Simulation`, in simulated time."""

    def __init__(self, sim: Simulation, sysid: int = GCS[0], compid: int = GCS[1]) -> None:
        self.sim = sim
        self.enc = M.MAVLink(None, sysid, compid)  # GCS -> vehicle
        self.vehicle_rx = M.MAVLink(None, 1, 1)  # the vehicle's parser
        self.rx = M.MAVLink(None, sysid, compid)  # vehicle -> GCS
        self.venc = {v.sysid: M.MAVLink(None, v.sysid, M.MAV_COMP_ID_AUTOPILOT1) for v in sim.vehicles}
        self.log: list[tuple[float, int, object]] = []  # (t, sysid, decoded message), everything received

    def vehicle(self, sysid: int = 1):
        return next(v for v in self.sim.vehicles if v.sysid == sysid)

    def _wire_in(self, msg):
        frame = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) % 256
        out = self.vehicle_rx.parse_buffer(frame)
        assert out and len(out) == 1 and out[0].get_type() == msg.get_type(), out
        return out[0]

    def _wire_out(self, sysid: int, msgs) -> list:
        enc = self.venc[sysid]
        decoded = []
        for m in msgs:
            frame = m.pack(enc)
            enc.seq = (enc.seq + 1) % 256
            got = self.rx.parse_buffer(frame) or []
            assert len(got) == 1 and got[0].get_type() not in ("BAD_DATA",), (m, got)
            assert got[0].get_srcSystem() == sysid and got[0].get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1
            decoded.append(got[0])
        self.log.extend((self.sim.t, sysid, m) for m in decoded)
        return decoded

    def send(self, msg, sysid: int = 1) -> list:
        """Deliver one message to a vehicle; its immediate replies, decoded."""
        v = self.vehicle(sysid)
        replies = v.handle(self._wire_in(msg), self.sim.t, self.sim.t)
        return self._wire_out(sysid, replies)

    def command(self, cmd: int, *params: float, sysid: int = 1):
        p = list(params) + [0.0] * (7 - len(params))
        replies = self.send(M.MAVLink_command_long_message(sysid, 1, cmd, 0, *p), sysid)
        assert replies and replies[0].get_type() == "COMMAND_ACK", replies  # the ACK comes first
        ack = replies[0]
        assert ack.command == cmd and (ack.target_system, ack.target_component) == GCS
        return ack.result, replies[1:]

    def command_int(self, cmd: int, x: int, y: int, z: float, *params: float, frame: int = REL_INT, sysid: int = 1):
        p = list(params) + [0.0] * (4 - len(params))
        replies = self.send(M.MAVLink_command_int_message(sysid, 1, frame, cmd, 0, 0, *p, x, y, z), sysid)
        assert replies and replies[0].get_type() == "COMMAND_ACK" and replies[0].command == cmd
        return replies[0].result, replies[1:]

    def run(self, seconds: float, until=None, each=None) -> list[tuple[float, int, object]]:
        """Tick for ``seconds`` of simulated time (or until ``until()``); the messages received."""
        start = len(self.log)
        for _ in range(int(round(seconds * self.sim.config.rate_hz))):
            for v, msgs in self.sim.tick():
                self._wire_out(v.sysid, msgs)
            if each is not None:
                each()
            if until is not None and until():
                break
        return self.log[start:]

    def latest(self, kind: str, sysid: int = 1):
        for _, sid, m in reversed(self.log):
            if sid == sysid and m.get_type() == kind:
                return m
        return None

    def request(self, msg_id: int, sysid: int = 1):
        result, extra = self.command(M.MAV_CMD_REQUEST_MESSAGE, msg_id, sysid=sysid)
        assert result == M.MAV_RESULT_ACCEPTED and extra
        return extra[0]

    def arm(self, sysid: int = 1) -> None:
        v = self.vehicle(sysid)
        if self.sim.t < v.profile.arm_delay_s:
            self.run(v.profile.arm_delay_s - self.sim.t + 0.1)
        result, _ = self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, sysid=sysid)
        assert result == M.MAV_RESULT_ACCEPTED

    def takeoff(self, alt: float, sysid: int = 1, timeout: float = 60.0) -> None:
        self.arm(sysid)
        result, _ = self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, alt, sysid=sysid)
        assert result == M.MAV_RESULT_ACCEPTED
        v = self.vehicle(sysid)
        self.run(timeout, until=lambda: v.autopilot.mode.name != "TAKEOFF")
        assert abs(v.state.alt - alt) < 1.0 and not v.state.on_ground

    def set_mode(self, *, number: int | None = None, main: int | None = None, sub: int = 0, sysid: int = 1) -> int:
        v = self.vehicle(sysid)
        if v.profile.autopilot == "px4":
            return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, sysid=sysid)[0]
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number, sysid=sysid)[0]

    def upload(self, items: list, sysid: int = 1) -> list:
        """The GCS side of a mission upload: MISSION_COUNT, then answer each request."""
        replies = self.send(M.MAVLink_mission_count_message(sysid, 1, len(items), M.MAV_MISSION_TYPE_MISSION), sysid)
        for item in items:
            req = [m for m in replies if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")]
            assert len(req) == 1 and req[0].seq == item.seq, replies
            replies = self.send(item, sysid)
        acks = [m for m in replies if m.get_type() == "MISSION_ACK"]
        assert len(acks) == 1 and acks[0].type == M.MAV_MISSION_ACCEPTED, replies
        return replies

    def download(self, sysid: int = 1) -> list:
        replies = self.send(M.MAVLink_mission_request_list_message(sysid, 1, M.MAV_MISSION_TYPE_MISSION), sysid)
        count = replies[0].count
        items = []
        for seq in range(count):
            items += self.send(M.MAVLink_mission_request_int_message(sysid, 1, seq, M.MAV_MISSION_TYPE_MISSION), sysid)
        self.send(M.MAVLink_mission_ack_message(sysid, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION), sysid)
        return items

    def of(self, kind: str, msgs=None, sysid: int | None = 1) -> list:
        src = self.log if msgs is None else msgs
        return [m for _, sid, m in src if m.get_type() == kind and (sysid is None or sid == sysid)]


def make_sim(autopilot: str = "px4", frame: str = "copter", *, world: World = WORLD, noise: NoiseConfig | None = None,
             **kw) -> tuple[Simulation, Gcs]:
    cfg = SimConfig(autopilot=autopilot, frame=frame, noise=NoiseConfig.off() if noise is None else noise, **kw)
    sim = Simulation(world, cfg)
    return sim, Gcs(sim)


def degE7(x: float, y: float) -> tuple[int, int]:
    """Local ENU metres -> (lat, lon) in degE7."""
    lon, lat = WORLD.frame.to_lonlat(x, y)
    return int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))


def enu(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    x, y = WORLD.frame.to_enu(lon_e7 * 1e-7, lat_e7 * 1e-7)
    return float(x), float(y)


def mission_item(seq: int, command: int, x: float = 0.0, y: float = 0.0, alt: float = 30.0, *, p1: float = 0.0,
                 p2: float = 0.0, p3: float = 0.0, frame: int = REL_INT, sysid: int = 1):
    lat, lon = degE7(x, y) if frame != M.MAV_FRAME_MISSION else (0, 0)
    return M.MAVLink_mission_item_int_message(sysid, 1, seq, frame, command, 0, 1, p1, p2, p3, NAN, lat, lon, alt,
                                              M.MAV_MISSION_TYPE_MISSION)


def build_mission(autopilot: str, rows: list[tuple]) -> list:
    """Rows of (command, x, y, alt, kwargs); ArduPilot gets its home slot 0 first."""
    items = []
    if autopilot == "ardupilot":
        items.append(mission_item(0, M.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0))
    for cmd, x, y, alt, kw in rows:
        items.append(mission_item(len(items), cmd, x, y, alt, **kw))
    return items


def reached_seqs(gcs: Gcs, msgs=None) -> list[int]:
    return [m.seq for m in gcs.of("MISSION_ITEM_REACHED", msgs)]


# ---------------------------------------------------------------- boot


@pytest.mark.parametrize("autopilot,frame", PROFILES)
def test_boot_on_the_ground_disarmed_side_by_side_facing_the_area(autopilot, frame):
    sim, gcs = make_sim(autopilot, frame, vehicles=4)
    gcs.run(1.0)
    c = WORLD.area.centroid
    to_centre = math.atan2(c.x, c.y)
    heading = sim.vehicles[0].state.yaw
    assert abs(math.remainder(heading - to_centre, 2 * math.pi)) < math.pi / 2  # roughly towards the centre
    xs = []
    for v in sim.vehicles:
        s = v.state
        assert s.on_ground and s.alt == 0.0 and not s.crashed and not v.autopilot.armed
        assert s.groundspeed == 0.0
        assert s.yaw == heading  # all facing the same way
        # on the line through home perpendicular to the heading
        assert s.x * math.sin(heading) + s.y * math.cos(heading) == pytest.approx(0.0, abs=1e-9)
        xs.append((s.x, s.y))
        ahead = Point(s.x + 100 * math.sin(s.yaw), s.y + 100 * math.cos(s.yaw))
        assert WORLD.area.contains(ahead)  # facing into the area
        hb = gcs.latest("HEARTBEAT", v.sysid)
        assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == M.MAV_STATE_STANDBY
    gaps = [math.dist(a, b) for a, b in zip(xs, xs[1:])]
    assert gaps == pytest.approx([START_SPACING_M] * 3)
    assert np.mean(xs, axis=0) == pytest.approx([0.0, 0.0], abs=1e-9)  # centred on home


def _assert_clear_starts(sim: Simulation) -> list[tuple[float, float]]:
    """Every vehicle inside the area, clear of its edge and the obstacles, none crashed, none on another."""
    world = sim.world
    spots = [(v.state.x, v.state.y) for v in sim.vehicles]
    for x, y in spots:
        p = Point(x, y)
        assert world.area.contains(p) and world.area.boundary.distance(p) > START_CLEARANCE_M
        for o in world.obstacles:
            assert o.polygon.distance(p) > START_CLEARANCE_M
    assert not any(v.state.crashed for v in sim.vehicles)
    gaps = [math.dist(a, b) for i, a in enumerate(spots) for b in spots[i + 1:]]
    assert min(gaps, default=START_SPACING_M) >= START_SPACING_M - 1e-9
    return spots


def test_start_spots_next_to_an_obstacle_are_skipped_along_the_start_line():
    rock = Obstacle(0, "rock", box(4.0, -5.0, 14.0, 5.0))  # 4 m east of home, where the 3rd and 4th would stand
    world = World("rock", WORLD.frame, WORLD.home, box(-300.0, -50.0, 300.0, 600.0), (rock,))
    sim, gcs = make_sim(vehicles=4, world=world)
    gcs.run(0.5)
    spots = _assert_clear_starts(sim)
    yaw = sim.vehicles[0].state.yaw
    for x, y in spots:  # still side by side on the line through home, on its grid
        assert x * math.sin(yaw) + y * math.cos(yaw) == pytest.approx(0.0, abs=1e-9)
        assert (x * math.cos(yaw) - y * math.sin(yaw)) / START_SPACING_M % 1.0 == pytest.approx(0.5)


def test_a_fleet_wider_than_the_area_fills_the_lines_behind_and_ahead():
    sim, gcs = make_sim("px4", "plane", vehicles=250)
    gcs.run(0.1)
    _assert_clear_starts(sim)


def test_an_area_too_small_for_the_fleet_says_how_many_fit():
    world = World("tiny", WORLD.frame, WORLD.home, box(-2.0, -2.0, 2.0, 2.0), ())
    with pytest.raises(ValueError, match="room for 1 of the 3 vehicles"):
        make_sim(vehicles=3, world=world)
    sim, _ = make_sim(vehicles=1, world=world)
    assert (sim.vehicles[0].state.x, sim.vehicles[0].state.y) == (0.0, 0.0)


@pytest.mark.parametrize("lon, lat, trouble", [(179.98, 47.0, "antimeridian"), (-179.99, 0.0, "antimeridian"),
                                                (8.5, 89.95, "north pole"), (8.5, -89.99, "south pole")])
def test_a_world_where_local_lon_lat_breaks_down_is_a_world_error(lon, lat, trouble):
    frame = LocalFrame(lon, lat, 0.0)
    world = World("edge", frame, (lon, lat, 0.0), box(-500.0, -100.0, 500.0, 900.0), ())
    with pytest.raises(WorldError, match=f"world 'edge': the area and the 2 km round it .*{trouble}"):
        Simulation(world, SimConfig())


@pytest.mark.parametrize("autopilot,frame", PROFILES)
def test_heartbeat_identity_and_boot_mode(autopilot, frame):
    sim, gcs = make_sim(autopilot, frame)
    gcs.run(0.1)
    hb = gcs.of("HEARTBEAT")[0]
    assert hb.type == (M.MAV_TYPE_FIXED_WING if frame == "plane" else M.MAV_TYPE_QUADROTOR)
    assert hb.autopilot == (M.MAV_AUTOPILOT_PX4 if autopilot == "px4" else M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.mavlink_version == 3
    # boot mode: PX4 MANUAL, ArduPlane MANUAL (0), ArduCopter STABILIZE (0)
    assert hb.custom_mode == (px4_mode(PX4_MAIN["MANUAL"]) if autopilot == "px4" else 0)


# Modes set with DO_SET_MODE, each checked in the next HEARTBEAT (firmware numbers).
MODE_CASES = {
    ("ardupilot", "plane"): [("LOITER", ARDUPLANE["LOITER"]), ("GUIDED", ARDUPLANE["GUIDED"]),
                             ("RTL", ARDUPLANE["RTL"]), ("AUTO", ARDUPLANE["AUTO"]), ("TAKEOFF", ARDUPLANE["TAKEOFF"]),
                             ("MANUAL", ARDUPLANE["MANUAL"])],
    ("ardupilot", "copter"): [("LOITER", ARDUCOPTER["LOITER"]), ("GUIDED", ARDUCOPTER["GUIDED"]),
                              ("AUTO", ARDUCOPTER["AUTO"]), ("LAND", ARDUCOPTER["LAND"]),
                              ("STABILIZE", ARDUCOPTER["STABILIZE"])],
}


@pytest.mark.parametrize("frame", ["plane", "copter"])
def test_do_set_mode_ardupilot_numbers_in_param2(frame):
    sim, gcs = make_sim("ardupilot", frame)
    gcs.arm()
    for name, number in MODE_CASES[("ardupilot", frame)]:
        assert gcs.set_mode(number=number) == M.MAV_RESULT_ACCEPTED, name
        assert gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT).custom_mode == number, name
    # a number the firmware does not have: refused, mode unchanged
    before = gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT).custom_mode
    bogus = 9 if frame == "plane" else 99  # ArduPlane has no LAND (9)
    assert gcs.set_mode(number=bogus) == M.MAV_RESULT_DENIED
    assert gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT).custom_mode == before
    # without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED param2 means nothing
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, 0, ARDUPLANE["AUTO"] if frame == "plane" else 3)[0] == M.MAV_RESULT_DENIED


@pytest.mark.parametrize("frame", ["plane", "copter"])
def test_do_set_mode_px4_main_and_sub_in_param2_param3(frame):
    sim, gcs = make_sim("px4", frame)
    gcs.arm()
    auto = PX4_MAIN["AUTO"]
    for sub in ("LOITER", "MISSION", "RTL", "TAKEOFF"):
        assert gcs.set_mode(main=auto, sub=PX4_AUTO_SUB[sub]) == M.MAV_RESULT_ACCEPTED, sub
        hb = gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT)
        assert hb.custom_mode == px4_mode(auto, PX4_AUTO_SUB[sub]), sub
        assert hb.base_mode & M.MAV_MODE_FLAG_AUTO_ENABLED or sub == "LOITER"
    assert px4_mode(4, 4) == (4 << 16) | (4 << 24)
    assert gcs.set_mode(main=PX4_MAIN["MANUAL"]) == M.MAV_RESULT_ACCEPTED
    assert gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT).custom_mode == px4_mode(PX4_MAIN["MANUAL"])
    assert gcs.set_mode(main=auto, sub=77) == M.MAV_RESULT_DENIED  # no such AUTO sub mode
    assert gcs.set_mode(main=42) == M.MAV_RESULT_DENIED
    # SET_MODE carries the packed form
    gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_mode(4, 4)))
    assert gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT).custom_mode == px4_mode(4, 4)


@pytest.mark.parametrize("autopilot,frame", PROFILES)
def test_takeoff_mode_without_altitude_still_takes_off(autopilot, frame):
    # PX4 AUTO.TAKEOFF / ArduPlane TAKEOFF / ArduCopter guided takeoff set as a mode (no altitude given).
    sim, gcs = make_sim(autopilot, frame, world=EMPTY)
    gcs.arm()
    if autopilot == "px4":
        assert gcs.set_mode(main=PX4_MAIN["AUTO"], sub=PX4_AUTO_SUB["TAKEOFF"]) == M.MAV_RESULT_ACCEPTED
    elif frame == "plane":
        assert gcs.set_mode(number=ARDUPLANE["TAKEOFF"]) == M.MAV_RESULT_ACCEPTED
    else:
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)[0] == M.MAV_RESULT_ACCEPTED  # NaN: "default"
    v = gcs.vehicle()
    gcs.run(40.0)
    assert not v.state.on_ground and v.state.alt > 20.0  # used to sit on the runway in TAKEOFF for ever


# ---------------------------------------------------------------- commands


def test_ardupilot_arm_is_temporarily_rejected_during_its_arm_delay():
    sim, gcs = make_sim("ardupilot", "copter")
    gcs.run(1.0)
    result, extra = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any(m.get_type() == "STATUSTEXT" and "PreArm" in m.text for m in extra)
    assert not gcs.vehicle().autopilot.armed
    gcs.run(2.5)  # t = 3.5 s, past the delay
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == M.MAV_RESULT_ACCEPTED
    hb = gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE
    # disarm on the ground is fine
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)[0] == M.MAV_RESULT_ACCEPTED
    assert not gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT).base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_px4_arms_at_once():
    sim, gcs = make_sim("px4", "copter")
    gcs.run(0.1)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_disarm_in_the_air_refused_unless_forced(autopilot):
    sim, gcs = make_sim(autopilot, "copter", world=EMPTY)
    gcs.takeoff(15.0)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)[0] == M.MAV_RESULT_DENIED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1234)[0] == M.MAV_RESULT_DENIED  # wrong magic
    assert gcs.vehicle().autopilot.armed
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE)[0] == M.MAV_RESULT_ACCEPTED
    assert not gcs.vehicle().autopilot.armed


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_copter_takeoff_climbs_to_the_altitude_and_holds(autopilot):
    sim, gcs = make_sim(autopilot, "copter", world=EMPTY)
    v = gcs.vehicle()
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 20)[0] == M.MAV_RESULT_DENIED  # disarmed
    gcs.takeoff(20.0)
    x0, y0 = v.state.x, v.state.y
    msgs = gcs.run(10.0)
    assert v.state.alt == pytest.approx(20.0, abs=0.3)
    assert math.hypot(v.state.x - x0, v.state.y - y0) < 0.5
    assert any(m.text == "Takeoff complete" for m in gcs.of("STATUSTEXT"))
    hb = gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT)
    # ArduCopter hovers in GUIDED after a guided takeoff; PX4 holds in AUTO.LOITER
    assert hb.custom_mode == (ARDUCOPTER["GUIDED"] if autopilot == "ardupilot" else px4_mode(4, 3))
    if autopilot == "px4":
        assert gcs.of("EXTENDED_SYS_STATE", msgs)[-1].landed_state == M.MAV_LANDED_STATE_IN_AIR


def test_plane_takeoff_climbs_and_then_loiters_no_tighter_than_its_radius():
    sim, gcs = make_sim("px4", "plane", world=EMPTY, streams=False)
    v = gcs.vehicle()
    gcs.takeoff(25.0)
    track = []
    gcs.run(40.0, each=lambda: track.append((v.state.x, v.state.y, v.state.alt)))
    a = np.array(track)
    assert np.all(np.abs(a[:, 2] - 25.0) < 1.5)
    hold = v.autopilot.hold  # where the climb ended
    r = np.hypot(a[-750:, 0] - hold.x, a[-750:, 1] - hold.y)  # the last 15 s
    assert np.all(np.abs(r - v.params["LOITER_RAD"]) < 3.0)  # circling it, not hovering


def test_unknown_command_is_unsupported_and_counted():
    sim, gcs = make_sim("px4", "copter")
    result, extra = gcs.command(31999, 1, 2, 3)
    assert result == M.MAV_RESULT_UNSUPPORTED and extra == []
    assert gcs.vehicle().counters.commands_unsupported == 1


_junk = st.one_of(st.just(NAN), st.just(math.inf), st.just(-math.inf), st.floats(-1e9, 1e9, width=32))


_commands = st.sampled_from([M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_DO_SET_MODE,
                             M.MAV_CMD_MISSION_START, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LAND,
                             M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_DO_CHANGE_SPEED,
                             M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                             M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_GET_HOME_POSITION, 31999])


@settings(HYP_SIM, max_examples=12)
@given(profile=st.sampled_from(PROFILES), armed=st.booleans(),
       script=st.lists(st.tuples(_commands, st.lists(_junk, min_size=7, max_size=7), st.booleans()),
                       min_size=1, max_size=8))
def test_nan_and_junk_params_never_crash(profile, armed, script):
    sim, gcs = make_sim(*profile, world=EMPTY)
    if armed:
        gcs.takeoff(10.0)
    for cmd, params, use_int in script:
        if use_int:
            result, _ = gcs.command_int(cmd, 0, 0, params[6], *params[:4])
        else:
            result, _ = gcs.command(cmd, *params)
        assert result in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED,
                          M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_FAILED)
        gcs.run(0.1)  # and the vehicle keeps flying / reporting
        v = gcs.vehicle()
        assert all(math.isfinite(a) for a in (v.state.x, v.state.y, v.state.alt, v.state.yaw))
    gcs.run(1.0)
    assert gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT).type in (M.MAV_TYPE_FIXED_WING, M.MAV_TYPE_QUADROTOR)


@settings(HYP_SIM, max_examples=3)
@given(x=st.floats(-150.0, 150.0), y=st.floats(-80.0, 150.0), alt=st.floats(8.0, 40.0))
def test_command_int_reposition_flies_a_copter_to_the_point_and_stops(x, y, alt):
    sim, gcs = make_sim("ardupilot", "copter", world=EMPTY)
    v = gcs.vehicle()
    gcs.takeoff(10.0)
    lat, lon = degE7(x, y)
    assert gcs.command_int(M.MAV_CMD_DO_REPOSITION, lat, lon, alt, -1, 0, 0, NAN)[0] == M.MAV_RESULT_ACCEPTED
    dist = math.hypot(x - v.state.x, y - v.state.y)
    gcs.run(dist / v.params["SIM_SPEED"] + 20.0)
    s = v.state
    tx, ty = enu(lat, lon)
    assert math.hypot(s.x - tx, s.y - ty) < 0.2 and s.alt == pytest.approx(alt, abs=0.2)
    assert s.groundspeed < 0.05
    gcs.run(5.0)
    assert math.hypot(v.state.x - tx, v.state.y - ty) < 0.2  # it stays there
    assert not s.crashed


def test_command_int_reposition_in_amsl_frame_is_converted_to_above_home():
    # MAVSDK's goto_location sends MAV_FRAME_GLOBAL_INT with an AMSL altitude.
    sim, gcs = make_sim("px4", "copter", world=EMPTY)
    v = gcs.vehicle()
    gcs.takeoff(10.0)
    lat, lon = degE7(30.0, 40.0)
    amsl = WORLD.home[2] + 25.0
    assert gcs.command_int(M.MAV_CMD_DO_REPOSITION, lat, lon, amsl, -1, 0, 0, NAN,
                           frame=M.MAV_FRAME_GLOBAL_INT)[0] == M.MAV_RESULT_ACCEPTED
    gcs.run(30.0)
    assert v.state.alt == pytest.approx(25.0, abs=0.3)
    gpi = gcs.latest("GLOBAL_POSITION_INT")
    assert gpi.alt == pytest.approx(amsl * 1000, abs=300) and gpi.relative_alt == pytest.approx(25000, abs=300)


def test_reposition_refused_when_disarmed():
    sim, gcs = make_sim("px4", "copter")
    lat, lon = degE7(30.0, 40.0)
    assert gcs.command_int(M.MAV_CMD_DO_REPOSITION, lat, lon, 10.0)[0] == M.MAV_RESULT_DENIED


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_copter_rtl_returns_home_lands_and_disarms(autopilot):
    sim, gcs = make_sim(autopilot, "copter", world=EMPTY, streams=False, params={"RTL_ALT": 20.0})
    v = gcs.vehicle()
    gcs.takeoff(15.0)
    lat, lon = degE7(120.0, 60.0)
    gcs.command_int(M.MAV_CMD_DO_REPOSITION, lat, lon, 15.0, -1)
    gcs.run(30.0)
    assert math.hypot(v.state.x - 120, v.state.y - 60) < 1.0
    assert gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)[0] == M.MAV_RESULT_ACCEPTED
    hb = gcs.request(M.MAVLINK_MSG_ID_HEARTBEAT)
    assert hb.custom_mode == (ARDUCOPTER["RTL"] if autopilot == "ardupilot" else px4_mode(4, 5))
    gcs.run(150.0, until=lambda: not v.autopilot.armed)
    s = v.state
    assert s.on_ground and s.alt == 0.0 and not s.crashed
    assert math.hypot(s.x, s.y) < 1.5  # at home
    assert not v.autopilot.armed
    assert any("Landed" in m.text for m in gcs.of("STATUSTEXT"))
    gcs.run(2.0)
    hb = gcs.latest("HEARTBEAT")
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_STANDBY


def test_copter_land_command_lands_and_disarms_where_it_is():
    sim, gcs = make_sim("px4", "copter", world=EMPTY, streams=False)
    v = gcs.vehicle()
    gcs.takeoff(12.0)
    x0, y0 = v.state.x, v.state.y
    assert gcs.command(M.MAV_CMD_NAV_LAND)[0] == M.MAV_RESULT_ACCEPTED
    gcs.run(60.0, until=lambda: not v.autopilot.armed)
    assert v.state.on_ground and not v.autopilot.armed
    assert math.hypot(v.state.x - x0, v.state.y - y0) < 0.5


def test_plane_rtl_loiters_over_home():
    sim, gcs = make_sim("ardupilot", "plane", world=EMPTY)
    v = gcs.vehicle()
    gcs.takeoff(30.0)
    lat, lon = degE7(300.0, 300.0)
    gcs.command_int(M.MAV_CMD_DO_REPOSITION, lat, lon, 30.0, -1)
    gcs.run(40.0)
    assert gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)[0] == M.MAV_RESULT_ACCEPTED
    gcs.run(90.0)
    track = []
    gcs.run(40.0, each=lambda: track.append((v.state.x, v.state.y, v.state.alt)))
    a = np.array(track)
    d = np.hypot(a[:, 0], a[:, 1])
    radius = max(v.params["LOITER_RAD"], v.params["SIM_TURN_RAD"])
    assert np.all(np.abs(d - radius) < 10.0)
    assert np.all(np.abs(a[:, 2] - v.params["RTL_ALT"]) < 1.0)
    assert v.autopilot.armed and not v.state.on_ground


# ---------------------------------------------------------------- missions


def fly_mission(gcs: Gcs, items: list, *, start: str = "command", timeout: float = 400.0, each=None) -> list:
    v = gcs.vehicle()
    replies = gcs.upload(items)
    cur = [m for m in replies if m.get_type() == "MISSION_CURRENT"]
    assert cur and cur[-1].total == len(items) and cur[-1].seq == v.profile.first_mission_seq
    assert cur[-1].mission_state == M.MISSION_STATE_NOT_STARTED
    gcs.arm()
    if start == "command":
        result, extra = gcs.command(M.MAV_CMD_MISSION_START, 0, 0)
    elif v.profile.autopilot == "px4":
        result = gcs.set_mode(main=PX4_MAIN["AUTO"], sub=PX4_AUTO_SUB["MISSION"])
    else:
        result = gcs.set_mode(number=ARDUPLANE["AUTO"] if v.profile.frame == "plane" else ARDUCOPTER["AUTO"])
    assert result == M.MAV_RESULT_ACCEPTED
    return gcs.run(timeout, until=lambda: v.autopilot.cursor.finished, each=each)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_plane_mission_with_do_jump_reached_in_order_and_no_tighter_than_turn_radius(autopilot):
    sim, gcs = make_sim(autopilot, "plane", world=EMPTY, streams=False)
    v = gcs.vehicle()
    wps = [(0.0, 250.0), (250.0, 400.0), (0.0, 550.0), (-250.0, 400.0)]
    rows = [(M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 30.0, {"p1": 10.0})]
    rows += [(M.MAV_CMD_NAV_WAYPOINT, x, y, 30.0, {}) for x, y in wps]
    first = v.profile.first_mission_seq
    rows.append((M.MAV_CMD_DO_JUMP, 0, 0, 0, {"p1": first + 1, "p2": 1, "frame": M.MAV_FRAME_MISSION}))
    rows.append((M.MAV_CMD_NAV_WAYPOINT, 0.0, 200.0, 30.0, {}))
    items = build_mission(autopilot, rows)
    track, events = [], []
    seen = [len(gcs.log)]

    def each():
        s = v.state
        track.append((sim.t, s.x, s.y, s.airspeed, s.yaw_rate, s.on_ground))
        for _, _, m in gcs.log[seen[0]:]:
            if m.get_type() == "MISSION_ITEM_REACHED":
                events.append((m.seq, s.x, s.y))
        seen[0] = len(gcs.log)

    msgs = fly_mission(gcs, items, start="mode" if autopilot == "px4" else "command", each=each)
    assert v.autopilot.cursor.finished
    f = first
    # every nav item, in order: takeoff, the four waypoints, the four again (the jump), the last one
    assert reached_seqs(gcs, msgs) == [f, f + 1, f + 2, f + 3, f + 4, f + 1, f + 2, f + 3, f + 4, f + 6]
    # ArduPilot: item 0 is home and never flown
    assert 0 not in reached_seqs(gcs, msgs) or autopilot == "px4"
    cur = gcs.of("MISSION_CURRENT", msgs)
    assert [m.seq for m in cur][:3] == [f + 1, f + 2, f + 3]
    assert all(m.total == len(items) for m in cur)
    assert all(m.mission_state == M.MISSION_STATE_ACTIVE for m in cur[:-1])
    assert cur[-1].mission_state == M.MISSION_STATE_COMPLETE and cur[-1].seq == len(items) - 1
    # each waypoint: within the acceptance radius, or past the line through it across the leg
    targets = {f + 1 + i: wp for i, wp in enumerate(wps)} | {f + 6: (0.0, 200.0)}
    prev = None
    radius = v.params["WP_RADIUS"]
    for seq, x, y in events:
        if seq in targets:
            tx, ty = targets[seq]
            inside = math.hypot(x - tx, y - ty) <= radius + 15.0 * sim.dt
            if not inside:
                assert prev is not None
                le, ln = tx - prev[0], ty - prev[1]
                assert (x - tx) * le + (y - ty) * ln >= 0.0, (seq, x, y)
                # and it got there along the leg, not far off it
                assert abs((x - tx) * ln - (y - ty) * le) / math.hypot(le, ln) < 2 * v.params["SIM_TURN_RAD"]
            prev = (tx, ty)
        else:
            prev = (x, y)
    # turn radius: from the model's own rates and from the curvature of the true track
    a = np.array(track)
    air = a[(a[:, 5] == 0) & (a[:, 0] > a[0, 0] + 1.0)]
    r_min = v.params["SIM_TURN_RAD"]
    assert np.all(air[:, 3] / np.maximum(np.abs(air[:, 4]), 1e-12) >= r_min * (1 - 1e-6))
    p = air[::10, 1:3]  # 0.2 s apart
    a_, b_, c_ = p[:-2], p[1:-1], p[2:]
    ab, bc, ca = (np.linalg.norm(b_ - a_, axis=1), np.linalg.norm(c_ - b_, axis=1), np.linalg.norm(a_ - c_, axis=1))
    cross = np.abs((b_[:, 0] - a_[:, 0]) * (c_[:, 1] - a_[:, 1]) - (b_[:, 1] - a_[:, 1]) * (c_[:, 0] - a_[:, 0]))
    circumradius = ab * bc * ca / np.maximum(2.0 * cross, 1e-12)
    assert circumradius.min() >= r_min * 0.99
    assert circumradius.min() < r_min * 1.05  # it does use its full turn
    assert sim.counters.crashes == 0


def test_ardupilot_copter_mission_item0_is_home_set_current_and_landing():
    sim, gcs = make_sim("ardupilot", "copter", world=EMPTY, streams=False)
    v = gcs.vehicle()
    rows = [(M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 15.0, {}),
            (M.MAV_CMD_NAV_WAYPOINT, 0.0, 60.0, 15.0, {}),   # seq 2
            (M.MAV_CMD_NAV_WAYPOINT, 60.0, 60.0, 15.0, {}),  # seq 3, skipped by DO_SET_MISSION_CURRENT
            (M.MAV_CMD_NAV_WAYPOINT, 60.0, 0.0, 15.0, {}),   # seq 4
            (M.MAV_CMD_NAV_LAND, 30.0, 0.0, 0.0, {})]         # seq 5
    items = build_mission("ardupilot", rows)
    gcs.upload(items)
    # slot 0 reads back as home, whatever was uploaded there
    down = gcs.download()
    assert len(down) == len(items)
    home_lat, home_lon = int(round(WORLD.home[1] * 1e7)), int(round(WORLD.home[0] * 1e7))
    assert (down[0].x, down[0].y) == (home_lat, home_lon) and down[0].frame == M.MAV_FRAME_GLOBAL
    assert down[0].z == pytest.approx(WORLD.home[2])
    assert [(d.x, d.y) for d in down[1:]] == [(i.x, i.y) for i in items[1:]]
    gcs.arm()
    assert gcs.set_mode(number=ARDUCOPTER["AUTO"]) == M.MAV_RESULT_ACCEPTED
    gcs.run(120.0, until=lambda: reached_seqs(gcs) == [1, 2])
    assert reached_seqs(gcs) == [1, 2]
    result, extra = gcs.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 4)
    assert result == M.MAV_RESULT_ACCEPTED
    cur = [m for m in extra if m.get_type() == "MISSION_CURRENT"]
    assert cur and cur[-1].seq == 4 and cur[-1].mission_state == M.MISSION_STATE_ACTIVE
    assert gcs.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 99)[0] == M.MAV_RESULT_DENIED
    gcs.run(200.0, until=lambda: v.autopilot.cursor.finished)
    assert reached_seqs(gcs) == [1, 2, 4, 5]
    s = v.state
    lx, ly = enu(items[5].x, items[5].y)
    assert s.on_ground and not v.autopilot.armed and math.hypot(s.x - lx, s.y - ly) < 1.5
    # it never went to the skipped waypoint 3 at (60, 60)
    assert gcs.latest("MISSION_CURRENT").mission_state == M.MISSION_STATE_COMPLETE


def test_px4_mission_start_refused_without_a_mission():
    sim, gcs = make_sim("px4", "copter")
    gcs.arm()
    assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0)[0] == M.MAV_RESULT_DENIED


def test_infinite_do_jump_over_a_reached_waypoint_does_not_take_the_simulation_down():
    sim, gcs = make_sim("px4", "copter", world=EMPTY, streams=False)
    v = gcs.vehicle()
    gcs.takeoff(20.0)
    here = (v.state.x, v.state.y)
    items = [mission_item(0, M.MAV_CMD_NAV_WAYPOINT, *here, 20.0),
             mission_item(1, M.MAV_CMD_DO_JUMP, p1=0, p2=-1, frame=M.MAV_FRAME_MISSION)]
    gcs.upload(items)
    assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0)[0] == M.MAV_RESULT_ACCEPTED
    gcs.run(1.0)  # used to raise RecursionError out of Simulation.tick()
    assert not v.state.crashed and abs(v.state.alt - 20.0) < 0.5


# ---------------------------------------------------------------- crash


def _crash_copter(truth: TruthLog | None = None):
    sim, gcs = make_sim("px4", "copter", streams=False)
    sim.truth = truth
    v = gcs.vehicle()
    gcs.takeoff(10.0)
    kidney = next(o for o in WORLD.obstacles if o.name == "kidney")
    c = kidney.polygon.representative_point()
    lat, lon = degE7(c.x, c.y)
    assert gcs.command_int(M.MAV_CMD_DO_REPOSITION, lat, lon, 10.0, -1)[0] == M.MAV_RESULT_ACCEPTED
    msgs = gcs.run(60.0, until=lambda: v.state.crashed)
    return sim, gcs, v, msgs


def test_copter_flown_into_an_obstacle_crashes_and_says_nothing_about_it():
    sim, gcs, v, msgs = _crash_copter()
    s = v.state
    assert s.crashed and sim.counters.crashes == 1 and v.counters.crashes == 1
    union = WORLD.obstacle_union
    assert union.distance(Point(s.x, s.y)) < 0.5  # stopped at the obstacle
    texts = [m for m in gcs.of("STATUSTEXT") if m.severity == M.MAV_SEVERITY_EMERGENCY]
    assert len(texts) == 1
    text = texts[0].text.lower()
    for o in WORLD.obstacles:
        assert o.name.lower() not in text
    assert not any(ch.isdigit() for ch in text)  # no id, no position, no range
    where = (s.x, s.y)
    gcs.run(5.0)
    assert (v.state.x, v.state.y) == where and v.state.groundspeed == 0.0
    hb = gcs.latest("HEARTBEAT")
    assert hb.system_status == M.MAV_STATE_EMERGENCY and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    result, _ = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert result not in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE)[0] != M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 10)[0] == M.MAV_RESULT_DENIED
    gcs.run(2.0)
    assert sim.counters.crashes == 1 and not v.autopilot.armed
    # no message at all mentions an obstacle
    for _, _, m in gcs.log:
        if m.get_type() == "STATUSTEXT":
            assert not any(o.name.lower() in m.text.lower() for o in WORLD.obstacles)


# ---------------------------------------------------------------- kill


def test_killed_vehicle_goes_silent_while_the_other_keeps_talking():
    sim = Simulation(WORLD, SimConfig(vehicles=2, autopilot="px4", frame="copter", kills=((2, 5.0),)))
    seen = {1: [], 2: []}
    for _ in range(int(8.0 * sim.config.rate_hz)):
        for v, msgs in sim.tick():
            assert msgs
            seen[v.sysid].append(sim.t)
    assert max(seen[2]) < 5.0 and max(seen[2]) > 4.8
    assert max(seen[1]) > 7.9 and sum(t >= 5.0 for t in seen[1]) >= 30  # every 0.1 s at least
    assert sim.vehicles[1].silent and not sim.vehicles[0].silent


# ---------------------------------------------------------------- truth log


def test_truth_log_poses_at_10hz_hits_on_boundaries_and_crash_event():
    buf = io.StringIO()
    sim, gcs, v, _ = _crash_copter(TruthLog(buf, WORLD))
    gcs.run(0.3)  # stopped where it crashed: the last pose is the final position
    lines = [json.loads(line) for line in buf.getvalue().splitlines()]
    poses = [r for r in lines if r["type"] == "pose"]
    hits = [r for r in lines if r["type"] == "hit"]
    crashes = [r for r in lines if r["type"] == "crash"]
    ts = np.array([r["t"] for r in poses])
    assert np.allclose(np.diff(ts), 0.1) and ts[0] == pytest.approx(0.1)
    assert len(poses) == int(sim.t * 10 + 1e-9)
    last = poses[-1]
    assert (last["x"], last["y"]) == pytest.approx((v.state.x, v.state.y), abs=1e-3)
    assert hits, "the copter flew at an obstacle: its range sensor must have hit it"
    boundaries = [o.polygon.boundary for o in WORLD.obstacles]
    for h in hits:
        assert boundaries[h["obstacle"]].distance(Point(h["x"], h["y"])) < 1e-6, h
        x, y = WORLD.frame.to_enu(h["lon"], h["lat"])
        assert math.hypot(float(x) - h["x"], float(y) - h["y"]) < 1e-6
        assert 0.0 < h["range"] <= v.range_max
    assert len(crashes) == 1
    c = crashes[0]
    assert c["sysid"] == 1 and WORLD.obstacles[c["obstacle"]].name == "kidney"
    assert WORLD.obstacles[c["obstacle"]].polygon.distance(Point(c["x"], c["y"])) < 1e-3


def test_truth_log_pose_lines_per_vehicle():
    buf = io.StringIO()
    sim = Simulation(WORLD, SimConfig(vehicles=3, streams=False), TruthLog(buf, WORLD))
    for _ in range(100):
        sim.tick()
    poses = [json.loads(line) for line in buf.getvalue().splitlines() if '"pose"' in line]
    for sysid in (1, 2, 3):
        mine = [p for p in poses if p["sysid"] == sysid]
        assert len(mine) == 20  # 2 s at 10 Hz
        assert all(not p["crashed"] for p in mine)


# ---------------------------------------------------------------- params


def _param_set(gcs: Gcs, name: str, value: float):
    replies = gcs.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))
    vals = [m for m in replies if m.get_type() == "PARAM_VALUE"]
    assert len(vals) == 1 and vals[0].param_id == name
    return vals[0].param_value


@settings(HYP_SIM, max_examples=5)
@given(values=st.lists(st.one_of(st.floats(-1e4, 1e4, width=32), st.floats(0.0, 600.0, width=32),
                                 st.just(NAN), st.just(math.inf)), min_size=1, max_size=8))
def test_param_set_sim_turn_rad_changes_the_model_or_is_refused(values):
    sim, gcs = make_sim("px4", "plane", world=EMPTY)
    v = gcs.vehicle()
    current = 40.0
    for value in values:
        echo = _param_set(gcs, "SIM_TURN_RAD", value)
        if math.isfinite(value) and 5.0 <= value <= 500.0:
            current = value
        assert echo == current  # accepted, or refused with the old value
        assert v.model.params.min_turn_radius == current
        assert v.params["SIM_TURN_RAD"] == current
    got = gcs.send(M.MAVLink_param_request_read_message(1, 1, b"SIM_TURN_RAD", -1))
    assert [m.param_value for m in got] == [current]


def test_sim_turn_rad_is_flown():
    sim, gcs = make_sim("px4", "plane", world=EMPTY, streams=False)
    v = gcs.vehicle()
    assert _param_set(gcs, "SIM_TURN_RAD", 90.0) == 90.0
    gcs.takeoff(30.0)
    rates = []
    gcs.run(40.0, each=lambda: rates.append(v.state.airspeed / max(abs(v.state.yaw_rate), 1e-12)))
    assert min(rates) >= 90.0 * (1 - 1e-6) and min(rates) < 95.0  # loiter at max(LOITER_RAD, 90)


def test_plane_sim_speed_outside_the_default_envelope_is_accepted_and_flown():
    sim, gcs = make_sim("px4", "plane", world=EMPTY, streams=False)
    v = gcs.vehicle()
    assert _param_set(gcs, "SIM_SPEED", 30.0) == 30.0
    assert v.model.params.airspeed == 30.0
    gcs.takeoff(20.0)
    gcs.run(10.0)
    assert v.state.airspeed == pytest.approx(30.0)


@pytest.mark.parametrize("params, needle", [({"RNG_MAX_M": 1e308}, r"RNG_MAX_M=1e\+308 is out of range \[1, 1000\]"),
                                            ({"SIM_SPEED": NAN}, "SIM_SPEED=nan is out of range"),
                                            ({"NOPE": 3.0}, "NOPE: no such parameter")])
def test_start_values_are_held_to_what_param_set_accepts(params, needle):
    with pytest.raises(ValueError, match=needle):
        make_sim(params=params)


def test_a_start_value_in_range_is_the_parameter():
    sim, gcs = make_sim("px4", "plane", world=EMPTY, params={"SIM_SPEED": 30.0, "RNG_MAX_M": 1000.0})
    assert gcs.vehicle().params["SIM_SPEED"] == 30.0 and gcs.vehicle().model.params.airspeed == 30.0
