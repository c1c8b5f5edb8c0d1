"""Planner: allocation balance and plan time for 1,000 circles and 16 vehicles; mission items and their deviation.

A 2.5 km square, sensor radius R = 50 m (the Kershner cover gives ~1,000
circles), turn radius 60 m, all 16 vehicles starting at one home 100 m
south of the middle of the south edge, heading north (the CLI's setting:
everyone takes off at home).  Also two other starts: a corner, and the
vehicles spread along the south edge.  Goals (issue 4): max/min share
cost <= 1.15, plan time < 1 s (allocation: sweep, cuts, 2-opt, headings;
best of 3 runs, wall clock, and the CPU time of that run beside it, since
the machine is shared).  The spread start was the hard case while whole
columns were the grain of a share (1.47); the largest share and the
total flown are given with each balance, so that a better ratio bought
by making the cheap shares dearer would show.  Then the missions: items
per vehicle with the default 2 m deviation bound, and the largest
deviation measured on the items.
"""

from __future__ import annotations

import math
import time
from typing import Iterator

import numpy as np
import shapely

from gcs.estimation.frames import LocalFrame
from gcs.geometry.coverage import hex_cover
from gcs.planner.allocation import allocate
from gcs.planner.mission_items import MissionSettings, leg_deviation, mission_items

R = 50.0
RHO = 60.0
SIDE = 2500.0
N = 16


def _starts() -> dict[str, np.ndarray]:
    north = math.pi / 2
    return {
        "home_south_edge": np.tile([SIDE / 2, -100.0, north], (N, 1)),
        "home_corner": np.tile([-200.0, -200.0, 0.0], (N, 1)),
        "spread_south_edge": np.column_stack([np.linspace(0, SIDE, N), np.full(N, -50.0), np.full(N, north)]),
    }


def run() -> Iterator[dict]:
    centres = hex_cover(shapely.box(0, 0, SIDE, SIDE), R)
    keep = None
    for name, starts in _starts().items():
        best, cpu = math.inf, math.inf
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            a = allocate(centres, starts, RHO, R)
            if time.perf_counter() - t0 < best:
                best, cpu = time.perf_counter() - t0, time.process_time() - c0
        yield {"name": f"allocation_balance_{name}", "value": round(a.balance, 4), "unit": "max/min",
               "goal": "<= 1.15", "circles": len(centres), "vehicles": N,
               "max_share_km": round(float(a.cost.max()) / 1000, 2), "total_km": round(float(a.cost.sum()) / 1000, 1),
               "cost_km": [round(float(c) / 1000, 2) for c in a.cost]}
        yield {"name": f"plan_time_{name}", "value": round(best, 3), "unit": "s", "goal": "< 1", "cpu_s": round(cpu, 3),
               "circles": len(centres), "vehicles": N}
        if keep is None:
            keep = a
    assert keep is not None
    frame = LocalFrame(8.55, 47.4, 440.0)
    s = MissionSettings()
    t0 = time.perf_counter()
    missions = [mission_items(keep.paths(v), frame, s) for v in range(N)]
    t_items = time.perf_counter() - t0
    counts = [len(m) for m in missions]
    dev = max(leg_deviation(m, frame, keep.paths(v), step=0.1) for v, m in enumerate(missions))
    yield {"name": "mission_items_per_vehicle", "value": round(float(np.mean(counts)), 1), "unit": "items",
           "min": min(counts), "max": max(counts), "arc_step_m": round(s.arc_step(RHO), 2),
           "time_ms_all": round(t_items * 1e3, 1)}
    yield {"name": "mission_leg_deviation_max", "value": round(dev, 4), "unit": "m",
           "goal": f"<= {s.max_deviation_m} (stated)"}
