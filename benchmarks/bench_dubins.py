"""Dubins shortest paths per second: our numpy batch against OMPL, on the same 100k pairs.

Ours: `gcs.geometry.dubins.dubins_shortest` (word, segment lengths, total)
and `shortest_length` (total only), one call for all pairs, best of
several runs.  Peer: OMPL's `DubinsStateSpace(rho).distance`, one Python
call per pair with two preallocated states (PEERS.md: about 0.55M/s when
each state is set from Python).  Both answer the same pairs; the largest
relative difference is reported too.
"""

from __future__ import annotations

import time
from typing import Callable, Iterator

import numpy as np

from gcs.geometry.dubins import dubins_shortest, shortest_length

N = 100_000
RHO = 60.0


def _pairs(n: int, seed: int = 2026) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    # A 2 km square and rho = 60 m: CSC-dominated with some CCC, as on a search tour.
    s = np.column_stack([rng.uniform(-1000, 1000, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    g = np.column_stack([rng.uniform(-1000, 1000, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    close = rng.random(n) < 0.2  # a fifth within 4 rho (where the CCC words live)
    g[close, :2] = s[close, :2] + rng.uniform(-4 * RHO, 4 * RHO, (int(close.sum()), 2))
    return s, g


def _best(f: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def _ompl(s: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, float] | None:
    try:
        from ompl import base as ob
    except ImportError:
        return None
    space = ob.DubinsStateSpace(RHO)
    a, b = space.allocState(), space.allocState()
    out = np.empty(len(s))
    sl, gl = s.tolist(), g.tolist()
    dist = space.distance
    t0 = time.perf_counter()
    for i, ((x0, y0, h0), (x1, y1, h1)) in enumerate(zip(sl, gl)):
        a.setX(x0), a.setY(y0), a.setYaw(h0)
        b.setX(x1), b.setY(y1), b.setYaw(h1)
        out[i] = dist(a, b)
    return out, time.perf_counter() - t0


def run() -> Iterator[dict]:
    s, g = _pairs(N)
    dubins_shortest(s, g, RHO)  # warm up
    t_paths = _best(lambda: dubins_shortest(s, g, RHO), 15)
    t_len = _best(lambda: shortest_length(s, g, RHO), 15)
    rho_arr = np.full(N, RHO)
    t_arr = _best(lambda: dubins_shortest(s, g, rho_arr), 15)
    peer = _ompl(s, g)
    fig: dict = {"name": "dubins_shortest_paths_per_s_100k", "value": round(N / t_paths), "unit": "paths/s",
                 "goal": ">= 2.5e6"}
    if peer is not None:
        ref, t_ompl = peer
        fig |= {"peer": "ompl", "peer_value": round(N / t_ompl)}
    yield fig
    yield {"name": "dubins_shortest_lengths_per_s_100k", "value": round(N / t_len), "unit": "lengths/s",
           **({"peer": "ompl", "peer_value": round(N / peer[1])} if peer else {})}
    yield {"name": "dubins_shortest_paths_per_s_100k_rho_array", "value": round(N / t_arr), "unit": "paths/s"}
    if peer is not None:
        ours = shortest_length(s, g, RHO)
        yield {"name": "dubins_max_rel_diff_vs_ompl", "value": float(np.max(np.abs(ours - ref) / ref)),
               "unit": "relative"}
