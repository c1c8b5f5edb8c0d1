"""Where a vehicle's rays have been: ray samples counted per cell on one fixed lattice (a pure module).

An obstacle's outline is carved by the space its rays crossed
(`gcs.mapping.outline`), and a track's own rays are only those that hit
it.  A search pass sees a face and fills what it hides; the pass on the
next lane, and every ray that found nothing (a max-range reading: free
space), may have crossed that fill from the other side.  In the demo's
search flights 94 % of the rays hit nothing, and filled space past the
obstacles' unseen far sides was most of the maps' error (the pond's, the
barn's, the silo's and the copse's: 900-3300 m2 each).

So each vehicle keeps every ray it ever sent in one count grid (a byte a
cell, saturating), in tiles of ``TILE`` x ``TILE`` cells on the lattice of
multiples of ``cell`` (the outline's cell), and an outline reads the
window under its raster instead of sampling its own rays again.  Rays are
sampled as the outline samples them (`gcs.mapping.rays.samples`,
every 0.7 cell), so a window over a track's own rays holds the counts its
own sampling would.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

# The outline's own sampler: a window over a track's own rays holds what sampling them there counts.
from gcs.mapping.rays import SAMPLE_STEP, samples, segments

__all__ = ["TILE", "CoarseCounts", "FreeSpace", "RayCounts", "ShiftedFreeSpace", "counts_at"]

F64 = NDArray[np.float64]
TILE = 128  # cells a side: 64 m at 0.5 m
# Counts saturate at a byte's 255: an outline compares them with the returns in the cell, and a cell
# crossed 255 times is free unless 255 returns fell in it too (4 bytes a cell was 1.6 GB a vehicle
# over a 10 x 10 km search).
SATURATE = 255
MAX_PENDING = 100_000  # rays held back before they are counted anyway (memory: 3.2 MB)
# Ray length counted in one pass: its samples' temporaries take about 80 bytes a sample, a sample every
# 0.35 m at 0.5 m cells (a vehicle's first 100,000 rays in one pass held 320 MB; 250 km of rays, ~60 MB).
MAX_COUNT_M = 250_000.0
MAX_TILE_TABLE = 1 << 16  # tiles in a batch's span numbered by a lookup table (a 16 km square)
MAX_DENSE_CELLS = 1 << 22  # a batch's raster counted whole (32 MB of counts; about 960 m square at 0.5 m)
MAX_RAY_M = 1000.0  # longer than any range sensor's reach (OBSTACLE_DISTANCE's cm in uint16: 655 m): a glitch


class RayCounts(Protocol):
    """What an outline reads: ray samples per cell of the ``cell`` lattice, a window at a time."""

    cell: float

    def window(self, lo: F64, shape: tuple[int, int]) -> NDArray[np.int64]: ...


class FreeSpace:
    """Ray samples per cell of the lattice ``cell`` x (i, j), summed over every `add`."""

    def __init__(self, cell: float = 0.5) -> None:
        if not (np.isfinite(cell) and cell > 0):
            raise ValueError(f"FreeSpace cell must be finite and > 0, got {cell!r}")
        self.cell = float(cell)
        self._tiles: dict[tuple[int, int], NDArray[np.uint8]] = {}
        self._rays = 0
        # Rays wait here until a window is read: a waypoint that refits nothing then costs nothing,
        # and one batch of many rays samples cheaper per ray than a scan's worth at a time.
        self._pending: list[tuple[F64, F64, F64]] = []  # (starts, unit directions, lengths)
        self._pending_n = 0
        # Per tile, when the set of its cells any ray crossed last grew (`marks`).
        self._marks: dict[tuple[int, int], int] = {}
        self._mark = 0

    def add(self, starts: F64, ends: F64, margin: float = 0.0) -> None:
        """Count the segments ``starts`` -> ``ends`` (n, 2) in metres, stopped ``margin`` short (a hit's
        ray, as the outline stops it); non-finite ones and those no longer than ``margin`` are skipped."""
        s = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        e = np.asarray(ends, dtype=np.float64).reshape(-1, 2)
        if len(s) != len(e):
            raise ValueError(f"FreeSpace.add: {len(s)} starts, {len(e)} ends")
        o, u, t1 = segments(s, e, margin)  # new arrays: the caller's may change after
        self._pending.append((o, u, t1))
        self._pending_n += len(o)
        if self._pending_n >= MAX_PENDING:
            self._flush()

    @property
    def rays(self) -> int:
        """Rays counted (skipped ones not)."""
        self._flush()
        return self._rays

    def _flush(self) -> None:
        if not self._pending:
            return
        s, u, t1 = (np.concatenate(col) for col in zip(*self._pending))
        self._pending, self._pending_n = [], 0
        # In passes of at most MAX_COUNT_M of rays: the counts are sums (saturating at 255 all the same),
        # so the passes add up to what one would count.
        run = np.cumsum(np.minimum(t1, MAX_RAY_M))
        cuts = np.searchsorted(run, np.arange(MAX_COUNT_M, run[-1] if len(run) else 0.0, MAX_COUNT_M)).tolist()
        for a, b in itertools.pairwise([0, *cuts, len(t1)]):
            if b > a:
                self._count(s[a:b], u[a:b], t1[a:b])

    def _count(self, s: F64, u: F64, t1: F64) -> None:
        ok = t1 <= MAX_RAY_M
        if not ok.any():
            return
        s, u, t1 = s[ok], u[ok], t1[ok]
        e = s + u * t1[:, None]
        c = self.cell
        # The batch's raster, widened to whole tiles: samples sit at whole steps from each ray's start
        # wherever a raster cuts it (`samples`), so the wider raster counts the same ones.
        # A cell of margin past the last (as before the widening): a sample an ulp under a tile's edge can
        # compute to the next cell, and the raster must hold it.
        lo_cell = np.floor(np.minimum(s.min(axis=0), e.min(axis=0)) / c).astype(np.int64) - 1
        hi_cell = np.floor(np.maximum(s.max(axis=0), e.max(axis=0)) / c).astype(np.int64) + 2
        i0 = lo_cell // TILE * TILE
        i1 = -(-hi_cell // TILE) * TILE
        nx, ny = (i1 - i0).tolist()
        self._rays += len(s)
        # Dense where the samples fill the raster: two short rays a kilometre apart would bincount and
        # scan 4 M cells for a hundred samples (8.9 ms a flush against 0.5).
        n_samples = float(np.sum(t1)) / (SAMPLE_STEP * c)
        if nx * ny <= min(MAX_DENSE_CELLS, 8.0 * n_samples + 4 * TILE * TILE):
            _, flat = samples(s, u, t1, i0 * c, c, (ny, nx))
            if len(flat):
                # One bincount over the samples, then the raster cut into its tiles: the samples'
                # own tile and cell numbers (five integer passes over tens of millions in a search
                # flight's batch) were a quarter of a demo replay.
                grid = np.bincount(flat, minlength=ny * nx).reshape(ny // TILE, TILE, nx // TILE, TILE)
                tiles = grid.transpose(0, 2, 1, 3)  # (tile row, tile column, row, column): views
                # tile by tile in (x, y) order, as the per-sample path numbers them: the same marks
                for tx, ty in zip(*np.nonzero(grid.any(axis=(1, 3)).T), strict=True):
                    self._merge((int(i0[0]) // TILE + int(tx), int(i0[1]) // TILE + int(ty)), tiles[ty, tx])
            return
        self._count_sparse(s, u, t1, i0, nx, ny)

    def _count_sparse(self, s: F64, u: F64, t1: F64, i0: NDArray[np.int64], nx: int, ny: int) -> None:
        """`_count` for a batch spread too wide for one raster (a position glitch kilometres off):
        each sample's tile and cell numbered, the tiles it holds counted one by one."""
        _, flat = samples(s, u, t1, i0 * self.cell, self.cell, (ny, nx))
        if not len(flat):
            return
        ix = flat % nx + i0[0]
        iy = flat // nx + i0[1]
        tx, ty = ix // TILE, iy // TILE
        # Tiles numbered within the batch's span: a table as big as the span is cheaper than sorting the
        # samples (np.unique was half the cost), but rays kilometres apart take the sort.
        tx0, ty0 = int(tx.min()), int(ty.min())
        span = int(ty.max()) - ty0 + 1
        key = (tx - tx0) * span + (ty - ty0)
        if (int(tx.max()) - tx0 + 1) * span <= MAX_TILE_TABLE:
            present = np.flatnonzero(np.bincount(key))
            which = np.empty(int(present[-1]) + 1, dtype=np.int64)
            which[present] = np.arange(len(present))
        else:
            present, inverse = np.unique(key, return_inverse=True)
            which = None
        local = (iy - ty * TILE) * TILE + (ix - tx * TILE)
        slot = which[key] if which is not None else inverse
        counts = np.bincount(slot * (TILE * TILE) + local, minlength=len(present) * TILE * TILE)
        counts = counts.reshape(len(present), TILE, TILE)
        for k, p in enumerate(present.tolist()):
            self._merge((tx0 + p // span, ty0 + p % span), counts[k])

    def _merge(self, tile: tuple[int, int], counts: NDArray[np.int64]) -> None:
        got = self._tiles.get(tile)
        if got is None or bool(np.any(counts[got == 0])):
            self._mark += 1
            self._marks[tile] = self._mark
        total = counts if got is None else counts + got
        self._tiles[tile] = np.minimum(total, SATURATE).astype(np.uint8)

    def window(self, lo: F64, shape: tuple[int, int]) -> NDArray[np.int64]:
        """The counts of the ``shape`` (rows, columns) cells whose corner nearest the origin is ``lo``,
        which must lie on the lattice (a multiple of ``cell`` each way)."""
        self._flush()
        c = self.cell
        j = np.asarray(lo, dtype=np.float64) / c
        i0 = np.round(j).astype(np.int64)
        if not np.allclose(j, i0, rtol=0.0, atol=1e-6):
            raise ValueError(f"window corner {lo} is not on the {c} m lattice")
        ny, nx = shape
        out = np.zeros((ny, nx), dtype=np.int64)
        x0, y0 = int(i0[0]), int(i0[1])
        for tx in range(x0 // TILE, (x0 + nx - 1) // TILE + 1):
            for ty in range(y0 // TILE, (y0 + ny - 1) // TILE + 1):
                tile = self._tiles.get((tx, ty))
                if tile is None:
                    continue
                ax, ay = max(x0, tx * TILE), max(y0, ty * TILE)
                bx, by = min(x0 + nx, (tx + 1) * TILE), min(y0 + ny, (ty + 1) * TILE)
                out[ay - y0:by - y0, ax - x0:bx - x0] += tile[ay - ty * TILE:by - ty * TILE,
                                                            ax - tx * TILE:bx - tx * TILE]
        return out

    def marks(self, lo: F64, hi: F64) -> tuple[tuple[int, int, int], ...]:
        """(tile x, tile y, mark) of every tile over ``lo``..``hi`` (m) that rays crossed: the mark
        changes whenever a ray crosses a cell of the tile none had, so equal marks mean the same
        crossed cells there (what `gcs.mapping.holes` reads, and may reuse)."""
        self._flush()
        t0 = np.floor(np.asarray(lo, dtype=np.float64) / (self.cell * TILE)).astype(np.int64)
        t1 = np.floor(np.asarray(hi, dtype=np.float64) / (self.cell * TILE)).astype(np.int64)
        return tuple((tx, ty, self._marks[tx, ty]) for tx in range(int(t0[0]), int(t1[0]) + 1)
                     for ty in range(int(t0[1]), int(t1[1]) + 1) if (tx, ty) in self._marks)

    def shifted(self, offset: F64) -> FreeSpace | ShiftedFreeSpace:
        """These counts moved by ``offset`` (m), to the nearest whole cell: a vehicle's rays moved with its
        returns when the global map aligns vehicles' views (`gcs.mapping.global_map`)."""
        cells = np.round(np.asarray(offset, dtype=np.float64) / self.cell).astype(np.int64)
        return self if not cells.any() else ShiftedFreeSpace(self, cells)

    @property
    def cells(self) -> int:
        """Cells held (memory: one byte each, 16 KiB a tile: a vehicle that swept 1 km2 holds about 4 MB)."""
        self._flush()
        return len(self._tiles) * TILE * TILE


class ShiftedFreeSpace:
    """A `FreeSpace` read as if moved by whole ``cells`` (i, j): what `FreeSpace.shifted` returns."""

    def __init__(self, base: FreeSpace, cells: NDArray[np.int64]) -> None:
        self.base, self.cell, self._cells = base, base.cell, cells

    def window(self, lo: F64, shape: tuple[int, int]) -> NDArray[np.int64]:
        return self.base.window(np.asarray(lo, dtype=np.float64) - self._cells * self.cell, shape)


class CoarseCounts:
    """A count grid read on a lattice ``k`` times coarser: each cell the k x k cells under it summed,
    over k (rounded up).

    What an outline too large for its cell reads (`gcs.mapping.outline.outline`'s coarse path). The
    samples are a fine cell's 0.7 apart along each ray: summed, a ray crossing a coarse cell counts
    about k times what the outline's own sampling on that cell would, and outweighed the returns
    the cell holds (a 10 km wall read at k = 8 fell into 65 pieces); over k, it counts as often, and
    a ray that crossed the cell at all still counts.  The fine window would be as large as the
    raster the outline could not afford, so it is read in bands of at most ``band_cells`` fine cells."""

    def __init__(self, base: RayCounts, k: int, band_cells: int = 1 << 22) -> None:
        if k < 1:
            raise ValueError(f"CoarseCounts: k must be >= 1, got {k}")
        self.base, self.k, self.cell = base, int(k), base.cell * k
        self._band = max(1, band_cells)

    def window(self, lo: F64, shape: tuple[int, int]) -> NDArray[np.int64]:
        ny, nx = shape
        k = self.k
        out = np.zeros((ny, nx), dtype=np.int64)
        rows = max(1, self._band // max(nx * k * k, 1))
        for r0 in range(0, ny, rows):
            r1 = min(ny, r0 + rows)
            at = np.asarray(lo, dtype=np.float64) + (0.0, r0 * self.cell)
            fine = self.base.window(at, ((r1 - r0) * k, nx * k))
            out[r0:r1] = -(-fine.reshape(r1 - r0, k, nx, k).sum(axis=(1, 3)) // k)
        return out


def counts_at(grids: Sequence[RayCounts], pts: F64) -> NDArray[np.int64]:
    """The ray samples in the cell of each of ``pts`` (n, 2), summed over ``grids`` (one lattice),
    read a `TILE`-cell square at a time: the cells under a group of returns kilometres long, not
    their bounding box (3 GB for a 10 km diagonal wall)."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(len(p), dtype=np.int64)
    if not grids or not len(p):
        return out
    c = grids[0].cell
    ij = np.floor(p / c).astype(np.int64)
    tiles, which = np.unique(ij // TILE, axis=0, return_inverse=True)
    order = np.argsort(which.ravel(), kind="stable")  # the points of each tile together, tile by tile
    for (tx, ty), sel in zip(tiles.tolist(), np.split(order, np.cumsum(np.bincount(which.ravel()))[:-1]),
                             strict=True):
        lo = np.array([tx, ty], dtype=np.float64) * TILE * c
        window = sum(g.window(lo, (TILE, TILE)) for g in grids)
        local = ij[sel] - (tx * TILE, ty * TILE)
        out[sel] = window[local[:, 1], local[:, 0]]
    return out
