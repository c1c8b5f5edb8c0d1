"""Fast local metres -> lon/lat for per-message telemetry.

Every position message needs lon/lat, and pymap3d's exact conversion costs
about half a millisecond per scalar call: at 50 vehicles x 25 position
messages a second that alone would eat a core.  Over a world-sized square
the mapping is so smooth that a degree-4 bivariate polynomial, fitted to
pymap3d itself, reproduces it to well under a millimetre (the next term is
of order d^5 / R^4).  The fit is checked against pymap3d when it is built;
outside its square the exact conversion is used.
"""

from __future__ import annotations

import functools
from typing import Protocol

import numpy as np


class _Frame(Protocol):
    def to_lonlat(self, x: object, y: object) -> tuple[object, object]: ...


@functools.lru_cache(maxsize=16)
def fitted(frame: _Frame, half_width_m: float) -> "PolynomialLonLat":
    """One fit per world and extent: building a Simulation must not refit each time."""
    return PolynomialLonLat(frame, half_width_m)


class PolynomialLonLat:
    """(x, y) metres -> (lon, lat) degrees, fitted to ``frame.to_lonlat`` over |x|, |y| <= half_width_m."""

    DEGREE = 4
    TOLERANCE_M = 1e-3

    def __init__(self, frame: _Frame, half_width_m: float) -> None:
        self.frame = frame
        self.w = float(half_width_m)
        g = np.linspace(-self.w, self.w, 33)
        gx, gy = (a.ravel() for a in np.meshgrid(g, g))
        lon, lat = (np.asarray(a, dtype=np.float64) for a in frame.to_lonlat(gx, gy))
        self.lon0, self.lat0 = (float(a) for a in frame.to_lonlat(0.0, 0.0))
        self.terms = [(i, j) for i in range(self.DEGREE + 1) for j in range(self.DEGREE + 1 - i)]
        a = self._design(gx / self.w, gy / self.w)
        self.c_lon = np.linalg.lstsq(a, lon - self.lon0, rcond=None)[0].tolist()
        self.c_lat = np.linalg.lstsq(a, lat - self.lat0, rcond=None)[0].tolist()
        self._check()

    def _design(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.stack([u**i * v**j for i, j in self.terms], axis=1)

    def _check(self) -> None:
        rng = np.random.default_rng(0)
        x, y = rng.uniform(-self.w, self.w, (2, 500))
        lon, lat = (np.asarray(a) for a in self.frame.to_lonlat(x, y))
        a = self._design(x / self.w, y / self.w)
        dlon = a @ np.asarray(self.c_lon) + self.lon0 - lon
        dlat = a @ np.asarray(self.c_lat) + self.lat0 - lat
        err_m = np.hypot(dlat * 111_320.0, dlon * 111_320.0 * np.cos(np.radians(lat))).max()
        if err_m > self.TOLERANCE_M:
            raise ValueError(f"lon/lat polynomial off by {err_m:.2e} m over +-{self.w:.0f} m")

    def __call__(self, x: float, y: float) -> tuple[float, float]:
        w = self.w
        if abs(x) > w or abs(y) > w:
            lon, lat = self.frame.to_lonlat(x, y)
            return float(lon), float(lat)
        u, v = x / w, y / w
        lon = self.lon0
        lat = self.lat0
        for (i, j), cl, ca in zip(self.terms, self.c_lon, self.c_lat):
            t = u**i * v**j
            lon += cl * t
            lat += ca * t
        return lon, lat
