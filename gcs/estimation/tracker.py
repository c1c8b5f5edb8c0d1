"""The fleet's estimation state: one filter per sysid in one local frame, range messages to points.

`FleetTracker` is pure (no I/O, no clock): it is fed ``(sysid, msg)`` in
arrival order -- by a `gcs.mapping.session.MappingSession`, live (the
`gcs.fleet.mapping.LiveMapper` on the fleet's router) or in a tlog replay,
which then give the same tracks -- and hands back `RangeReturns` batches.

Frame: the `LocalFrame` given (the mission home: what the planner and the
map use), else the first HOME_POSITION or first valid fix of any vehicle,
whichever arrives first, fixed from then on.

One source per quantity.  An autopilot publishes one estimate in several
messages; fusing two copies of the same number as if independent halves
its claimed variance.  So, per vehicle:

* GLOBAL_POSITION_INT is the position/velocity source; LOCAL_POSITION_NED
  is used only while no GLOBAL_POSITION_INT arrived within `supersede_s`
  (its NED origin is the vehicle's GPS_GLOBAL_ORIGIN, or until one is
  heard, `local_origin_enu` in our frame, at `local_origin_up` above the
  frame's altitude).
* ATTITUDE is the heading source; GLOBAL_POSITION_INT.hdg only without it.
* GPS_RAW_INT (the receiver) is fused as well (`use_gps_raw`): its white
  noise is independent of the autopilot's smoothing, its bias is the
  shared bias state.  It comes late (stamped at its fix): up to
  `late_fix_max_s` it is carried forward to the filter's time.
* OBSTACLE_DISTANCE is used only while no DISTANCE_SENSOR arrived within
  `supersede_s` (``obstacle_distance="fallback"``; the stub sends both
  from the same scan), or always / never.

Range messages of one vehicle with the same time stamp form a group; a
group is closed when a message of that vehicle with a later time is
accepted (so its pose uses every position and attitude message of that
time, whatever their order on the link) or on `flush()`.  Closed groups
are turned into points together, `min_batch` returns at a time: 1 by
default (every group as it closes); 512 in `gcs.mapping.session.MappingSession`,
which `gcs replay` and the live mapper share (the map lags by at most one
batch until the final fusion flushes it); 4096 in `replay`.  A batch is
one numpy pass, so numpy's cost per call is paid per batch, not per group.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .ekf import (
    IPSI,
    IX,
    IY,
    EkfSettings,
    HeadingMeasurement,
    Pose,
    PositionMeasurement,
    VehicleEkf,
)
from .frames import LocalFrame
from .ingest import (
    AttitudeObs,
    DistanceReading,
    GlobalFix,
    HomeFix,
    OriginFix,
    IngestSettings,
    LocalFix,
    MessageIngest,
    ObstacleSectors,
    Reason,
    RejectCounts,
)
from .range_points import RangeReturns, RangeSettings, polar_to_points

__all__ = ["FastEnu", "FleetTracker", "TrackerCounters", "TrackerSettings", "VehicleTrack", "replay"]


class FastEnu:
    """Scalar geodetic -> local ENU, the exact transform of `LocalFrame.to_enu` in plain ``math``.

    pymap3d costs tens of microseconds per scalar call through numpy; one
    fix per message at fleet rates needs a few.  Same formula (ECEF of the
    point at the origin's altitude, minus the origin's, rotated to ENU),
    WGS84; agrees with `LocalFrame.to_enu` to well below a millimetre
    (tests/test_estimation_tracker.py).
    """

    A = 6378137.0
    F = 1.0 / 298.257223563
    E2 = F * (2.0 - F)

    __slots__ = ("_h", "_o", "_r", "frame")

    def __init__(self, frame: LocalFrame) -> None:
        self.frame = frame
        self._h = frame.alt
        self._o = self._ecef(frame.lat, frame.lon)
        la, lo = math.radians(frame.lat), math.radians(frame.lon)
        sl, cl, so, co = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
        self._r = (-so, co, 0.0, -sl * co, -sl * so, cl)

    def _ecef(self, lat: float, lon: float) -> tuple[float, float, float]:
        la, lo = math.radians(lat), math.radians(lon)
        sl, cl = math.sin(la), math.cos(la)
        n = self.A / math.sqrt(1.0 - self.E2 * sl * sl)
        h = self._h
        return (n + h) * cl * math.cos(lo), (n + h) * cl * math.sin(lo), (n * (1.0 - self.E2) + h) * sl

    def __call__(self, lat: float, lon: float) -> tuple[float, float]:
        X, Y, Z = self._ecef(lat, lon)
        ox, oy, oz = self._o
        dx, dy, dz = X - ox, Y - oy, Z - oz
        r = self._r
        return r[0] * dx + r[1] * dy, r[3] * dx + r[4] * dy + r[5] * dz


@dataclass(frozen=True, slots=True)
class TrackerSettings:
    ekf: EkfSettings = field(default_factory=EkfSettings)
    ingest: IngestSettings = field(default_factory=IngestSettings)
    ranges: RangeSettings = field(default_factory=RangeSettings)
    use_gps_raw: bool = True
    obstacle_distance: Literal["fallback", "always", "never"] = "fallback"
    #: a source counts as present for this long after its last message (vehicle time), s
    supersede_s: float = 2.0
    #: returns collected before a batch is converted and handed back
    min_batch: int = 1
    #: where LOCAL_POSITION_NED's origin lies in our frame (east, north), m
    local_origin_enu: tuple[float, float] = (0.0, 0.0)
    #: ... and its height above the frame's altitude, m (LOCAL_POSITION_NED's z is from its origin)
    local_origin_up: float = 0.0
    #: a measurement at most this much older than the filter is fused at the filter's time instead of
    #: refused: messages of one autopilot tick may carry stamps a millisecond apart (ms truncation vs
    #: us; the stub does this too), and 5 ms at 15 m/s is 7 cm, far below the noise, s
    late_tolerance_s: float = 0.005
    #: a GPS_RAW_INT fix at most this much older than the filter is carried forward along its own
    #: velocity and fused at the filter's time, its noise widened for the lag (`late_fix_accel_mps2`).
    #: ArduPilot stamps it with the fix's time (`last_fix_time_ms`) and PX4 with the driver's, both
    #: behind the ATTITUDE and GLOBAL_POSITION_INT already in: every one of ArduPilot's was refused
    #: as stale, s
    late_fix_max_s: float = 1.0
    #: the acceleration a late fix's carrying forward may miss (a plane's 15 m/s turn of 40 m radius
    #: is 5.6 m/s^2), m/s^2
    late_fix_accel_mps2: float = 6.0

    def __post_init__(self) -> None:
        if self.obstacle_distance not in ("fallback", "always", "never"):
            raise ValueError(f"TrackerSettings.obstacle_distance={self.obstacle_distance!r}")
        if self.min_batch < 1:
            raise ValueError("TrackerSettings.min_batch must be >= 1")


@dataclass
class TrackerCounters:
    messages: int = 0
    returns: int = 0  # points handed back (hits and free-space rays)
    hits: int = 0
    groups: int = 0
    superseded: dict[str, int] = field(default_factory=dict)
    late_fixes: int = 0  # GPS_RAW_INT fixes carried forward to the filter's time (`late_fix_max_s`)


class VehicleTrack:
    """What the tracker keeps per sysid: its ingest, its filter, its open range groups."""

    def __init__(self, sysid: int, settings: TrackerSettings) -> None:
        self.sysid = sysid
        self.ingest = MessageIngest(settings.ingest)
        self.ekf = VehicleEkf(settings.ekf)
        self.last_seen: dict[str, float] = {}
        self.reboots_seen = 0
        #: its LOCAL_POSITION_NED's origin (lat, lon, alt MSL), from GPS_GLOBAL_ORIGIN; None: not heard
        self.local_origin: tuple[float, float, float] | None = None
        # open groups: t -> list of (beta, range, hit, sigma_r, sigma_beta, body) columns
        self.open: dict[float, list[tuple[float, float, bool, float, float, bool]]] = {}

    @property
    def rejects(self) -> RejectCounts:
        return self.ingest.rejects


_FUSED = "global"
_POSE = np.array([IX, IY, IPSI])


class FleetTracker:
    """One `VehicleEkf` per sysid in a shared `LocalFrame`; MAVLink messages in, poses and points out."""

    def __init__(self, frame: LocalFrame | None = None, settings: TrackerSettings | None = None) -> None:
        self.settings = settings if settings is not None else TrackerSettings()
        self._frame = frame
        self._enu: FastEnu | None = FastEnu(frame) if frame is not None else None
        # The altitude that z = 0 stands for (MSL, as the messages' altitudes): the frame's, unless the
        # frame came from a fix without one; then the first altitude heard (or HOME_POSITION's).
        # pymap3d takes the frame's altitude as ellipsoidal: tens of metres of geoid move the
        # horizontal positions by micrometres.
        self._z0: float | None = frame.alt if frame is not None else None
        self.vehicles: dict[int, VehicleTrack] = {}
        self.counters = TrackerCounters()
        # closed groups waiting for conversion, as flat columns (converted min_batch at a time)
        self._cols: dict[str, list[Any]] = self._new_cols()
        self._poses: list[tuple[float, float, float, Any]] = []
        self._pending = 0

    # ------------------------------------------------------------------ public

    @property
    def frame(self) -> LocalFrame | None:
        return self._frame

    def sysids(self) -> list[int]:
        return sorted(self.vehicles)

    def rejects(self, sysid: int) -> RejectCounts:
        return self.vehicles[sysid].rejects if sysid in self.vehicles else RejectCounts()

    def pose(self, sysid: int, t: float | None = None) -> Pose | None:
        """The pose of ``sysid`` at ``t`` (default: its filter's time); None before it has one."""
        v = self.vehicles.get(sysid)
        if v is None or not v.ekf.ready:
            return None
        try:
            return v.ekf.pose(t)
        except ValueError:
            return None

    @property
    def altitude_datum(self) -> float | None:
        """The altitude (MSL, m) that a pose's ``z`` = 0 stands for; None before one was heard."""
        return self._z0

    def time(self, sysid: int) -> float | None:
        """The vehicle's filter time (its message time, s); None before it has a pose."""
        v = self.vehicles.get(sysid)
        return v.ekf.t if v is not None and v.ekf.ready else None

    def feed(self, sysid: int, msg: Any) -> RangeReturns | None:
        """One message from ``sysid``; a batch of returns when one is ready, else None."""
        self.counters.messages += 1
        v = self.vehicles.get(sysid)
        if v is None:
            v = self.vehicles[sysid] = VehicleTrack(sysid, self.settings)
        obs = v.ingest.observe(msg)
        if v.ingest.counters.reboots != v.reboots_seen:
            v.reboots_seen = v.ingest.counters.reboots
            v.open.clear()
            v.last_seen.clear()
            v.ekf.reset()
            v.local_origin = None  # its EKF starts over, and announces its origin again
        if obs is None:
            return None
        t = obs.t
        if v.open and not math.isnan(t):  # a later message closes the earlier groups of this vehicle
            for tg in [tg for tg in v.open if tg < t]:
                self._close(v, tg)
        if isinstance(obs, GlobalFix):
            self._global(v, obs)
        elif isinstance(obs, AttitudeObs):
            self._attitude(v, obs)
        elif isinstance(obs, DistanceReading):
            self._distance(v, obs)
        elif isinstance(obs, ObstacleSectors):
            self._sectors(v, obs)
        elif isinstance(obs, LocalFix):
            self._local(v, obs)
        elif isinstance(obs, OriginFix):
            v.local_origin = (obs.lat, obs.lon, obs.alt)
            if self._frame is None:  # a frame as HOME_POSITION gives one: LOCAL_POSITION_NED alone then maps
                self._set_frame(LocalFrame(obs.lon, obs.lat, obs.alt))
        elif isinstance(obs, HomeFix):
            if self._frame is None:
                self._set_frame(LocalFrame(obs.lon, obs.lat, obs.alt))
            elif self._z0 is None:
                self._z0 = obs.alt
        if self._pending >= self.settings.min_batch:
            return self._convert()
        return None

    def flush(self) -> RangeReturns:
        """Close every open group and convert everything pending (possibly an empty batch)."""
        for v in self.vehicles.values():
            for tg in sorted(v.open):
                self._close(v, tg)
        return self._convert()

    # ------------------------------------------------------------------ frame

    def _set_frame(self, frame: LocalFrame, *, alt_known: bool = True) -> None:
        self._frame = frame
        self._enu = FastEnu(frame)
        self._z0 = frame.alt if alt_known else None

    def _when(self, v: VehicleTrack, t: float) -> float | None:
        """The time to fuse a measurement stamped ``t`` at, or None (refused as stale)."""
        te = v.ekf.t
        if not math.isnan(te) and t < te:
            if te - t <= self.settings.late_tolerance_s:
                return te
            v.ingest.reject(Reason.STALE)
            return None
        return t

    def _fix_lag(self, v: VehicleTrack, o: GlobalFix) -> float:
        """How far a receiver's fix is carried forward to the filter's time: 0 for a fix that is not
        late past `late_tolerance_s` (or not the receiver's), and for one too late or without a
        velocity to carry it with (`_when` refuses it as stale)."""
        lag = v.ekf.t - o.t
        s = self.settings
        if o.source != "gps_raw" or not lag > s.late_tolerance_s or lag > s.late_fix_max_s \
                or not (math.isfinite(o.ve) and math.isfinite(o.vn)):
            return 0.0
        return lag

    def _superseded(self, v: VehicleTrack, by: str, t: float, what: str) -> bool:
        last = v.last_seen.get(by)
        if last is not None and t - last <= self.settings.supersede_s:
            c = self.counters.superseded
            c[what] = c.get(what, 0) + 1
            return True
        return False

    # ------------------------------------------------------------------ position and heading

    def _global(self, v: VehicleTrack, o: GlobalFix) -> None:
        if self._frame is None:
            known = not math.isnan(o.alt)
            self._set_frame(LocalFrame(o.lon, o.lat, o.alt if known else 0.0), alt_known=known)
        elif self._z0 is None and not math.isnan(o.alt):
            self._z0 = o.alt
        if o.source == "gps_raw" and not self.settings.use_gps_raw:
            return
        lag = self._fix_lag(v, o)
        t = self._when(v, o.t) if lag == 0.0 else v.ekf.t
        if t is None:
            return
        assert self._enu is not None
        x, y = self._enu(o.lat, o.lon)
        es = v.ekf.settings
        z = o.alt - self._z0 if self._z0 is not None else math.nan  # NaN: no altitude in this fix
        if o.source == "global":
            v.last_seen[_FUSED] = t
            m = PositionMeasurement(t, x, y, es.fused_pos_sigma_m, o.ve, o.vn, es.fused_vel_sigma_mps, "global",
                                    z, es.fused_alt_sigma_m, o.vu, es.fused_vz_sigma_mps)
        else:
            # the receiver's claim covers bias + noise; the bias is a state, the rest is white
            claim = o.hdop * es.gps_uere_m if math.isnan(o.h_acc_m) else o.h_acc_m
            white = math.sqrt(max(claim * claim - es.bias_sigma_m ** 2, es.gps_white_min_m ** 2))
            sv = es.gps_vel_sigma_mps if math.isnan(o.vel_acc_mps) else o.vel_acc_mps
            # No vertical bias state: the vertical claim is taken whole (floored like the horizontal).
            # Fused beside GLOBAL_POSITION_INT's altitude as independent, like the horizontal fix: the
            # autopilot's altitude is mostly its barometer's, the receiver's white noise its own.
            vclaim = o.vdop * es.gps_uere_m if math.isnan(o.v_acc_m) else o.v_acc_m
            sz = math.nan if math.isnan(vclaim) else max(vclaim, es.gps_white_min_m)  # NaN: not used
            if lag > 0.0:  # carried forward: what the lag's unknown acceleration can have moved
                a = self.settings.late_fix_accel_mps2
                x, y = x + o.ve * lag, y + o.vn * lag
                white = math.hypot(white, sv * lag, 0.5 * a * lag * lag)
                sv = math.hypot(sv, a * lag)
                z = sz = math.nan  # no vertical velocity in GPS_RAW_INT to carry it with
                self.counters.late_fixes += 1
            m = PositionMeasurement(t, x, y, white, o.ve, o.vn, sv, "gps_raw", z, sz)
        v.ekf.update_position(m)
        if o.source == "global" and not math.isnan(o.psi) and not self._superseded(v, "attitude", t, "hdg"):
            v.ekf.update_heading(HeadingMeasurement(t, o.psi, es.heading_sigma_rad, source="hdg"))

    def _local(self, v: VehicleTrack, o: LocalFix) -> None:
        if self._superseded(v, _FUSED, o.t, "local_position_ned"):
            return
        t = self._when(v, o.t)
        if t is None:
            return
        es = v.ekf.settings
        ox, oy = self.settings.local_origin_enu
        up = self.settings.local_origin_up
        if v.local_origin is not None and self._enu is not None:
            # The autopilot's EKF origin (common.xml: LOCAL frames are from it), announced in
            # GPS_GLOBAL_ORIGIN; ArduPilot's is where its EKF first had GPS, not the mission home.
            lat, lon, alt = v.local_origin
            ox, oy = self._enu(lat, lon)
            up = alt - self._z0 if self._z0 is not None else math.nan
        v.ekf.update_position(PositionMeasurement(t, o.x + ox, o.y + oy, es.fused_pos_sigma_m, o.vx, o.vy,
                                                  es.fused_vel_sigma_mps, "local",
                                                  o.z + up, es.fused_alt_sigma_m,
                                                  o.vz, es.fused_vz_sigma_mps))

    def _attitude(self, v: VehicleTrack, o: AttitudeObs) -> None:
        t = self._when(v, o.t)
        if t is None:
            return
        v.last_seen["attitude"] = t
        es = v.ekf.settings
        v.ekf.update_heading(HeadingMeasurement(t, o.psi, es.heading_sigma_rad, o.rate, es.yaw_rate_sigma,
                                                "attitude"))

    # ------------------------------------------------------------------ ranges

    def _distance(self, v: VehicleTrack, o: DistanceReading) -> None:
        v.last_seen["distance_sensor"] = o.t
        rs = self.settings.ranges
        sr = rs.range_sigma_m if math.isnan(o.sigma_m) else o.sigma_m
        sr = math.sqrt(sr * sr + rs.quantum_m ** 2 / 12.0)
        sb = math.radians(rs.beam_sigma_deg)
        if rs.use_fov and o.fov > 0:
            sb = math.sqrt(sb * sb + o.fov * o.fov / 12.0)
        v.open.setdefault(o.t, []).append((o.bearing, o.distance_m, o.hit, sr, sb, True))

    def _sectors(self, v: VehicleTrack, o: ObstacleSectors) -> None:
        mode = self.settings.obstacle_distance
        if mode == "never" or (mode == "fallback" and self._superseded(v, "distance_sensor", o.t,
                                                                         "obstacle_distance")):
            return
        rs = self.settings.ranges
        sr = math.sqrt(rs.range_sigma_m ** 2 + rs.quantum_m ** 2 / 12.0)
        sb0 = math.radians(rs.beam_sigma_deg)
        sec = o.increment * rs.sector_sigma_fraction
        sb = math.sqrt(sb0 * sb0 + sec * sec)
        rows = v.open.setdefault(o.t, [])
        body = o.body
        for b, d, h in zip(o.bearing.tolist(), o.distance_m.tolist(), o.hit.tolist()):
            rows.append((b, d, h, sr, sb, body))

    def _close(self, v: VehicleTrack, tg: float) -> None:
        rows = v.open.pop(tg)
        ekf = v.ekf
        if not ekf.ready:
            v.ingest.reject(Reason.NO_POSE)
            return
        # a group stamped within the late tolerance of the filter saw its measurements fused at the
        # filter's time (see _when): take the pose there too, not the posterior before them
        tp = ekf.t if 0.0 < ekf.t - tg <= self.settings.late_tolerance_s else tg
        try:
            x, P = ekf.state_at(tp)
        except ValueError:  # older than the pose history
            v.ingest.reject(Reason.STALE)
            return
        self._poses.append((float(x[IX]), float(x[IY]), float(x[IPSI]), P[np.ix_(_POSE, _POSE)]))
        k = len(self._poses) - 1
        c = self._cols
        n = len(rows)
        c["t"].extend([tg] * n)
        c["sysid"].extend([v.sysid] * n)
        c["pose"].extend([k] * n)
        c["rows"].extend(rows)
        self._pending += n
        self.counters.groups += 1

    @staticmethod
    def _new_cols() -> dict[str, list[Any]]:
        return {"t": [], "sysid": [], "pose": [], "rows": []}

    def _convert(self) -> RangeReturns:
        c = self._cols
        if not c["t"]:
            return RangeReturns.empty()
        rows = np.array(c["rows"], dtype=np.float64)  # beta, range, hit, sigma_r, sigma_beta, body
        pose_idx = np.array(c["pose"], dtype=np.intp)
        px = np.array([p[0] for p in self._poses])
        py = np.array([p[1] for p in self._poses])
        pp = np.array([p[2] for p in self._poses])
        pc = np.stack([p[3] for p in self._poses])
        out = polar_to_points(np.array(c["t"]), np.array(c["sysid"]), px[pose_idx], py[pose_idx], pp[pose_idx],
                              pc[pose_idx], rows[:, 1], rows[:, 0], rows[:, 3], rows[:, 4], rows[:, 2] > 0.5,
                              rows[:, 5])
        self._cols = self._new_cols()
        self._poses = []
        self._pending = 0
        self.counters.returns += len(out)
        self.counters.hits += int(out.hit.sum())
        return out


def replay(messages: Iterable[Any], frame: LocalFrame | None = None, settings: TrackerSettings | None = None,
           compid: int | None = 1) -> tuple[FleetTracker, RangeReturns]:
    """Run a recorded stream through a fresh tracker: ``(tracker, every return)``.

    ``messages``: pymavlink messages, or ``(timestamp, message)`` pairs as
    `gcs.link.tlog.decode_tlog` yields them (the pure layer does not open
    files: ``replay(decode_tlog(path), frame)``).  Only messages from
    component ``compid`` (the autopilot; None: all) are fed: a component
    has its own boot clock.
    """
    s = settings if settings is not None else TrackerSettings(min_batch=4096)
    tr = FleetTracker(frame, s)
    out: list[RangeReturns] = []
    for item in messages:
        msg = item[1] if isinstance(item, tuple) else item
        if compid is not None and msg.get_srcComponent() != compid:
            continue
        got = tr.feed(msg.get_srcSystem(), msg)
        if got is not None:
            out.append(got)
    out.append(tr.flush())
    return tr, RangeReturns.concat(out)
