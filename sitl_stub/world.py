"""The simulator's hidden world: a search area and curved obstacles.

A world file is GeoJSON (RFC 7946, lon/lat WGS84), a FeatureCollection
with exactly one feature whose ``role`` is ``"area"`` (a Polygon with a
``home: [lon, lat, alt_m]`` property) and any number whose ``role`` is
``"obstacle"`` (Polygon or MultiPolygon, curved shapes as dense polygons).
Other features and properties are ignored (see DESIGN.md, "World file").

Everything downstream (physics, range sensor, scoring) works in the local
frame of the package: ENU metres about ``home``.  So the world is parsed
once, validated, and converted; a file that breaks a rule is refused with a
:class:`WorldError` that names the feature and the rule, because a world
that is silently "fixed" would make every score computed on it meaningless.
"""

from __future__ import annotations

import json
import math
import stat
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pymap3d
import shapely
from shapely.geometry import MultiPolygon, Point, Polygon, mapping
from shapely.geometry.base import BaseGeometry

__all__ = [
    "FeatureError",
    "HOME_ALT_RANGE_M",
    "LocalFrame",
    "MAX_WORLD_SIZE_M",
    "MIN_POLYGON_AREA_M2",
    "Obstacle",
    "World",
    "WorldError",
    "bundled_worlds",
    "diameter",
    "load_world",
    "parse_world",
    "world_path",
]

FloatArray = npt.NDArray[np.float64]

#: Sanity bound on the area's diameter.  The local frame is a tangent plane;
#: beyond a few tens of km the flat-earth physics of the stub stops being a
#: fair model, and a larger "world" is nearly always a unit mistake.
MAX_WORLD_SIZE_M = 50_000.0

#: Anything smaller is a degenerate sliver, not an obstacle anyone can map.
MIN_POLYGON_AREA_M2 = 1.0

#: Home altitudes outside this band are no take-off site on Earth: feet or
#: millimetres written by mistake, or junk (1e300 m makes the frame infinite).
HOME_ALT_RANGE_M = (-1000.0, 20_000.0)

#: Coordinates this large cannot be degrees; they are almost surely metres
#: of a projected CRS (UTM, Swiss LV95, Web Mercator) written by mistake.
_PROJECTED_HINT_MAGNITUDE = 1000.0

_WORLDS_DIR = Path(__file__).resolve().parent / "worlds"


class FeatureError(ValueError):
    """A GeoJSON file that breaks a rule; the base of WorldError and MapError.

    ``feature`` is the index of the offending feature in the file's
    ``features`` list, or None when the problem is not one feature's.
    """

    def __init__(self, message: str, feature: int | None = None) -> None:
        super().__init__(message)
        self.feature = feature


class WorldError(FeatureError):
    """A world file that breaks a rule of the world file format."""


#: Builds the exception for one broken rule, with file and feature named.
Fail = Callable[[str], FeatureError]


# --------------------------------------------------------------------------
# Local frame


