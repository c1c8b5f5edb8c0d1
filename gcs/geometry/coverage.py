"""Sensor-circle coverage: the Kershner hexagonal lattice, and an exact hole check.

The thinnest covering of the plane by circles of radius R puts their
centres on a hexagonal lattice whose Voronoi cells are regular hexagons
of circumradius R (Kershner 1939): density 2*pi/sqrt(27) = 1.2092, about
A / (2.598 R^2) circles for a large area A.  Orientation here: columns of
circles along y, columns 1.5 R apart, rows sqrt(3) R apart, odd columns
shifted by sqrt(3) R / 2; the cells are "flat-topped" hexagons (vertices
at 0, 60, ..., 300 degrees).  Each column of circles covers a strip of
half-width exactly R/2 on its own (two circles sqrt(3) R apart meet at
+-R/2 from their axis), which is where the column counts below come from.

Everything takes and returns numpy arrays (points as (n, 2)), with
shapely 2's batch functions for the polygon work; no I/O.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import QhullError, Voronoi, cKDTree

__all__ = [
    "HEX_AREA_FACTOR",
    "KERSHNER_DENSITY",
    "kershner_counts",
    "kershner_rectangle",
    "hex_cells",
    "hex_cover",
    "coverage_gap",
    "is_covered",
    "kershner_count_asymptotic",
]

F64 = NDArray[np.float64]

SQRT3: Final = math.sqrt(3.0)
HEX_AREA_FACTOR: Final = 1.5 * SQRT3  # area of a regular hexagon of circumradius 1: 3*sqrt(3)/2 = 2.598...
KERSHNER_DENSITY: Final = 2.0 * math.pi / math.sqrt(27.0)  # 1.2092: pi R^2 / (2.598 R^2)
_MAX_GRID: Final = 1_000_000  # interior sample cap for coverage_gap (the exact candidates need no grid)


def kershner_count_asymptotic(area_m2: float, radius: float) -> float:
    """Kershner's asymptotic circle count A / (3*sqrt(3)/2 R^2) = A / (2.598 R^2)."""
    return area_m2 / (HEX_AREA_FACTOR * radius * radius)


def kershner_counts(width: float, height: float, radius: float) -> tuple[int, int, int]:
    """(columns, circles per even column, circles per odd column) for a width x height rectangle.

    DESIGN.md "Kershner lattice" (seed eqs. 3-5, corrected):

    * columns at x_j = R/2 + 1.5 R j; q = W / (1.5 R); m = floor(q) + 1 if
      frac(q) <= 2/3 else floor(q) + 2.  (The last column's solid strip must
      reach W: R/2 + 1.5 R (m-1) + R/2 >= W.)
    * p = H / (sqrt(3) R).  Even columns (j = 0, 2, ...) at
      y = sqrt(3) R / 2 + k sqrt(3) R: ceil(p) circles.  Odd columns at
      y = k sqrt(3) R: floor(p) + 1 if frac(p) <= 1/2 else floor(p) + 2 (an
      integer p gives p + 1).  The seed used one row count for all columns,
      which leaves strips uncovered at the top of the shifted columns.
    """
    if not (width > 0.0 and height > 0.0 and radius > 0.0):
        raise ValueError(f"width, height and radius must be > 0 (got {width}, {height}, {radius})")
    # The thresholds are exact ties (frac(q) = 2/3 puts the last column's strip
    # exactly on the edge), and W / (1.5 R) rounds: 25 / 1.5 gives frac
    # 0.666...668 and a needless column.  Values within a few ulps of a tie
    # are taken as the tie; the coverage then misses by ~1e-13 W at most.
    q = width / (1.5 * radius)
    tq = 1e-13 * max(1.0, q)
    fq = q - math.floor(q + tq)  # in [-tq, 1)
    m = math.floor(q + tq) + (1 if fq <= 2.0 / 3.0 + tq else 2)
    p = height / (SQRT3 * radius)
    tp = 1e-13 * max(1.0, p)
    fp = p - math.floor(p + tp)
    n_even = math.ceil(p - tp)
    n_odd = math.floor(p + tp) + (1 if fp <= 0.5 + tp else 2)
    return int(m), int(n_even), int(n_odd)


def kershner_rectangle(
    width: float, height: float, radius: float, origin: tuple[float, float] = (0.0, 0.0)
) -> F64:
    """Circle centres (n, 2) of the Kershner lattice covering [ox, ox+W] x [oy, oy+H].

    Ordered column by column (left to right), bottom to top in each column.
    """
    m, n_even, n_odd = kershner_counts(width, height, radius)
    ox, oy = float(origin[0]), float(origin[1])
    r = float(radius)
    col = np.arange(m)
    x = ox + 0.5 * r + 1.5 * r * col
    rows = np.where(col % 2 == 0, n_even, n_odd)
    cx = np.repeat(x, rows)
    ci = np.repeat(col, rows)
    k = np.arange(len(cx)) - np.repeat(np.cumsum(rows) - rows, rows)
    cy = oy + SQRT3 * r * k + np.where(ci % 2 == 0, 0.5 * SQRT3 * r, 0.0)
    return np.column_stack([cx, cy])


def hex_cells(centres: ArrayLike, radius: float) -> NDArray[np.object_]:
    """The lattice's cells: flat-topped regular hexagons of circumradius R, as shapely Polygons (one call)."""
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    ang = np.arange(7) * (np.pi / 3.0)  # closed ring
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    ring[6] = ring[0]
    return shapely.polygons(c[:, None, :] + radius * ring[None, :, :])


