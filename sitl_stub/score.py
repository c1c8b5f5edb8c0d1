"""Score a ground station's map against the world's ground truth.

The map file is the ``gcs`` output of DESIGN.md ("Map file"): a
FeatureCollection of lon/lat Polygons, one per mapped obstacle.  Only the
geometry is scored; the other properties (``id``, ``vertices``, ``arcs``,
...) are optional here, so any tool's polygons can be scored the same way.

Matching works on overlap areas in the world's local frame:

* a map polygon whose overlap with all true obstacles is under
  :data:`FALSE_POSITIVE_OVERLAP` of its own area is a false positive;
* otherwise it is matched to the true obstacle it overlaps most, and also to
  every other one it overlaps *significantly* (at least
  :data:`SIGNIFICANT_OVERLAP` of the smaller of the two areas).  A polygon
  matched to two or more obstacles is *merged* (the mapper fused obstacles
  that are apart); an obstacle matched by two or more polygons is *split*.

Per obstacle, the union of its matched polygons is compared with the truth
by IoU and by the Hausdorff distance of the boundaries.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from sitl_stub.world import (
    FeatureError,
    World,
    diameter,
    feature_failer,
    feature_list,
    load_world,
    parse_geometry,
    read_geojson,
)

__all__ = [
    "FALSE_POSITIVE_OVERLAP",
    "HAUSDORFF_STEP_M",
    "SIGNIFICANT_OVERLAP",
    "MapError",
    "ObstacleScore",
    "ScoreReport",
    "format_table",
    "hausdorff",
    "parse_map",
    "score_files",
    "score_map",
]

#: A map polygon with less than this fraction of its area on true obstacles
#: is a false positive: it mostly maps free space.
FALSE_POSITIVE_OVERLAP = 0.10
#: An overlap counts for matching when it is at least this fraction of the
#: smaller of (map polygon, true obstacle): relative to the smaller one so a
#: small true obstacle swallowed by a big merged polygon still counts, and a
#: big polygon grazing a neighbour by a metre does not.
SIGNIFICANT_OVERLAP = 0.10
#: Boundaries are resampled to this spacing before the Hausdorff distance.
#: Like GEOS's discrete Hausdorff, it measures from the vertices of one
#: boundary to the other's segments, so a sparse polygon (a 4-corner
#: building, a coarse map) would hide its worst point between vertices;
#: 0.25 m bounds that error by 0.125 m.
HAUSDORFF_STEP_M = 0.25


class MapError(FeatureError):
    """A map file that is not a FeatureCollection of lon/lat Polygons."""


@dataclass(frozen=True)
class ObstacleScore:
    """How well one true obstacle was mapped.

    ``hausdorff_m`` and ``hausdorff_rel`` are None when it was not found;
    ``map_features`` are indices into the map file's ``features``.
    """

    id: int
    name: str
    found: bool
    iou: float
    hausdorff_m: float | None
    size_m: float
    hausdorff_rel: float | None
    pieces: int
    map_features: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["map_features"] = list(self.map_features)
        return d


@dataclass(frozen=True)
class ScoreReport:
    """Scores per true obstacle plus totals.

    ``mean_iou`` averages over all true obstacles, missed ones counting 0;
    a world without obstacles scores 1.0 (nothing to miss; false positives
    are counted separately).
    """

    world: str
    map_polygons: int
    obstacles: tuple[ObstacleScore, ...]
    found: int
    total: int
    split: int
    merged: int
    false_positives: int
    mean_iou: float
    max_hausdorff_m: float | None
    false_positive_features: tuple[int, ...]
    merged_features: tuple[int, ...]
    # map polygons farther than OUTSIDE_M from the world's area: a map of another place, or lon/lat swapped
    outside_area: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "world": self.world,
            "map_polygons": self.map_polygons,
            "found": self.found,
            "total": self.total,
            "split": self.split,
            "merged": self.merged,
            "false_positives": self.false_positives,
            "mean_iou": self.mean_iou,
            "max_hausdorff_m": self.max_hausdorff_m,
            "false_positive_features": list(self.false_positive_features),
            "merged_features": list(self.merged_features),
            "outside_area": self.outside_area,
            "obstacles": [o.to_dict() for o in self.obstacles],
        }


def parse_map(world: World, map_fc: Any, *, source: str = "map") -> list[tuple[int, Polygon]]:
    """The map's polygons in the world's local frame, with feature indices."""
    features = feature_list(map_fc, source, MapError, what="map")
    polygons: list[tuple[int, Polygon]] = []
    for i, feature in enumerate(features):
        fail = feature_failer(source, i, feature, MapError)
        geom_ll = parse_geometry(feature, ("Polygon",), fail, what="map feature")
        geom = world.frame.geom_to_enu(geom_ll)
        if not shapely.is_valid(geom):
            raise fail(f"polygon is not valid in the local frame: {shapely.is_valid_reason(geom)}")
        assert isinstance(geom, Polygon)
        polygons.append((i, geom))
    return polygons


def score_map(world: World, map_fc: Any, *, source: str = "map") -> ScoreReport:
    """Score a parsed map FeatureCollection against ``world``'s obstacles."""
    parsed = parse_map(world, map_fc, source=source)
    feat_idx = np.array([i for i, _ in parsed], dtype=np.int64)
    maps = np.array([g for _, g in parsed], dtype=object)
    truths = np.array([o.polygon for o in world.obstacles], dtype=object)
    n_map, n_truth = len(maps), len(truths)

    overlap = np.zeros((n_map, n_truth), dtype=np.float64)
    if n_map and n_truth:
        mi, ti = shapely.STRtree(truths).query(maps, predicate="intersects")
        overlap[mi, ti] = shapely.area(shapely.intersection(maps[mi], truths[ti]))
    map_area = shapely.area(maps) if n_map else np.zeros(0)
    truth_area = shapely.area(truths) if n_truth else np.zeros(0)

    # True obstacles are disjoint (the world loader refuses overlaps), so the
    # row sum is the map polygon's area on obstacles, counted once.
    false_pos = overlap.sum(axis=1) < FALSE_POSITIVE_OVERLAP * map_area
    significant = (overlap > 0.0) & (
        overlap >= SIGNIFICANT_OVERLAP * np.minimum(map_area[:, None], truth_area[None, :])
    )
    matched = significant.copy()
    if n_map and n_truth:
        matched[np.arange(n_map), overlap.argmax(axis=1)] = True
    matched[false_pos] = False
    merged_rows = ~false_pos & (significant.sum(axis=1) >= 2)

    scores: list[ObstacleScore] = []
    for j, obstacle in enumerate(world.obstacles):
        rows = np.flatnonzero(matched[:, j])
        features = tuple(int(k) for k in feat_idx[rows])
        scores.append(_score_obstacle(obstacle.id, obstacle.name, obstacle.polygon, maps[rows], features))

    hausdorffs = [s.hausdorff_m for s in scores if s.hausdorff_m is not None]
    return ScoreReport(
        world=world.name,
        map_polygons=n_map,
        obstacles=tuple(scores),
        found=sum(s.found for s in scores),
        total=len(scores),
        split=sum(s.pieces > 1 for s in scores),
        merged=int(merged_rows.sum()),
        false_positives=int(false_pos.sum()),
        mean_iou=float(np.mean([s.iou for s in scores])) if scores else 1.0,
        max_hausdorff_m=max(hausdorffs) if hausdorffs else None,
        false_positive_features=tuple(int(k) for k in feat_idx[false_pos]),
        merged_features=tuple(int(k) for k in feat_idx[merged_rows]),
        outside_area=int(np.sum(shapely.distance(maps, world.area) > OUTSIDE_M)) if n_map else 0,
    )


