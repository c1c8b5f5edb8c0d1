"""Vertex selection by Discrete Curve Evolution (a pure module).

The seed's "remove the vertex of least length and curvature first" is
Discrete Curve Evolution [Latecki & Lakaemper 1999]: a vertex's relevance
is K = beta * l1 * l2 / (l1 + l2), beta its turning angle and l1, l2 its
edge lengths, and the least relevant vertex goes first.  K is small for a
vertex on a straight run (beta ~ 0) and for a short zigzag of noise
(l1, l2 small), large for a real corner between long edges, so what
survives is spread along the boundary and sits where it bends.

Removing a vertex replaces its two edges by the chord; when the triangle
(prev, v, next) holds another remaining vertex, that chord would cross the
boundary, so such a vertex is skipped until a neighbour changes (DESIGN.md,
vertex selection).  A simple ring therefore stays simple.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["relevance", "select_vertices", "spread_vertices"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


def relevance(prev: F64, v: F64, nxt: F64) -> F64:
    """DCE relevance K of vertices ``v`` (n, 2) between ``prev`` and ``nxt``, vectorised."""
    a = v - prev
    b = nxt - v
    l1 = np.hypot(a[..., 0], a[..., 1])
    l2 = np.hypot(b[..., 0], b[..., 1])
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    beta = np.abs(np.arctan2(cross, dot))
    with np.errstate(invalid="ignore", divide="ignore"):
        k = beta * l1 * l2 / (l1 + l2)
    return np.where(l1 + l2 > 0, k, 0.0)


def _relevance_at(xy: list[list[float]], p: int, v: int, n: int) -> float:
    """`relevance` of one vertex, in Python floats: numpy's per-call cost on two-element rows was
    most of an evolution's time (it runs twice per removal)."""
    px, py = xy[p]
    vx, vy = xy[v]
    nx, ny = xy[n]
    ax, ay, bx, by = vx - px, vy - py, nx - vx, ny - vy
    l1, l2 = math.hypot(ax, ay), math.hypot(bx, by)
    if not l1 + l2 > 0:
        return 0.0
    return abs(math.atan2(ax * by - ay * bx, ax * bx + ay * by)) * l1 * l2 / (l1 + l2)


def _triangle_holds(p: F64, a: F64, b: F64, c: F64) -> bool:
    """Whether any of the points ``p`` (m, 2) lies in the closed triangle abc (either orientation)."""
    if len(p) == 0:
        return False
    d1 = (b[0] - a[0]) * (p[:, 1] - a[1]) - (b[1] - a[1]) * (p[:, 0] - a[0])
    d2 = (c[0] - b[0]) * (p[:, 1] - b[1]) - (c[1] - b[1]) * (p[:, 0] - b[0])
    d3 = (a[0] - c[0]) * (p[:, 1] - c[1]) - (a[1] - c[1]) * (p[:, 0] - c[0])
    neg = (d1 < 0) | (d2 < 0) | (d3 < 0)
    pos = (d1 > 0) | (d2 > 0) | (d3 > 0)
    return bool(np.any(~(neg & pos)))


SCAN_MAX = 200  # remaining vertices up to which a Python walk of the ring beats numpy's box test


def _ring_holds(xy: list[list[float]], nxt: list[int], p: int, v: int, n: int) -> bool:
    """`_triangle_holds` for the triangle (p, v, n) of the ring and its other remaining vertices
    (``n``'s successors round to ``p``), box test first, in Python floats (the same arithmetic).
    On the 60-vertex rings a fit thins, numpy's per-call cost was most of the box test's: this walk
    halves `select_vertices` there (0.41 -> 0.21 ms); past a few hundred vertices numpy's wins."""
    (ax, ay), (bx, by), (cx, cy) = xy[p], xy[v], xy[n]
    lo_x, hi_x, lo_y, hi_y = min(ax, bx, cx), max(ax, bx, cx), min(ay, by, cy), max(ay, by, cy)
    j = nxt[n]
    while j != p:
        x, y = xy[j]
        if lo_x <= x <= hi_x and lo_y <= y <= hi_y:
            d1 = (bx - ax) * (y - ay) - (by - ay) * (x - ax)
            d2 = (cx - bx) * (y - by) - (cy - by) * (x - bx)
            d3 = (ax - cx) * (y - cy) - (ay - cy) * (x - cx)
            if not ((d1 < 0 or d2 < 0 or d3 < 0) and (d1 > 0 or d2 > 0 or d3 > 0)):
                return True
        j = nxt[j]
    return False


