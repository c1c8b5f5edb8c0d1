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
chord) keeps each face's own normal, except on the one chord that spans
it.  One least-squares step of the translation t then solves the 2x2
normal equations of sum (r_i + n_i . t)^2.

This replaced two exact signed-distance queries of the splinegon per
step (the value, and a finite-difference gradient), each ~0.3 ms of fixed
numpy overhead whatever the number of points.  Deciding a two-vehicle group
(`GlobalMap._explained`) went from ~3 ms to ~1.5 ms.

A fusion decides many groups at once, and one group's query of 150-400
returns is mostly fixed cost (the tree call, a dozen small numpy steps).
`CurveSet` holds every group's curve in one tree, each in its own plane
(a third coordinate, `_PLANE_M` apart, so a return only ever finds its own
curve's chords), and the steps of all of them are taken together: the
sums of the normal equations by `bincount` over the job of each return
(`translations`), the medians by one sort (`spreads`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.geometry.splinegon import Splinegon

__all__ = ["CurveIndex", "CurveSet", "Residuals", "spreads", "translations"]

F64 = NDArray[np.float64]

# A chord of 0.5 m sits within 6 mm of a 5 m bend; a point 3 m off it, within about 1 cm.
SAMPLE_STEP_M = 0.5
MAX_SAMPLES = 20_000  # a curve over 10 km long is sampled more coarsely, not without bound
# Between two curves' planes in a CurveSet: farther than any return lies from its own curve (local
# ENU frames span tens of km), so the nearest chord is always one of its own curve's.
_PLANE_M = 1e7
# A batch query this large is split over the cores (scipy's threads); below it their start-up costs more.
_THREADED_QUERY = 8192


@dataclass(frozen=True, slots=True)
class Residuals:
    """Per return: ``signed`` offset along the nearest chord's outward normal (> 0 outside),
    ``dist`` to that chord's midpoint, ``normal`` (m, 2).  A non-finite return has ``dist`` inf,
    ``signed`` NaN and a zero normal: it is never near the curve, and never pulls."""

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
        if not len(self.dist):
            return gate
        return float(np.median(np.minimum(self.distance(gate), gate)))

    def translation(self, gate: float, max_condition: float, min_points: int = 20) -> F64 | None:
        """One Gauss-Newton step of the translation that moves these returns onto the curve.

        Only returns within ``gate`` of the curve pull (another obstacle's or
        a stray's do not).  None when fewer than ``min_points`` do, or when
        they fix the shift in one direction only (condition number of the
        normal equations above ``max_condition``: a view of a nearly
        straight stretch would slide along it).
        """
        step = translations(self, np.zeros(len(self.dist), dtype=np.intp), 1, gate, max_condition, min_points)[0]
        return None if np.isnan(step[0]) else step


def translations(res: Residuals, job: NDArray[np.intp], jobs: int, gate: float, max_condition: float,
                 min_points: int = 20) -> F64:
    """`Residuals.translation` for many sets of returns at once: ``job`` (n,) the set of each return,
    in 0..``jobs``-1; (jobs, 2), NaN where a set's step is refused."""
    near = res.dist < gate
    j, g, d = job[near], res.normal[near], res.signed[near]
    gx, gy = g[:, 0], g[:, 1]

    def total(w: F64) -> F64:
        return np.bincount(j, weights=w, minlength=jobs)

    sxx, sxy, syy, bx, by = total(gx * gx), total(gx * gy), total(gy * gy), total(gx * d), total(gy * d)
    # The 2x2 normal matrix's eigenvalues in closed form: its condition number is their ratio
    # (np.linalg.cond's SVD and solve cost more than the rest of a step).
    mean, half = 0.5 * (sxx + syy), np.hypot(0.5 * (sxx - syy), sxy)
    ok = (np.bincount(j, minlength=jobs) >= min_points) & (mean - half > 0.0) & (mean + half <= max_condition * (mean - half))
    det = np.where(ok, sxx * syy - sxy * sxy, 1.0)
    out = -np.column_stack([(syy * bx - sxy * by) / det, (sxx * by - sxy * bx) / det])
    out[~ok] = np.nan
    return out


def spreads(res: Residuals, job: NDArray[np.intp], jobs: int, gate: float) -> F64:
    """`Residuals.spread` for many sets at once (see `translations`): each set's median distance,
    capped at ``gate``; ``gate`` for a set with no returns."""
    v = np.minimum(res.distance(gate), gate)
    order = np.lexsort((v, job))
    v = v[order]
    n = np.bincount(job, minlength=jobs)
    start = np.cumsum(n) - n
    out = np.full(jobs, float(gate))
    has = n > 0
    lo, hi = (start + (n - 1) // 2)[has], (start + n // 2)[has]
    out[has] = 0.5 * (v[lo] + v[hi])  # np.median's: the mean of the middle two for an even count
    return out


def _chords(curve: Splinegon) -> tuple[F64, F64]:
    """The midpoints of a curve's chords every ~`SAMPLE_STEP_M` and their outward normals."""
    step = max(SAMPLE_STEP_M, curve.perimeter / MAX_SAMPLES)
    pts = curve.sample(step)
    nxt = np.roll(pts, -1, axis=0)
    chord = nxt - pts
    chord /= np.maximum(np.hypot(chord[:, 0], chord[:, 1]), 1e-12)[:, None]
    return 0.5 * (pts + nxt), np.column_stack([chord[:, 1], -chord[:, 0]])  # CCW curve: right of travel is out


class CurveSet:
    """Several curves' chords in one k-d tree: residuals of returns, each against its own curve, in one query."""

    def __init__(self, curves: Sequence[Splinegon]) -> None:
        chords = [_chords(c) for c in curves]
        self._points = np.concatenate([m for m, _ in chords]) if chords else np.zeros((0, 2))
        self._normals = np.concatenate([n for _, n in chords]) if chords else np.zeros((0, 2))
        plane = np.repeat(np.arange(len(chords)) * _PLANE_M, [len(m) for m, _ in chords])
        self._tree = cKDTree(np.column_stack([self._points, plane]))

    def residuals(self, pts: F64, curve: NDArray[np.intp]) -> Residuals:
        """Each return ``pts[i]`` against curve ``curve[i]`` (an index into the curves given); a
        non-finite return gets `Residuals`' "never near" values."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        plane = np.broadcast_to(np.asarray(curve, dtype=np.float64) * _PLANE_M, len(p))
        ok = np.isfinite(p).all(axis=1)
        if ok.all():  # the usual case, without the masked copies (a third of a call on 150 returns)
            return self._finite(p, plane)
        out = Residuals(np.full(len(p), np.nan), np.full(len(p), np.inf), np.zeros((len(p), 2)))
        if ok.any():
            got = self._finite(p[ok], plane[ok])
            out.signed[ok], out.dist[ok], out.normal[ok] = got.signed, got.dist, got.normal
        return out

    def _finite(self, p: F64, plane: F64) -> Residuals:
        dist, i = self._tree.query(np.column_stack([p, plane]), workers=-1 if len(p) >= _THREADED_QUERY else 1)
        n = self._normals[i]
        q = p - self._points[i]
        return Residuals(q[:, 0] * n[:, 0] + q[:, 1] * n[:, 1], dist, n)


class CurveIndex:
    """One curve's chords in a k-d tree, for residuals and translations of many returns."""

    def __init__(self, curve: Splinegon) -> None:
        self._set = CurveSet([curve])

    def residuals(self, pts: F64) -> Residuals:
        return self._set.residuals(pts, 0)
