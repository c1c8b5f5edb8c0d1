"""Circular arcs in batches, and the equal-length biarc between two tangent points.

Everything is in local metres (a plane: ENU east/north about the mission
home), points are ``(n, 2)`` arrays, and a batch of arcs is one `Arcs`
value (columns of numpy arrays, no Python object per arc).

**An arc** runs from ``start`` to ``end`` around ``center`` with radius
``radius`` and signed ``sweep`` (radians, counter-clockwise positive).  A
straight segment is the same row with ``radius = inf``, ``center = NaN``
and ``sweep = 0``, so a biarc edge is always two rows whichever it is.
``start`` and ``end`` are stored, not recomputed from the centre: the end
of one arc of a biarc is *bitwise* the start of the next, and a huge
radius (a nearly straight arc) does not smear its end points.

**The biarc** (DESIGN.md "Biarc"; Bolton 1975, Juckett): from p1 with unit
tangent t1 to p2 with t2, two arcs meeting at a joint with a common
tangent.  The equal-length choice d1 = d2 = d solves
2 (1 - t1.t2) d^2 + 2 (v.t) d - v.v = 0 (v = p2 - p1, t = t1 + t2), taken in
the stable form d = v.v / (v.t + sqrt((v.t)^2 + 2 (1 - t1.t2) v.v)): the
textbook root divides 0 by 0 when t1 = t2.  The joint is the midpoint of
q1 = p1 + d t1 and q2 = p2 - d t2 and its tangent is along q2 - q1.  Each
half from a (tangent t_a) to b has signed radius
s = |b-a|^2 / (2 n.(b-a)) with n = perp(t_a), and sweep
2 atan2(n.(b-a), t_a.(b-a)) (the chord makes half the sweep with the
tangent).

**Numerics.**  Nothing below subtracts two radius-sized numbers where a
near-straight arc (radius 1e8 times its chord) would lose the answer:
distances to a circle use ||p-c|^2 - r^2| / (|p-c| + r) with
|p-c|^2 - r^2 = w.w + 2 w.(s-c) (w = p - start, |s-c| = r), the sector test
crosses ``s-c`` with ``p-s`` (not with ``p-c``), sample points are the
start plus a rotation of ``start - center`` written with
cos(phi) - 1 = -2 sin^2(phi/2), and end tangents rotate the chord by half
the sweep.  A half whose chord makes less than `STRAIGHT_SIN` (sine) with
its tangent is a straight segment: its sagitta is at most
2.5e-10 x chord, and its radius would exceed 5e8 x chord.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "STRAIGHT_SIN",
    "Arcs",
    "biarc_parts",
    "biarcs",
    "chords_for",
    "vertex_tangents",
]

F64 = NDArray[np.float64]

# sin(angle between a half's tangent and its chord) under which it is straight:
# sweep < 2e-9 rad, sagitta < 2.5e-10 x chord (far below the 0.05 m map tolerance).
STRAIGHT_SIN: Final = 1e-9
# Relative size under which an edge (or a biarc half) has no length.
_ZERO_REL: Final = 1e-12
_CHUNK: Final = 256  # points per block in distance(): (256, n) temporaries stay in L2 and off mmap


def _pts(a: ArrayLike, name: str) -> F64:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name}: expected points of shape (n, 2), got {p.shape}")
    return p


def _perp(v: F64) -> F64:
    """Rotate by +90 degrees: the left normal of a direction."""
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def _cross(a: F64, b: F64) -> F64:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a: F64, b: F64) -> F64:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _rotate(v: F64, ang: F64) -> F64:
    c, s = np.cos(ang), np.sin(ang)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def chords_for(radius: ArrayLike, sweep: ArrayLike, tol: float) -> NDArray[np.int64]:
    """Chords needed per arc so that no chord's sagitta exceeds `tol` (segments: 1).

    DESIGN.md: ceil(|theta| / (2 acos(1 - eps/r))).  acos(1 - x) is computed
    as 2 asin(sqrt(x/2)) (the same angle): 1 - eps/r rounds to 1 for a large
    radius and acos would return 0 (infinitely many chords).
    """
    if not tol > 0.0:
        raise ValueError(f"tol must be > 0 (got {tol})")
    r = np.asarray(radius, dtype=np.float64)
    th = np.abs(np.asarray(sweep, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        half = 2.0 * np.arcsin(np.sqrt(np.minimum(tol / (2.0 * r), 1.0)))  # acos(1 - tol/r), clamped at pi
        k = np.ceil(th / (2.0 * half))
    k = np.where(np.isfinite(k) & (k >= 1.0), k, 1.0)
    return k.astype(np.int64)


@dataclass(frozen=True, eq=False)
class Arcs:
    """A batch of n circular arcs or straight segments (local metres).

    ``start``, ``end``, ``center`` are (n, 2); ``radius`` and ``sweep`` (n,).
    Segments: ``radius = inf``, ``center = NaN``, ``sweep = 0``.  Sweeps are
    signed radians, CCW positive, |sweep| < 2 pi.  Arrays are made read-only
    (the value is frozen, and cached properties depend on them).  Equality
    is identity (numpy arrays have no single truth value).
    """

    start: F64
    end: F64
    center: F64
    radius: F64
    sweep: F64

    def __post_init__(self) -> None:
        n = len(self.radius)
        for name in ("start", "end", "center"):
            a = getattr(self, name)
            if a.shape != (n, 2):
                raise ValueError(f"Arcs.{name}: expected shape ({n}, 2), got {a.shape}")
        if self.sweep.shape != (n,) or self.radius.shape != (n,):
            raise ValueError("Arcs.radius and Arcs.sweep must both have shape (n,)")
        for name in ("start", "end", "center", "radius", "sweep"):
            getattr(self, name).setflags(write=False)

    @classmethod
    def from_arrays(cls, start: ArrayLike, end: ArrayLike, center: ArrayLike, radius: ArrayLike,
                    sweep: ArrayLike) -> Arcs:
        """Copy-in constructor (the dataclass constructor takes float64 arrays as they are)."""
        def f(a: ArrayLike, shape: tuple[int, ...]) -> F64:
            return np.array(a, dtype=np.float64).reshape(shape)  # a copy: the caller's arrays stay writable

        return cls(f(start, (-1, 2)), f(end, (-1, 2)), f(center, (-1, 2)), f(radius, (-1,)), f(sweep, (-1,)))

    def __len__(self) -> int:
        return len(self.radius)

    def __getitem__(self, idx: int | slice | NDArray[np.intp] | NDArray[np.bool_]) -> Arcs:
        """A sub-batch (always an `Arcs`, also for a single index)."""
        if isinstance(idx, (int, np.integer)):
            idx = slice(int(idx), int(idx) + 1 if int(idx) != -1 else None)
        return Arcs(self.start[idx].copy(), self.end[idx].copy(), self.center[idx].copy(),
                    self.radius[idx].copy(), self.sweep[idx].copy())

    # ------------------------------------------------------------------ derived

    @cached_property
    def is_segment(self) -> NDArray[np.bool_]:
        """(n,) True for straight segments (radius inf)."""
        return ~np.isfinite(self.radius)

    @cached_property
    def ccw(self) -> NDArray[np.bool_]:
        """(n,) True for counter-clockwise arcs (segments: False)."""
        return self.sweep > 0.0

    @cached_property
    def chord(self) -> F64:
        """(n, 2) end - start."""
        return self.end - self.start

    @cached_property
    def length(self) -> F64:
        """(n,) arc lengths: r |sweep|, or the chord for a segment."""
        seg = self.is_segment
        out = np.empty(len(self))
        out[seg] = np.hypot(self.chord[seg, 0], self.chord[seg, 1])
        out[~seg] = self.radius[~seg] * np.abs(self.sweep[~seg])
        return out

    @cached_property
    def start_tangent(self) -> F64:
        """(n, 2) unit direction of travel at the start: the chord turned back by half the sweep."""
        c = self.chord
        with np.errstate(invalid="ignore", divide="ignore"):
            u = c / np.hypot(c[:, 0], c[:, 1])[:, None]
        return _rotate(u, -0.5 * self.sweep)

    @cached_property
    def end_tangent(self) -> F64:
        """(n, 2) unit direction of travel at the end: the chord turned on by half the sweep."""
        c = self.chord
        with np.errstate(invalid="ignore", divide="ignore"):
            u = c / np.hypot(c[:, 0], c[:, 1])[:, None]
        return _rotate(u, 0.5 * self.sweep)

    @cached_property
    def is_chain(self) -> bool:
        """Each arc starts exactly (bitwise) where the one before it ends."""
        return bool(np.array_equal(self.start[1:], self.end[:-1]))

    @cached_property
    def is_closed_chain(self) -> bool:
        """A chain whose last end is (bitwise) its first start: a closed curve."""
        return self.is_chain and len(self) > 0 and bool(np.array_equal(self.start[0], self.end[-1]))

    def reversed(self) -> Arcs:
        """The same curve travelled the other way (arc order reversed, start and end swapped)."""
        return Arcs(self.end[::-1].copy(), self.start[::-1].copy(), self.center[::-1].copy(),
                    self.radius[::-1].copy(), -self.sweep[::-1])

    # ------------------------------------------------------------------ points on the arcs

    def point_at(self, i: ArrayLike, u: ArrayLike) -> F64:
        """Points at fraction `u` in [0, 1] of the arc length of arcs `i` (broadcast together) -> (..., 2)."""
        i = np.asarray(i, dtype=np.intp)
        u = np.asarray(u, dtype=np.float64)
        i, u = np.broadcast_arrays(i, u)
        # The (n, 2) rows are gathered by np.take: fancy indexing them was 5x slower, half the cost of
        # a splinegon's fine ring (`Splinegon.is_simple`, 2000 points).
        s = np.take(self.start, i, axis=0)
        seg = self.is_segment[i]
        # Arcs: start + (R(phi) - I)(s - c), with cos(phi) - 1 = -2 sin^2(phi/2): no
        # cancellation of radius-sized numbers, exact at u = 0.
        phi = self.sweep[i] * u
        sc = s - np.take(self._pivot, i, axis=0)
        cm1 = -2.0 * np.sin(0.5 * phi) ** 2
        sn = np.sin(phi)
        d_arc = np.stack([cm1 * sc[..., 0] - sn * sc[..., 1], sn * sc[..., 0] + cm1 * sc[..., 1]], axis=-1)
        d_seg = np.take(self.chord, i, axis=0) * u[..., None]
        out = s + np.where(seg[..., None], d_seg, d_arc)
        # u = 1 is the stored end exactly (a closed chain then closes bitwise).
        return np.where((u == 1.0)[..., None], np.take(self.end, i, axis=0), out)

    @cached_property
    def _pivot(self) -> F64:
        """(n, 2) what `point_at` turns about: an arc's centre, a segment's start (a zero offset)."""
        return np.where(self.is_segment[:, None], self.start, self.center)

    def sample(self, tol: float = 0.05) -> F64:
        """Points along all arcs in order, chord sagitta <= `tol` -> (m, 2).

        Each arc gives its start and its interior points; an arc's end is
        given only where the next arc does not start there (bitwise), and
        after the last arc.  So a closed chain ends with its first point
        again (a closed ring, as shapely and GeoJSON want).
        """
        n = len(self)
        if n == 0:
            return np.empty((0, 2))
        k = chords_for(self.radius, self.sweep, tol)
        off = np.concatenate([[0], np.cumsum(k)])
        idx = np.repeat(np.arange(n), k)
        j = np.arange(off[-1]) - off[idx]
        pts = self.point_at(idx, j / k[idx])
        gap = np.ones(n, dtype=bool)
        gap[:-1] = np.any(self.end[:-1] != self.start[1:], axis=1)
        ends = self.end[gap]
        where = off[1:][gap]  # insert each needed end after its arc's points
        return np.insert(pts, where, ends, axis=0)

    # ------------------------------------------------------------------ distance

    def distance(self, points: ArrayLike) -> F64:
        """(m, n) distance from every point to every arc (to the arc itself, not its circle).

        DESIGN.md: ||p - c| - r| where p is inside the arc's sector, else the
        distance to the nearer end; segments: point-segment distance.
        """
        p = _pts(points, "points")
        out = np.empty((len(p), len(self)))
        for a in range(0, len(p), _CHUNK):
            out[a : a + _CHUNK] = self._distance_block(p[a : a + _CHUNK])
        return out

    def nearest(self, points: ArrayLike) -> tuple[F64, NDArray[np.intp]]:
        """For each point, the distance to the nearest arc and that arc's index -> ((m,), (m,))."""
        p = _pts(points, "points")
        dist = np.empty(len(p))
        index = np.empty(len(p), dtype=np.intp)
        if len(self) == 0:
            raise ValueError("nearest: no arcs")
        for a in range(0, len(p), _CHUNK):
            d = self._distance_block(p[a : a + _CHUNK])
            k = np.argmin(d, axis=1)
            index[a : a + _CHUNK] = k
            dist[a : a + _CHUNK] = np.take_along_axis(d, k[:, None], axis=1)[:, 0]
        return dist, index

    @cached_property
    def _dist_cols(self) -> tuple[F64, ...]:
        """Per-arc rows for `distance`: start, end, s-c and sign * (s-c), sign * (e-c), r (NaN/inf for segments)."""
        sg = np.sign(self.sweep)[:, None]
        sc = self.start - self.center
        return (self.start, self.end, sc, sg * sc, sg * (self.end - self.center), self.radius,
                bool(np.all(np.abs(self.sweep) <= np.pi)))

    def _distance_block(self, p: F64) -> F64:
        s, e, sc, A, B, r, minor = self._dist_cols
        px, py = p[:, 0:1], p[:, 1:2]
        wx, wy = px - s[:, 0], py - s[:, 1]  # p - start, (k, n)
        ux, uy = px - e[:, 0], py - e[:, 1]  # p - end
        ww = wx * wx
        ww += wy * wy
        uu = ux * ux
        uu += uy * uy
        out = np.sqrt(np.minimum(ww, uu))  # to the nearer end
        seg = self.is_segment
        if not np.all(seg):
            # All columns at once (segment columns give NaN here and are overwritten
            # below): cheaper than gathering the arc columns out.
            f = wx * sc[:, 0]
            f += wy * sc[:, 1]
            f *= 2.0
            f += ww  # |p-c|^2 - r^2 = |w|^2 + 2 w.(s-c), without cancellation
            pc = np.maximum(f + r * r, 0.0)
            np.sqrt(pc, out=pc)
            pc += r
            radial = np.abs(f)
            radial /= pc
            # Inside the sector: (s-c) x (p-c) and (p-c) x (e-c) both >= 0 (times the
            # turn sign) for sweeps up to pi, either for larger sweeps.  Written as
            # (s-c) x (p-s) and (p-e) x (e-c), which are the same crosses.
            c1 = A[:, 0] * wy - A[:, 1] * wx >= 0.0
            c2 = ux * B[:, 1] - uy * B[:, 0] >= 0.0
            if minor:
                c1 &= c2
                inside = c1
            else:
                inside = np.where(np.abs(self.sweep) <= np.pi, c1 & c2, c1 | c2)
            np.copyto(out, radial, where=inside)
        if np.any(seg):
            c = self.chord[seg]
            cc = _dot(c, c)
            with np.errstate(invalid="ignore", divide="ignore"):
                t = np.clip((wx[:, seg] * c[:, 0] + wy[:, seg] * c[:, 1]) / cc, 0.0, 1.0)
            t = np.where(cc > 0.0, t, 0.0)
            out[:, seg] = np.hypot(wx[:, seg] - t * c[:, 0], wy[:, seg] - t * c[:, 1])
        return out


