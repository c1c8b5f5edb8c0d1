"""Hex cover: circle count against Kershner's asymptotic A / (2.598 R^2), and the time for 5 km.

Squares of side 200 m to 5 km with R = 60 m.  The ratio tends to 1 as the
area grows (the boundary's share of circles shrinks like the perimeter
over the area); the lattice is checked hole-free with `coverage_gap`.
"""

from __future__ import annotations

import time
from typing import Iterator

import shapely

from gcs.geometry.coverage import coverage_gap, hex_cover, kershner_count_asymptotic

R = 60.0
SIDES = (200, 500, 1000, 2000, 5000)


def run() -> Iterator[dict]:
    for side in SIDES:
        area = shapely.box(0, 0, side, side)
        n = len(hex_cover(area, R))
        asym = kershner_count_asymptotic(side * side, R)
        yield {"name": f"hex_cover_count_over_kershner_{side}m", "value": round(n / asym, 4), "unit": "ratio",
               "circles": n, "asymptotic": round(asym, 1)}
    area = shapely.box(0, 0, 5000, 5000)
    best = float("inf")
    for _ in range(10):
        t0 = time.perf_counter()
        c = hex_cover(area, R)
        best = min(best, time.perf_counter() - t0)
    yield {"name": "hex_cover_time_5km_square", "value": round(best * 1e3, 2), "unit": "ms", "circles": len(c)}
    t0 = time.perf_counter()
    gap = coverage_gap(area, c, R)
    yield {"name": "coverage_gap_5km_square", "value": gap, "unit": "m", "goal": "<= 1e-9",
           "time_ms": round((time.perf_counter() - t0) * 1e3, 1)}
