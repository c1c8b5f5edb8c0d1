"""Range returns -> obstacle points with covariances, batched over numpy arrays (a pure module).

For a return of range ``r`` on a beam at world bearing ``g`` (math angle,
counter-clockwise from east) from a sensor at the vehicle's position
(no lever arm: a few centimetres on a small UAV, far below the GPS bias)::

    g = w psi + beta            (w = 1 for body-frame beams, 0 for north-aligned sectors)
    p = (x + r cos g, y + r sin g)

and, to first order (DESIGN.md, "EKF")::

    cov(p) = J diag(P_xy_psi, sigma_r^2, sigma_beta^2) J^T,
    J = d p / d(x, y, psi, r, beta) = [[1, 0, -w r sin g, cos g, -r sin g],
                                       [0, 1,  w r cos g, sin g,  r cos g]]

with ``P_xy_psi`` the full 3x3 pose covariance (its x-psi correlations
included).  The products are written out element by element over the
batch instead of (n, 2, 5) matrix products: a few dozen vector passes,
no temporaries of shape (n, 5, 5).  The linearisation is good while
``r sigma_psi`` is small against ``r`` (1 degree: the neglected curvature
term is r sigma^2 / 2, 1.8 cm at 120 m); `tests/test_estimation_range.py`
checks it against a Monte Carlo.

A free-space ray (``hit`` False) carries its end point at the maximum
range: the map may use it to clear cells; it is not an obstacle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "RangeReturns",
    "RangeSettings",
    "distance_sensor_polar",
    "obstacle_distance_polar",
    "polar_to_points",
    "quaternion_bearings",
]

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class RangeSettings:
    """Range and bearing noise where the messages do not say."""

    #: range sigma when DISTANCE_SENSOR.covariance is unknown (0 / 255) and for OBSTACLE_DISTANCE, m
    range_sigma_m: float = 0.05
    #: a beam's own direction error (mounting, timing), deg: the stub's rays are exact, a real lidar
    #: beam diverges by a fraction of a degree
    beam_sigma_deg: float = 0.2
    #: DISTANCE_SENSOR: treat the return as anywhere in its horizontal_fov (uniform: fov / sqrt(12)),
    #: "the angle where the distance measurement is valid" (common.xml; 0 when not known, as
    #: ArduPilot sends it): a sonar's cone, a lidar's beam (PX4 sends the driver's, 2.3 degrees for a
    #: TFmini).  Off, every return sits on the beam's axis
    use_fov: bool = True
    #: OBSTACLE_DISTANCE: the sector's nearest return lies anywhere in its increment: uniform
    sector_sigma_fraction: float = 1.0 / math.sqrt(12.0)
    #: centimetre quantisation of both messages: variance q^2 / 12 added to every range
    quantum_m: float = 0.01

    def __post_init__(self) -> None:
        for name in ("range_sigma_m", "beam_sigma_deg", "sector_sigma_fraction", "quantum_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"RangeSettings.{name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True, slots=True, eq=False)
class RangeReturns:
    """A batch of range returns as obstacle points (local ENU metres; n rows).

    ``t`` (n,) vehicle time s; ``sysid`` (n,) int; ``origin`` (n, 2) sensor
    position; ``points`` (n, 2); ``cov`` (n, 2, 2) covariance of the point
    (pose covariance including the GPS bias, plus range and bearing noise);
    ``hit`` (n,) bool (False: free space, the point is the ray's end at
    max range); ``range`` (n,) m; ``bearing`` (n,) world bearing, math rad.
    """

    t: F64
    sysid: NDArray[np.int64]
    origin: F64
    points: F64
    cov: F64
    hit: NDArray[np.bool_]
    range: F64
    bearing: F64

    def __len__(self) -> int:
        return len(self.t)

    @property
    def hits(self) -> RangeReturns:
        """Only the obstacle returns."""
        return self.select(self.hit)

    def select(self, mask: ArrayLike) -> RangeReturns:
        m = np.asarray(mask)
        return RangeReturns(self.t[m], self.sysid[m], self.origin[m], self.points[m], self.cov[m], self.hit[m],
                            self.range[m], self.bearing[m])

    @staticmethod
    def empty() -> RangeReturns:
        z = np.zeros(0)
        return RangeReturns(z, np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2)),
                            np.zeros(0, bool), z, z)

    @staticmethod
    def concat(batches: Sequence[RangeReturns]) -> RangeReturns:
        bs = [b for b in batches if len(b)]
        if not bs:
            return RangeReturns.empty()
        if len(bs) == 1:
            return bs[0]
        return RangeReturns(*(np.concatenate([getattr(b, f) for b in bs]) for f in
                              ("t", "sysid", "origin", "points", "cov", "hit", "range", "bearing")))


def polar_to_points(
    t: ArrayLike,
    sysid: ArrayLike,
    x: ArrayLike,
    y: ArrayLike,
    psi: ArrayLike,
    pose_cov: ArrayLike,
    rng: ArrayLike,
    beta: ArrayLike,
    sigma_r: ArrayLike,
    sigma_beta: ArrayLike,
    hit: ArrayLike,
    body: ArrayLike = True,
) -> RangeReturns:
    """Points and covariances of n returns (every argument broadcast to (n,), ``pose_cov`` (n, 3, 3)).

    ``beta``: beam bearing, math rad, relative to the nose where ``body`` is
    true, else to east; ``psi``: vehicle heading (math rad); ``sigma_r``,
    ``sigma_beta``: 1-sigma range (m) and beam direction (rad) noise.
    """
    r = np.asarray(rng, dtype=np.float64).reshape(-1)
    n = r.shape[0]
    xa = np.broadcast_to(np.asarray(x, dtype=np.float64), (n,))
    ya = np.broadcast_to(np.asarray(y, dtype=np.float64), (n,))
    w = np.broadcast_to(np.asarray(body, dtype=np.float64), (n,))
    g = np.asarray(beta, dtype=np.float64) + w * np.asarray(psi, dtype=np.float64)
    g = np.broadcast_to(g, (n,))
    P = np.broadcast_to(np.asarray(pose_cov, dtype=np.float64), (n, 3, 3))
    c = np.cos(g)
    s = np.sin(g)
    rc = r * c
    rs = r * s
    points = np.empty((n, 2))
    np.add(xa, rc, out=points[:, 0])
    np.add(ya, rs, out=points[:, 1])
    # pose part: J_pose = [[1, 0, a], [0, 1, b]] with a = -w r sin g, b = w r cos g
    a = -w * rs
    b = w * rc
    pxx, pxy, pxp = P[:, 0, 0], P[:, 0, 1], P[:, 0, 2]
    pyy, pyp, ppp = P[:, 1, 1], P[:, 1, 2], P[:, 2, 2]
    sr2 = np.square(sigma_r, dtype=np.float64)
    sb2 = np.square(sigma_beta, dtype=np.float64) * r * r  # cross-range variance from the beam
    cc, ss, cs = c * c, s * s, c * s
    cov = np.empty((n, 2, 2))
    cov[:, 0, 0] = pxx + 2.0 * a * pxp + a * a * ppp + sr2 * cc + sb2 * ss
    cov[:, 1, 1] = pyy + 2.0 * b * pyp + b * b * ppp + sr2 * ss + sb2 * cc
    off = pxy + a * pyp + b * pxp + a * b * ppp + (sr2 - sb2) * cs
    cov[:, 0, 1] = off
    cov[:, 1, 0] = off
    origin = np.empty((n, 2))
    origin[:, 0] = xa
    origin[:, 1] = ya
    bearing = np.arctan2(s, c)  # wrapped to (-pi, pi]
    return RangeReturns(
        t=np.broadcast_to(np.asarray(t, dtype=np.float64), (n,)).copy(),
        sysid=np.broadcast_to(np.asarray(sysid, dtype=np.int64), (n,)).copy(),
        origin=origin,
        points=points,
        cov=cov,
        hit=np.broadcast_to(np.asarray(hit, dtype=bool), (n,)).copy(),
        range=r.copy(),
        bearing=bearing,
    )


# ---------------------------------------------------------------- raw message fields, batched


def _orientation_lut(max_tilt_rad: float) -> F64:
    """MAV_SENSOR_ORIENTATION value -> bearing (math rad), NaN where tilted / CUSTOM / not in the enum."""
    from .ingest import orientation_bearing

    lut = np.full(256, np.nan)
    for v in range(256):
        b = orientation_bearing(v, max_tilt_rad)
        if b is not None:
            lut[v] = b
    return lut


_LUTS: dict[float, F64] = {}
CUSTOM = 100  # MAV_SENSOR_ROTATION_CUSTOM
UINT16_MAX = 65535


def quaternion_bearings(q: ArrayLike, max_tilt_rad: float = math.radians(10.0)) -> F64:
    """(n, 4) quaternions (w, x, y, z; body FRD) -> bearing of the rotated x axis (math rad), NaN where
    invalid (zero / NaN) or tilted more than ``max_tilt_rad``.  Same formula as
    `gcs.estimation.ingest.quaternion_bearing`."""
    qa = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    w, x, y, z = qa[:, 0], qa[:, 1], qa[:, 2], qa[:, 3]
    n2 = w * w + x * x + y * y + z * z
    with np.errstate(divide="ignore", invalid="ignore"):
        s = 2.0 / n2
        fx = 1.0 - s * (y * y + z * z)
        fy = s * (x * y + w * z)
        fz = s * (x * z - w * y)
        ok = np.isfinite(n2) & (n2 > 1e-12) & (np.abs(fz) <= math.sin(max_tilt_rad))
        out = np.where(ok, -np.arctan2(fy, fx), np.nan)
    return out


def distance_sensor_polar(
    current_cm: ArrayLike,
    min_cm: ArrayLike,
    max_cm: ArrayLike,
    orientation: ArrayLike,
    quaternion: ArrayLike | None = None,
    covariance: ArrayLike | None = None,
    horizontal_fov: ArrayLike | None = None,
    settings: RangeSettings | None = None,
    max_tilt_rad: float = math.radians(10.0),
) -> tuple[F64, F64, NDArray[np.bool_], F64, F64, NDArray[np.bool_]]:
    """DISTANCE_SENSOR fields of n messages -> (beta, range m, hit, sigma_r, sigma_beta, valid).

    The rules of `gcs.estimation.ingest` (which counts the refusals one
    message at a time) over whole arrays: below min_distance, min >= max,
    UINT16_MAX, tilted or invalid orientations are not valid; at or above
    max_distance is free space at max range.
    """
    st = settings if settings is not None else RangeSettings()
    d = np.asarray(current_cm, dtype=np.float64).reshape(-1)
    n = len(d)
    lo = np.broadcast_to(np.asarray(min_cm, dtype=np.float64), (n,))
    hi = np.broadcast_to(np.asarray(max_cm, dtype=np.float64), (n,))
    ori = np.broadcast_to(np.asarray(orientation, dtype=np.int64), (n,))
    lut = _LUTS.get(max_tilt_rad)
    if lut is None:
        lut = _LUTS[max_tilt_rad] = _orientation_lut(max_tilt_rad)
    beta = lut[np.clip(ori, 0, 255)]
    custom = ori == CUSTOM
    if custom.any():
        if quaternion is None:
            beta[custom] = np.nan
        else:
            qa = np.broadcast_to(np.asarray(quaternion, dtype=np.float64), (n, 4))
            beta[custom] = quaternion_bearings(qa[custom], max_tilt_rad)
    valid = (lo < hi) & (d >= lo) & (d != UINT16_MAX) & np.isfinite(beta)
    hit = d < hi
    rng = np.where(hit, d, hi) * 0.01
    q2 = st.quantum_m ** 2 / 12.0
    if covariance is None:
        sr2 = np.full(n, st.range_sigma_m ** 2)
    else:
        cv = np.broadcast_to(np.asarray(covariance, dtype=np.float64), (n,))
        # cm^2; 0 and 255 unknown
        sr2 = np.where((cv > 0) & (cv < 255), cv * 1e-4, st.range_sigma_m ** 2)
    sigma_r = np.sqrt(sr2 + q2)
    sb = math.radians(st.beam_sigma_deg)
    if st.use_fov and horizontal_fov is not None:
        fov = np.broadcast_to(np.asarray(horizontal_fov, dtype=np.float64), (n,))
        sigma_beta = np.sqrt(sb * sb + np.where(np.isfinite(fov) & (fov > 0) & (fov < math.pi), fov, 0.0) ** 2 / 12.0)
    else:
        sigma_beta = np.full(n, sb)
    return beta, rng, hit, sigma_r, sigma_beta, valid


def obstacle_distance_polar(
    distances_cm: ArrayLike,
    increment_deg: float,
    angle_offset_deg: float,
    min_cm: float,
    max_cm: float,
    body: bool,
    settings: RangeSettings | None = None,
) -> tuple[F64, F64, NDArray[np.bool_], F64, F64, NDArray[np.bool_]]:
    """OBSTACLE_DISTANCE sectors (72,) -> (beta, range m, hit, sigma_r, sigma_beta, valid) per sector.

    ``increment_deg``: increment_f if non-zero else increment (negative:
    counter-clockwise).  Element i looks at ``angle_offset + i * increment``
    degrees clockwise (from the nose if ``body``, else from north);
    UINT16_MAX is unknown (not valid), max_distance + 1 (anything above max)
    is free space, below min invalid.  Below min is also 0, which common.xml
    calls "practically touching the sensor": not taken, as ArduPilot does not
    (a driver with no reading sends 0, and a vehicle touching an obstacle
    has no map left to save).
    """
    st = settings if settings is not None else RangeSettings()
    d = np.asarray(distances_cm, dtype=np.float64).reshape(-1)
    idx = np.arange(len(d))
    cw = np.radians(angle_offset_deg + idx * increment_deg)
    beta = -cw if body else 0.5 * math.pi - cw
    unknown = d == UINT16_MAX
    hit = (d >= min_cm) & (d <= max_cm)
    free = (d > max_cm) & ~unknown
    valid = (hit | free) & (min_cm < max_cm)
    rng = np.where(hit, d, max_cm) * 0.01
    sigma_r = np.full(len(d), math.sqrt(st.range_sigma_m ** 2 + st.quantum_m ** 2 / 12.0))
    sb = math.radians(st.beam_sigma_deg)
    sec = math.radians(abs(increment_deg)) * st.sector_sigma_fraction
    sigma_beta = np.full(len(d), math.sqrt(sb * sb + sec * sec))
    return beta, rng, hit, sigma_r, sigma_beta, valid
