"""A vehicle's Dubins tour -> MISSION_ITEM_INT list, with a stated bound on how far the straight legs stray.

An autopilot in AUTO flies (roughly) straight from one waypoint to the
next.  So the curve is sampled such that every straight leg between
consecutive items stays within ``max_deviation_m`` of the Dubins curve:

* items sit at every segment joint of every Dubins path (turn -> straight
  and straight -> turn), so each leg lies along one segment;
* a straight segment needs nothing in between (its chord *is* the curve),
  unless ``straight_spacing_m`` asks for items along it;
* an arc of radius rho is cut into equal pieces of arc length at most the
  spacing.  A chord c of such an arc deviates from it by the sagitta
  ``rho - sqrt(rho^2 - c^2 / 4)`` (`sagitta`); inverting it gives the
  longest chord, hence arc step, for a tolerance (`arc_step_for`).  The
  tolerance used is ``max_deviation_m`` minus `QUANTISATION_M`, the most
  that rounding lat/lon to degE7 moves a leg (half a unit is 5.6 mm of
  latitude; both ends, both axes: < 1 cm).

``spacing_m`` (arc step) may be set; it must not exceed what the tolerance
allows.  `leg_deviation` measures the real thing from the items as they
would be uploaded (degE7), for the tests and the benchmark.

Items: NAV_TAKEOFF at the start position first, NAV_WAYPOINT in
MAV_FRAME_GLOBAL_RELATIVE_ALT (3) with the acceptance radius in
param2, and NAV_LOITER_UNLIM at the last point (radius in param3) or
NAV_RETURN_TO_LAUNCH last.  ``first_seq`` is 1 by default: seq 0 is home
on ArduPilot and in both mission file formats; a PX4 upload numbers from
0 (`renumber`).  Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Final, Literal

import numpy as np
from numpy.typing import NDArray

from gcs.estimation.frames import LocalFrame
from gcs.geometry.dubins import DubinsPaths, sample_all, segment_starts
from gcs.protocol.mission import MISSION, MissionItemInt

__all__ = [
    "QUANTISATION_M",
    "MissionSettings",
    "sagitta",
    "arc_step_for",
    "tour_points",
    "mission_items",
    "item_positions",
    "leg_deviation",
    "renumber",
    "home_item",
    "NAV_WAYPOINT",
    "NAV_LOITER_UNLIM",
    "NAV_RETURN_TO_LAUNCH",
    "NAV_TAKEOFF",
    "FRAME_GLOBAL",
    "FRAME_MISSION",
    "FRAME_GLOBAL_RELATIVE_ALT",
]

F64 = NDArray[np.float64]

NAV_WAYPOINT: Final = 16
NAV_LOITER_UNLIM: Final = 17
NAV_RETURN_TO_LAUNCH: Final = 20
NAV_TAKEOFF: Final = 22
FRAME_GLOBAL: Final = 0
FRAME_MISSION: Final = 2
# Frame 3, not its _INT twin 6: common.xml deprecates the _INT frames (the message says whether x/y are
# integers), QGroundControl and Mission Planner write 3, and QGC shows a 6 item's altitude as
# AMSL and opens it only in raw edit.
FRAME_GLOBAL_RELATIVE_ALT: Final = 3
MAX_COUNT: Final = 65535  # MISSION_COUNT.count is a uint16: seq 0..65534

#: Upper bound on how far rounding both ends of a leg to degE7 moves it (m).
QUANTISATION_M: Final = 0.01


@dataclass(frozen=True, slots=True)
class MissionSettings:
    """How a tour becomes items.

    ``altitude_m`` above home; ``max_deviation_m`` the stated bound on
    the straight legs' distance from the curve; ``spacing_m`` arc step
    (None: the largest the bound allows); ``straight_spacing_m`` items
    along long straights too (None: only at their ends);
    ``acceptance_radius_m`` NAV_WAYPOINT param2; ``end`` "loiter"
    (NAV_LOITER_UNLIM at the last point, ``loiter_radius_m`` or the turn
    radius) or "rtl"; ``takeoff_pitch_deg`` NAV_TAKEOFF param1 (the
    minimum climb pitch of a plane; copters ignore it).
    """

    altitude_m: float = 50.0
    max_deviation_m: float = 2.0
    spacing_m: float | None = None
    straight_spacing_m: float | None = None
    acceptance_radius_m: float = 10.0
    end: Literal["loiter", "rtl"] = "loiter"
    loiter_radius_m: float | None = None
    takeoff_pitch_deg: float = 15.0
    first_seq: int = 1

    def __post_init__(self) -> None:
        if not (self.altitude_m > 0 and math.isfinite(self.altitude_m)):
            raise ValueError(f"altitude_m must be > 0, got {self.altitude_m!r}")
        if not self.max_deviation_m > QUANTISATION_M:
            raise ValueError(f"max_deviation_m must exceed {QUANTISATION_M} m (degE7 rounding), got {self.max_deviation_m!r}")
        for name in ("spacing_m", "straight_spacing_m", "loiter_radius_m"):
            v = getattr(self, name)
            if v is not None and not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if not self.acceptance_radius_m > 0:
            raise ValueError(f"acceptance_radius_m must be > 0, got {self.acceptance_radius_m!r}")
        if self.end not in ("loiter", "rtl"):
            raise ValueError(f"end must be 'loiter' or 'rtl', got {self.end!r}")
        if self.first_seq not in (0, 1):
            raise ValueError("first_seq must be 0 (generic/PX4) or 1 (ArduPilot, files: seq 0 is home)")

    def arc_step(self, rho: float) -> float:
        """Arc length between items on a turn of radius rho (the setting, checked against the bound)."""
        allowed = arc_step_for(rho, self.max_deviation_m - QUANTISATION_M)
        if self.spacing_m is None:
            return allowed
        if self.spacing_m > allowed * (1 + 1e-12):
            if self.spacing_m <= 0.5 * math.pi * rho:  # a chord of a quarter turn or less: its sagitta
                dev = sagitta(rho, 2 * rho * math.sin(self.spacing_m / (2 * rho)))
                what = f"strays {dev:.2f} m from the curve"
            else:  # past a quarter turn the chord's sagitta is no longer what such a step would stray
                what = "spans more than a quarter turn"
            raise ValueError(
                f"spacing_m {self.spacing_m:g} m on a {rho:g} m turn {what}, more than "
                f"max_deviation_m {self.max_deviation_m:g} m allows (at most {allowed:.2f} m)"
            )
        return self.spacing_m


def sagitta(rho: float | F64, chord: float | F64) -> float | F64:
    """Greatest distance between a chord and its arc (radius rho, chord length c <= 2 rho)."""
    return rho - np.sqrt(np.maximum(rho * rho - 0.25 * np.square(chord), 0.0))


def arc_step_for(rho: float, eps: float) -> float:
    """Longest arc length whose chord stays within eps of the arc (sweep capped at 90 degrees).

    From the sagitta: c = 2 sqrt(2 rho eps - eps^2), arc = 2 rho asin(c / 2 rho)
    = 2 rho acos(1 - eps / rho).  The 90-degree cap keeps items on a tiny
    turn radius from skipping most of the turn.
    """
    if not (rho > 0 and eps > 0):
        raise ValueError("rho and eps must be > 0")
    half = math.acos(max(1.0 - eps / rho, -1.0))
    return 2.0 * rho * min(half, math.pi / 4)


def tour_points(paths: DubinsPaths, settings: MissionSettings) -> F64:
    """Item positions (local m) along consecutive Dubins paths: the start, then every sub-point.

    Per segment: arcs in ceil(length / arc step) equal pieces, straights in
    one piece (or ceil(length / straight spacing)); each piece's end point
    in closed form from its segment's start pose.  Consecutive duplicates
    (zero-length segments, path joints) are dropped.
    """
    n = len(paths)
    if n == 0:
        return np.empty((0, 2))
    starts = segment_starts(paths)  # (n, 4, 3)
    turns = paths.turns.astype(np.float64)  # (n, 3)
    seg = paths.segments  # (n, 3)
    rho = paths.rho[:, None]
    step = np.array([settings.arc_step(float(r)) for r in paths.rho])[:, None]
    straight = np.inf if settings.straight_spacing_m is None else settings.straight_spacing_m
    pieces = np.where(turns == 0.0, np.ceil(seg / straight), np.ceil(seg / step))
    pieces = np.where(seg > 1e-9, np.maximum(pieces, 1), 0).astype(np.intp)
    # Flatten (path, segment, piece j = 1..k), in flying order.
    cnt = pieces.reshape(-1)
    flat = np.repeat(np.arange(n * 3), cnt)
    j = np.arange(len(flat)) - np.repeat(np.cumsum(cnt) - cnt, cnt) + 1
    pi, si = flat // 3, flat % 3
    ell = seg[pi, si] * j / cnt[flat]
    p0 = starts[pi, si]
    tau = turns[pi, si]
    r = rho[pi, 0]
    h = p0[:, 2]
    h2 = h + tau * ell / r
    arc = tau != 0.0
    x = p0[:, 0] + np.where(arc, tau * r * (np.sin(h2) - np.sin(h)), ell * np.cos(h))
    y = p0[:, 1] + np.where(arc, -tau * r * (np.cos(h2) - np.cos(h)), ell * np.sin(h))
    pts = np.vstack([paths.start[:1, :2], np.column_stack([x, y])])
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-6
    return pts[keep]


def _degE7(v: F64) -> NDArray[np.int64]:
    return np.rint(np.asarray(v) * 1e7).astype(np.int64)


def mission_items(paths: DubinsPaths, frame: LocalFrame, settings: MissionSettings = MissionSettings()) -> tuple[MissionItemInt, ...]:
    """Takeoff, waypoints along the tour (see `tour_points`), loiter or RTL; seq from ``settings.first_seq``."""
    pts = tour_points(paths, settings)
    if len(pts) == 0:
        raise ValueError("no paths: a vehicle without circles has no mission")
    if settings.first_seq + len(pts) + 1 > MAX_COUNT:  # the last item (loiter or RTL), and home at seq 0
        raise ValueError(f"{len(pts) + 1} items, more than a MAVLink mission holds ({MAX_COUNT} with home): "
                         "fewer waypoints (a larger straight_spacing_m or max_deviation_m, or more vehicles)")
    lon, lat = frame.to_lonlat(pts[:, 0], pts[:, 1])
    xs, ys = _degE7(lat), _degE7(lon)  # MISSION_ITEM_INT x = latitude, y = longitude
    alt = settings.altitude_m
    f3 = FRAME_GLOBAL_RELATIVE_ALT
    seq = settings.first_seq
    nan = math.nan
    items = [MissionItemInt(seq, f3, NAV_TAKEOFF, 0, 1, settings.takeoff_pitch_deg, 0.0, 0.0, nan, int(xs[0]), int(ys[0]), alt, MISSION)]
    acc = settings.acceptance_radius_m
    for k in range(1, len(pts)):
        items.append(MissionItemInt(seq + k, f3, NAV_WAYPOINT, 0, 1, 0.0, acc, 0.0, nan, int(xs[k]), int(ys[k]), alt, MISSION))
    nxt = seq + len(pts)
    if settings.end == "loiter":
        r = settings.loiter_radius_m if settings.loiter_radius_m is not None else float(paths.rho[-1])
        # param3 > 0: clockwise (MAV_CMD_NAV_LOITER_UNLIM).
        items.append(MissionItemInt(nxt, f3, NAV_LOITER_UNLIM, 0, 1, 0.0, 0.0, r, nan, int(xs[-1]), int(ys[-1]), alt, MISSION))
    else:
        items.append(MissionItemInt(nxt, FRAME_MISSION, NAV_RETURN_TO_LAUNCH, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0, MISSION))
    return tuple(items)


def home_item(home: tuple[float, float, float]) -> MissionItemInt:
    """Seq 0 as Mission Planner writes it: a waypoint at home (lon, lat, alt AMSL) in MAV_FRAME_GLOBAL, current 1."""
    lon, lat, alt = home
    return MissionItemInt(0, FRAME_GLOBAL, NAV_WAYPOINT, 1, 1, 0.0, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), alt, MISSION)


def renumber(items: Sequence[MissionItemInt], first: int) -> tuple[MissionItemInt, ...]:
    """The same items numbered from `first` (a PX4 upload numbers from 0, ArduPilot from 1)."""
    return tuple(replace(it, seq=first + k) for k, it in enumerate(items))


def item_positions(items: Sequence[MissionItemInt], frame: LocalFrame) -> F64:
    """Local positions (m) of the takeoff and waypoint items, in order, from their degE7 x/y."""
    sel = [it for it in items if it.command in (NAV_TAKEOFF, NAV_WAYPOINT)]
    lat = np.array([it.x for it in sel], dtype=np.float64) / 1e7
    lon = np.array([it.y for it in sel], dtype=np.float64) / 1e7
    x, y = frame.to_enu(lon, lat)
    return np.column_stack([np.atleast_1d(x), np.atleast_1d(y)])


def leg_deviation(items: Sequence[MissionItemInt], frame: LocalFrame, paths: DubinsPaths, step: float = 0.1) -> float:
    """Largest distance (m) from the Dubins curve to the straight leg flown at that point.

    The curve is sampled every `step` (`sample_all`, joints included); each
    item is matched to its nearest curve sample going forwards only (items
    come in flying order), and every sample between the matches of items k
    and k+1 is measured against the segment item k -> item k+1.  The
    result also counts how far each item sits off the curve (degE7
    rounding).  Independent of `tour_points`: it only sees the items.
    """
    p = item_positions(items, frame)
    curve, _ = sample_all(paths, step)
    c = curve[:, :2]
    nc = len(c)
    match = np.empty(len(p), dtype=np.intp)
    tol = step + 2 * QUANTISATION_M  # an item lies within step/2 of a sample, plus rounding
    j = 0
    for k in range(len(p)):
        w = 4096
        while True:
            d = np.hypot(c[j : j + w, 0] - p[k, 0], c[j : j + w, 1] - p[k, 1])
            close = d < tol
            if close.any() or j + w >= nc:
                break
            w *= 4
        if close.any():
            # The first pass close by (going forwards), its nearest sample.
            first = int(np.argmax(close))
            far = np.flatnonzero(~close[first:])
            end = first + (int(far[0]) if len(far) else len(d) - first)
            j += first + int(np.argmin(d[first:end]))
        else:
            j += int(np.argmin(d))
        match[k] = j
    if len(p) < 2:
        return float(np.hypot(*(c[match[0]] - p[0]))) if len(p) else 0.0
    worst = 0.0
    idx = np.arange(nc)
    seg = np.clip(np.searchsorted(match, idx, side="right") - 1, 0, len(p) - 2)
    a, b = p[seg], p[seg + 1]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", c - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0.0, 1.0)
    d = np.hypot(*(c - (a + t[:, None] * ab)).T)
    inside = (idx >= match[0]) & (idx <= match[-1])
    if inside.any():
        worst = float(d[inside].max())
    return worst
