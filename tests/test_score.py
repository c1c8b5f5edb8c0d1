"""Scoring a map FeatureCollection against a world's ground truth."""

from __future__ import annotations

import contextlib
import json
import math
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from shapely import affinity
from shapely.geometry import Point, Polygon, box, mapping
from shapely.geometry.base import BaseGeometry

from sitl_stub import world as world_module
from sitl_stub.score import (
    MapError,
    ScoreReport,
    format_table,
    hausdorff,
    score_files,
    score_map,
)
from sitl_stub.world import LocalFrame, World, load_world, parse_world

HOME = (8.55, 47.40, 440.0)


def as_map(world: World, polygons: list[BaseGeometry], **props: Any) -> dict[str, Any]:
    """A map file as gcs writes it: lon/lat Polygons with a few properties."""
    features = []
    for k, p in enumerate(polygons):
        geom = json.loads(json.dumps(mapping(world.frame.geom_to_lonlat(p))))
        features.append({"type": "Feature", "properties": {"id": k, **props}, "geometry": geom})
    return {"type": "FeatureCollection", "features": features}


def circle_world(radius: float = 40.0) -> World:
    """One dense circle (a point every ~1 m) 300 m north of home."""
    frame = LocalFrame(*HOME)
    n = math.ceil(2 * math.pi * radius)
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    truth = Polygon(np.column_stack([radius * np.cos(t), 300 + radius * np.sin(t)]))
    area = box(-500, -100, 500, 900)
    data = {
        "type": "FeatureCollection",
        "features": [
            {"type": "Feature", "properties": {"role": "area", "home": list(HOME)},
             "geometry": mapping(frame.geom_to_lonlat(area))},
            {"type": "Feature", "properties": {"role": "obstacle", "name": "disc", "id": 1},
             "geometry": mapping(frame.geom_to_lonlat(truth))},
        ],
    }
    return parse_world(json.loads(json.dumps(data)), "circle")


@pytest.fixture(scope="module")
def default() -> World:
    return load_world("default")


@pytest.mark.parametrize("name", ["default", "thin"])
def test_truth_scores_perfectly(name: str) -> None:
    world = load_world(name)
    report = score_map(world, as_map(world, [o.polygon for o in world.obstacles]))
    assert report.found == report.total == len(world.obstacles)
    assert report.false_positives == report.split == report.merged == 0
    assert report.mean_iou == pytest.approx(1.0, abs=1e-6)
    for s in report.obstacles:
        assert s.found and s.pieces == 1
        assert s.iou == pytest.approx(1.0, abs=1e-6)
        assert s.hausdorff_m is not None and s.hausdorff_m < 1e-3
        assert s.hausdorff_rel is not None and s.hausdorff_rel < 1e-4
    assert report.max_hausdorff_m is not None and report.max_hausdorff_m < 1e-3


def test_shifted_copy_gives_the_expected_lower_iou() -> None:
    r, d = 40.0, 10.0
    world = circle_world(r)
    truth = world.obstacles[0].polygon
    report = score_map(world, as_map(world, [affinity.translate(truth, d, 0.0)]))
    # Two discs of radius r with centres d apart.
    lens = 2 * r * r * math.acos(d / (2 * r)) - d / 2 * math.sqrt(4 * r * r - d * d)
    expected = lens / (2 * math.pi * r * r - lens)
    s = report.obstacles[0]
    assert s.found and s.iou == pytest.approx(expected, abs=2e-3)
    assert s.hausdorff_m == pytest.approx(d, abs=0.05)
    assert s.size_m == pytest.approx(2 * r, abs=0.01)
    assert s.hausdorff_rel == pytest.approx(d / (2 * r), abs=1e-3)
    assert report.false_positives == 0


def test_grown_copy_hausdorff_is_the_offset() -> None:
    world = circle_world()
    truth = world.obstacles[0].polygon
    report = score_map(world, as_map(world, [truth.buffer(2.0, quad_segs=32)]))
    assert report.obstacles[0].hausdorff_m == pytest.approx(2.0, abs=0.02)


def test_sparse_map_polygon_is_densified() -> None:
    # A square inscribed in the truth circle: its worst point is mid-edge,
    # where neither polygon has a vertex of the other's nearest segment.
    world = circle_world(40.0)
    square = Polygon([(40, 300), (0, 340), (-40, 300), (0, 260)])
    s = score_map(world, as_map(world, [square])).obstacles[0]
    assert s.hausdorff_m == pytest.approx(40 - 40 / math.sqrt(2), abs=0.15)


