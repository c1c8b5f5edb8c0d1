"""Point-mass kinematics for the stub's fixed-wing and multicopter vehicles.

Frames (see ``sitl_stub/__init__.py``): local ENU metres about home, altitude
above home, yaw in radians with 0 = north and positive clockwise, so a yaw
``h`` points along ENU ``(sin h, cos h)``.

The models are deliberately *kinematic*, not aerodynamic: the ground station
under test needs vehicles that turn no tighter than their published minimum
turn radius, climb no faster than their published rate and follow waypoints
the way ArduPilot does, so the planner's Dubins paths and the mapper's EKF
meet realistic tracks.  Anything finer (stall, thrust, attitude dynamics
beyond a first-order roll lag) would cost step time and buy nothing for the
tests.

Performance: the simulator runs 50 vehicles at 50 Hz in real time plus
4 vehicles at 50x on one core, so ``step`` is plain-float Python using
``math`` (numpy scalars cost ~10x more per operation), the models keep no
per-vehicle state (one model object can serve many vehicles with the same
parameters; all state lives in :class:`VehicleState`), and parameters are
copied into slots at construction to avoid dataclass attribute chains in the
hot path.

Wind ``(we, wn)`` (m/s, steady, the direction the air moves *to*): a plane's
ground velocity is its air velocity plus the wind, so its ground track
crabs and its ground-relative turn radius stretches downwind; the *air*
relative radius ``V^2 / (g tan(roll))`` is the one that never drops below
``min_turn_radius`` (that is what the bank limit of a real aircraft
guarantees).  A copter is position-controlled: its autopilot cancels a
steady wind, so the model ignores wind for its motion and only reports it
in ``airspeed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeAlias

__all__ = [
    "GRAVITY",
    "VehicleState",
    "PlaneParams",
    "CopterParams",
    "Idle",
    "Takeoff",
    "FlyTo",
    "Loiter",
    "Land",
    "Command",
    "PlaneModel",
    "CopterModel",
    "reached",
]

#: Standard gravity (m/s^2), as used by ArduPilot's ``GRAVITY_MSS``.
GRAVITY = 9.80665

_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi


# --------------------------------------------------------------------------
# State and settings
# --------------------------------------------------------------------------


@dataclass(slots=True)
class VehicleState:
    """Mutable truth state of one vehicle, advanced in place by a model.

    ``ve, vn, vu`` are the *ground* velocity (m/s, ENU).  ``airspeed`` is
    the horizontal speed through the air.  ``distance_flown`` accumulates
    the horizontal ground distance (m).  ``crashed`` is set by the model on
    ground contact outside a landing and by the caller on obstacle contact;
    a crashed vehicle no longer moves.
    """

    x: float = 0.0
    y: float = 0.0
    alt: float = 0.0
    yaw: float = 0.0
    ve: float = 0.0
    vn: float = 0.0
    vu: float = 0.0
    airspeed: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw_rate: float = 0.0
    on_ground: bool = True
    crashed: bool = False
    distance_flown: float = 0.0

    @property
    def groundspeed(self) -> float:
        return math.hypot(self.ve, self.vn)


@dataclass(frozen=True)
class PlaneParams:
    """Fixed-wing performance and guidance tuning.

    ``airspeed`` is the cruise airspeed; the air-relative turn radius never
    drops below ``min_turn_radius`` at any airspeed because the bank is
    limited to ``atan(V^2 / (g R_min))`` for the *current* airspeed.

    The L1 tuning follows ArduPilot's ``NAVL1_PERIOD``/``NAVL1_DAMPING``:
    the L1 distance is ``damping * period * groundspeed / pi`` (61 m at
    15 m/s with the defaults, i.e. 1.5 R_min, so the L1 law can still ask
    for the full bank of a minimum-radius turn: it needs L1 <= 2 R).  The
    linearised cross-track dynamics then have natural period ``l1_period``
    and damping ratio ``l1_damping``.  ArduPlane ships 17 s / 0.75 (newer
    releases 20 s).  With 17 s a 50 m offset is captured with a ~3 %
    overshoot and is under 1 m after 15 s (12 s gets there sooner but
    makes the bank command busier; 20 s is slower for no gain here).
    """

    airspeed: float = 15.0
    min_turn_radius: float = 40.0
    max_climb: float = 4.0
    max_sink: float = 4.0
    min_airspeed: float = 11.0
    max_airspeed: float = 22.0
    #: airspeed at rotation (m/s): the ground roll ends here
    takeoff_speed: float = 12.0
    #: ground-roll acceleration, also the in-flight airspeed change rate (m/s^2)
    takeoff_accel: float = 3.0
    #: deceleration rolling on the ground after landing / when idle (m/s^2)
    brake_decel: float = 3.0
    #: sink rate on a landing approach (m/s)
    land_sink: float = 2.0
    #: limit on the change of climb rate (m/s^2), so altitude changes are smooth
    vertical_accel: float = 2.0
    #: altitude error -> climb-rate gain (1/s); below vertical_accel / max_climb
    #: so the rate limit never makes the altitude overshoot
    alt_gain: float = 0.5
    #: time constant of the roll response to the bank command (s)
    roll_tau: float = 0.3
    l1_period: float = 17.0
    l1_damping: float = 0.75

    def __post_init__(self) -> None:
        positive = (
            "airspeed", "min_turn_radius", "max_climb", "max_sink", "min_airspeed",
            "takeoff_speed", "takeoff_accel", "brake_decel", "land_sink",
            "vertical_accel", "alt_gain", "roll_tau", "l1_period", "l1_damping",
        )
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"PlaneParams.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.min_airspeed <= self.airspeed <= self.max_airspeed:
            raise ValueError("PlaneParams needs min_airspeed <= airspeed <= max_airspeed")
        if self.takeoff_speed > self.max_airspeed:
            raise ValueError("PlaneParams.takeoff_speed must not exceed max_airspeed")

    @property
    def max_bank(self) -> float:
        """Bank limit (rad) at cruise airspeed: ``atan(V^2 / (g R_min))``."""
        return self.max_bank_at(self.airspeed)

    def max_bank_at(self, airspeed: float) -> float:
        return math.atan(airspeed * airspeed / (GRAVITY * self.min_turn_radius))

    def l1_distance(self, groundspeed: float) -> float:
        return self.l1_damping * self.l1_period * groundspeed / math.pi


@dataclass(frozen=True)
class CopterParams:
    """Multicopter limits (ArduCopter-like WPNAV_SPEED/ACCEL, PILOT_SPEED_UP/DN)."""

    max_speed: float = 10.0
    max_accel: float = 3.0
    max_climb: float = 3.0
    max_descent: float = 2.0
    max_yaw_rate: float = math.radians(90.0)
    #: vertical acceleration limit (m/s^2)
    max_accel_z: float = 2.5
    #: position-error gain of the square-root controller (1/s); the linear
    #: zone near the target is max_accel / gain^2 wide
    pos_gain: float = 1.0
    #: altitude-error gain (1/s)
    alt_gain: float = 1.0
    #: final descent speed (m/s) below land_slow_alt, like ArduCopter's LAND_SPEED
    land_speed: float = 0.5
    land_slow_alt: float = 10.0
    #: horizontal distance (m) within which a Land starts descending
    land_radius: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "max_speed", "max_accel", "max_climb", "max_descent", "max_yaw_rate",
            "max_accel_z", "pos_gain", "alt_gain", "land_speed", "land_radius",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"CopterParams.{name} must be > 0, got {getattr(self, name)!r}")
        if self.land_slow_alt < 0.0:
            raise ValueError("CopterParams.land_slow_alt must be >= 0")


# --------------------------------------------------------------------------
# Guidance commands (the autopilot picks one per step)
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Idle:
    """Stay put: brake to a stop on the ground; in the air a copter hovers,
    a plane flies wings-level holding altitude (it cannot stop)."""


@dataclass(frozen=True, slots=True)
class Takeoff:
    """Climb to ``alt``.  Plane: ground roll, then climb straight ahead."""

    alt: float


@dataclass(frozen=True, slots=True)
class FlyTo:
    """Go to ``(x, y)`` at ``alt``.

    Plane: L1 line following along ``prev -> (x, y)``, or direct-to when
    ``prev`` is None; ``speed`` is the airspeed (clamped to the plane's
    range).  Copter: straight to the target, stopping at it; ``speed`` is
    the horizontal speed limit.
    """

    x: float
    y: float
    alt: float
    prev: tuple[float, float] | None = None
    speed: float | None = None


@dataclass(frozen=True, slots=True)
class Loiter:
    """Plane: circle ``(x, y)`` at ``max(radius, min_turn_radius)``;
    copter: hold position at ``(x, y, alt)``."""

    x: float
    y: float
    alt: float
    radius: float
    clockwise: bool = True


@dataclass(frozen=True, slots=True)
class Land:
    """Copter: go to ``(x, y)``, descend there, touch down.  Plane: descend
    straight ahead (steering at ``(x, y)`` while it is ahead), then roll to a
    stop."""

    x: float
    y: float


Command: TypeAlias = Idle | Takeoff | FlyTo | Loiter | Land


# --------------------------------------------------------------------------
# Small float helpers (inlined where it matters)
# --------------------------------------------------------------------------


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def _approach(v: float, target: float, max_step: float) -> float:
    d = target - v
    if d > max_step:
        return v + max_step
    if d < -max_step:
        return v - max_step
    return target


def _wrap_pi(a: float) -> float:
    # math.remainder maps to [-pi, pi] with a single C call
    return math.remainder(a, _TWO_PI)


def _stop(s: VehicleState) -> None:
    s.ve = s.vn = s.vu = 0.0
    s.airspeed = 0.0
    s.yaw_rate = 0.0


# --------------------------------------------------------------------------
# Fixed wing
# --------------------------------------------------------------------------


class PlaneModel:
    """Constant-airspeed fixed wing with ArduPilot-style L1 guidance.

    Lateral guidance (Park, Deyst & How 2004, as implemented in ArduPilot's
    ``AP_L1_Control``): ``a = K V_g^2 / L1 * sin(Nu)`` with
    ``K = 4 damping^2`` (= 2 of the paper for damping 1/sqrt 2).  The
    demanded lateral acceleration is clamped to ``V^2 / R_min`` and turned
    into a bank command; the roll follows it with a first-order lag and is
    itself clamped to the bank limit, and the turn is coordinated
    (``yaw_rate = g tan(roll) / V``), so the air-relative radius is never
    below ``min_turn_radius``.

    Sign convention inside the guidance: a positive lateral acceleration is a
    turn to the right (clockwise, yaw increasing), and ``_cross(a, b)`` is
    ArduPilot's NE cross product ``a_n b_e - a_e b_n``, positive when ``b``
    lies to the right of ``a``.
    """

    __slots__ = (
        "params", "_v_cruise", "_v_min", "_v_max", "_r_min", "_k_l1", "_l1_gain",
        "_kx", "_kv", "_climb", "_sink", "_vacc", "_alt_gain", "_tau", "_spd_acc",
        "_to_speed", "_brake", "_land_sink", "_alpha_dt", "_alpha",
    )

    def __init__(self, params: PlaneParams | None = None) -> None:
        p = params if params is not None else PlaneParams()
        self.params = p
        self._v_cruise = p.airspeed
        self._v_min = p.min_airspeed
        self._v_max = p.max_airspeed
        self._r_min = p.min_turn_radius
        self._k_l1 = 4.0 * p.l1_damping * p.l1_damping
        # L1 = _l1_gain * groundspeed
        self._l1_gain = p.l1_damping * p.l1_period / math.pi
        omega = _TWO_PI / p.l1_period
        self._kx = omega * omega
        self._kv = 2.0 * p.l1_damping * omega
        self._climb = p.max_climb
        self._sink = p.max_sink
        self._vacc = p.vertical_accel
        self._alt_gain = p.alt_gain
        self._tau = p.roll_tau
        self._spd_acc = p.takeoff_accel
        self._to_speed = p.takeoff_speed
        self._brake = p.brake_decel
        self._land_sink = p.land_sink
        self._alpha_dt = -1.0
        self._alpha = 0.0

    # -- public -------------------------------------------------------------

    def reached(self, s: VehicleState, cmd: Command, acceptance_radius: float) -> bool:
        return reached(s, cmd, acceptance_radius, pass_line=True)

    def step(self, s: VehicleState, cmd: Command, dt: float, wind: tuple[float, float] = (0.0, 0.0)) -> None:
        """Advance ``s`` by ``dt`` seconds under ``cmd`` in steady ``wind``."""
        if s.crashed:
            _stop(s)
            return
        if dt <= 0.0:
            return
        we, wn = wind
        kind = type(cmd)
        if s.on_ground:
            self._ground(s, cmd, kind, dt, we, wn)
            return

        # -- airborne: choose lateral acceleration and altitude target -----
        v = s.airspeed
        gs_e = s.ve
        gs_n = s.vn
        v_target = self._v_cruise
        landing = False
        if kind is FlyTo:
            if cmd.speed is not None:
                v_target = _clamp(cmd.speed, self._v_min, self._v_max)
            if cmd.prev is None:
                a_lat = self._direct(s, cmd.x, cmd.y, gs_e, gs_n)
            else:
                a_lat = self._waypoint(s, cmd.prev[0], cmd.prev[1], cmd.x, cmd.y, gs_e, gs_n)
            alt_t = cmd.alt
        elif kind is Loiter:
            r = cmd.radius if cmd.radius > self._r_min else self._r_min
            a_lat = self._loiter(s, cmd.x, cmd.y, r, 1.0 if cmd.clockwise else -1.0, gs_e, gs_n)
            alt_t = cmd.alt
        elif kind is Takeoff:
            # straight ahead, wings level, until the autopilot moves on
            a_lat = 0.0
            alt_t = cmd.alt
        elif kind is Land:
            landing = True
            a_lat = self._land_steer(s, cmd.x, cmd.y, gs_e, gs_n)
            alt_t = 0.0
        else:  # Idle in the air: wings level, hold altitude
            a_lat = 0.0
            alt_t = s.alt

        # -- airspeed (constant in cruise; changes only on a speed command) --
        if v != v_target:
            v = _approach(v, v_target, self._spd_acc * dt)
        if v < 1.0:  # only reachable from a hand-built state; keeps divisions sane
            v = 1.0
        s.airspeed = v

        # -- roll: bank command from the lateral demand, lagged, limited ----
        a_max = v * v / self._r_min
        if a_lat > a_max:
            a_lat = a_max
        elif a_lat < -a_max:
            a_lat = -a_max
        roll_cmd = math.atan(a_lat / GRAVITY)
        if dt != self._alpha_dt:
            self._alpha_dt = dt
            self._alpha = 1.0 - math.exp(-dt / self._tau)
        roll = s.roll + (roll_cmd - s.roll) * self._alpha
        # the airspeed may have dropped since the last step: re-clamp so the
        # radius invariant holds at this step's speed too
        tan_max = a_max / GRAVITY
        tan_roll = math.tan(roll)
        if tan_roll > tan_max:
            roll = math.atan(tan_max)
            tan_roll = tan_max
        elif tan_roll < -tan_max:
            roll = -math.atan(tan_max)
            tan_roll = -tan_max
        s.roll = roll
        yaw_rate = GRAVITY * tan_roll / v
        s.yaw_rate = yaw_rate
        # midpoint heading: the chord of the arc flown this step
        yaw_mid = s.yaw + 0.5 * yaw_rate * dt
        s.yaw = _wrap_pi(s.yaw + yaw_rate * dt)

        # -- vertical ---------------------------------------------------------
        if landing:
            vu_cmd = -self._land_sink
        else:
            vu_cmd = self._alt_gain * (alt_t - s.alt)
            if vu_cmd > self._climb:
                vu_cmd = self._climb
            elif vu_cmd < -self._sink:
                vu_cmd = -self._sink
        vu = _approach(s.vu, vu_cmd, self._vacc * dt)
        s.vu = vu
        s.pitch = math.atan2(vu, v)

        # -- integrate ----------------------------------------------------------
        ve = v * math.sin(yaw_mid) + we
        vn = v * math.cos(yaw_mid) + wn
        s.ve = ve
        s.vn = vn
        s.x += ve * dt
        s.y += vn * dt
        s.distance_flown += math.sqrt(ve * ve + vn * vn) * dt
        alt = s.alt + vu * dt
        if alt <= 0.0:
            alt = 0.0
            if landing:
                # touchdown: keep the ground speed along the nose and roll out
                s.on_ground = True
                s.vu = 0.0
                s.roll = 0.0
                s.pitch = 0.0
                s.yaw_rate = 0.0
                gs = ve * math.sin(s.yaw) + vn * math.cos(s.yaw)
                gs = gs if gs > 0.0 else 0.0
                s.ve = gs * math.sin(s.yaw)
                s.vn = gs * math.cos(s.yaw)
            else:
                # flying into the ground is a crash, not a landing
                s.crashed = True
                _stop(s)
        s.alt = alt

    # -- ground -------------------------------------------------------------

    def _ground(self, s: VehicleState, cmd: Command, kind: type, dt: float, we: float, wn: float) -> None:
        sy = math.sin(s.yaw)
        cy = math.cos(s.yaw)
        gs = s.ve * sy + s.vn * cy
        # the wheels cancel crosswind; only the wind along the nose changes airspeed
        w_along = we * sy + wn * cy
        if kind is Takeoff and cmd.alt > 0.0:
            gs += self._spd_acc * dt
            air = gs - w_along
            if air >= self._to_speed:
                # rotate: the air now carries the aircraft; the first airborne
                # step adds the crosswind component to the ground velocity
                s.on_ground = False
                s.airspeed = air
                s.vu = 0.0
        else:
            # Idle, a finished landing, or anything but a takeoff: brake.
            # (A plane on the ground needs a Takeoff before a FlyTo.)
            gs = gs - self._brake * dt
            if gs < 0.0:
                gs = 0.0
            air = gs - w_along
        if s.on_ground:
            s.airspeed = air if air > 0.0 else 0.0
        s.ve = gs * sy
        s.vn = gs * cy
        s.x += s.ve * dt
        s.y += s.vn * dt
        s.distance_flown += gs * dt
        s.roll = 0.0
        s.pitch = 0.0
        s.yaw_rate = 0.0

    # -- L1 guidance ----------------------------------------------------------

    def _gs_vector(self, s: VehicleState, gs_e: float, gs_n: float) -> tuple[float, float, float]:
        gs = math.sqrt(gs_e * gs_e + gs_n * gs_n)
        if gs < 0.1:
            # as ArduPilot: a tiny vector along the nose when there is no track
            gs = 0.1
            gs_e = 0.1 * math.sin(s.yaw)
            gs_n = 0.1 * math.cos(s.yaw)
        return gs_e, gs_n, gs

    def _nu_to_accel(self, s: VehicleState, nu: float, gs: float, l1: float) -> float:
        # ArduPilot's _prevent_indecision, stateless: with the target nearly
        # behind, keep turning the way the aircraft is already banked instead
        # of hunting left-right while flying away
        if (nu > 0.9 * math.pi or nu < -0.9 * math.pi) and nu * s.roll < 0.0:
            nu = -nu
        if nu > _HALF_PI:
            nu = _HALF_PI
        elif nu < -_HALF_PI:
            nu = -_HALF_PI
        return self._k_l1 * gs * gs / l1 * math.sin(nu)

    def _waypoint(self, s: VehicleState, ax: float, ay: float, bx: float, by: float,
                  gs_e: float, gs_n: float) -> float:
        """ArduPilot ``AP_L1_Control::update_waypoint`` (without the integrator:
        the stub has no steady disturbance that would need one)."""
        gs_e, gs_n, gs = self._gs_vector(s, gs_e, gs_n)
        l1 = self._l1_gain * gs
        ab_e = bx - ax
        ab_n = by - ay
        ab_len = math.sqrt(ab_e * ab_e + ab_n * ab_n)
        if ab_len < 1e-6:
            return self._direct(s, bx, by, gs_e, gs_n)
        ab_e /= ab_len
        ab_n /= ab_len
        a_e = s.x - ax
        a_n = s.y - ay
        wp_a_dist = math.sqrt(a_e * a_e + a_n * a_n)
        along = a_e * ab_e + a_n * ab_n
        if wp_a_dist > l1 and along / (wp_a_dist if wp_a_dist > 1.0 else 1.0) < -0.7071:
            # far behind A: fly to A first
            return self._direct(s, ax, ay, gs_e, gs_n)
        if along > ab_len + gs * 3.0:
            # more than 3 s past B: head back to B
            return self._direct(s, bx, by, gs_e, gs_n)
        # cross-track error, positive when left of the track (turn right)
        xtrack = a_n * ab_e - a_e * ab_n
        xvel = gs_n * ab_e - gs_e * ab_n
        lvel = gs_e * ab_e + gs_n * ab_n
        nu2 = math.atan2(xvel, lvel)
        sin_nu1 = xtrack / (l1 if l1 > 0.1 else 0.1)
        # capture the track at no more than 45 degrees, as ArduPilot
        if sin_nu1 > 0.7071:
            sin_nu1 = 0.7071
        elif sin_nu1 < -0.7071:
            sin_nu1 = -0.7071
        return self._nu_to_accel(s, math.asin(sin_nu1) + nu2, gs, l1)

    def _direct(self, s: VehicleState, bx: float, by: float, gs_e: float, gs_n: float) -> float:
        """Fly to the point ``B``.

        Far away this is ArduPilot's fly-to-point branch (L1 pursuit).  Close
        in, pure L1 pursuit is lazy (its radius ``L1 / (K sin Nu)`` grows
        when ``Nu`` is small) and lets the target slip inside the turn circle,
        after which the aircraft orbits it for ever.  So the demand is at
        least that of the arc through ``B`` tangent to the track,
        ``2 V^2 sin(Nu) / d``; and when even that needs more than the bank
        limit (``B`` inside the minimum turn circle on its side) the aircraft
        flies straight until ``B`` falls outside, then turns onto it.
        """
        gs_e, gs_n, gs = self._gs_vector(s, gs_e, gs_n)
        l1 = self._l1_gain * gs
        r_e = bx - s.x
        r_n = by - s.y
        d = math.sqrt(r_e * r_e + r_n * r_n)
        if d < 1e-6:
            return 0.0
        xvel = gs_n * r_e - gs_e * r_n  # > 0: target to the right
        lvel = gs_e * r_e + gs_n * r_n
        nu = math.atan2(xvel, lvel)
        sin_nu = xvel / (gs * d)
        # 2 R_guard sin|Nu| > d  <=>  B inside the guard circle on its side;
        # the 2 % margin covers the roll lag and wind
        if 2.04 * self._r_min * abs(sin_nu) > d:
            return 0.0
        a = self._nu_to_accel(s, nu, gs, l1)
        if lvel > 0.0:
            a_arc = 2.0 * gs * gs * sin_nu / d
            if abs(a_arc) > abs(a):
                a = a_arc
        return a

    def _loiter(self, s: VehicleState, cx: float, cy: float, radius: float, direction: float,
                gs_e: float, gs_n: float) -> float:
        """ArduPilot ``AP_L1_Control::update_loiter``: L1 capture outside the
        circle, PD on the radial error plus the centripetal term on it."""
        gs_e, gs_n, gs = self._gs_vector(s, gs_e, gs_n)
        l1 = self._l1_gain * gs
        a_e = s.x - cx
        a_n = s.y - cy
        dist = math.sqrt(a_e * a_e + a_n * a_n)
        if dist > 0.1:
            u_e = a_e / dist
            u_n = a_n / dist
        else:
            # on the centre: pretend we are just behind it along the track
            u_e = -gs_e / gs
            u_n = -gs_n / gs
        xvel_cap = u_n * gs_e - u_e * gs_n   # tangential velocity, + clockwise
        lvel_cap = -(gs_e * u_e + gs_n * u_n)  # radial velocity, + inbound
        nu = math.atan2(xvel_cap, lvel_cap)
        a_cap = self._nu_to_accel(s, nu, gs, l1)
        xvel_circ = -lvel_cap
        xerr_circ = dist - radius
        a_pd = xerr_circ * self._kx + xvel_circ * self._kv
        v_tan = xvel_cap * direction
        if lvel_cap < 0.0 and v_tan < 0.0 and a_pd < 0.0:
            # flying outbound the wrong way round: never let PD turn us outward
            a_pd = 0.0
        r_ctr = radius + xerr_circ
        if r_ctr < 0.5 * radius:
            r_ctr = 0.5 * radius
        a_circ = direction * (a_pd + v_tan * v_tan / r_ctr)
        if xerr_circ > 0.0 and direction * a_cap < direction * a_circ:
            return a_cap
        return a_circ

    def _land_steer(self, s: VehicleState, x: float, y: float, gs_e: float, gs_n: float) -> float:
        # steer at the landing point while it is ahead; once it is abeam or
        # behind, hold the heading (descend straight ahead)
        if (x - s.x) * gs_e + (y - s.y) * gs_n <= 0.0:
            return 0.0
        return self._direct(s, x, y, gs_e, gs_n)


# --------------------------------------------------------------------------
# Multicopter
# --------------------------------------------------------------------------


class CopterModel:
    """Position-controlled multicopter.

    Horizontal: the desired velocity points at the target with the speed of
    ArduPilot's square-root controller (linear near the target, then
    ``sqrt(2 a d)`` so it can always stop within the acceleration limit, capped
    by the speed limit); the velocity moves toward it by at most
    ``max_accel * dt`` (vector norm).  Vertical: P on altitude, rate limited
    by ``max_climb``/``max_descent`` and slewed by ``max_accel_z``.  Yaw
    turns toward the velocity at up to ``max_yaw_rate``; roll and pitch are
    the tilt that would produce the horizontal acceleration (for telemetry
    only).  Wind is ignored for motion (see the module docstring).

    On the ground, any command with a target altitude above 0 (Takeoff,
    FlyTo, Loiter) lifts off; Idle and Land keep it down.  (A plane, by
    contrast, needs a Takeoff: it brakes on the ground under anything else.)
    """

    __slots__ = (
        "params", "_vmax", "_acc", "_acc_prof", "_climb", "_descent", "_yaw_rate",
        "_acc_z", "_kp", "_kz", "_lin", "_land_speed", "_land_slow", "_land_r",
    )

    def __init__(self, params: CopterParams | None = None) -> None:
        p = params if params is not None else CopterParams()
        self.params = p
        self._vmax = p.max_speed
        self._acc = p.max_accel
        # plan the stopping profile with a fifth of the acceleration in
        # reserve, for steering toward the target while braking and for the
        # one-step lag of the discrete update, so the stop does not overshoot
        self._acc_prof = 0.8 * p.max_accel
        self._climb = p.max_climb
        self._descent = p.max_descent
        self._yaw_rate = p.max_yaw_rate
        self._acc_z = p.max_accel_z
        self._kp = p.pos_gain
        self._kz = p.alt_gain
        self._lin = self._acc_prof / (p.pos_gain * p.pos_gain)
        self._land_speed = p.land_speed
        self._land_slow = p.land_slow_alt
        self._land_r = p.land_radius

    def reached(self, s: VehicleState, cmd: Command, acceptance_radius: float) -> bool:
        # ArduCopter accepts a waypoint by radius only
        return reached(s, cmd, acceptance_radius, pass_line=False)

    def _speed_for(self, d: float, dt: float) -> float:
        """ArduPilot ``sqrt_controller`` on distance ``d`` >= 0."""
        if d > self._lin:
            v = math.sqrt(2.0 * self._acc_prof * (d - 0.5 * self._lin))
        else:
            v = self._kp * d
        # never ask for more than closes the gap in one step
        lim = d / dt
        return v if v < lim else lim

    def step(self, s: VehicleState, cmd: Command, dt: float, wind: tuple[float, float] = (0.0, 0.0)) -> None:
        """Advance ``s`` by ``dt`` seconds under ``cmd``."""
        if s.crashed:
            _stop(s)
            return
        if dt <= 0.0:
            return
        kind = type(cmd)
        tx = ty = 0.0
        has_target = False
        vmax = self._vmax
        alt_t = s.alt
        descend = False
        if kind is FlyTo:
            tx, ty, alt_t, has_target = cmd.x, cmd.y, cmd.alt, True
            if cmd.speed is not None and 0.0 < cmd.speed < vmax:
                vmax = cmd.speed
        elif kind is Loiter:
            tx, ty, alt_t, has_target = cmd.x, cmd.y, cmd.alt, True
        elif kind is Takeoff:
            alt_t = cmd.alt
        elif kind is Land:
            tx, ty, has_target = cmd.x, cmd.y, True
            dx = cmd.x - s.x
            dy = cmd.y - s.y
            descend = dx * dx + dy * dy <= self._land_r * self._land_r

        if s.on_ground:
            if kind is Land or kind is Idle or alt_t <= 0.0:
                _stop(s)
                s.roll = s.pitch = 0.0
                return
            s.on_ground = False  # lift off: motors up, climb starts below

        # -- horizontal -------------------------------------------------------
        ve0 = s.ve
        vn0 = s.vn
        if has_target:
            dx = tx - s.x
            dy = ty - s.y
            d = math.sqrt(dx * dx + dy * dy)
            if d > 1e-9:
                sp = self._speed_for(d, dt)
                if sp > vmax:
                    sp = vmax
                de = sp * dx / d
                dn = sp * dy / d
            else:
                de = dn = 0.0
        else:
            de = dn = 0.0
        ae = de - ve0
        an = dn - vn0
        amag = math.sqrt(ae * ae + an * an)
        lim = self._acc * dt
        if amag > lim:
            k = lim / amag
            ae *= k
            an *= k
        ve = ve0 + ae
        vn = vn0 + an
        s.ve = ve
        s.vn = vn
        # trapezoidal position update: exact for the piecewise-constant
        # acceleration, so the stopping distance matches the profile
        s.x += 0.5 * (ve0 + ve) * dt
        s.y += 0.5 * (vn0 + vn) * dt
        sp_now = math.sqrt(ve * ve + vn * vn)
        s.distance_flown += 0.5 * (math.sqrt(ve0 * ve0 + vn0 * vn0) + sp_now) * dt
        we, wn = wind
        s.airspeed = math.hypot(ve - we, vn - wn)

        # -- yaw toward the velocity ------------------------------------------
        if sp_now > 0.5:
            err = _wrap_pi(math.atan2(ve, vn) - s.yaw)
            ymax = self._yaw_rate * dt
            if err > ymax:
                err = ymax
            elif err < -ymax:
                err = -ymax
            s.yaw = _wrap_pi(s.yaw + err)
            s.yaw_rate = err / dt
        else:
            s.yaw_rate = 0.0

        # tilt that produces this acceleration (body frame, telemetry only)
        sy = math.sin(s.yaw)
        cy = math.cos(s.yaw)
        a_fwd = (ae * sy + an * cy) / dt
        a_right = (ae * cy - an * sy) / dt
        s.pitch = -math.atan(a_fwd / GRAVITY)
        s.roll = math.atan(a_right / GRAVITY)

        # -- vertical -----------------------------------------------------------
        if kind is Land:
            if descend:
                vu_cmd = -(self._descent if s.alt > self._land_slow else self._land_speed)
            else:
                vu_cmd = 0.0
        else:
            vu_cmd = self._kz * (alt_t - s.alt)
            if vu_cmd > self._climb:
                vu_cmd = self._climb
            elif vu_cmd < -self._descent:
                vu_cmd = -self._descent
        vu0 = s.vu
        vu = _approach(vu0, vu_cmd, self._acc_z * dt)
        alt = s.alt + 0.5 * (vu0 + vu) * dt
        if alt <= 0.0:
            alt = 0.0
            vu = 0.0
            if kind is Land:
                s.on_ground = True
                _stop(s)
                s.roll = s.pitch = 0.0
        s.vu = vu
        s.alt = alt


# --------------------------------------------------------------------------
# Completion test
# --------------------------------------------------------------------------


def reached(s: VehicleState, cmd: Command, acceptance_radius: float, *, pass_line: bool = True) -> bool:
    """Whether ``cmd`` is complete for ``s``.

    * ``FlyTo``: within ``acceptance_radius`` (horizontal), or, with
      ``pass_line`` (planes, as ArduPlane's "passed the waypoint") and a
      ``prev``, past the line through the target perpendicular to the leg.
      A direct-to (``prev`` None) has no leg, so only the radius counts;
      the plane's direct-to guidance always flies through the target.
    * ``Takeoff``: airborne and altitude within 1 m of the target.
    * ``Land``: on the ground and stopped.
    * ``Idle``: always complete; ``Loiter``: never.

    Copters should call with ``pass_line=False`` (or use
    ``CopterModel.reached``): ArduCopter accepts by radius only.
    """
    kind = type(cmd)
    if kind is FlyTo:
        dx = cmd.x - s.x
        dy = cmd.y - s.y
        if dx * dx + dy * dy <= acceptance_radius * acceptance_radius:
            return True
        if pass_line and cmd.prev is not None:
            le = cmd.x - cmd.prev[0]
            ln = cmd.y - cmd.prev[1]
            if le * le + ln * ln > 1e-12:
                # past the target along the leg
                return (s.x - cmd.x) * le + (s.y - cmd.y) * ln >= 0.0
        return False
    if kind is Takeoff:
        return (not s.on_ground) and abs(s.alt - cmd.alt) <= 1.0
    if kind is Land:
        return s.on_ground and s.ve * s.ve + s.vn * s.vn < 1e-6
    if kind is Idle:
        return True
    return False
