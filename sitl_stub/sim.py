"""The simulation proper: N vehicles in one world, stepped in simulated time.

No sockets and no clock: `Simulation.tick()` advances one fixed step and
returns, per vehicle, the messages it emits.  Collision checks and range
scans are batched over all vehicles of a tick (one shapely/numpy call
each), which is what lets one process carry many vehicles.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import IO

import numpy as np
import shapely

from .geodesy import PolynomialLonLat
from .geodesy import fitted as fitted_lonlat
from .mavlink_ext import mavlink
from .profiles import Autopilot, Frame, Profile
from .sensors import NoiseConfig, ObstacleContact, RangeSensorConfig, RayCaster
from .vehicle import SimVehicle, VehicleConfig
from .world import LocalFrame, World, WorldError

M = mavlink
START_SPACING_M = 5.0
START_CLEARANCE_M = 1.0  # from obstacles and the area's edge: a vehicle has a size
TAKEOFF_RUN_M = 500.0
TURN_ROOM_M = 80.0
FLY_MARGIN_M = 2000.0  # vehicles may stray this far outside the area before lon/lat gets slow


@dataclass(frozen=True)
class SimConfig:
    vehicles: int = 1
    frame: Frame = "plane"
    autopilot: Autopilot = "px4"
    rate_hz: float = 50.0
    seed: int = 0
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    sensor: RangeSensorConfig = field(default_factory=RangeSensorConfig)
    streams: bool | None = None
    params: dict[str, float] = field(default_factory=dict)
    kills: tuple[tuple[int, float], ...] = ()  # (sysid, sim time)
    revives: tuple[tuple[int, float], ...] = ()  # (sysid, sim time): a killed radio comes back
    truth_pose_hz: float = 10.0
    mission_item_timeout_s: float = 0.25
    first_sysid: int = 1  # several stub processes on one ground station need distinct sysids


@dataclass
class SimCounters:
    ticks: int = 0
    crashes: int = 0
    rays: int = 0
    hits: int = 0
    messages: int = 0


class TruthLog:
    """JSON lines of true poses and true range hits, for tests and scoring only."""

    def __init__(self, stream: IO[str], world: World) -> None:
        self._f = stream
        self._world = world

    def poses(self, t: float, vehicles: list[SimVehicle]) -> None:
        xs = np.array([v.state.x for v in vehicles])
        ys = np.array([v.state.y for v in vehicles])
        lon, lat = self._world.frame.to_lonlat(xs, ys)
        lon, lat = np.atleast_1d(lon), np.atleast_1d(lat)
        for i, v in enumerate(vehicles):
            s = v.state
            self._f.write(json.dumps({
                "type": "pose", "t": round(t, 4), "sysid": v.sysid, "x": round(s.x, 4), "y": round(s.y, 4),
                "alt": round(s.alt, 3), "yaw": round(s.yaw, 6), "lon": float(lon[i]), "lat": float(lat[i]),
                "ve": round(s.ve, 4), "vn": round(s.vn, 4), "crashed": s.crashed}) + "\n")

    def hits(self, t: float, sysids: np.ndarray, beams: np.ndarray, ranges: np.ndarray,
             px: np.ndarray, py: np.ndarray, obstacle: np.ndarray) -> None:
        if len(ranges) == 0:
            return
        lon, lat = self._world.frame.to_lonlat(px, py)
        lon, lat = np.atleast_1d(lon), np.atleast_1d(lat)
        for i in range(len(ranges)):
            self._f.write(json.dumps({
                "type": "hit", "t": round(t, 4), "sysid": int(sysids[i]), "beam": int(beams[i]),
                "range": round(float(ranges[i]), 7), "x": round(float(px[i]), 7), "y": round(float(py[i]), 7),
                "lon": float(lon[i]), "lat": float(lat[i]), "obstacle": int(obstacle[i])}) + "\n")

    def event(self, t: float, kind: str, **fields: object) -> None:
        self._f.write(json.dumps({"type": kind, "t": round(t, 4), **fields}) + "\n")

    def flush(self) -> None:
        self._f.flush()


def start_poses(world: World, n: int, caster: RayCaster) -> list[tuple[float, float, float]]:
    """Vehicles start near home, a few metres apart, facing into the area along a clear run."""
    yaw = takeoff_heading(world, n, caster)
    spots = start_spots(world, n, yaw)
    if len(spots) < n:
        raise ValueError(f"world {world.name!r} has room for {_room(world, n, caster)} of the {n} vehicles: "
                         f"they start {START_SPACING_M:g} m apart, inside the area and {START_CLEARANCE_M:g} m "
                         "clear of its edge and of the obstacles")
    return [(x, y, yaw) for x, y in spots]


def _room(world: World, n: int, caster: RayCaster) -> int:
    """How many vehicles fit, when ``n`` do not: the fleet's size sets its heading and grid."""
    for m in range(n - 1, 0, -1):
        if len(start_spots(world, m, takeoff_heading(world, m, caster))) == m:
            return m
    return 0