# --------------------------------------------------------------------------- tangents and biarcs


def vertex_tangents(vertices: ArrayLike) -> F64:
    """Unit tangents of a closed vertex loop: the tangent of the circle through each vertex and its neighbours.

    t_i = normalize(|d+|^2 d- + |d-|^2 d+), d- = v_i - v_{i-1}, d+ = v_{i+1} - v_i
    (DESIGN.md; the weights are the squared lengths of the *other* edge, which
    is what makes points on a circle give exactly its tangents).  Raises
    ValueError for fewer than 3 vertices, a repeated consecutive vertex, or a
    vertex where the loop turns straight back (the tangent has no direction).
    """
    v = _pts(vertices, "vertices")
    n = len(v)
    if n < 3:
        raise ValueError(f"vertex_tangents: need at least 3 vertices, got {n}")
    dp = np.roll(v, -1, axis=0) - v  # d+ of vertex i: edge i
    dm = np.roll(dp, 1, axis=0)  # d- of vertex i: edge i-1
    lp = _dot(dp, dp)
    lm = _dot(dm, dm)
    scale = np.max(np.abs(v)) + np.sqrt(np.max(lp))
    zero = lp <= (_ZERO_REL * scale) ** 2
    if np.any(zero):
        raise ValueError(f"vertex_tangents: zero-length edge(s) after vertex(es) {np.flatnonzero(zero).tolist()}")
    t = lp[:, None] * dm + lm[:, None] * dp
    nt = np.hypot(t[:, 0], t[:, 1])
    # |t| = |d-||d+| |d-| + |d+|| ... it vanishes only when d+ = -d- (a spike).
    back = nt <= 1e-12 * np.sqrt(lp * lm) * (np.sqrt(lp) + np.sqrt(lm))
    if np.any(back):
        raise ValueError(f"vertex_tangents: the loop turns straight back at vertex(es) {np.flatnonzero(back).tolist()}")
    return t / nt[:, None]


