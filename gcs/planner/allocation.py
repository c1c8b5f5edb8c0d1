"""Split the sensor circles among N vehicles into contiguous shares of about equal flying cost, and order each.

The method (DESIGN.md "Search": split the circles, order each share into a
short tour, join with Dubins curves):

1. **Sweep.**  All circle centres go into one boustrophedon order
   (`sweep_order`): lattice column by column along x, up one column and
   down the next (or zigzag row by row along y; both are tried, the one
   with the smaller largest share is kept).  Consecutive circles are
   lattice neighbours almost everywhere, so a contiguous piece of the sweep
   is a compact band, and a "contiguous share" means exactly that: a
   vehicle's circles are one run ``sweep[cuts[p]:cuts[p+1]]``.
2. **Proxy cost** (`_SweepTables`), table look-ups and at most one Dubins
   hop per piece (batched over candidate cuts): headings along the
   whole sweep by the heading DP (when 2 rho exceeds the column spacing
   every column change is a bulb turn, and bisector headings fly ~15 %
   more there), their Dubins legs in a prefix sum, and the transit from
   every start pose to every circle.  A piece may be entered at either
   end, by its first or last column flown the other way round first (two
   whole columns have both ends at the far side), or in mid-piece with a
   hop back for a short end column: [top of column 1, column 2, bottom of
   column 3] is flown up 2, down the top of 1, across 2 low down and down
   the bottom of 3.  That last entry is what lets a cut fall inside a
   column without costing a transit, so whole columns are not the grain
   of a share; the cheapest entry counts.
3. **Vehicles to pieces** by `scipy.optimize.linear_sum_assignment` on the
   transit into equal-count pieces (vehicles may start anywhere).
4. **Cut points**: a min-max linear partition first (`_minmax_cuts`:
   bisection on the largest cost, each piece in turn as long as the
   target allows), then one boundary at a time to where the larger of
   the two neighbouring proxy costs is least (Gauss-Seidel sweeps back
   and forth until nothing moves; the largest cost never rises).
   Pairwise moves alone stall where the costs step.
5. **Tours** (`_tour`): each piece in its entry order, headings by a DP
   from the fixed start pose (`dp_headings_from`, with the sweep's
   headings as extra candidates), improved by 2-opt measured with Dubins
   lengths (`two_opt`), headings again.
6. **Iterate the cuts** with measured costs (`_Plan.round`): the proxy
   is corrected per piece by what it missed (2-opt finds entries in
   mid-column), the cuts rebalanced, the tours rebuilt -- a few rounds,
   the second from the pairwise-only cuts (on small problems the min-max
   start can leave one cheap piece), the best balance kept -- then a
   polish (`_polish`) moves single cuts next to the dearest and cheapest
   piece, judged by measured costs, within an evaluation budget.

Cost = flying length: transit from the start pose + the tour; the way
home (RTL or loiter) is not counted.  Each vehicle may have its own turn
radius.  Shares are runs of one sweep, so each is a compact band of
lattice neighbours on a convex area (on a concave one the sweep can jump
a notch between columns).  Deterministic: no randomness anywhere.  Pure:
no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from gcs.geometry.dubins import (
    DubinsPaths,
    bisector_headings,
    dp_headings,
    dubins_shortest,
    shortest_length,
    wrap_angle,
)

__all__ = [
    "AllocationSettings",
    "Allocation",
    "allocate",
    "sweep_order",
    "two_opt",
    "dp_headings_from",
    "tour_headings",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.intp]

_GAIN_EPS: Final = 1e-9  # metres: a 2-opt move must gain more than rounding


@dataclass(frozen=True, slots=True)
class AllocationSettings:
    """Knobs of `allocate`.

    ``headings``: headings by dynamic programmes -- along the whole sweep
    with ``dp_candidates`` evenly spaced headings (+ the bisector) per
    circle, along each tour with ``tour_dp_candidates`` (+ the bisector and
    the sweep's heading both ways) -- or plain bisectors.
    ``two_opt_neighbours``: 2-opt tries new edges to this many nearest
    circles; ``two_opt_passes`` caps the improvement passes per round.
    ``rounds``: cut-point iterations with measured costs (1 = proxy only);
    ``polish_evals``: tours measured at most by the final cut polish;
    ``axes``: sweep orientations tried ("x": by lattice column, "y": by zigzag row);
    ``alt_start_circles``: with at most this many circles a vehicle on
    average, the second round starts from pairwise-balanced equal counts
    instead of the min-max partition.
    """

    headings: Literal["dp", "bisector"] = "dp"
    dp_candidates: int = 16
    tour_dp_candidates: int = 8
    two_opt_neighbours: int = 8
    two_opt_passes: int = 40
    rounds: int = 3
    polish_evals: int = 60
    axes: tuple[str, ...] = ("x", "y")
    alt_start_circles: int = 24

    def __post_init__(self) -> None:
        if self.headings not in ("dp", "bisector"):
            raise ValueError(f"headings must be 'dp' or 'bisector', got {self.headings!r}")
        if min(self.dp_candidates, self.tour_dp_candidates, self.two_opt_neighbours, self.rounds) < 1 or min(self.two_opt_passes, self.polish_evals, self.alt_start_circles) < 0:
            raise ValueError("dp_candidates, two_opt_neighbours, rounds must be >= 1 and two_opt_passes >= 0")
        if not self.axes or any(a not in ("x", "y") for a in self.axes):
            raise ValueError(f"axes must be a non-empty tuple of 'x' and 'y', got {self.axes!r}")


@dataclass(frozen=True, eq=False)
class Allocation:
    """Who flies which circles, in which order, at what cost.

    ``sweep`` (n,) the global boustrophedon order of centre indices;
    ``cuts`` (P+1,) piece p is ``sweep[cuts[p]:cuts[p+1]]``;
    ``piece`` (N,) the piece of each vehicle (-1: no circles, when there
    are fewer circles than vehicles).  ``tours[v]`` centre indices in
    flying order; ``poses[v]`` (m+1, 3) the start pose then each circle's
    pose (math heading) -- the Dubins tour goes through them in order.
    Lengths in metres; ``cost = transit + tour_length`` per vehicle.
    """

    centres: F64
    starts: F64
    rho: F64
    sweep: I64
    cuts: I64
    piece: I64
    tours: tuple[I64, ...]
    poses: tuple[F64, ...]
    transit: F64
    tour_length: F64

    @property
    def cost(self) -> F64:
        return self.transit + self.tour_length

    @property
    def balance(self) -> float:
        """max / min cost over the vehicles that have circles (1.0 = perfect)."""
        c = self.cost[self.piece >= 0]
        return float(c.max() / c.min()) if len(c) and c.min() > 0 else 1.0

    @property
    def owner(self) -> I64:
        """(n,) the vehicle of each centre."""
        out = np.full(len(self.centres), -1, dtype=np.intp)
        for v, t in enumerate(self.tours):
            out[t] = v
        return out

    def paths(self, v: int) -> DubinsPaths:
        """The Dubins legs of vehicle v's flight: start pose -> first circle -> ... -> last."""
        p = self.poses[v]
        return dubins_shortest(p[:-1], p[1:], self.rho[v])


# --------------------------------------------------------------------------- sweep


def _bins(c: F64, radius: float, axis: str) -> I64:
    """Lattice column (axis "x": bins 1.5 R wide along x) or zigzag row (axis "y": sqrt(3) R along y) of each point."""
    if axis == "x":
        return np.rint((c[:, 0] - c[:, 0].min()) / (1.5 * radius)).astype(np.intp)
    # A zigzag row holds one circle of every column: the odd column's at y and
    # the even column's sqrt(3) R / 2 above, neighbours sqrt(3) R apart like a column's.
    return np.floor((c[:, 1] - c[:, 1].min()) / (math.sqrt(3.0) * radius) + 1e-9).astype(np.intp)


def sweep_order(centres: ArrayLike, radius: float, axis: str = "x") -> I64:
    """Boustrophedon order of lattice centres: by column along x (or zigzag row along y), alternately up and down.

    Works for any points (they are binned into columns of width 1.5 R, or rows of sqrt(3) R).
    """
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    if axis not in ("x", "y"):
        raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
    if len(c) == 0:
        return np.empty(0, dtype=np.intp)
    _, rank = np.unique(_bins(c, radius, axis), return_inverse=True)  # 0, 1, 2, ... over the non-empty bins
    along = c[:, 1] if axis == "x" else c[:, 0]
    key = np.where(rank % 2 == 0, along, -along)
    return np.lexsort((key, rank)).astype(np.intp)


# --------------------------------------------------------------------------- headings


def tour_headings(points: ArrayLike, h0: float) -> F64:
    """Bisector headings along a tour whose first point is a start pose with fixed heading h0."""
    h = bisector_headings(points)
    h[0] = h0
    return h


def dp_headings_from(points: ArrayLike, h0: float, rho: float, k: int = 16, hints: ArrayLike | None = None) -> F64:
    """Headings minimising the Dubins length through `points` with the first heading fixed at h0.

    `gcs.geometry.dubins.dp_headings` leaves every heading free; a vehicle's
    start pose is given, so here stage 0 has the single candidate h0.  The
    other points have k evenly spaced headings, the bisector heading (so
    the result is never longer than the bisector tour) and, if given,
    ``hints`` (n, h) extra candidates per point (the planner passes the
    sweep's DP headings both ways, which lets a small k do); all
    transitions go to Dubins in one batch.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(p)
    if n < 2:
        return np.full(n, float(h0))
    extra = np.empty((n, 0)) if hints is None else np.asarray(hints, dtype=np.float64).reshape(n, -1)
    c = k + 1 + extra.shape[1]
    cand = np.empty((n, c))
    cand[:, :k] = np.arange(k) * (2 * np.pi / k)
    cand[:, k] = tour_headings(p, h0)
    cand[:, k + 1 :] = extra
    cand[0, :] = h0
    a = np.empty((n - 1, c, c, 3))
    b = np.empty((n - 1, c, c, 3))
    a[..., 0], a[..., 1] = p[:-1, 0, None, None], p[:-1, 1, None, None]
    b[..., 0], b[..., 1] = p[1:, 0, None, None], p[1:, 1, None, None]
    a[..., 2] = cand[:-1, :, None]
    b[..., 2] = cand[1:, None, :]
    # Stage 0 needs only row 0 (the fixed heading); the rest are computed but never chosen.
    cost = shortest_length(a.reshape(-1, 3), b.reshape(-1, 3), rho).reshape(n - 1, c, c)
    best = np.full(c, np.inf)
    best[0] = 0.0
    back = np.empty((n - 1, c), dtype=np.intp)
    cols = np.arange(c)
    for i in range(n - 1):
        tot = best[:, None] + cost[i]
        back[i] = np.argmin(tot, axis=0)
        best = tot[back[i], cols]
    choice = np.empty(n, dtype=np.intp)
    choice[-1] = int(np.argmin(best))
    for i in range(n - 2, -1, -1):
        choice[i] = back[i, choice[i + 1]]
    out = wrap_angle(cand[np.arange(n), choice])
    out[0] = h0
    return out


def _leg_lengths(points: F64, headings: F64, rho: float) -> F64:
    poses = np.column_stack([points, headings])
    return shortest_length(poses[:-1], poses[1:], rho)


# --------------------------------------------------------------------------- 2-opt


def two_opt(
    points: ArrayLike, headings: ArrayLike, rho: float, *, neighbours: int = 8, passes: int = 40
) -> tuple[I64, F64]:
    """Improve a tour by 2-opt measured with Dubins lengths; points[0] is the fixed start pose.

    Returns the new order (a permutation of range(len(points)), 0 first)
    and the headings along it (indexed like the reordered points).

    A move (i, j), 0 <= i, i + 2 <= j <= m, reverses positions i+1..j:
    new edges p_i -> p_j and p_{i+1} -> p_{j+1}.  The reversed stretch is
    flown backwards with every heading turned by pi -- a Dubins path flown
    in reverse is a Dubins path of the same length -- so with the headings
    held (and flipped inside the stretch) only six legs change: leg
    indices i-1, i, i+1, j-1, j, j+1 of the new tour against the same
    indices of the old.  Candidates are the moves whose new edge p_i -> p_j
    joins a point to one of its `neighbours` nearest; all their changed
    legs go to Dubins in one batch, then the improving moves with disjoint
    windows [i-1, j+2] are applied together, best first.  Holding the
    headings keeps each move's gain exact; the caller re-optimises the
    headings afterwards (`dp_headings_from` never does worse than held
    headings that are among its candidates).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    h = np.array(headings, dtype=np.float64).reshape(-1)
    m = len(p) - 1
    order = np.arange(m + 1, dtype=np.intp)
    if m < 3:
        return order, h
    kk = min(neighbours + 1, m + 1)
    nb = cKDTree(p).query(p, k=kk)[1][:, 1:]  # nearest other points (original indices)
    for _ in range(passes):
        q = p[order]
        legs = _leg_lengths(q, h, rho)
        pos = np.empty(m + 1, dtype=np.intp)
        pos[order] = np.arange(m + 1)
        pi = np.repeat(np.arange(m + 1), nb.shape[1])
        pj = pos[nb[order].reshape(-1)]
        fwd = pj >= pi + 2
        i2, j2 = pj - 1, pi - 1  # new edge (p_pj, p_pi) with pj < pi is move (pj-1, pi-1)
        bwd = (pj <= pi - 2) & (i2 >= 0)
        mi = np.concatenate([pi[fwd], i2[bwd]])
        mj = np.concatenate([pj[fwd], j2[bwd]])
        if len(mi) == 0:
            break
        key = np.unique(mi * (m + 1) + mj)
        mi, mj = key // (m + 1), key % (m + 1)
        gain = _move_gains(q, h, legs, mi, mj, rho)
        good = gain > _GAIN_EPS * max(1.0, float(legs.sum()))
        if not good.any():
            break
        sel = np.flatnonzero(good)[np.argsort(-gain[good], kind="stable")]
        taken = np.zeros(m + 4, dtype=bool)
        for s in sel:
            a, b = int(mi[s]), int(mj[s])
            lo, hi = a, b + 3  # window [a-1, b+2] shifted by +1 so that a-1 = -1 fits
            if taken[lo : hi + 1].any():
                continue
            taken[lo : hi + 1] = True
            order[a + 1 : b + 1] = order[a + 1 : b + 1][::-1].copy()
            h[a + 1 : b + 1] = wrap_angle(h[a + 1 : b + 1][::-1] + np.pi)
    return order, h


def _move_gains(q: F64, h: F64, legs: F64, mi: I64, mj: I64, rho: float) -> F64:
    """Old minus new length of the six legs each move (mi, mj) changes, headings held (see `two_opt`)."""
    m = len(q) - 1
    off = np.array([-1, 0, 1, -1, 0, 1])
    kleg = np.where(np.arange(6) < 3, mi[:, None] + off, mj[:, None] + off)  # (M, 6)
    valid = (kleg >= 0) & (kleg <= m - 1)
    # The two triples overlap when j - i <= 2: count each leg once.
    for a in range(3, 6):
        for b in range(3):
            valid[:, a] &= kleg[:, a] != kleg[:, b]
    kc = np.clip(kleg, 0, m - 1)
    old = np.where(valid, legs[kc], 0.0).sum(axis=1)
    i, j = mi[:, None], mj[:, None]

    def pose(k: I64) -> F64:  # (M, 6, 3) pose at new position k
        inside = (k > i) & (k <= j)
        src = np.where(inside, i + j + 1 - k, k)
        out = np.empty((*k.shape, 3))
        out[..., :2] = q[src]
        out[..., 2] = h[src] + np.where(inside, np.pi, 0.0)
        return out

    new = shortest_length(pose(kc).reshape(-1, 3), pose(kc + 1).reshape(-1, 3), rho).reshape(kleg.shape)
    return old - np.where(valid, new, 0.0).sum(axis=1)


# --------------------------------------------------------------------------- balancing


def _minmax_cuts(cuts: I64, piece_cost: object, steps: int = 13) -> I64:
    """The cuts of least largest cost, by bisection on the target with a greedy left-to-right fill.

    The classic linear partition: for a target T each piece in turn takes
    the longest run with cost <= T (leaving a circle for every piece
    after it); T is feasible when the last piece also fits.  Pairwise
    balancing alone (`_balance_cuts`) stalls where the costs step: with
    all vehicles at a corner, the near pieces sat at 6.6 km and the far
    ones at 8.2 km because every single cut move raised one of the pair
    above the other.  A piece is looked for among at most 3x the mean
    count (one Dubins batch per piece and target).  Returns the input when
    no better target is found.
    """
    f = piece_cost  # type: ignore[assignment]
    c0 = cuts.copy()
    P = len(c0) - 1
    n = int(c0[-1])
    if P < 2:
        return c0
    span = max(2, 3 * n // P)

    def cost_now(cc: I64) -> float:
        return max(float(f(p, cc[p : p + 1], cc[p + 1 : p + 2])[0]) for p in range(P))  # type: ignore[operator]

    def greedy(t: float) -> I64 | None:
        out = np.empty(P + 1, dtype=np.intp)
        out[0], out[-1] = 0, n
        a = 0
        for p in range(P - 1):
            top = min(n - (P - 1 - p), a + span)
            if top <= a:
                return None
            b = np.arange(a + 1, top + 1)
            ok = np.flatnonzero(f(p, np.full_like(b, a), b) <= t)  # type: ignore[operator]
            if len(ok) == 0:
                return None
            a = int(b[ok[-1]])
            out[p + 1] = a
        if float(f(P - 1, out[-2:-1], out[-1:])[0]) > t:  # type: ignore[operator]
            return None
        return out

    hi = cost_now(c0)
    best = c0
    lo = 0.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        g = greedy(mid)
        if g is None:
            lo = mid
        else:
            hi, best = mid, g
    return best


def _balance_cuts(cuts: I64, piece_cost: object, n_iter: int = 2000) -> I64:
    """Move each inner cut to minimise the larger neighbouring cost, sweeping until nothing moves.

    ``piece_cost(p, a, b)`` is the cost of piece p over sweep[a:b] (b an array).
    """
    c = cuts.copy()
    P = len(c) - 1
    f = piece_cost  # type: ignore[assignment]
    for it in range(n_iter):
        moved = False
        rng = range(1, P) if it % 2 == 0 else range(P - 1, 0, -1)
        for k in rng:
            cand = np.arange(c[k - 1] + 1, c[k + 1])  # both pieces keep >= 1 circle
            if len(cand) <= 1:
                continue
            left = f(k - 1, np.full_like(cand, c[k - 1]), cand)  # type: ignore[operator]
            right = f(k, cand, np.full_like(cand, c[k + 1]))  # type: ignore[operator]
            worst = np.maximum(left, right)
            # Lowest maximum; ties by the smaller difference (keeps the pair even).
            best = int(cand[np.lexsort((np.abs(left - right), worst))[0]])
            if best != c[k]:
                c[k] = best
                moved = True
        if not moved:
            break
    return c


def _polish(cuts: I64, real_cost: object, proxy: object, delta: F64, budget: int) -> I64:
    """Move single cuts next to the most and the least expensive piece, judged by measured costs.

    The proxy cannot see every tour 2-opt finds (a vehicle may enter a
    piece in the middle of a column), so the last word is the measured
    cost: a move is kept only when it lowers max/min.  Each proposal
    balances the pair with the proxy corrected to the pair's measured
    costs (`delta`, updated in place), then one circle at a time if that
    fails.  ``budget`` caps the tours measured (each ~ms), so planning time
    stays bounded whatever the area.
    """
    rc, px = real_cost, proxy  # type: ignore[assignment]
    c = cuts.copy()
    P = len(c) - 1
    evals = 0

    def costs(cc: I64) -> F64:
        return np.array([rc(p, int(cc[p]), int(cc[p + 1])) for p in range(P)])  # type: ignore[operator]

    cost = costs(c)
    stale = 0
    turn = 0
    while evals < budget and stale < 2:
        target = int(np.argmax(cost)) if turn % 2 == 0 else int(np.argmin(cost))
        turn += 1
        improved = False
        nbrs = [q for q in (target - 1, target + 1) if 0 <= q < P]
        # Shed to the cheaper neighbour first (max target), take from the dearer first (min target).
        nbrs.sort(key=lambda q: cost[q] if turn % 2 == 1 else -cost[q])
        for q in nbrs:
            k = max(q, target)  # the cut between the pair
            lo, hi = int(c[k - 1]), int(c[k + 1])
            for p in (k - 1, k):
                # Correct the proxy to the measured cost of the current cut.
                delta[p] += cost[p] - float(px(p, c[p : p + 1], c[p + 1 : p + 2])[0])  # type: ignore[operator]
            cand = np.arange(lo + 1, hi)
            if len(cand) < 2:
                continue
            left = px(k - 1, np.full_like(cand, lo), cand)  # type: ignore[operator]
            right = px(k, cand, np.full_like(cand, hi))  # type: ignore[operator]
            star = int(cand[np.argmin(np.maximum(left, right))])
            cur = int(c[k])
            # The cheaper side should grow: one to three circles towards it if
            # the proxy's choice fails (a cut at a column end can step the cost).
            step = -1 if cost[k - 1] > cost[k] else 1
            tries = [star] if star != cur else []
            for j in (1, 2, 3):
                t = cur + j * step
                if t not in tries and lo < t < hi:
                    tries.append(t)
            for t in tries:
                trial = c.copy()
                trial[k] = t
                new = cost.copy()
                new[k - 1] = rc(k - 1, lo, t)  # type: ignore[operator]
                new[k] = rc(k, t, hi)  # type: ignore[operator]
                evals += 2
                if new.max() / new.min() < cost.max() / cost.min() - 1e-12:
                    c, cost, improved = trial, new, True
                    break
            if improved:
                break
        stale = 0 if improved else stale + 1
    return c


# --------------------------------------------------------------------------- proxy costs


def _runs(sp: F64, radius: float, axis: str) -> tuple[I64, I64]:
    """Start and end (exclusive) of the column (or row) run that holds each sweep position."""
    col = _bins(sp, radius, axis)
    n = len(sp)
    brk = np.flatnonzero(np.diff(col) != 0) + 1
    starts = np.concatenate([[0], brk])
    ends = np.concatenate([brk, [n]])
    which = np.repeat(np.arange(len(starts)), ends - starts)
    return starts[which], ends[which]


class _SweepTables:
    """Proxy costs of a piece sweep[a:b] for a vehicle: tables (one Dubins batch each) and a batched hop.

    Headings along the whole sweep: the DP (or bisectors), one set per
    distinct turn radius.  The DP matters: when 2 rho exceeds the column
    spacing (1.5 R) every column change is a bulb turn, and bisector
    headings there fly about 15 % more than the DP's.

    A piece is flown along the sweep or against it (headings turned by pi:
    a reversed Dubins path has the same length), and the first run
    (column) may be flown the other way round first: with both ends of a
    piece at the far side of the area -- two whole columns -- the cheap
    tour enters at the near end of a column, not at an end of the piece.
    Entry variants (``which``): 0 forwards from a, 1 backwards from b-1,
    2 the first run reversed then forwards, 3 the last run forwards then
    backwards, 4 backwards to a then the last run backwards, 5 forwards
    from the second run then the first run forwards.  Each costs transit +
    tour(a, b) - one sweep leg + one jump.  Variants 4 and 5 are what
    makes partial columns cheap with vehicles spread along the columns'
    ends: a piece [top of column 1, column 2, bottom of column 3] is flown
    up column 2, down the top of column 1, a hop across column 2 low
    down, and down the bottom of column 3 -- no transit, so whole columns
    stop being the grain of a share.
    """

    def __init__(self, sp: F64, runs: tuple[I64, I64], st: F64, rv: F64, settings: AllocationSettings) -> None:
        n = len(sp)
        self.rs, self.re = runs
        self.uniq, self.rid = np.unique(rv, return_inverse=True)
        u = len(self.uniq)
        self.prefix = np.zeros((u, n))
        self.leg = np.zeros((u, max(n - 1, 1)))
        self.jf = np.full((u, n), np.inf)  # reversed at a -> forwards at re[a]
        self.jb = np.full((u, n), np.inf)  # forwards at e -> reversed at rs[e] - 1
        h = np.empty((u, n))
        for k, r in enumerate(self.uniq):
            if settings.headings == "dp" and n > 1:
                h[k] = dp_headings(sp, r, settings.dp_candidates)
            else:
                h[k] = bisector_headings(sp)
            fwd = np.column_stack([sp, h[k]])
            rev = fwd.copy()
            rev[:, 2] += np.pi
            if n > 1:
                self.leg[k] = shortest_length(fwd[:-1], fwd[1:], r)
                self.prefix[k, 1:] = np.cumsum(self.leg[k])
            ok = self.re < n
            if ok.any():
                self.jf[k, ok] = shortest_length(rev[ok], fwd[self.re[ok]], r)
            ok = self.rs >= 1
            if ok.any():
                self.jb[k, ok] = shortest_length(fwd[ok], rev[self.rs[ok] - 1], r)
        self.h = h
        self.fwd = np.concatenate([np.broadcast_to(sp, (u, n, 2)), h[:, :, None]], axis=2)
        nv = len(st)
        g = np.empty((nv, n, 3))
        g[:, :, :2] = sp[None]
        g[:, :, 2] = h[self.rid]
        s_rep = np.repeat(st, n, axis=0)
        r_rep = np.repeat(rv, n)
        self.t_fwd = shortest_length(s_rep, g.reshape(-1, 3), r_rep).reshape(nv, n)
        g[:, :, 2] += np.pi
        self.t_bwd = shortest_length(s_rep, g.reshape(-1, 3), r_rep).reshape(nv, n)

    def centre_heading(self, v: int, sweep: I64) -> F64:
        """The sweep heading of every centre (indexed by centre id) for vehicle v's turn radius."""
        out = np.empty(len(sweep))
        out[sweep] = self.h[self.rid[v]]
        return out

    def tour(self, v: int, a: I64, b: I64) -> F64:
        pr = self.prefix[self.rid[v]]
        return pr[b - 1] - pr[a]

    def entry(self, v: int, a: I64, b: I64) -> tuple[F64, I64]:
        """Cheapest transit + tour adjustment over the entry variants, and the variant."""
        k = self.rid[v]
        leg = self.leg[k]
        r = self.uniq[k]
        e1 = self.re[a]
        sl = self.rs[b - 1]
        has_first = e1 < b  # the piece has more than one run
        has_last = sl > a
        leg_e1 = leg[np.minimum(e1, len(leg)) - 1]  # the sweep leg e1-1 -> e1
        leg_sl = leg[np.maximum(sl, 1) - 1]  # the sweep leg sl-1 -> sl
        v3 = np.where(has_first, self.t_bwd[v, np.minimum(e1, b) - 1] - leg_e1 + self.jf[k, a], np.inf)
        v4 = np.where(has_last, self.t_fwd[v, np.maximum(sl, a)] - leg_sl + self.jb[k, b - 1], np.inf)
        # Variants 4 and 5 hop across the piece: a pose pair per (a, b), one
        # Dubins batch each.  They are the cascade of partial columns: enter
        # in mid-piece at the near ends, fly the long part, then hop back for
        # the short end run (see the class docstring).
        base = np.minimum(np.minimum(self.t_fwd[v, a], self.t_bwd[v, b - 1]), np.minimum(v3, v4))
        sp = self.fwd[k, :, :2]
        hop_lb = np.hypot(*(sp[b - 1] - sp[a]).T)  # a Dubins hop is never shorter than the straight line
        pre5 = np.where(has_last, self.t_bwd[v, np.maximum(sl, 1) - 1] - leg_sl, np.inf)
        pre6 = np.where(has_first, self.t_fwd[v, np.minimum(e1, len(sp) - 1)] - leg_e1, np.inf)
        m5 = np.flatnonzero(pre5 + hop_lb < base)  # only where the hop could win
        m6 = np.flatnonzero(pre6 + hop_lb < base)
        v5 = np.full(np.shape(a), np.inf)
        v6 = np.full(np.shape(a), np.inf)
        if len(m5) or len(m6):
            fw = self.fwd[k]
            turn = np.array([0.0, 0.0, np.pi])
            hop = shortest_length(
                np.concatenate([fw[a[m5]] + turn, fw[b[m6] - 1]]), np.concatenate([fw[b[m5] - 1] + turn, fw[a[m6]]]), r
            )
            v5[m5] = pre5[m5] + hop[: len(m5)]
            v6[m6] = pre6[m6] + hop[len(m5) :]
        opts = np.stack([self.t_fwd[v, a], self.t_bwd[v, b - 1], v3, v4, v5, v6])
        which = np.argmin(opts, axis=0)
        return np.take_along_axis(opts, which[None], axis=0)[0], which

    def variant(self, a: int, b: int, which: int) -> I64:
        """Sweep positions of piece [a, b) in the order of entry variant `which`."""
        idx = np.arange(a, b)
        e1 = int(self.re[a]) - a
        sl = int(self.rs[b - 1]) - a
        if which == 1:
            return idx[::-1]
        if which == 2:
            return np.concatenate([idx[:e1][::-1], idx[e1:]])
        if which == 3:
            return np.concatenate([idx[sl:], idx[:sl][::-1]])
        if which == 4:
            return np.concatenate([idx[:sl][::-1], idx[sl:][::-1]])
        if which == 5:
            return np.concatenate([idx[e1:], idx[:e1]])
        return idx


# --------------------------------------------------------------------------- allocate


def allocate(
    centres: ArrayLike,
    starts: ArrayLike,
    rho: float | ArrayLike,
    radius: float,
    settings: AllocationSettings = AllocationSettings(),
) -> Allocation:
    """Split `centres` (n, 2) among the vehicles starting at `starts` (N, 3) poses; see the module docstring.

    ``rho`` the turn radius (scalar or one per vehicle), ``radius`` the
    sensor circle radius (it fixes the lattice's column spacing).
    """
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    st = np.asarray(starts, dtype=np.float64)
    if st.ndim == 1:
        st = st[None, :]
    if st.ndim != 2 or st.shape[1] != 3 or len(st) == 0 or not np.all(np.isfinite(st)):
        raise ValueError(f"starts must be (N, 3) finite poses (x, y, heading), got shape {st.shape}")
    nv = len(st)
    rv = np.broadcast_to(np.asarray(rho, dtype=np.float64), (nv,)).copy()
    if not np.all(rv > 0) or not np.all(np.isfinite(rv)):
        raise ValueError("turn radius must be > 0")
    n = len(c)
    if n == 0:
        raise ValueError("no circles to allocate")
    if not radius > 0:
        raise ValueError("radius must be > 0")

    npieces = min(nv, n)

    def setup(axis: str) -> _Plan:
        """Sweep along `axis`, vehicles to pieces, and proxy-balanced cuts."""
        sw = sweep_order(c, radius, axis)
        tb = _SweepTables(c[sw], _runs(c[sw], radius, axis), st, rv, settings)
        cu = np.rint(np.linspace(0, n, npieces + 1)).astype(np.intp)
        # Vehicles to pieces: least total transit into the equal-count pieces.
        tc = np.stack([tb.entry(v, cu[:-1], cu[1:])[0] for v in range(nv)])
        rows, cols = linear_sum_assignment(tc)
        vp = np.empty(npieces, dtype=np.intp)
        vp[cols] = rows
        return _Plan(c, st, rv, settings, sw, tb, vp, cu)

    # Columns or rows: whichever gives the smaller largest share (the time
    # the search takes) on the proxy.  Rows can balance better where whole
    # columns are the grain but are usually much longer to fly: the
    # makespan decides, not the ratio.
    plan = min((setup(ax) for ax in settings.axes), key=lambda pl: pl.proxy_max())
    for _ in range(settings.rounds):
        plan.round()
    cuts = plan.best_cuts
    if npieces > 1:
        cuts = _polish(cuts, plan.real_cost, plan.proxy, plan.delta, settings.polish_evals)
    piece = np.full(nv, -1, dtype=np.intp)
    piece[plan.vp] = np.arange(npieces)
    tour_list: list[I64] = []
    pose_list: list[F64] = []
    transit = np.zeros(nv)
    tour_len = np.zeros(nv)
    for v in range(nv):
        if piece[v] < 0:
            tour_list.append(np.empty(0, dtype=np.intp))
            pose_list.append(st[v : v + 1].copy())
            continue
        p = int(piece[v])
        t, ps, transit[v], tour_len[v] = plan.real(p, int(cuts[p]), int(cuts[p + 1]))
        tour_list.append(t)
        pose_list.append(ps)
    for arr in (*tour_list, *pose_list):
        arr.setflags(write=False)
    return Allocation(
        centres=c, starts=st, rho=rv, sweep=plan.sweep, cuts=cuts, piece=piece,
        tours=tuple(tour_list), poses=tuple(pose_list), transit=transit, tour_length=tour_len,
    )


class _Plan:
    """One candidate sweep: its proxy tables, vehicles to pieces, cuts, and the measured tours (cached).

    ``round()`` balances the cuts on the proxy, measures the tours, keeps
    the best balance seen (``best_cuts``, ``best_max``) and corrects the
    proxy per piece by what it missed (``delta``: 2-opt finds entries in
    mid-column).
    """

    def __init__(
        self, c: F64, st: F64, rv: F64, settings: AllocationSettings, sweep: I64, tab: _SweepTables, vp: I64, cuts: I64
    ) -> None:
        self.c, self.st, self.rv, self.settings = c, st, rv, settings
        self.sweep, self.tab, self.vp = sweep, tab, vp
        self.npieces = len(vp)
        self.delta = np.zeros(self.npieces)
        self.cuts = _balance_cuts(_minmax_cuts(cuts, self.proxy), self.proxy)
        # The pairwise-only start, tried in the second round where pieces are
        # small (there the min-max start can leave one cheap piece; on large
        # ones it only cost a round of tours).
        small = len(c) <= settings.alt_start_circles * self.npieces
        self.alt: I64 | None = cuts.copy() if small else None
        self.rounds_done = 0
        self.cache: dict[tuple[int, int, int], tuple[I64, F64, float, float]] = {}
        self.best_ratio = math.inf
        self.best_max = math.inf
        self.best_cuts = self.cuts.copy()

    def proxy(self, p: int, a: I64, b: I64) -> F64:
        v = int(self.vp[p])
        return self.tab.tour(v, a, b) + self.tab.entry(v, a, b)[0] + self.delta[p]

    def proxy_max(self) -> float:
        cu = self.cuts
        return max(float(self.proxy(p, cu[p : p + 1], cu[p + 1 : p + 2])[0]) for p in range(self.npieces))

    def real(self, p: int, a: int, b: int) -> tuple[I64, F64, float, float]:
        key = (p, a, b)
        if key not in self.cache:
            v = int(self.vp[p])
            which = int(self.tab.entry(v, np.array([a]), np.array([b]))[1][0])
            seq = self.sweep[self.tab.variant(a, b, which)]
            self.cache[key] = _tour(
                self.c, seq, self.st[v], float(self.rv[v]), self.settings, self.tab.centre_heading(v, self.sweep)
            )
        return self.cache[key]

    def real_cost(self, p: int, a: int, b: int) -> float:
        r = self.real(p, a, b)
        return r[2] + r[3]

    def round(self) -> None:
        if self.rounds_done == 1 and self.alt is not None:
            # 7 circles a vehicle: the min-max start gave max/min 1.70 where
            # pairwise balancing from equal counts gave 1.16.
            self.cuts, self.alt = self.alt, None
        elif self.rounds_done >= 2:
            self.cuts = self.best_cuts.copy()
        self.rounds_done += 1
        cu = self.cuts = _balance_cuts(self.cuts, self.proxy)
        cost = np.array([self.real_cost(p, int(cu[p]), int(cu[p + 1])) for p in range(self.npieces)])
        ratio = float(cost.max() / cost.min()) if cost.min() > 0 else 1.0
        if ratio < self.best_ratio:
            self.best_ratio, self.best_max, self.best_cuts = ratio, float(cost.max()), cu.copy()
        raw = np.array([self.proxy(p, cu[p : p + 1], cu[p + 1 : p + 2])[0] for p in range(self.npieces)]) - self.delta
        self.delta = cost - raw


def _tour(
    c: F64, seq: I64, start: F64, rho: float, settings: AllocationSettings, sweep_h: F64
) -> tuple[I64, F64, float, float]:
    """One vehicle's tour over the circles `seq` (in entry order): (order, poses, transit, tour length).

    Headings first (DP from the fixed start pose with the sweep's headings
    as hints, or bisectors), then 2-opt with those headings held, then the
    headings again on the new order if 2-opt changed it (twice at most).
    ``sweep_h`` is the sweep's heading of every centre (indexed by centre).
    """
    pts = np.vstack([start[:2], c[seq]])
    ids = np.concatenate([[-1], seq])

    def heads(order: I64) -> F64:
        q = pts[order]
        if settings.headings == "dp":
            hs = sweep_h[ids[order[1:]]]
            hints = np.zeros((len(order), 2))
            hints[1:, 0], hints[1:, 1] = hs, hs + np.pi
            return dp_headings_from(q, float(start[2]), rho, settings.tour_dp_candidates, hints)
        return tour_headings(q, float(start[2]))

    order = np.arange(len(pts), dtype=np.intp)
    h = heads(order)
    for _ in range(2):
        o2, h2 = two_opt(pts[order], h, rho, neighbours=settings.two_opt_neighbours, passes=settings.two_opt_passes)
        if np.array_equal(o2, np.arange(len(pts))):
            break
        order = order[o2]
        h = heads(order)
        # The DP's candidates may miss a held heading: keep whichever is shorter.
        if _leg_lengths(pts[order], h2, rho).sum() < _leg_lengths(pts[order], h, rho).sum():
            h = h2
    q = pts[order]
    poses = np.column_stack([q, h])
    poses[0, 2] = start[2]
    legs = _leg_lengths(q, poses[:, 2], rho)
    return seq[order[1:] - 1], poses, float(legs[0]), float(legs[1:].sum())
