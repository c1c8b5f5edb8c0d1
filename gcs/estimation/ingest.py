"""MAVLink messages -> validated, typed observations in the vehicle's own time (a pure module).

One `MessageIngest` per vehicle (one clock: the autopilot component's).
`observe(msg)` returns an observation or None; a refused message is
counted by reason in `rejects` and never reaches the filter.  Units are
converted here, once: degrees E7 -> degrees, cm -> m, cdeg -> rad, NED ->
ENU, and every heading and bearing to a MATH angle (radians counter-
clockwise from east, or from the nose for body-frame bearings), the
convention of `gcs.geometry.dubins`.  MAVLink's own angles are compass
angles (clockwise from north / from the nose).

Time (DESIGN.md: the pure layers use the vehicle's message time):

* ``time_boot_ms`` messages give ``t = ms / 1000``.
* ``time_usec`` messages (GPS_RAW_INT, OBSTACLE_DISTANCE) may carry UNIX
  epoch or time since boot (common.xml: "the receiving end can infer
  timestamp format by checking for the magnitude of the number").  Below
  `IngestSettings.boot_time_max_s` it is boot time; above, it is epoch
  time and the message is stamped with the vehicle's clock (the latest
  boot time seen), since the two clocks cannot be aligned otherwise.

Order, per *stream* (message type, and sensor id for DISTANCE_SENSOR): a
stamp equal to the stream's last is a duplicate (link duplication, or a
re-sent frame), an earlier one is out of order (reordering).  The filter
does not go back either, so the tracker refuses a measurement older than
the filter's state as "stale" (range messages may be up to
`EkfSettings.history_s` late).

Reboot: ``time_boot_ms`` far behind the vehicle's clock (more than
`reboot_backstep_s`) is either a stray old frame or a rebooted vehicle.
The first such message is refused ("clock_backwards") and remembered; a
second one that continues it (within `reboot_confirm_s` after it) confirms
the reboot: every stream and the clock are reset (`reboots` counts it, the
tracker resets the filter) and the message is accepted.  So a reboot costs
one message, and a single replayed frame cannot wipe a track.  (The
``time_boot_ms`` wrap after 49.7 days is not handled.)

Armed state: the autopilot's HEARTBEAT armed flag is followed (not a
companion's or a gimbal's: MAV_AUTOPILOT_INVALID), and while the vehicle
says it is disarmed its range messages are refused ("disarmed", unless
`IngestSettings.ranges_when_disarmed`).  A disarmed vehicle is on the
ground before take-off, or down: a crashed one keeps streaming what its
sensor sees from where it lies, and in the demo's flights a plane down at
a hall's corner sent thousands of returns and rays from inside it.  Until
the first heartbeat, ranges are taken.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

# enum values straight from pymavlink: gcs.protocol sits below this layer (DESIGN.md, "Layers")
from pymavlink.dialects.v20 import ardupilotmega as M

__all__ = [
    "AttitudeObs",
    "DistanceReading",
    "GlobalFix",
    "HomeFix",
    "IngestSettings",
    "LocalFix",
    "MessageIngest",
    "Observation",
    "ObstacleSectors",
    "Reason",
    "RejectCounts",
    "orientation_bearing",
    "quaternion_bearing",
]

F64 = NDArray[np.float64]
INT32_MAX = 2**31 - 1
UINT16_MAX = 65535
TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi


MAX_BODY_RATE = 50.0  # rad/s: beyond any airframe's gyro range
MIN_COS_PITCH = math.cos(math.radians(75.0))  # steeper, the Euler yaw rate is not a heading's rate


class Reason(StrEnum):
    """Why a message was refused (the keys of `RejectCounts`)."""

    DUPLICATE = "duplicate"  # a stream's time stamp again, in another frame
    COPY = "copy"  # the same frame again (its CRC too): one vehicle heard on two links, a duplicating radio
    OUT_OF_ORDER = "out_of_order"
    STALE = "stale"  # older than the filter's state (set by the tracker)
    CLOCK_BACKWARDS = "clock_backwards"  # far behind the clock: a stray old frame or the first after a reboot
    NO_CLOCK = "no_clock"  # epoch-stamped before any boot-time message
    NAN = "nan"
    UNKNOWN = "unknown_value"  # INT32_MAX / UINT16_MAX "unknown" sentinels where the value is needed
    OUT_OF_RANGE = "out_of_range"
    NO_POSITION = "no_position"  # lat = lon = 0: what autopilots send before a fix
    NO_FIX = "no_fix"
    NO_ACCURACY = "no_accuracy"  # GPS_RAW_INT with neither h_acc nor eph
    BAD_LIMITS = "bad_limits"  # min_distance >= max_distance
    BELOW_MIN = "below_min_distance"
    INVALID_SIGNAL = "invalid_signal"  # DISTANCE_SENSOR signal_quality 1
    NOT_HORIZONTAL = "orientation_not_horizontal"
    BAD_QUATERNION = "bad_quaternion"
    BAD_FRAME = "unsupported_frame"
    BAD_INCREMENT = "bad_increment"
    NO_POSE = "no_pose"  # range message before the vehicle has a position and heading (set by the tracker)
    NO_SECTORS = "no_valid_sectors"
    DISARMED = "disarmed"  # a range message while the vehicle's heartbeat says disarmed


class RejectCounts(Mapping[str, int]):
    """Refused messages by `Reason` (a read-only mapping; missing reasons read 0)."""

    __slots__ = ("_c",)

    def __init__(self) -> None:
        self._c: dict[str, int] = {}

    def add(self, reason: Reason | str, n: int = 1) -> None:
        key = str(reason)
        self._c[key] = self._c.get(key, 0) + n

    def __getitem__(self, key: str) -> int:
        return self._c.get(str(key), 0)

    def __iter__(self) -> Iterator[str]:
        return iter(self._c)

    def __len__(self) -> int:
        return len(self._c)

    def __contains__(self, key: object) -> bool:
        return str(key) in self._c

    @property
    def total(self) -> int:
        return sum(self._c.values())

    def as_dict(self) -> dict[str, int]:
        return dict(sorted(self._c.items()))

    def __repr__(self) -> str:
        return f"RejectCounts({self.as_dict()})"


@dataclass(frozen=True, slots=True)
class IngestSettings:
    #: a boot-time clock this far behind the vehicle's clock is a reboot (or a stray frame), s
    reboot_backstep_s: float = 5.0
    #: the second message after the step must follow the first within this, s
    reboot_confirm_s: float = 5.0
    #: time_usec below this is time since boot (11.6 days), above it UNIX epoch
    boot_time_max_s: float = 1e6
    #: horizontal speeds beyond this are refused as out of range (no small UAV does 150 m/s)
    max_speed_mps: float = 150.0
    #: LOCAL_POSITION_NED beyond this from its origin is out of range, m
    max_local_m: float = 1e6
    #: altitudes (MSL) outside these, and climb rates beyond the last, are dropped as out of range
    #: (below the Dead Sea's shore; above any balloon; no small UAV climbs at 100 m/s), m and m/s
    min_alt_m: float = -500.0
    max_alt_m: float = 50_000.0
    max_climb_mps: float = 100.0
    #: a range beam tilted more than this from the horizontal is not used by the 2-D map, deg
    max_beam_tilt_deg: float = 10.0
    #: take range messages while the heartbeat says disarmed (on the ground, or crashed)
    ranges_when_disarmed: bool = False


# ---------------------------------------------------------------- observations


@dataclass(frozen=True, slots=True)
class GlobalFix:
    """A geodetic fix: GLOBAL_POSITION_INT (``source="global"``) or GPS_RAW_INT (``"gps_raw"``).

    ``h_acc_m``: the receiver's claimed 1-sigma horizontal accuracy (GPS_RAW_INT h_acc, or HDOP times
    the UERE when only eph is sent: ``hdop`` holds it then); NaN for GLOBAL_POSITION_INT.  ``v_acc_m``
    and ``vdop`` (epv / 100) the same for ``alt`` (MSL, m; NaN if unknown).  ``ve``, ``vn``, ``vu``:
    m/s, NaN if unknown.  ``psi``: heading (math rad) from GLOBAL_POSITION_INT.hdg, NaN if unknown.
    """

    t: float
    lat: float
    lon: float
    alt: float
    ve: float
    vn: float
    source: str
    h_acc_m: float = math.nan
    hdop: float = math.nan
    vel_acc_mps: float = math.nan
    psi: float = math.nan
    vu: float = math.nan
    v_acc_m: float = math.nan
    vdop: float = math.nan


@dataclass(frozen=True, slots=True)
class LocalFix:
    """LOCAL_POSITION_NED as ENU: x east, y north, z up (m) and velocities (m/s)."""

    t: float
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float = math.nan


@dataclass(frozen=True, slots=True)
class AttitudeObs:
    """ATTITUDE: heading ``psi`` (math rad) and yaw rate (math rad/s, counter-clockwise positive)."""

    t: float
    psi: float
    rate: float


@dataclass(frozen=True, slots=True)
class HomeFix:
    t: float
    lat: float
    lon: float
    alt: float


@dataclass(frozen=True, slots=True)
class OriginFix:
    """GPS_GLOBAL_ORIGIN: where the vehicle's LOCAL_POSITION_NED has its (0, 0, 0)."""

    t: float
    lat: float
    lon: float
    alt: float


