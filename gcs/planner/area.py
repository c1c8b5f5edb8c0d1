"""The search area, from GeoJSON (the world file's ``role: area`` feature), in local ENU metres.

Input (DESIGN.md, "World file"): a FeatureCollection with exactly one
feature whose ``properties.role`` is ``"area"``: a Polygon (holes allowed),
or a MultiPolygon of fields apart (a gcs extension: the simulator's world
takes a Polygon), with ``properties.home = [lon, lat, alt_m]``, where the
vehicles start.  A
whole world file is accepted: its obstacles are somebody else's truth
(the planner never reads them, DESIGN.md "Report") and are ignored, as are
features with any other role.

The local frame is ENU about ``home`` (`gcs.estimation.frames.LocalFrame`), so the
vehicles start at (0, 0).  Home may lie outside the area (a launch site
beside the field); the simulator's stricter rule is its own.

An area that breaks a rule raises `AreaError` naming the feature and the
rule.  This is gcs's own reader: gcs must not import ``sitl_stub``.
"""

from __future__ import annotations

import math
import re
import reprlib
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

from gcs.estimation.frames import LocalFrame, ground_distance_m

__all__ = [
    "AreaError", "SearchArea", "parse_area", "check_radius", "circle_counts",
    "MAX_AREA_SIZE_M", "MAX_CIRCLES", "MAX_HOME_DISTANCE_M", "MAX_LATTICE_CELLS",
]

#: Beyond this the flat local frame (and a one-battery swarm) stops making sense;
#: a bigger "area" is nearly always projected metres read as degrees.
MAX_AREA_SIZE_M: Final = 50_000.0

#: Home is "a launch site beside the field": an area whose farthest point is farther than this
#: from it is another site's home, or lon/lat swapped on one side (the plan was made in a flat frame
#: about a home 4,900 km off, and its legs strayed 665 m from the curves).
MAX_HOME_DISTANCE_M: Final = 50_000.0

#: Planning time grows about as n^1.5 in the circle count n and memory with n (37,000 circles of the
#: default world: 90 s and 0.8 GB); a plan past this is minutes of work and gigabytes, and a radius
#: that small is nearly always a typo or centimetres for metres.
MAX_CIRCLES: Final = 20_000
#: The covering first builds one hexagon (about 1 kB) per lattice cell of the area's bounding box,
#: so a long thin area lying across its box runs out of memory long before it has too many circles.
MAX_LATTICE_CELLS: Final = 1_000_000

_SQRT3: Final = math.sqrt(3.0)
_HEX_CELL: Final = 1.5 * _SQRT3  # one Kershner cell (a hexagon of circumradius R) is this times R^2

#: Values quoted in messages are cut short: a file may hold a huge or deeply nested one.
_SHORT = reprlib.Repr()  # keyword arguments only from Python 3.12
_SHORT.maxlevel, _SHORT.maxlist, _SHORT.maxlong, _SHORT.maxstring, _SHORT.maxother = 3, 4, 24, 40, 40
_show = _SHORT.repr


class AreaError(ValueError):
    """A search area that breaks a rule; the message names the feature and the rule."""


@dataclass(frozen=True)
class SearchArea:
    """The area in the local frame.

    ``polygon`` ENU metres (x east, y north) about ``home``; ``polygon_lonlat``
    the same in degrees as read; ``home`` (lon, lat, alt m AMSL); ``frame``
    the `LocalFrame` at home; ``name`` from the feature's ``name`` (or "area").
    """

    name: str
    home: tuple[float, float, float]
    frame: LocalFrame
    polygon: Polygon | MultiPolygon
    polygon_lonlat: Polygon | MultiPolygon

    @property
    def area_m2(self) -> float:
        return float(self.polygon.area)