def takeoff_heading(world: World, n: int, caster: RayCaster) -> float:
    """The heading nearest the area's centre with TAKEOFF_RUN_M free of obstacles.

    A plane's takeoff is a straight climb of a few hundred metres (ArduPlane
    and PX4 hold the heading until the takeoff altitude).
    """
    c = world.area.centroid
    centre = math.atan2(c.x, c.y)  # heading from home (the origin) to the area's centre
    offsets = np.radians(np.concatenate([[0.0], np.repeat(np.arange(5.0, 181.0, 5.0), 2) * np.tile([1, -1], 36)]))
    headings = centre + offsets
    # Parallel rays per heading: the fleet's width plus room for the first
    # turn after the climb (two turn radii either side) must be clear.
    half = max(n - 1, 0) * START_SPACING_M / 2 + 20.0
    lateral = np.array([-half - TURN_ROOM_M, -half, 0.0, half, half + TURN_ROOM_M])
    origins = np.stack([np.outer(np.cos(headings), lateral).ravel(),
                        np.outer(-np.sin(headings), lateral).ravel()], axis=1)
    dist, _ = caster.cast(origins, np.repeat(headings, len(lateral)), TAKEOFF_RUN_M)
    dist = dist.reshape(-1, len(lateral)).min(axis=1)
    clear = np.nonzero(~np.isfinite(dist))[0]
    return float(headings[clear[0]] if len(clear) else headings[int(np.argmax(dist))])


def start_spots(world: World, n: int, yaw: float) -> list[tuple[float, float]]:
    """Up to ``n`` free spots of a grid START_SPACING_M apart, its lines across ``yaw``.

    The start line through home comes first, its spots nearest home first,
    then the lines behind and ahead of it, nearest first: when every spot
    of the line is free the fleet stands centred on home, side by side, as it
    always did.  A spot outside the area or within START_CLEARANCE_M of its
    edge or of an obstacle is skipped, because a vehicle placed there would
    crash, or start off the map, before anyone sent it a command.
    """
    right = np.array([math.cos(yaw), -math.sin(yaw)])
    ahead = np.array([math.sin(yaw), math.cos(yaw)])
    corners = shapely.get_coordinates(world.area.exterior)
    # Spots sit at whole multiples of the spacing from home for an odd
    # fleet, half-way between them for an even one: centred either way.
    shift = 0.5 if n % 2 == 0 else 0.0
    offsets = _grid_offsets(corners @ right, shift)
    chosen: list[tuple[int, float, np.ndarray]] = []
    for line, row in enumerate(_grid_offsets(corners @ ahead, 0.0)):
        spots = [off * right + row * ahead for off in offsets]
        free = _free_spots(world, np.array(spots).reshape(-1, 2))
        chosen += [(line, off, xy) for off, xy, ok in zip(offsets, spots, free) if ok]
        if len(chosen) >= n:
            break
    chosen = sorted(chosen[:n], key=lambda c: (c[0], c[1]))  # sysids run along the start line, then the next
    return [(float(xy[0]), float(xy[1])) for _, _, xy in chosen]


def _grid_offsets(extent: np.ndarray, shift: float) -> list[float]:
    """Grid positions (multiples of START_SPACING_M plus ``shift`` of one) over ``extent``, nearest 0 first."""
    lo = math.ceil(float(extent.min()) / START_SPACING_M - shift)
    hi = math.floor(float(extent.max()) / START_SPACING_M - shift)
    steps = sorted(range(lo, hi + 1), key=lambda k: (abs(k + shift), k))
    return [(k + shift) * START_SPACING_M for k in steps]


def _free_spots(world: World, xy: np.ndarray) -> np.ndarray:
    if len(xy) == 0:
        return np.zeros(0, dtype=bool)
    points = shapely.points(xy)
    free = shapely.contains_xy(world.area, xy[:, 0], xy[:, 1])
    free &= ~shapely.dwithin(world.area.boundary, points, START_CLEARANCE_M)
    if world.obstacles:
        free &= ~shapely.dwithin(world.obstacle_union, points, START_CLEARANCE_M)
    return free


def lonlat_of(world: World) -> PolynomialLonLat:
    """The telemetry's fast lon/lat over the area and the margin round it; WorldError where none holds."""
    minx, miny, maxx, maxy = world.area.bounds
    half = max(abs(minx), abs(miny), abs(maxx), abs(maxy)) + FLY_MARGIN_M
    try:
        return fitted_lonlat(world.frame, half)
    except ValueError:
        raise WorldError(f"world {world.name!r}: the area and the {FLY_MARGIN_M / 1000:g} km round it that vehicles "
                         f"may fly {_chart_trouble(world.frame, half)}, where the simulator's local lon/lat "
                         "conversion does not hold") from None


