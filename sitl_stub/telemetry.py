"""MAVLink telemetry messages built from a simulated vehicle.

What goes out is the vehicle's *estimate* (truth plus its GPS error), never
the truth itself; the range sensor reports noisy distances only.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from .mavlink_ext import MissionCurrent, mavlink
from .profiles import Mode

if TYPE_CHECKING:
    from .vehicle import SimVehicle

M = mavlink
UINT16_MAX = 65535

# SYS_STATUS sensor bits a small autopilot with GPS and a range finder reports.
_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_SENSOR_LASER_POSITION | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | M.MAV_SYS_STATUS_AHRS)

CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)


def _ms(t: float) -> int:
    return int(t * 1000.0) & 0xFFFFFFFF


def _wrap2pi(a: float) -> float:
    return a - 2 * math.pi * math.floor(a / (2 * math.pi))


def _wrap_pi(a: float) -> float:
    return _wrap2pi(a + math.pi) - math.pi


def heartbeat(v: SimVehicle, t: float) -> M.MAVLink_message:
    ap = v.autopilot
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    if ap.mode in (Mode.AUTO, Mode.RTL, Mode.TAKEOFF, Mode.LAND):
        base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
    elif ap.mode in (Mode.GUIDED, Mode.LOITER):
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if ap.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if v.state.crashed:
        status = M.MAV_STATE_EMERGENCY
    elif ap.armed:
        status = M.MAV_STATE_ACTIVE
    else:
        status = M.MAV_STATE_STANDBY
    return M.MAVLink_heartbeat_message(v.profile.mav_type, v.profile.mav_autopilot, base,
                                       v.profile.custom_mode(ap.mode), status, 3)


def sys_status(v: SimVehicle, t: float) -> M.MAVLink_message:
    health = _SENSORS & ~M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS if v.state.crashed else _SENSORS
    battery = max(0, 100 - int(t / 60.0))  # one percent a simulated minute
    drop = int(min(10000, v.link_drop_rate * 10000))
    return M.MAVLink_sys_status_message(_SENSORS, _SENSORS, health, 250, 12400, 1500 if v.autopilot.armed else 100,
                                        battery, drop, min(v.link_errors, UINT16_MAX), 0, 0, 0, 0)


def extended_sys_state(v: SimVehicle, t: float) -> M.MAVLink_message:
    s = v.state
    if s.on_ground:
        landed = M.MAV_LANDED_STATE_ON_GROUND
    elif v.autopilot.mode is Mode.TAKEOFF:
        landed = M.MAV_LANDED_STATE_TAKEOFF
    elif v.autopilot.mode is Mode.LAND:
        landed = M.MAV_LANDED_STATE_LANDING
    else:
        landed = M.MAV_LANDED_STATE_IN_AIR
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, landed)


def gps_raw_int(v: SimVehicle, t: float) -> M.MAVLink_message:
    fix = v.gps_fix(t)
    lon, lat = v.lonlat(fix.x, fix.y)
    vel = math.hypot(fix.ve, fix.vn)
    cog = int(math.degrees(_wrap2pi(math.atan2(fix.ve, fix.vn))) * 100) % 36000 if vel > 0.2 else UINT16_MAX
    alt_mm = int((v.home_alt + fix.alt) * 1000)
    # eph/epv are HDOP/VDOP x 100; the accuracies in mm are the extension fields.
    return M.MAVLink_gps_raw_int_message(
        int(t * 1e6), M.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)), alt_mm,
        int(fix.eph_m * 100), int(fix.epv_m * 100), int(vel * 100), cog, 14,
        alt_mm, int(fix.eph_m * 1000), int(fix.epv_m * 1000), 100, 0, 0)


def global_position_int(v: SimVehicle, t: float) -> M.MAVLink_message:
    x, y, alt, ve, vn, vu = v.estimate(t)
    lon, lat = v.lonlat(x, y)
    hdg = int(math.degrees(_wrap2pi(v.yaw_estimate(t))) * 100) % 36000
    return M.MAVLink_global_position_int_message(
        _ms(t), int(round(lat * 1e7)), int(round(lon * 1e7)), int((v.home_alt + alt) * 1000), int(alt * 1000),
        int(vn * 100), int(ve * 100), int(-vu * 100), hdg)


def local_position_ned(v: SimVehicle, t: float) -> M.MAVLink_message:
    x, y, alt, ve, vn, vu = v.estimate(t)
    return M.MAVLink_local_position_ned_message(_ms(t), y, x, -alt, vn, ve, -vu)


def attitude(v: SimVehicle, t: float) -> M.MAVLink_message:
    # Body rates, as autopilots send them (their gyros'): the heading's rate turned into the body's
    # axes, with roll and pitch held (a bank's yaw rate splits between pitchspeed and yawspeed).
    s = v.state
    rate = s.yaw_rate
    sr, cr, sp, cp = math.sin(s.roll), math.cos(s.roll), math.sin(s.pitch), math.cos(s.pitch)
    return M.MAVLink_attitude_message(_ms(t), s.roll, s.pitch, _wrap_pi(v.yaw_estimate(t)),
                                      -rate * sp, rate * sr * cp, rate * cr * cp)


def vfr_hud(v: SimVehicle, t: float) -> M.MAVLink_message:
    s = v.state
    hdg = int(round(math.degrees(_wrap2pi(v.yaw_estimate(t))))) % 360
    throttle = 0 if not v.autopilot.armed or s.on_ground and s.airspeed < 0.1 else 55
    return M.MAVLink_vfr_hud_message(s.airspeed, math.hypot(s.ve, s.vn), hdg, throttle, v.home_alt + s.alt, s.vu)


def mission_current(v: SimVehicle, t: float) -> M.MAVLink_message:
    ap = v.autopilot
    total = len(ap.items)
    if total == 0:
        state = M.MISSION_STATE_NO_MISSION
    elif ap.cursor.finished:
        state = M.MISSION_STATE_COMPLETE
    elif ap.mode is Mode.AUTO:
        state = M.MISSION_STATE_ACTIVE
    elif ap.cursor.seq == v.profile.first_mission_seq:
        state = M.MISSION_STATE_NOT_STARTED
    else:
        state = M.MISSION_STATE_PAUSED
    seq = min(ap.cursor.seq, max(total - 1, 0))
    return MissionCurrent(seq, total, state, 1 if ap.mode is Mode.AUTO else 2,
                          v.mission.opaque_id(0), v.mission.opaque_id(1), v.mission.opaque_id(2))


def home_position(v: SimVehicle, t: float) -> M.MAVLink_message:
    lat, lon = v.home[1], v.home[0]
    return M.MAVLink_home_position_message(int(round(lat * 1e7)), int(round(lon * 1e7)), int(v.home_alt * 1000),
                                           0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(t * 1e6))


def autopilot_version(v: SimVehicle, t: float) -> M.MAVLink_message:
    version = (1 << 24) | (0 << 16) | (0 << 8) | 255  # 1.0.0 official
    return M.MAVLink_autopilot_version_message(CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                               0x1209, 0x5354, v.sysid)


BUILDERS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
}


def sensor_orientation(angle_deg: float) -> tuple[int, list[float]]:
    """DISTANCE_SENSOR orientation for a beam: an enum where one fits, else CUSTOM with a quaternion.

    MAV_SENSOR_ROTATION_YAW_45 .. YAW_315 are 1..7 (45 deg steps to the
    right); other yaws need MAV_SENSOR_ROTATION_CUSTOM and the quaternion
    field (rotation about body z, w first).
    """
    a = angle_deg % 360.0
    k45 = a / 45.0
    if abs(k45 - round(k45)) < 1e-9:
        return int(round(k45)) % 8, [0.0, 0.0, 0.0, 0.0]
    half = math.radians(a) / 2.0
    return M.MAV_SENSOR_ROTATION_CUSTOM, [math.cos(half), 0.0, 0.0, math.sin(half)]


def distance_sensors(v: SimVehicle, t: float, ranges: list[float]) -> list[M.MAVLink_message]:
    """One DISTANCE_SENSOR per beam; no return reads max_distance (free space)."""
    cfg = v.sensor
    max_cm = int(round(v.range_max * 100))
    min_cm = int(round(cfg.min_range_m * 100))
    sigma_cm = v.range_sigma * 100
    cov = min(254, int(round(sigma_cm * sigma_cm))) if sigma_cm > 0 else 0
    # Each beam is one exact ray: no width for a reading to lie across (common.xml's horizontal_fov is
    # "the angle where the distance measurement is valid", 0 when not known).  The beam's share of
    # the scan (22.5 degrees of 16) had been sent, and a reader that took it spread every return.
    hfov = 0.0
    out = []
    ms = _ms(t)
    for i, (angle, r) in enumerate(zip(v.beam_angles_deg, ranges)):
        cm = max_cm if not math.isfinite(r) else max(min_cm, min(max_cm - 1, int(round(r * 100))))
        orient, q = v.beam_orientation[i]
        out.append(M.MAVLink_distance_sensor_message(ms, min_cm, max_cm, cm, M.MAV_DISTANCE_SENSOR_LASER, i,
                                                     orient, cov, hfov, math.radians(1.0), q, 100))
    return out


def obstacle_distance(v: SimVehicle, t: float, ranges: list[float]) -> M.MAVLink_message:
    """72 sectors of 5 deg from the nose (MAV_FRAME_BODY_FRD); sectors no beam covers are UINT16_MAX.

    Per the message definition: max_distance + 1 means no obstacle in that
    sector, UINT16_MAX means unknown.
    """
    max_cm = int(round(v.range_max * 100))
    min_cm = int(round(v.sensor.min_range_m * 100))
    sectors = [UINT16_MAX] * 72
    for angle, r in zip(v.beam_angles_deg, ranges):
        idx = int(round((angle % 360.0) / 5.0)) % 72
        cm = max_cm + 1 if not math.isfinite(r) else max(min_cm, min(max_cm, int(round(r * 100))))
        if sectors[idx] == UINT16_MAX or cm < sectors[idx]:
            sectors[idx] = cm
    return M.MAVLink_obstacle_distance_message(int(t * 1e6), M.MAV_DISTANCE_SENSOR_LASER, sectors, 5, min_cm,
                                               max_cm, 5.0, 0.0, M.MAV_FRAME_BODY_FRD)
