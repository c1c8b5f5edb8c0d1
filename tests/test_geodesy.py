"""The fast lon/lat polynomial agrees with pymap3d (through LocalFrame) to a millimetre."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_stub.geodesy import PolynomialLonLat
from sitl_stub.world import LocalFrame

FRAME = LocalFrame(8.55, 47.40, 440.0)
FAST = PolynomialLonLat(FRAME, 5000.0)


def _metres(lon1: float, lat1: float, lon2: float, lat2: float) -> float:
    return math.hypot((lat1 - lat2) * 111_320.0, (lon1 - lon2) * 111_320.0 * math.cos(math.radians(lat1)))


@settings(max_examples=300, deadline=None)
@given(st.floats(-5000, 5000), st.floats(-5000, 5000))
def test_polynomial_matches_the_exact_frame(x: float, y: float) -> None:
    lon, lat = FAST(x, y)
    elon, elat = (float(a) for a in FRAME.to_lonlat(x, y))
    assert _metres(lon, lat, elon, elat) < 1e-3


def test_outside_its_square_it_falls_back_to_the_exact_conversion() -> None:
    lon, lat = FAST(9000.0, -7000.0)
    elon, elat = (float(a) for a in FRAME.to_lonlat(9000.0, -7000.0))
    assert (lon, lat) == (elon, elat)


def test_high_latitude_world_also_fits() -> None:
    fast = PolynomialLonLat(LocalFrame(-20.0, 78.0, 0.0), 4000.0)
    lon, lat = fast(3500.0, 3500.0)
    elon, elat = (float(a) for a in fast.frame.to_lonlat(3500.0, 3500.0))
    assert _metres(lon, lat, elon, elat) < 1e-3
