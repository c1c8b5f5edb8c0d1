"""The `Splinegon`: a closed curve of biarcs through n vertices, in local metres.

Representation (DESIGN.md "Splinegon"; Dobkin & Souvaine 1990): n vertices
with unit tangents (direction of travel), and for edge i (vertex i to
i+1, cyclically) the equal-length biarc of `gcs.geometry.biarc`: 2n arcs,
edge i -> arcs 2i and 2i+1.  The polygon of arc end points is the
*carrier* polygon.  Orientation is counter-clockwise (interior on the
left), fixed in the constructor: a clockwise input is reversed (vertex 0
stays vertex 0, tangents are negated).

Formulas:

* area = carrier shoelace + sum over arcs of (r^2 / 2)(theta - sin theta)
  with signed sweeps (a CCW arc bulges out of the carrier, a CW arc cuts
  in);
* inclusion = carrier winding number + sum over arcs of sign(theta) for
  each arc whose circular segment (disk of the arc's circle on the arc's
  side of its chord) holds the point; non-zero is inside;
* distance = min over arcs of ||p - c| - r| where p is in the arc's
  sector, else the distance to the nearest arc end point.  On a closed
  chain every end point is some arc's start, so the kernel takes the min
  over the carrier vertices once instead of two end distances per arc.

**Guard** (DESIGN.md: reject an arc sweeping more than about 180 degrees).
An edge whose biarc has a half sweeping more than ``sweep_limit`` (default
`MAX_SWEEP` = pi), or that has no equal-length biarc at all, is replaced
by its chord: the biarc with both tangents along the chord, which is two
collinear segments meeting at the chord midpoint (so every edge is still
two rows of `arcs`).  Why the chord and not new vertex tangents: changing
a vertex tangent changes the neighbouring edge's biarc too, which may then
balloon in its turn (and a vertex between two bad edges cannot take both
chords), while the chord is local, cannot balloon, and is exactly what a
polygon through the same vertices would draw.  The price is a corner
(tangent break) at the two ends of that edge; `fallback` says which edges
took it so a fitter can split the edge or move its vertices instead.

All queries are batched over (m, 2) point arrays in blocks of `_CHUNK`
points (the (block, 2n) temporaries stay in cache).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import Any, Final

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from gcs.geometry.biarc import Arcs, _pts, biarc_parts, vertex_tangents

__all__ = ["MAP_TOL", "MAX_SWEEP", "Splinegon"]

F64 = NDArray[np.float64]

MAX_SWEEP: Final = math.pi  # DESIGN.md: no arc of a splinegon edge sweeps more than about 180 degrees
MAP_TOL: Final = 0.05  # DESIGN.md "Map file": no point of the true curve more than 0.05 m off
_SWEEP_SLACK: Final = 1e-9  # a half of exactly pi (a semicircle edge) is allowed despite rounding
_CHUNK: Final = 2048  # points per block: six (2n, block) scratch arrays, ~4 MB for 2n = 40
_INTERSECT_TOL: Final = 1e-3  # m: chord sagitta of the polygons `intersects` compares
_SIMPLE_REL_TOL: Final = 1e-6  # x bounding-box diagonal: chord sagitta for `is_simple`


_local = threading.local()


def _scratch(rows: int, cols: int) -> tuple[F64, F64, F64, F64, NDArray[np.bool_], NDArray[np.bool_]]:
    """Per-thread reusable (rows, >= cols) buffers for the point kernel (four float, two bool)."""
    flat = getattr(_local, "flat", None)
    if flat is None or flat[0].size < rows * cols:
        flat = tuple(np.empty(rows * cols) for _ in range(4)) + tuple(np.empty(rows * cols, dtype=bool) for _ in range(2))
        _local.flat = flat
    # Contiguous (rows, cols) views of flat storage: column slices of a wider 2-D
    # buffer would not be contiguous, and ravel() / flatnonzero() would copy them.
    return tuple(b[: rows * cols].reshape(rows, cols) for b in flat)  # type: ignore[return-value]


def _theta_minus_sin(th: F64) -> F64:
    """theta - sin(theta) without cancellation for small theta (series below 0.1 rad)."""
    t2 = th * th
    series = th * t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0 * (1.0 - t2 / 110.0))))
    return np.where(np.abs(th) < 0.1, series, th - np.sin(th))


def _shoelace(p: F64) -> float:
    """Signed area of a closed polygon (vertex list without the repeat), about its first vertex."""
    q = p - p[0]
    return 0.5 * float(np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]))


def _build(v: F64, t: F64, limit: float) -> tuple[Arcs, NDArray[np.bool_]]:
    """The 2n arcs of the closed loop, with the chord fallback applied; and the (n,) fallback mask."""
    v1, t1 = np.roll(v, -1, axis=0), np.roll(t, -1, axis=0)
    start, end, center, radius, sweep, bad = biarc_parts(v, t, v1, t1)
    big = np.abs(sweep) > limit + _SWEEP_SLACK
    bad = bad | big[0::2] | big[1::2]
    if np.any(bad):
        k = np.flatnonzero(bad)
        mid = 0.5 * (v[k] + v1[k])
        start[2 * k], end[2 * k] = v[k], mid
        start[2 * k + 1], end[2 * k + 1] = mid, v1[k]
        for r in (2 * k, 2 * k + 1):
            center[r] = np.nan
            radius[r] = np.inf
            sweep[r] = 0.0
    # Make the chain bitwise closed: the joint rows already are (same array
    # values), and each edge ends at the next vertex as given.
    return Arcs(start, end, center, radius, sweep), bad


@dataclass(frozen=True, eq=False)
class Splinegon:
    """A closed, counter-clockwise curve of 2n circular arcs through n >= 3 vertices.

    ``vertices`` (n, 2) and unit ``tangents`` (n, 2) are the parameters;
    ``sweep_limit`` is the guard (see the module docstring).  The
    constructor copies, validates, builds the arcs and reverses a clockwise
    input; `from_vertices` fills in tangents by the circle-through-three-
    points rule.  Equality is identity.
    """

    vertices: F64
    tangents: F64
    sweep_limit: float = MAX_SWEEP
    _arcs: Arcs = field(init=False, repr=False)
    _fallback: NDArray[np.bool_] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        v = np.array(_pts(self.vertices, "vertices"), dtype=np.float64)
        t = np.array(_pts(self.tangents, "tangents"), dtype=np.float64)
        n = len(v)
        if n < 3:
            raise ValueError(f"Splinegon: need at least 3 vertices, got {n}")
        if t.shape != v.shape:
            raise ValueError(f"Splinegon: {len(t)} tangents for {n} vertices")
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(t))):
            raise ValueError("Splinegon: vertices and tangents must be finite")
        e = np.roll(v, -1, axis=0) - v
        el = np.hypot(e[:, 0], e[:, 1])
        zero = el <= 1e-12 * (np.max(np.abs(v)) + np.max(el))
        if np.any(zero):
            raise ValueError(f"Splinegon: zero-length edge(s) after vertex(es) {np.flatnonzero(zero).tolist()}")
        tl = np.hypot(t[:, 0], t[:, 1])
        if not np.all(tl > 0.0):
            raise ValueError(f"Splinegon: zero tangent(s) at vertex(es) {np.flatnonzero(~(tl > 0.0)).tolist()}")
        t /= tl[:, None]
        if not self.sweep_limit > 0.0:
            raise ValueError(f"Splinegon: sweep_limit must be > 0 (got {self.sweep_limit})")
        arcs, fb = _build(v, t, float(self.sweep_limit))
        if _area(arcs) < 0.0:
            # Clockwise: travel it the other way.  The reversed biarc of an edge is
            # the same curve (d, the joint and the guard are symmetric), so the
            # arcs are reversed in place of rebuilt.  Vertex 0 stays first.
            idx = (-np.arange(n)) % n
            v, t = v[idx], -t[idx]
            arcs, fb = arcs.reversed(), fb[::-1].copy()
        for a in (v, t, fb):
            a.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "tangents", t)
        object.__setattr__(self, "_arcs", arcs)
        object.__setattr__(self, "_fallback", fb)

    def translated(self, offset: ArrayLike) -> Splinegon:
        """The same curve moved by ``offset`` (2,): the arcs are moved, not rebuilt from the vertices
        (a GPS-bias correction in global fusion moves every shape it keeps)."""
        off = np.asarray(offset, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(off)):
            raise ValueError(f"Splinegon.translated: offset must be finite, got {off.tolist()}")
        a = self._arcs
        v = self.vertices + off
        v.setflags(write=False)
        parts = {f.name: getattr(self, f.name) for f in fields(self)}
        parts.update(vertices=v, _arcs=Arcs(a.start + off, a.end + off, a.center + off, a.radius, a.sweep))
        out = object.__new__(type(self))  # the constructor would rebuild what is only moved
        for name, value in parts.items():
            object.__setattr__(out, name, value)
        return out

    @classmethod
    def from_vertices(cls, vertices: ArrayLike, tangents: ArrayLike | None = None, *,
                      sweep_limit: float = MAX_SWEEP) -> Splinegon:
        """A splinegon through `vertices` (closed loop, either orientation); tangents default to `vertex_tangents`."""
        v = _pts(vertices, "vertices")
        t = vertex_tangents(v) if tangents is None else tangents
        return cls(v, np.asarray(t, dtype=np.float64), sweep_limit)

    # ------------------------------------------------------------------ shape

    def __len__(self) -> int:
        """Number of vertices (edges)."""
        return len(self.vertices)

    @property
    def arcs(self) -> Arcs:
        """The 2n arcs, edge i -> arcs 2i (vertex i to joint) and 2i+1 (joint to vertex i+1)."""
        return self._arcs

    @property
    def fallback(self) -> NDArray[np.bool_]:
        """(n,) True for edges the guard replaced by their chord (two collinear segments)."""
        return self._fallback

    @property
    def carrier(self) -> F64:
        """(2n, 2) arc end points in order: vertex 0, joint 0, vertex 1, ... (the carrier polygon)."""
        return self._arcs.start

    @property
    def joints(self) -> F64:
        """(n, 2) the joint of each edge's biarc."""
        return self._arcs.start[1::2]

    @cached_property
    def max_sweep(self) -> float:
        """The largest |sweep| of any arc (<= sweep_limit by the guard)."""
        return float(np.max(np.abs(self._arcs.sweep)))

    @cached_property
    def area(self) -> float:
        """Enclosed area (m^2, > 0): carrier shoelace plus the signed circular segments."""
        return _area(self._arcs)

    @cached_property
    def perimeter(self) -> float:
        return float(np.sum(self._arcs.length))

    @cached_property
    def bounds(self) -> tuple[float, float, float, float]:
        """Exact (minx, miny, maxx, maxy) of the curve: arc ends plus the axis extremes inside each sweep."""
        a = self._arcs
        pts = [a.start]
        arc = ~a.is_segment
        if np.any(arc):
            c, r = a.center[arc], a.radius[arc]
            sc, ec = a.start[arc] - c, a.end[arc] - c
            sg = np.sign(a.sweep[arc])[:, None]
            dirs = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
            # Sector test of DESIGN.md's distance rule for the 4 axis directions u.
            c1 = sg * (sc[:, None, 0] * dirs[None, :, 1] - sc[:, None, 1] * dirs[None, :, 0]) >= 0.0
            c2 = sg * (dirs[None, :, 0] * ec[:, None, 1] - dirs[None, :, 1] * ec[:, None, 0]) >= 0.0
            big = (np.abs(a.sweep[arc]) > np.pi)[:, None]
            ins = np.where(big, c1 | c2, c1 & c2)
            ext = c[:, None, :] + r[:, None, None] * dirs[None, :, :]
            pts.append(ext[ins])
        p = np.concatenate(pts)
        lo, hi = p.min(axis=0), p.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @cached_property
    def centroid(self) -> F64:
        """(2,) area centroid: the carrier's, combined with each circular segment's (signed)."""
        a = self._arcs
        o = a.start[0]
        q = a.start - o
        q1 = np.roll(q, -1, axis=0)
        cr = q[:, 0] * q1[:, 1] - q1[:, 0] * q[:, 1]
        m_car = ((q + q1) * cr[:, None]).sum(axis=0) / 6.0  # first moment = area x centroid
        arc = ~a.is_segment
        m = m_car
        if np.any(arc):
            th = np.abs(a.sweep[arc])
            r = a.radius[arc]
            seg_area = 0.5 * r * r * _theta_minus_sin(th)
            # Distance of a circular segment's centroid from the centre: 4 r sin^3(th/2) / (3 (th - sin th)),
            # along the direction of the arc's midpoint.
            h = 4.0 * r * np.sin(0.5 * th) ** 3 / (3.0 * _theta_minus_sin(th))
            mid = a.point_at(np.flatnonzero(arc), 0.5)
            u = mid - a.center[arc]
            u /= np.hypot(u[:, 0], u[:, 1])[:, None]
            cen = a.center[arc] + h[:, None] * u - o
            m = m + ((np.sign(a.sweep[arc]) * seg_area)[:, None] * cen).sum(axis=0)
        return o + m / self.area

    # ------------------------------------------------------------------ point queries

    @cached_property
    def _kern(self) -> tuple[F64, ...]:
        """Per-arc columns the point kernel reads (rows of the 2n arcs)."""
        a = self._arcs
        ch = a.chord
        l2 = ch[:, 0] * ch[:, 0] + ch[:, 1] * ch[:, 1]
        big = np.abs(a.sweep) > np.pi
        # Every point of an arc of sweep <= pi is within its chord length of its
        # start (the chord to a point of the arc grows with the angle); a longer
        # arc stays within its circle's diameter.  This bounds the pruning below.
        reach = np.where(big, 2.0 * a.radius, np.sqrt(l2))
        return (a.start[:, 0].copy(), a.start[:, 1].copy(), ch, l2, reach, a.start - a.center, a.end - a.center,
                a.radius, np.sign(a.sweep), big, a.is_segment)

    @cached_property
    def _carrier_polygon(self) -> shapely.Polygon:
        """The carrier polygon, prepared (it may self-intersect: only its crossing parity is used)."""
        poly = shapely.Polygon(self._arcs.start)
        shapely.prepare(poly)
        return poly

    def _kernel(self, p: F64, want_dist: bool, want_in: bool,
                want_idx: bool = False) -> tuple[F64 | None, NDArray[np.bool_] | None, NDArray[np.intp] | None]:
        """Distance to the curve and/or inclusion for (m, 2) points.

        Dense (2n, block) work is only the squared distances to the carrier
        vertices, D2.  Distance: the nearest vertex (a point of the curve)
        gives an upper bound dv, and arc i can only come nearer if
        D2_i < (dv + reach_i)^2, so the exact arc distance runs on those
        pairs only (2-4 per point near the curve).  Inclusion: the crossing
        parity of the carrier polygon (GEOS, prepared), flipped once per
        circular segment holding the point; a segment lies within reach_i of
        arc i's start, so again only those pairs are tested.  Points within
        rounding of a carrier edge (where GEOS and this code might disagree
        on the side) are decided by `_winding`, which uses one consistent
        rule.  For a simple curve the parity is the winding number; for a
        self-intersecting one this is the even-odd rule.

        Speed: arcs along axis 0 and points along axis 1, so the reduction
        over arcs is a vectorised row minimum (``min(axis=1)`` over 2n = 40
        columns runs a short inner loop per point); the dense arrays live in
        per-thread scratch buffers, because fresh 1.6 MB temporaries cost
        more in page faults than the arithmetic; 2-D ``nonzero`` is 7x
        slower than ``flatnonzero`` plus a divmod; and ``minimum.at``
        scatters the pair distances without sorting them by point.
        """
        sx, sy, ch, l2, reach, sc, ec, r, sg, big, seg = self._kern
        m = len(p)
        nn = len(sx)
        want_dist |= want_idx
        dist = np.empty(m) if want_dist else None
        inside = np.empty(m, dtype=bool) if want_in else None
        index = np.empty(m, dtype=np.intp) if want_idx else None
        if want_in:
            inside[:] = shapely.contains_xy(self._carrier_polygon, p[:, 0], p[:, 1])
        if m == 0:
            return dist, inside, index
        reach_c = reach[:, None]
        reach2 = (reach * reach)[:, None]
        PX, PY = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
        for a in range(0, m, _CHUNK):
            px, py = PX[a : a + _CHUNK], PY[a : a + _CHUNK]
            k = len(px)
            bx, by, bd, bl, bc, bc2 = _scratch(nn, k)
            wx = np.subtract(px, sx[:, None], out=bx)  # (2n, k): p - start_i
            wy = np.subtract(py, sy[:, None], out=by)
            d2 = np.multiply(wx, wx, out=bd)
            tmp = np.multiply(wy, wy, out=bl)
            d2 += tmp
            if want_dist:
                if want_idx:
                    vi = d2.argmin(axis=0)
                    dv = np.sqrt(d2[vi, np.arange(k)])
                else:
                    dv = np.sqrt(d2.min(axis=0))
                lim = np.add(dv, reach_c, out=bl)
                lim *= lim
                cand = np.less(d2, lim, out=bc)  # the arc from the nearest vertex always passes
                if want_in:
                    cand |= np.less_equal(d2, reach2, out=bc2)
            else:
                cand = np.less_equal(d2, reach2, out=bc)
            idx = np.flatnonzero(cand)
            ia, ip = np.divmod(idx, k)
            wxs, wys = wx.ravel()[idx], wy.ravel()[idx]
            scx, scy = sc[ia, 0], sc[ia, 1]
            # |p-c|^2 - r^2 = |w|^2 + 2 w.(s-c), w = p - s: no radius-sized cancellation (NaN for segments).
            ww = wxs * wxs + wys * wys
            f = ww + 2.0 * (wxs * scx + wys * scy)
            chx, chy = ch[ia, 0], ch[ia, 1]
            if want_in:
                left = chx * wys - chy * wxs  # > 0: p left of the chord
                sga = sg[ia]
                # In the circular segment: inside the circle, on the arc's side of the chord
                # (a CCW arc bulges right of its chord, a CW arc left).
                flip = (f < 0.0) & np.where(sga > 0.0, left < 0.0, left > 0.0)
                odd = np.bincount(ip, weights=flip, minlength=k).astype(np.int64) & 1
                blk = inside[a : a + k]
                blk ^= odd.astype(bool)
                # Within rounding of carrier edge i (GEOS decides those exactly, this code
                # does not): leave them to `_winding`.
                along = wxs * chx + wys * chy
                l2a = l2[ia]
                near = (np.abs(left) <= 1e-12 * np.sqrt(l2a * ww)) & (along >= -1e-12 * l2a) \
                    & (along <= l2a * (1.0 + 1e-12))
                if np.any(near):
                    q = np.unique(ip[near])
                    blk[q] = self._winding(p[a + q])
            if want_dist:
                ra = r[ia]
                pc = np.sqrt(np.maximum(f + ra * ra, 0.0))
                radial = np.abs(f) / (pc + ra)
                sga = sg[ia]
                c1 = sga * (scx * wys - scy * wxs) >= 0.0  # (s-c) x (p-s): past the start
                ux, uy = wxs - chx, wys - chy  # p - end
                c2 = sga * (ux * ec[ia, 1] - uy * ec[ia, 0]) >= 0.0  # (p-e) x (e-c): before the end
                ins = np.where(big[ia], c1 | c2, c1 & c2)
                dp = np.where(ins, radial, np.inf)
                sgp = seg[ia]
                if np.any(sgp):
                    with np.errstate(invalid="ignore", divide="ignore"):
                        t = np.clip((wxs * chx + wys * chy) / l2[ia], 0.0, 1.0)
                    dseg = np.hypot(wxs - t * chx, wys - t * chy)
                    dp = np.where(sgp, dseg, dp)
                np.minimum.at(dv, ip, dp)
                dist[a : a + k] = dv
                if want_idx:
                    # The nearest vertex j is the start of arc j; an arc that came
                    # nearer (or as near) than the vertex takes its place.
                    hit = dp <= dv[ip]
                    vi[ip[hit]] = ia[hit]
                    index[a : a + k] = vi
        return dist, inside, index

    def _winding(self, p: F64) -> NDArray[np.bool_]:
        """Inclusion by the full winding number (carrier + segment corrections), all pairs.

        One tie rule throughout: a point on a chord's line counts as on its
        left, both in the carrier winding and in the segment tests, so a
        point exactly on a carrier edge gets the same answer as its
        neighbours off the edge.
        """
        sx, sy, ch, _, _, sc, *_, sg, _, _ = self._kern
        wx, wy = p[:, 0:1] - sx, p[:, 1:2] - sy
        wyn = np.roll(wy, -1, axis=1)  # p.y - end.y
        left = ch[:, 0] * wy - ch[:, 1] * wx
        up = (wy >= 0.0) & (wyn < 0.0) & (left >= 0.0)
        down = (wy < 0.0) & (wyn >= 0.0) & (left < 0.0)
        wind = up.sum(axis=1) - down.sum(axis=1)
        f = wx * wx + wy * wy + 2.0 * (wx * sc[:, 0] + wy * sc[:, 1])
        flip = (f < 0.0) & np.where(sg > 0.0, left < 0.0, left >= 0.0)
        wind = wind + (flip * sg).sum(axis=1).astype(np.int64)
        return wind != 0

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """(m,) True for points inside the curve (points on the boundary: either answer)."""
        return self._kernel(_pts(points, "points"), False, True)[1]  # type: ignore[return-value]

    def distance(self, points: ArrayLike) -> F64:
        """(m,) unsigned distance from each point to the boundary curve."""
        return self._kernel(_pts(points, "points"), True, False)[0]  # type: ignore[return-value]

    def signed_distance(self, points: ArrayLike) -> F64:
        """(m,) distance to the boundary, negative inside."""
        d, ins, _ = self._kernel(_pts(points, "points"), True, True)
        return np.where(ins, -d, d)  # type: ignore[arg-type]

    def nearest_arc(self, points: ArrayLike) -> tuple[F64, NDArray[np.intp]]:
        """(distance (m,), index (m,) into `arcs`) of the nearest arc; edge = index // 2.

        The same pruned kernel as `distance` (`Arcs.nearest` gives the same
        answer from the full (m, 2n) matrix, about 8x slower).  Ties (a point
        nearest to a joint or vertex) go to either arc that meets there.
        """
        d, _, i = self._kernel(_pts(points, "points"), True, False, True)
        return d, i  # type: ignore[return-value]

    # ------------------------------------------------------------------ curves and polygons

    def sample(self, step: float) -> F64:
        """Boundary points about `step` apart along the curve (equal spacing, at least 3), from vertex 0 -> (m, 2)."""
        if not step > 0.0:
            raise ValueError(f"step must be > 0 (got {step})")
        L = self._arcs.length
        cum = np.cumsum(L)
        total = cum[-1]
        m = max(3, math.ceil(total / step - 1e-9))  # slack: total / (total / k) may round above k
        s = np.arange(m) * (total / m)
        i = np.minimum(np.searchsorted(cum, s, side="right"), len(L) - 1)
        before = cum[i] - L[i]
        u = np.clip((s - before) / np.where(L[i] > 0.0, L[i], 1.0), 0.0, 1.0)
        return self._arcs.point_at(i, u)

    def ring(self, tol: float = MAP_TOL) -> F64:
        """Closed ring (first point repeated last), CCW, every chord's sagitta <= tol -> (m, 2)."""
        return self._arcs.sample(tol)

    def to_polygon(self, tol: float = MAP_TOL) -> shapely.Polygon:
        """A shapely Polygon whose vertices lie on the curve and whose chords stay within `tol` of it.

        Each arc gets ceil(|theta| / (2 acos(1 - tol/r))) chords, so the
        largest gap between curve and polygon (an arc's sagitta) is at most
        tol: the Hausdorff distance between them is <= tol.  The map file
        (DESIGN.md) uses tol = `MAP_TOL` = 0.05 m.
        """
        return shapely.Polygon(self.ring(tol))

    def is_simple(self, tol: float | None = None) -> bool:
        """No self-intersection of the boundary.

        Checked on the ring at chord sagitta `tol` (default 1e-6 x the
        bounding-box diagonal): a crossing, or a touch, of the curve deeper
        than tol is seen; two parts of the curve that pass within tol of each
        other without meeting may be reported either way.
        """
        if tol is None:
            x0, y0, x1, y1 = self.bounds
            tol = _SIMPLE_REL_TOL * math.hypot(x1 - x0, y1 - y0)
        return bool(shapely.is_simple(shapely.LinearRing(self.ring(tol))))

    def intersects(self, other: Splinegon, tol: float = _INTERSECT_TOL) -> bool:
        """The two regions meet: boundaries cross, or one holds the other.

        Exact bounding boxes first, then shapely on both polygons at chord
        sagitta `tol` (m, default 1e-3).  Every polygon is within tol of its
        curve, so the answer is exact unless the curves come within about
        2 tol of each other without meeting (or overlap by less than that).
        """
        a, b = self.bounds, other.bounds
        if a[0] > b[2] + 2 * tol or b[0] > a[2] + 2 * tol or a[1] > b[3] + 2 * tol or b[1] > a[3] + 2 * tol:
            return False
        return bool(shapely.intersects(self.to_polygon(tol), other.to_polygon(tol)))

    def to_feature(self, to_lonlat: Callable[[F64], ArrayLike], **properties: Any) -> dict[str, Any]:
        """A GeoJSON Feature for the map file (DESIGN.md "Map file"; RFC 7946).

        `to_lonlat` maps local (m, 2) metres to (m, 2) [lon, lat] degrees
        (e.g. a bound method of the mission's local frame; geometry cannot
        import estimation).  Geometry: the Polygon of `to_polygon(MAP_TOL)`,
        a closed ring, counter-clockwise in lon/lat (checked after the
        conversion, and reversed if a mirroring projection flipped it).
        Properties: ``vertices`` (count), ``arcs`` = one
        ``{start: [lon, lat], end: [lon, lat], radius_m, ccw}`` per arc in
        order (a straight segment has ``radius_m: null`` and ``ccw: false``;
        ``ccw`` is the turn in the local east-north frame), ``area_m2``, then
        the given `properties` (``id``, ``observed_by``, ``updated``...).
        """
        ring = np.asarray(to_lonlat(self.ring(MAP_TOL)), dtype=np.float64)
        if ring.shape[1:] != (2,):
            raise ValueError(f"to_lonlat must return (m, 2) [lon, lat], got shape {ring.shape}")
        if _shoelace(ring[:-1]) < 0.0:
            ring = ring[::-1]
        a = self._arcs
        ends = np.asarray(to_lonlat(a.start), dtype=np.float64)  # closed chain: arc i ends where i+1 starts
        starts_l = ends.tolist()
        ends_l = np.roll(ends, -1, axis=0).tolist()
        radius = [None if not math.isfinite(r) else float(r) for r in a.radius.tolist()]
        ccw = a.ccw.tolist()
        arcs = [{"start": s, "end": e, "radius_m": r, "ccw": c} for s, e, r, c in zip(starts_l, ends_l, radius, ccw)]
        props: dict[str, Any] = {"vertices": len(self), "arcs": arcs, "area_m2": self.area}
        props.update(properties)
        return {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring.tolist()]},
                "properties": props}


def _area(a: Arcs) -> float:
    arc = ~a.is_segment
    r = a.radius[arc]
    return _shoelace(a.start) + float(np.sum(0.5 * r * r * _theta_minus_sin(a.sweep[arc])))
