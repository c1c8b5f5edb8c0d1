"""MAVLink -> observations: every rejection reason, units and angle conventions, time rules, reboots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.estimation.ingest import (
    AttitudeObs,
    DistanceReading,
    GlobalFix,
    IngestSettings,
    LocalFix,
    MessageIngest,
    ObstacleSectors,
    Reason,
    orientation_bearing,
    quaternion_bearing,
)
from gcs.protocol.dialect import mavlink as M

LAT, LON = 474000000, 85500000
U16 = 65535
I32 = 2**31 - 1


def gpi(ms: int = 1000, lat: int = LAT, lon: int = LON, vx: int = 100, vy: int = 0, hdg: int = 9000,
        alt: int = 440000, vz: int = 0):
    return M.MAVLink_global_position_int_message(ms, lat, lon, alt, 30000, vx, vy, vz, hdg)


def raw(us: int = 1_000_000, fix: int = M.GPS_FIX_TYPE_3D_FIX, lat: int = LAT, lon: int = LON, eph: int = 269,
        h_acc: int = 2692, vel: int = 1500, cog: int = 9000, vel_acc: int = 100, alt: int = 440000,
        epv: int = 200, v_acc: int = 2000):
    return M.MAVLink_gps_raw_int_message(us, fix, lat, lon, alt, eph, epv, vel, cog, 14, alt, h_acc, v_acc,
                                         vel_acc, 0, 0)


def att(ms: int = 1000, yaw: float = 0.3, yawspeed: float = 0.1):
    return M.MAVLink_attitude_message(ms, 0.0, 0.0, yaw, 0.0, 0.0, yawspeed)


def ds(ms: int = 1000, d: int = 5000, lo: int = 20, hi: int = 12000, orient: int = 0, q=(0.0, 0.0, 0.0, 0.0),
       cov: int = 25, sid: int = 0, quality: int = 100):
    return M.MAVLink_distance_sensor_message(ms, lo, hi, d, M.MAV_DISTANCE_SENSOR_LASER, sid, orient, cov,
                                             0.39, 0.017, list(q), quality)


def od(us: int = 1_000_000, distances=None, inc: int = 5, inc_f: float = 0.0, offset: float = 0.0,
       frame: int = M.MAV_FRAME_BODY_FRD, lo: int = 20, hi: int = 12000):
    d = [U16] * 72 if distances is None else list(distances)
    return M.MAVLink_obstacle_distance_message(us, M.MAV_DISTANCE_SENSOR_LASER, d, inc, lo, hi, inc_f, offset, frame)


def only(ing: MessageIngest, reason: Reason) -> None:
    assert ing.rejects.as_dict() == {str(reason): 1}, ing.rejects


# ---------------------------------------------------------------- positions


def test_global_position_int_units_and_heading_convention():
    o = MessageIngest().observe(gpi(vx=300, vy=-400, hdg=9000))
    assert isinstance(o, GlobalFix) and o.source == "global"
    assert (o.t, o.lat, o.lon, o.alt) == (1.0, 47.4, 8.55, 440.0)
    assert (o.vn, o.ve) == (3.0, -4.0)  # NED cm/s -> ENU m/s
    assert MessageIngest().observe(gpi(vz=-250)).vu == 2.5  # down cm/s -> up m/s
    assert o.psi == pytest.approx(0.0)  # compass 90 deg (east) = math 0
    o2 = MessageIngest().observe(gpi(hdg=U16))  # unknown heading: the position is still good
    assert isinstance(o2, GlobalFix) and math.isnan(o2.psi)
    ing = MessageIngest()
    o3 = ing.observe(gpi(hdg=36000))  # not a heading: dropped, counted, and the position still good
    assert isinstance(o3, GlobalFix) and math.isnan(o3.psi) and o3.lat == 47.4
    assert ing.counters.headings_dropped == 1 and not ing.rejects.as_dict()


@pytest.mark.parametrize("kw,reason", [
    ({"lat": I32}, Reason.UNKNOWN),
    ({"lon": I32}, Reason.UNKNOWN),
    ({"lat": 0, "lon": 0}, Reason.NO_POSITION),
    ({"lat": 900_000_001}, Reason.OUT_OF_RANGE),
    ({"lon": -1_800_000_001}, Reason.OUT_OF_RANGE),
    ({"vx": 20000}, Reason.OUT_OF_RANGE),
])
def test_global_position_int_rejections(kw, reason):
    ing = MessageIngest()
    assert ing.observe(gpi(**kw)) is None
    only(ing, reason)


def test_gps_raw_int_accuracy_fields():
    o = MessageIngest().observe(raw())
    assert isinstance(o, GlobalFix) and o.source == "gps_raw"
    assert o.h_acc_m == pytest.approx(2.692) and o.hdop == pytest.approx(2.69) and o.vel_acc_mps == pytest.approx(0.1)
    assert o.t == 1.0  # time_usec since boot
    assert o.ve == pytest.approx(15.0) and o.vn == pytest.approx(0.0, abs=1e-12)  # cog 90 deg: east
    o = MessageIngest().observe(raw(h_acc=0))  # h_acc not sent: eph (HDOP) is kept for the UERE rule
    assert math.isnan(o.h_acc_m) and o.hdop == pytest.approx(2.69)
    o = MessageIngest().observe(raw(cog=U16))  # no course: no velocity, position still used
    assert math.isnan(o.ve) and math.isnan(o.vn)
    o = MessageIngest().observe(raw())  # v_acc (mm) and epv (VDOP x 100): the altitude's accuracy
    assert o.alt == 440.0 and o.v_acc_m == pytest.approx(2.0) and o.vdop == pytest.approx(2.0)
    o = MessageIngest().observe(raw(v_acc=0, epv=U16, alt=I32))  # none of the three sent
    assert math.isnan(o.v_acc_m) and math.isnan(o.vdop) and math.isnan(o.alt)


@pytest.mark.parametrize("kw,reason", [
    ({"fix": M.GPS_FIX_TYPE_NO_FIX}, Reason.NO_FIX),
    ({"fix": M.GPS_FIX_TYPE_NO_GPS}, Reason.NO_FIX),
    ({"eph": U16, "h_acc": 0}, Reason.NO_ACCURACY),
    ({"lat": I32}, Reason.UNKNOWN),
    ({"lat": 0, "lon": 0}, Reason.NO_POSITION),
    ({"lat": -900_000_001}, Reason.OUT_OF_RANGE),
    ({"cog": 36001}, Reason.OUT_OF_RANGE),
    ({"vel": 20000}, Reason.OUT_OF_RANGE),
])
def test_gps_raw_int_rejections(kw, reason):
    ing = MessageIngest()
    assert ing.observe(raw(**kw)) is None
    only(ing, reason)


@pytest.mark.parametrize("msg", [gpi(alt=60_000_000), gpi(alt=-2_000_000), gpi(vz=-12000),  # 60 km, -2 km, 120 m/s
                                 raw(alt=90_000_000)])
def test_a_bad_altitude_or_climb_rate_is_dropped_and_counted_the_fix_kept(msg):
    ing = MessageIngest()
    o = ing.observe(msg)
    assert isinstance(o, GlobalFix) and o.lat == 47.4 and math.isnan(o.alt) and math.isnan(o.vu)
    assert ing.counters.altitudes_dropped == 1 and not ing.rejects.as_dict()


def test_a_2d_gps_fix_has_no_altitude():
    o = MessageIngest().observe(raw(fix=M.GPS_FIX_TYPE_2D_FIX))
    assert isinstance(o, GlobalFix) and math.isnan(o.alt) and o.lat == 47.4


def test_gps_raw_int_epoch_time_takes_the_vehicle_clock():
    ing = MessageIngest()
    epoch_us = 1_765_000_000_000_000
    assert ing.observe(raw(us=epoch_us)) is None
    only(ing, Reason.NO_CLOCK)
    ing.observe(gpi(ms=12_345))
    o = ing.observe(raw(us=epoch_us + 200_000))
    assert o is not None and o.t == pytest.approx(12.345)


def test_attitude_conventions_and_rejections():
    o = MessageIngest().observe(att(yaw=0.0, yawspeed=0.2))
    assert isinstance(o, AttitudeObs) and o.psi == pytest.approx(math.pi / 2) and o.rate == pytest.approx(-0.2)
    for kw, reason in (({"yaw": math.nan}, Reason.NAN), ({"yawspeed": math.inf}, Reason.NAN),
                       ({"yaw": 7.0}, Reason.OUT_OF_RANGE), ({"yawspeed": 60.0}, Reason.OUT_OF_RANGE)):
        ing = MessageIngest()
        assert ing.observe(att(**kw)) is None
        only(ing, reason)
    for field in ("roll", "pitch", "pitchspeed"):  # the heading's rate needs them too
        ing = MessageIngest()
        assert ing.observe(M.MAVLink_attitude_message(1000, *[math.nan if f == field else 0.1 for f in
                                                              ("roll", "pitch", "yaw", "rollspeed", "pitchspeed",
                                                               "yawspeed")])) is None
        only(ing, Reason.NAN)


@pytest.mark.parametrize("bank_deg", [0.0, 30.0, -45.0])
def test_attitude_body_rates_give_the_headings_rate(bank_deg: float) -> None:
    # A coordinated turn at 15 m/s: the heading turns at g tan(bank) / V, the gyro's z sees only
    # cos(bank) of it and its y the rest (ArduPilot and PX4 send body rates).  yawspeed alone was
    # 13 % short at 30 degrees.
    bank, pitch = math.radians(bank_deg), math.radians(5.0)
    turn = 9.81 * math.tan(bank) / 15.0
    p, q, r = -turn * math.sin(pitch), turn * math.sin(bank) * math.cos(pitch), turn * math.cos(bank) * math.cos(pitch)
    o = MessageIngest().observe(M.MAVLink_attitude_message(1000, bank, pitch, 0.3, p, q, r))
    assert isinstance(o, AttitudeObs) and o.rate == pytest.approx(-turn, abs=1e-12)


def test_attitude_near_vertical_keeps_the_heading_without_a_rate() -> None:
    o = MessageIngest().observe(M.MAVLink_attitude_message(1000, 0.0, math.radians(85.0), 0.3, 0.0, 0.1, 0.2))
    assert isinstance(o, AttitudeObs) and o.psi == pytest.approx(math.pi / 2 - 0.3) and math.isnan(o.rate)


def test_local_position_ned_to_enu_and_rejections():
    o = MessageIngest().observe(M.MAVLink_local_position_ned_message(500, 10.0, 20.0, -30.0, 1.0, 2.0, -0.5))
    assert isinstance(o, LocalFix) and (o.x, o.y, o.z, o.vx, o.vy, o.vz) == (20.0, 10.0, 30.0, 2.0, 1.0, 0.5)
    # vz -200: climbing at 200 m/s; z -300 km: farther up than any two altitudes within the bounds are apart
    for z, vz in ((math.nan, 0.0), (0.0, math.nan), (0.0, -200.0), (-3e5, 0.0)):
        ing = MessageIngest()
        o = ing.observe(M.MAVLink_local_position_ned_message(500, 1.0, 2.0, z, 0.0, 0.0, vz))
        assert isinstance(o, LocalFix) and (o.x, o.y) == (2.0, 1.0) and math.isnan(o.z) and math.isnan(o.vz)
        assert ing.counters.altitudes_dropped == 1 and not ing.rejects.as_dict()
    ing = MessageIngest()
    assert ing.observe(M.MAVLink_local_position_ned_message(500, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)) is None
    only(ing, Reason.NAN)
    ing = MessageIngest()
    assert ing.observe(M.MAVLink_local_position_ned_message(500, 2e6, 0.0, 0.0, 0.0, 0.0, 0.0)) is None
    only(ing, Reason.OUT_OF_RANGE)


# ---------------------------------------------------------------- time


def test_duplicate_and_out_of_order_per_stream():
    ing = MessageIngest()
    assert ing.observe(gpi(ms=1000)) is not None
    assert ing.observe(gpi(ms=1000)) is None
    only(ing, Reason.DUPLICATE)
    assert ing.observe(gpi(ms=900)) is None
    assert ing.rejects[Reason.OUT_OF_ORDER] == 1
    # another stream at an earlier time is its own business (the tracker refuses it as stale if needed)
    assert ing.observe(att(ms=950)) is not None
    # DISTANCE_SENSOR streams are per sensor id: 16 beams of one scan share a stamp
    assert all(ing.observe(ds(ms=1000, sid=i)) is not None for i in range(16))
    assert ing.observe(ds(ms=1000, sid=3)) is None and ing.rejects[Reason.DUPLICATE] == 2


def test_reboot_is_confirmed_by_a_second_message_then_everything_restarts():
    ing = MessageIngest()
    for ms in range(0, 60_001, 100):
        assert ing.observe(gpi(ms=ms)) is not None
    # one stray old frame: refused, nothing reset
    assert ing.observe(gpi(ms=3_000)) is None and ing.rejects[Reason.CLOCK_BACKWARDS] == 1
    assert ing.observe(gpi(ms=60_100)) is not None and ing.counters.reboots == 0
    # a reboot: the first message after it is refused, the next confirms and is accepted
    assert ing.observe(att(ms=200)) is None and ing.rejects[Reason.CLOCK_BACKWARDS] == 2
    o = ing.observe(gpi(ms=300))
    assert o is not None and o.t == pytest.approx(0.3) and ing.counters.reboots == 1
    assert ing.clock == pytest.approx(0.3)
    assert ing.observe(att(ms=300)) is not None  # streams restarted: not out of order


def test_a_duplicated_old_frame_is_no_reboot():
    # The candidate's own copy (a duplicating link; PX4's GPS_RAW_INT, stamped 0 until its receiver has
    # UTC, twice) had confirmed a reboot and wiped the track.
    ing = MessageIngest()
    for ms in range(60_000, 70_001, 100):
        assert ing.observe(gpi(ms=ms)) is not None
    assert ing.observe(raw(us=0)) is None and ing.observe(raw(us=0)) is None
    assert ing.observe(gpi(ms=3_000)) is None and ing.observe(gpi(ms=3_000)) is None
    assert ing.counters.reboots == 0 and ing.rejects[Reason.CLOCK_BACKWARDS] == 2
    assert ing.rejects[Reason.UNKNOWN] == 2  # a zero time_usec: no stamp
    assert ing.observe(gpi(ms=70_100)) is not None


# ---------------------------------------------------------------- DISTANCE_SENSOR


@pytest.mark.parametrize("orient,cw_deg", [(i, 45.0 * i) for i in range(8)]
                         + [(8 + i, 45.0 * i) for i in (0, 1, 2, 3, 5, 6, 7)] + [(12, 180.0)])
def test_distance_sensor_yaw_orientations(orient, cw_deg):
    o = MessageIngest().observe(ds(orient=orient))
    assert isinstance(o, DistanceReading)
    # MAVLink: YAW_45 is 45 deg to the right (clockwise); here: math, counter-clockwise from the nose
    assert math.cos(o.bearing + math.radians(cw_deg)) == pytest.approx(1.0)
    assert orientation_bearing(orient) == pytest.approx(o.bearing)


@pytest.mark.parametrize("orient", [M.MAV_SENSOR_ROTATION_PITCH_90, M.MAV_SENSOR_ROTATION_PITCH_270,
                                    M.MAV_SENSOR_ROTATION_ROLL_90_PITCH_68_YAW_293, M.MAV_SENSOR_ROTATION_PITCH_315,
                                    77])
def test_distance_sensor_tilted_or_unknown_orientation_refused(orient):
    ing = MessageIngest()
    assert ing.observe(ds(orient=orient)) is None
    only(ing, Reason.NOT_HORIZONTAL)


@pytest.mark.parametrize("cw_deg", [0.0, 22.5, 100.0, 247.5, 359.0])
def test_distance_sensor_custom_quaternion(cw_deg):
    half = math.radians(cw_deg) / 2
    q = (math.cos(half), 0.0, 0.0, math.sin(half))  # about body z (down): to the right
    o = MessageIngest().observe(ds(orient=M.MAV_SENSOR_ROTATION_CUSTOM, q=q))
    assert isinstance(o, DistanceReading)
    assert math.cos(o.bearing + math.radians(cw_deg)) == pytest.approx(1.0)
    # a non-unit quaternion is the same rotation
    assert quaternion_bearing([2 * c for c in q]) == pytest.approx(o.bearing)


def test_distance_sensor_custom_quaternion_refusals():
    for q, reason in (((0.0, 0.0, 0.0, 0.0), Reason.BAD_QUATERNION), ((math.nan, 0.0, 0.0, 1.0), Reason.BAD_QUATERNION),
                      ((math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0), Reason.NOT_HORIZONTAL)):
        ing = MessageIngest()
        assert ing.observe(ds(orient=M.MAV_SENSOR_ROTATION_CUSTOM, q=q)) is None
        only(ing, reason)


def test_distance_sensor_free_space_limits_and_covariance():
    o = MessageIngest().observe(ds(d=12000))  # at max_distance: nothing within range
    assert not o.hit and o.distance_m == 120.0
    o = MessageIngest().observe(ds(d=11999))
    assert o.hit and o.distance_m == pytest.approx(119.99) and o.sigma_m == pytest.approx(0.05)
    for cov in (0, 255):  # unknown
        assert math.isnan(MessageIngest().observe(ds(cov=cov)).sigma_m)
    for quality in (0, 2, 100):  # unknown (PX4 sends 0), poor, perfect: taken
        assert MessageIngest().observe(ds(quality=quality)).hit
    for kw, reason in (({"d": 10}, Reason.BELOW_MIN), ({"lo": 500, "hi": 500}, Reason.BAD_LIMITS),
                       ({"d": U16, "hi": U16 - 1}, Reason.UNKNOWN), ({"quality": 1}, Reason.INVALID_SIGNAL)):
        ing = MessageIngest()
        assert ing.observe(ds(**kw)) is None
        only(ing, reason)


# ---------------------------------------------------------------- OBSTACLE_DISTANCE


def test_obstacle_distance_sectors_body_frame():
    d = [U16] * 72
    d[0], d[18], d[36], d[9] = 1000, 12001, 500, 5  # nose hit, right free (max + 1), tail hit, below min
    o = MessageIngest().observe(od(distances=d))
    assert isinstance(o, ObstacleSectors) and o.body
    assert o.unknown == 68 and o.invalid == 1
    assert np.allclose(np.cos(o.bearing), np.cos([0.0, -math.pi / 2, math.pi]), atol=1e-12)
    assert np.allclose(np.sin(o.bearing), np.sin([0.0, -math.pi / 2, math.pi]), atol=1e-12)
    assert o.hit.tolist() == [True, False, True] and o.distance_m.tolist() == [10.0, 120.0, 5.0]


def test_obstacle_distance_increment_f_offset_and_north_frame():
    d = [U16] * 72
    d[2] = 3000
    # increment_f overrides increment; offset -10 deg: element 2 at -10 + 2 * 2.5 = -5 deg (5 deg left)
    o = MessageIngest().observe(od(distances=d, inc=10, inc_f=2.5, offset=-10.0))
    assert o.bearing[0] == pytest.approx(math.radians(5.0)) and o.increment == pytest.approx(math.radians(2.5))
    # north-aligned frames: bearing from east; element 2 at 10 deg clockwise from north
    for frame in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):  # the global frames differ in their altitudes only
        o = MessageIngest().observe(od(distances=d, inc=5, frame=frame))
        assert not o.body and o.bearing[0] == pytest.approx(math.pi / 2 - math.radians(10.0))
    o = MessageIngest().observe(od(distances=d, inc=5, frame=M.MAV_FRAME_BODY_OFFSET_NED))  # "same as BODY_FRD"
    assert o.body and o.bearing[0] == pytest.approx(-math.radians(10.0))


@pytest.mark.parametrize("inc", [0, 5])
def test_obstacle_distance_negative_increment_f_turns_counter_clockwise(inc: int) -> None:
    # ArduPilot's SITL lidar: increment 0, increment_f -5 from 180 degrees.  Refused as no increment
    # (inc 0), or mirrored with the uint8 increment taken instead (inc 5).
    d = [U16] * 72
    d[18] = 1000
    o = MessageIngest().observe(od(distances=d, inc=inc, inc_f=-5.0, offset=180.0))
    assert isinstance(o, ObstacleSectors) and o.increment == pytest.approx(math.radians(5.0))
    # 180 - 18 * 5 = 90 degrees clockwise: the right, math -90 degrees from the nose
    assert math.cos(o.bearing[0] + math.pi / 2) == pytest.approx(1.0)


@pytest.mark.parametrize("kw,reason", [
    ({"frame": M.MAV_FRAME_BODY_NED}, Reason.BAD_FRAME),
    ({"inc": 0, "inc_f": 0.0}, Reason.BAD_INCREMENT),
    ({"inc": 255}, Reason.BAD_INCREMENT),  # 72 sectors read, of 255 degrees each: past one turn
    ({"inc_f": 200.0}, Reason.BAD_INCREMENT),
    ({"offset": 1e30}, Reason.OUT_OF_RANGE),
    ({"inc_f": math.nan}, Reason.NAN),
    ({"offset": math.nan}, Reason.NAN),
    ({"lo": 100, "hi": 100}, Reason.BAD_LIMITS),
    ({}, Reason.NO_SECTORS),  # every sector unknown
])
def test_obstacle_distance_rejections(kw, reason):
    ing = MessageIngest()
    d = None if not kw else [1000] * 72
    assert ing.observe(od(distances=d, **kw)) is None
    only(ing, reason)


def test_unused_types_are_ignored_not_rejected():
    ing = MessageIngest()
    assert ing.observe(M.MAVLink_system_time_message(0, 1000)) is None
    assert ing.rejects.total == 0 and ing.counters.ignored == 1


def hb(armed: bool):
    mode = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, mode, 0, M.MAV_STATE_ACTIVE, 3)


def test_ranges_while_disarmed_are_refused_and_counted():
    # A crashed vehicle keeps streaming what its sensor sees from where it lies (the stub's do).
    ing = MessageIngest()
    assert ing.observe(ds(1000)) is not None  # before any heartbeat: taken
    assert ing.observe(hb(armed=False)) is None and ing.armed is False
    assert ing.observe(ds(1100)) is None and ing.observe(od(1_200_000)) is None
    assert ing.rejects.as_dict() == {"disarmed": 2}
    assert ing.observe(gpi(1300)) is not None  # positions still count
    ing.observe(hb(armed=True))
    assert ing.observe(ds(1400)) is not None
    companion = M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
    assert ing.observe(companion) is None and ing.armed is True  # not the autopilot's state
    taking = MessageIngest(IngestSettings(ranges_when_disarmed=True))
    taking.observe(hb(armed=False))
    assert taking.observe(ds(1000)) is not None


def _euler_from_name(name: str) -> tuple[float, float, float]:
    import re

    ang = {"ROLL": 0.0, "PITCH": 0.0, "YAW": 0.0}
    for axis, deg in re.findall(r"(ROLL|PITCH|YAW)_(\d+)", name):
        ang[axis] = float(deg)
    return ang["ROLL"], ang["PITCH"], ang["YAW"]


@pytest.mark.parametrize("value", [v for v in M.enums["MAV_SENSOR_ORIENTATION"] if v < M.MAV_SENSOR_ROTATION_CUSTOM])
def test_every_orientation_enum_against_scipy_rotations(value):
    """Each enum value: horizontal beams get the bearing of the rotated x axis (scipy's intrinsic
    yaw-pitch-roll, i.e. R = Rz Ry Rx as ArduPilot's rotate()), tilted ones are refused."""
    from scipy.spatial.transform import Rotation

    roll, pitch, yaw = _euler_from_name(M.enums["MAV_SENSOR_ORIENTATION"][value].name)
    fx, fy, fz = Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).apply([1.0, 0.0, 0.0])
    ing = MessageIngest()
    o = ing.observe(ds(orient=value))
    if abs(fz) > math.sin(math.radians(10.0)):
        assert o is None and ing.rejects[Reason.NOT_HORIZONTAL] == 1
    else:
        assert isinstance(o, DistanceReading)
        cw = math.atan2(fy, fx)  # FRD: y to the right, so this angle is clockwise
        assert math.cos(o.bearing + cw) == pytest.approx(1.0)
