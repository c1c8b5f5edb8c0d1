"""Splinegon: build from 20 vertices, point queries over 5000 returns, polygon out.

The obstacle: 20 vertices round a lobed shape about 80 m across (radius
40 m +- 25 %, irregular spacing), as the mapper hands over after vertex
selection.  The points: 5000 range returns on its boundary with 1.5 m
noise (DESIGN.md's hard case for fitting; the mapper calls `distance` on
such points inside a least-squares fit), and for contrast 5000 points
uniform over a box 50 % wider than the shape (points far from the curve
cost more: the nearest-vertex bound prunes fewer arcs).

Reported: the median of many runs (this machine is shared, the median is
what a fit would see), and the best.  Peer: shapely on the polygon at
the map tolerance (0.05 m), prepared, for the same points: its distance
to the exterior ring and `contains_xy` (answers within 0.05 m of ours).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterator

import numpy as np
import shapely

from gcs.geometry.splinegon import MAP_TOL, Splinegon

N_VERTICES = 20
N_POINTS = 5000


def _shape(seed: int = 2026) -> np.ndarray:
    rng = np.random.default_rng(seed)
    gaps = rng.uniform(0.5, 1.0, N_VERTICES)
    a = np.cumsum(gaps) / gaps.sum() * 2 * np.pi
    r = 40.0 * (1 + 0.25 * np.sin(3 * a) + 0.05 * rng.uniform(-1, 1, N_VERTICES))
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def _times(f: Callable[[], object], repeat: int) -> tuple[float, float]:
    f()  # warm up (caches, scratch buffers)
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3, min(ts) * 1e3


def run() -> Iterator[dict]:
    v = _shape()
    sg = Splinegon.from_vertices(v)
    rng = np.random.default_rng(7)
    near = sg.sample(sg.perimeter / N_POINTS) + rng.normal(0.0, 1.5, (N_POINTS, 2))
    x0, y0, x1, y1 = sg.bounds
    w, h = x1 - x0, y1 - y0
    box = np.column_stack([rng.uniform(x0 - w / 4, x1 + w / 4, N_POINTS), rng.uniform(y0 - h / 4, y1 + h / 4, N_POINTS)])

    def build() -> None:
        s = Splinegon.from_vertices(v)
        s.arcs.radius.sum()
        s.area  # noqa: B018 - the property is the work

    med, best = _times(build, 2000)
    yield {"name": "splinegon_build_20", "value": round(med, 4), "unit": "ms", "best": round(best, 4),
           "goal": "< 1 ms median", "what": "from_vertices (tangents, 40 arcs, guard, orientation) + arcs + area"}

    poly = sg.to_polygon(MAP_TOL)
    ring = poly.exterior
    shapely.prepare(poly)
    shapely.prepare(ring)
    for label, pts in (("5000", near), ("5000_box", box)):
        med, best = _times(lambda pts=pts: sg.distance(pts), 200)
        pmed, _ = _times(lambda pts=pts: shapely.distance(ring, shapely.points(pts)), 20)
        err = float(np.abs(sg.distance(pts) - shapely.distance(ring, shapely.points(pts))).max())
        yield {"name": f"splinegon_distance_{label}", "value": round(med, 3), "unit": "ms", "best": round(best, 3),
               "peer": "shapely distance to the 0.05 m ring", "peer_value": round(pmed, 3),
               "max_diff_m": round(err, 4)}
        med, best = _times(lambda pts=pts: sg.contains(pts), 200)
        pmed, _ = _times(lambda pts=pts: shapely.contains_xy(poly, pts[:, 0], pts[:, 1]), 50)
        yield {"name": f"splinegon_contains_{label}", "value": round(med, 3), "unit": "ms", "best": round(best, 3),
               "peer": "shapely contains_xy, 0.05 m polygon, prepared", "peer_value": round(pmed, 3)}
        med, best = _times(lambda pts=pts: sg.signed_distance(pts), 200)
        yield {"name": f"splinegon_signed_distance_{label}", "value": round(med, 3), "unit": "ms",
               "best": round(best, 3)}

    med, best = _times(lambda: sg.to_polygon(MAP_TOL), 500)
    yield {"name": "splinegon_to_polygon", "value": round(med, 4), "unit": "ms", "best": round(best, 4),
           "tol_m": MAP_TOL, "polygon_vertices": len(ring.coords) - 1}
    med, best = _times(lambda: sg.is_simple(), 200)
    yield {"name": "splinegon_is_simple", "value": round(med, 4), "unit": "ms", "best": round(best, 4)}
    other = Splinegon.from_vertices(v * 0.6 + np.array([50.0, 0.0]))
    med, best = _times(lambda: sg.intersects(other), 200)
    yield {"name": "splinegon_intersects", "value": round(med, 4), "unit": "ms", "best": round(best, 4)}
    med, best = _times(lambda: sg.to_feature(lambda xy: xy * 1e-5), 200)
    yield {"name": "splinegon_to_feature", "value": round(med, 4), "unit": "ms", "best": round(best, 4)}
