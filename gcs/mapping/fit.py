"""Fit a splinegon to an obstacle's returns: outline -> DCE vertices -> vertices and tangents from the points.

DESIGN.md found that biarcs interpolated through raw noisy points balloon,
and that tangents taken from a smoothed curve throw the arcs' advantage
away.  What makes the arcs pay is estimating each vertex's *position and
tangent* from all the returns around it rather than from two neighbours.
Here, for each vertex DCE kept on the outline, the returns within a window
round it are fitted by a local quadratic h(u) = a + b u + c u^2 in the
frame of the outline's chord there (u along, h across): the vertex moves
by a across (onto the middle of the noise, where the raster outline sits
on its outer envelope) and its tangent turns by atan(b).  That is a
least-squares fit of the curve near each vertex, 20 small solves, instead
of one large non-linear fit over all vertices (which is 100-1000x slower
and must run at every waypoint).

Guards: the splinegon must be simple and no arc may sweep more than about
a half turn (DESIGN.md); when the fitted tangents break either rule, the
circle-through-neighbours tangents are used, and when those do too the
obstacle is reported as the plain polygon through its vertices.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.geometry.biarc import vertex_tangents
from gcs.geometry.splinegon import Splinegon
from gcs.mapping.outline import OutlineSettings, Region, outline
from gcs.mapping.vertices import select_vertices, spread_vertices

if TYPE_CHECKING:
    from gcs.mapping.free_space import RayCounts

__all__ = ["FitSettings", "FittedShape", "fit_pieces", "guard_tangents", "polish_splinegon", "refine_vertices",
           "resample_ring", "smooth_ring", "thin_evenly"]

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class FitSettings:
    """``vertices`` kept per obstacle (16-64; the issue asks 16-20, the default 20); the outline is
    resampled every ``smooth_step_m`` and smoothed over ``smooth_window_m`` (`smooth_ring`), then
    thinned by ``simplify_m`` (Douglas-Peucker, far below the noise) before DCE; ``window`` half-width
    of the local fit as a fraction of the shorter neighbouring edge, at least ``min_window_m``, and
    ``min_points`` returns in it or the vertex keeps its place (`refine_vertices`); a fitted tangent
    more than ``max_turn_rad`` off a neighbouring chord is replaced (`guard_tangents`);
    ``max_sweep_rad`` the arcs' guard; ``retry_windows_m`` (`_fit_ring`).  The ``polish_*`` fields are
    `polish_splinegon`'s: at most ``polish_evaluations`` evaluations, on at most ``polish_points`` returns,
    the prior holding vertices within about ``polish_prior_m`` and tangents ``polish_prior_rad`` of
    the local fit with weight ``polish_prior_weight``, and penalties past ``polish_turn_rad`` of a
    tangent's turn and ``polish_leave_m`` of a vertex's move away from every return."""

    vertices: int = 20
    smooth_step_m: float = 1.0
    smooth_window_m: float = 2.5
    # Smoothing windows tried, in turn, when the arcs through the vertices of the first cross themselves
    # (`_fit_ring`), before falling back to the plain polygon.
    retry_windows_m: tuple[float, ...] = (5.0, 10.0)
    simplify_m: float = 0.25
    window: float = 0.5
    min_window_m: float = 3.0
    min_points: int = 6
    max_sweep_rad: float = np.pi
    max_turn_rad: float = np.radians(45.0)
    polish_evaluations: int = 15
    polish_points: int = 3000
    polish_prior_m: float = 2.0
    polish_prior_rad: float = 0.3
    polish_prior_weight: float = 0.1
    polish_turn_rad: float = np.radians(60.0)
    polish_leave_m: float = 3.0
    outline: OutlineSettings = field(default_factory=OutlineSettings)

    def __post_init__(self) -> None:
        if not 16 <= self.vertices <= 64:
            raise ValueError(f"FitSettings.vertices must be in 16..64, got {self.vertices}")
        if not all(np.isfinite(w) and w > 0 for w in self.retry_windows_m):
            raise ValueError(f"FitSettings.retry_windows_m must be finite and > 0, got {self.retry_windows_m!r}")


@dataclass(frozen=True, eq=False)
class FittedShape:
    """One fitted obstacle piece: ``splinegon`` (None when the guards fell back to the polygon),
    ``vertices`` (k, 2), ``polygon`` (the shapely shape reported), ``kind`` "splinegon" or "polygon",
    ``points`` the indices of the input returns in this piece."""

    splinegon: Splinegon | None
    vertices: F64
    polygon: shapely.Polygon
    kind: str
    points: NDArray[np.int64]


def fit_pieces(points: F64, origins: F64, settings: FitSettings = FitSettings(), *,
               polish: bool = False, free: Sequence[RayCounts] = (),
               fill: Sequence[Region] = ()) -> list[FittedShape]:
    """Outline the returns, split them into pieces, and fit each piece (largest first).

    ``polish`` adds the least-squares refinement (`polish_splinegon`):
    10-50x the cost of the local fit, so it is for the map at the end of a
    mission or on request, not for every waypoint.  ``free``: the seeing
    vehicles' ray grids, and ``fill`` regions to fill, for the outline (`gcs.mapping.outline.outline`).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    org = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
    out = outline(pts, org, settings.outline, free=free, fill=fill)
    shapes: list[FittedShape] = []
    for k, ring in enumerate(out.rings):
        members = np.flatnonzero(out.labels == k)
        shape = _fit_ring(ring, pts[members], settings)
        if shape is None:
            continue
        sg, verts, poly, kind = shape
        if polish and sg is not None:
            better = polish_splinegon(sg, pts[members], settings)
            if better is not None:
                sg, verts, poly = better, np.asarray(better.vertices), better.to_polygon(0.05)
        shapes.append(FittedShape(sg, verts, poly, kind, members))
    shapes.sort(key=lambda f: -f.polygon.area)
    return shapes


