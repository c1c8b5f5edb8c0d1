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
  carve into the obstacle), where free passes outnumber hits;
* obstacle = (closing of the occupied cells with their enclosed holes
  filled) or (unseen cells within `reach_m` of a return, minus the free
  cells).  The second term fills the parts of a shape that no ray reached,
  a horseshoe's bay sides, instead of leaving a gap that lets the fill leak
  out; the free cells carve the concavities that were seen back out of it.
  Free space does not carve the closed region: with a noisy bearing, the
  recorded path of a grazing ray crosses a thin wall it never entered (a
  1 degree error is a metre at 60 m), and carving with it cut the bundled
  `needle` down to 0.5 % IoU.

The contour of that mask at half level (marching squares, `contourpy`)
gives the ring.  Connected components of the mask are the obstacle's
pieces: an obstacle whose points fall apart into two pieces is two.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import contourpy
import numpy as np
import shapely
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

__all__ = ["OutlineSettings", "Outline", "outline"]

F64 = NDArray[np.float64]
_CROSS = ndimage.generate_binary_structure(2, 1)


@dataclass(frozen=True, slots=True)
class OutlineSettings:
    """``cell_m`` raster cell; ``close_m`` gaps in the seen boundary up to twice this are bridged;
    ``reach_m`` unseen cells this close to a return count as obstacle; ``margin_m`` rays stop this
    short of their hit; ``min_area_m2`` pieces smaller than this are dropped (noise); ``open_m``
    spurs thinner than twice this are cut off (a few stray returns in a gap between two obstacles
    otherwise grow a spike that DCE keeps as a vertex); ``min_neighbours`` returns with fewer other
    returns within ``close_m`` are strays and left out."""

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

    def __post_init__(self) -> None:
        for name in ("cell_m", "close_m", "reach_m", "margin_m", "min_area_m2"):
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


def outline(points: F64, origins: F64, settings: OutlineSettings = OutlineSettings()) -> Outline:
    """Outline of the obstacle the returns ``points`` (n, 2), seen from ``origins`` (n, 2), belong to."""
    s = settings
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    org = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 3:
        return Outline((), np.full(len(pts), -1, dtype=np.int64))
    c = s.cell_m
    k_close = max(1, int(round(s.close_m / c)))
    # The unseen fill reaches reach_m from the returns: the raster must hold all of it, or a one-sided
    # view's fill runs into the edge and its contour comes back open (it then traced the free side).
    pad = max((2 * k_close + 2) * c, s.reach_m + 3 * c)
    lo = pts.min(axis=0) - pad
    hi = pts.max(axis=0) + pad
    nx, ny = (np.ceil((hi - lo) / c).astype(np.int64) + 1).tolist()
    if nx * ny > s.max_cells:
        # A scattered cloud (a bad association, or a wall kilometres long): coarser cells, same logic.
        scale = float(np.sqrt(nx * ny / s.max_cells))
        return outline(pts, org, replace(s, cell_m=c * scale))
    ij = np.floor((pts - lo) / c).astype(np.int64)
    if s.min_neighbours > 0:
        counts = np.asarray(cKDTree(pts).query_ball_point(pts, s.close_m, return_length=True)) - 1
        solid = counts >= s.min_neighbours
    else:
        solid = np.ones(len(pts), dtype=bool)
    solid &= ~_blurring(pts, org, s)
    occ = np.bincount(ij[solid, 1] * nx + ij[solid, 0], minlength=ny * nx).reshape(ny, nx).astype(np.int32)
    free = _free_counts(pts, org, lo, c, (ny, nx), s.margin_m)

    occb = occ > 0
    freeb = ndimage.binary_dilation(free > occ, _CROSS) & ~occb
    closed = ndimage.binary_erosion(ndimage.binary_fill_holes(ndimage.binary_dilation(occb, _CROSS, k_close)),
                                    _CROSS, k_close)
    near = ndimage.distance_transform_edt(~occb) <= s.reach_m / c
    # Free space carves only the unseen fill: a region the seen boundary closes is kept whole, because a
    # ray's recorded path (noisy bearing) can graze through a thin wall it never entered.
    mask = closed | (near & ~freeb) | occb
    k_open = max(1, int(round(s.open_m / c)))
    mask = ndimage.binary_fill_holes(ndimage.binary_opening(mask, _CROSS, k_open))

    lab, n = ndimage.label(mask)
    if n == 0:
        return Outline((), np.full(len(pts), -1, dtype=np.int64))
    xs = lo[0] + c * (np.arange(nx) + 0.5)
    ys = lo[1] + c * (np.arange(ny) + 0.5)
    rings: list[F64] = []
    piece_of_label = np.full(n + 1, -1, dtype=np.int64)
    areas = ndimage.sum_labels(mask, lab, np.arange(1, n + 1)) * c * c
    for k in np.flatnonzero(areas >= s.min_area_m2) + 1:
        # A ring of zeros round the field: every contour of the piece is closed.
        z = np.pad((lab == k).astype(np.float64), 1)
        gen = contourpy.contour_generator(x=np.concatenate([[xs[0] - c], xs, [xs[-1] + c]]),
                                          y=np.concatenate([[ys[0] - c], ys, [ys[-1] + c]]), z=z)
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
    free = np.zeros(shape, dtype=np.int64)
    d = pts - org
    length = np.hypot(d[:, 0], d[:, 1])
    ok = length > margin
    if not ok.any():
        return free
    d, length, o = d[ok], length[ok], org[ok]
    u = d / length[:, None]
    # Only the part of each ray inside the raster matters: start where it enters the box.
    hi = lo + c * np.array([nx, ny])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = np.where(u != 0, (lo - o) / u, -np.inf)
        t2 = np.where(u != 0, (hi - o) / u, np.inf)
    t_in = np.clip(np.max(np.minimum(t1, t2), axis=1), 0.0, None)
    t_out = length - margin
    span = t_out - t_in
    keep = span > 0
    if not keep.any():
        return free
    u, o, t_in, span = u[keep], o[keep], t_in[keep], span[keep]
    step = 0.7 * c
    counts = np.ceil(span / step).astype(np.int64)
    # In cell units every ray's samples start where it enters and advance a fixed step along it:
    # x = x0[ray] + k dx[ray], k the sample's index on its ray.  One pass over the samples per
    # axis (this held 2-D temporaries of every sample before, 4x slower; a refit's largest part).
    inv = 1.0 / c
    x0 = (o[:, 0] + u[:, 0] * t_in - lo[0]) * inv
    y0 = (o[:, 1] + u[:, 1] * t_in - lo[1]) * inv
    dx, dy = u[:, 0] * (step * inv), u[:, 1] * (step * inv)
    ray = np.repeat(np.arange(len(span)), counts)
    k = np.arange(len(ray), dtype=np.float64)
    k -= np.repeat((np.cumsum(counts) - counts).astype(np.float64), counts)
    fx = x0[ray] + k * dx[ray]
    fy = y0[ray] + k * dy[ray]
    ix, iy = fx.astype(np.int64), fy.astype(np.int64)  # truncation is floor where fx, fy >= 0
    inb = (fx >= 0) & (ix < nx) & (fy >= 0) & (iy < ny)
    return np.bincount((iy * nx + ix)[inb], minlength=ny * nx).reshape(shape)
