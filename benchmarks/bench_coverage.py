"""Hex cover: circle count against Kershner's asymptotic A / (2.598 R^2), and the time for 5 km.

Squares of side 200 m to 5 km with R = 60 m, and again with R = 25 m.
The ratio tends to 1 as the area grows (the boundary's share of circles
shrinks like the perimeter over the area), so it is a function of side/R,
not of the side alone: the scan over side/R gives the side from which the
cover is always within the issue's 5 %.  At 1 km with R = 60 m two more
figures show that the lattice cannot do better there: the smallest count
over a grid of lattice offsets, and the lower bound any offset of the
lattice obeys, (L/(1.5R) + 1/3) * (L/(sqrt(3)R) + 1/2) circles (see
docs/algorithms.md).  The 5 km lattice is checked hole-free with
`coverage_gap`.
"""

from __future__ import annotations

import math
import time
from typing import Iterator

import numpy as np
import shapely

from gcs.geometry.coverage import (
    coverage_gap,
    hex_cells,
    hex_cover,
    kershner_count_asymptotic,
    kershner_rectangle,
)

R = 60.0
SIDES = (200, 500, 1000, 2000, 5000)
R_SMALL = 25.0
OFFSETS = 12  # per lattice period along x and along y
SCAN = np.arange(20.0, 130.01, 0.25)  # side / R


def _ratio(side: float, r: float) -> tuple[int, float]:
    n = len(hex_cover(shapely.box(0, 0, side, side), r))
    return n, n / kershner_count_asymptotic(side * side, r)


def _best_offset_count(side: float, r: float) -> int:
    """Fewest circles over OFFSETS^2 shifts of the lattice against the square (cells meeting it, as hex_cover)."""
    area = shapely.box(0, 0, side, side)
    shapely.prepare(area)
    best = 1 << 62
    for i in range(OFFSETS):
        for j in range(OFFSETS):
            dx, dy = 3.0 * r * i / OFFSETS, math.sqrt(3.0) * r * j / OFFSETS  # one period of the lattice
            cand = kershner_rectangle(side + 3.0 * r, side + math.sqrt(3.0) * r, r, origin=(-dx, -dy))
            cells = hex_cells(cand, r)
            hit = shapely.intersects(area, cells)
            hit[hit] = ~shapely.touches(area, cells[hit])
            best = min(best, int(hit.sum()))
    return best


def run() -> Iterator[dict]:
    for side in SIDES:
        n, ratio = _ratio(side, R)
        yield {"name": f"hex_cover_count_over_kershner_{side}m", "value": round(ratio, 4), "unit": "ratio",
               "radius_m": R, "circles": n, "asymptotic": round(kershner_count_asymptotic(side * side, R), 1),
               "goal": "<= 1.05 from 1 km" if side >= 1000 else ""}
    asym = kershner_count_asymptotic(1000.0**2, R)
    yield {"name": "hex_cover_best_offset_count_over_kershner_1000m", "value": round(_best_offset_count(1000.0, R) / asym, 4),
           "unit": "ratio", "radius_m": R, "offsets": OFFSETS * OFFSETS}
    bound = (1000.0 / (1.5 * R) + 1.0 / 3.0) * (1000.0 / (math.sqrt(3.0) * R) + 0.5)
    yield {"name": "hex_cover_lattice_bound_over_kershner_1000m", "value": round(bound / asym, 4), "unit": "ratio",
           "radius_m": R, "note": "no lattice offset does better"}
    for side in SIDES:
        n, ratio = _ratio(side, R_SMALL)
        yield {"name": f"hex_cover_count_over_kershner_{side}m_R{int(R_SMALL)}", "value": round(ratio, 4),
               "unit": "ratio", "radius_m": R_SMALL, "circles": n}
    ratios = np.array([_ratio(k * 10.0, 10.0)[1] for k in SCAN])
    over = SCAN[ratios > 1.05]
    yield {"name": "hex_cover_within_5pct_from_side_over_R", "value": float(over.max() + 0.25) if len(over) else float(SCAN[0]),
           "unit": "side/R", "scanned": f"{SCAN[0]:g}-{SCAN[-1]:g} R step 0.25 R",
           "worst_ratio_from_40R": round(float(ratios[SCAN >= 40].max()), 4)}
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
