"""Firmware habits the stub copies: every ArduPilot/PX4 difference in one place.

The rest of the stub asks the profile ("what number is AUTO", "which request
message do I send for mission items") and never tests the autopilot family
itself.  Mode numbers are the firmware's own: ArduPlane ``Mode::Number``,
ArduCopter ``Mode::Number``, PX4 ``px4_custom_mode`` (main mode in bits
16-23, sub mode in bits 24-31).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Literal

from .mavlink_ext import mavlink

Autopilot = Literal["ardupilot", "px4"]
Frame = Literal["plane", "copter"]


class Mode(enum.Enum):
    """What the stub's autopilot does; the firmware's names map onto these."""

    MANUAL = "MANUAL"  # on the ground, nothing commanded (boot mode)
    TAKEOFF = "TAKEOFF"
    AUTO = "AUTO"  # fly the mission
    GUIDED = "GUIDED"  # fly to a commanded point and hold there
    LOITER = "LOITER"  # hold the current position
    RTL = "RTL"
    LAND = "LAND"


_ARDUPLANE = {
    Mode.MANUAL: 0, Mode.AUTO: 10, Mode.RTL: 11, Mode.LOITER: 12,
    Mode.TAKEOFF: 13, Mode.GUIDED: 15,
}
_ARDUPLANE_ALIASES = {1: Mode.LOITER, 2: Mode.MANUAL, 5: Mode.MANUAL, 6: Mode.MANUAL}  # CIRCLE, STABILIZE, FBWA, FBWB
_ARDUCOPTER = {
    Mode.MANUAL: 0, Mode.AUTO: 3, Mode.GUIDED: 4, Mode.LOITER: 5,
    Mode.RTL: 6, Mode.LAND: 9,
}
# ArduCopter takes off in GUIDED (NAV_TAKEOFF needs GUIDED there).
_ARDUCOPTER_ALIASES = {2: Mode.LOITER, 16: Mode.LOITER, 17: Mode.LOITER}  # ALT_HOLD, POSHOLD, BRAKE

_PX4_MAIN_MANUAL, _PX4_MAIN_POSCTL, _PX4_MAIN_AUTO = 1, 3, 4
_PX4_SUB = {Mode.TAKEOFF: 2, Mode.LOITER: 3, Mode.AUTO: 4, Mode.RTL: 5, Mode.LAND: 6}


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class Profile:
    autopilot: Autopilot
    frame: Frame

    # -- identity ---------------------------------------------------------
    @property
    def mav_type(self) -> int:
        return mavlink.MAV_TYPE_FIXED_WING if self.frame == "plane" else mavlink.MAV_TYPE_QUADROTOR

    @property
    def mav_autopilot(self) -> int:
        return mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA if self.autopilot == "ardupilot" else mavlink.MAV_AUTOPILOT_PX4

    # -- habits -------------------------------------------------------------
    @property
    def streams_by_default(self) -> bool:
        """ArduPilot streams nothing but HEARTBEAT until a GCS asks (SRx_ params are 0 on SITL)."""
        return self.autopilot == "px4"

    @property
    def mission_flavour(self) -> Autopilot:
        return self.autopilot

    @property
    def first_mission_seq(self) -> int:
        """ArduPilot keeps home in item 0; the flown mission starts at 1."""
        return 1 if self.autopilot == "ardupilot" else 0

    @property
    def arm_delay_s(self) -> float:
        """ArduPilot refuses to arm until its EKF uses GPS; SITL takes a while after boot."""
        return 3.0 if self.autopilot == "ardupilot" else 0.0

    @property
    def after_takeoff(self) -> Mode:
        # ArduCopter hovers in GUIDED after a guided takeoff; the others hold (loiter).
        if self.autopilot == "ardupilot" and self.frame == "copter":
            return Mode.GUIDED
        return Mode.LOITER

    # -- modes --------------------------------------------------------------
    def custom_mode(self, mode: Mode) -> int:
        if self.autopilot == "px4":
            if mode is Mode.MANUAL:
                return _px4(_PX4_MAIN_MANUAL)
            if mode is Mode.GUIDED:
                # PX4 has no GUIDED: a reposition is flown in Hold (AUTO.LOITER).
                return _px4(_PX4_MAIN_AUTO, _PX4_SUB[Mode.LOITER])
            return _px4(_PX4_MAIN_AUTO, _PX4_SUB[mode])
        table = _ARDUPLANE if self.frame == "plane" else _ARDUCOPTER
        if mode in table:
            return table[mode]
        if mode is Mode.TAKEOFF:  # copter: guided takeoff
            return _ARDUCOPTER[Mode.GUIDED]
        if mode is Mode.LAND:  # plane: no LAND mode; a landing is flown in AUTO
            return _ARDUPLANE[Mode.AUTO]
        raise KeyError(mode)

    def mode_from_custom(self, custom_mode: int, sub_mode: int | None = None) -> Mode | None:
        """Decode a DO_SET_MODE / SET_MODE request; None if the firmware has no such mode.

        For PX4, DO_SET_MODE carries main and sub mode in param2 and param3
        (MAVSDK and QGC send it that way); SET_MODE carries the packed form.
        """
        if self.autopilot == "px4":
            if sub_mode is None:
                main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            else:
                main, sub = custom_mode, sub_mode
            if main in (_PX4_MAIN_MANUAL, 2, _PX4_MAIN_POSCTL, 5, 7):  # MANUAL ALTCTL POSCTL ACRO STABILIZED
                return Mode.LOITER if main == _PX4_MAIN_POSCTL else Mode.MANUAL
            if main == _PX4_MAIN_AUTO:
                for mode, number in _PX4_SUB.items():
                    if number == sub:
                        return mode
                return None
            return None
        table = _ARDUPLANE if self.frame == "plane" else _ARDUCOPTER
        aliases = _ARDUPLANE_ALIASES if self.frame == "plane" else _ARDUCOPTER_ALIASES
        for mode, number in table.items():
            if number == custom_mode:
                return mode
        return aliases.get(custom_mode)

    def mode_name(self, mode: Mode) -> str:
        if self.autopilot == "px4":
            return {Mode.MANUAL: "MANUAL", Mode.TAKEOFF: "AUTO.TAKEOFF", Mode.AUTO: "AUTO.MISSION",
                    Mode.GUIDED: "AUTO.LOITER", Mode.LOITER: "AUTO.LOITER", Mode.RTL: "AUTO.RTL",
                    Mode.LAND: "AUTO.LAND"}[mode]
        if self.frame == "copter" and mode is Mode.TAKEOFF:
            return "GUIDED"
        if self.frame == "plane" and mode is Mode.LAND:
            return "AUTO"
        return mode.value