@dataclass(frozen=True, slots=True)
class DistanceReading:
    """One DISTANCE_SENSOR return.

    ``bearing``: beam direction relative to the nose, math rad (counter-clockwise; a beam 45 deg to the
    right is -pi/4).  ``hit`` False means free space up to ``distance_m`` (= max_distance).
    ``sigma_m``: from the covariance field, NaN if unknown.  ``fov``: horizontal_fov, rad (0 unknown).
    """

    t: float
    sensor_id: int
    bearing: float
    distance_m: float
    hit: bool
    min_m: float
    max_m: float
    sigma_m: float
    fov: float


@dataclass(frozen=True, slots=True)
class ObstacleSectors:
    """The usable sectors of one OBSTACLE_DISTANCE (unknown and invalid ones dropped).

    ``bearing`` (k,) math rad, relative to the nose when ``body`` else to east (a north-aligned frame);
    ``distance_m`` (k,), ``hit`` (k,) (False: free space, distance = max_distance); ``increment`` rad.
    """

    t: float
    bearing: F64
    distance_m: F64
    hit: NDArray[np.bool_]
    body: bool
    increment: float
    max_m: float
    unknown: int
    invalid: int


Observation = GlobalFix | LocalFix | AttitudeObs | HomeFix | OriginFix | DistanceReading | ObstacleSectors