def test_extra_far_polygon_is_one_false_positive(default: World) -> None:
    polys = [o.polygon for o in default.obstacles] + [Point(-350, 0).buffer(15)]
    report = score_map(default, as_map(default, polys))
    assert report.false_positives == 1
    assert report.false_positive_features == (len(polys) - 1,)
    assert report.found == report.total
    assert report.mean_iou == pytest.approx(1.0, abs=1e-6)


def test_polygon_mostly_off_an_obstacle_is_a_false_positive() -> None:
    world = circle_world(40.0)
    graze = box(38.0, 280.0, 238.0, 320.0)  # 200 x 40 m, a sliver on the disc
    report = score_map(world, as_map(world, [graze]))
    assert report.false_positives == 1 and report.found == 0


def test_split_obstacle_counts_as_split(default: World) -> None:
    target = default.obstacles[1]  # the kidney
    minx, miny, maxx, maxy = target.polygon.bounds
    mid = (minx + maxx) / 2
    west = target.polygon.intersection(box(minx - 1, miny - 1, mid, maxy + 1))
    east = target.polygon.intersection(box(mid, miny - 1, maxx + 1, maxy + 1))
    others = [o.polygon for o in default.obstacles if o is not target]
    report = score_map(default, as_map(default, [west, east, *others]))
    s = report.obstacles[1]
    assert s.pieces == 2 and s.found and s.map_features == (0, 1)
    assert s.iou == pytest.approx(1.0, abs=1e-6)
    assert report.split == 1 and report.merged == 0 and report.false_positives == 0


def test_merging_the_close_pair_counts_as_merged(default: World) -> None:
    by_name = {o.name: o for o in default.obstacles}
    pair = shapely.union(by_name["barn"].polygon, by_name["silo"].polygon).convex_hull
    rest = [o.polygon for o in default.obstacles if o.name not in ("barn", "silo")]
    report = score_map(default, as_map(default, [pair, *rest]))
    assert report.merged == 1 and report.merged_features == (0,)
    scores = {s.name: s for s in report.obstacles}
    assert scores["barn"].found and scores["silo"].found
    assert scores["silo"].iou < 0.5
    assert report.split == 0 and report.false_positives == 0


def test_empty_map_finds_nothing(default: World) -> None:
    report = score_map(default, {"type": "FeatureCollection", "features": []})
    assert report.found == 0 and report.total == len(default.obstacles)
    assert report.false_positives == report.split == report.merged == 0
    assert report.mean_iou == 0.0 and report.max_hausdorff_m is None
    assert all(not s.found and s.hausdorff_m is None and s.pieces == 0 for s in report.obstacles)
    assert "found 0/6" in format_table(report)


def test_optional_properties_may_be_missing(default: World) -> None:
    fc = as_map(default, [o.polygon for o in default.obstacles])
    for f in fc["features"]:
        f["properties"] = None
    assert score_map(default, fc).found == len(default.obstacles)


def test_report_to_dict_is_json_and_table_lists_obstacles(default: World) -> None:
    report = score_map(default, as_map(default, [o.polygon for o in default.obstacles[:3]]))
    d = json.loads(json.dumps(report.to_dict()))
    assert d["found"] == 3 and d["total"] == 6 and len(d["obstacles"]) == 6
    assert set(d["obstacles"][0]) >= {"id", "name", "found", "iou", "hausdorff_m", "size_m", "hausdorff_rel", "pieces"}
    table = format_table(report)
    for o in default.obstacles:
        assert o.name in table
    assert "found 3/6" in table


@pytest.mark.parametrize(
    "data, fragment",
    [
        ([], "must be a GeoJSON FeatureCollection"),
        ({"type": "Feature"}, "must be a GeoJSON FeatureCollection"),
        ({"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"id": 4},
          "geometry": {"type": "Point", "coordinates": [8.55, 47.4]}}]},
         "feature 0 (id 4): map feature must be a Polygon, got 'Point'"),
        ({"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {},
          "geometry": {"type": "MultiPolygon", "coordinates": []}}]},
         "feature 0: map feature must be a Polygon, got 'MultiPolygon'"),
        ({"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"id": 2},
          "geometry": None}]}, "feature 0 (id 2): map feature has no geometry"),
        # ENU metres written where lon/lat belong: a likely gcs bug.
        ({"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {},
          "geometry": {"type": "Polygon", "coordinates": [[[1200.0, 300.0], [1300.0, 300.0],
                                                            [1300.0, 400.0], [1200.0, 300.0]]]}}]},
         "looks like projected metres"),
    ],
)
def test_bad_maps_are_refused(default: World, data: Any, fragment: str) -> None:
    with pytest.raises(MapError) as info:
        score_map(default, data, source="map.geojson")
    assert str(info.value).startswith("map.geojson: ")
    assert fragment in str(info.value)
    assert isinstance(info.value, ValueError)


