"""Mapping speed: a local-map update at a waypoint, one obstacle's refit, global fusion of 50 obstacles.

Data: synthetic stub scans (tests/scenes.py: the stub's own ray caster on
the bundled `default` world, 16 beams at 10 Hz, heading noise 1 degree,
range noise 0.05 m, no GPS bias) so that the figures do not depend on a
flight's timing.

* ``mapping_add_ms``: associating one scan's returns (median per scan).
* ``mapping_local_update_ms``: what a vehicle's waypoint costs, as the
  live system runs it: the returns since the last waypoint associated in
  one batch (the tracker hands them over in batches), then
  `LocalMap.update` (which refits an obstacle only once it has 15 % more
  returns than at its last fit).  Waypoints every 1 s of flight.  Median
  and p90 over every waypoint of six orbits.
* ``mapping_refit_ms``: one obstacle refitted from all its returns
  (outline, DCE, local fits, splinegon), median over the six obstacles,
  and ``mapping_polish_ms``, the least-squares polish on top.
* ``mapping_fusion_50_*``: 50 obstacles (the six scanned ones, copied on a
  grid), each orbited whole by two vehicles whose scans have their own
  noise and GPS bias (2.5 m per axis, as the stub draws it): the first
  fusion (median of five fresh global maps; a group whose best view explains the other's, once their
  offset is estimated, costs no refit; the barn's orbit in this scene
  runs through the silo 12 m away, which hides part of it, so its two
  local fits (IoU 0.57-0.69 against the truth) disagree and its 8 copies
  are refitted), the same with every group
  refitted (``refit_all``), an incremental one after one vehicle's
  update of one obstacle, and one with nothing changed.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from gcs.mapping.fit import fit_pieces, polish_splinegon
from gcs.mapping.global_map import GlobalMap
from gcs.mapping.local_map import LocalMap, MapSettings
from tests.scenes import scan_world


COLD_RUNS = 5


def _ms(t: float) -> float:
    return round(t * 1e3, 3)


def run() -> Iterator[dict[str, Any]]:
    s = scan_world("default", seed=3, bias_sigma=0.0)
    add_t: list[float] = []
    upd_t: list[float] = []
    for v in np.unique(s.vehicle):
        lm = LocalMap(int(v))
        idx = np.flatnonzero(s.vehicle == v)
        times = np.unique(s.t[idx])
        probe = LocalMap(int(v))
        for tk in times:  # per-scan association cost, on a map of its own
            b = idx[s.t[idx] == tk]
            t0 = time.perf_counter()
            probe.add(s.points[b], s.cov[b], s.origin[b], float(tk))
            add_t.append(time.perf_counter() - t0)
        for j in range(0, len(times), 10):  # a waypoint every second of flight (10 scans)
            b = idx[(s.t[idx] >= times[j]) & (s.t[idx] <= times[min(j + 9, len(times) - 1)])]
            t0 = time.perf_counter()
            lm.add(s.points[b], s.cov[b], s.origin[b], float(times[j]))
            lm.update(float(times[j]))
            upd_t.append(time.perf_counter() - t0)
    yield {"name": "mapping_add_ms", "value": _ms(statistics.median(add_t)), "unit": "ms per scan (median)"}
    yield {"name": "mapping_local_update_ms", "value": _ms(statistics.median(upd_t)),
           "unit": "ms per waypoint (median)", "p90_ms": _ms(float(np.percentile(upd_t, 90))),
           "max_ms": _ms(max(upd_t)), "waypoints": len(upd_t), "goal_ms": 1.0}

    refit, pol = [], []
    for k in np.unique(s.obstacle):
        m = s.obstacle == k
        t0 = time.perf_counter()
        shapes = fit_pieces(s.points[m], s.origin[m])
        refit.append(time.perf_counter() - t0)
        if shapes and shapes[0].splinegon is not None:
            t0 = time.perf_counter()
            polish_splinegon(shapes[0].splinegon, s.points[m][shapes[0].points])
            pol.append(time.perf_counter() - t0)
    yield {"name": "mapping_refit_ms", "value": _ms(statistics.median(refit)),
           "unit": "ms per obstacle (median of 6, ~700-1200 returns)"}
    yield {"name": "mapping_polish_ms", "value": _ms(statistics.median(pol)), "unit": "ms per obstacle (median)"}

    # 50 obstacles on a grid, each orbited whole by two vehicles with independent noise and GPS biases
    # drawn like the stub's (2.5 m per axis): what two vehicles mapping the same area hand over.
    scans = {1: scan_world("default", seed=3, bias_sigma=2.5), 2: scan_world("default", seed=4, bias_sigma=2.5)}
    kinds = np.unique(scans[1].obstacle)
    centre = {int(k): scans[1].points[scans[1].obstacle == k].mean(axis=0) for k in kinds}
    # The scene orbits each obstacle with a "vehicle" of its own bias; a copy keeps the returns of
    # its own obstacle's orbit only (one bias per vehicle, as in flight).
    orbit = {int(k): int(np.bincount(scans[1].vehicle[scans[1].obstacle == k]).argmax()) for k in kinds}
    maps = {v: LocalMap(v) for v in scans}
    for v, sc in scans.items():
        for i in range(50):
            k = int(kinds[i % len(kinds)])
            m = (sc.obstacle == k) & (sc.vehicle == orbit[k])
            shift = np.array([(i % 10) * 400.0, (i // 10) * 400.0]) - centre[k]
            maps[v].add(sc.points[m] + shift, sc.cov[m], sc.origin[m] + shift, 1.0)
        maps[v].update(1.0, force=True)
    # A first fusion is one call: its time is the median of fresh maps' first fusions (one on this
    # 2-core machine ranged 136-205 ms).
    firsts = []
    for _ in range(COLD_RUNS):
        gm = GlobalMap()
        t0 = time.perf_counter()
        gm.fuse(maps, 1.0)
        firsts.append(time.perf_counter() - t0)
    n_obs = len(gm.obstacles)
    first_refits = gm.counters["group_refits"]
    alls = []
    for _ in range(3):
        every = GlobalMap(MapSettings(explain_fraction=1.01))  # no group explained: every one refitted
        t0 = time.perf_counter()
        every.fuse(maps, 1.0)
        alls.append(time.perf_counter() - t0)
    k = int(kinds[0])
    m = (scans[1].obstacle == k) & (scans[1].vehicle == orbit[k])
    p, c, o = scans[1].points[m], scans[1].cov[m], scans[1].origin[m]
    shift = -centre[k]
    maps[1].add(p[::2] + shift + 0.01, c[::2], o[::2] + shift, 2.0)
    maps[1].update(2.0, force=True)
    t0 = time.perf_counter()
    changed = gm.fuse(maps, 2.0)
    incremental = time.perf_counter() - t0
    t0 = time.perf_counter()
    gm.fuse(maps, 3.0)
    nothing = time.perf_counter() - t0
    yield {"name": "mapping_fusion_50_first_ms", "value": _ms(statistics.median(firsts)),
           "unit": f"ms (median of {COLD_RUNS} fresh maps)", "min_ms": _ms(min(firsts)), "max_ms": _ms(max(firsts)),
           "obstacles": n_obs, "groups_refitted": first_refits, "goal_ms": 50.0}
    yield {"name": "mapping_fusion_50_refit_all_ms", "value": _ms(statistics.median(alls)),
           "unit": "ms (every group refitted, median of 3)", "groups_refitted": every.counters["group_refits"]}
    yield {"name": "mapping_fusion_50_incremental_ms", "value": _ms(incremental), "unit": "ms (one obstacle changed)",
           "changed": len(changed), "goal_ms": 50.0}
    yield {"name": "mapping_fusion_50_unchanged_ms", "value": _ms(nothing), "unit": "ms (nothing changed)",
           "goal_ms": 50.0}