# ---------------------------------------------------------------- orientation


def _orientation_table() -> dict[int, tuple[float, float]]:
    """MAV_SENSOR_ORIENTATION -> (bearing from the nose (math rad), |sin tilt|) of the beam.

    The enum names say the rotation (ROLL_a_PITCH_b_YAW_c); ArduPilot's
    ``rotate()`` applies them as R = Rz(yaw) Ry(pitch) Rx(roll), so the
    sensor's x axis points along (cos p cos y, cos p sin y, -sin p) in body
    FRD: roll never moves it, pitch tilts it (PITCH_270 looks down: an
    altimeter, useless to a 2-D map), yaw turns it to the right.
    ``ROLL_180_YAW_45`` therefore looks 45 deg right, like ``YAW_45``
    (ArduPilot: (1,0,0) -> (0.707, 0.707, 0)).
    """
    import re

    out: dict[int, tuple[float, float]] = {}
    for value, entry in M.enums["MAV_SENSOR_ORIENTATION"].items():
        name = entry.name
        if name.endswith(("ENUM_END", "CUSTOM")):
            continue
        ang = {"ROLL": 0.0, "PITCH": 0.0, "YAW": 0.0}
        for axis, deg in re.findall(r"(ROLL|PITCH|YAW)_(\d+)", name):
            ang[axis] = math.radians(float(deg))
        p, y = ang["PITCH"], ang["YAW"]
        fx, fy, fz = math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), -math.sin(p)
        # FRD y is to the right: a clockwise angle, negated to math; a vertical beam has no bearing
        out[value] = (-math.atan2(fy, fx) if abs(fz) < 1.0 - 1e-12 else 0.0, abs(fz))
    return out


