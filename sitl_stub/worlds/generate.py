"""Generate the bundled worlds: ``python -m sitl_stub.worlds.generate``.

Deterministic (no randomness): running it again rewrites the same files.
All worlds sit near Zurich (home lon 8.55, lat 47.40, alt 440 m), their
areas are about 1 km across with home 70-95 m inside the southern edge, and
every curved boundary is a dense polygon with a point every ~2 m.  Layout
rules, checked here before anything is written: obstacles are >= 100 m apart
(a fixed-wing with a 40 m turn radius fits between them) except one
deliberate close pair, >= 60 m inside the area boundary, and >= 50 m from
home.

Worlds:

* ``default`` - a mix: ``pond`` (ellipse 110 x 70 m), ``kidney`` (concave bean,
  150 x 87 m, bay ~19 m deep), ``hall`` (building 90 x 45 m, 10 m corner radius),
  ``barn`` (70 x 45 m, 8 m corners) and ``silo`` (circle, 50 m across) 12 m
  apart so that from afar they look like one obstacle, and ``copse``
  (superellipse 100 x 70 m).
* ``convex`` - convex curved shapes only: ``tank`` (circle 60 m), ``lake``
  (ellipse 140 x 80 m), ``plaza`` (squircle 90 m), ``dome`` (ellipse
  80 x 110 m), ``pad`` (superellipse 120 x 70 m).
* ``concave`` - ``kidney``, ``horseshoe`` (C shape 150 m across, a 30 m
  thick band with rounded ends), ``star`` (five rounded lobes, ~140 m
  across, ~11 m tip radius), ``crescent`` (110 m, tips rounded to 4 m).
* ``thin`` - ``arc_wall`` (12 m thick, 200 m along a 110 m radius arc),
  ``s_wall`` (9 m thick sine-shaped wall over 200 m), ``needle`` (ellipse
  220 x 14 m), ``bent_fence`` (8 m thick quarter circle of radius 60 m).
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.polygon import orient

from sitl_stub.world import LocalFrame, parse_world

FloatArray = npt.NDArray[np.float64]

HOME = (8.55, 47.40, 440.0)
SPACING_M = 2.0  # boundary point spacing of curved obstacles
DECIMALS = 8  # 1e-8 deg is ~1 mm: far below anything the stub can sense
MIN_GAP_M = 100.0
MIN_BOUNDARY_M = 60.0
MIN_HOME_CLEARANCE_M = 50.0
CLOSE_GAP_M = (8.0, 15.0)

OUT_DIR = Path(__file__).resolve().parent


# --------------------------------------------------------------------------
# Shapes in local ENU metres


def _resample(ring: FloatArray, spacing: float = SPACING_M) -> FloatArray:
    """Equal arc-length points along a closed ring (open, no repeat)."""
    closed = np.vstack([ring, ring[:1]]) if not np.array_equal(ring[0], ring[-1]) else ring
    seg = np.hypot(*np.diff(closed, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(12, round(cum[-1] / spacing))
    s = np.linspace(0.0, cum[-1], n, endpoint=False)
    return np.column_stack([np.interp(s, cum, closed[:, 0]), np.interp(s, cum, closed[:, 1])])


def _place(xy: FloatArray, cx: float, cy: float, rot_deg: float) -> FloatArray:
    c, s = math.cos(math.radians(rot_deg)), math.sin(math.radians(rot_deg))
    return np.column_stack([cx + c * xy[:, 0] - s * xy[:, 1], cy + s * xy[:, 0] + c * xy[:, 1]])


def _polygon(xy: FloatArray) -> Polygon:
    # Dense sampling first, then equal spacing, so the stored points lie on
    # the curve whatever the parametrisation's speed was.
    return orient(Polygon(_resample(xy)), 1.0)


def _theta(n: int = 4000) -> FloatArray:
    return np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)


def ellipse(cx: float, cy: float, a: float, b: float, rot: float = 0.0) -> Polygon:
    t = _theta()
    return _polygon(_place(np.column_stack([a * np.cos(t), b * np.sin(t)]), cx, cy, rot))


def superellipse(cx: float, cy: float, a: float, b: float, n: float, rot: float = 0.0) -> Polygon:
    t = _theta()
    c, s = np.cos(t), np.sin(t)
    x = a * np.sign(c) * np.abs(c) ** (2.0 / n)
    y = b * np.sign(s) * np.abs(s) ** (2.0 / n)
    return _polygon(_place(np.column_stack([x, y]), cx, cy, rot))


def polar(
    cx: float, cy: float, radius: Callable[[FloatArray], FloatArray], rot: float = 0.0,
    x_scale: float = 1.0,
) -> Polygon:
    # A positive radius function gives a star-shaped, hence simple, curve.
    t = _theta()
    r = radius(t)
    return _polygon(_place(np.column_stack([x_scale * r * np.cos(t), r * np.sin(t)]), cx, cy, rot))


def rounded_rect(cx: float, cy: float, w: float, h: float, r: float, rot: float = 0.0) -> Polygon:
    core = shapely.box(-(w / 2 - r), -(h / 2 - r), w / 2 - r, h / 2 - r)
    ring = np.asarray(core.buffer(r, quad_segs=128).exterior.coords)
    return _polygon(_place(ring, cx, cy, rot))


def thick_line(xy: FloatArray, half_width: float) -> Polygon:
    ring = np.asarray(LineString(xy).buffer(half_width, quad_segs=64).exterior.coords)
    return _polygon(ring)


def arc_points(cx: float, cy: float, r: float, a0: float, a1: float, n: int = 2000) -> FloatArray:
    t = np.linspace(a0, a1, n)
    return np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)])


def kidney(cx: float, cy: float, rot: float = 0.0) -> Polygon:
    # An ellipse 150 x 96 m with a 45 m disc biting 28 m into its +y side,
    # then opened by 10 m so the bay's lips are rounded, not cusps: a bean
    # about 150 x 87 m with a concave bay ~19 m deep.
    body = affinity.scale(Point(0.0, 0.0).buffer(1.0, quad_segs=512), 75.0, 48.0)
    bite = Point(0.0, 48.0 + 45.0 - 28.0).buffer(45.0, quad_segs=512)
    bean = body.difference(bite).buffer(-10.0, quad_segs=64).buffer(10.0, quad_segs=64)
    assert isinstance(bean, Polygon)
    return _polygon(_place(np.asarray(bean.exterior.coords), cx, cy, rot))


def star(cx: float, cy: float, rot: float = 0.0) -> Polygon:
    # r = R (1 + a cos 5t): lobes with ~11 m tip radius, ~6 m valleys.
    return polar(cx, cy, lambda t: 55.0 * (1.0 + 0.25 * np.cos(5.0 * t)), rot)


def horseshoe(cx: float, cy: float, rot: float = 0.0) -> Polygon:
    # A 270 degree band, mean radius 55 m, 30 m thick, rounded ends; the
    # opening (about 48 m between the ends) faces -y before rotation.
    xy = arc_points(0.0, 0.0, 55.0, -math.pi / 4, 5 * math.pi / 4)
    return _polygon(_place(np.asarray(thick_line(xy, 15.0).exterior.coords), cx, cy, rot))


def crescent(cx: float, cy: float, rot: float = 0.0) -> Polygon:
    moon = Point(0.0, 0.0).buffer(55.0, quad_segs=256).difference(
        Point(22.0, 12.0).buffer(46.0, quad_segs=256)
    )
    # Open by 4 m to round the cusps: a real obstacle has no zero-width tip.
    moon = moon.buffer(-4.0, quad_segs=64).buffer(4.0, quad_segs=64)
    assert isinstance(moon, Polygon)
    return _polygon(_place(np.asarray(moon.exterior.coords), cx, cy, rot))


# --------------------------------------------------------------------------
# Worlds


@dataclass(frozen=True)
class Spec:
    name: str
    description: str
    area: list[tuple[float, float]]
    obstacles: list[tuple[str, str, Polygon]]  # name, shape, polygon
    close_pairs: frozenset[frozenset[str]] = frozenset()


def specs() -> list[Spec]:
    default = Spec(
        "default",
        "a mix of convex, concave, building-like and a close pair",
        [(-480, -80), (0, -95), (470, -70), (510, 420), (450, 800), (-460, 780), (-520, 380)],
        [
            ("pond", "ellipse 110 x 70 m", ellipse(-300, 260, 55, 35, 25)),
            ("kidney", "bean 150 x 87 m", kidney(0, 300, 10)),
            ("hall", "rounded rectangle 90 x 45 m, r 10 m", rounded_rect(300, 250, 90, 45, 10, -20)),
            ("barn", "rounded rectangle 70 x 45 m, r 8 m", rounded_rect(-120, 600, 70, 45, 8)),
            # 12 m gap from the barn's east wall: one blob from afar.
            ("silo", "circle 50 m", ellipse(-120 + 35 + 12 + 25, 600, 25, 25)),
            ("copse", "superellipse 100 x 70 m", superellipse(280, 590, 50, 35, 3, 10)),
        ],
        frozenset({frozenset({"barn", "silo"})}),
    )
    convex = Spec(
        "convex",
        "convex curved obstacles",
        [(-500, -80), (500, -80), (500, 800), (-500, 800)],
        [
            ("tank", "circle 60 m", ellipse(-300, 250, 30, 30)),
            ("lake", "ellipse 140 x 80 m", ellipse(20, 280, 70, 40, 30)),
            ("plaza", "squircle 90 m", superellipse(300, 260, 45, 45, 4, 15)),
            ("dome", "ellipse 80 x 110 m", ellipse(-220, 590, 40, 55)),
            ("pad", "superellipse 120 x 70 m", superellipse(200, 600, 60, 35, 2.5, -15)),
        ],
    )
    concave = Spec(
        "concave",
        "concave curved obstacles",
        [(-500, -90), (490, -80), (520, 790), (0, 850), (-510, 780)],
        [
            ("kidney", "bean 150 x 87 m", kidney(-280, 280, -15)),
            ("horseshoe", "C shape 150 m, band 30 m", horseshoe(40, 300, 200)),
            ("star", "five rounded lobes ~140 m", star(310, 270, 8)),
            ("crescent", "crescent 110 m", crescent(-80, 610, 30)),
        ],
    )
    thin = Spec(
        "thin",
        "thin curved walls and a needle",
        [(-490, -80), (500, -70), (490, 820), (-500, 810)],
        [
            (
                "arc_wall",
                "wall 12 m thick, 200 m along an arc of radius 110 m",
                thick_line(arc_points(-250, 200, 110, math.pi / 2 - 0.909, math.pi / 2 + 0.909), 6.0),
            ),
            (
                "s_wall",
                "sine wall 9 m thick over 200 m",
                thick_line(_sine(100.0, 300.0, 280.0, 30.0), 4.5),
            ),
            ("needle", "ellipse 220 x 14 m", ellipse(-60, 600, 110, 7, 10)),
            (
                "bent_fence",
                "wall 8 m thick, quarter circle of radius 60 m",
                thick_line(arc_points(250, 560, 60, 0.0, math.pi / 2), 4.0),
            ),
        ],
    )
    return [default, convex, concave, thin]


def _sine(x0: float, x1: float, y0: float, amp: float) -> FloatArray:
    x = np.linspace(x0, x1, 2000)
    return np.column_stack([x, y0 + amp * np.sin(2 * math.pi * (x - x0) / (x1 - x0))])


def check_layout(spec: Spec) -> None:
    """Refuse a layout a 40 m turn-radius fixed-wing could not fly."""
    area = Polygon(spec.area)
    home = Point(0.0, 0.0)
    for name, _shape, poly in spec.obstacles:
        if not poly.is_valid:
            raise AssertionError(f"{spec.name}/{name}: {shapely.is_valid_reason(poly)}")
        if (d := poly.distance(area.exterior)) < MIN_BOUNDARY_M or not area.contains(poly):
            raise AssertionError(f"{spec.name}/{name}: {d:.1f} m from the area boundary")
        if (d := poly.distance(home)) < MIN_HOME_CLEARANCE_M:
            raise AssertionError(f"{spec.name}/{name}: {d:.1f} m from home")
    for i, (na, _, a) in enumerate(spec.obstacles):
        for nb, _, b in spec.obstacles[i + 1 :]:
            d = a.distance(b)
            if frozenset({na, nb}) in spec.close_pairs:
                if not CLOSE_GAP_M[0] <= d <= CLOSE_GAP_M[1]:
                    raise AssertionError(f"{spec.name}: close pair {na}/{nb} gap {d:.1f} m")
            elif d < MIN_GAP_M:
                raise AssertionError(f"{spec.name}: {na}/{nb} only {d:.1f} m apart")


def _lonlat_ring(frame: LocalFrame, xy: FloatArray) -> list[list[float]]:
    lon, lat = frame.to_lonlat(xy[:, 0], xy[:, 1])
    ring = [[round(float(a), DECIMALS), round(float(b), DECIMALS)] for a, b in zip(lon, lat, strict=True)]
    if ring[0] != ring[-1]:
        ring.append(ring[0])
    return ring


def build(spec: Spec) -> dict[str, Any]:
    """The world-file FeatureCollection of one spec."""
    check_layout(spec)
    frame = LocalFrame(*HOME)
    area = orient(Polygon(spec.area), 1.0)  # RFC 7946: exterior rings counterclockwise
    features: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "properties": {"role": "area", "name": spec.name, "home": list(HOME)},
            "geometry": {
                "type": "Polygon",
                "coordinates": [_lonlat_ring(frame, np.asarray(area.exterior.coords)[:-1])],
            },
        }
    ]
    for k, (name, shape, poly) in enumerate(spec.obstacles, start=1):
        features.append(
            {
                "type": "Feature",
                "properties": {"role": "obstacle", "id": k, "name": name, "shape": shape},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [_lonlat_ring(frame, np.asarray(poly.exterior.coords)[:-1])],
                },
            }
        )
    fc = {
        "type": "FeatureCollection",
        "name": spec.name,
        "description": spec.description,
        "features": features,
    }
    parse_world(fc, spec.name)  # the rounded file must still be a valid world
    return fc


def dumps(fc: dict[str, Any]) -> str:
    # One position per line: readable diffs without a 2 MB single line.
    text = json.dumps(fc, indent=2)
    text = re.sub(r"\[\s+(-?[0-9.eE+-]+),\s+(-?[0-9.eE+-]+)\s+\]", r"[\1, \2]", text)
    return text + "\n"


def build_all() -> dict[str, dict[str, Any]]:
    return {spec.name: build(spec) for spec in specs()}


def main(out_dir: Path = OUT_DIR) -> list[Path]:
    written: list[Path] = []
    for name, fc in build_all().items():
        path = out_dir / f"{name}.geojson"
        path.write_text(dumps(fc), encoding="utf-8")
        written.append(path)
    return written


if __name__ == "__main__":
    for p in main():
        print(p, file=sys.stdout)
