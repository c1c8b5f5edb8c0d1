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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.geometry.splinegon import Splinegon

__all__ = ["CurveIndex", "Residuals"]

F64 = NDArray[np.float64]

# A chord of 0.5 m sits within 6 mm of a 5 m bend; a point 3 m off it, within about 1 cm.
SAMPLE_STEP_M = 0.5
MAX_SAMPLES = 20_000  # a curve over 10 km long is sampled more coarsely, not without bound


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
        near = self.dist < gate
        if int(near.sum()) < min_points:
            return None
        g, d = self.normal[near], self.signed[near]
        gx, gy = g[:, 0], g[:, 1]
        sxx, sxy, syy = float(gx @ gx), float(gx @ gy), float(gy @ gy)
        # The 2x2 normal matrix's eigenvalues in closed form: its condition number is their ratio
        # (np.linalg.cond's SVD and solve cost more than the rest of a step).
        mean, half = 0.5 * (sxx + syy), float(np.hypot(0.5 * (sxx - syy), sxy))
        if not (mean - half > 0.0 and mean + half <= max_condition * (mean - half)):  # singular, or cond too high
            return None
        bx, by = float(gx @ d), float(gy @ d)
        det = sxx * syy - sxy * sxy
        return -np.array([(syy * bx - sxy * by) / det, (sxx * by - sxy * bx) / det])


class CurveIndex:
    """A curve's chords in a k-d tree, for residuals and translations of many returns."""

    def __init__(self, curve: Splinegon) -> None:
        step = max(SAMPLE_STEP_M, curve.perimeter / MAX_SAMPLES)
        pts = curve.sample(step)
        nxt = np.roll(pts, -1, axis=0)
        chord = nxt - pts
        chord /= np.maximum(np.hypot(chord[:, 0], chord[:, 1]), 1e-12)[:, None]
        self._points = 0.5 * (pts + nxt)
        self._normals = np.column_stack([chord[:, 1], -chord[:, 0]])  # CCW curve: right of travel is out
        self._tree = cKDTree(self._points)

    def residuals(self, pts: F64) -> Residuals:
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        ok = np.isfinite(p).all(axis=1)
        if ok.all():  # the usual case, without the masked copies (a third of a call on 150 returns)
            return self._finite(p)
        out = Residuals(np.full(len(p), np.nan), np.full(len(p), np.inf), np.zeros((len(p), 2)))
        if ok.any():
            got = self._finite(p[ok])
            out.signed[ok], out.dist[ok], out.normal[ok] = got.signed, got.dist, got.normal
        return out

    def _finite(self, p: F64) -> Residuals:
        dist, i = self._tree.query(p)
        n = self._normals[i]
        q = p - self._points[i]
        return Residuals(q[:, 0] * n[:, 0] + q[:, 1] * n[:, 1], dist, n)