def thin_evenly(points: F64, n: int) -> F64:
    """At most ``n`` of ``points``, every k-th of the array (a track's returns are in arrival order, so
    this keeps them spread along the boundary and in time)."""
    if len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).astype(np.int64)]


def resample_ring(ring: F64, step: float) -> tuple[F64, float]:
    """Points every ~``step`` m along the closed ring (first point not repeated), and their exact spacing.

    numpy interpolation on the cumulative length: GEOS' line_interpolate_point
    walks the ring once per point, which made it most of a fit's time.
    """
    closed = np.vstack([ring, ring[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(cum[-1])
    m = max(8, int(np.ceil(length / step)))
    s = np.arange(m) * (length / m)
    return np.column_stack([np.interp(s, cum, closed[:, 0]), np.interp(s, cum, closed[:, 1])]), length / m


def smooth_ring(ring: F64, step: float, window: float) -> F64:
    """The closed ring resampled every ``step`` m and smoothed by a circular moving average over ``window`` m.

    The raster outline is a staircase on the outer envelope of the noise;
    DCE run on it keeps stair corners and noise spikes as "relevant"
    vertices, and tangents from them balloon (IoU 0.01-0.66 on the bundled
    worlds).  Smoothed first, DCE sees the shape.
    """
    pts, spacing = resample_ring(ring, step)
    m = len(pts)
    if not spacing > 0.0:  # a ring of one point: nothing to smooth
        return pts
    # A window wider than the ring is the whole ring less a point (the retries' wide windows on a small
    # ring returned it unsmoothed instead: less smooth than the narrow window).
    k = min(max(1, int(round(window / spacing))), (m - 1) // 2)
    if k <= 1:
        return pts
    kernel = np.ones(2 * k + 1) / (2 * k + 1)
    padded = np.concatenate([pts[-k:], pts, pts[:k]])
    return np.column_stack([np.convolve(padded[:, 0], kernel, "valid"), np.convolve(padded[:, 1], kernel, "valid")])


Fit = tuple[Splinegon | None, F64, shapely.Polygon, str]  # splinegon (None: fell back), vertices, polygon, kind


def _fit_ring(ring: F64, pts: F64, s: FitSettings) -> Fit | None:
    """The piece's shape from its outline ``ring`` and returns ``pts``: a splinegon, or the plain
    polygon through the vertices when every try's arcs cross themselves.

    Where no return is, the outline is what the vehicles' rays carved out of the unseen fill, and
    each ray's end leaves a notch: DCE keeps the notches' corners, and arcs through a zigzag of them
    loop across each other.  The outline smoothed over a wider window has fewer of them: on eleven
    demo replays the retries left 2 of 66 final obstacles plain polygons instead of 5 (no live map
    one, against 3), and the final maps' mean IoU went from 0.918 to 0.922; the orbit flights, whose
    fits never fell back, are unchanged."""
    first = _fit_ring_smoothed(ring, pts, s, s.smooth_window_m)
    if first is None or first[3] == "splinegon":
        return first
    for window in s.retry_windows_m:
        again = _fit_ring_smoothed(ring, pts, s, window)
        if again is not None and again[3] == "splinegon":
            return again
    return first


def _fit_ring_smoothed(ring: F64, pts: F64, s: FitSettings, window: float) -> Fit | None:
    smooth = smooth_ring(ring, s.smooth_step_m, window)
    thin = shapely.simplify(shapely.Polygon(smooth), s.simplify_m, preserve_topology=True)
    if not isinstance(thin, shapely.Polygon) or thin.is_empty:
        return None
    coarse = np.asarray(thin.exterior.coords, dtype=np.float64)[:-1]
    if len(coarse) < 3:
        return None
    v = coarse[select_vertices(coarse, s.vertices)]
    if len(v) < s.vertices:
        v = _more_vertices(smooth, v, s.vertices)
    if len(pts) >= s.min_points:
        v_fit, t_fit = refine_vertices(v, pts, s, smooth)
        t_fit = guard_tangents(v_fit, t_fit, s.max_turn_rad)
    else:
        v_fit, t_fit = v, None
    poly = shapely.Polygon(v_fit)
    if not poly.is_valid:  # the shift onto the points folded an edge: keep the outline's vertices
        v_fit, t_fit, poly = v, None, shapely.Polygon(v)
        if not poly.is_valid:
            return None
    for tangents in (t_fit, None):
        try:
            sg = Splinegon.from_vertices(v_fit, tangents)
        except ValueError:
            continue
        if sg.max_sweep <= s.max_sweep_rad and sg.is_simple():
            poly_sg = sg.to_polygon(0.05)
            if poly_sg.is_valid:  # simple as arcs, but a chord could still graze: keep only valid shapes
                return sg, np.asarray(sg.vertices), poly_sg, "splinegon"
    return None, v_fit, poly, "polygon"


def _more_vertices(smooth: F64, v: F64, target: int) -> F64:
    """``v`` (points of the ring ``smooth``, in its order) and more points of the ring, spread along
    it (`spread_vertices`), ``target`` in all: 16-20 vertices however few corners the shape has.
    ``v`` as it was when the added points would make the polygon cross itself (not seen in 315
    random boxes and triangles; DCE's vertices are what is left then)."""
    at = cKDTree(smooth).query(v)[1]  # exact: Douglas-Peucker keeps a subset of the ring's points
    # A small obstacle's ring (the smoothing's 1 m step) is subdivided evenly; its own points keep
    # their places, so two kept vertices never share one.
    k = max(1, -(-2 * target // len(smooth)))
    nxt = np.roll(smooth, -1, axis=0)
    ring = (smooth[:, None, :] + (nxt - smooth)[:, None, :] * (np.arange(k) / k)[None, :, None]).reshape(-1, 2)
    more = ring[spread_vertices(len(ring), at * k, target)]
    return more if shapely.Polygon(more).is_valid else v


def refine_vertices(vertices: F64, pts: F64, s: FitSettings = FitSettings(), ring: F64 | None = None) -> tuple[F64, F64]:
    """Each vertex and its tangent from a local quadratic fit of the returns round it (see module doc).

    ``vertices`` (k, 2) CCW on the closed ``ring`` (default: the vertex
    polygon); returns the moved vertices and unit tangents.  The window is
    measured *along the ring*: each return is placed at its nearest point of
    the ring, so returns from the far side of a thin wall, near in the
    plane, are not in a vertex's window.  A vertex with fewer than
    ``min_points`` returns in its window keeps its place and gets the chord
    direction, and so does one whose returns all sit at nearly one spot along the edge (spanning
    under about a tenth of the window: a quadratic through them would be extrapolated).
    """
    v = np.asarray(vertices, dtype=np.float64)
    # Ring positions from the nearest of dense samples along the ring (KD-tree): GEOS' line_locate_point
    # is a scan of every segment per point, a third of the whole fit's time.
    dense, spacing = resample_ring(v if ring is None else np.asarray(ring, dtype=np.float64), 0.5)
    length = spacing * len(dense)
    s_grid = np.arange(len(dense)) * spacing
    tree = cKDTree(dense)
    prev = np.roll(v, 1, axis=0)
    nxt = np.roll(v, -1, axis=0)
    chord = nxt - prev
    tau = chord / np.linalg.norm(chord, axis=1, keepdims=True)
    normal = np.column_stack([tau[:, 1], -tau[:, 0]])  # outward for a CCW ring
    l1 = np.linalg.norm(v - prev, axis=1)
    l2 = np.linalg.norm(nxt - v, axis=1)
    radius = np.maximum(s.window * np.minimum(l1, l2), s.min_window_m)
    s_pts = s_grid[tree.query(pts)[1]]
    s_v = s_grid[tree.query(v)[1]]
    order = np.argsort(s_pts)
    idx, vid = _windows(s_pts[order], order, s_v - radius, s_v + radius, length)
    # One local quadratic h = a + b w + c w^2 per vertex, w = u / radius (so the 3x3 normal
    # equations stay well conditioned), all vertices at once: a loop of 20 lstsq calls cost
    # 1.3 ms a refit, this 0.9.
    d = pts[idx] - v[vid]
    w = np.einsum("ij,ij->i", d, tau[vid]) / radius[vid]
    h = np.einsum("ij,ij->i", d, normal[vid])
    k = len(v)
    powers = np.stack([np.bincount(vid, w**p, minlength=k) for p in range(5)], axis=1)
    rhs = np.stack([np.bincount(vid, h * w**p, minlength=k) for p in range(3)], axis=1)
    ok = powers[:, 0] >= s.min_points
    normal_eq = powers[:, [[0, 1, 2], [1, 2, 3], [2, 3, 4]]]
    # A window whose returns all sit at one spot along the edge fixes no slope: keep that vertex.
    ok &= np.abs(np.linalg.det(normal_eq)) > 1e-9 * np.maximum(powers[:, 0], 1.0) ** 3
    out_v = v.copy()
    out_t = tau.copy()
    if ok.any():
        coef = np.linalg.solve(normal_eq[ok], rhs[ok][:, :, None])[:, :, 0]
        shift = np.clip(coef[:, 0], -radius[ok], radius[ok])
        out_v[ok] = v[ok] + shift[:, None] * normal[ok]
        t = tau[ok] + (coef[:, 1] / radius[ok])[:, None] * normal[ok]
        out_t[ok] = t / np.linalg.norm(t, axis=1, keepdims=True)
    return out_v, out_t


def polish_splinegon(sg: Splinegon, pts: F64, s: FitSettings = FitSettings()) -> Splinegon | None:
    """Least-squares refinement of every vertex and tangent against all the returns (DESIGN.md).

    Parameters: vertex positions and tangent angles (3 per vertex).
    Residuals: each return's distance to the curve (soft-L1, so a stray
    return pulls little); a weak prior holding vertices and tangents near
    the local fit (``polish_prior_*``: without it a vertex can slide along
    the curve and an edge fold into a loop that still passes near its
    points); and a penalty on a tangent turning more than
    ``polish_turn_rad`` from either neighbouring chord (what a loop at a
    wall's end looks like), and one on a vertex going farther from every
    return than it started plus ``polish_leave_m`` (a spike past a wall's
    end; a penalty, not a bound).  Each return depends only on the two vertices
    of its edge, so the Jacobian is sparse and scipy estimates it in a
    handful of evaluations instead of one per parameter.  The result is
    kept only when it is simple, its arcs stay within the sweep guard,
    and it fits the returns better; else None.

    On the synthetic bundled-world scans this takes the horseshoe from
    0.963 to 0.991 IoU, an arced wall from 0.949 to 0.992, rounded
    buildings from 0.986 to 0.995, in 0.1-0.3 s each.
    """
    if len(pts) < 3 * len(sg.vertices):  # fewer returns than parameters: nothing to fit to
        return None
    pts = thin_evenly(pts, s.polish_points)  # an even thinning keeps the spread along the boundary
    before = float(np.mean(np.minimum(sg.distance(pts), 3.0)))
    out = _polish(sg, pts, s, before)
    if out is not None:
        return out
    # Nothing from the local fit's tangents (every try folded, or fitted no better): once more from
    # the same vertices with chord tangents (each along its neighbours' chord). On the bundled
    # S-wall (250 m long, 10 m wide, 20 vertices) the local tangents at its ends balloon the curve 5-8 m off the returns in some
    # flights, every polish from there folded and the local fit stayed (0.82-0.87 IoU); from chord
    # tangents the polish reaches 0.97-0.98, as the other flights do from the local tangents.
    v = np.asarray(sg.vertices, dtype=np.float64)
    chord = np.roll(v, -1, axis=0) - np.roll(v, 1, axis=0)
    try:
        start = Splinegon(v, chord / np.linalg.norm(chord, axis=1, keepdims=True))
    except ValueError:
        return None
    return _polish(start, pts, s, before)


def _polish(sg: Splinegon, pts: F64, s: FitSettings, before: float) -> Splinegon | None:
    """`polish_splinegon` from ``sg`` (its vertices and tangents are the start and the prior's
    centre): the first simple result, when its mean capped distance to ``pts`` beats ``before``."""
    from scipy.optimize import least_squares
    from scipy.sparse import coo_matrix

    v0 = np.asarray(sg.vertices, dtype=np.float64)
    t0 = np.asarray(sg.tangents, dtype=np.float64)
    n, m = len(v0), len(pts)
    x0 = np.concatenate([v0.ravel(), np.arctan2(t0[:, 1], t0[:, 0])])
    _, arc = sg.nearest_arc(pts)
    edge = arc // 2
    # Sparsity: distance rows -> both end vertices of the return's edge; prior rows -> their parameter;
    # turn rows -> the vertex and its two neighbours.
    def cols(k: NDArray[np.int64]) -> NDArray[np.int64]:
        return np.stack([2 * k, 2 * k + 1, 2 * n + k], axis=-1)

    r_d = np.repeat(np.arange(m), 6)
    c_d = np.concatenate([cols(edge), cols((edge + 1) % n)], axis=1).ravel()
    r_p = m + np.arange(3 * n)
    c_p = np.arange(3 * n)
    k = np.arange(n)
    nb = np.stack([(k - 1) % n, k, (k + 1) % n], axis=1)
    r_t = np.repeat(m + 3 * n + np.arange(2 * n), 9)
    c_t = np.concatenate([cols(nb).reshape(n, 9), cols(nb).reshape(n, 9)]).ravel()
    r_l = np.repeat(m + 5 * n + k, 2)  # a vertex leaving its returns: its own position
    c_l = np.stack([2 * k, 2 * k + 1], axis=1).ravel()
    rows = np.concatenate([r_d, r_p, r_t, r_l])
    cols_ = np.concatenate([c_d, c_p, c_t, c_l])
    sparsity = coo_matrix((np.ones(len(rows)), (rows, cols_)), shape=(m + 6 * n, 3 * n)).tocsr()
    sparsity.data[:] = 1
    w_prior = np.sqrt(m / (3 * n)) * s.polish_prior_weight
    w_turn = 3.0 * np.sqrt(m)
    # Where no return is, the distances pull nothing: a vertex at a wall's end could slide out past
    # it, the curve running out and back round returns it still passes near (the S-wall's tip went
    # 8 m past its end in one flight, 4 % of its size in Hausdorff distance).  It is penalised for
    # going farther from every return than it started plus ``polish_leave_m`` (1 m cost other
    # flights' S-walls 0.02-0.05 IoU: the polish's few evaluations take other paths when held tighter).
    returns = cKDTree(pts)
    allowed = returns.query(v0)[0] + s.polish_leave_m

    def split(x: F64) -> tuple[F64, F64]:
        return x[: 2 * n].reshape(n, 2), x[2 * n:]

    def residuals(x: F64) -> F64:
        v, ph = split(x)
        try:
            cand = Splinegon(v, np.column_stack([np.cos(ph), np.sin(ph)]))
        except ValueError:
            return np.full(m + 6 * n, 1e3)
        dv = (x[: 2 * n] - x0[: 2 * n]) / s.polish_prior_m
        dp = np.angle(np.exp(1j * (ph - x0[2 * n:]))) / s.polish_prior_rad
        d_in = v - np.roll(v, 1, axis=0)
        d_out = np.roll(v, -1, axis=0) - v
        a_in = np.abs(np.angle(np.exp(1j * (ph - np.arctan2(d_in[:, 1], d_in[:, 0])))))
        a_out = np.abs(np.angle(np.exp(1j * (ph - np.arctan2(d_out[:, 1], d_out[:, 0])))))
        turn = np.maximum(0.0, np.concatenate([a_in, a_out]) - s.polish_turn_rad)
        leave = np.maximum(0.0, returns.query(v)[0] - allowed)
        return np.concatenate([cand.distance(pts), np.concatenate([dv, dp]) * w_prior, turn * w_turn,
                               leave * w_turn])

    scale = np.concatenate([np.ones(2 * n), np.full(n, 0.05)])
    # A fit that folds an edge (a long thin wall's end, mostly) is retried with a shorter budget, which
    # stops nearer the local fit.  The first simple result ends the tries: returned if it fits better,
    # else None (`polish_splinegon` then tries once more from chord tangents).
    for evaluations in (s.polish_evaluations, s.polish_evaluations // 2, s.polish_evaluations // 4):
        if evaluations < 2:
            break
        try:
            fit = least_squares(residuals, x0, jac_sparsity=sparsity, max_nfev=evaluations, loss="soft_l1",
                                f_scale=1.0, x_scale=scale)
        except (ValueError, np.linalg.LinAlgError):
            return None
        v, ph = split(fit.x)
        try:
            out = Splinegon(v, np.column_stack([np.cos(ph), np.sin(ph)]))
        except ValueError:
            continue
        if out.max_sweep > s.max_sweep_rad or not out.is_simple() or not out.to_polygon(0.05).is_valid:
            continue
        after = float(np.mean(np.minimum(out.distance(pts), 3.0)))
        return out if after < before else None
    return None


def guard_tangents(v: F64, t: F64, max_turn: float) -> F64:
    """Replace a fitted tangent that turns more than ``max_turn`` from either neighbouring chord.

    On a sparsely seen stretch (the side of an obstacle facing a close
    neighbour) two vertices can end up a few metres apart with fitted
    tangents across their chord, and the biarc between them folds into a
    spike.  There the circle-through-neighbours tangent, which always lies
    between the two chords, is used instead.
    """
    prev = np.roll(v, 1, axis=0)
    nxt = np.roll(v, -1, axis=0)
    d_in = (v - prev) / np.linalg.norm(v - prev, axis=1, keepdims=True)
    d_out = (nxt - v) / np.linalg.norm(nxt - v, axis=1, keepdims=True)
    cos_max = np.cos(max_turn)
    bad = (np.sum(t * d_in, axis=1) < cos_max) | (np.sum(t * d_out, axis=1) < cos_max)
    if not bad.any():
        return t
    out = t.copy()
    out[bad] = vertex_tangents(v)[bad]
    return out


def _windows(s_sorted: F64, order: NDArray[np.int64], lo: F64, hi: F64,
             length: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """For each window [lo[i], hi[i]) of ring position (wrapping round the ring), the indices of the
    points in it (``order`` sorts their positions into ``s_sorted``): (point index, window index)."""
    wrap = np.array([0.0, length, -length])
    i0 = np.searchsorted(s_sorted, (lo[:, None] + wrap).ravel())
    i1 = np.searchsorted(s_sorted, (hi[:, None] + wrap).ravel())
    n = np.maximum(i1 - i0, 0)
    first = np.repeat(i0 - (np.cumsum(n) - n), n)  # each range's start, minus where it begins in the output
    idx = order[first + np.arange(int(n.sum()))]
    return idx, np.repeat(np.repeat(np.arange(len(lo)), len(wrap)), n)