def parse_area(data: Any, *, radius: float | None = None, source: str = "area") -> SearchArea:
    """The `SearchArea` of a parsed GeoJSON FeatureCollection.

    With ``radius`` (the sensor circle's, metres) the area is also refused
    when it is smaller than one circle (`check_radius`).  ``source`` names
    the input in messages (a file name).
    """
    if isinstance(data, dict) and data.get("type") == "Feature":  # as some tools save one drawn shape
        data = {"type": "FeatureCollection", "features": [data]}
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        got = _show(data.get("type")) if isinstance(data, dict) else repr(type(data).__name__)
        raise AreaError(f"{source}: must be a GeoJSON FeatureCollection holding the role 'area' feature (or that "
                        f'Feature alone), got {got}: docs/formats.md "Search area"')
    _check_crs(data.get("crs"), source)
    features = data.get("features")
    if not isinstance(features, list):
        raise AreaError(f'{source}: "features" must be a list')
    found: list[int] = []
    for i, f in enumerate(features):
        if not isinstance(f, dict) or f.get("type") != "Feature":
            raise AreaError(f"{source}: feature {i}: not a GeoJSON Feature")
        props = f.get("properties")
        if isinstance(props, dict) and props.get("role") == "area":
            found.append(i)
    if not found:
        raise AreaError(f'{source}: no feature with "role": "area" in its properties (mark the search area\'s Polygon '
                        'so, with "home": [lon, lat, alt_m] beside it; docs/formats.md "Search area")')
    if len(found) > 1:
        raise AreaError(f"{source}: features {found[0]} and {found[1]} both have role 'area' (exactly one is allowed)")
    idx = found[0]
    feature = features[idx]
    props = feature["properties"]
    label = f"{source}: feature {idx}" + (f" ({props['name']!r})" if isinstance(props.get("name"), str) else "")

    def fail(rule: str) -> AreaError:
        return AreaError(f"{label}: {rule}")

    home = _home(props, fail)
    poly_ll = _polygon(feature.get("geometry"), fail)
    # the farthest point is a corner of the hull (a few, where the ring may have thousands)
    far = max(ground_distance_m(home[0], home[1], lon, lat) for lon, lat in poly_ll.convex_hull.exterior.coords)
    if far > MAX_HOME_DISTANCE_M:
        raise fail(f"the area reaches {far / 1000:.0f} km from its home {home[0]:g},{home[1]:g}, more than "
                   f"{MAX_HOME_DISTANCE_M / 1000:.0f} km (home of another site, or lon/lat swapped?)")
    frame = LocalFrame(lon=home[0], lat=home[1], alt=home[2])
    poly = frame.geom_to_enu(poly_ll)
    assert isinstance(poly, Polygon | MultiPolygon)
    if not poly.is_valid:  # valid in degrees, flipped by the projection: only a hair-thin polygon does this
        raise fail(f"area polygon is not valid in local metres: {shapely.is_valid_reason(poly)}")
    size = _diameter(poly)
    if size > MAX_AREA_SIZE_M:
        raise fail(f"area is {size / 1000:.1f} km across, more than {MAX_AREA_SIZE_M / 1000:.0f} km (degrees and metres mixed up?)")
    name = props.get("name") if isinstance(props.get("name"), str) else "area"
    area = SearchArea(name=name, home=home, frame=frame, polygon=poly, polygon_lonlat=poly_ll)
    if radius is not None:
        check_radius(area, radius, label=label)
    return area


def check_radius(area: SearchArea, radius: float, *, label: str = "area", max_circles: int = MAX_CIRCLES) -> None:
    """Refuse a sensor radius the area cannot be planned with.

    An area smaller than one circle (pi R^2) has nothing to plan (one circle
    at home covers it); one needing more than ``max_circles`` circles
    (default `MAX_CIRCLES`: about 20 s of planning here; a larger search can
    raise it), or more than `MAX_LATTICE_CELLS` lattice cells over its
    bounding box, is refused before the covering allocates them, with the
    smallest radius that fits.
    """
    if not (radius > 0.0 and math.isfinite(radius)):
        raise AreaError(f"sensor radius must be > 0 m, got {radius!r}")
    circle = math.pi * radius * radius
    if area.area_m2 < circle:
        raise AreaError(
            f"{label}: area is {area.area_m2:.0f} m2, smaller than one sensor circle "
            f"(pi R^2 = {circle:.0f} m2 for R = {radius:g} m): nothing to plan"
        )
    circles, cells = circle_counts(area, radius)
    if circles <= max_circles and cells <= MAX_LATTICE_CELLS:
        return
    fits = _round_up(_smallest_radius(area, max_circles))
    if circles > max_circles:
        what = (f"needs {_count(circles)} sensor circles, more than the {max_circles:,} one plan may hold "
                "(--max-circles)")
    else:
        minx, miny, maxx, maxy = area.polygon.bounds
        what = (f"needs a lattice of {_count(cells)} cells over its {(maxx - minx) / 1000:.1f} x "
                f"{(maxy - miny) / 1000:.1f} km bounding box, more than {MAX_LATTICE_CELLS:,}")
    raise AreaError(f"{label}: at R = {radius:g} m the area {what}: the smallest radius that fits is {fits:g} m")


