"""Geodetic (WGS84 lon/lat/alt) <-> local ENU metres about an origin, vectorised (a pure module).

The planner works in a flat local frame: x east, y north, metres, about
the search area's home.  Files (GeoJSON, missions) are lon/lat degrees.
This module is the one place that converts, with pymap3d's exact
ellipsoidal transforms.

Horizontal coordinates are the orthographic projection, onto the ENU
tangent plane at the origin, of the ellipsoid surface at the origin's
altitude.  That choice makes `LocalFrame.to_lonlat` the exact inverse of
`LocalFrame.to_enu` (to rounding): a plain ``enu2geodetic(x, y, 0)`` would
land on the tangent plane, below that surface by d^2 / 2R, and come back
about 2 mm off horizontally at 5 km.  Heights are metres above the
origin's altitude ("relative altitude" in MAVLink's terms).

The layering rule of DESIGN.md ("gcs must not import sitl_stub") is why
this is written again here rather than shared with the simulator: a frame
bug on one side cannot hide behind the same bug on the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry.base import BaseGeometry

__all__ = ["LocalFrame", "ground_distance_m"]

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """ENU metres about the origin (``lon``, ``lat`` degrees, ``alt`` metres above the ellipsoid).

    Scalars in give numpy scalars out; arrays give arrays of the broadcast
    shape, float64 throughout.
    """

    lon: float
    lat: float
    alt: float = 0.0

    def __post_init__(self) -> None:
        for name, lim in (("lon", 180.0), ("lat", 90.0)):
            v = getattr(self, name)
            if not (np.isfinite(v) and abs(v) <= lim):
                raise ValueError(f"LocalFrame.{name}={v!r} is not a {name} in degrees (|{name}| <= {lim:g})")
        if not np.isfinite(self.alt):
            raise ValueError(f"LocalFrame.alt={self.alt!r} is not finite")

    # ------------------------------------------------------------------ 2-D

    def to_enu(self, lon: ArrayLike, lat: ArrayLike) -> tuple[F64, F64]:
        """Degrees (lon, lat) -> (x east, y north) metres, on the surface at the origin's altitude."""
        lon_a = np.asarray(lon, dtype=np.float64)
        lat_a = np.asarray(lat, dtype=np.float64)
        e, n, _ = pymap3d.geodetic2enu(lat_a, lon_a, self.alt, self.lat, self.lon, self.alt)
        return np.asarray(e, dtype=np.float64)[()], np.asarray(n, dtype=np.float64)[()]

    def to_lonlat(self, x: ArrayLike, y: ArrayLike) -> tuple[F64, F64]:
        """(x east, y north) metres -> degrees (lon, lat); the inverse of `to_enu`."""
        lon, lat, _ = self._surface(np.asarray(x, np.float64), np.asarray(y, np.float64), 0.0)
        return lon[()], lat[()]

    def xy(self, lonlat: ArrayLike) -> F64:
        """(n, 2) lon/lat degrees -> (n, 2) ENU metres."""
        a = np.asarray(lonlat, dtype=np.float64).reshape(-1, 2)
        x, y = self.to_enu(a[:, 0], a[:, 1])
        return np.column_stack([x, y])

    def lonlat(self, xy: ArrayLike) -> F64:
        """(n, 2) ENU metres -> (n, 2) lon/lat degrees."""
        a = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        lon, lat = self.to_lonlat(a[:, 0], a[:, 1])
        return np.column_stack([lon, lat])

    # ------------------------------------------------------------------ 3-D

    def from_geodetic(self, lon: ArrayLike, lat: ArrayLike, alt: ArrayLike) -> tuple[F64, F64, F64]:
        """(lon, lat, alt m) -> (x, y, z) with z the height above the origin's altitude."""
        x, y = self.to_enu(lon, lat)
        z = np.asarray(alt, dtype=np.float64) - self.alt
        return x, y, z[()]

    def to_geodetic(self, x: ArrayLike, y: ArrayLike, z: ArrayLike) -> tuple[F64, F64, F64]:
        """(x, y, z) -> (lon, lat, alt m); the inverse of `from_geodetic`."""
        lon, lat = self.to_lonlat(x, y)
        alt = np.asarray(z, dtype=np.float64) + self.alt
        return lon, lat, alt[()]

    # ------------------------------------------------------------------ shapely

    def geom_to_enu(self, geom: BaseGeometry) -> BaseGeometry:
        """A shapely geometry in lon/lat -> the same geometry in ENU metres (all vertices in one call)."""
        return shapely.transform(geom, self.xy)

    def geom_to_lonlat(self, geom: BaseGeometry) -> BaseGeometry:
        """A shapely geometry in ENU metres -> lon/lat."""
        return shapely.transform(geom, self.lonlat)

    # ------------------------------------------------------------------ inside

    def _surface(self, x: F64, y: F64, h: float) -> tuple[F64, F64, F64]:
        # Find the up-coordinate u at which (x, y, u) is at height alt + h.  The
        # surface falls about d^2 / 2R below the tangent plane and the local
        # vertical there is nearly parallel to ENU up, so correcting u by the
        # height error converges like (d/R)^2 per step: two steps are far below
        # a micrometre at 50 km.
        u = np.zeros(np.broadcast_shapes(x.shape, y.shape), dtype=np.float64)
        for _ in range(2):
            _, _, alt = pymap3d.enu2geodetic(x, y, u, self.lat, self.lon, self.alt)
            u = u - (np.asarray(alt) - (self.alt + h))
        lat, lon, alt = pymap3d.enu2geodetic(x, y, u, self.lat, self.lon, self.alt)
        return (
            np.asarray(lon, dtype=np.float64),
            np.asarray(lat, dtype=np.float64),
            np.asarray(alt, dtype=np.float64),
        )


def ground_distance_m(lon1: float, lat1: float, lon2: float, lat2: float) -> float:
    """Distance along the WGS-84 ellipsoid between two points (Vincenty, pymap3d).  Not the ENU
    plane's: far off, the point is below that plane, and hypot(east, north) of a fix 5300 km away
    read 4700 km."""
    from pymap3d.vincenty import vdist

    return float(vdist(lat1, lon1, lat2, lon2)[0])