def _chart_trouble(frame: LocalFrame, half: float) -> str:
    # Longitude wraps at the antimeridian and races round near a pole; with
    # the pole inside the square longitude wraps too, so the pole is told first.
    lon, _ = frame.to_lonlat(np.array([-half, half, -half, half]), np.array([-half, -half, half, half]))
    pole_m = (90.0 - abs(frame.lat)) * 111_320.0
    if np.ptp(lon) > 180.0 and pole_m > 2 * half:
        return "cross the antimeridian (longitude 180)"
    return f"come too close to the {'north' if frame.lat > 0 else 'south'} pole"


class Simulation:
    def __init__(self, world: World, config: SimConfig, truth: TruthLog | None = None) -> None:
        self.world = world
        self.config = config
        self.dt = 1.0 / config.rate_hz
        self.t = 0.0
        self.counters = SimCounters()
        self.truth = truth
        profile = Profile(config.autopilot, config.frame)
        polys = [o.polygon for o in world.obstacles]
        self.caster = RayCaster(polys)
        self.contact = ObstacleContact(polys)
        lonlat = lonlat_of(world)
        self.vehicles = [
            SimVehicle(VehicleConfig(sysid=config.first_sysid + i, profile=profile, noise=config.noise, sensor=config.sensor,
                                     streams=config.streams, params=config.params, start=pose, seed=config.seed,
                                     mission_item_timeout_s=config.mission_item_timeout_s),
                       world.frame, world.home, lonlat)
            for i, pose in enumerate(start_poses(world, config.vehicles, self.caster))
        ]
        self._kills = dict(config.kills)
        self._revives = dict(config.revives)
        self._pose_every = max(1, int(round(config.rate_hz / config.truth_pose_hz)))
        self._beam_rad = np.asarray(config.sensor.beam_angles(), dtype=float)

    def tick(self) -> list[tuple[SimVehicle, list[M.MAVLink_message]]]:
        dt = self.dt
        self.counters.ticks += 1
        self.t = t = self.counters.ticks * dt  # no accumulated float drift
        vehicles = self.vehicles
        for v in vehicles:
            v.step(t, dt)
        self._collisions(t)
        self.counters.crashes = sum(v.counters.crashes for v in vehicles)
        self._scans(t)
        for table, silent, kind in ((self._kills, True, "killed"), (self._revives, False, "revived")):
            for sysid, when in list(table.items()):
                if t >= when and (silent or sysid not in self._kills):  # a revive waits for its kill
                    for v in vehicles:
                        if v.sysid == sysid:
                            v.silent = silent
                    if self.truth:
                        self.truth.event(t, kind, sysid=sysid)
                    del table[sysid]
        if self.truth and self.counters.ticks % self._pose_every == 0:
            self.truth.poses(t, vehicles)
        out = []
        for v in vehicles:
            msgs = v.telemetry(t)
            if msgs and not v.silent:
                out.append((v, msgs))
                self.counters.messages += len(msgs)
        return out

    def _collisions(self, t: float) -> None:
        live = [v for v in self.vehicles if not v.state.crashed]
        if not live:
            return
        xs = np.fromiter((v.state.x for v in live), float, len(live))
        ys = np.fromiter((v.state.y for v in live), float, len(live))
        inside = self.contact.inside(xs, ys)
        for v, idx in zip(live, inside):
            if idx >= 0:
                v.crash(t)
                if self.truth:
                    self.truth.event(t, "crash", sysid=v.sysid, obstacle=int(idx),
                                     x=round(v.state.x, 3), y=round(v.state.y, 3))

    def _scans(self, t: float) -> None:
        due = [v for v in self.vehicles if not v.state.crashed and v.scan_due(t)]
        if not due:
            return
        nb = len(self._beam_rad)
        origins = np.repeat(np.array([[v.state.x, v.state.y] for v in due]), nb, axis=0)
        yaws = np.repeat(np.array([v.state.yaw for v in due]), nb)
        headings = yaws + np.tile(self._beam_rad, len(due))
        max_range = np.repeat(np.array([v.range_max for v in due]), nb)
        dist, obstacle = self.caster.cast(origins, headings, max_range)
        self.counters.rays += len(dist)
        hit = np.isfinite(dist) & (dist < max_range)
        self.counters.hits += int(hit.sum())
        for j, v in enumerate(due):
            d = dist[j * nb:(j + 1) * nb].copy()
            h = hit[j * nb:(j + 1) * nb]
            sigma = v.range_sigma
            if sigma > 0 and h.any():
                d[h] += v.range_rng.normal(0.0, sigma, int(h.sum()))
            d[~h] = np.inf
            v.last_ranges = d.tolist()
        if self.truth and hit.any():
            idx = np.nonzero(hit)[0]
            sysids = np.repeat(np.array([v.sysid for v in due]), nb)[idx]
            beams = np.tile(np.arange(nb), len(due))[idx]
            r = dist[idx]
            px = origins[idx, 0] + r * np.sin(headings[idx])
            py = origins[idx, 1] + r * np.cos(headings[idx])
            self.truth.hits(t, sysids, beams, r, px, py, obstacle[idx])
