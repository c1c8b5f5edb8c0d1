"""One simulated vehicle: flight state, autopilot, protocols and telemetry.

`SimVehicle` is still free of sockets and clocks: the simulation steps it
in simulated time, the server feeds it decoded messages with the wall
clock (the radio lives in real time, the flight in simulated time) and
sends what it returns.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import kinematics as k
from . import telemetry as tm
from .autopilot import Autopilot
from .mavlink_ext import mavlink
from .mission_server import MissionServer, MissionServerConfig, PlanChanged, Cleared
from .params import ParamTable, vehicle_param_specs
from .profiles import Mode, Profile
from .sensors import GpsModel, NoiseConfig, RangeSensorConfig
from .streams import STREAMABLE, StreamTable

M = mavlink
COMPONENT_ID = M.MAV_COMP_ID_AUTOPILOT1
FORCE_MAGIC = 21196  # ARM_DISARM param2 that forces it (ArduPilot and PX4)


def _int(value: float, default: int = 0) -> int:
    """A command parameter as an integer; NaN (MAVSDK's "unused") and junk give the default."""
    return int(value) if math.isfinite(value) and abs(value) < 2**31 else default


@dataclass(frozen=True)
class VehicleConfig:
    sysid: int
    profile: Profile
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    sensor: RangeSensorConfig = field(default_factory=RangeSensorConfig)
    streams: bool | None = None  # None: the firmware's habit
    params: dict[str, float] = field(default_factory=dict)
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y, yaw
    seed: int = 0
    mission_item_timeout_s: float = 0.25  # the vehicle's re-request interval during an upload


@dataclass
class VehicleCounters:
    received: int = 0
    sent: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    crashes: int = 0


class SimVehicle:
    def __init__(self, config: VehicleConfig, frame: object, home: tuple[float, float, float],
                 lonlat: Callable[[float, float], tuple[float, float]] | None = None) -> None:
        self.config = config
        self.sysid = config.sysid
        self.profile = config.profile
        self.frame = frame  # world.LocalFrame: to_enu / to_lonlat
        self._fast_lonlat = lonlat  # geodesy.PolynomialLonLat: the same mapping, ~100x faster
        self.home = home  # lon, lat, alt (AMSL)
        self.home_alt = float(home[2])
        self.sensor = config.sensor
        self.counters = VehicleCounters()
        self.silent = False
        self.link_errors = 0
        self.link_drop_rate = 0.0
        self.gcs: tuple[int, int] = (255, 190)  # who we answer; learnt from incoming messages

        self.params = ParamTable(vehicle_param_specs(self.profile.frame), self._param_changed, dict(config.params))
        self.state = k.VehicleState(x=config.start[0], y=config.start[1], alt=0.0, yaw=config.start[2])
        self.model: k.PlaneModel | k.CopterModel = self._make_model()
        self.wind = (0.0, 0.0)
        self._update_wind()
        self.autopilot = Autopilot(self.profile, to_enu=self._to_enu, home_alt_amsl=self.home_alt,
                                   param=self.params.__getitem__)
        self.mission = MissionServer(MissionServerConfig(flavour=self.profile.mission_flavour,
                                                         item_timeout_s=config.mission_item_timeout_s,
                                                         max_retries=max(20, int(5.0 / config.mission_item_timeout_s))),
                                     self.sysid,
                                     COMPONENT_ID, self._home_int)
        self.streams = StreamTable(self.profile.streams_by_default if config.streams is None else config.streams)

        ss = np.random.SeedSequence([config.seed, config.sysid])
        gps_seed, hdg_seed, rng_seed = ss.spawn(3)
        self._noise = config.noise
        self.gps = GpsModel(np.random.default_rng(gps_seed), config.noise)
        self._hdg_rng = np.random.default_rng(hdg_seed)
        self.range_rng = np.random.default_rng(rng_seed)
        self._fix: object | None = None
        self._fix_t = -1.0
        self._hdg_t = -1.0
        self._hdg_err = 0.0
        self._ll_cache: tuple[float, float, float, float] = (math.nan, math.nan, 0.0, 0.0)

        self.beam_angles_deg = [float(a) for a in np.degrees(self.sensor.beam_angles())]
        self.beam_orientation = [tm.sensor_orientation(a) for a in self.beam_angles_deg]
        self.last_ranges: list[float] | None = None
        self._next_scan = 0.0
        self.pending: list[M.MAVLink_message] = []  # said outside a request (status texts, progress)

    # -- parameters ---------------------------------------------------------
    def _make_model(self) -> k.PlaneModel | k.CopterModel:
        p = self.params
        if self.profile.frame == "plane":
            base, spd = k.PlaneParams(), p["SIM_SPEED"]
            return k.PlaneModel(dataclasses.replace(  # widen the envelope to any accepted SIM_SPEED
                base, airspeed=spd, min_turn_radius=p["SIM_TURN_RAD"], max_climb=p["SIM_CLIMB_MAX"],
                min_airspeed=min(base.min_airspeed, spd), max_airspeed=max(base.max_airspeed, spd)))
        return k.CopterModel(dataclasses.replace(
            k.CopterParams(), max_speed=p["SIM_SPEED"], max_accel=p["SIM_ACCEL_MAX"], max_climb=p["SIM_CLIMB_MAX"]))

    def _update_wind(self) -> None:
        spd, frm = self.params["SIM_WIND_SPD"], math.radians(self.params["SIM_WIND_DIR"])
        # Wind "from" a direction blows towards the opposite one.
        self.wind = (-spd * math.sin(frm), -spd * math.cos(frm))

    def _param_changed(self, name: str, value: float) -> None:
        if name.startswith("SIM_"):
            if hasattr(self, "model"):
                self.model = self._make_model()
                self._update_wind()

    @property
    def range_max(self) -> float:
        return min(self.params["RNG_MAX_M"], self.sensor.max_range_m) if self.sensor.max_range_m else \
            self.params["RNG_MAX_M"]

    @property
    def range_sigma(self) -> float:
        return self.params["RNG_SIGMA_M"] if self._noise.range_sigma_m > 0 else 0.0

    # -- frames ---------------------------------------------------------------
    def _to_enu(self, lon: float, lat: float) -> tuple[float, float]:
        x, y = self.frame.to_enu(lon, lat)
        return float(x), float(y)

    def lonlat(self, x: float, y: float) -> tuple[float, float]:
        cx, cy, lon, lat = self._ll_cache
        if cx == x and cy == y:
            return lon, lat
        if self._fast_lonlat is not None:
            lon, lat = self._fast_lonlat(x, y)
        else:
            lon_a, lat_a = self.frame.to_lonlat(x, y)
            lon, lat = float(lon_a), float(lat_a)
        self._ll_cache = (x, y, lon, lat)
        return lon, lat

    def _home_int(self) -> tuple[int, int, float]:
        return int(round(self.home[1] * 1e7)), int(round(self.home[0] * 1e7)), self.home_alt

    # -- estimates (what the autopilot believes and reports) -------------------
    def gps_fix(self, t: float) -> object:
        if self._fix is None or t != self._fix_t:
            self._fix = self.gps.sample(self.state, t)
            self._fix_t = t
        return self._fix

    def estimate(self, t: float) -> tuple[float, float, float, float, float, float]:
        """Position the autopilot reports: truth plus the GPS bias its EKF cannot see.

        The on-board filter removes most of the white GPS noise but not the
        slowly drifting bias, as a real EKF does.
        """
        s = self.state
        fix = self.gps_fix(t)  # not the last GPS_RAW_INT's fix: unstreamed, that froze the bias (truth out)
        bx, by = fix.bias[0], fix.bias[1]
        return s.x + bx, s.y + by, s.alt, s.ve, s.vn, s.vu

    def yaw_estimate(self, t: float) -> float:
        if t != self._hdg_t:
            sigma = math.radians(self.params["HDG_SIGMA_DEG"]) if self._noise.heading_sigma_deg > 0 else 0.0
            self._hdg_err = float(self._hdg_rng.normal(0.0, sigma)) if sigma > 0 else 0.0
            self._hdg_t = t
        return self.state.yaw + self._hdg_err

    # -- simulation -------------------------------------------------------------
    def step(self, t: float, dt: float) -> None:
        s = self.state
        if s.crashed:
            return
        cmd = self.autopilot.guidance(s, t)
        self.model.step(s, cmd, dt, self.wind)
        if s.crashed:  # the model flew it into the ground: report it like any other crash
            s.crashed = False
            self.crash(t, "Crash: ground impact, vehicle down")
        self._collect_autopilot_output(t)

    def crash(self, t: float, text: str = "Crash: collision detected, vehicle down") -> None:
        s = self.state
        if s.crashed:
            return
        s.crashed = True
        s.ve = s.vn = s.vu = 0.0
        s.airspeed = 0.0
        self.counters.crashes += 1
        self.autopilot.armed = False
        self.autopilot.say(M.MAV_SEVERITY_EMERGENCY, text)
        self._collect_autopilot_output(t)

    def _collect_autopilot_output(self, t: float) -> None:
        out = self.autopilot.out
        if not (out.texts or out.reached or out.current_changed):
            return
        for severity, text in out.texts:
            self.pending.append(M.MAVLink_statustext_message(severity, text.encode()[:50]))
        for seq in out.reached:
            self.pending.append(M.MAVLink_mission_item_reached_message(seq))
        if out.current_changed:
            self.pending.append(tm.mission_current(self, t))
        out.texts.clear()
        out.reached.clear()
        out.current_changed = False

    def scan_due(self, t: float) -> bool:
        interval = self.streams.interval(M.MAVLINK_MSG_ID_DISTANCE_SENSOR)
        od = self.streams.interval(M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE)
        rate_interval = min(i for i in (interval, od, 1.0 / self.sensor.scan_hz) if i is not None)
        if t + 1e-9 < self._next_scan:
            return False
        self._next_scan = max(self._next_scan + rate_interval, t)
        return True

    def telemetry(self, t: float) -> list[M.MAVLink_message]:
        """Messages due now from the stream table (range messages come from scans)."""
        out = []
        for msg_id in self.streams.due(t):
            if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR:
                if self.last_ranges is not None:
                    out.extend(tm.distance_sensors(self, t, self.last_ranges))
            elif msg_id == M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE:
                if self.last_ranges is not None:
                    out.append(tm.obstacle_distance(self, t, self.last_ranges))
            else:
                out.append(tm.BUILDERS[msg_id](self, t))
        if self.pending:
            out.extend(self.pending)
            self.pending.clear()
        return out

    # -- incoming -------------------------------------------------------------
    def handle(self, msg: M.MAVLink_message, now: float, t: float) -> list[M.MAVLink_message]:
        """A decoded message addressed to us (or broadcast); ``now`` is the link clock, ``t`` sim time."""
        self.counters.received += 1
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src[0] == self.sysid:
            return []
        if kind == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS:
                self.gcs = src
            return []
        out = self.mission.handle(msg, now)
        self._mission_events(t)
        if kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            out += self.params.handle(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self.gcs = src
            out += self._command(msg, t)
        elif kind == "SET_MODE":
            mode = self.profile.mode_from_custom(msg.custom_mode)
            if mode is not None:
                self.autopilot.set_mode(mode, self.state)
        elif kind == "MISSION_SET_CURRENT":
            self.autopilot.set_current(msg.seq, self.state)
        elif kind == "REQUEST_DATA_STREAM":
            self.streams.request_data_stream(msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop), t)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            out.append(M.MAVLink_timesync_message(int(t * 1e9), msg.ts1))
        self._collect_autopilot_output(t)
        if self.pending:
            out += self.pending
            self.pending.clear()
        return out

    def poll(self, now: float, t: float) -> list[M.MAVLink_message]:
        out = self.mission.poll(now)
        self._mission_events(t)
        return out

    def _mission_events(self, t: float) -> None:
        for ev in self.mission.drain_events():
            if isinstance(ev, (PlanChanged, Cleared)) and ev.mission_type == M.MAV_MISSION_TYPE_MISSION:
                self.autopilot.set_plan(self.mission.items(0))

    def _command(self, msg: M.MAVLink_message, t: float) -> list[M.MAVLink_message]:
        self.counters.commands += 1
        cmd = msg.command
        is_int = msg.get_type() == "COMMAND_INT"
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if is_int:
            lat = msg.x * 1e-7 if msg.x else math.nan
            lon = msg.y * 1e-7 if msg.y else math.nan
            alt = float(msg.z)
            if msg.frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
                alt -= self.home_alt  # AMSL (MAVSDK's goto_location) -> above home, as both firmwares do
        else:
            lat, lon, alt = msg.param5, msg.param6, msg.param7
        s, ap = self.state, self.autopilot
        extra: list[M.MAVLink_message] = []
        result = M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result = ap.arm(p[0] > 0.5, _int(p[1]) == FORCE_MAGIC, s, t)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            result = ap.takeoff(alt, s)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if _int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                sub = _int(p[2]) if self.profile.autopilot == "px4" else None
                mode = self.profile.mode_from_custom(_int(p[1]), sub)
            else:
                mode = None
            result = M.MAV_RESULT_ACCEPTED if mode is not None and ap.set_mode(mode, s) else M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_MISSION_START:
            if not ap.items:
                result = M.MAV_RESULT_DENIED
            else:
                first = _int(p[0])
                if first > 0:
                    ap.set_current(first, s)
                ap.set_mode(Mode.AUTO, s)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = M.MAV_RESULT_ACCEPTED if ap.set_mode(Mode.RTL, s) else M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = M.MAV_RESULT_ACCEPTED if ap.set_mode(Mode.LAND, s) else M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            result = M.MAV_RESULT_ACCEPTED if ap.set_mode(Mode.LOITER, s) else M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_DO_REPOSITION:
            if math.isfinite(lat) and math.isfinite(lon) and not (lat == 0 and lon == 0):
                x, y = self._to_enu(lon, lat)
            else:
                x, y = s.x, s.y
            result = ap.reposition(x, y, alt, s)
            if math.isfinite(p[0]) and p[0] > 0:
                ap.speed_override = float(p[0])
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and p[1] > 0:
                ap.speed_override = float(p[1])
            else:
                result = M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = _int(p[0], -1)
            ok = seq < 0 or ap.set_current(seq, s)  # -1: keep the item (only reset)
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = self.streams.set_interval_us(_int(p[0], -1), p[1], t)
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED
        elif cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_GET_HOME_POSITION):
            msg_id = {M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                      M.MAV_CMD_GET_HOME_POSITION: M.MAVLINK_MSG_ID_HOME_POSITION}.get(cmd, _int(p[0], -1))
            if msg_id in tm.BUILDERS:
                extra.append(tm.BUILDERS[msg_id](self, t))
            elif msg_id in STREAMABLE and self.last_ranges is not None:
                if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR:
                    extra.extend(tm.distance_sensors(self, t, self.last_ranges))
                else:
                    extra.append(tm.obstacle_distance(self, t, self.last_ranges))
            else:
                result = M.MAV_RESULT_UNSUPPORTED if msg_id not in STREAMABLE else M.MAV_RESULT_TEMPORARILY_REJECTED
        else:
            result = M.MAV_RESULT_UNSUPPORTED
            self.counters.commands_unsupported += 1
        ack = M.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        # The ACK first, then what the command asked for (REQUEST_MESSAGE's spec order).
        return [ack, *extra]