def hex_cover(area: shapely.Polygon | shapely.MultiPolygon, radius: float) -> F64:
    """Centres (n, 2) of the lattice points whose hexagonal cell meets the area's interior.

    The lattice is the Kershner lattice of the area's bounding box,
    anchored at its lower-left corner: every cell meeting the area is among
    those (they tile the box), so nothing outside it needs considering.
    Cells that only touch the area (a shared edge or vertex) are dropped:
    they cover none of it.  Holes and MultiPolygons are handled by shapely.
    """
    if shapely.get_type_id(area) not in (3, 6):  # Polygon, MultiPolygon
        raise TypeError(f"area must be a shapely Polygon or MultiPolygon, got {area.geom_type}")
    if area.is_empty or area.area <= 0.0:
        return np.empty((0, 2))
    minx, miny, maxx, maxy = area.bounds
    cand = kershner_rectangle(maxx - minx, maxy - miny, radius, origin=(minx, miny))
    cells = hex_cells(cand, radius)
    shapely.prepare(area)
    hit = shapely.intersects(area, cells)
    hit[hit] = ~shapely.touches(area, cells[hit])
    return cand[hit]


def _voronoi_candidates(area: shapely.Geometry, centres: F64, boundary: shapely.Geometry) -> F64:
    """Voronoi vertices in the area, and where Voronoi edges cross the area's boundary.

    The distance to the nearest centre is, inside one Voronoi cell, the
    distance to one point: convex.  So over the area it peaks at a Voronoi
    vertex inside the area, or on the boundary; along a boundary edge it
    peaks at the edge's ends or where the edge leaves a cell, i.e. crosses a
    Voronoi edge.  These points (plus the polygon vertices) make the maximum
    exact, not sampled.
    """
    try:
        vor = Voronoi(centres)
    except (QhullError, ValueError):  # fewer than 3 centres, or all collinear: sampling alone
        return np.empty((0, 2))
    verts = vor.vertices
    inside = verts[shapely.intersects_xy(area, verts[:, 0], verts[:, 1])] if len(verts) else np.empty((0, 2))
    rv = np.asarray(vor.ridge_vertices, dtype=np.intp).reshape(-1, 2)
    rp = np.asarray(vor.ridge_points, dtype=np.intp).reshape(-1, 2)
    a = np.where(rv[:, :1] >= 0, verts[np.maximum(rv[:, 0], 0)], 0.0)
    b = np.where(rv[:, 1:] >= 0, verts[np.maximum(rv[:, 1], 0)], 0.0)
    open_ = (rv < 0).any(axis=1)
    if open_.any():
        # An unbounded ridge: from its finite vertex along the outward normal of
        # the hull edge between its two sites (as scipy's voronoi_plot_2d does),
        # far enough to leave the area.
        finite = np.where(rv[open_, 0] >= 0, rv[open_, 0], rv[open_, 1])
        p0, p1 = centres[rp[open_, 0]], centres[rp[open_, 1]]
        t = p1 - p0
        nrm = np.column_stack([-t[:, 1], t[:, 0]]) / np.hypot(t[:, 0], t[:, 1])[:, None]
        mid = 0.5 * (p0 + p1)
        sgn = np.sign(np.einsum("ij,ij->i", mid - centres.mean(axis=0), nrm))
        lo = np.minimum(np.min(centres, axis=0), area.bounds[:2])
        hi = np.maximum(np.max(centres, axis=0), area.bounds[2:])
        far = 4.0 * float(np.hypot(*(hi - lo))) + 1.0
        a[open_] = verts[finite]
        b[open_] = verts[finite] + (sgn * far)[:, None] * nrm
    ridges = shapely.linestrings(np.stack([a, b], axis=1))
    cross = shapely.get_coordinates(shapely.intersection(ridges, boundary))
    return np.concatenate([inside, cross])


def coverage_gap(
    area: shapely.Polygon | shapely.MultiPolygon,
    centres: ArrayLike,
    radius: float,
    resolution: float | None = None,
) -> float:
    """Largest distance from a point of the area to its nearest centre, minus R (<= 0: covered).

    Candidate points: the Voronoi vertices of the centres that lie in the
    area and the crossings of Voronoi edges with the boundary (where the
    maximum must be, see `_voronoi_candidates`), the boundary sampled every
    `resolution` (polygon vertices included), and an interior grid of that
    spacing (capped at about 1e6 points) as an independent net.  Distances
    come from a cKDTree over all centres, inside the area or not.  Default
    resolution R / 10.
    """
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    if area.is_empty:
        return -float(radius)
    if len(c) == 0:
        return math.inf
    res = float(resolution) if resolution else radius / 10.0
    shapely.prepare(area)
    boundary = area.boundary
    pts = [shapely.get_coordinates(shapely.segmentize(boundary, res))]
    minx, miny, maxx, maxy = area.bounds
    g = max(res, math.sqrt((maxx - minx) * (maxy - miny) / _MAX_GRID))
    gx, gy = np.meshgrid(np.arange(minx + 0.5 * g, maxx, g), np.arange(miny + 0.5 * g, maxy, g))
    gx, gy = gx.ravel(), gy.ravel()
    keep = shapely.contains_xy(area, gx, gy)
    pts.append(np.column_stack([gx[keep], gy[keep]]))
    pts.append(_voronoi_candidates(area, c, boundary))
    allp = np.concatenate(pts)
    dist, _ = cKDTree(c).query(allp)
    return float(dist.max() - radius)


def is_covered(
    area: shapely.Polygon | shapely.MultiPolygon,
    centres: ArrayLike,
    radius: float,
    tol: float = 1e-9,
    resolution: float | None = None,
) -> bool:
    """True when every point of the area is within R (+ tol) of a centre."""
    return coverage_gap(area, centres, radius, resolution) <= tol