def _score_obstacle(
    oid: int,
    name: str,
    truth: Polygon | MultiPolygon,
    pieces: np.ndarray,
    features: tuple[int, ...],
) -> ObstacleScore:
    size = diameter(truth)
    if len(pieces) == 0:
        return ObstacleScore(oid, name, False, 0.0, None, size, None, 0, ())
    mapped: BaseGeometry = shapely.union_all(pieces)
    union_area = shapely.area(shapely.union(mapped, truth))
    iou = float(shapely.area(shapely.intersection(mapped, truth)) / union_area)
    hd = hausdorff(mapped.boundary, truth.boundary)
    return ObstacleScore(
        id=oid,
        name=name,
        found=True,
        iou=iou,
        hausdorff_m=hd,
        size_m=size,
        hausdorff_rel=hd / size if size > 0 else None,
        pieces=len(pieces),
        map_features=features,
    )


def hausdorff(a: BaseGeometry, b: BaseGeometry, step: float = HAUSDORFF_STEP_M) -> float:
    """Hausdorff distance of two linear geometries, densified to ``step``.

    The same quantity as ``shapely.hausdorff_distance(segmentize(a, step),
    segmentize(b, step))``, but nearest-segment queries on an STRtree make
    it O(n log m) instead of GEOS's O(n m): a map discretised to 0.05 m
    (DESIGN.md) has ~8000 points per obstacle, which took ~0.2 s each.
    """
    return max(_directed_hausdorff(a, b, step), _directed_hausdorff(b, a, step))


