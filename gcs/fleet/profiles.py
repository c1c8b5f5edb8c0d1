"""Autopilot profiles: every firmware difference the fleet needs, in one place.

Picked from a vehicle's HEARTBEAT (autopilot and type), a profile answers
"how does this firmware name its modes", "how is its mission numbered",
"does it stream before being asked", "should arming be retried". The rest
of gcs asks the profile and never tests ``autopilot == 3`` itself
(DESIGN.md, skybrush-server's precedent).

Mode numbers are the firmware's own: ArduPlane and ArduCopter
``Mode::Number``; PX4 ``px4_custom_mode`` main/sub modes, which
DO_SET_MODE carries in param2/param3 (as QGroundControl and MAVSDK send).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from gcs.protocol.dialect import mavlink as M
from gcs.protocol.mission import ARDUPILOT_PROFILE, GENERIC_PROFILE, PX4_PROFILE, MissionProfile

ARDUPLANE_MODES = {"MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "FBWA": 5, "FBWB": 6, "CRUISE": 7, "AUTO": 10,
                   "RTL": 11, "LOITER": 12, "TAKEOFF": 13, "GUIDED": 15}
ARDUCOPTER_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
                    "CIRCLE": 7, "LAND": 9, "POSHOLD": 16, "BRAKE": 17}
# ArduPilot Rover (boats too) ``Mode::Number``; 5 is LOITER (holds position; a boat
# circles it), DOCK 8 and CIRCLE 9 exist since Rover 4.5.
ARDUROVER_MODES = {"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6, "SIMPLE": 7,
                   "DOCK": 8, "CIRCLE": 9, "AUTO": 10, "RTL": 11, "SMART_RTL": 12, "GUIDED": 15, "INITIALISING": 16}
# ArduSub ``Mode::Number`` (SURFTRAK since Sub 4.5).
ARDUSUB_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "CIRCLE": 7, "SURFACE": 9,
                 "POSHOLD": 16, "MANUAL": 19, "MOTOR_DETECT": 20, "SURFTRAK": 21}
# PX4: name -> (main, sub). GUIDED and LOITER both map to Hold (AUTO.LOITER),
# where PX4 flies DO_REPOSITION.
PX4_MODES = {"MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "AUTO.TAKEOFF": (4, 2),
             "AUTO.LOITER": (4, 3), "AUTO.MISSION": (4, 4), "AUTO.RTL": (4, 5), "AUTO.LAND": (4, 6),
             "ACRO": (5, 0), "OFFBOARD": (6, 0), "STABILIZED": (7, 0)}
PX4_ALIASES = {"AUTO": "AUTO.MISSION", "MISSION": "AUTO.MISSION", "RTL": "AUTO.RTL", "LOITER": "AUTO.LOITER",
               "HOLD": "AUTO.LOITER", "GUIDED": "AUTO.LOITER", "TAKEOFF": "AUTO.TAKEOFF", "LAND": "AUTO.LAND"}


class UnknownMode(ValueError):
    pass


@dataclass(frozen=True)
class AutopilotProfile:
    name: str
    mission: MissionProfile
    streams_by_default: bool
    arm_retry_s: float  # keep retrying a refused ARM this long (ArduPilot's pre-arm checks pass late)
    modes: dict[str, int | tuple[int, int]] = field(default_factory=dict)
    aliases: dict[str, str] = field(default_factory=dict)

    def mode_params(self, name: str) -> tuple[float, float, float]:
        """DO_SET_MODE param1..3 for a mode name (case-insensitive; aliases like AUTO on PX4)."""
        key = name.strip().upper()
        key = self.aliases.get(key, key)
        if key not in self.modes:
            raise UnknownMode(f"{self.name} has no mode {name!r}; modes: {', '.join(sorted(self.modes))}")
        number = self.modes[key]
        if isinstance(number, tuple):
            return float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number[0]), float(number[1])
        return float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number), 0.0

    def mode_name(self, custom_mode: int) -> str:
        for name, number in self.modes.items():
            if isinstance(number, tuple):
                main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
                if number == (main, sub) or (number[1] == 0 and number[0] == main and sub == 0):
                    return name
            elif number == custom_mode:
                return name
        return f"MODE_{custom_mode}"


UNKNOWN = AutopilotProfile("unknown", GENERIC_PROFILE, streams_by_default=True, arm_retry_s=0.0)
PX4 = AutopilotProfile("px4", PX4_PROFILE, True, 0.0, PX4_MODES, PX4_ALIASES)
ARDUPLANE = AutopilotProfile("arduplane", ARDUPILOT_PROFILE, False, 60.0, ARDUPLANE_MODES)
ARDUCOPTER = AutopilotProfile("arducopter", ARDUPILOT_PROFILE, False, 60.0, ARDUCOPTER_MODES)
# Rover and Sub share ArduPilot's mission protocol (home in item 0) and its habits:
# nothing streamed until asked, arming refused until the EKF is ready.
ARDUROVER = AutopilotProfile("ardurover", ARDUPILOT_PROFILE, False, 60.0, ARDUROVER_MODES)
ARDUSUB = AutopilotProfile("ardusub", ARDUPILOT_PROFILE, False, 60.0, ARDUSUB_MODES)

# ArduPlane flies these (QuadPlanes report a VTOL type); Rover reports a ground rover or a
# boat, Sub a submarine; everything else ArduPilot is a copter-like frame.
_FIXED_WING = {M.MAV_TYPE_FIXED_WING, M.MAV_TYPE_VTOL_DUOROTOR, M.MAV_TYPE_VTOL_QUADROTOR, M.MAV_TYPE_VTOL_TILTROTOR}
_ARDUPILOT_BY_TYPE = {**{t: ARDUPLANE for t in _FIXED_WING},
                      M.MAV_TYPE_GROUND_ROVER: ARDUROVER, M.MAV_TYPE_SURFACE_BOAT: ARDUROVER,
                      M.MAV_TYPE_SUBMARINE: ARDUSUB}


def profile_for(autopilot: int, mav_type: int) -> AutopilotProfile:
    if autopilot == M.MAV_AUTOPILOT_PX4:
        return PX4
    if autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return _ARDUPILOT_BY_TYPE.get(mav_type, ARDUCOPTER)
    return UNKNOWN
