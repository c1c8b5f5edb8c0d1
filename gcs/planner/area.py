"""The search area, from GeoJSON (the world file's ``role: area`` feature), in local ENU metres.

Input (DESIGN.md, "World file"): a FeatureCollection with exactly one
feature whose ``properties.role`` is ``"area"``: a Polygon (holes allowed)
with ``properties.home = [lon, lat, alt_m]``, where the vehicles start.  A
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
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import shapely
from shapely.geometry import Polygon

from gcs.estimation.frames import LocalFrame

__all__ = ["AreaError", "SearchArea", "parse_area", "check_radius", "MAX_AREA_SIZE_M"]

#: Beyond this the flat local frame (and a one-battery swarm) stops making sense;
#: a bigger "area" is nearly always projected metres read as degrees.
MAX_AREA_SIZE_M: Final = 50_000.0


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
    polygon: Polygon
    polygon_lonlat: Polygon

    @property
    def area_m2(self) -> float:
        return float(self.polygon.area)


def parse_area(data: Any, *, radius: float | None = None, source: str = "area") -> SearchArea:
    """The `SearchArea` of a parsed GeoJSON FeatureCollection.

    With ``radius`` (the sensor circle's, metres) the area is also refused
    when it is smaller than one circle (`check_radius`).  ``source`` names
    the input in messages (a file name).
    """
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        got = data.get("type") if isinstance(data, dict) else type(data).__name__
        raise AreaError(f"{source}: must be a GeoJSON FeatureCollection holding the role 'area' feature, got {got!r}")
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
        raise AreaError(f'{source}: no feature with "role": "area" (the search area must be marked so)')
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
    frame = LocalFrame(lon=home[0], lat=home[1], alt=home[2])
    poly = frame.geom_to_enu(poly_ll)
    assert isinstance(poly, Polygon)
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


def check_radius(area: SearchArea, radius: float, *, label: str = "area") -> None:
    """Refuse an area smaller than one sensor circle (pi R^2): one circle at home would cover it, nothing to plan."""
    if not (radius > 0.0 and math.isfinite(radius)):
        raise AreaError(f"sensor radius must be > 0 m, got {radius!r}")
    circle = math.pi * radius * radius
    if area.area_m2 < circle:
        raise AreaError(
            f"{label}: area is {area.area_m2:.0f} m2, smaller than one sensor circle "
            f"(pi R^2 = {circle:.0f} m2 for R = {radius:g} m): nothing to plan"
        )


def _home(props: dict[str, Any], fail: Any) -> tuple[float, float, float]:
    if "home" not in props:
        raise fail('area has no "home" property ([lon, lat, alt_m], where the vehicles start)')
    h = props["home"]
    if (
        not isinstance(h, list)
        or len(h) != 3
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in h)
    ):
        raise fail(f'"home" must be [lon, lat, alt_m], three finite numbers, not {h!r}')
    lon, lat, alt = (float(v) for v in h)
    if abs(lon) > 180.0 or abs(lat) > 90.0:
        raise fail(f'"home" [{lon}, {lat}] is not lon/lat in degrees (GeoJSON order is lon, lat)')
    return lon, lat, alt


def _polygon(geom: Any, fail: Any) -> Polygon:
    if not isinstance(geom, dict):
        raise fail("area has no geometry (it must be a Polygon)")
    if geom.get("type") != "Polygon":
        raise fail(f"area must be a Polygon, got {geom.get('type')!r}")
    coords = geom.get("coordinates")
    if not isinstance(coords, list) or not coords:
        raise fail("Polygon coordinates must be a non-empty list of linear rings")
    rings = []
    for k, ring in enumerate(coords):
        if not isinstance(ring, list):
            raise fail(f"ring {k} must be a list of [lon, lat] positions")
        pts = []
        for j, p in enumerate(ring):
            if (
                not isinstance(p, list)
                or len(p) < 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in p[:2])
            ):
                raise fail(f"ring {k} position {j} must be [lon, lat] numbers, not {p!r}")
            if abs(p[0]) > 180.0 or abs(p[1]) > 90.0:
                raise fail(f"ring {k} position {j} {p[:2]} is not lon/lat in degrees")
            pts.append((float(p[0]), float(p[1])))
        if len(set(pts)) < 3:
            raise fail(f"ring {k} has fewer than 3 distinct positions")
        rings.append(pts)
    poly = Polygon(rings[0], rings[1:])
    if not poly.is_valid:
        # is_valid_reason says where: "Self-intersection[8.54 47.40]", "Ring Self-intersection", ...
        raise fail(f"area polygon is not simple (rings must not self-intersect or cross): {shapely.is_valid_reason(poly)}")
    if poly.area <= 0.0:
        raise fail("area polygon encloses no area")
    return poly


def _diameter(poly: Polygon) -> float:
    hull = shapely.get_coordinates(poly.convex_hull)
    d = hull[:, None, :] - hull[None, :, :]
    return float(np.sqrt((d * d).sum(axis=-1)).max())