_ORIENT = _orientation_table()


def orientation_bearing(orientation: int, max_tilt_rad: float = math.radians(10.0)) -> float | None:
    """Beam bearing from the nose (math rad) of a MAV_SENSOR_ORIENTATION enum; None if tilted more
    than ``max_tilt_rad``, CUSTOM (use `quaternion_bearing`) or not a value of the enum."""
    e = _ORIENT.get(int(orientation))
    if e is None or e[1] > math.sin(max_tilt_rad):
        return None
    return e[0]


def quaternion_bearing(q: Any, max_tilt_rad: float = math.radians(10.0)) -> float | None:
    """Bearing from the nose (math rad) of the sensor x axis rotated by ``q`` (w, x, y, z; body FRD).

    None for an invalid quaternion (zero, NaN: "set it to 0 if invalid") or a beam tilted more than
    ``max_tilt_rad`` out of the horizontal plane.
    """
    if len(q) != 4:
        return None
    w, x, y, z = (float(c) for c in q)
    n2 = w * w + x * x + y * y + z * z
    if not (math.isfinite(n2) and n2 > 1e-12):
        return None
    s = 2.0 / n2  # normalises on the fly: the rotation of a non-unit quaternion divided by its norm^2
    # first column of the rotation matrix = the sensor's x axis in body FRD
    fx = 1.0 - s * (y * y + z * z)
    fy = s * (x * y + w * z)
    fz = s * (x * z - w * y)
    if abs(fz) > math.sin(max_tilt_rad):
        return None
    return -math.atan2(fy, fx)


# ---------------------------------------------------------------- the ingest


@dataclass
class IngestCounters:
    accepted: int = 0
    ignored: int = 0  # message types this layer does not use
    reboots: int = 0
    sectors_unknown: int = 0
    sectors_invalid: int = 0
    #: an altitude or climb rate NaN or out of range: the message is used without them (the
    #: horizontal fix does not pay for a bad vertical field)
    altitudes_dropped: int = 0
    #: a GLOBAL_POSITION_INT heading out of range: the fix is used without it
    headings_dropped: int = 0
    by_type: dict[str, int] = field(default_factory=dict)


# OBSTACLE_DISTANCE's frame says what its angles turn from.  The global frames differ in their
# altitudes only, north-aligned all (GLOBAL_INT is GLOBAL's synonym, common.xml); BODY_OFFSET_NED is
# "the same as MAV_FRAME_BODY_FRD".  BODY_NED is not taken: it means LOCAL_NED for positions and
# BODY_FRD for velocities, and a scan's angles are neither.
_NORTH_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                           M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                           M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, M.MAV_FRAME_LOCAL_NED})
_BODY_FRAMES = frozenset({M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_BODY_OFFSET_NED})


