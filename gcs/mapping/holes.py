"""Obstacles that border one enclosed unexplored region: parts of one obstacle (a pure module).

A search pass sees an obstacle's faces from its lanes.  A large obstacle
(the `default` world's 150 m kidney, with lanes 100 m apart) is seen in
fragments far apart, each a crescent of returns, and each fitted as an
obstacle of its own: no fill reaches 50-100 m across to join them.  Yet the
vehicles' rays have been all round it: its inside is the one place they
never went.  Where the space every vehicle's rays crossed (their
`gcs.mapping.free_space` grids, together) encloses a region no ray entered,
the obstacles whose returns border that region are faces of what fills it.

The region is found on a coarse raster (``cell_m``) of the free space round
the obstacles (``margin_m`` past their returns): the cells no ray sample
fell in, in 4-connected components (a ray's samples are 8-connected: a
diagonal ray must not let the unexplored cells either side of it touch);
a component that reaches the raster's edge is not enclosed.  A return
belongs to the region its ray would have gone on into, ``probe_m`` past the
hit (the rays stop a metre short of their hits, so the hit's own cell may
hold free samples of its neighbours).  Obstacles sharing a region are
linked; whether they are then one obstacle or several is the group refit's
outline's decision (`gcs.mapping.global_map`).  An obstacle seen from all
round is whole: it looks for no region.
"""

from __future__ import annotations

import hashlib
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Protocol

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy import ndimage

from gcs.mapping.association import components
from gcs.mapping.free_space import RayCounts
from gcs.mapping.rays import surround

__all__ = ["Hole", "HoleSettings", "MarkedCounts", "enclosed_holes"]

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class HoleSettings:
    """``cell_m`` the raster's cell (a multiple of the grids' cell); ``margin_m`` how far past the
    returns the raster reaches (a region reaching further is not enclosed); ``probe_m`` how far past
    its hit a return's ray is followed into the region; ``within`` the share of a region that must lie
    within ``hull_m`` of its obstacles' returns' convex hull (a region reaching far past every face
    that borders it is unexplored space, not what those faces hide); ``min_area_m2`` smaller regions
    are gaps between rays (far from the sensor, a few cells no sample fell in), not an inside;
    ``filled``: a region this much inside its obstacles' fits is theirs already (it would add
    nothing but the chance of bridging a gap no ray entered between two of them: the demo's regions
    are 97-100 % inside where the fits were whole, the kidney seen in fragments 26-27 %);
    ``surround``: an obstacle seen from at least this much of the way round (the outline's measure,
    1 for an orbit) is whole, needs no region and joins none; ``max_cells`` a cluster's raster larger
    than this is built one obstacle's at a time, and one obstacle's larger than this is not built."""

    cell_m: float = 1.0
    margin_m: float = 60.0
    probe_m: float = 1.5
    within: float = 0.75
    hull_m: float = 5.0
    min_area_m2: float = 25.0
    filled: float = 0.9
    surround: float = 0.75
    max_cells: int = 1_000_000


@dataclass(frozen=True, eq=False)
class Hole:
    """An enclosed unexplored region: ``members`` the obstacles bordering it (indices into the inputs),
    ``mask`` its cells (rows y, columns x) of ``cell`` m from the corner ``lo``."""

    members: tuple[int, ...]
    lo: F64
    cell: float
    mask: NDArray[np.bool_]

    @cached_property
    def key(self) -> Hashable:
        """What names the region's cells (not its members, whose indices change between fusions): a fit
        that filled a region is reused for the same region only."""
        digest = hashlib.blake2b(np.packbits(self.mask).tobytes(), digest_size=16).digest()
        return tuple(self.lo.tolist()), self.cell, self.mask.shape, digest

    def share_in(self, area: shapely.Geometry) -> float:
        """The share of the region's cells whose centres lie in ``area``."""
        j, i = np.nonzero(self.mask)
        return float(np.mean(shapely.contains_xy(area, self.lo[0] + self.cell * (i + 0.5),
                                                 self.lo[1] + self.cell * (j + 0.5))))

    def sample(self, xs: F64, ys: F64) -> NDArray[np.bool_]:
        """Whether each point of the grid ``xs`` (columns) x ``ys`` (rows) lies in the region."""
        ny, nx = self.mask.shape
        i = np.floor((np.asarray(xs) - self.lo[0]) / self.cell).astype(np.int64)
        j = np.floor((np.asarray(ys) - self.lo[1]) / self.cell).astype(np.int64)
        ci, cj = (i >= 0) & (i < nx), (j >= 0) & (j < ny)
        got = self.mask[np.ix_(np.clip(j, 0, ny - 1), np.clip(i, 0, nx - 1))]
        return got & cj[:, None] & ci[None, :]