def select_vertices(ring: ArrayLike, keep: int = 20) -> I64:
    """Indices (ascending) of the ``keep`` most relevant vertices of the closed ring (m, 2).

    The ring must not repeat its first point.  Rings with ``keep`` or fewer
    vertices come back whole.  When every remaining vertex is blocked by the
    triangle rule the evolution stops early with more than ``keep`` vertices
    rather than make the ring cross itself.
    """
    pts = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
    m = len(pts)
    if keep < 3:
        raise ValueError(f"keep must be >= 3, got {keep}")
    if m <= keep:
        return np.arange(m, dtype=np.int64)
    # The bookkeeping is in Python lists: the loop touches single entries, where numpy's
    # per-element cost was most of an evolution's time; numpy is kept for the box test over all.
    prev = [m - 1, *range(m - 1)]
    nxt = [*range(1, m), 0]
    alive = np.ones(m, dtype=bool)
    stamp = [0] * m  # lazy deletion: a heap entry is current when its stamp matches
    k0 = relevance(pts[prev], pts, pts[nxt])
    heap = [(float(k0[i]), i, 0) for i in range(m)]
    heapq.heapify(heap)
    xy = pts.tolist()
    xs, ys = pts[:, 0].copy(), pts[:, 1].copy()
    blocked: list[int] = []
    count = m
    while count > keep and heap:
        _, i, s = heapq.heappop(heap)
        if not alive[i] or s != stamp[i]:
            continue
        p, n = prev[i], nxt[i]
        if count <= SCAN_MAX:
            held = _ring_holds(xy, nxt, p, i, n)
        else:
            # The triangle test only needs the vertices near it: those within its bounding box.
            (ax, ay), (bx, by), (cx, cy) = xy[p], xy[i], xy[n]
            box = ((xs >= min(ax, bx, cx)) & (xs <= max(ax, bx, cx)) & (ys >= min(ay, by, cy))
                   & (ys <= max(ay, by, cy)) & alive)
            box[[p, i, n]] = False
            held = bool(box.any()) and _triangle_holds(pts[box], pts[p], pts[i], pts[n])
        if held:
            blocked.append(i)
            continue
        alive[i] = False
        count -= 1
        nxt[p], prev[n] = n, p
        # A neighbour changed, so vertices blocked by the old triangle may now go.
        for j in (p, n, *blocked):
            if alive[j]:
                stamp[j] += 1
                heapq.heappush(heap, (_relevance_at(xy, prev[j], j, nxt[j]), j, stamp[j]))
        blocked.clear()
    return np.flatnonzero(alive).astype(np.int64)


def spread_vertices(m: int, kept: ArrayLike, target: int) -> I64:
    """``kept`` (ascending indices into a closed ring of ``m`` evenly spaced points) and more of the
    ring's points, each one halving the longest run between two vertices, until ``target`` (or all
    ``m``): the vertices a shape with few corners lacks (a box's outline thins to its four rounded
    corners, 13-15 points, and DCE has nothing left to choose from)."""
    if m <= 0:
        return np.zeros(0, dtype=np.int64)
    idx = sorted({int(i) % m for i in np.asarray(kept, dtype=np.int64).tolist()})
    if not idx:
        idx = [0]
    while len(idx) < min(target, m):
        gaps = [(idx[(k + 1) % len(idx)] - idx[k]) % m or m for k in range(len(idx))]
        k = int(np.argmax(gaps))
        idx.append((idx[k] + gaps[k] // 2) % m)
        idx.sort()
    return np.array(idx, dtype=np.int64)