@dataclass(frozen=True)
class LocalFrame:
    """ENU metres about an origin (the world's home).

    Horizontal coordinates are the orthographic projection, onto the ENU
    tangent plane, of the surface at the origin's altitude.  That makes
    :meth:`to_enu` and :meth:`to_lonlat` exact inverses of each other (a
    plain ``enu2geodetic(x, y, 0)`` would land below that surface and be off
    by ~2 mm horizontally at 5 km).  ``z`` is height above the origin's
    altitude, which is what a flat-earth simulator means by "altitude
    relative to home".

    Scalars in give numpy scalars out; arrays in give arrays of the same
    shape (float64 throughout).
    """

    lon: float
    lat: float
    alt: float = 0.0

    def to_enu(self, lon: npt.ArrayLike, lat: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Geodetic degrees -> (x east, y north) metres."""
        lon_a = np.asarray(lon, dtype=np.float64)
        lat_a = np.asarray(lat, dtype=np.float64)
        e, n, _u = pymap3d.geodetic2enu(lat_a, lon_a, self.alt, self.lat, self.lon, self.alt)
        return np.asarray(e, dtype=np.float64)[()], np.asarray(n, dtype=np.float64)[()]

    def to_lonlat(self, x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(x east, y north) metres -> geodetic degrees (lon, lat)."""
        lon, lat, _h = self._geodetic(np.asarray(x, np.float64), np.asarray(y, np.float64), 0.0)
        return lon[()], lat[()]

    def from_geodetic(
        self, lon: npt.ArrayLike, lat: npt.ArrayLike, alt: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(lon, lat, alt_m) -> (x, y, z) with z the height above the origin."""
        x, y = self.to_enu(lon, lat)
        z = np.asarray(alt, dtype=np.float64) - self.alt
        return x, y, z[()]

    def to_geodetic(
        self, x: npt.ArrayLike, y: npt.ArrayLike, z: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(x, y, z) -> (lon, lat, alt_m); the inverse of :meth:`from_geodetic`."""
        lon, lat = self.to_lonlat(x, y)
        alt = np.asarray(z, dtype=np.float64) + self.alt
        return lon, lat, alt[()]

    def geom_to_enu(self, geom: BaseGeometry) -> BaseGeometry:
        """A shapely geometry in lon/lat -> the same geometry in ENU metres."""
        return shapely.transform(geom, self._xy_to_enu)

    def geom_to_lonlat(self, geom: BaseGeometry) -> BaseGeometry:
        """A shapely geometry in ENU metres -> the same geometry in lon/lat."""
        return shapely.transform(geom, self._xy_to_lonlat)

    def _geodetic(
        self, x: FloatArray, y: FloatArray, h: float
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        # Find the up-coordinate u at which (x, y, u) lies at height alt + h.
        # The surface drops by about d^2 / (2 R) below the tangent plane, and
        # the local vertical is almost parallel to ENU up, so correcting u by
        # the height error converges by a factor ~(d/R)^2 per step: two steps
        # are far below a micrometre within the 50 km world limit.
        u = np.zeros(np.broadcast_shapes(x.shape, y.shape), dtype=np.float64)
        for _ in range(2):
            lat, lon, alt = pymap3d.enu2geodetic(x, y, u, self.lat, self.lon, self.alt)
            u = u - (np.asarray(alt) - (self.alt + h))
        lat, lon, alt = pymap3d.enu2geodetic(x, y, u, self.lat, self.lon, self.alt)
        return (
            np.asarray(lon, dtype=np.float64),
            np.asarray(lat, dtype=np.float64),
            np.asarray(alt, dtype=np.float64),
        )

    def _xy_to_enu(self, coords: FloatArray) -> FloatArray:
        x, y = self.to_enu(coords[:, 0], coords[:, 1])
        return np.column_stack([x, y])

    def _xy_to_lonlat(self, coords: FloatArray) -> FloatArray:
        lon, lat = self.to_lonlat(coords[:, 0], coords[:, 1])
        return np.column_stack([lon, lat])


# --------------------------------------------------------------------------
# World


@dataclass(frozen=True)
class Obstacle:
    """One true obstacle, in local ENU metres.

    ``id`` is the feature's integer ``id`` property when it has one, else
    the feature's index in the file, so it always points back to the file.
    """

    id: int
    name: str
    polygon: Polygon | MultiPolygon


@dataclass(frozen=True)
class World:
    """A validated world in the local frame (ENU metres about ``home``)."""

    name: str
    frame: LocalFrame
    home: tuple[float, float, float]  # lon, lat, alt_m
    area: Polygon
    obstacles: tuple[Obstacle, ...]

    @cached_property
    def obstacle_union(self) -> BaseGeometry:
        """All obstacles as one geometry (empty when there are none)."""
        return shapely.union_all([o.polygon for o in self.obstacles])

    @cached_property
    def area_lonlat(self) -> Polygon:
        return self.frame.geom_to_lonlat(self.area)

    def obstacle_lonlat(self, obstacle: Obstacle) -> Polygon | MultiPolygon:
        return self.frame.geom_to_lonlat(obstacle.polygon)

    def to_geojson(self) -> dict[str, Any]:
        """The world as a world-file FeatureCollection (lon/lat)."""
        area_props: dict[str, Any] = {"role": "area", "name": self.name, "home": list(self.home)}
        features = [_feature(self.area_lonlat, area_props)]
        for o in self.obstacles:
            props = {"role": "obstacle", "name": o.name, "id": o.id}
            features.append(_feature(self.obstacle_lonlat(o), props))
        return {"type": "FeatureCollection", "name": self.name, "features": features}


def _feature(geom: BaseGeometry, properties: dict[str, Any]) -> dict[str, Any]:
    return {"type": "Feature", "properties": properties, "geometry": _plain(mapping(geom))}


def _plain(obj: Any) -> Any:
    # shapely's mapping() gives nested tuples; JSON and == comparisons with
    # parsed files want lists.
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


# --------------------------------------------------------------------------
# Bundled worlds and loading


def bundled_worlds() -> list[str]:
    """Names of the worlds shipped in ``sitl_stub/worlds`` (sorted)."""
    return sorted(p.stem for p in _WORLDS_DIR.glob("*.geojson"))


def world_path(name: str) -> Path:
    """The file of a bundled world; ``WorldError`` if there is none."""
    path = _WORLDS_DIR / f"{name}.geojson"
    if name not in bundled_worlds():
        raise WorldError(f"no bundled world named {name!r} (bundled: {', '.join(bundled_worlds())})")
    return path


def load_world(source: str | Path) -> World:
    """Load a world from a GeoJSON file, or a bundled world by name.

    A bare name such as ``"default"`` means the bundled world of that name;
    anything with a directory part or a suffix, or any ``Path``, is a file.
    """
    if isinstance(source, str) and source in bundled_worlds() and Path(source).name == source:
        path = world_path(source)
        name = source
    else:
        path = Path(source)
        name = path.stem
    data = read_geojson(path, WorldError, what="world")
    return parse_world(data, name, source=path.name)


#: A world or map file is kilobytes to a few MB; more is no GeoJSON we made (or /dev/zero piped in),
#: and reading it whole would only fill the memory.
MAX_GEOJSON_BYTES = 64 * 1024 * 1024

#: Where a shell's process substitution, ``<(...)``, and a pipe into stdin name a pipe with a writer.
_INHERITED_PIPES = ("/dev/fd/", "/proc/self/fd/", "/dev/stdin")


def read_geojson(path: Path, error: type[FeatureError], *, what: str) -> Any:
    """Read a JSON file, turning every way it can fail into ``error``."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        hint = ""
        if what == "world":
            hint = f" (bundled worlds: {', '.join(bundled_worlds())})"
        raise error(f"{path}: {what} file not found{hint}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read {what} file: {exc.strerror or exc}") from None
    # A named FIFO with no writer blocks the open for ever, and a device never ends; the pipe of a
    # process substitution has its writer already, so it is read (up to the size limit).
    piped = stat.S_ISFIFO(mode) and str(path).startswith(_INHERITED_PIPES)
    if not stat.S_ISREG(mode) and not piped:
        raise error(f"{path}: not a regular file (a {what} file is GeoJSON text)")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_GEOJSON_BYTES + 1)
    except OSError as exc:
        raise error(f"{path}: cannot read {what} file: {exc.strerror or exc}") from None
    if len(raw) > MAX_GEOJSON_BYTES:
        raise error(f"{path}: too big for a {what} file (over {MAX_GEOJSON_BYTES // 2**20} MB)")
    try:
        text = raw.decode("utf-8-sig")  # a BOM, as some editors on Windows write (docs/formats.md)
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise error(f"{path}: JSON nested too deeply to be GeoJSON") from None
    except ValueError as exc:  # an integer of thousands of digits: Python refuses to read it
        raise error(f"{path}: not JSON we can read: {exc}") from None


# --------------------------------------------------------------------------
# Parsing and validation


def parse_world(data: Any, name: str, *, source: str | None = None) -> World:
    """Validate a parsed world file and convert it to the local frame.

    ``source`` is how messages name the file (default: ``name``).  Raises
    :class:`WorldError` on the first broken rule.
    """
    src = source if source is not None else name
    features = feature_list(data, src, WorldError, what="world")

    area_index: int | None = None
    obstacle_indices: list[int] = []
    for i, feature in enumerate(features):
        role = feature_properties(feature, i, src, WorldError).get("role")
        if role == "area":
            if area_index is not None:
                raise WorldError(
                    f"{src}: {feature_label(i, feature)}: a second area "
                    f"({feature_label(area_index, features[area_index])} is already the area; "
                    "a world has exactly one)",
                    i,
                )
            area_index = i
        elif role == "obstacle":
            obstacle_indices.append(i)
        # Any other role, or none, is somebody else's annotation: ignored.
    if area_index is None:
        raise WorldError(f'{src}: no feature with "role": "area" (a world needs exactly one)')

    area_feature = features[area_index]
    area_fail = feature_failer(src, area_index, area_feature, WorldError)
    area_ll = parse_geometry(area_feature, ("Polygon",), area_fail, what="area")
    home = _parse_home(feature_properties(area_feature, area_index, src, WorldError), area_fail)
    frame = LocalFrame(lon=home[0], lat=home[1], alt=home[2])

    area = _to_enu_checked(frame, area_ll, area_fail)
    assert isinstance(area, Polygon)
    size = diameter(area)
    if size > MAX_WORLD_SIZE_M:
        raise area_fail(
            f"area is {size / 1000:.1f} km across, more than the "
            f"{MAX_WORLD_SIZE_M / 1000:.0f} km a world may span"
        )
    home_pt = Point(0.0, 0.0)  # the frame's origin is home
    if not area.contains(home_pt):
        raise area_fail(f"home {list(home)} is not inside the area")

    obstacles: list[Obstacle] = []
    used_ids: dict[int, int] = {}
    for i in obstacle_indices:
        feature = features[i]
        fail = feature_failer(src, i, feature, WorldError)
        geom_ll = parse_geometry(feature, ("Polygon", "MultiPolygon"), fail, what="obstacle")
        geom = _to_enu_checked(frame, geom_ll, fail)
        if not area.contains_properly(geom):
            # contains_properly: touching the area's boundary is refused too,
            # so a vehicle can always fly round an obstacle inside the area.
            where = "outside" if not area.intersects(geom) else "not strictly inside"
            raise fail(f"obstacle is {where} the area")
        if geom.intersects(home_pt):
            raise fail(f"obstacle contains home {list(home)}")
        props = feature_properties(feature, i, src, WorldError)
        oid = _obstacle_id(feature, props, i)
        if oid in used_ids:
            raise fail(
                f"obstacle id {oid} is already used by "
                f"{feature_label(used_ids[oid], features[used_ids[oid]])}"
            )
        used_ids[oid] = i
        name_prop = props.get("name")
        oname = name_prop if isinstance(name_prop, str) and name_prop else f"obstacle {oid}"
        obstacles.append(Obstacle(id=oid, name=oname, polygon=geom))

    _check_disjoint(obstacles, obstacle_indices, features, src)
    return World(
        name=name,
        frame=frame,
        home=home,
        area=area,
        obstacles=tuple(obstacles),
    )


def _check_disjoint(
    obstacles: Sequence[Obstacle], indices: Sequence[int], features: Sequence[Any], src: str
) -> None:
    # Overlapping obstacles would make "which obstacle did the mapper find"
    # ambiguous for scoring; a union of them is one obstacle and should be
    # written as one.  Close-but-apart obstacles are allowed (and wanted).
    if len(obstacles) < 2:
        return
    geoms = np.array([o.polygon for o in obstacles], dtype=object)
    tree = shapely.STRtree(geoms)
    left, right = tree.query(geoms, predicate="intersects")
    pairs = sorted((int(a), int(b)) for a, b in zip(left, right, strict=True) if a < b)
    if pairs:
        a, b = pairs[0]
        ia, ib = indices[a], indices[b]
        raise WorldError(
            f"{src}: {feature_label(ib, features[ib])}: obstacle overlaps or touches "
            f"{feature_label(ia, features[ia])} (obstacles must be disjoint)",
            ib,
        )


def _obstacle_id(feature: dict[str, Any], props: dict[str, Any], index: int) -> int:
    for candidate in (props.get("id"), feature.get("id")):
        if isinstance(candidate, int) and not isinstance(candidate, bool):
            return candidate
    return index


def _parse_home(props: dict[str, Any], fail: Fail) -> tuple[float, float, float]:
    if "home" not in props:
        raise fail('area has no "home" property ([lon, lat, alt_m], where the vehicles start)')
    home = props["home"]
    values = [_float(v) for v in home] if isinstance(home, list) and all(_is_number(v) for v in home) else []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise fail(f'"home" must be [lon, lat, alt_m], three finite numbers, not {_shown(home)}')
    lon, lat, alt = values
    _check_lonlat(np.array([[lon, lat]]), "home", fail)
    low, high = HOME_ALT_RANGE_M
    if not low <= alt <= high:
        raise fail(f"home altitude {alt:g} m is out of range [{low:g}, {high:g}] m (metres, not feet or mm?)")
    return lon, lat, alt


def _to_enu_checked(
    frame: LocalFrame, geom_ll: Polygon | MultiPolygon, fail: Fail
) -> Polygon | MultiPolygon:
    geom = frame.geom_to_enu(geom_ll)
    # Validity was checked in lon/lat (so the reported point can be found in
    # the file); the projection is near-affine over a world, but a polygon
    # that is valid only by a hair could still flip, so check again.
    if not shapely.is_valid(geom):
        raise fail(f"polygon is not valid in the local frame: {shapely.is_valid_reason(geom)} (ENU m)")
    # Collinear points in lon/lat are not quite collinear on the ellipsoid,
    # so a degenerate sliver can pass the checks above with a few um^2.
    smallest = float(shapely.area(shapely.get_parts(geom)).min())
    if smallest < MIN_POLYGON_AREA_M2:
        raise fail(f"polygon encloses {smallest:.3g} m2, less than {MIN_POLYGON_AREA_M2:g} m2 (degenerate)")
    return geom


# --------------------------------------------------------------------------
# GeoJSON helpers shared with the map scorer (sitl_stub.score)


def feature_list(
    data: Any, src: str, error: type[FeatureError], *, what: str
) -> list[dict[str, Any]]:
    """Check the FeatureCollection envelope and return its features."""
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        got = data.get("type") if isinstance(data, dict) else type(data).__name__
        raise error(f"{src}: a {what} file must be a GeoJSON FeatureCollection, got {got!r}")
    features = data.get("features")
    if not isinstance(features, list):
        raise error(f'{src}: "features" must be a list')
    for i, feature in enumerate(features):
        if not isinstance(feature, dict) or feature.get("type") != "Feature":
            raise error(f"{src}: feature {i}: not a GeoJSON Feature object", i)
    return features


def feature_properties(
    feature: dict[str, Any], index: int, src: str, error: type[FeatureError]
) -> dict[str, Any]:
    props = feature.get("properties")
    if props is None:
        return {}
    if not isinstance(props, dict):
        raise error(f'{src}: feature {index}: "properties" must be an object or null', index)
    return props


def feature_label(index: int, feature: Any) -> str:
    """``feature 3 (id 7, name 'pond')``: how messages name a feature."""
    tags: list[str] = []
    props = feature.get("properties") if isinstance(feature, dict) else None
    if isinstance(props, dict):
        if "id" in props and props["id"] is not None:
            tags.append(f"id {props['id']!r}")
        elif isinstance(feature, dict) and feature.get("id") is not None:
            tags.append(f"id {feature['id']!r}")
        if isinstance(props.get("name"), str):
            tags.append(f"name {props['name']!r}")
    elif isinstance(feature, dict) and feature.get("id") is not None:
        tags.append(f"id {feature['id']!r}")
    return f"feature {index}" + (f" ({', '.join(tags)})" if tags else "")


def feature_failer(
    src: str, index: int, feature: Any, error: type[FeatureError]
) -> Callable[[str], FeatureError]:
    """A function that builds ``error`` with the file and feature named in front."""
    label = feature_label(index, feature)

    def fail(rule: str) -> FeatureError:
        return error(f"{src}: {label}: {rule}", index)

    return fail


def parse_geometry(
    feature: dict[str, Any],
    allowed: tuple[str, ...],
    fail: Fail,
    *,
    what: str,
) -> Polygon | MultiPolygon:
    """A feature's Polygon/MultiPolygon geometry, checked, in lon/lat."""
    geometry = feature.get("geometry")
    if not isinstance(geometry, dict):
        raise fail(f"{what} has no geometry (must be {' or '.join(allowed)})")
    gtype = geometry.get("type")
    if gtype not in allowed:
        raise fail(f"{what} must be a {' or '.join(allowed)}, got {gtype!r}")
    coords = geometry.get("coordinates")
    geom: Polygon | MultiPolygon
    if gtype == "Polygon":
        geom = Polygon(*_parse_polygon(coords, "", fail))
    else:
        if not isinstance(coords, list) or not coords:
            raise fail("MultiPolygon coordinates must be a non-empty list of polygons")
        geom = MultiPolygon(
            [Polygon(*_parse_polygon(c, f"polygon {k} ", fail)) for k, c in enumerate(coords)]
        )
    if not shapely.is_valid(geom):
        raise fail(f"polygon is not valid (rings must not self-intersect): {shapely.is_valid_reason(geom)}")
    if geom.area <= 0.0:
        raise fail("polygon has no area")
    return geom


def _parse_polygon(
    coords: Any, where: str, fail: Fail
) -> tuple[FloatArray, list[FloatArray]]:
    if not isinstance(coords, list) or not coords:
        raise fail(f"{where}coordinates must be a non-empty list of linear rings")
    rings = [_parse_ring(r, f"{where}ring {k}", fail) for k, r in enumerate(coords)]
    return rings[0], rings[1:]


def _parse_ring(ring: Any, where: str, fail: Fail) -> FloatArray:
    if not isinstance(ring, list):
        raise fail(f"{where} must be a list of [lon, lat] positions")
    xy: list[tuple[float, float]] = []
    for k, pos in enumerate(ring):
        if (
            not isinstance(pos, list)
            or len(pos) < 2
            or not _is_number(pos[0])
            or not _is_number(pos[1])
        ):
            raise fail(f"{where} position {k} must be [lon, lat] numbers, not {_shown(pos)}")
        xy.append((_float(pos[0]), _float(pos[1])))
    arr = np.array(xy, dtype=np.float64).reshape(-1, 2)
    _check_lonlat(arr, where, fail)
    # RFC 7946 rings repeat the first position at the end; shapely closes an
    # open ring itself, so an open ring is accepted, but it still needs three
    # distinct corners to enclose anything.
    if len(np.unique(arr, axis=0)) < 3:
        raise fail(f"{where} has fewer than 3 distinct points")
    return arr


def _check_lonlat(arr: FloatArray, where: str, fail: Fail) -> None:
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        raise fail(f"{where} position {k} is not finite: {arr[k].tolist()}")
    bad = (np.abs(arr[:, 0]) > 180.0) | (np.abs(arr[:, 1]) > 90.0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        lon, lat = (float(v) for v in arr[k])
        if max(abs(lon), abs(lat)) > _PROJECTED_HINT_MAGNITUDE:
            why = "looks like projected metres; world and map files are lon/lat degrees (WGS84, RFC 7946)"
        elif abs(lat) > 90.0 and abs(lon) <= 90.0:
            why = "latitude out of [-90, 90] (lon and lat swapped, or metres instead of degrees?)"
        else:
            why = "out of range (|lon| <= 180, |lat| <= 90)"
        label = where if where == "home" else f"{where} position {k}"
        raise fail(f"{label} [{lon!r}, {lat!r}] is not lon/lat: {why}")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _float(v: float) -> float:
    """A JSON number as a float; an integer too large for one is infinite, refused as not finite."""
    try:
        return float(v)
    except OverflowError:
        return math.inf if v > 0 else -math.inf


def _shown(v: Any) -> str:
    """``repr(v)`` cut to a length a one-line message can carry."""
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def diameter(geom: BaseGeometry) -> float:
    """Largest distance between two points of ``geom`` (metres in ENU)."""
    hull = shapely.get_coordinates(shapely.convex_hull(geom))
    if len(hull) < 2:
        return 0.0
    # The diameter is attained between hull vertices; a hull of a few
    # hundred points makes the all-pairs matrix cheap.
    d = hull[:, None, :] - hull[None, :, :]
    return float(np.sqrt((d * d).sum(axis=-1)).max())
