"""Registering a vehicle's returns onto a fitted curve: one translation, by point-to-plane steps (pure).

Every position message of a vehicle carries the same slowly wandering GPS
bias, so all of one vehicle's returns of an obstacle are displaced
together.  Between two vehicles that offset is observable where their
views overlap: it is the translation that puts one vehicle's returns on
the other's curve.

The curve is sampled every ``step`` metres into a closed polyline of short
chords; the chords' midpoints go into a k-d tree, each with its chord's
outward normal.  A return's residual is its offset along the normal of
its nearest chord: its signed distance to the curve up to the chord's
sagitta, step^2 / (8 radius), and a little more off the curve (point-to-
plane ICP).  A corner (an edge the splinegon's guard replaced by its
chord, or a vertex of a plain polygon) keeps each face's own normal,
except on the one chord that spans it.  A fit the guards left as a plain
polygon is a curve too, its edges sampled the same way (a group whose
best fit was a polygon used to be refitted unaligned).  One least-squares
step of the translation t then solves the 2x2 normal equations of
sum (r_i + n_i . t)^2.

This replaced two exact signed-distance queries of the splinegon per
step (the value, and a finite-difference gradient), each ~0.3 ms of fixed
numpy overhead whatever the number of points.  Deciding a two-vehicle group
(`GlobalMap._explained`) went from ~3 ms to ~1.5 ms when it came in (session
4); docs/mapping.md ("Speed") has what a group costs now that every group is
decided in the same passes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
import shapely.geometry
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.geometry.splinegon import Splinegon
from gcs.mapping.fit import resample_ring

__all__ = ["Curve", "CurveIndex", "Residuals"]

F64 = NDArray[np.float64]

# A chord of 0.5 m sits within 6 mm of a 5 m bend; a point 3 m off it, within about 1 cm.
SAMPLE_STEP_M = 0.5
MAX_SAMPLES = 20_000  # a curve over 10 km long is sampled more coarsely, not without bound
SEPARATION_M = 1e7  # between curves in a shared tree (`CurveIndex`): far beyond any return of a map


@dataclass(frozen=True, slots=True)
class Residuals:
    """Per return: ``signed`` offset along the nearest chord's outward normal (> 0 outside),
    ``dist`` to that chord's midpoint, ``normal`` (m, 2).  A non-finite return has ``dist`` inf,
    ``signed`` NaN and a zero normal: it is never near the curve, and never pulls.

    The ``*s`` methods reduce per group of returns (``group`` (m,) in [0, n)): many vehicles'
    views of many obstacles in one numpy pass (`GlobalMap._explained` decides every group of a
    fusion at once; one call per view was a fixed ~0.1 ms each, most of a cold fusion)."""

    signed: F64
    dist: F64
    normal: F64

    def distance(self, gate: float) -> F64:
        """Distance to the curve: |residual| within ``gate`` of it (the midpoint's distance runs up
        to half a chord over), the distance to the nearest midpoint beyond.  Off a corner the
        residual is the distance to one face's line (a few cm short of the corner's distance)."""
        return np.where(self.dist < gate, np.abs(self.signed), self.dist)

    def spread(self, gate: float) -> float:
        """How far the returns lie from the curve: the median distance, each capped at ``gate``
        (a stray or another obstacle's return counts as ``gate``, however far it is)."""
        return float(self.spreads(gate, np.zeros(len(self.dist), dtype=np.int64), 1)[0])

    def spreads(self, gate: float, group: NDArray[np.int64], n: int) -> F64:
        """`spread` of each group (``gate`` for an empty one)."""
        v = np.minimum(self.distance(gate), gate)
        sv = v[np.lexsort((v, group))]
        counts = np.bincount(group, minlength=n)
        first = np.cumsum(counts) - counts
        some = counts > 0
        lo = np.where(some, first + (counts - 1) // 2, 0)
        hi = np.where(some, first + counts // 2, 0)
        if not len(sv):
            return np.full(n, float(gate))
        return np.where(some, 0.5 * (sv[lo] + sv[hi]), gate)  # np.median's middle, or mean of the two

    def translation(self, gate: float, max_condition: float, min_points: int = 20) -> F64 | None:
        """One Gauss-Newton step of the translation that moves these returns onto the curve.

        Only returns within ``gate`` of the curve pull (another obstacle's or
        a stray's do not).  None when fewer than ``min_points`` do, or when
        they fix the shift in one direction only (condition number of the
        normal equations above ``max_condition``: a view of a nearly
        straight stretch would slide along it).
        """
        step, ok = self.translations(gate, max_condition, np.zeros(len(self.dist), dtype=np.int64), 1, min_points)
        return step[0] if ok[0] else None

    def translations(self, gate: float, max_condition: float, group: NDArray[np.int64], n: int,
                     min_points: int = 20) -> tuple[F64, NDArray[np.bool_]]:
        """`translation` of each group: the steps (n, 2), and which exist (zeros where not)."""
        near = self.dist < gate
        g, d, k = self.normal[near], self.signed[near], group[near]
        gx, gy = g[:, 0], g[:, 1]

        def total(w: F64) -> F64:
            return np.bincount(k, weights=w, minlength=n)

        sxx, sxy, syy, bx, by = total(gx * gx), total(gx * gy), total(gy * gy), total(gx * d), total(gy * d)
        # The 2x2 normal matrix's eigenvalues in closed form: its condition number is their ratio
        # (np.linalg.cond's SVD and solve cost more than the rest of a step).
        mean, half = 0.5 * (sxx + syy), np.hypot(0.5 * (sxx - syy), sxy)
        ok = (np.bincount(k, minlength=n) >= max(min_points, 1)) & (mean - half > 0.0) \
            & (mean + half <= max_condition * (mean - half))  # not singular, cond not too high
        det = np.where(ok, sxx * syy - sxy * sxy, 1.0)
        step = -np.column_stack([(syy * bx - sxy * by) / det, (sxx * by - sxy * bx) / det])
        return np.where(ok[:, None], step, 0.0), ok

    def updated(self, which: NDArray[np.bool_], other: Residuals) -> Residuals:
        """These residuals with those of the returns ``which`` replaced by ``other``'s (in order)."""
        signed, dist, normal = self.signed.copy(), self.dist.copy(), self.normal.copy()
        signed[which], dist[which], normal[which] = other.signed, other.dist, other.normal
        return Residuals(signed, dist, normal)


Curve = Splinegon | shapely.Polygon  # a polygon: its exterior


def _samples(curve: Curve) -> F64:
    """Points along the closed curve, CCW, about `SAMPLE_STEP_M` apart (first not repeated)."""
    if isinstance(curve, Splinegon):
        return curve.sample(max(SAMPLE_STEP_M, curve.perimeter / MAX_SAMPLES))
    if not isinstance(curve, shapely.Polygon) or curve.is_empty or len(curve.interiors):
        raise TypeError(f"a curve is a Splinegon or a Polygon without holes, not {curve.geom_type}")
    ring = np.asarray(shapely.geometry.polygon.orient(curve).exterior.coords, dtype=np.float64)[:-1]
    return resample_ring(ring, max(SAMPLE_STEP_M, curve.length / MAX_SAMPLES))[0]


class CurveIndex:
    """The chords of one curve or several in one k-d tree, for residuals and translations of many returns.

    Several curves share one tree, each in its own plane: the tree is 3-d,
    curve k's chords at height k * `SEPARATION_M`, and a return asked about
    curve k is looked up at that height, so its nearest chord is on curve k
    (any other is at least the separation away).
    """

    def __init__(self, curves: Curve | Sequence[Curve]) -> None:
        seq = [curves] if isinstance(curves, Splinegon | shapely.Geometry) else list(curves)
        mids, normals = [], []
        for curve in seq:
            pts = _samples(curve)
            nxt = np.roll(pts, -1, axis=0)
            chord = nxt - pts
            chord /= np.maximum(np.hypot(chord[:, 0], chord[:, 1]), 1e-12)[:, None]
            mids.append(0.5 * (pts + nxt))
            normals.append(np.column_stack([chord[:, 1], -chord[:, 0]]))  # CCW curve: right of travel is out
        self._points = np.concatenate(mids)
        self._normals = np.concatenate(normals)
        height = np.repeat(np.arange(len(seq)) * SEPARATION_M, [len(m) for m in mids])
        self._tree = cKDTree(np.column_stack([self._points, height]))

    def residuals(self, pts: F64, curve: int | NDArray[np.int64] = 0) -> Residuals:
        """Residuals of ``pts`` (m, 2) against curve ``curve`` (one index, or one per return)."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        which = np.broadcast_to(np.asarray(curve, dtype=np.int64), (len(p),))
        ok = np.isfinite(p).all(axis=1)
        if ok.all():  # the usual case, without the masked copies (a third of a call on 150 returns)
            return self._finite(p, which)
        out = Residuals(np.full(len(p), np.nan), np.full(len(p), np.inf), np.zeros((len(p), 2)))
        return out.updated(ok, self._finite(p[ok], which[ok])) if ok.any() else out

    def _finite(self, p: F64, which: NDArray[np.int64]) -> Residuals:
        dist, i = self._tree.query(np.column_stack([p, which * SEPARATION_M]))
        n = self._normals[i]
        q = p - self._points[i]
        return Residuals(q[:, 0] * n[:, 0] + q[:, 1] * n[:, 1], dist, n)