def circle_counts(area: SearchArea, radius: float) -> tuple[float, float]:
    """(circles, cells): about how many circles of ``radius`` cover the area, and an upper bound on the
    lattice cells the covering builds over its bounding box (`gcs.geometry.coverage.hex_cover`).

    Counted without building anything, so an absurd radius costs nothing.
    The circles are the lattice points within R of the area (every kept
    cell's centre is), by Steiner's formula for the area grown by R:
    (A + P R + pi R^2) / (1.5 sqrt(3) R^2).  The cells are at most
    (W / (1.5 R) + 2) columns of (H / (sqrt(3) R) + 2) rows.  Divisions, not
    squares of the radius: R^2 of a tiny R would round to 0.
    """
    poly = area.polygon
    minx, miny, maxx, maxy = poly.bounds
    circles = (area.area_m2 / radius / radius + poly.length / radius + math.pi) / _HEX_CELL
    cells = ((maxx - minx) / (1.5 * radius) + 2.0) * ((maxy - miny) / (_SQRT3 * radius) + 2.0)
    return circles, cells


def _smallest_radius(area: SearchArea, max_circles: int = MAX_CIRCLES) -> float:
    """The radius at which `circle_counts` meets the caps: both counts are quadratics in 1/R, solved for R."""
    a, p = area.area_m2, float(area.polygon.length)
    minx, miny, maxx, maxy = area.polygon.bounds
    w, h = maxx - minx, maxy - miny
    # N k R^2 = A + P R + pi R^2
    qa = max_circles * _HEX_CELL - math.pi
    r_circles = (p + math.sqrt(p * p + 4.0 * qa * a)) / (2.0 * qa)
    # M k R^2 = (W + 3 R)(H + 2 sqrt(3) R)
    qa = MAX_LATTICE_CELLS * _HEX_CELL - 6.0 * _SQRT3
    qb = 2.0 * _SQRT3 * w + 3.0 * h
    r_cells = (qb + math.sqrt(qb * qb + 4.0 * qa * w * h)) / (2.0 * qa)
    return max(r_circles, r_cells)


def _round_up(r: float) -> float:
    """``r`` rounded up to 3 significant digits (a radius to type that fits, never one that just misses)."""
    scale = 10.0 ** (math.floor(math.log10(r)) - 2)
    return math.ceil(r * (1.0 + 1e-12) / scale) * scale


def _count(n: float) -> str:
    if not math.isfinite(n):  # a radius so small that the count overflows a float
        return "more than 1e308"
    return "about " + (f"{n:,.0f}" if n < 1e15 else f"{n:.1e}")