def biarc_parts(p1: ArrayLike, t1: ArrayLike, p2: ArrayLike, t2: ArrayLike) -> tuple[
        F64, F64, F64, F64, F64, NDArray[np.bool_]]:
    """The biarcs of `biarcs` as raw (2n, ...) columns plus an (n,) mask of edges that have none.

    Returns ``(start, end, center, radius, sweep, bad)``.  Rows of a bad edge
    are garbage (maybe NaN); `biarcs` raises for them, `Splinegon` replaces
    them.  An edge is bad when it has zero length, a tangent is zero, the
    equal-length d is not finite and positive (t1 = t2 not pointing towards
    p2: no equal-length biarc), or a half has no length or a chord pointing
    straight back against its tangent (a cusp: t1 = -t2 along the chord).
    """
    P1, P2 = _pts(p1, "p1"), _pts(p2, "p2")
    T1, T2 = _pts(t1, "t1"), _pts(t2, "t2")
    n = max(len(P1), len(P2), len(T1), len(T2))
    P1, P2, T1, T2 = (np.broadcast_to(a, (n, 2)) for a in (P1, P2, T1, T2))
    n1, n2 = np.hypot(T1[:, 0], T1[:, 1]), np.hypot(T2[:, 0], T2[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        T1 = T1 / n1[:, None]
        T2 = T2 / n2[:, None]
        v = P2 - P1
        vv = _dot(v, v)
        vt = _dot(v, T1 + T2)
        one_m = np.maximum(1.0 - _dot(T1, T2), 0.0)  # 1 - t1.t2 >= 0; rounding can go below
        # DESIGN.md's stable root: no 0/0 when t1 = t2.
        d = vv / (vt + np.sqrt(vt * vt + 2.0 * one_m * vv))
        q1 = P1 + d[:, None] * T1
        q2 = P2 - d[:, None] * T2
        joint = 0.5 * (q1 + q2)
        tj = q2 - q1
        tj = tj / np.hypot(tj[:, 0], tj[:, 1])[:, None]

    start = np.empty((2 * n, 2))
    end = np.empty((2 * n, 2))
    ta = np.empty((2 * n, 2))
    start[0::2], start[1::2] = P1, joint
    end[0::2], end[1::2] = joint, P2
    ta[0::2], ta[1::2] = T1, tj
    ch = end - start
    cl2 = _dot(ch, ch)
    cl = np.sqrt(cl2)
    cr = _cross(ta, ch)  # n.(b-a) with n = perp(t_a)
    dt = _dot(ta, ch)
    straight = np.abs(cr) <= STRAIGHT_SIN * cl
    with np.errstate(invalid="ignore", divide="ignore"):
        s = cl2 / (2.0 * cr)  # signed radius, > 0 for a left (CCW) turn
        center = start + s[:, None] * _perp(ta)
    sweep = 2.0 * np.arctan2(cr, dt)
    radius = np.abs(s)
    sweep[straight] = 0.0
    radius[straight] = np.inf
    center[straight] = np.nan

    scale = np.maximum(np.abs(P1).max(axis=1), np.abs(P2).max(axis=1))
    bad = ~(n1 > 0.0) | ~(n2 > 0.0) | ~np.isfinite(n1 * n2)
    bad |= ~(np.sqrt(vv) > _ZERO_REL * np.maximum(scale, 1e-300))
    bad |= ~(np.isfinite(d) & (d > 0.0))
    half_bad = ~(cl > _ZERO_REL * np.sqrt(vv).repeat(2)) | (straight & ~(dt > 0.0)) | ~np.isfinite(sweep)
    bad |= half_bad[0::2] | half_bad[1::2]
    return start, end, center, radius, sweep, bad


def biarcs(p1: ArrayLike, t1: ArrayLike, p2: ArrayLike, t2: ArrayLike) -> Arcs:
    """Equal-length biarcs from p1 (tangent t1) to p2 (tangent t2), n edges -> 2n arcs.

    Edge i gives arcs 2i (from p1[i] to its joint) and 2i+1 (joint to
    p2[i]).  Inputs are (n, 2) or (2,) (broadcast); tangents need not be
    unit length.  Degenerate cases: t1 = t2 along v gives two collinear
    segments meeting at the midpoint; t1 = -t2 across v gives a semicircle
    as two quarter arcs; a half whose tangent is within `STRAIGHT_SIN` of
    its chord is a segment.  Raises ValueError, naming the edges, for a
    zero-length edge or tangent, and where no equal-length biarc exists
    (t1 = t2 not pointing towards p2; a cusp, t1 = -t2 along v).
    """
    start, end, center, radius, sweep, bad = biarc_parts(p1, t1, p2, t2)
    if np.any(bad):
        raise ValueError(
            f"biarcs: no equal-length biarc for edge(s) {np.flatnonzero(bad).tolist()} "
            "(zero-length edge or tangent, t1 = t2 not pointing towards p2, or a cusp t1 = -t2 along p2 - p1)"
        )
    return Arcs(start, end, center, radius, sweep)