class MessageIngest:
    """Validation and conversion for one vehicle's messages (see the module docstring for the rules)."""

    def __init__(self, settings: IngestSettings | None = None) -> None:
        self.settings = settings if settings is not None else IngestSettings()
        self.rejects = RejectCounts()
        self.counters = IngestCounters()
        self.clock: float = math.nan  # latest accepted boot time, s
        # per stream, its last stamp and the CRC of the frame it came in (None: a message not decoded)
        self._last: dict[tuple[str, int], tuple[float, int | None]] = {}
        self._crc: int | None = None  # the frame being observed (None: a message not decoded from one)
        self._reboot_candidate: float | None = None
        self._tilt = math.radians(self.settings.max_beam_tilt_deg)
        self.armed: bool | None = None  # from the heartbeats; None before the first
        self._handlers = {
            "GLOBAL_POSITION_INT": self._global_position_int,
            "GPS_RAW_INT": self._gps_raw_int,
            "ATTITUDE": self._attitude,
            "LOCAL_POSITION_NED": self._local_position_ned,
            "HOME_POSITION": self._home_position,
            "GPS_GLOBAL_ORIGIN": self._gps_global_origin,
            "DISTANCE_SENSOR": self._distance_sensor,
            "OBSTACLE_DISTANCE": self._obstacle_distance,
            "HEARTBEAT": self._heartbeat,
        }

    def reject(self, reason: Reason) -> None:
        self.rejects.add(reason)

    def observe(self, msg: Any) -> Observation | None:
        """The observation in ``msg``, or None (refused: counted in `rejects`; or a type not used here)."""
        kind = msg.get_type()
        handler = self._handlers.get(kind)
        if handler is None:
            self.counters.ignored += 1
            return None
        self._crc = getattr(msg, "_crc", None)  # pymavlink keeps the frame's CRC on a decoded message
        obs = handler(msg)
        if obs is not None:
            c = self.counters
            c.accepted += 1
            c.by_type[kind] = c.by_type.get(kind, 0) + 1
        return obs

    # ---------------------------------------------------------------- time

    def _boot_time(self, kind: str, key: int, t: float) -> float | None:
        """Accept a boot-time stamp ``t`` (s) for stream (kind, key), or count why not (None)."""
        clock = self.clock
        s = self.settings
        if not math.isnan(clock) and t < clock - s.reboot_backstep_s:  # clock is not NaN and far ahead
            cand = self._reboot_candidate
            # Strictly after the candidate: a duplicated old frame (or PX4's GPS_RAW_INT stamped 0 before
            # its receiver has UTC, twice) repeats the candidate's time, and had wiped the track.
            if cand is not None and cand < t <= cand + s.reboot_confirm_s:
                # confirmed: the vehicle rebooted.  Start over with this message.
                self._last.clear()
                self.clock = t
                self._reboot_candidate = None
                self.counters.reboots += 1
                self._last[(kind, key)] = (t, self._crc)
                return t
            self._reboot_candidate = t
            self.reject(Reason.CLOCK_BACKWARDS)
            return None
        return self._stream_order(kind, key, t, t)

    def _stream_order(self, kind: str, key: int, stamp: float, t: float) -> float | None:
        prev = self._last.get((kind, key))
        if prev is not None:
            last, crc = prev
            if stamp == last:
                # Told apart for `gcs.cli_replay.sysid_clash`: copies of one frame (sequence number and
                # all) are one vehicle heard twice, another frame with its stamp may be a second vehicle.
                self.reject(Reason.COPY if crc is not None and crc == self._crc else Reason.DUPLICATE)
                return None
            if stamp < last:
                self.reject(Reason.OUT_OF_ORDER)
                return None
        self._last[(kind, key)] = (stamp, self._crc)
        if stamp == t:  # a boot-time stamp (epoch stamps never equal a boot time)
            if not (self.clock >= t):  # NaN or behind: the clock moves on
                self.clock = t
            self._reboot_candidate = None
        return t

    def _usec_time(self, kind: str, key: int, us: int) -> float | None:
        if us == 0:  # no stamp (PX4 fills GPS_RAW_INT's from UTC, 0 until the receiver has it), not boot time 0
            self.reject(Reason.UNKNOWN)
            return None
        t = us / 1e6  # division, correctly rounded: 7600000 us and 7600 ms give the same double
        if t < self.settings.boot_time_max_s:
            return self._boot_time(kind, key, t)
        # UNIX epoch: ordered by its own stamp, timed by the vehicle clock
        if math.isnan(self.clock):
            self.reject(Reason.NO_CLOCK)
            return None
        return self._stream_order(kind, key, t, self.clock)

    # ---------------------------------------------------------------- checks

    def _latlon(self, lat_e7: int, lon_e7: int) -> tuple[float, float] | None:
        if lat_e7 == INT32_MAX or lon_e7 == INT32_MAX:
            self.reject(Reason.UNKNOWN)
            return None
        if lat_e7 == 0 and lon_e7 == 0:
            self.reject(Reason.NO_POSITION)
            return None
        if abs(lat_e7) > 900_000_000 or abs(lon_e7) > 1_800_000_000:
            self.reject(Reason.OUT_OF_RANGE)
            return None
        return lat_e7 / 1e7, lon_e7 / 1e7  # division: correctly rounded, 1e-7 is not exact

    # ---------------------------------------------------------------- handlers

    def _global_position_int(self, m: Any) -> GlobalFix | None:
        ll = self._latlon(m.lat, m.lon)
        if ll is None:
            return None
        # velocities: int16 cm/s NED, no sentinel
        vn, ve = m.vx * 0.01, m.vy * 0.01
        if math.hypot(vn, ve) > self.settings.max_speed_mps:
            self.reject(Reason.OUT_OF_RANGE)
            return None
        alt, vu = self._vertical(m.alt * 1e-3, -m.vz * 0.01)
        hdg = m.hdg
        # UINT16_MAX: unknown (common.xml); past 359.99 degrees, not a heading.  Either way the position
        # is still good: only the heading is left out (counted when out of range).
        psi = math.nan if hdg >= 36000 else HALF_PI - math.radians(hdg * 0.01)
        if 36000 <= hdg < UINT16_MAX:
            self.counters.headings_dropped += 1
        t = self._boot_time("GLOBAL_POSITION_INT", 0, m.time_boot_ms / 1000)
        if t is None:
            return None
        return GlobalFix(t, ll[0], ll[1], alt, ve, vn, "global", psi=psi, vu=vu)

    def _gps_raw_int(self, m: Any) -> GlobalFix | None:
        if m.fix_type < M.GPS_FIX_TYPE_2D_FIX:
            self.reject(Reason.NO_FIX)
            return None
        ll = self._latlon(m.lat, m.lon)
        if ll is None:
            return None
        # h_acc (mm, MAVLink 2 extension) is the receiver's own 1-sigma figure; eph is HDOP x 100 and
        # needs a UERE to become metres (the tracker applies EkfSettings.gps_uere_m).  0 = not sent.
        h_acc = getattr(m, "h_acc", 0) or 0
        h_acc_m = h_acc * 1e-3 if h_acc > 0 else math.nan
        hdop = m.eph * 0.01 if 0 < m.eph < UINT16_MAX else math.nan
        if math.isnan(h_acc_m) and math.isnan(hdop):
            self.reject(Reason.NO_ACCURACY)
            return None
        if m.vel != UINT16_MAX and m.cog != UINT16_MAX:
            if m.cog >= 36000:
                self.reject(Reason.OUT_OF_RANGE)
                return None
            speed = m.vel * 0.01
            if speed > self.settings.max_speed_mps:
                self.reject(Reason.OUT_OF_RANGE)
                return None
            cog = math.radians(m.cog * 0.01)
            ve, vn = speed * math.sin(cog), speed * math.cos(cog)
        else:
            ve = vn = math.nan
        vel_acc = getattr(m, "vel_acc", 0) or 0
        t = self._usec_time("GPS_RAW_INT", 0, m.time_usec)
        if t is None:
            return None
        # a 2-D fix measured no altitude (its field is held or zero)
        alt = m.alt * 1e-3 if m.alt != INT32_MAX and m.fix_type >= M.GPS_FIX_TYPE_3D_FIX else math.nan
        if not math.isnan(alt):
            alt = self._vertical(alt, 0.0)[0]
        # v_acc (mm) and epv (VDOP x 100) are to the altitude what h_acc and eph are to the position
        v_acc = getattr(m, "v_acc", 0) or 0
        return GlobalFix(t, ll[0], ll[1], alt, ve, vn, "gps_raw", h_acc_m=h_acc_m, hdop=hdop,
                         vel_acc_mps=vel_acc * 1e-3 if vel_acc > 0 else math.nan,
                         v_acc_m=v_acc * 1e-3 if v_acc > 0 else math.nan,
                         vdop=m.epv * 0.01 if 0 < m.epv < UINT16_MAX else math.nan)

    def _vertical(self, alt: float, climb: float) -> tuple[float, float]:
        """(altitude MSL, climb rate), both NaN and counted (`altitudes_dropped`) when either is NaN or
        out of range."""
        s = self.settings
        if s.min_alt_m <= alt <= s.max_alt_m and abs(climb) <= s.max_climb_mps:  # False for NaN too
            return alt, climb
        self.counters.altitudes_dropped += 1
        return math.nan, math.nan

    def _attitude(self, m: Any) -> AttitudeObs | None:
        roll, pitch, yaw, q, r = m.roll, m.pitch, m.yaw, m.pitchspeed, m.yawspeed
        if not math.isfinite(roll + pitch + yaw + q + r):  # any NaN or inf makes the sum so
            self.reject(Reason.NAN)
            return None
        if abs(yaw) > TWO_PI + 1e-3 or max(abs(q), abs(r)) > MAX_BODY_RATE or max(abs(roll), abs(pitch)) > TWO_PI + 1e-3:
            self.reject(Reason.OUT_OF_RANGE)
            return None
        t = self._boot_time("ATTITUDE", 0, m.time_boot_ms / 1000)
        if t is None:
            return None
        # The rates are the body's (ArduPilot: the gyro's z; PX4: vehicle_angular_velocity), the heading's
        # is the Euler yaw rate, (q sin(roll) + r cos(roll)) / cos(pitch): yawspeed alone was 13 % short
        # in a 30-degree bank (a heading 3-6 degrees off within seconds).  Near 90 degrees of pitch the
        # heading is undefined: there the rate is left out (the heading still fused).
        cp = math.cos(pitch)
        rate = (q * math.sin(roll) + r * math.cos(roll)) / cp if abs(cp) >= MIN_COS_PITCH else math.nan
        if abs(rate) > MAX_BODY_RATE:
            rate = math.nan
        # NED yaw (clockwise from north) -> math heading; the rate about "down" is clockwise too
        return AttitudeObs(t, HALF_PI - yaw, -rate)

    def _local_position_ned(self, m: Any) -> LocalFix | None:
        vals = (m.x, m.y, m.vx, m.vy)
        if not all(math.isfinite(v) for v in vals):
            self.reject(Reason.NAN)
            return None
        s = self.settings
        if max(abs(m.x), abs(m.y)) > s.max_local_m or math.hypot(m.vx, m.vy) > s.max_speed_mps:
            self.reject(Reason.OUT_OF_RANGE)
            return None
        up, climb = -m.z, -m.vz
        # Its origin's altitude is not known here, but no two altitudes within the bounds are farther
        # apart than the bounds' span (a z of 300 km was taken as an altitude).
        if not (abs(up) <= s.max_alt_m - s.min_alt_m and abs(climb) <= s.max_climb_mps):  # NaN fails too
            self.counters.altitudes_dropped += 1
            up = climb = math.nan
        t = self._boot_time("LOCAL_POSITION_NED", 0, m.time_boot_ms / 1000)
        if t is None:
            return None
        return LocalFix(t, m.y, m.x, up, m.vy, m.vx, climb)

    def _home_position(self, m: Any) -> HomeFix | None:
        ll = self._latlon(m.latitude, m.longitude)
        if ll is None:
            return None
        # no ordering rules: HOME_POSITION is state, re-sent at will; it carries no boot time of use
        return HomeFix(self.clock, ll[0], ll[1], m.altitude * 1e-3)

    def _gps_global_origin(self, m: Any) -> OriginFix | None:
        ll = self._latlon(m.latitude, m.longitude)
        if ll is None:
            return None
        # state like HOME_POSITION (re-sent when the autopilot sets a new origin), no ordering rules
        return OriginFix(self.clock, ll[0], ll[1], m.altitude * 1e-3)

    def _heartbeat(self, m: Any) -> None:
        # An autopilot's only: a companion computer's or a gimbal's says MAV_AUTOPILOT_INVALID
        # (common.xml) and its base_mode 0 is not the vehicle's state.
        if m.autopilot != M.MAV_AUTOPILOT_INVALID and m.type != M.MAV_TYPE_GCS:
            self.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def _down(self) -> bool:
        """Whether a range message is refused because the vehicle says it is disarmed (counted)."""
        if self.armed is False and not self.settings.ranges_when_disarmed:
            self.reject(Reason.DISARMED)
            return True
        return False

    def _distance_sensor(self, m: Any) -> DistanceReading | None:
        if self._down():
            return None
        lo, hi, d = m.min_distance, m.max_distance, m.current_distance
        if lo >= hi:
            self.reject(Reason.BAD_LIMITS)
            return None
        if d == UINT16_MAX:
            self.reject(Reason.UNKNOWN)
            return None
        if d < lo:
            self.reject(Reason.BELOW_MIN)
            return None
        # signal_quality: 0 unknown, 1 invalid, 100 perfect (common.xml).  ArduPilot sends 1 for its own
        # "poor" (0-1 %) too.  An invalid reading is no hit, and no free ray either: nothing says it is
        # a "no target" rather than a bad reading.
        if getattr(m, "signal_quality", 0) == 1:
            self.reject(Reason.INVALID_SIGNAL)
            return None
        orient = m.orientation
        if orient == M.MAV_SENSOR_ROTATION_CUSTOM:
            q = getattr(m, "quaternion", None)
            if q is None or len(q) != 4 or not all(math.isfinite(c) for c in q) or not any(q):
                self.reject(Reason.BAD_QUATERNION)
                return None
            bearing = quaternion_bearing(q, self._tilt)
            if bearing is None:
                self.reject(Reason.NOT_HORIZONTAL)
                return None
        else:
            b = orientation_bearing(orient, self._tilt)
            if b is None:
                self.reject(Reason.NOT_HORIZONTAL)  # tilted, or not a value of the enum
                return None
            bearing = b
        cov = m.covariance
        # covariance: cm^2; 0 and UINT8_MAX both mean unknown (common.xml, older and newer wording)
        sigma = math.sqrt(cov) * 0.01 if 0 < cov < 255 else math.nan
        # radians; from half a turn up, no cone (a driver's degrees in the radians field, 30 for 30
        # degrees, had spread a return over 8.7 rad): not known, as 0 says
        fov = m.horizontal_fov if math.isfinite(m.horizontal_fov) and 0 < m.horizontal_fov < math.pi else 0.0
        t = self._boot_time("DISTANCE_SENSOR", m.id, m.time_boot_ms / 1000)
        if t is None:
            return None
        # at or beyond max_distance: nothing within range (common.xml), a free-space ray, not a hit
        hit = d < hi
        return DistanceReading(t, m.id, bearing, (d if hit else hi) * 0.01, hit, lo * 0.01, hi * 0.01, sigma, fov)

    def _obstacle_distance(self, m: Any) -> ObstacleSectors | None:
        if self._down():
            return None
        frame = m.frame
        if frame in _BODY_FRAMES:
            body = True
        elif frame in _NORTH_FRAMES:
            body = False
        else:
            self.reject(Reason.BAD_FRAME)
            return None
        inc_f = m.increment_f
        if not (math.isfinite(inc_f) and math.isfinite(m.angle_offset)):
            self.reject(Reason.NAN)
            return None
        # increment_f, when non-zero, replaces the uint8 increment, and a negative one turns
        # counter-clockwise (common.xml; ArduPilot's own SITL lidar sends -5 from 180 degrees)
        inc_deg = inc_f if inc_f != 0 else float(m.increment)
        d = np.asarray(m.distances, dtype=np.float64)
        read = np.flatnonzero(d != UINT16_MAX)
        # The sectors read must fit in one turn: 72 of 255 degrees had put one return at 18,360 degrees.
        if not 0 < abs(inc_deg) <= 360.0 or (len(read) and read[-1] * abs(inc_deg) >= 360.0):
            self.reject(Reason.BAD_INCREMENT)
            return None
        if abs(m.angle_offset) > 360.0:
            self.reject(Reason.OUT_OF_RANGE)
            return None
        lo, hi = m.min_distance, m.max_distance
        if lo >= hi:
            self.reject(Reason.BAD_LIMITS)
            return None
        from .range_points import (
            obstacle_distance_polar,  # one formula for the bearings (range_points)
        )

        beta, dist, hit, _, _, use = obstacle_distance_polar(d, inc_deg, m.angle_offset, lo, hi, body)
        n_unknown = int((d == UINT16_MAX).sum())
        n_invalid = int(len(d) - n_unknown - use.sum())
        t = self._usec_time("OBSTACLE_DISTANCE", 0, m.time_usec)
        if t is None:
            return None
        c = self.counters
        c.sectors_unknown += n_unknown
        c.sectors_invalid += n_invalid
        if not use.any():
            self.reject(Reason.NO_SECTORS)
            return None
        return ObstacleSectors(t, beta[use], dist[use], hit[use], body, math.radians(abs(inc_deg)), hi * 0.01,
                               n_unknown, n_invalid)