def _directed_hausdorff(a: BaseGeometry, b: BaseGeometry, step: float) -> float:
    points = shapely.points(shapely.get_coordinates(shapely.segmentize(a, step)))
    segments = _segments(b)
    if len(points) == 0 or len(segments) == 0:
        return float("inf")
    _, dist = shapely.STRtree(segments).query_nearest(points, return_distance=True, all_matches=False)
    return float(dist.max())


def _segments(lines: BaseGeometry) -> np.ndarray:
    coords, part = shapely.get_coordinates(shapely.get_parts(lines), return_index=True)
    same = part[1:] == part[:-1]  # consecutive points of one part only
    return shapely.linestrings(np.stack([coords[:-1][same], coords[1:][same]], axis=1))


def score_files(world_path: str | Path, map_path: str | Path) -> ScoreReport:
    """Load a world (a file or a bundled name) and a map file, and score.

    Raises ``WorldError`` / ``MapError`` (both ``ValueError``) with the file
    and feature named, including for files that are missing or not JSON.
    """
    world = load_world(world_path)
    path = Path(map_path)
    data = read_geojson(path, MapError, what="map")
    return score_map(world, data, source=path.name)


OUTSIDE_M = 1000.0


def format_table(report: ScoreReport) -> str:
    """A plain-text table for the terminal."""
    header = f"{'id':>4}  {'name':<16} {'found':<5} {'pieces':>6} {'IoU':>6} {'Hausdorff m':>11} {'size m':>7} {'rel':>6}"
    lines = [f"world {report.world!r}: {report.map_polygons} map polygon(s)", header, "-" * len(header)]
    for s in report.obstacles:
        hd = f"{s.hausdorff_m:11.2f}" if s.hausdorff_m is not None else f"{'-':>11}"
        rel = f"{s.hausdorff_rel:6.3f}" if s.hausdorff_rel is not None else f"{'-':>6}"
        lines.append(
            f"{s.id:>4}  {s.name[:16]:<16} {'yes' if s.found else 'no':<5} {s.pieces:>6} "
            f"{s.iou:6.3f} {hd} {s.size_m:7.1f} {rel}"
        )
    lines.append("-" * len(header))
    max_hd = f"{report.max_hausdorff_m:.2f} m" if report.max_hausdorff_m is not None else "-"
    lines.append(
        f"found {report.found}/{report.total}  split {report.split}  merged {report.merged}  "
        f"false positives {report.false_positives}  mean IoU {report.mean_iou:.3f}  "
        f"max Hausdorff {max_hd}"
    )
    if report.outside_area:
        lines.append(f"note: {report.outside_area} of the map's polygons lie over {OUTSIDE_M / 1e3:.0f} km outside "
                     f"the world's area: a map of another world, or lon/lat swapped?")
    return "\n".join(lines)
