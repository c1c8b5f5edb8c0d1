"""An obstacle's outline from its range returns and the rays that saw them (a pure module).

Returns sample the boundary only; joining them into a closed curve is the
hard part.  A concave hull of the points alone (GEOS, by edge length) was
tried first and fails on the shapes that matter: on a horseshoe and a
five-armed star of the bundled `concave` world it erodes through the
sparsely seen parts and keeps 2-28 % IoU, whatever the length.  What a
point cloud lacks is which side is outside, and every return carries that:
the segment from the sensor to the hit crossed free space.

So the outline is built on a small raster round the points:

* occupied cells: the cells the returns fall in;
* free cells: cells crossed by a ray (sampled along each sensor -> hit
  segment, stopping `margin_m` short of the hit so heading noise does not
  carve into the obstacle), where free passes outnumber hits.  Given the
  seeing vehicles' ray grids (`gcs.mapping.free_space`: every ray each
  sent, max-range ones too), those count, not only the returns' own;
* obstacle = (closing of the occupied cells with their enclosed holes
  filled) or (unseen cells, minus the free cells).  The second term fills
  the parts of a shape that no ray reached, a horseshoe's bay sides or
  the far side of an obstacle a search pass saw from one side, instead of
  leaving a gap that lets the fill leak out; the free cells carve the
  concavities that were seen back out of it.  "Unseen" depends on how the
  obstacle was seen.  Seen from all round (an orbit: the sensors'
  positions surround the returns), it is every cell within `reach_m` of
  a return.  Seen from one side (a search pass), it is what the seen
  surface hides: each ray continued past its hit, until it meets the far
  side or open space, or the raster's edge `reach_m` past the returns, and
  `round_m` round the returns (an orbit less than about 60 % flown counts
  as one-sided); 15 m round a one-sided view was a crescent with its ends grown
  sideways, while the rest of the obstacle lies in the rays' shadow.
  Returns that fall apart into clusters (two obstacles in a group refit of
  the global map) are judged cluster by cluster, each one's fill kept on
  its own side (`_unseen`): a cluster seen from all round fills its
  returns' convex hull rather than 15 m round them.
  Free space does not carve the closed region: with a noisy bearing, the
  recorded path of a grazing ray crosses a thin wall it never entered (a
  1 degree error is a metre at 60 m), and carving with it cut the bundled
  `needle` down to 0.5 % IoU.

The contour of that mask at half level (marching squares, `contourpy`)
gives the ring.  Connected components of the mask are the obstacle's
pieces: an obstacle whose points fall apart into two pieces is two.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import contourpy
import numpy as np
import shapely
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError, cKDTree

from gcs.mapping.free_space import CoarseCounts, RayCounts
from gcs.mapping.rays import SAMPLE_STEP, samples, segments, surround

__all__ = ["OutlineSettings", "Outline", "Region", "outline"]

F64 = NDArray[np.float64]

MIN_CLUSTER_SHARE = 0.25  # of an outline's returns, for a cluster of them to be judged on its own (`_unseen`)


@dataclass(frozen=True, slots=True)
class OutlineSettings:
    """``cell_m`` raster cell; ``close_m`` gaps in the seen boundary up to twice this are bridged;
    ``reach_m`` unseen cells this close to a return count as obstacle, and the raster reaches this
    far past the returns; a view from less than ``surround`` of the way round (`gcs.mapping.rays.surround`: 1 an
    orbit) is one-sided, and then the unseen fill is the rays' shadows, ``shadow_m`` behind their
    hits at most (in practice the raster's edge cuts them first) until they have crossed
    ``free_run_m`` of free cells in all, and ``round_m`` round the returns; a piece that holds no
    return (pure fill) is dropped, whichever way the view was seen;
    ``margin_m`` rays stop this short of their hit; ``min_area_m2`` pieces smaller than this are dropped (noise); ``open_m``
    spurs thinner than twice this are cut off (a few stray returns in a gap between two obstacles
    otherwise grow a spike that DCE keeps as a vertex); ``min_neighbours`` returns with fewer other
    returns within ``close_m`` are strays and left out; a return farther than ``far_factor`` times
    the lower-quartile range (and ``far_min_m``) with a nearer return within ``far_cover_m`` marks no
    cell (`_blurring`); a raster over ``max_cells`` is made of cells a whole number of times coarser."""

    cell_m: float = 0.5
    close_m: float = 4.0
    reach_m: float = 15.0
    margin_m: float = 1.0
    min_area_m2: float = 4.0
    open_m: float = 1.5
    min_neighbours: int = 3
    far_factor: float = 3.0
    far_min_m: float = 40.0
    far_cover_m: float = 2.0
    max_cells: int = 4_000_000
    surround: float = 0.75
    shadow_m: float = 120.0
    round_m: float = 8.0
    free_run_m: float = 2.0

    def __post_init__(self) -> None:
        for name in ("cell_m", "close_m", "reach_m", "shadow_m", "round_m", "free_run_m", "margin_m",
                     "min_area_m2", "surround"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"OutlineSettings.{name} must be finite and >= 0, got {v!r}")
        if self.cell_m <= 0:
            raise ValueError("OutlineSettings.cell_m must be > 0")


@dataclass(frozen=True, eq=False)
class Outline:
    """The pieces of an obstacle: ``rings[k]`` (m, 2) CCW, first point not repeated;
    ``labels`` (n,) the piece of each input point (-1: in none, e.g. an outlier)."""

    rings: tuple[F64, ...]
    labels: NDArray[np.int64]

    @property
    def polygons(self) -> list[shapely.Polygon]:
        return [shapely.Polygon(r) for r in self.rings]


class Region(Protocol):
    """Space known to be inside an obstacle though no ray saw it (`gcs.mapping.holes.Hole`)."""

    def sample(self, xs: F64, ys: F64) -> NDArray[np.bool_]: ...


def outline(points: F64, origins: F64, settings: OutlineSettings = OutlineSettings(), *,
            free: Sequence[RayCounts] = (), fill: Sequence[Region] = ()) -> Outline:
    """Outline of the obstacle the returns ``points`` (n, 2), seen from ``origins`` (n, 2), belong to.

    ``free``: the count grids of every ray the vehicles that saw them sent
    (`gcs.mapping.free_space`); the space they crossed carves the fill
    instead of these returns' own rays only.  Without, the returns' own rays.
    ``fill``: regions the unseen fill also covers (the unexplored inside that the
    vehicles' rays enclose, `gcs.mapping.holes`), carved by the free cells like the rest of it.
    """
    s = settings
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    org = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
    ok = np.isfinite(pts).all(axis=1) & np.isfinite(org).all(axis=1)
    if not ok.all():  # in no piece: a NaN would size the raster (the local map drops them before)
        inner = outline(pts[ok], org[ok], s, free=free, fill=fill)
        labels = np.full(len(pts), -1, dtype=np.int64)
        labels[ok] = inner.labels
        return Outline(inner.rings, labels)
    if len(pts) < 3:
        return Outline((), np.full(len(pts), -1, dtype=np.int64))
    c = s.cell_m
    k_close = max(1, int(round(s.close_m / c)))
    # The unseen fill reaches reach_m from the returns: the raster must hold all of it, or a view's
    # fill runs into the edge and its contour comes back open (it then traced the free side). A
    # one-sided view's shadow reaching past it is cut at the edge (the zero ring round the field
    # below keeps the contour closed there).
    pad = max((2 * k_close + 2) * c, s.reach_m + 3 * c)
    grids = [g for g in free if g.cell == c]
    lo = pts.min(axis=0) - pad
    if grids:
        lo = np.floor(lo / c) * c  # on the grids' lattice
    hi = pts.max(axis=0) + pad
    nx, ny = (np.ceil((hi - lo) / c).astype(np.int64) + 1).tolist()
    if nx * ny > s.max_cells:
        # A scattered cloud (a bad association, or a wall kilometres long): cells a whole number of
        # times coarser, so that the rays' grids are read on them too (sums of their cells).  What is
        # thinner than about two of those cells is lost in the opening there.
        k = math.ceil(math.sqrt(nx * ny / s.max_cells))
        return outline(pts, org, replace(s, cell_m=c * k), free=[CoarseCounts(g, k) for g in grids], fill=fill)
    ij = np.floor((pts - lo) / c).astype(np.int64)
    solid = _solid(pts, s.min_neighbours, s.close_m) if s.min_neighbours > 0 else np.ones(len(pts), dtype=bool)
    solid &= ~_blurring(pts, org, s)
    occ = np.bincount(ij[solid, 1] * nx + ij[solid, 0], minlength=ny * nx).reshape(ny, nx).astype(np.int32)
    if grids:
        free_n = grids[0].window(lo, (ny, nx))
        for g in grids[1:]:
            free_n += g.window(lo, (ny, nx))
    else:
        free_n = _free_counts(pts, org, lo, c, (ny, nx), s.margin_m)

    occb = occ > 0
    freeb = _dilate(free_n > occ, 1) & ~occb
    grown = _dilate(occb, k_close)
    closed = _erode(_fill_holes(grown), k_close)
    near = _unseen(pts[solid], org[solid], ij[solid], lo, c, occb, freeb, grown, s)
    xs = lo[0] + c * (np.arange(nx) + 0.5)
    ys = lo[1] + c * (np.arange(ny) + 0.5)
    for region in fill:
        near |= region.sample(xs, ys)
    # Free space carves only the unseen fill: a region the seen boundary closes is kept whole, because a
    # ray's recorded path (noisy bearing) can graze through a thin wall it never entered.
    mask = closed | (near & ~freeb) | occb
    k_open = max(1, int(round(s.open_m / c)))
    mask = _fill_holes(_dilate(_erode(mask, k_open), k_open))  # an opening

    lab, n = ndimage.label(mask)
    if n == 0:
        return Outline((), np.full(len(pts), -1, dtype=np.int64))
    rings: list[F64] = []
    piece_of_label = np.full(n + 1, -1, dtype=np.int64)
    areas = np.bincount(lab.ravel(), minlength=n + 1)[1:] * (c * c)
    # A piece no return falls in is fill alone (a shadow that ran on past a corner): no obstacle.
    held = np.zeros(n + 1, dtype=bool)
    held[lab[ij[solid, 1], ij[solid, 0]]] = True
    # A ring of zeros round the field: every contour of a piece is closed.
    xs_pad = np.concatenate([[xs[0] - c], xs, [xs[-1] + c]])
    ys_pad = np.concatenate([[ys[0] - c], ys, [ys[-1] + c]])
    for k in np.flatnonzero((areas >= s.min_area_m2) & held[1:]) + 1:
        # Traced in the piece's box and the zero cells round it, a part of that padded field: the
        # same quads in the same order, so the same lines, at a fraction of contourpy's cost.
        piece = lab == k
        box = _box(piece, 0)
        assert box is not None  # the piece holds a return
        rows, cols = box
        z = np.pad(piece[rows, cols].astype(np.float64), 1)
        gen = contourpy.contour_generator(x=xs_pad[cols.start:cols.stop + 2], y=ys_pad[rows.start:rows.stop + 2], z=z)
        lines = gen.lines(0.5)
        if not lines:
            continue
        ring = np.asarray(max(lines, key=len), dtype=np.float64)  # the outer contour; holes are filled
        if len(ring) > 1 and np.allclose(ring[0], ring[-1]):
            ring = ring[:-1]
        if len(ring) < 3:
            continue
        ring = _simple(ring)
        if ring is None:
            continue
        if shapely.LinearRing(ring).is_ccw is False:
            ring = ring[::-1].copy()
        piece_of_label[k] = len(rings)
        rings.append(ring)
    labels = piece_of_label[lab[ij[:, 1], ij[:, 0]]]
    return Outline(tuple(rings), labels)


def _unseen(pts: F64, org: F64, ij: NDArray[np.int64], lo: F64, c: float, occb: NDArray[np.bool_],
            freeb: NDArray[np.bool_], grown: NDArray[np.bool_], s: OutlineSettings) -> NDArray[np.bool_]:
    """The unseen cells taken for obstacle (before free space carves them), from the returns ``pts``.

    How the returns were seen decides it (module docstring): from all round,
    every cell within ``reach_m``; from one side, the rays' shadows and
    ``round_m`` round the returns.  Where the returns fall apart into
    several clusters (of ``grown``, the occupied cells dilated by
    ``close_m``: in a group refit of the global map, two obstacles 12 m
    apart and a vehicle's sliver of one), each cluster is
    judged on its own returns, and its fill stays on its own side: a
    surround cluster's within its returns' convex hull, a one-sided one's
    round fill a cell short of the line where another cluster's returns
    are nearer.  Judged as one, the union of the barn and the silo of the
    `default` world, seen from both sides of the pair, counted as seen
    from all round, and the 15 m fill bridged the unseen gap between them
    (the demo's merged barn and silo).  Shadows are evidence of their
    own (space behind a seen surface) and may still join two clusters.
    """
    # Clusters: returns within 2 close_m of each other along the raster's axes (1.4 close_m across its
    # diagonals: the cross's dilation); the closing itself leaves a sparsely seen straight wall's gaps open.
    clusters, n = ndimage.label(grown)
    of = clusters[ij[:, 1], ij[:, 0]]  # every return's cell is occupied, so inside a cluster
    # Stray returns make clusters of their own: only two that each hold a good share of the returns
    # are two things (in a group refit of the barn and the silo, 54 % and 38 %).
    sizes = np.bincount(of, minlength=n + 1)
    if n <= 1 or int(np.sum(sizes[1:] >= MIN_CLUSTER_SHARE * len(pts))) < 2:
        if surround(pts, org) < s.surround:
            # What the seen surface hides from the sensors that saw it, and the cells round the returns
            # (a face seen edge-on hides little along its own rays).  Not for views from all round:
            # their seen boundary closes by itself, and there the shadow of a few returns of a
            # neighbour held in the track (the barn's, in the silo's) ran on into the gap between them.
            hidden = _hidden(pts, org, lo, c, occb, freeb, s.shadow_m, s.free_run_m)
            return hidden | _within(occb, s.round_m / c)
        near = _within(occb, s.reach_m / c)
        # and inside the returns' hull farther than that: where the seen boundary has a gap wider
        # than the closing bridges, the middle of an obstacle over 30 m across was left hollow
        # (the demo's copse, seen from three sides: IoU 0.51).  The hull of the main cluster only:
        # a neighbour's few returns held in the track would stretch it across unseen space.
        main = of == np.argmax(sizes) if n > 1 else slice(None)
        _fill_hull(near, pts[main], lo, c, ~near)
        return near
    whole = np.zeros(n + 1, dtype=bool)  # per cluster: seen from all round
    for k in range(1, n + 1):
        mine = of == k
        whole[k] = bool(mine.any()) and surround(pts[mine], org[mine]) >= s.surround
    dist, (iy, ix) = ndimage.distance_transform_edt(~occb, return_indices=True)
    nearest = clusters[iy, ix]  # the cluster of each cell's nearest occupied cell
    fill = (dist <= s.round_m / c) & ~whole[nearest]
    for k in np.flatnonzero(whole).tolist():
        _fill_hull(fill, pts[of == k], lo, c, nearest == k)
    # Both cells of every pair across the line between clusters' territories stay open: a cut that is
    # 4-connected whichever way the line runs (one cell of each pair left a diagonal line a staircase
    # of cells touching at corners only, which the final hole filling took for holes and filled).
    border = np.zeros_like(occb)
    across = nearest[:, :-1] != nearest[:, 1:]
    border[:, :-1] |= across
    border[:, 1:] |= across
    across = nearest[:-1] != nearest[1:]
    border[:-1] |= across
    border[1:] |= across
    fill &= ~border
    one = ~whole[of]
    if one.any():
        fill |= _hidden(pts[one], org[one], lo, c, occb, freeb, s.shadow_m, s.free_run_m)
    return fill


def _fill_hull(mask: NDArray[np.bool_], pts: F64, lo: F64, c: float, where: NDArray[np.bool_]) -> None:
    """Set the cells of ``where`` whose centres lie in the convex hull of ``pts``, in place.

    Row by row: a convex polygon cuts each row's centre line in one interval
    (shapely's point-in-polygon on every cell cost 0.7 ms an outline).
    """
    (c0, r0), (c1, r1) = (np.floor((pts.min(axis=0) - lo) / c).astype(np.int64),
                          np.floor((pts.max(axis=0) - lo) / c).astype(np.int64) + 1)
    box = where[r0:r1, c0:c1]
    if len(pts) < 3 or not box.any():
        return
    try:
        ring = pts[ConvexHull(pts).vertices]
    except QhullError:  # all on one line: no area to fill
        return
    a, b = ring, np.roll(ring, -1, axis=0)
    y = lo[1] + c * (np.arange(r0, r1) + 0.5)
    lo_y, hi_y = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    cuts = (y[:, None] >= lo_y) & (y[:, None] < hi_y)  # rows x edges
    with np.errstate(divide="ignore", invalid="ignore"):
        x = a[:, 0] + (y[:, None] - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    left = np.where(cuts, x, np.inf).min(axis=1)
    right = np.where(cuts, x, -np.inf).max(axis=1)
    xc = lo[0] + c * (np.arange(c0, c1) + 0.5)
    inside = (xc >= left[:, None]) & (xc <= right[:, None]) & box
    mask[r0:r1, c0:c1] |= inside


def _solid(pts: F64, neighbours: int, radius: float) -> NDArray[np.bool_]:
    """Which returns have at least ``neighbours`` other returns within ``radius`` (the rest are strays).

    The k-th nearest other return, not every one within ``radius``: a dense view has dozens.  A return
    whose square of side radius / 1.5 (on a lattice of them) holds that many others has them within
    0.95 radius whatever their places, so only the returns of sparser squares are looked up: 65 of
    the 1004 in a group refit of the barn and the silo, 0.52 -> 0.24 ms.
    """
    kth = neighbours + 1  # the return itself is its own nearest
    solid = np.zeros(len(pts), dtype=bool)
    if not len(pts):
        return solid
    if radius > 0:
        square = np.floor((pts - pts.min(axis=0)) / (radius / 1.5)).astype(np.int64)
        rows = int(square[:, 1].max()) + 1
        if (int(square[:, 0].max()) + 1) * rows < 2**62:  # one number per square
            _, which, count = np.unique(square[:, 0] * rows + square[:, 1], return_inverse=True, return_counts=True)
            solid = count[which] >= kth
    ask = np.flatnonzero(~solid)
    if len(ask):
        d, _ = cKDTree(pts).query(pts[ask], k=kth, distance_upper_bound=np.nextafter(radius, np.inf))
        solid[ask] = d[:, kth - 1] <= radius
    return solid


def _blurring(pts: F64, org: F64, s: OutlineSettings) -> NDArray[np.bool_]:
    """Far returns that nearer returns already cover: they mark no cell (their rays still count).

    A return's cross-range error grows with its range (1 degree of heading
    is 0.3 m at 15 m, 1.7 m at 100 m).  A long wall orbited at 15 m is also
    seen from across its own bend at 100 m, and those returns thickened its
    outline (the bundled S-wall: 0.84-0.96 IoU from run to run).  A return
    farther than ``far_factor`` times the lower-quartile range (and than
    ``far_min_m``) with a near return within ``far_cover_m`` adds nothing
    but blur; where it is the only view of its stretch it stays.  Whether a
    return is a stray is decided before this, on all returns, so thinning
    here cannot turn sparse near returns into strays.
    """
    out = np.zeros(len(pts), dtype=bool)
    if s.far_factor <= 0 or len(pts) < 8:
        return out
    rng = np.hypot(pts[:, 0] - org[:, 0], pts[:, 1] - org[:, 1])
    limit = max(s.far_factor * float(np.percentile(rng, 25)), s.far_min_m)
    near = rng <= limit
    if near.all() or not near.any():
        return out
    far = np.flatnonzero(~near)
    dist, _ = cKDTree(pts[near]).query(pts[far], distance_upper_bound=s.far_cover_m)
    out[far[np.isfinite(dist)]] = True
    return out


def _within(occb: NDArray[np.bool_], r: float) -> NDArray[np.bool_]:
    """The cells within ``r`` cells of an occupied one (centre to centre), as
    ``ndimage.distance_transform_edt(~occb) <= r``, exactly.

    Two 1-D passes instead of the full transform, which cost 1.4 ms an outline on the barn's 35k-cell
    raster against 0.5: a cell whose nearest occupied cell in its own column is g rows away covers the
    cells of its row within h(g) = isqrt(K - g^2) columns of it, K the largest squared distance that
    passes (the transform's distances are square roots of whole numbers); and a cell is covered when
    an interval reaching it starts at or left of it or ends at or right of it: running extrema along
    the rows.  Small integers (int16 when they fit), computed in place: the running extrema do not
    vectorise, so the bytes they walk are the cost.
    """
    if not occb.any():  # no feature: scipy measures from outside the raster, and that is what it means here
        return ndimage.distance_transform_edt(~occb) <= r
    ny, nx = occb.shape
    if r >= math.sqrt((ny - 1) ** 2 + (nx - 1) ** 2):  # no two cells are farther apart
        return np.ones_like(occb)
    k = math.floor(r * r) if r >= 0 else -1
    while math.sqrt(k + 1) <= r:  # r's own rounding decides, as the transform's sqrt(d^2) <= r does
        k += 1
    while k >= 0 and math.sqrt(k) > r:
        k -= 1
    if k < 0:
        return np.zeros_like(occb)
    g_max = math.isqrt(k) + 1  # a gap this long or longer covers nothing
    dtype = np.int16 if ny + nx + g_max < np.iinfo(np.int16).max else np.int32
    reach = np.array([math.isqrt(k - g * g) for g in range(g_max)] + [-1], dtype=dtype)
    rows = np.arange(ny, dtype=dtype)[:, None]
    above = np.where(occb, rows, dtype(-g_max))  # the nearest occupied row at or above, then below
    np.maximum.accumulate(above, axis=0, out=above)
    below = np.where(occb, rows, dtype(ny + g_max))[::-1]
    np.minimum.accumulate(below, axis=0, out=below)
    gap = rows - above
    np.minimum(gap, below[::-1] - rows, out=gap)
    np.minimum(gap, g_max, out=gap)
    h = reach[gap]
    cols = np.arange(nx, dtype=dtype)
    # A cell that covers nothing (h = -1) reaches one column short of itself either way.
    right = np.add(cols, h)
    np.maximum.accumulate(right, axis=1, out=right)
    left = np.subtract(cols, h)[:, ::-1]
    np.minimum.accumulate(left, axis=1, out=left)
    return (right >= cols) | (left[:, ::-1] <= cols)


def _box(mask: NDArray[np.bool_], margin: int) -> tuple[slice, slice] | None:
    """The bounding box of the set cells of ``mask`` grown by ``margin`` cells each way (within the
    raster), None when there are none: the morphology below works in it, not the whole raster,
    whose 15 m pad for the unseen fill is empty until that fill (the closing of the returns keeps
    to half to two thirds of the raster on the bundled worlds' obstacles)."""
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    ny, nx = mask.shape
    return (slice(max(int(rows[0]) - margin, 0), min(int(rows[-1]) + 1 + margin, ny)),
            slice(max(int(cols[0]) - margin, 0), min(int(cols[-1]) + 1 + margin, nx)))


def _dilate(mask: NDArray[np.bool_], k: int) -> NDArray[np.bool_]:
    """``k`` >= 1 dilations by the 4-neighbour cross, as ``ndimage.binary_dilation(mask, cross, k)``:
    each pass ORs the mask shifted one cell each way. scipy's visits every cell through its
    structuring element, 16x slower a pass on a barn's raster (0.27 against 0.017 ms).
    Nothing grows more than ``k`` cells past the set cells' box: the passes run in that."""
    out = np.zeros_like(mask)
    box = _box(mask, k)
    if box is None:
        return out
    work, flat, step = _padded(mask[box])
    for _ in range(k):
        prev = flat.copy()
        flat[1:] |= prev[:-1]
        flat[:-1] |= prev[1:]
        flat[step:] |= prev[:-step]
        flat[:-step] |= prev[step:]
        work[:, -1] = False  # what ran into the spare column would run on into the next row
    out[box] = work[:, :-1]
    return out


def _erode(mask: NDArray[np.bool_], k: int) -> NDArray[np.bool_]:
    """``k`` >= 1 erosions by the cross, as ``ndimage.binary_erosion(mask, cross, k)``: outside the
    raster counts as empty (scipy's ``border_value=0``), so the edge cells erode too.
    In the set cells' box: past its edges all is empty, as past the raster's."""
    out = np.zeros_like(mask)
    box = _box(mask, 0)
    if box is None:
        return out
    work, flat, step = _padded(mask[box])
    for _ in range(k):
        prev = flat.copy()
        flat[1:] &= prev[:-1]  # the empty spare column erodes the first and last columns
        flat[:-1] &= prev[1:]
        flat[step:] &= prev[:-step]
        flat[:-step] &= prev[step:]
        work[0] = work[-1] = False
    out[box] = work[:, :-1]
    return out


def _padded(part: NDArray[np.bool_]) -> tuple[NDArray[np.bool_], NDArray[np.bool_], int]:
    """``part`` with an empty column after its last, and that array flat, and its row length: one
    cell left or right is one element along the flat array, up or down one row length, so each
    shift of `_dilate` and `_erode` is one contiguous pass (half the time of shifting 2-D views)."""
    rows, cols = part.shape
    work = np.zeros((rows, cols + 1), dtype=bool)
    work[:, :cols] = part
    return work, work.ravel(), cols + 1


def _fill_holes(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``mask`` with its holes filled, as ``ndimage.binary_fill_holes``: a hole is a 4-connected
    part of the background that does not reach the raster's edge.

    Found by labelling the background once. scipy's own grows the outside in
    from the edge one dilation per pass until nothing changes, a pass per
    cell of the way in: 0.86 against 0.31 ms on a barn's raster, twice per
    outline.  Labelled in the set cells' box grown by a cell: the rows and
    columns round it are empty right across the raster, so whatever reaches
    the box's edge reaches the raster's (0.31 -> 0.16 ms for the barn's closing).
    """
    box = _box(mask, 1)
    if box is None:
        return mask.copy()
    lab, _ = ndimage.label(~mask[box])
    outside = np.zeros(int(lab.max()) + 1, dtype=bool)
    for edge in (lab[0], lab[-1], lab[:, 0], lab[:, -1]):
        outside[edge] = True
    outside[0] = False  # label 0 is the mask itself
    out = mask.copy()
    out[box] = ~outside[lab]
    return out


def _simple(ring: F64) -> F64 | None:
    """The ring itself when simple; else the outer ring of its largest valid part.

    Marching squares traces two cells that touch only at a corner as one
    contour through the shared corner, a self-touching ring that every
    later step (DCE's triangle rule, shapely) would reject.
    """
    poly = shapely.Polygon(ring)
    if poly.is_valid:
        return ring
    fixed = shapely.make_valid(poly)
    parts = [g for g in getattr(fixed, "geoms", [fixed]) if isinstance(g, shapely.Polygon) and not g.is_empty]
    if not parts:
        return None
    out = np.asarray(max(parts, key=lambda g: g.area).exterior.coords, dtype=np.float64)[:-1]
    return out if len(out) >= 3 else None


def _free_counts(pts: F64, org: F64, lo: F64, c: float, shape: tuple[int, int], margin: float) -> NDArray[np.int64]:
    """How many ray samples fall in each cell, sampling each sensor -> hit segment every 0.7 cell."""
    ny, nx = shape
    o, u, t1 = segments(org, pts, margin)
    if not len(o):
        return np.zeros(shape, dtype=np.int64)
    _, cell = samples(o, u, t1, lo, c, shape)
    return np.bincount(cell, minlength=ny * nx).reshape(shape)


def _hidden(pts: F64, org: F64, lo: F64, c: float, occb: NDArray[np.bool_], freeb: NDArray[np.bool_],
            reach: float, free_run: float) -> NDArray[np.bool_]:
    """The cells each ray would have reached past its hit, up to ``reach``: what the obstacle hides.

    A shadow runs through unknown cells: once out of the hit's own occupied
    cells, it stops at the next occupied one (the far side of the obstacle)
    or after ``free_run`` of cells seen free (it has come out into open
    space). Past those the space is not hidden by this surface: a shadow that
    ran on through a thin wall or across the seen part of a bay filled the
    unseen space beyond it.
    """
    hidden = np.zeros(occb.shape, dtype=bool)
    d = pts - org
    length = np.hypot(d[:, 0], d[:, 1])
    ok = length > 0
    if not ok.any():
        return hidden
    ray, cell = samples(pts[ok], d[ok] / length[ok, None], np.full(int(ok.sum()), reach), lo, c, occb.shape)
    if not len(ray):
        return hidden
    occ, free = occb.ravel()[cell], freeb.ravel()[cell]
    start = np.flatnonzero(np.r_[True, ray[1:] != ray[:-1]])  # each ray's first sample
    out = _running_count(~occ, start) > 0
    # Free cells right behind a surface are mostly grazing rays' noise (a degree of heading is a
    # metre at 60 m): only free_run_m of them in all (counted since the shadow left the surface's
    # cells, not necessarily in a row) is open space the shadow has come out in.
    stop = (_running_count(out & occ, start) > 0) | (_running_count(out & free, start) * SAMPLE_STEP * c >= free_run)
    hidden.ravel()[cell[~stop]] = True
    return hidden


def _running_count(flag: NDArray[np.bool_], start: NDArray[np.intp]) -> NDArray[np.int64]:
    """Within each run of samples (runs begin at ``start``), how many have ``flag`` so far."""
    cs = np.cumsum(flag)
    before = np.r_[0, cs][start]  # the count before each run
    return cs - np.repeat(before, np.diff(np.r_[start, len(flag)]))
