"""Registering a vehicle's returns onto a fitted curve: one translation, by point-to-plane steps (pure).

Every position message of a vehicle carries the same slowly wandering GPS
bias, so all of one vehicle's returns of an obstacle are displaced
together.  Between two vehicles that offset is observable where their
views overlap: it is the translation that puts one vehicle's returns on
the other's curve.

The curve is sampled every ``step`` metres and the samples go into a
k-d tree, with the outward normal at each (central differences of the
CCW samples).  A return's residual is its offset along the normal of its
nearest sample, which is its signed distance to the curve up to the
curvature over the sample spacing (point-to-plane ICP).  One least-
squares step of the translation t then solves the 2x2 normal equations
of sum (r_i + n_i . t)^2.

This replaced the splinegon's exact signed distance with a finite-
difference gradient: three exact queries per step, each ~0.3 ms of fixed
numpy overhead whatever the number of points.  Deciding a two-vehicle
group (`GlobalMap._explained`) went from ~3 ms to ~1.5 ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.geometry.splinegon import Splinegon

__all__ = ["CurveIndex", "Residuals"]

F64 = NDArray[np.float64]

# The nearest sample is at most step/2 along the curve from the foot of the normal, and the
# point-to-plane residual's error is of order (step/2)^2 / (2 radius): 6 mm on a 5 m bend at 0.5 m.
SAMPLE_STEP_M = 0.5
MAX_SAMPLES = 20_000  # a kilometre-long wall is sampled more coarsely, not without bound


@dataclass(frozen=True, slots=True)
class Residuals:
    """Per return: ``signed`` offset along the nearest sample's outward normal (> 0 outside),
    ``dist`` to that sample, ``normal`` (m, 2)."""

    signed: F64
    dist: F64
    normal: F64

    def spread(self, gate: float) -> float:
        """How far the returns lie from the curve: the median |residual|, each capped at ``gate``
        (a stray or another obstacle's return counts as ``gate``, however far it is)."""
        if not len(self.dist):
            return gate
        dev = np.where(self.dist < gate, np.abs(self.signed), gate)
        return float(np.median(dev))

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
        a = g.T @ g
        if np.linalg.cond(a) > max_condition:
            return None
        return -np.linalg.solve(a, g.T @ d)


class CurveIndex:
    """A curve's samples in a k-d tree, for residuals and translations of many returns."""

    def __init__(self, curve: Splinegon) -> None:
        step = max(SAMPLE_STEP_M, curve.perimeter / MAX_SAMPLES)
        pts = curve.sample(step)
        tangent = np.roll(pts, -1, axis=0) - np.roll(pts, 1, axis=0)
        tangent /= np.maximum(np.hypot(tangent[:, 0], tangent[:, 1]), 1e-12)[:, None]
        self._points = pts
        self._normals = np.column_stack([tangent[:, 1], -tangent[:, 0]])  # CCW curve: right of travel is out
        self._tree = cKDTree(pts)

    def residuals(self, pts: F64) -> Residuals:
        dist, i = self._tree.query(pts)
        n = self._normals[i]
        signed = np.einsum("ij,ij->i", pts - self._points[i], n)
        return Residuals(signed, dist, n)