class MarkedCounts(RayCounts, Protocol):
    """Ray counts that say where they changed (`gcs.mapping.free_space.FreeSpace.marks`)."""

    def marks(self, lo: F64, hi: F64) -> Hashable: ...


# (the previous call's, this call's): per obstacle its probes and raster box, per raster its regions
Memo = tuple[Mapping[Hashable, Any], dict[Hashable, Any]]


def enclosed_holes(points: Sequence[F64], origins: Sequence[F64], grids: Sequence[MarkedCounts],
                   settings: HoleSettings = HoleSettings(), *, shapes: Sequence[shapely.Geometry] | None = None,
                   keys: Sequence[Hashable] | None = None, memo: Memo | None = None) -> list[Hole]:
    """The regions enclosed by the rays of ``grids`` that obstacles' returns (``points[k]`` (n, 2),
    seen from ``origins[k]``) border, each with the obstacles that border it; with their fits
    ``shapes``, not those already ``filled`` by them.

    Obstacles whose rasters would overlap share one (a region can be larger than one obstacle's
    margin: the kidney's fragments are 50-100 m apart); a cluster of them past ``max_cells`` is
    looked at one obstacle's raster at a time instead.

    ``keys[k]`` names obstacle k's returns and fit (the same key, the same returns and the same
    ``shapes[k]``) and ``memo`` is (the previous call's, this call's): an obstacle, or a raster
    whose obstacles and rays (``grids``' `marks`) are as they were, is not looked at again; what
    the first holds is reused, and all this call used is stored in the second (what no longer
    applies is dropped).  A live fusion every 10 s then costs a raster only where something moved."""
    s = settings
    if not len(points) or not grids:
        return []
    # Without keys nothing can be known to be the same: a memo of this call only.
    previous, current = memo if memo is not None and keys is not None else ({}, {})
    names: Sequence[Hashable] = keys if keys is not None else range(len(points))
    k = max(1, round(s.cell_m / grids[0].cell))
    c = k * grids[0].cell
    probes: list[F64] = []
    boxes: list[tuple[F64, F64] | None] = []
    for name, p, o in zip(names, points, origins, strict=True):
        got = previous.get(("obstacle", name))
        if got is None:
            got = _raster_of(np.asarray(p, dtype=np.float64).reshape(-1, 2),
                             np.asarray(o, dtype=np.float64).reshape(-1, 2), s)
        current["obstacle", name] = got
        probes.append(got[0])
        boxes.append(got[1])
    holes: list[Hole] = []
    for members in _overlapping(boxes):
        lo = np.floor(np.min([boxes[m][0] for m in members], axis=0) / c) * c  # type: ignore[index]
        hi = np.max([boxes[m][1] for m in members], axis=0)  # type: ignore[index]
        windows = [(lo, hi)] if np.prod(np.ceil((hi - lo) / c)) <= s.max_cells else \
            [(np.floor(boxes[m][0] / c) * c, boxes[m][1]) for m in members]  # type: ignore[index]
        for wlo, whi in windows:
            # The cells `_regions` reads run to whole raster cells past whi (past a tile's edge, where
            # the raster's cell does not divide the tile's 64 m).
            edge = wlo + np.ceil((whi - wlo) / c) * c
            key = (tuple(names[m] for m in members), tuple(wlo.tolist()), tuple(whi.tolist()),
                   tuple(g.marks(wlo, edge) for g in grids))
            found = previous.get(key)
            if found is None:  # stored by position in the cluster: the obstacles' indices change
                where = {m: i for i, m in enumerate(members)}
                found = [(tuple(where[m] for m in h.members), h.lo, h.cell, h.mask)
                         for h in _regions(wlo, whi, c, k, members, points, probes, grids, s, shapes)]
            current[key] = found
            holes.extend(Hole(tuple(members[i] for i in who), lo_, cell, mask) for who, lo_, cell, mask in found)
    return holes


