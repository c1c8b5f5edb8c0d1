"""The stub's flight logic: arming, modes, mission execution and commands.

Fed the vehicle state, the mission on board and the simulated time, it
picks one guidance command per physics step (kinematics.py flies it).  It
does no I/O; MAVLink replies are returned to the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from . import kinematics as k
from .mavlink_ext import mavlink
from .mission_server import MissionItem
from .profiles import Mode, Profile

M = mavlink
NAN = float("nan")

GLOBAL_FRAMES_REL = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
GLOBAL_FRAMES_AMSL = {M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT}
NAV_COMMANDS = {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TURNS,
                M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LAND,
                M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LOITER_TO_ALT}


@dataclass(frozen=True)
class Target:
    x: float
    y: float
    alt: float


@dataclass
class MissionCursor:
    seq: int = 0
    started_at: float | None = None  # when the current item's hold/loiter began
    prev_xy: tuple[float, float] | None = None
    reached_sent: int = -1
    finished: bool = False
    jumps_left: dict[int, int] = field(default_factory=dict)


@dataclass
class Outbox:
    """What the autopilot wants said: status texts and mission progress."""

    texts: list[tuple[int, str]] = field(default_factory=list)
    reached: list[int] = field(default_factory=list)
    current_changed: bool = False


class Autopilot:
    def __init__(self, profile: Profile, *, to_enu: Callable[[float, float], tuple[float, float]],
                 home_alt_amsl: float, param: Callable[[str], float]) -> None:
        self.profile = profile
        self.mode = Mode.MANUAL
        self.armed = False
        self.to_enu = to_enu
        self.home_alt_amsl = home_alt_amsl
        self.param = param
        self.items: tuple[MissionItem, ...] = ()
        self.cursor = MissionCursor(seq=profile.first_mission_seq)
        self.hold: Target | None = None  # LOITER / GUIDED destination
        self.takeoff_alt = 0.0
        self.speed_override: float | None = None
        self.out = Outbox()
        self.booted_at = 0.0
        self._rtl_home_reached = False

    # -- state changes -------------------------------------------------
    def say(self, severity: int, text: str) -> None:
        self.out.texts.append((severity, text))

    def set_mode(self, mode: Mode, s: k.VehicleState) -> bool:
        if s.crashed:
            return False
        if mode is Mode.LAND and self.profile.frame == "plane" and self.profile.autopilot == "ardupilot":
            return False  # ArduPlane has no LAND mode: landings are mission items
        if mode is Mode.TAKEOFF and not self.armed:
            return False
        if mode is Mode.TAKEOFF and self.takeoff_alt <= 0:
            self.takeoff_alt = self.param("RTL_ALT")  # a takeoff *mode* has no altitude of its own
        self.mode = mode
        if mode in (Mode.LOITER, Mode.GUIDED):
            self.hold = Target(s.x, s.y, max(s.alt, self.takeoff_alt if s.on_ground else s.alt))
        if mode is Mode.RTL:
            self._rtl_home_reached = False
        if mode is Mode.AUTO:
            self.cursor.started_at = None
            self.cursor.prev_xy = (s.x, s.y)
            self.cursor.finished = False
            self.out.current_changed = True
        return True

    def set_plan(self, items: tuple[MissionItem, ...]) -> None:
        """A new mission was uploaded (or cleared): restart it from the first item."""
        self.items = items
        self.cursor = MissionCursor(seq=self.profile.first_mission_seq)
        self.out.current_changed = True

    def set_current(self, seq: int, s: k.VehicleState) -> bool:
        if not 0 <= seq < max(len(self.items), 1):
            return False
        self.cursor.seq = seq
        self.cursor.started_at = None
        self.cursor.finished = False
        self.cursor.prev_xy = (s.x, s.y)
        self.out.current_changed = True
        return True

    def arm(self, arm: bool, force: bool, s: k.VehicleState, t: float) -> int:
        if arm:
            if s.crashed:
                self.say(M.MAV_SEVERITY_CRITICAL, "Arm: vehicle crashed")
                return M.MAV_RESULT_FAILED
            if t - self.booted_at < self.profile.arm_delay_s and not force:
                self.say(M.MAV_SEVERITY_CRITICAL, "PreArm: waiting for GPS lock / EKF")
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            self.armed = True
            self.say(M.MAV_SEVERITY_INFO, "Arming motors")
            return M.MAV_RESULT_ACCEPTED
        if not s.on_ground and not force:
            return M.MAV_RESULT_DENIED  # in the air: only a forced disarm (21196)
        self.armed = False
        self.say(M.MAV_SEVERITY_INFO, "Disarming motors")
        return M.MAV_RESULT_ACCEPTED

    def takeoff(self, alt: float, s: k.VehicleState) -> int:
        if not self.armed or s.crashed:
            return M.MAV_RESULT_DENIED
        if not math.isfinite(alt) or alt <= 0:
            alt = self.param("RTL_ALT")
        self.takeoff_alt = alt
        self.mode = Mode.TAKEOFF
        return M.MAV_RESULT_ACCEPTED

    def reposition(self, x: float, y: float, alt: float, s: k.VehicleState) -> int:
        if not self.armed or s.crashed:
            return M.MAV_RESULT_DENIED
        self.mode = Mode.GUIDED
        self.hold = Target(x, y, alt if math.isfinite(alt) else s.alt)
        return M.MAV_RESULT_ACCEPTED

    # -- per-step guidance ---------------------------------------------
    def item_target(self, item: MissionItem, s: k.VehicleState) -> Target:
        if item.frame in GLOBAL_FRAMES_REL or item.frame in GLOBAL_FRAMES_AMSL:
            if item.x == 0 and item.y == 0:
                x, y = s.x, s.y  # lat/lon 0,0: "here" (PX4 and ArduPilot both read it so)
            else:
                x, y = self.to_enu(item.y * 1e-7, item.x * 1e-7)
            alt = item.z - self.home_alt_amsl if item.frame in GLOBAL_FRAMES_AMSL else item.z
        else:
            x, y, alt = s.x, s.y, item.z
        if alt <= 0 and not s.on_ground:
            alt = s.alt
        return Target(x, y, alt)

    def guidance(self, s: k.VehicleState, t: float) -> object:
        if s.crashed or not self.armed:
            return k.Idle()
        mode = self.mode
        if mode is Mode.MANUAL:
            return k.Idle() if s.on_ground else k.Loiter(s.x, s.y, s.alt, self.param("LOITER_RAD"))
        if mode is Mode.TAKEOFF:
            cmd = k.Takeoff(self.takeoff_alt)
            if k.reached(s, cmd, 1.0):
                self.mode = self.profile.after_takeoff
                self.hold = Target(s.x, s.y, self.takeoff_alt)
                self.say(M.MAV_SEVERITY_INFO, "Takeoff complete")
            return cmd
        if s.on_ground and mode in (Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.LAND):
            if mode is Mode.LAND or (mode is Mode.RTL and self.profile.frame == "copter"):
                return self._land_step(s, s.x, s.y)  # touched down: disarm (was never reached)
            return k.Idle()
        if mode in (Mode.GUIDED, Mode.LOITER):
            h = self.hold or Target(s.x, s.y, s.alt)
            return self._goto_then_hold(s, h, t)
        if mode is Mode.RTL:
            home = Target(0.0, 0.0, max(self.param("RTL_ALT"), 5.0))
            if self.profile.frame == "copter" and self._rtl_home_reached:
                return self._land_step(s, 0.0, 0.0)
            cmd = k.FlyTo(home.x, home.y, home.alt, None, self._speed())
            if self._rtl_home_reached or self._reached(s, cmd, self.param("WP_RADIUS")):
                self._rtl_home_reached = True
                if self.profile.frame == "copter":
                    return self._land_step(s, 0.0, 0.0)
                return k.Loiter(home.x, home.y, home.alt, self.param("LOITER_RAD"))
            return cmd
        if mode is Mode.LAND:
            return self._land_step(s, s.x if self.hold is None else self.hold.x,
                                   s.y if self.hold is None else self.hold.y)
        return self._mission_step(s, t)

    def _reached(self, s: k.VehicleState, cmd: object, radius: float) -> bool:
        # ArduPlane also counts a waypoint as reached once the plane is past it
        # (it cannot turn around inside the radius); ArduCopter uses the radius only.
        return k.reached(s, cmd, radius, pass_line=self.profile.frame == "plane")

    def _speed(self) -> float | None:
        return self.speed_override

    def _goto_then_hold(self, s: k.VehicleState, h: Target, t: float) -> object:
        radius = self.param("LOITER_RAD")
        if self.profile.frame == "plane":
            return k.Loiter(h.x, h.y, h.alt, radius)
        cmd = k.FlyTo(h.x, h.y, h.alt, None, self._speed())
        return cmd

    def _land_step(self, s: k.VehicleState, x: float, y: float) -> object:
        if s.on_ground and s.alt <= 0.05:
            if self.armed:
                self.armed = False
                self.say(M.MAV_SEVERITY_INFO, "Landed: disarmed")
            return k.Idle()
        return k.Land(x, y)

    def _advance(self, s: k.VehicleState, reached_seq: int | None) -> None:
        if reached_seq is not None:
            self.out.reached.append(reached_seq)
        self.cursor.seq += 1
        self.cursor.started_at = None
        self.out.current_changed = True

    def _mission_step(self, s: k.VehicleState, t: float, depth: int = 0) -> object:
        c = self.cursor
        for _ in range(len(self.items) + 1):  # run through non-nav items within one step
            if c.seq >= len(self.items):
                if not c.finished:
                    c.finished = True
                    self.say(M.MAV_SEVERITY_INFO, "Mission complete: holding")
                    self.hold = Target(s.x, s.y, s.alt)
                    self.out.current_changed = True
                if s.on_ground:
                    return k.Idle()
                return self._goto_then_hold(s, self.hold or Target(s.x, s.y, s.alt), t)
            item = self.items[c.seq]
            if item.command == M.MAV_CMD_DO_JUMP:
                target, repeat = int(item.param1), int(item.param2)
                left = c.jumps_left.setdefault(c.seq, repeat)
                if (left > 0 or repeat < 0) and 0 <= target < len(self.items):
                    if repeat >= 0:
                        c.jumps_left[c.seq] = left - 1
                    c.seq = target
                    c.started_at = None
                    self.out.current_changed = True
                else:
                    self._advance(s, None)
                continue
            if item.command == M.MAV_CMD_DO_CHANGE_SPEED:
                if item.param2 > 0:
                    self.speed_override = float(item.param2)
                self._advance(s, None)
                continue
            if item.command not in NAV_COMMANDS:
                self._advance(s, None)  # DO_/CONDITION_ items the stub does not model
                continue
            return self._nav_item(item, s, t, depth)
        return k.Idle()

    def _nav_item(self, item: MissionItem, s: k.VehicleState, t: float, depth: int = 0) -> object:
        c = self.cursor
        target = self.item_target(item, s)
        cmdid = item.command
        if cmdid == M.MAV_CMD_NAV_TAKEOFF or (s.on_ground and cmdid != M.MAV_CMD_NAV_LAND):
            # On the ground any nav item starts with a climb (an implicit takeoff).
            alt = target.alt if target.alt > 0 else self.param("RTL_ALT")
            cmd = k.Takeoff(alt)
            if k.reached(s, cmd, 1.0):
                self.takeoff_alt = alt
                c.prev_xy = (s.x, s.y)
                if cmdid == M.MAV_CMD_NAV_TAKEOFF:
                    self._advance(s, item.seq)
                return k.Loiter(s.x, s.y, alt, self.param("LOITER_RAD"))
            return cmd
        if cmdid == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._advance(s, item.seq)
            self.set_mode(Mode.RTL, s)
            self.cursor.finished = self.cursor.seq >= len(self.items)
            return k.FlyTo(0.0, 0.0, self.param("RTL_ALT"), None, self._speed())
        if cmdid == M.MAV_CMD_NAV_LAND:
            fly = k.FlyTo(target.x, target.y, s.alt, c.prev_xy, self._speed())
            if c.started_at is None and not self._reached(s, fly, self.param("WP_RADIUS")):
                return fly
            if c.started_at is None:
                c.started_at = t
            step = self._land_step(s, target.x, target.y)
            if isinstance(step, k.Idle):
                self._advance(s, item.seq)
                if c.seq >= len(self.items):
                    self._mission_step(s, t, depth + 1)  # disarmed now: finish here (else never COMPLETE)
            return step
        radius = item.param2 if cmdid == M.MAV_CMD_NAV_WAYPOINT and item.param2 > 0 else self.param("WP_RADIUS")
        fly = k.FlyTo(target.x, target.y, target.alt, c.prev_xy, self._speed())
        if c.started_at is None:
            if not self._reached(s, fly, radius):
                return fly
            c.started_at = t
            if cmdid == M.MAV_CMD_NAV_WAYPOINT and item.param1 <= 0:
                c.prev_xy = (target.x, target.y)
                self._advance(s, item.seq)
                if depth < len(self.items):  # a DO_JUMP loop of reached items must not recurse for ever
                    return self._mission_step(s, t, depth + 1)
                return fly
        # Holding at the item: waypoint hold time, loiter time/turns, or forever.
        loiter_r = abs(item.param3) if cmdid != M.MAV_CMD_NAV_WAYPOINT and item.param3 else self.param("LOITER_RAD")
        hold = k.Loiter(target.x, target.y, target.alt, loiter_r, item.param3 >= 0)
        if self.profile.frame == "copter":
            hold = k.FlyTo(target.x, target.y, target.alt, None, self._speed())
        elapsed = t - c.started_at
        if cmdid == M.MAV_CMD_NAV_WAYPOINT:
            done = elapsed >= item.param1
        elif cmdid == M.MAV_CMD_NAV_LOITER_TIME:
            done = elapsed >= item.param1
        elif cmdid == M.MAV_CMD_NAV_LOITER_TURNS:
            speed = self.param("SIM_SPEED")
            r = max(loiter_r, self.param("SIM_TURN_RAD"))
            done = elapsed >= item.param1 * 2 * math.pi * r / speed
        elif cmdid == M.MAV_CMD_NAV_LOITER_TO_ALT:
            done = abs(s.alt - target.alt) < 1.0
        else:  # LOITER_UNLIM
            done = False
        if done:
            c.prev_xy = (target.x, target.y)
            self._advance(s, item.seq)
        return hold
