"""Which obstacle a range return belongs to: Mahalanobis gating on a sparse grid (a pure module).

Every obstacle owns the grid cells its returns fell in, with the mean and
the mean covariance of those returns.  A new return is compared with the
cells in the 3 x 3 block round it: the Mahalanobis distance of the return
to a cell's mean, with the two covariances plus the spread of points
inside a cell (cell^2 / 6 per axis: the boundary runs through the cell, so
a return may sit anywhere along it).  Returns that pass the gate
(chi-square, 2 dof) join that cell's obstacle; returns of one batch within
a link distance of each other are one obstacle; a batch component that
gates to two obstacles merges them (two obstacles that grew together);
one that gates to none starts a new obstacle.  Splits are decided when an
obstacle is outlined (`gcs.mapping.outline`): pieces that fall apart there
become obstacles of their own.

The cell table is a sorted array of int64 keys searched with
`numpy.searchsorted`, so a batch costs a few vectorised passes and no
Python loop over returns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = ["AssociationSettings", "CellTable", "associate"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

_OFFSET = 1 << 31  # keys are (ix + OFFSET) << 32 | (iy + OFFSET): exact for |index| < 2^31
_NEIGHBOURS = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64)


@dataclass(frozen=True, slots=True)
class AssociationSettings:
    """``cell_m`` grid cell; ``gate`` chi-square gate (2 dof; 13.8 = 99.9 %); ``link_m`` returns of one
    batch closer than this belong together."""

    cell_m: float = 2.0
    gate: float = 13.8
    link_m: float = 3.0

    def __post_init__(self) -> None:
        for name in ("cell_m", "gate", "link_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"AssociationSettings.{name} must be finite and > 0, got {v!r}")


def cell_keys(points: F64, cell: float) -> I64:
    ij = np.floor(points / cell).astype(np.int64) + _OFFSET
    return (ij[:, 0] << 32) | ij[:, 1]


class CellTable:
    """Sparse cells: sorted keys, owning obstacle, point count, sum of points and of covariances."""

    def __init__(self, cell: float) -> None:
        self.cell = cell
        self.keys = np.zeros(0, dtype=np.int64)
        self.owner = np.zeros(0, dtype=np.int64)
        self.count = np.zeros(0, dtype=np.int64)
        self.sum = np.zeros((0, 2))
        self.cov_sum = np.zeros((0, 2, 2))

    def __len__(self) -> int:
        return len(self.keys)

    def lookup(self, keys: I64) -> I64:
        """Row of each key, -1 when absent."""
        if len(self.keys) == 0:
            return np.full(keys.shape, -1, dtype=np.int64)
        pos = np.searchsorted(self.keys, keys)
        pos_c = np.minimum(pos, len(self.keys) - 1)
        return np.where(self.keys[pos_c] == keys, pos_c, -1)

    def add(self, points: F64, cov: F64, owner: I64) -> None:
        """Add returns with their obstacle; a cell keeps the obstacle that first claimed it."""
        keys = cell_keys(points, self.cell)
        uk, first, inv = np.unique(keys, return_index=True, return_inverse=True)
        inv = inv.ravel()
        cnt = np.bincount(inv, minlength=len(uk))
        sx = np.bincount(inv, points[:, 0], len(uk))
        sy = np.bincount(inv, points[:, 1], len(uk))
        cs = np.zeros((len(uk), 2, 2))
        for a in range(2):
            for b in range(2):
                cs[:, a, b] = np.bincount(inv, cov[:, a, b], len(uk))
        first_owner = np.asarray(owner, dtype=np.int64)[first]  # each cell's first return's (`first`: its index)
        rows = self.lookup(uk)
        old = rows >= 0
        r = rows[old]
        self.count[r] += cnt[old]
        self.sum[r] += np.column_stack([sx, sy])[old]
        self.cov_sum[r] += cs[old]
        new = ~old
        if new.any():
            keys_all = np.concatenate([self.keys, uk[new]])
            order = np.argsort(keys_all, kind="stable")
            self.keys = keys_all[order]
            self.owner = np.concatenate([self.owner, first_owner[new]])[order]
            self.count = np.concatenate([self.count, cnt[new]])[order]
            self.sum = np.concatenate([self.sum, np.column_stack([sx, sy])[new]])[order]
            self.cov_sum = np.concatenate([self.cov_sum, cs[new]])[order]

    def relabel(self, mapping: dict[int, int]) -> None:
        for old, new in mapping.items():
            self.owner[self.owner == old] = new

    def drop(self, obstacle: int) -> None:
        keep = self.owner != obstacle
        self.keys, self.owner, self.count = self.keys[keep], self.owner[keep], self.count[keep]
        self.sum, self.cov_sum = self.sum[keep], self.cov_sum[keep]


def components(n: int, pairs: I64) -> tuple[int, I64]:
    """Connected components of n nodes joined by ``pairs`` (m, 2): (count, label per node, 0..count-1).

    Min-label propagation with pointer jumping, in numpy: a scan's batch is
    tens of returns, where building a scipy sparse graph cost more than the
    whole rest of the association.
    """
    label = np.arange(n, dtype=np.int64)
    if len(pairs):
        a, b = pairs[:, 0], pairs[:, 1]
        while True:
            low = np.minimum(label[a], label[b])
            new = label.copy()
            np.minimum.at(new, a, low)
            np.minimum.at(new, b, low)
            new = new[new]  # jump to the representative's representative
            if np.array_equal(new, label):
                break
            label = new
    uniq, comp = np.unique(label, return_inverse=True)
    return len(uniq), comp.astype(np.int64)


def associate(table: CellTable, points: F64, cov: F64, settings: AssociationSettings) -> tuple[I64, list[set[int]]]:
    """Gate a batch of returns against ``table``.

    Returns ``(component, gated)``: the batch component of each return
    (returns linked within ``link_m``) and, per component, the set of
    existing obstacles it gated to.  The caller decides new / join / merge
    and adds the returns to the table.
    """
    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=np.int64), []
    pairs = cKDTree(points).query_pairs(settings.link_m, output_type="ndarray")
    ncomp, comp = components(n, pairs)
    gated: list[set[int]] = [set() for _ in range(ncomp)]
    if len(table) == 0:
        return comp.astype(np.int64), gated
    c = table.cell
    ij = np.floor(points / c).astype(np.int64)
    cand = (ij[:, None, :] + _NEIGHBOURS[None, :, :]).reshape(-1, 2) + _OFFSET
    rows = table.lookup((cand[:, 0] << 32) | cand[:, 1]).reshape(n, 9)
    pi, ni = np.nonzero(rows >= 0)
    if len(pi) == 0:
        return comp.astype(np.int64), gated
    r = rows[pi, ni]
    cnt = table.count[r].astype(np.float64)
    mean = table.sum[r] / cnt[:, None]
    s = cov[pi] + table.cov_sum[r] / cnt[:, None, None] + np.eye(2) * (c * c / 6.0)
    d = points[pi] - mean
    det = s[:, 0, 0] * s[:, 1, 1] - s[:, 0, 1] * s[:, 1, 0]
    m2 = (s[:, 1, 1] * d[:, 0] ** 2 - 2 * s[:, 0, 1] * d[:, 0] * d[:, 1] + s[:, 0, 0] * d[:, 1] ** 2) / det
    ok = (det > 0) & (m2 >= 0) & (m2 <= settings.gate)
    for component, owner in set(zip(comp[pi[ok]].tolist(), table.owner[r[ok]].tolist())):
        gated[component].add(owner)
    return comp.astype(np.int64), gated
