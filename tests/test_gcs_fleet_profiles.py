"""Autopilot profiles: picked from the heartbeat, mode names both ways."""

from __future__ import annotations

import pytest

from gcs.fleet.profiles import (ARDUCOPTER, ARDUPLANE, ARDUROVER, ARDUSUB, PX4, UNKNOWN, UnknownMode,
                                profile_for)
from gcs.protocol.dialect import mavlink as M

AP = M.MAV_AUTOPILOT_ARDUPILOTMEGA


@pytest.mark.parametrize("autopilot, mav_type, profile", [
    (AP, M.MAV_TYPE_FIXED_WING, ARDUPLANE), (AP, M.MAV_TYPE_VTOL_QUADROTOR, ARDUPLANE),
    (AP, M.MAV_TYPE_QUADROTOR, ARDUCOPTER), (AP, M.MAV_TYPE_HELICOPTER, ARDUCOPTER),
    (AP, M.MAV_TYPE_GROUND_ROVER, ARDUROVER), (AP, M.MAV_TYPE_SURFACE_BOAT, ARDUROVER),
    (AP, M.MAV_TYPE_SUBMARINE, ARDUSUB),
    (M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_GROUND_ROVER, PX4), (M.MAV_AUTOPILOT_GENERIC, M.MAV_TYPE_SUBMARINE, UNKNOWN),
])
def test_profile_from_heartbeat(autopilot: int, mav_type: int, profile) -> None:
    assert profile_for(autopilot, mav_type) is profile


@pytest.mark.parametrize("profile, name, number", [
    # ArduPilot Rover Mode::Number
    (ARDUROVER, "MANUAL", 0), (ARDUROVER, "ACRO", 1), (ARDUROVER, "STEERING", 3), (ARDUROVER, "HOLD", 4),
    (ARDUROVER, "LOITER", 5), (ARDUROVER, "FOLLOW", 6), (ARDUROVER, "SIMPLE", 7), (ARDUROVER, "AUTO", 10),
    (ARDUROVER, "RTL", 11), (ARDUROVER, "SMART_RTL", 12), (ARDUROVER, "GUIDED", 15),
    (ARDUROVER, "INITIALISING", 16),
    # ArduSub Mode::Number
    (ARDUSUB, "STABILIZE", 0), (ARDUSUB, "ACRO", 1), (ARDUSUB, "ALT_HOLD", 2), (ARDUSUB, "AUTO", 3),
    (ARDUSUB, "GUIDED", 4), (ARDUSUB, "CIRCLE", 7), (ARDUSUB, "SURFACE", 9), (ARDUSUB, "POSHOLD", 16),
    (ARDUSUB, "MANUAL", 19),
])
def test_rover_and_sub_modes_both_ways(profile, name: int, number: int) -> None:
    assert profile.mode_params(name.lower()) == (float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number), 0.0)
    assert profile.mode_name(number) == name


def test_rover_and_sub_keep_ardupilot_habits_and_refuse_other_families_modes() -> None:
    for p in (ARDUROVER, ARDUSUB):
        assert p.mission.home_item0 and not p.streams_by_default and p.arm_retry_s > 0
    with pytest.raises(UnknownMode):
        ARDUROVER.mode_params("ALT_HOLD")  # a copter/sub mode
    with pytest.raises(UnknownMode):
        ARDUSUB.mode_params("SMART_RTL")
    assert ARDUSUB.mode_name(6) == "MODE_6"  # no RTL in Sub
