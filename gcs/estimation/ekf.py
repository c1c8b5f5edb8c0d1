"""One Kalman filter per vehicle: position, velocity, GPS bias, heading, yaw rate, altitude (a pure module).

State (local ENU metres about the mission home, MATH angles as in
`gcs.geometry.dubins`: radians counter-clockwise from east)::

    0 x   1 y   2 vx   3 vy   4 bx   5 by   6 psi   7 r   8 z   9 vz

``(x, y)`` is the vehicle's *true* position, ``(bx, by)`` the slowly
wandering error that every position message of that vehicle shares (its
GPS bias), ``psi`` the heading (where the nose points, not the ground
track: wind crab and copters decouple the two) and ``r = dpsi/dt``.

Why this state (docs/estimation.md has the long form):

* Every position message a vehicle sends -- GLOBAL_POSITION_INT,
  LOCAL_POSITION_NED (the autopilot's own filter) and GPS_RAW_INT (the
  receiver) -- measures ``x + b``: the autopilot cannot see its receiver's
  bias either.  ``b`` is therefore unobservable from the messages; what
  makes the filter consistent is to carry it as a first-order Gauss-Markov
  state with its stationary prior, so the position covariance honestly
  contains the few metres nobody can remove.  Inflating R instead would
  be wrong twice: the bias is not white (averaging does not shrink it) and
  it would blur the velocity/heading fusion.
* Constant velocity (white acceleration) rather than a coordinated-turn
  ``[x, y, psi, V]``: the messages carry velocity directly, at 10 Hz and
  to cm/s, so the motion model only bridges 0.1 s; tying the track to the
  heading would be wrong for copters and for planes in wind.
* ``psi`` with ``r`` (white yaw acceleration): ATTITUDE carries both, and
  the rate state is what lets the filter average 1-degree heading noise
  through a turn without lag.
* ``z`` (m up from the tracker's datum: the frame's altitude, MSL like the
  messages' ``alt``) with ``vz`` (white vertical acceleration): GPS_RAW_INT's
  altitude weighted by its ``v_acc``, or by its VDOP (``epv``) times the
  UERE, as ``h_acc`` and ``eph`` weight the horizontal fix;
  GLOBAL_POSITION_INT's altitude and climb rate; LOCAL_POSITION_NED's
  ``z``.  The map is 2-D and reads no altitude; `Pose` carries it for its
  callers (`gcs.fleet.mapping.LiveMapper.pose`).  No vertical bias is
  carried: the white claim is taken whole (the stub's vertical GPS error is
  white).

Every model and measurement is then linear, so this is a linear Kalman
filter (`filterpy.kalman.KalmanFilter`, the EKF with exact Jacobians): the
one nonlinearity, the 2*pi wrap of heading, is handled by bringing each
heading measurement to within pi of the prediction before the update and
wrapping the state after it.  Time is the vehicle's message time (s); the
filter never reads a clock.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import KalmanFilter
from filterpy.kalman import predict as kf_predict
from numpy.typing import NDArray

__all__ = [
    "IBX",
    "IBY",
    "IPSI",
    "IR",
    "IVX",
    "IVY",
    "IVZ",
    "IX",
    "IY",
    "IZ",
    "EkfCounters",
    "EkfSettings",
    "HeadingMeasurement",
    "Pose",
    "PositionMeasurement",
    "VehicleEkf",
    "wrap_pi",
]

F64 = NDArray[np.float64]
IX, IY, IVX, IVY, IBX, IBY, IPSI, IR, IZ, IVZ = range(10)
N = 10
TWO_PI = 2.0 * math.pi


def wrap_pi(a: float) -> float:
    """Angle in [-pi, pi) (floor-based: ``math.fmod`` keeps the sign)."""
    return a - TWO_PI * math.floor((a + math.pi) / TWO_PI)


@dataclass(frozen=True, slots=True)
class EkfSettings:
    """Process and default measurement noise (1-sigma values, SI units).

    Defaults match DESIGN.md "Stub noise defaults" and are what a small
    autopilot with a single-band GPS receiver delivers; docs/estimation.md
    says where each comes from.
    """

    #: white acceleration spectral density sqrt(q), m/s^2/sqrt(Hz): a plane banking into a 40 m turn at
    #: 15 m/s pulls 5.6 m/s^2 within about a second; with velocity measured at 10 Hz this only bridges 0.1 s
    accel_sigma: float = 3.0
    #: white vertical acceleration sqrt(q), m/s^2/sqrt(Hz): climb-outs and a copter's take-off
    vert_accel_sigma: float = 2.0
    #: white yaw acceleration sqrt(q), rad/s^2/sqrt(Hz), on top of the rate-jump term of `_rate_step`
    #: (which carries a copter's yaw snaps and a plane's roll-in): fitted on stub flights, 0.02-0.1 all
    #: consistent, 0.05 best (heading NEES ~0.9)
    yaw_accel_sigma: float = 0.05
    #: GPS bias (shared by every position message): stationary 1-sigma per axis, m ...
    bias_sigma_m: float = 2.5
    #: ... and its Gauss-Markov time constant, s (multipath/ionosphere wander over minutes)
    bias_tau_s: float = 300.0
    #: GLOBAL_POSITION_INT / LOCAL_POSITION_NED position noise beyond the bias, m (the autopilot's own
    #: filter is smooth; 1e-7 deg quantisation is 1 cm) and velocity noise, m/s
    fused_pos_sigma_m: float = 0.3
    fused_vel_sigma_mps: float = 0.15
    #: ... their altitude (baro and GPS fused on board) and climb-rate noise, m and m/s
    fused_alt_sigma_m: float = 0.5
    fused_vz_sigma_mps: float = 0.2
    #: GPS_RAW_INT: the white part of the receiver's claimed accuracy is sqrt(h_acc^2 - bias_sigma^2),
    #: floored here (the receiver's h_acc covers bias + noise; the bias is already a state), m
    gps_white_min_m: float = 0.5
    #: metres per unit of HDOP (VDOP) when only eph (epv), DOP x 100, is known (user equivalent range error)
    gps_uere_m: float = 1.0
    #: GPS_RAW_INT velocity noise when vel_acc is not sent, m/s
    gps_vel_sigma_mps: float = 0.3
    #: ATTITUDE yaw / GLOBAL_POSITION_INT hdg noise, deg (an AHRS with a magnetometer: about 1 deg)
    heading_sigma_deg: float = 1.0
    #: ATTITUDE yawspeed noise, rad/s (gyro noise after the autopilot's filtering)
    yaw_rate_sigma: float = 0.005
    #: first-fix priors for what the first message does not carry
    init_vel_sigma_mps: float = 20.0
    init_yaw_rate_sigma: float = 0.5
    #: innovation gate: a measurement whose NIS exceeds the chi-square quantile 1 - gate_p for its
    #: dimension is refused (a glitch), and after `gate_reset_after` refusals in a row the filter
    #: restarts from the next one (a real jump: the track was lost)
    gate_p: float = 1e-6
    gate_reset_after: int = 10
    #: posteriors kept for poses asked in the recent past (range messages late on the link), s
    history_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("accel_sigma", "vert_accel_sigma", "fused_alt_sigma_m", "fused_vz_sigma_mps",
                     "yaw_accel_sigma", "bias_sigma_m", "bias_tau_s", "fused_pos_sigma_m",
                     "fused_vel_sigma_mps", "gps_white_min_m", "gps_uere_m", "gps_vel_sigma_mps",
                     "heading_sigma_deg", "yaw_rate_sigma", "init_vel_sigma_mps", "init_yaw_rate_sigma",
                     "history_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"EkfSettings.{name} must be finite and >= 0, got {v!r}")
        for name in ("bias_tau_s", "fused_pos_sigma_m", "fused_vel_sigma_mps", "fused_alt_sigma_m",
                     "fused_vz_sigma_mps", "gps_white_min_m",
                     "heading_sigma_deg", "yaw_rate_sigma"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"EkfSettings.{name} must be > 0 (a zero sigma makes S singular)")
        if not 0.0 < self.gate_p < 1.0:
            raise ValueError("EkfSettings.gate_p must be in (0, 1)")

    @property
    def heading_sigma_rad(self) -> float:
        return math.radians(self.heading_sigma_deg)


@dataclass(frozen=True, slots=True)
class Pose:
    """The filter's estimate at ``t``: true position (m, ENU), heading (math rad), velocity (m/s).

    ``cov`` is the 3x3 covariance of ``(x, y, psi)``; it includes the GPS
    bias nobody can observe, so it is the honest error of ``(x, y)``
    against the truth.  ``cov_rel`` is the same without the bias part:
    the error of the position relative to the vehicle's own GPS frame,
    which is what matters for the *shape* of what one vehicle maps over a
    few seconds (the bias shifts all of it together).

    ``z`` (m up from the frame's altitude), ``vz`` (m/s) and ``var_z`` (m^2)
    are NaN until a message has carried an altitude.
    """

    t: float
    x: float
    y: float
    psi: float
    vx: float
    vy: float
    cov: F64
    cov_rel: F64
    yaw_rate: float = 0.0
    z: float = math.nan
    vz: float = math.nan
    var_z: float = math.nan


@dataclass(frozen=True, slots=True)
class PositionMeasurement:
    """A horizontal position (and optionally velocity) in local ENU, from one message.

    ``sigma_pos`` is the white noise per axis beyond the shared bias (m);
    velocity is used when ``vx`` and ``vy`` are finite, altitude ``z`` (m up,
    ``sigma_z``) and climb rate ``vz`` (``sigma_vz``) when finite.
    """

    t: float
    x: float
    y: float
    sigma_pos: float
    vx: float = math.nan
    vy: float = math.nan
    sigma_vel: float = math.nan
    source: str = "position"
    z: float = math.nan
    sigma_z: float = math.nan
    vz: float = math.nan
    sigma_vz: float = math.nan


@dataclass(frozen=True, slots=True)
class HeadingMeasurement:
    """Heading (math rad) and optionally yaw rate (math rad/s, NaN if absent)."""

    t: float
    psi: float
    sigma_psi: float
    rate: float = math.nan
    sigma_rate: float = math.nan
    source: str = "heading"


@dataclass
class EkfCounters:
    predicts: int = 0
    updates: dict[str, int] = field(default_factory=dict)
    gated: dict[str, int] = field(default_factory=dict)
    resets: int = 0  # the horizontal track or the heading restarted (a lost track, a reboot)
    alt_resets: int = 0  # the altitude restarted after a run of refused altitudes (another datum)
    #: sum and count of NIS per source: on real data (no truth) mean NIS ~ its dimension says the
    #: noise settings fit
    nis_sum: dict[str, float] = field(default_factory=dict)
    nis_dof: dict[str, int] = field(default_factory=dict)

    def mean_nis_per_dof(self, source: str) -> float:
        n = self.nis_dof.get(source, 0)
        return self.nis_sum.get(source, 0.0) / n if n else math.nan


def _chi2_quantile(p_upper: float, dof: int) -> float:
    """Upper quantile of chi-square for small dof (scipy is a filterpy dependency)."""
    from scipy.stats import chi2

    return float(chi2.isf(p_upper, dof))


_H_POS = np.zeros((2, N))
_H_POS[0, IX] = _H_POS[0, IBX] = 1.0
_H_POS[1, IY] = _H_POS[1, IBY] = 1.0
_H_POSVEL = np.zeros((4, N))
_H_POSVEL[:2] = _H_POS
_H_POSVEL[2, IVX] = 1.0
_H_POSVEL[3, IVY] = 1.0
_H_PSI = np.zeros((1, N))
_H_PSI[0, IPSI] = 1.0
_H_PSIR = np.zeros((2, N))
_H_PSIR[0, IPSI] = 1.0
_H_PSIR[1, IR] = 1.0
_I3 = np.eye(3)
# rows (x, y, psi) of the state, and the reported-position rows (x + b) for cov_rel
_POSE_ROWS = np.array([IX, IY, IPSI])
_T_REL = np.zeros((3, N))
_T_REL[0, IX] = _T_REL[0, IBX] = 1.0
_T_REL[1, IY] = _T_REL[1, IBY] = 1.0
_T_REL[2, IPSI] = 1.0


def _gain_z(a: float, b: float, c: float, r: float, y: float) -> tuple[float, ...]:
    """A Kalman update of the block P = [[a, b], [b, c]] by z alone (variance r, innovation y):
    (NIS, the state's step dz, dvz, and the posterior a, b, c).

    Scalars, not numpy: numpy's small-array calls made the 2x2 update cost more than the whole
    horizontal one (+50-75 us a GLOBAL_POSITION_INT in benchmarks/bench_estimation.py).
    """
    s = a + r
    return y * y / s, a / s * y, b / s * y, a * r / s, b * r / s, c - b * b / s


def _gain_z_vz(a: float, b: float, c: float, r1: float, r2: float, y1: float, y2: float) -> tuple[float, ...]:
    """`_gain_z` by z and vz (variances r1, r2, innovations y1, y2): K = P S^-1, and the posterior
    (I - K) P, which for H = I is R S^-1 P (symmetric as written)."""
    s11, s22 = a + r1, c + r2
    det = s11 * s22 - b * b
    nis = (s22 * y1 * y1 - 2.0 * b * y1 * y2 + s11 * y2 * y2) / det
    k11, k12 = (a * s22 - b * b) / det, b * r1 / det
    k21, k22 = b * r2 / det, (c * s11 - b * b) / det
    return (nis, k11 * y1 + k12 * y2, k21 * y1 + k22 * y2,
            r1 * (s22 * a - b * b) / det, r1 * r2 * b / det, r2 * (s11 * c - b * b) / det)


class VehicleEkf:
    """The filter of one vehicle.  Not initialised until its first position and first heading.

    ``predict_to(t)`` moves the state forward (never back: a measurement
    older than the state is the caller's to refuse); ``update_position``
    and ``update_heading`` take typed measurements at or after the state's
    time; ``pose(t)`` is side-effect free at any time from the recent past
    (`EkfSettings.history_s`) on.
    """

    def __init__(self, settings: EkfSettings | None = None) -> None:
        self.settings = settings if settings is not None else EkfSettings()
        s = self.settings
        self.kf = KalmanFilter(dim_x=N, dim_z=2)
        self.kf.x = np.zeros(N)
        self.kf.P = np.eye(N)
        self.t: float = math.nan
        self.has_position = False
        self.has_heading = False
        self.has_altitude = False
        self._t_altitude = math.inf  # the first altitude: poses before it have none
        self.counters = EkfCounters()
        self._gate = {d: _chi2_quantile(s.gate_p, d) for d in (1, 2, 4)}
        self._gated_run = {"position": 0, "heading": 0, "altitude": 0}
        self._t_rate: float | None = None  # time of the last yaw-rate measurement
        self._history: deque[tuple[float, F64, F64]] = deque()
        self._history_t: list[float] = []  # rebuilt lazily for bisect
        self._q_a = s.accel_sigma ** 2
        self._q_z = s.vert_accel_sigma ** 2
        self._q_r = s.yaw_accel_sigma ** 2

    # ------------------------------------------------------------------ state

    @property
    def ready(self) -> bool:
        """Position and heading both initialised: poses mean something."""
        return self.has_position and self.has_heading

    def reset(self) -> None:
        """Forget everything (a vehicle reboot, or a track lost for good)."""
        self.kf.x = np.zeros(N)
        self.kf.P = np.eye(N)
        self.t = math.nan
        self.has_position = self.has_heading = self.has_altitude = False
        self._t_altitude = math.inf
        self._gated_run = {"position": 0, "heading": 0, "altitude": 0}
        self._t_rate = None
        self._history.clear()
        self.counters.resets += 1

    # ------------------------------------------------------------------ model

    def _model(self, dt: float) -> tuple[F64, F64]:
        """F and Q over ``dt`` (exact discretisation of the continuous models)."""
        s = self.settings
        F = np.eye(N)
        Q = np.zeros((N, N))
        F[IX, IVX] = F[IY, IVY] = F[IZ, IVZ] = dt
        F[IPSI, IR] = dt
        dt2, dt3 = dt * dt, dt * dt * dt
        # white acceleration: [[dt^3/3, dt^2/2], [dt^2/2, dt]] q per axis
        for p, v, qa in ((IX, IVX, self._q_a), (IY, IVY, self._q_a), (IZ, IVZ, self._q_z)):
            Q[p, p] = qa * dt3 / 3.0
            Q[p, v] = Q[v, p] = qa * dt2 / 2.0
            Q[v, v] = qa * dt
        qr = self._q_r
        Q[IPSI, IPSI] = qr * dt3 / 3.0
        Q[IPSI, IR] = Q[IR, IPSI] = qr * dt2 / 2.0
        Q[IR, IR] = qr * dt
        # first-order Gauss-Markov bias, exact: phi = e^{-dt/tau}, Q = sigma^2 (1 - phi^2) keeps the
        # stationary variance whatever the message rate
        phi = math.exp(-dt / s.bias_tau_s)
        F[IBX, IBX] = F[IBY, IBY] = phi
        Q[IBX, IBX] = Q[IBY, IBY] = s.bias_sigma_m ** 2 * (1.0 - phi * phi)
        return F, Q

    def predict_to(self, t: float) -> None:
        """Move the state to ``t`` (s).  ``t`` before the state's time raises: the filter does not go back."""
        if not math.isfinite(t):
            raise ValueError(f"predict_to: t={t!r} is not finite")
        if math.isnan(self.t):
            self.t = t
            return
        dt = t - self.t
        if dt < 0.0:
            raise ValueError(f"predict_to: t={t} is before the filter's time {self.t}")
        if dt == 0.0:
            return
        F, Q = self._model(dt)
        self.kf.predict(F=F, Q=Q)
        self.kf.x[IPSI] = wrap_pi(float(self.kf.x[IPSI]))
        self.t = t
        self.counters.predicts += 1

    # ------------------------------------------------------------------ updates

    def _gated(self, kind: str, source: str, z: F64, H: F64, R: F64) -> bool:
        """NIS gate before the update; counts NIS for the consistency diagnostics."""
        kf = self.kf
        y = z - H @ kf.x
        S = H @ kf.P @ H.T + R
        return self._refused(kind, source, float(y @ np.linalg.solve(S, y)), len(z))

    def _refused(self, kind: str, source: str, nis: float, dof: int) -> bool:
        if nis > self._gate[dof]:
            c = self.counters.gated
            c[source] = c.get(source, 0) + 1
            self._gated_run[kind] += 1
            return True
        self._gated_run[kind] = 0
        c = self.counters
        c.nis_sum[source] = c.nis_sum.get(source, 0.0) + nis
        c.nis_dof[source] = c.nis_dof.get(source, 0) + dof
        return False

    def _update(self, kind: str, source: str, z: F64, H: F64, R: F64) -> bool:
        if self._gated(kind, source, z, H, R):
            return False  # after gate_reset_after of these in a row the next one re-initialises
        self.kf.update(z, R=R, H=H)
        self.kf.x[IPSI] = wrap_pi(float(self.kf.x[IPSI]))
        u = self.counters.updates
        u[source] = u.get(source, 0) + 1
        self._remember()
        return True

    def update_position(self, m: PositionMeasurement) -> bool:
        """Fuse a position (and velocity) fix; True if used, False if gated out.  Initialises on the first.

        Its altitude (and climb rate), when it has one, is fused on its own
        (`update_altitude`): gated apart, so that an altitude from another
        datum (a LOCAL_POSITION_NED origin that is not the frame's height)
        never costs the horizontal fix.
        """
        s = self.settings
        # The horizontal update below writes the pose history; only a refused one leaves it to us.
        alt = math.isfinite(m.z) and math.isfinite(m.sigma_z) and self.update_altitude(m, remember=False)
        has_vel = math.isfinite(m.vx) and math.isfinite(m.vy)
        if not self.has_position or self._gated_run["position"] >= s.gate_reset_after:
            self._init_position(m, has_vel)
            return True
        self.predict_to(m.t)
        r2 = m.sigma_pos * m.sigma_pos
        if has_vel:
            v2 = m.sigma_vel * m.sigma_vel
            used = self._update("position", m.source, np.array([m.x, m.y, m.vx, m.vy]), _H_POSVEL,
                                np.diag([r2, r2, v2, v2]))
        else:
            used = self._update("position", m.source, np.array([m.x, m.y]), _H_POS, np.diag([r2, r2]))
        if alt and not used:
            self._remember()
        return used

    def update_altitude(self, m: PositionMeasurement, *, remember: bool = True) -> bool:
        """Fuse ``m``'s altitude ``z`` (and climb rate ``vz`` when finite); True if used.

        ``(z, vz)`` is a block of its own: no model or measurement couples it
        to the rest, and every initialisation zeroes its cross-covariances,
        so they stay zero and the update works on that 2x2 block alone,
        exactly (it would not be exact if anything coupled them).  Counted
        under ``<source>_alt``; gated, and restarted after a run of refusals
        (`EkfCounters.alt_resets`), like the horizontal fix.  ``remember``
        False leaves the pose history to the caller (`update_position`).
        """
        if not (math.isfinite(m.z) and math.isfinite(m.sigma_z) and m.sigma_z > 0.0):
            raise ValueError(f"update_altitude: z={m.z!r}, sigma_z={m.sigma_z!r} (finite, sigma > 0)")
        has_vz = math.isfinite(m.vz) and math.isfinite(m.sigma_vz) and m.sigma_vz > 0.0
        self.predict_to(m.t)
        source = m.source + "_alt"
        if not self.has_altitude or self._gated_run["altitude"] >= self.settings.gate_reset_after:
            if self.has_altitude:
                self.counters.alt_resets += 1
            self._init_altitude(m, has_vz)
        else:
            X, P = self.kf.x, self.kf.P
            z, v = float(X[IZ]), float(X[IVZ])
            a, b, c = float(P[IZ, IZ]), float(P[IZ, IVZ]), float(P[IVZ, IVZ])
            r1, y1 = m.sigma_z * m.sigma_z, m.z - z
            if has_vz:
                nis, dz, dv, a, b, c = _gain_z_vz(a, b, c, r1, m.sigma_vz * m.sigma_vz, y1, m.vz - v)
            else:
                nis, dz, dv, a, b, c = _gain_z(a, b, c, r1, y1)
            if self._refused("altitude", source, nis, 2 if has_vz else 1):
                return False
            X[IZ], X[IVZ] = z + dz, v + dv
            P[IZ, IZ], P[IZ, IVZ], P[IVZ, IZ], P[IVZ, IVZ] = a, b, b, c
        u = self.counters.updates
        u[source] = u.get(source, 0) + 1
        if remember:
            self._remember()
        return True

    def update_heading(self, m: HeadingMeasurement) -> bool:
        """Fuse a heading (and yaw rate); True if used.  Initialises on the first."""
        has_rate = math.isfinite(m.rate)
        if not self.has_heading or self._gated_run["heading"] >= self.settings.gate_reset_after:
            self._init_heading(m, has_rate)
            return True
        self.predict_to(m.t)
        if has_rate:
            self._rate_step(m)
        # bring the measurement within pi of the prediction: the residual is then the short way round
        psi = float(self.kf.x[IPSI])
        z_psi = psi + wrap_pi(m.psi - psi)
        if has_rate:
            z = np.array([z_psi, m.rate])
            R = np.diag([m.sigma_psi ** 2, m.sigma_rate ** 2])
            return self._update("heading", m.source, z, _H_PSIR, R)
        return self._update("heading", m.source, np.array([z_psi]), _H_PSI, np.array([[m.sigma_psi ** 2]]))

    def _rate_step(self, m: HeadingMeasurement) -> None:
        """Account for a yaw-rate change since the last rate measurement before fusing this one.

        White yaw acceleration fits a plane's smooth roll-in, but a copter
        snaps to its full yaw rate within one 20 ms step: between two
        ATTITUDE messages the rate went from r0 (the state) to r1 (measured
        now) at an unknown instant.  Taking that instant as uniform over the
        interval dt, the heading gained (r1 - r0) dt / 2 on average beyond
        the prediction, with spread |r1 - r0| dt / sqrt(12), and the rate's
        own prior must cover the jump.  Both are added to the prior here
        (innovation-driven process noise); for a smooth turn the jump is a
        few hundredths of a rad/s and the correction is the trapezoid rule.
        """
        t0 = self._t_rate
        self._t_rate = m.t
        if t0 is None or m.t <= t0:
            return
        kf = self.kf
        dt = m.t - t0
        dr = m.rate - float(kf.x[IR])
        x = kf.x.copy()
        P = kf.P.copy()
        x[IPSI] = wrap_pi(float(x[IPSI]) + 0.5 * dr * dt)
        P[IPSI, IPSI] += (dr * dt) ** 2 / 12.0
        P[IR, IR] += dr * dr
        kf.x, kf.P = x, P

    # ------------------------------------------------------------------ initialisation

    def _init_position(self, m: PositionMeasurement, has_vel: bool) -> None:
        s = self.settings
        kf = self.kf
        if self.has_position:  # the gate refused a run of fixes: the track is lost, restart it
            self.counters.resets += 1
        self.predict_to(m.t)
        x, P = kf.x.copy(), kf.P.copy()
        # z = p + b + w with b ~ N(0, sb^2) and nothing known of p: the posterior is p = z - b - w, so
        # var(p) = sb^2 + r^2, cov(p, b) = -sb^2, var(b) = sb^2 (exact, no "large number" prior)
        sb2 = s.bias_sigma_m ** 2
        r2 = m.sigma_pos ** 2
        P[:6, :] = 0.0
        P[:, :6] = 0.0
        x[IX], x[IY], x[IBX], x[IBY] = m.x, m.y, 0.0, 0.0
        for p, b in ((IX, IBX), (IY, IBY)):
            P[p, p] = sb2 + r2
            P[p, b] = P[b, p] = -sb2
            P[b, b] = sb2
        if has_vel:
            x[IVX], x[IVY] = m.vx, m.vy
            P[IVX, IVX] = P[IVY, IVY] = m.sigma_vel ** 2
        else:
            x[IVX] = x[IVY] = 0.0
            P[IVX, IVX] = P[IVY, IVY] = s.init_vel_sigma_mps ** 2
        kf.x, kf.P = x, P
        self.has_position = True
        self._gated_run["position"] = 0
        u = self.counters.updates
        u[m.source] = u.get(m.source, 0) + 1
        self._remember()

    def _init_altitude(self, m: PositionMeasurement, has_vz: bool) -> None:
        kf = self.kf
        x, P = kf.x.copy(), kf.P.copy()
        P[IZ, :] = P[:, IZ] = P[IVZ, :] = P[:, IVZ] = 0.0
        x[IZ], P[IZ, IZ] = m.z, m.sigma_z ** 2
        x[IVZ] = m.vz if has_vz else 0.0
        P[IVZ, IVZ] = m.sigma_vz ** 2 if has_vz else self.settings.init_vel_sigma_mps ** 2
        kf.x, kf.P = x, P
        self.has_altitude = True
        self._t_altitude = self.t
        self._gated_run["altitude"] = 0

    def _init_heading(self, m: HeadingMeasurement, has_rate: bool) -> None:
        s = self.settings
        kf = self.kf
        if self.has_heading:
            self.counters.resets += 1
        self.predict_to(m.t)
        x, P = kf.x.copy(), kf.P.copy()
        P[IPSI, :] = P[:, IPSI] = 0.0
        P[IR, :] = P[:, IR] = 0.0
        x[IPSI] = wrap_pi(m.psi)
        P[IPSI, IPSI] = m.sigma_psi ** 2
        x[IR] = m.rate if has_rate else 0.0
        self._t_rate = m.t if has_rate else None
        P[IR, IR] = m.sigma_rate ** 2 if has_rate else s.init_yaw_rate_sigma ** 2
        kf.x, kf.P = x, P
        self.has_heading = True
        self._gated_run["heading"] = 0
        u = self.counters.updates
        u[m.source] = u.get(m.source, 0) + 1
        self._remember()

    # ------------------------------------------------------------------ poses

    def _remember(self) -> None:
        h = self._history
        t = self.t
        if h and h[-1][0] == t:
            h.pop()
        h.append((t, self.kf.x.copy(), self.kf.P.copy()))
        horizon = t - self.settings.history_s
        while len(h) > 1 and h[1][0] <= horizon:
            h.popleft()
        self._history_t = []

    def state_at(self, t: float) -> tuple[F64, F64]:
        """(x, P) at ``t`` without changing the filter.

        At or after the filter's time: predicted from now.  Before it: from
        the latest posterior at or before ``t`` in the history (so a pose
        for a late range message uses only what was known by then plus the
        motion model).  Older than the history: ValueError.
        """
        if not self.ready:
            raise ValueError("the filter has no position and heading yet")
        if t >= self.t - 1e-9:  # float noise of ms/us stamps is not "the past"
            t0, x0, P0 = self.t, self.kf.x, self.kf.P
            t = max(t, t0)
        else:
            h = self._history
            if not self._history_t:
                self._history_t = [e[0] for e in h]
            i = bisect.bisect_right(self._history_t, t) - 1
            if i < 0:
                raise ValueError(f"t={t} is older than the pose history (from {h[0][0] if h else self.t})")
            t0, x0, P0 = h[i]
        if t == t0:
            return x0.copy(), P0.copy()
        F, Q = self._model(t - t0)
        x, P = kf_predict(x0, P0, F, Q)
        x[IPSI] = wrap_pi(float(x[IPSI]))
        return x, P

    def pose(self, t: float | None = None) -> Pose:
        """The pose at ``t`` (default: the filter's time); see `state_at`."""
        tt = self.t if t is None else float(t)
        x, P = self.state_at(tt)
        cov = P[np.ix_(_POSE_ROWS, _POSE_ROWS)]
        # relative to the vehicle's GPS frame: covariance of (x + bx, y + by, psi)
        cov_rel = _T_REL @ P @ _T_REL.T
        z, vz, var_z = (float(x[IZ]), float(x[IVZ]), float(P[IZ, IZ])) if tt >= self._t_altitude else \
            (math.nan, math.nan, math.nan)
        return Pose(t=tt, x=float(x[IX]), y=float(x[IY]), psi=float(x[IPSI]), vx=float(x[IVX]),
                    vy=float(x[IVY]), cov=cov, cov_rel=cov_rel, yaw_rate=float(x[IR]), z=z, vz=vz, var_z=var_z)

    @property
    def x(self) -> F64:
        """The state vector (a copy)."""
        return self.kf.x.copy()

    @property
    def P(self) -> F64:
        """The state covariance (a copy)."""
        return self.kf.P.copy()
