"""Synthetic range scans of a bundled world's true obstacles (test code: it reads the truth).

A vehicle flies the stand-off orbit of each obstacle and its 16-beam
scanner is cast against the true boundaries with the stub's own ray
caster; pose errors (a GPS bias per pass and a heading error per scan)
and range noise are then applied the way a real pipeline sees them, so
mapping tests get the occlusions and the error structure of a stub
flight without running one.  `gcs` itself never reads the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from sitl_stub.sensors import RayCaster
from sitl_stub.world import World, load_world


@dataclass(frozen=True)
class Scan:
    """Range returns in local metres: hits only, as the mapper sees them."""

    points: np.ndarray  # (n, 2)
    cov: np.ndarray  # (n, 2, 2)
    origin: np.ndarray  # (n, 2)
    t: np.ndarray  # (n,)
    obstacle: np.ndarray  # (n,) true obstacle index (for checks only)
    vehicle: np.ndarray  # (n,) which orbit (one vehicle per obstacle orbit, from 1)


def orbit(polygon: shapely.Polygon, offset: float, step: float) -> np.ndarray:
    ring = polygon.buffer(offset, quad_segs=32).exterior
    s = np.arange(0.0, ring.length, step)
    return shapely.get_coordinates(shapely.line_interpolate_point(ring, s))


def scan_world(world: World | str, *, offset: float = 30.0, speed: float = 20.0, rate: float = 10.0,
               beams: int = 16, max_range: float = 120.0, bias_sigma: float = 1.0, heading_sigma_deg: float = 1.0,
               range_sigma: float = 0.05, laps: float = 1.0, seed: int = 0,
               obstacles: list[int] | None = None) -> Scan:
    w = load_world(world) if isinstance(world, str) else world
    caster = RayCaster([o.polygon for o in w.obstacles])
    rng = np.random.default_rng(seed)
    angles = np.arange(beams) * (2 * np.pi / beams)
    out: list[tuple[np.ndarray, ...]] = []
    t0 = 0.0
    for k, ob in enumerate(w.obstacles):
        if obstacles is not None and k not in obstacles:
            continue
        path = orbit(ob.polygon, offset, speed / rate)
        n = int(len(path) * laps)
        path = np.resize(path, (n, 2))
        # Another obstacle's orbit may run through this one; a real vehicle would not be there.
        clear = caster.contact.inside(path[:, 0], path[:, 1]) < 0
        path = path[clear]
        n = len(path)
        nxt = np.roll(path, -1, axis=0)
        yaw = np.arctan2(nxt[:, 0] - path[:, 0], nxt[:, 1] - path[:, 1])  # clockwise from north
        dist, idx = caster.scan(path[:, 0], path[:, 1], yaw, angles, max_range)
        bias = rng.normal(0.0, bias_sigma, 2)
        hdg_err = rng.normal(0.0, np.radians(heading_sigma_deg), n)
        b = (yaw + hdg_err)[:, None] + angles[None, :]
        r = dist + rng.normal(0.0, range_sigma, dist.shape)
        est = path + bias
        hit = np.isfinite(dist) & (dist > 0)
        px = est[:, 0, None] + r * np.sin(b)
        py = est[:, 1, None] + r * np.cos(b)
        sig_b = np.radians(heading_sigma_deg)
        # covariance of a hit: pose (bias) + bearing (r * sigma_b across) + range along
        ux, uy = np.sin(b), np.cos(b)
        c = np.empty(dist.shape + (2, 2))
        rr = np.where(hit, r, 0.0)
        ca, cb = range_sigma**2, (rr * sig_b) ** 2
        c[..., 0, 0] = ca * ux * ux + cb * uy * uy + bias_sigma**2
        c[..., 1, 1] = ca * uy * uy + cb * ux * ux + bias_sigma**2
        c[..., 0, 1] = c[..., 1, 0] = (ca - cb) * ux * uy
        tt = t0 + np.arange(n) / rate
        t0 = tt[-1] + 1.0
        out.append((np.column_stack([px[hit], py[hit]]), c[hit], np.repeat(est, beams, 0).reshape(n, beams, 2)[hit],
                    np.repeat(tt, beams).reshape(n, beams)[hit], idx[hit], np.full(int(hit.sum()), k + 1)))
    return Scan(*(np.concatenate([o[i] for o in out]) for i in range(6)))


def barn_and_silo(seed: int = 0) -> tuple[np.ndarray, np.ndarray, shapely.Polygon, shapely.Polygon]:
    """Returns of a 70 x 45 m barn and a 25 m silo 12 m east of it, each seen from its own far sides
    only (the barn from the west, north and south, the silo round 240 degrees of its east): together
    seen from all round, but no ray ever crossed the gap between them.  (points, origins, barn, silo)."""
    rng = np.random.default_rng(seed)
    xs = np.arange(-69.5, 0.0, 0.5)
    ys = np.arange(0.5, 45.0, 0.5)
    a = np.radians(np.arange(-120.0, 120.0, 1.0))
    u = np.column_stack([np.cos(a), np.sin(a)])
    centre = np.array([37.0, 22.5])
    pts = np.vstack([np.column_stack([xs, np.full_like(xs, 45.0)]), np.column_stack([xs, np.zeros_like(xs)]),
                     np.column_stack([np.full_like(ys, -70.0), ys]), centre + 25.0 * u])
    org = np.vstack([np.column_stack([xs, np.full_like(xs, 65.0)]), np.column_stack([xs, np.full_like(xs, -20.0)]),
                     np.column_stack([np.full_like(ys, -90.0), ys]), centre + 45.0 * u])
    return (pts + rng.normal(0.0, 0.05, pts.shape), org, shapely.box(-70.0, 0.0, 0.0, 45.0),
            shapely.Point(*centre).buffer(25.0, quad_segs=64))