def _regions(lo: F64, hi: F64, c: float, k: int, members: list[int], points: Sequence[F64],
             probes: Sequence[F64], grids: Sequence[MarkedCounts], s: HoleSettings,
             shapes: Sequence[shapely.Geometry] | None) -> list[Hole]:
    """The enclosed regions of the raster from ``lo`` to ``hi`` (cells of ``c`` = ``k`` grid cells)
    that the ``members``' probes fall in."""
    nx, ny = (np.ceil((hi - lo) / c).astype(np.int64)).tolist()
    if nx * ny > s.max_cells:  # one obstacle's own raster too large: a scattered track
        return []
    fine = np.zeros((ny * k, nx * k), dtype=bool)
    for g in grids:
        fine |= g.window(lo, (ny * k, nx * k)) > 0
    free = fine.reshape(ny, k, nx, k).any(axis=(1, 3))
    region, _ = ndimage.label(~free)  # 4-connected (the default structure)
    edge = np.unique(np.concatenate([region[0], region[-1], region[:, 0], region[:, -1]]))
    bordering: dict[int, list[int]] = {}
    for m in members:
        ij = np.floor((probes[m] - lo) / c).astype(np.int64)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        for lab in np.setdiff1d(region[ij[inside, 1], ij[inside, 0]], np.append(edge, 0)).tolist():
            bordering.setdefault(lab, []).append(m)
    boxes_of = ndimage.find_objects(region)
    area = np.bincount(region.ravel()) * (c * c)
    out = []
    for lab, who in bordering.items():
        if area[lab] < s.min_area_m2:
            continue
        sl = boxes_of[lab - 1]
        hole = Hole(tuple(who), lo + c * np.array([sl[1].start, sl[0].start], dtype=np.float64), c,
                    region[sl] == lab)
        hull = shapely.MultiPoint(np.concatenate([points[m] for m in who])).convex_hull.buffer(s.hull_m)
        if hole.share_in(hull) < s.within:
            continue
        if shapes is not None and hole.share_in(shapely.union_all([shapes[m] for m in who])) >= s.filled:
            continue
        out.append(hole)
    return out


def _raster_of(p: F64, o: F64, s: HoleSettings) -> tuple[F64, tuple[F64, F64] | None]:
    """An obstacle's probes, and its raster's extent (None: seen from all round, it needs none)."""
    if not len(p) or surround(p, o) >= s.surround:
        return np.zeros((0, 2)), None
    q = _probe(p, o, s.probe_m)
    return q, ((q.min(axis=0) - s.margin_m, q.max(axis=0) + s.margin_m) if len(q) else None)


def _probe(points: F64, origins: F64, probe: float) -> F64:
    """Each return moved ``probe`` m on along its ray (into what it hit)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    d = p - np.asarray(origins, dtype=np.float64).reshape(-1, 2)
    n = np.hypot(d[:, 0], d[:, 1])
    ok = np.isfinite(n) & (n > 0)
    return p[ok] + probe * d[ok] / n[ok, None]


def _overlapping(boxes: Sequence[tuple[F64, F64] | None]) -> list[list[int]]:
    """The boxes in groups whose members overlap, directly or through others (None: no box)."""
    live = [i for i, b in enumerate(boxes) if b is not None]
    if not live:
        return []
    rects = shapely.box(*np.array([np.concatenate(boxes[i]) for i in live]).T)  # type: ignore[arg-type]
    _, comp = components(len(live), shapely.STRtree(rects).query(rects, predicate="intersects").T)
    groups: dict[int, list[int]] = {}
    for k, i in zip(comp.tolist(), live, strict=True):
        groups.setdefault(k, []).append(i)
    return list(groups.values())
