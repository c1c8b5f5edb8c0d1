"""Fly one stub vehicle round each true obstacle with `gcs`, recording a tlog (test code: it reads the truth).

Which obstacles to orbit comes from the world file, the one thing here
that `gcs` would not know; everything the map is then built from is the
vehicles' MAVLink telemetry in the tlog.  Search and the decision of what
to map are the planner's and are tested elsewhere: this isolates how well
the mapper turns real stub telemetry into splinegons.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from pymavlink.dialects.v20 import common as M

from gcs.fleet.fleet import Fleet, FleetSettings
from gcs.planner.mapping_plan import standoff_orbit
from gcs.protocol.mission import MissionError, MissionItemInt
from sitl_stub.sensors import RayCaster
from sitl_stub.sim import TAKEOFF_RUN_M, start_poses
from sitl_stub.world import World

ALT_M = 30.0
TURN_RADIUS_M = 40.0  # the stub plane's minimum turn radius
COPTER_TURN_M = 5.0  # a copter turns on the spot; the orbit is smoothed to this
COPTER_OFFSET_M = 15.0


def clusters(world: World, standoff: float) -> list[shapely.Polygon]:
    """Obstacles whose stand-off orbits would touch are orbited together (a vehicle cannot fly between)."""
    grown = [o.polygon.buffer(standoff + 15.0) for o in world.obstacles]
    merged = shapely.union_all(grown)
    parts = list(getattr(merged, "geoms", [merged]))
    out = []
    for part in parts:
        members = [o.polygon for o, g in zip(world.obstacles, grown) if g.intersects(part)]
        out.append(shapely.union_all(members))
    return out


def transit(start: np.ndarray, goal: np.ndarray, blocked: shapely.Geometry, clearance: float) -> list[np.ndarray]:
    """Shortest path start -> goal round ``blocked`` on a visibility graph of its grown outline."""
    grown = shapely.simplify(blocked.buffer(clearance * 1.4, quad_segs=4), 5.0)
    # The ends themselves may sit inside the clearance (a stand-off orbit is 1 clearance out): only the
    # legs' middles must stay clear.
    check = blocked.buffer(clearance).difference(shapely.Point(*start).buffer(clearance * 0.5)) \
        .difference(shapely.Point(*goal).buffer(clearance * 0.5))
    nodes = [start, goal]
    for g in getattr(grown, "geoms", [grown]):
        nodes.extend(np.asarray(g.exterior.coords)[:-1])
    pts = np.array(nodes)
    n = len(pts)
    segs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    lines = shapely.linestrings(np.stack([pts[[i for i, _ in segs]], pts[[j for _, j in segs]]], axis=1))
    ok = ~shapely.intersects(lines, check)
    w = np.full((n, n), np.inf)
    for (i, j), good in zip(segs, ok):
        if good:
            w[i, j] = w[j, i] = float(np.hypot(*(pts[i] - pts[j])))
    from scipy.sparse.csgraph import dijkstra

    dist, pred = dijkstra(np.where(np.isfinite(w), w, 0.0), indices=0, return_predecessors=True)
    if not np.isfinite(dist[1]):
        return [goal]
    path, k = [], 1
    while k != 0:
        path.append(pts[k])
        k = pred[k]
    return path[::-1]


def orbit_items(world: World, region: shapely.Geometry, *, alt: float = ALT_M, offset: float = 30.0,
                laps: float = 1.1, spacing: float = 12.0, frame: str = "plane",
                phase: float = 0.0) -> tuple[list[MissionItemInt], int]:
    """Takeoff, a transit clear of every obstacle, the stand-off orbit of ``region``, back, loiter.

    Also returns the seq of the first item after the orbit: the mapping is done when it is current.
    """
    rho = TURN_RADIUS_M if frame == "plane" else COPTER_TURN_M
    if frame != "plane":
        # A copter can fly into a bay a plane cannot turn in: a closer orbit follows the horseshoe's
        # mouth instead of sealing it (the stand-off orbit is a closing by the stand-off).
        offset = min(offset, COPTER_OFFSET_M)
    ring, standoff = standoff_orbit(region, offset, rho, spacing)
    others = shapely.union_all([o.polygon for o in world.obstacles])
    # The stub's planes climb out along a clear run from home (test code may ask the stub where).
    _, _, yaw = start_poses(world, 1, RayCaster([o.polygon for o in world.obstacles]))[0]
    # The first waypoint: as far out along that run as keeps a stand-off from every obstacle (a
    # copter climbs on the spot and goes from there).
    heading = np.array([math.sin(yaw), math.cos(yaw)])
    runs = np.arange(0.8 * TAKEOFF_RUN_M, 100.0, -20.0)
    clear = [d for d in runs if shapely.Point(*(d * heading)).distance(others) > 1.5 * standoff]
    takeoff_end = (clear[0] if clear else 100.0) * heading if frame == "plane" else np.zeros(2)
    near = int(np.argmin(np.hypot(ring[:, 0] - takeoff_end[0], ring[:, 1] - takeoff_end[1])))
    near = (near + int(round(phase * len(ring)))) % len(ring)  # several vehicles: spread round the orbit
    legs = transit(takeoff_end, ring[near], others, standoff)
    # Join the orbit turning less than a right angle: arriving against its direction, a plane's U-turn
    # (40 m radius) swings inside a 41 m stand-off and into the obstacle.
    arrive = legs[-1] - (legs[-2] if len(legs) > 1 else takeoff_end)
    if float(np.dot(arrive, ring[(near + 1) % len(ring)] - ring[near - 1])) < 0:
        ring = ring[::-1].copy()
        near = len(ring) - 1 - near
    n = int(math.ceil(len(ring) * laps))
    orbit = [ring[(near + j) % len(ring)] for j in range(1, n)]
    home_again = transit(orbit[-1], takeoff_end, others, standoff)  # loiter where nothing is near
    path = np.array([*legs, *orbit, *home_again])
    after_orbit = 1 + len(legs) + len(orbit)
    lon, lat = world.frame.to_lonlat(path[:, 0], path[:, 1])

    def item(cmd: int, p3: float = 0.0, lat_: float = 0.0, lon_: float = 0.0, p2: float = 0.0) -> MissionItemInt:
        return MissionItemInt(len(items), M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1, 0.0, p2, p3, math.nan,
                              int(round(lat_ * 1e7)), int(round(lon_ * 1e7)), alt)

    items: list[MissionItemInt] = []
    items.append(item(M.MAV_CMD_NAV_TAKEOFF))
    for j in range(len(path)):
        items.append(item(M.MAV_CMD_NAV_WAYPOINT, 0.0, lat[j], lon[j], 10.0))
    items.append(item(M.MAV_CMD_NAV_LOITER_UNLIM, 60.0, lat[-1], lon[-1]))
    return items, after_orbit


async def fly_orbits(port: int, world: World, tlog: Path, *, timeout_s: float = 240.0,
                     frame: str = "plane", on_fleet: Callable[[Fleet], Any] | None = None,
                     per_cluster: int = 1) -> dict[int, bool]:
    """One vehicle per obstacle cluster (sysid k+1 orbits cluster k) until every mission is done or the vehicle is down."""
    regions = clusters(world, 1.02 * TURN_RADIUS_M if frame == "plane" else COPTER_OFFSET_M)
    n = len(regions) * per_cluster
    fleet = Fleet(FleetSettings(connect=(f"udpin:127.0.0.1:{port}",), tlog=str(tlog)))
    if on_fleet is not None:
        on_fleet(fleet)  # before the links open, so that a live mapper sees all the tlog records
    async with fleet:
        vs = await fleet.wait_for_vehicles(n, timeout=20)
        vs = sorted(vs, key=lambda v: v.sysid)

        finish: dict[int, int] = {}

        async def one(v, k: int) -> None:  # type: ignore[no-untyped-def]
            items, finish[v.sysid] = orbit_items(world, regions[k // per_cluster], alt=ALT_M + 6.0 * k,
                                                 frame=frame, phase=(k % per_cluster) / per_cluster)
            for attempt in range(3):  # as an operator would: a stub vehicle cancels after 5 s without an answer
                try:
                    await v.upload_mission(items)
                    break
                except MissionError:
                    if attempt == 2:
                        raise
                    # Past the vehicle's cancel window, and the replies to the failed transfer's late
                    # requests in: retried at once, a stale "no transfer" NACK ended each new upload.
                    await asyncio.sleep(6.0)
            await v.arm()
            await v.set_mode("AUTO")

        await asyncio.gather(*(one(v, k) for k, v in enumerate(vs)))
        done = {v.sysid: False for v in vs}
        loop = asyncio.get_running_loop()
        t_end = loop.time() + timeout_s
        while loop.time() < t_end and not all(done.values()):
            for v in vs:
                tel = v.telemetry()
                if tel.mission_seq >= finish[v.sysid] or tel.system_status == M.MAV_STATE_EMERGENCY:
                    done[v.sysid] = True
            await asyncio.sleep(0.2)
        return done


def fly_world(world_name: str, out_dir: Path, *stub_args: str, speedup: float = 20.0, seed: int = 1,
              timeout_s: float = 240.0, frame: str = "plane",
              on_fleet: Callable[[Fleet], Any] | None = None, per_cluster: int = 1) -> tuple[Path, dict]:
    """Start a stub on ``world_name`` with one vehicle per obstacle cluster, fly the orbits, stop it.

    Returns the tlog the gcs side recorded and the stub's summary (crashes, messages...).
    """
    import json
    import subprocess
    import sys

    from sitl_stub.world import load_world
    from tests.conftest import free_udp_port

    world = load_world(world_name)
    n = len(clusters(world, 1.02 * TURN_RADIUS_M if frame == "plane" else COPTER_OFFSET_M)) * per_cluster
    port = free_udp_port()
    out_dir.mkdir(parents=True, exist_ok=True)
    tlog = out_dir / f"{world_name}.tlog"
    tlog.unlink(missing_ok=True)  # a second run would go to default-1.tlog, and this reads default.tlog
    summary = out_dir / f"{world_name}.summary.json"
    cmd = [sys.executable, "-m", "sitl_stub", "--quiet", "--world", world_name, "--vehicles", str(n),
           "--gcs", f"udp:127.0.0.1:{port}", "--speedup", str(speedup), "--seed", str(seed),
           "--frame", frame, "--summary-json", str(summary), *stub_args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        if "sitl-stub: world" not in line:
            raise RuntimeError(f"stub did not start: {line}")
        done = asyncio.run(fly_orbits(port, world, tlog, timeout_s=timeout_s, frame=frame, on_fleet=on_fleet,
                                      per_cluster=per_cluster))
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    info = json.loads(summary.read_text()) if summary.exists() else {}
    info["orbits_done"] = done
    return tlog, info