def test_self_intersecting_map_polygon_is_refused(default: World) -> None:
    bowtie = {"type": "Polygon", "coordinates": [[[8.550, 47.402], [8.551, 47.403], [8.551, 47.402],
                                                  [8.550, 47.403], [8.550, 47.402]]]}
    fc = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"id": 9}, "geometry": bowtie}]}
    with pytest.raises(MapError, match=r"feature 0 \(id 9\): polygon is not valid"):
        score_map(default, fc)


def test_score_files(tmp_path: Path, default: World) -> None:
    map_path = tmp_path / "map.geojson"
    map_path.write_text(json.dumps(as_map(default, [o.polygon for o in default.obstacles])))
    report = score_files("default", map_path)
    assert isinstance(report, ScoreReport) and report.found == report.total
    with pytest.raises(MapError, match="map file not found"):
        score_files("default", tmp_path / "nope.geojson")
    (tmp_path / "bad.geojson").write_text("{")
    with pytest.raises(MapError, match="bad.geojson: not JSON: .* line 1 column 2"):
        score_files("default", tmp_path / "bad.geojson")


def test_hausdorff_agrees_with_shapely() -> None:
    a = Point(0, 0).buffer(30, quad_segs=4).boundary
    b = shapely.box(-25, -28, 31, 22).difference(shapely.box(-5, -5, 5, 5)).boundary
    expected = shapely.hausdorff_distance(shapely.segmentize(a, 0.25), shapely.segmentize(b, 0.25))
    assert hausdorff(a, b) == pytest.approx(expected, abs=1e-9)


def test_a_bom_is_skipped(tmp_path: Path, default: World) -> None:
    # docs/formats.md: a UTF-8 BOM is skipped (gcs reads these files so too)
    map_path = tmp_path / "map.geojson"
    map_path.write_bytes(b"\xef\xbb\xbf" + json.dumps(as_map(default, [o.polygon for o in default.obstacles])).encode())
    world_path = tmp_path / "world.geojson"
    world_path.write_bytes(b"\xef\xbb\xbf" + (Path(__file__).parents[1] / "sitl_stub/worlds/default.geojson").read_bytes())
    report = score_files(str(world_path), map_path)
    assert report.found == report.total


@pytest.mark.timeout(20)
def test_fifos_and_devices_are_refused(tmp_path: Path) -> None:
    fifo = tmp_path / "map.geojson"
    os.mkfifo(fifo)  # no writer: opening it would block for ever
    with pytest.raises(MapError, match="map.geojson: not a regular file"):
        score_files("default", fifo)
    with pytest.raises(MapError, match="/dev/zero: not a regular file"):
        score_files("default", Path("/dev/zero"))


@pytest.mark.timeout(20)
def test_a_process_substitution_pipe_is_read_up_to_a_limit(monkeypatch: pytest.MonkeyPatch, request: pytest.FixtureRequest,
                                                           default: World) -> None:
    world_size = (Path(__file__).parents[1] / "sitl_stub/worlds/default.geojson").stat().st_size
    # padded past the world file, so that the limit below refuses the map only
    text = json.dumps(as_map(default, [o.polygon for o in default.obstacles])).encode().ljust(2 * world_size)

    def pipe() -> Path:  # what bash's <(cat map.geojson) hands the command
        r, w = os.pipe()
        request.addfinalizer(lambda: os.close(r))

        def write() -> None:  # more than a pipe holds: written as it is read
            with contextlib.suppress(BrokenPipeError), os.fdopen(w, "wb") as f:
                f.write(text)  # refused as too big: the reader stopped

        threading.Thread(target=write, daemon=True).start()
        return Path(f"/dev/fd/{r}")

    assert score_files("default", pipe()).found == len(default.obstacles)
    monkeypatch.setattr(world_module, "MAX_GEOJSON_BYTES", len(text) - 1)
    with pytest.raises(MapError, match="too big for a map file"):
        score_files("default", pipe())