def _finite(v: Any) -> bool:
    """A JSON number a float holds: json reads 1e400 as inf, but 10**400 written without a point as an int."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an int beyond the float range
        return False


def _home(props: dict[str, Any], fail: Any) -> tuple[float, float, float]:
    if "home" not in props:
        raise fail('area has no "home" property ([lon, lat, alt_m], where the vehicles start)')
    h = props["home"]
    if (
        not isinstance(h, list)
        or len(h) != 3
        or not all(_finite(v) for v in h)
    ):
        raise fail(f'"home" must be [lon, lat, alt_m], three finite numbers, not {_show(h)}')
    lon, lat, alt = (float(v) for v in h)
    if abs(lon) > 180.0 or abs(lat) > 90.0:
        raise fail(f'"home" [{lon}, {lat}] is not lon/lat in degrees (GeoJSON order is lon, lat)')
    return lon, lat, alt


#: The old GeoJSON "crs" member's names for lon/lat degrees (RFC 7946 dropped the member: degrees only),
#: in their spellings: urn:ogc:def:crs:OGC:1.3:CRS84, OGC:CRS84, EPSG:4326, epsg::4326, the opengis URLs
_LONLAT_CRS = re.compile(r"(.*[:/])?(crs84|4326)", re.IGNORECASE)


def _check_crs(crs: Any, source: str) -> None:
    """Refuse a file that says it is in another CRS (QGIS exports one in EPSG:3857 metres): its
    numbers are not degrees, whatever they look like."""
    if crs is None:
        return
    name = crs.get("properties", {}).get("name") if isinstance(crs, dict) and isinstance(crs.get("properties"), dict) \
        else None
    if not (isinstance(name, str) and _LONLAT_CRS.fullmatch(name.strip())):
        raise AreaError(f'{source}: "crs" is {_show(name if name is not None else crs)}; an area must be in lon/lat '
                        "degrees (RFC 7946, CRS84): reproject it to EPSG:4326 first")


def _polygon(geom: Any, fail: Any) -> Polygon | MultiPolygon:
    """The area's Polygon, or MultiPolygon (fields apart: their parts must not overlap)."""
    if not isinstance(geom, dict):
        raise fail("area has no geometry (it must be a Polygon or MultiPolygon)")
    kind = geom.get("type")
    if kind not in ("Polygon", "MultiPolygon"):
        raise fail(f"area must be a Polygon or MultiPolygon, got {_show(kind)}")
    coords = geom.get("coordinates")
    if not isinstance(coords, list) or not coords:
        raise fail(f"{kind} coordinates must be a non-empty list of {'linear rings' if kind == 'Polygon' else 'polygons'}")
    if kind == "Polygon":
        return _one_polygon(coords, fail, "")
    parts = []
    for k, rings in enumerate(coords):
        if not isinstance(rings, list) or not rings:
            raise fail(f"polygon {k} must be a non-empty list of linear rings")
        parts.append(_one_polygon(rings, fail, f"polygon {k} "))
    multi = MultiPolygon(parts)
    if not multi.is_valid:
        raise fail(f"area's polygons overlap or touch along an edge: {shapely.is_valid_reason(multi)}")
    return multi


def _one_polygon(coords: list[Any], fail: Any, where: str) -> Polygon:
    rings = []
    for k, ring in enumerate(coords):
        if not isinstance(ring, list):
            raise fail(f"{where}ring {k} must be a list of [lon, lat] positions")
        pts = []
        for j, p in enumerate(ring):
            if (
                not isinstance(p, list)
                or len(p) < 2
                or not all(_finite(v) for v in p[:2])
            ):
                raise fail(f"{where}ring {k} position {j} must be [lon, lat], two finite numbers, not {_show(p)}")
            if abs(p[0]) > 180.0 or abs(p[1]) > 90.0:
                raise fail(f"{where}ring {k} position {j} {_show(p[:2])} is not lon/lat in degrees")
            pts.append((float(p[0]), float(p[1])))
        if len(set(pts)) < 3:
            raise fail(f"{where}ring {k} has fewer than 3 distinct positions")
        rings.append(pts)
    poly = Polygon(rings[0], rings[1:])
    if not poly.is_valid:
        # is_valid_reason says where: "Self-intersection[8.54 47.40]", "Ring Self-intersection", ...
        raise fail(f"area {where}is not simple (rings must not self-intersect or cross): {shapely.is_valid_reason(poly)}")
    if poly.area <= 0.0:
        raise fail(f"area {where}encloses no area")
    return poly


def _diameter(poly: Polygon | MultiPolygon) -> float:
    hull = shapely.get_coordinates(poly.convex_hull)
    d = hull[:, None, :] - hull[None, :, :]
    return float(np.sqrt((d * d).sum(axis=-1)).max())
