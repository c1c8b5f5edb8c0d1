"""Mapping plans: a stand-off orbit round an obstacle region, how many vehicles fly it, who starts where.

DESIGN.md "Decide": from the obstacle region, decide how many vehicles map
it, generate their orbits and assign vehicles to orbit starts by shortest
Dubins length (an assignment problem).

**Orbit.**  The region (shapely, local metres) is offset by the stand-off
and smoothed so a vehicle of turn radius rho can fly it:
``region.buffer(d + r).buffer(-r)`` with r = rho (1 + margin).  Offsetting
by d gives convex parts of curvature radius >= d; the closing (grow by r,
shrink by r) rounds every concave part to radius >= r.  So both sides are
>= rho only when d >= r, and the orbit uses d = max(offset, r): a smaller
stand-off would need turns tighter than rho at the region's convex corners
(or, opened instead, would cut closer than the stand-off).  The margin
(2 %) absorbs the polygonal approximation of the arcs (shapely's buffer,
then an even resampling), so sampled three-point radii stay >= rho.  The
orbit is the outer ring, counter-clockwise (the region on the left), or
clockwise by setting.  If the offset region falls apart (parts farther
than 2 (d + r) apart), the orbit goes round the region's convex hull.

**How many vehicles.**  Flying the orbit in the same direction at equal
spacing, k vehicles revisit every point of it every L / (k v).  The rule:
k = ceil(L / (v T)) for a wanted revisit time T, at least 1 and at most
the vehicles available.

**Split and assignment.**  The orbit is cut into k arcs of equal length;
arc i starts at s_i = phase + i L / k with the tangent heading (direction
of travel).  Vehicles (start poses) are assigned to arc starts by
`scipy.optimize.linear_sum_assignment` on the Dubins lengths; ``phases``
equally spaced phases within one arc are tried and the cheapest total
kept.  Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment
from shapely.geometry import LinearRing, Polygon
from shapely.geometry.base import BaseGeometry

from gcs.geometry.dubins import shortest_length

__all__ = ["MappingSettings", "MappingPlan", "standoff_orbit", "vehicles_needed", "plan_mapping", "turn_radii", "assign"]

F64 = NDArray[np.float64]
I64 = NDArray[np.intp]


@dataclass(frozen=True, slots=True)
class MappingSettings:
    """``offset_m`` stand-off from the region; ``speed_mps`` and ``revisit_s`` set the vehicle count;
    ``step_m`` orbit sample spacing; ``direction`` "ccw" (region on the left) or "cw";
    ``margin`` on the smoothing radius; ``phases`` start phases tried."""

    offset_m: float = 30.0
    speed_mps: float = 20.0
    revisit_s: float = 120.0
    step_m: float = 5.0
    direction: Literal["ccw", "cw"] = "ccw"
    margin: float = 0.02
    phases: int = 12

    def __post_init__(self) -> None:
        for name in ("offset_m", "speed_mps", "revisit_s", "step_m"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if self.direction not in ("ccw", "cw"):
            raise ValueError(f"direction must be 'ccw' or 'cw', got {self.direction!r}")
        if not 0 <= self.margin < 1 or self.phases < 1:
            raise ValueError("margin in [0, 1) and phases >= 1")


@dataclass(frozen=True, eq=False)
class MappingPlan:
    """``orbit`` (M, 2) samples of the closed orbit (first point not repeated), ``length`` m;
    ``starts`` (k, 3) arc start poses (math headings); ``arcs[i]`` samples of arc i;
    ``vehicle`` (k,) the vehicle (index into the given start poses) for each arc;
    ``cost`` (k,) its Dubins length to the arc start; ``standoff_m`` the offset used."""

    orbit: F64
    length: float
    starts: F64
    arcs: tuple[F64, ...]
    vehicle: I64
    cost: F64
    standoff_m: float

    @property
    def vehicles(self) -> int:
        return len(self.starts)


def standoff_orbit(region: BaseGeometry, offset: float, rho: float, step: float = 5.0, *,
                   margin: float = 0.02, direction: str = "ccw") -> tuple[F64, float]:
    """The smoothed stand-off orbit round `region`: (samples (M, 2) every ~step m, stand-off d).

    Every point of the sampled polygon is at least d = max(offset, rho (1 + margin)) from the region.
    """
    if region.is_empty:
        raise ValueError("empty obstacle region")
    r = rho * (1.0 + margin)
    d = max(offset, r)
    quad = 256  # segments per quarter circle: chords of 0.006 rad; coarser ones show as 3 % dips in the sampled radius
    # Chords cut inside the true offset curve: the buffer's (vertices on arcs of
    # radius <= d + r) and the resampling's (step on convex parts of radius >= d).
    # Offsetting by that much more keeps every sampled leg at least d away;
    # 1e-3 d more covers GEOS simplifying buffer input by a fraction of the distance.
    cut = (d + r) * (1.0 - math.cos(math.pi / (4 * quad))) + step * step / (8.0 * d) + 1e-3 * d
    shape = region.buffer(d + cut + r, quad_segs=quad).buffer(-r, quad_segs=quad)
    if not isinstance(shape, Polygon):
        shape = region.convex_hull.buffer(d + cut + r, quad_segs=quad).buffer(-r, quad_segs=quad)
    ring = LinearRing(shape.exterior.coords)
    if ring.is_ccw != (direction == "ccw"):
        ring = LinearRing(list(ring.coords)[::-1])
    length = ring.length
    m = max(8, math.ceil(length / step))
    s = np.arange(m) * (length / m)
    pts = shapely.get_coordinates(shapely.line_interpolate_point(ring, s))
    return pts, d


def turn_radii(points: ArrayLike) -> F64:
    """Radius of the circle through each point and its two neighbours on a closed ring (inf when straight)."""
    p = np.asarray(points, dtype=np.float64)
    a, b, c = np.roll(p, 1, axis=0), p, np.roll(p, -1, axis=0)
    ab, bc, ca = np.hypot(*(b - a).T), np.hypot(*(c - b).T), np.hypot(*(a - c).T)
    cross = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    with np.errstate(divide="ignore"):
        return np.where(cross > 1e-12, ab * bc * ca / (2.0 * np.maximum(cross, 1e-300)), np.inf)


def vehicles_needed(length: float, speed: float, revisit: float, available: int) -> int:
    """ceil(L / (v T)) vehicles revisit every point within T; at least 1, at most `available`."""
    if available < 1:
        raise ValueError("no vehicles available")
    return int(min(max(1, math.ceil(length / (speed * revisit) - 1e-9)), available))


def assign(vehicles: ArrayLike, targets: ArrayLike, rho: float | ArrayLike) -> tuple[I64, F64]:
    """Optimal assignment of vehicle poses (m, 3) to target poses (k, 3), k <= m, by Dubins length.

    Returns (vehicle index per target, its Dubins length).  The m x k cost
    matrix is one Dubins batch; ``rho`` scalar or one per vehicle.
    """
    v = np.asarray(vehicles, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    m, k = len(v), len(t)
    if k > m:
        raise ValueError(f"{k} targets for {m} vehicles")
    r = np.broadcast_to(np.asarray(rho, dtype=np.float64), (m,))
    cost = shortest_length(np.repeat(v, k, axis=0), np.tile(t, (m, 1)), np.repeat(r, k)).reshape(m, k)
    rows, cols = linear_sum_assignment(cost)
    who = np.empty(k, dtype=np.intp)
    who[cols] = rows
    return who, cost[who, np.arange(k)]


def plan_mapping(region: BaseGeometry, vehicles: ArrayLike, rho: float | ArrayLike,
                 settings: MappingSettings = MappingSettings()) -> MappingPlan:
    """Orbit, vehicle count, equal arcs and the assignment for mapping `region` (see the module docstring).

    ``vehicles`` (m, 3) poses of the vehicles available; ``rho`` their turn
    radius (scalar or per vehicle; the orbit is smoothed for the largest).
    """
    v = np.asarray(vehicles, dtype=np.float64).reshape(-1, 3)
    rv = np.broadcast_to(np.asarray(rho, dtype=np.float64), (len(v),))
    orbit, d = standoff_orbit(region, settings.offset_m, float(rv.max()), settings.step_m,
                              margin=settings.margin, direction=settings.direction)
    closed = np.vstack([orbit, orbit[:1]])
    seglen = np.hypot(*np.diff(closed, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seglen)])
    length = float(cum[-1])
    k = vehicles_needed(length, settings.speed_mps, settings.revisit_s, len(v))
    ring = shapely.LineString(closed)
    best: tuple[float, F64, I64, F64] | None = None
    for ph in np.arange(settings.phases) * (length / k / settings.phases):
        s = (ph + np.arange(k) * (length / k)) % length
        starts = _poses_at(ring, s, length)
        who, cost = assign(v, starts, rv)
        if best is None or cost.sum() < best[0] - 1e-9:
            best = (float(cost.sum()), starts, who, cost)
    assert best is not None
    _, starts, who, cost = best
    s0 = _arc_pos(ring, starts[:, :2])
    arcs = []
    for i in range(k):
        a, b = s0[i], s0[i] + length / k
        inner = np.concatenate([cum[(cum > a) & (cum < b)], cum[(cum + length > a) & (cum + length < b)] + length])
        ss = np.concatenate([[a], np.sort(inner), [b]]) % length
        arcs.append(shapely.get_coordinates(shapely.line_interpolate_point(ring, ss)))
    for arr in (orbit, starts, who, cost, *arcs):
        arr.setflags(write=False)
    return MappingPlan(orbit=orbit, length=length, starts=starts, arcs=tuple(arcs), vehicle=who, cost=cost, standoff_m=d)


def _poses_at(ring: shapely.LineString, s: F64, length: float) -> F64:
    """Poses at arc positions s along the ring, heading along the direction of travel (central difference)."""
    eps = min(0.5, length * 1e-4)
    p = shapely.get_coordinates(shapely.line_interpolate_point(ring, s))
    a = shapely.get_coordinates(shapely.line_interpolate_point(ring, (s - eps) % length))
    b = shapely.get_coordinates(shapely.line_interpolate_point(ring, (s + eps) % length))
    t = b - a
    return np.column_stack([p, np.arctan2(t[:, 1], t[:, 0])])


def _arc_pos(ring: shapely.LineString, pts: F64) -> F64:
    return np.asarray(shapely.line_locate_point(ring, shapely.points(pts)), dtype=np.float64)
