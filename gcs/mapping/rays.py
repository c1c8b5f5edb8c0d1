"""Range-sensor rays on a raster: their segments, their samples, and how far round they saw (pure).

One sampler serves every raster that counts rays (an outline's own,
`gcs.mapping.outline`; a vehicle's ray grid, `gcs.mapping.free_space`): its
samples sit at whole steps from each ray's start, wherever a raster cuts
it, so two rasters of different bounds on one lattice count the same
samples.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["SAMPLE_STEP", "samples", "segments", "surround"]

F64 = NDArray[np.float64]
SAMPLE_STEP = 0.7  # cells between a ray's samples (`samples`): every cell it crosses gets one or two


def segments(org: F64, end: F64, margin: float) -> tuple[F64, F64, F64]:
    """The segments ``org`` -> ``end`` stopped ``margin`` short, as (start, unit direction, length),
    without the ones no longer than ``margin`` or not finite."""
    d = end - org
    length = np.hypot(d[:, 0], d[:, 1])
    ok = (length > margin) & np.isfinite(length) & np.isfinite(org).all(axis=1)
    return org[ok], d[ok] / length[ok, None], length[ok] - margin


def surround(pts: F64, org: F64, sectors: int = 16) -> float:
    """How much of the way round the sensors saw the returns from: the fraction of ``sectors``
    equal bearings from the returns' centre that hold a sensor position of at least 1 % of them
    (1 for an orbit, about 0.6 for half of one, under 0.5 for a pass along one side)."""
    if not len(pts):
        return 0.0
    d = org - pts.mean(axis=0)
    k = np.floor((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * sectors).astype(np.int64) % sectors
    held = np.bincount(k, minlength=sectors) >= max(1.0, 0.01 * len(pts))
    return float(held.mean())


def samples(o: F64, u: F64, t1: F64, lo: F64, c: float,
             shape: tuple[int, int]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Points every 0.7 cell along the segments o + u t, 0 <= t <= t1, inside the raster, in order
    along each segment: (run, cell), ``run`` numbering the segments that cross the raster in their
    order, ``cell`` the flat index (row * columns + column) each point falls in."""
    ny, nx = shape
    empty = np.zeros(0, dtype=np.intp)
    # Only the part of each segment inside the raster matters: from where it enters to where it leaves.
    hi = lo + c * np.array([nx, ny])
    with np.errstate(divide="ignore", invalid="ignore"):
        e1 = np.where(u != 0, (lo - o) / u, -np.inf)
        e2 = np.where(u != 0, (hi - o) / u, np.inf)
    step = SAMPLE_STEP * c
    # Samples sit at whole steps from each segment's start, wherever the raster cuts it: a raster
    # of other bounds (a vehicle's ray grid, `gcs.mapping.free_space`) then counts the same samples.
    t_in = np.ceil(np.maximum(np.max(np.minimum(e1, e2), axis=1), 0.0) / step - 1e-9) * step  # not 57.0000001 -> 58
    span = np.minimum(t1, np.min(np.maximum(e1, e2), axis=1)) - t_in
    keep = span > 0
    if not keep.any():
        return empty, empty
    u, o, t_in, span = u[keep], o[keep], t_in[keep], span[keep]
    counts = np.ceil(span / step).astype(np.int64)
    # In cell units every ray's samples start where it enters and advance a fixed step along it:
    # x = x0[ray] + k dx[ray], k the sample's index on its ray.  One pass over the samples per
    # axis (this held 2-D temporaries of every sample before, 4x slower; a refit's largest part).
    inv = 1.0 / c
    x0 = (o[:, 0] + u[:, 0] * t_in - lo[0]) * inv
    y0 = (o[:, 1] + u[:, 1] * t_in - lo[1]) * inv
    dx, dy = u[:, 0] * (step * inv), u[:, 1] * (step * inv)
    # Each ray's values are repeated over its samples (np.repeat: 5x cheaper than gathering them by
    # the samples' ray numbers), and the products made in place: on the 113k samples of a barn's
    # outline each temporary is a megabyte, and fresh ones were most of this function's time.
    ray = np.repeat(np.arange(len(span)), counts)
    k = np.arange(len(ray), dtype=np.float64)
    k -= np.repeat((np.cumsum(counts) - counts).astype(np.float64), counts)
    fx = np.repeat(dx, counts)
    fx *= k
    fx += np.repeat(x0, counts)
    fy = np.repeat(dy, counts)
    fy *= k
    fy += np.repeat(y0, counts)
    inb = (fx >= 0) & (fy >= 0)
    np.trunc(fx, out=fx)  # the column and row: truncation is floor where fx, fy >= 0
    np.trunc(fy, out=fy)
    inb &= (fx < nx) & (fy < ny)
    fy *= nx  # the flat index, exact in floats (whole numbers far below 2^53), converted once
    fy += fx
    cell = fy.astype(np.intp)
    if inb.all():  # the usual case: the samples start and end inside the raster
        return ray, cell
    return ray[inb], cell[inb]
