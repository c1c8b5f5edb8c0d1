"""`gcs plan` end to end on the default world's area: files written, readable, consistent; bad input exits 2."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import pytest

from gcs.cli_plan import add_parser
from gcs.formats.qgc_plan import parse_plan
from gcs.formats.waypoints import parse_waypoints
from gcs.estimation.frames import LocalFrame
from gcs.planner.mission_items import NAV_LOITER_UNLIM, NAV_TAKEOFF, NAV_WAYPOINT

ROOT = Path(__file__).resolve().parent.parent
WORLD = ROOT / "sitl_stub" / "worlds" / "default.geojson"


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    add_parser(sub)
    return p.parse_args(["plan", *argv])


@pytest.fixture
def area_file(tmp_path: Path) -> Path:
    world = json.loads(WORLD.read_text())
    area = [f for f in world["features"] if f["properties"].get("role") == "area"]
    path = tmp_path / "area.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": area}))
    return path


def test_plan_writes_everything(area_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    args = parse(["--area", str(area_file), "--vehicles", "3", "--radius", "40", "--turn-radius", "35",
                  "--out", str(out), "--alt", "60", "--max-deviation", "1.5"])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "circles" in text and "balance" in text and "vehicle 3:" in text

    cov = json.loads((out / "coverage.geojson").read_text())
    pts = cov["features"]
    assert len(pts) > 100 and all(f["geometry"]["type"] == "Point" for f in pts)
    assert {f["properties"]["radius_m"] for f in pts} == {40.0}
    owners = [f["properties"]["vehicle"] for f in pts]
    assert set(owners) == {1, 2, 3}

    frame = LocalFrame(8.55, 47.4, 440.0)
    for v in (1, 2, 3):
        plan = parse_plan((out / f"vehicle_{v}.plan").read_text())
        wps = parse_waypoints((out / f"vehicle_{v}.waypoints").read_text())
        assert plan.planned_home == (47.4, 8.55, 440.0)
        assert wps[0].seq == 0 and wps[0].frame == 0 and wps[0].current == 1  # Mission Planner's home line
        # The same mission in both files.
        assert [(i.command, i.x, i.y, i.z) for i in wps[1:]] == [(i.command, i.x, i.y, i.z) for i in plan.items]
        assert plan.items[0].command == NAV_TAKEOFF and plan.items[-1].command == NAV_LOITER_UNLIM
        assert plan.items[1].z == 60.0
        # Every circle centre of this vehicle is a waypoint (within degE7 rounding).
        wp = np.array([[i.y / 1e7, i.x / 1e7] for i in plan.items if i.command == NAV_WAYPOINT])
        wx, wy = frame.to_enu(wp[:, 0], wp[:, 1])
        mine = np.array([f["geometry"]["coordinates"] for f in pts if f["properties"]["vehicle"] == v])
        cx, cy = frame.to_enu(mine[:, 0], mine[:, 1])
        d = np.hypot(cx[:, None] - wx[None], cy[:, None] - wy[None]).min(axis=1)
        assert d.max() < 0.05
    png = (out / "plan.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_world_file_accepted(tmp_path: Path) -> None:
    args = parse(["--area", str(WORLD), "--vehicles", "2", "--radius", "60", "--turn-radius", "40",
                  "--out", str(tmp_path), "--no-figure", "--end", "rtl", "--firmware", "px4"])
    assert args.func(args) == 0
    plan = parse_plan((tmp_path / "vehicle_2.plan").read_text())
    assert plan.firmware_type == 12 and plan.items[-1].command == 20
    assert not (tmp_path / "plan.png").exists()


@pytest.mark.parametrize(
    "content, argv, words",
    [
        (None, [], "no such file"),
        ("{not json", [], "not JSON"),
        ('{"type": "FeatureCollection", "features": []}', [], "role"),
        ("AREA", ["--radius", "5000"], "smaller than one sensor circle"),
        ("AREA", ["--spacing", "500"], "--spacing 500 m on a 30 m turn spans more than a quarter turn, more than --max-deviation 2 m allows"),
        ("AREA", ["--spacing", "30"], "--spacing 30 m on a 30 m turn strays 3.67 m from the curve"),
        # 3.3e9 circles: refused before the covering allocates 26 GiB of lattice.
        ("AREA", ["--radius", "0.01"], "sensor circles, more than the 20,000 one plan may hold "
                                       "(--max-circles): the smallest radius that fits is"),
        ("AREA", ["--radius", "20", "--max-circles", "100"], "more than the 100 one plan may hold"),
        ("BIGINT", [], "ring 0 position 0 must be [lon, lat], two finite numbers"),
        ("[" * 100_000 + "]" * 100_000, [], "nested too deeply"),
        ('{"type": "FeatureCollection", "features": [' + "1" * 5000 + "]}", [], "not readable"),
        ("FIFO", [], "not a regular file"),  # without a writer: the read had hung
        ("DIR", [], "is a directory"),
    ],
)
def test_bad_input_exits_2(tmp_path: Path, area_file: Path, capsys: pytest.CaptureFixture[str],
                           content: str | None, argv: list[str], words: str) -> None:
    path = tmp_path / "in.geojson"
    if content == "AREA":
        path = area_file
    elif content == "BIGINT":
        data = json.loads(area_file.read_text())
        data["features"][0]["geometry"]["coordinates"][0][0][0] = 10**400
        path.write_text(json.dumps(data))
    elif content == "FIFO":
        os.mkfifo(path)
    elif content == "DIR":
        path.mkdir()
    elif content is not None:
        path.write_text(content)
    base = {"--vehicles": "2", "--radius": "40", "--turn-radius": "30"}
    for k in range(0, len(argv), 2):
        base[argv[k]] = argv[k + 1]
    args = parse(["--area", str(path), "--out", str(tmp_path / "o"), "--no-figure",
                  *[x for kv in base.items() for x in kv]])
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("gcs plan: error:") and words in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()  # refused before anything is written


def test_argparse_refuses_nonsense() -> None:
    with pytest.raises(SystemExit):
        parse(["--area", "a", "--vehicles", "0", "--radius", "1", "--turn-radius", "1", "--out", "o"])
    with pytest.raises(SystemExit):
        parse(["--area", "a", "--vehicles", "2", "--radius", "-1", "--turn-radius", "1", "--out", "o"])


@pytest.mark.parametrize("option, value", [
    ("--vehicles", "256"),  # one MAVLink system id each; 10**9 once tiled 24 GB of start poses
    ("--radius", "nan"), ("--turn-radius", "inf"), ("--alt", "-5"), ("--spacing", "nan"),
    ("--max-deviation", "0"), ("--straight-spacing", "-1"), ("--acceptance", "nan"), ("--cruise-speed", "-3"),
])
def test_argparse_refuses_numbers_out_of_range(option: str, value: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = {"--area": "a", "--vehicles": "2", "--radius": "1", "--turn-radius": "1", "--out": "o", option: value}
    with pytest.raises(SystemExit) as exc:
        parse([x for kv in argv.items() for x in kv])
    assert exc.value.code == 2 and f"argument {option}: must be" in capsys.readouterr().err


def _variant(area_file: Path, tmp_path: Path, change: str) -> Path:
    data = json.loads(area_file.read_text())
    ring = data["features"][0]["geometry"]["coordinates"]
    if change == "swapped":  # lon/lat swapped in the ring, home right: a plan in a frame 5,600 km off
        data["features"][0]["geometry"]["coordinates"] = [[[b, a] for a, b in r] for r in ring]
    elif change == "crs":  # what QGIS writes for web-mercator metres
        data["crs"] = {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::3857"}}
    path = tmp_path / f"{change}.geojson"
    path.write_text(json.dumps(data), encoding="utf-8-sig" if change == "bom" else "utf-8")
    return path


@pytest.mark.parametrize(("change", "argv", "words"), [
    ("swapped", [], "the area reaches 5654 km from its home 8.55,47.4, more than 50 km"),
    ("crs", [], "an area must be in lon/lat degrees (RFC 7946, CRS84): reproject it to EPSG:4326"),
    ("none", ["--vehicles", "200", "--radius", "200"], "--vehicles 200: the area takes 14 circle(s) of R 200 m"),
    ("none", ["--straight-spacing", "0.01"], "vehicle 1's mission: 489496 items, more than a MAVLink mission holds (65535 with home)"),
    ("none", ["--max-deviation", "0.005"], "--max-deviation must exceed 0.01 m"),  # not the setting's own name
])
def test_plans_that_would_mislead_are_refused_before_any_file(
        tmp_path: Path, area_file: Path, capsys: pytest.CaptureFixture[str], change: str, argv: list[str],
        words: str) -> None:
    base = {"--vehicles": "2", "--radius": "60", "--turn-radius": "40"}
    base.update(zip(argv[::2], argv[1::2]))
    args = parse(["--area", str(_variant(area_file, tmp_path, change)), "--out", str(tmp_path / "o"), "--no-figure",
                  *[x for kv in base.items() for x in kv]])
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("gcs plan: error:") and words in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_a_replan_into_the_same_folder_leaves_no_mission_of_the_last_plan(
        tmp_path: Path, area_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    bom = _variant(area_file, tmp_path, "bom")  # a BOM, as Windows editors write, is read
    for n in ("4", "2"):
        args = parse(["--area", str(bom), "--vehicles", n, "--radius", "60", "--turn-radius", "40",
                      "--out", str(out), "--no-figure"])
        assert args.func(args) == 0
    assert sorted(p.name for p in out.iterdir()) == ["coverage.geojson", "vehicle_1.plan", "vehicle_1.waypoints",
                                                     "vehicle_2.plan", "vehicle_2.waypoints"]
    assert "removed vehicle_3.plan, vehicle_3.waypoints, vehicle_4.plan, vehicle_4.waypoints" in capsys.readouterr().out
    # Names this command never writes are the user's: kept.
    for name in ("vehicle_007.plan", "vehicle_7.plan.bak", "vehicle_x.waypoints", "vehicle_\u00b2.plan"):
        (out / name).write_text("mine")
    args = parse(["--area", str(bom), "--vehicles", "1", "--radius", "60", "--turn-radius", "40", "--out", str(out),
                  "--no-figure"])
    assert args.func(args) == 0
    assert {"vehicle_007.plan", "vehicle_7.plan.bak", "vehicle_x.waypoints", "vehicle_\u00b2.plan"} <= \
        {p.name for p in out.iterdir()} and not (out / "vehicle_2.plan").exists()


def test_a_tight_deviation_is_planned_and_a_path_is_quoted_as_given(
        tmp_path: Path, area_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The chain's own check measures against the curve sampled every 0.5 m: a 0.2 m plan read 0.25 m.
    args = parse(["--area", str(area_file), "--vehicles", "2", "--radius", "150", "--turn-radius", "40",
                  "--max-deviation", "0.2", "--out", str(tmp_path / "o"), "--no-figure"])
    assert args.func(args) == 0
    missing = tmp_path / "altitude_m.geojson"  # a settings name in a path is not rewritten to an option's
    args = parse(["--area", str(missing), "--vehicles", "2", "--radius", "60", "--turn-radius", "40",
                  "--out", str(tmp_path / "o2"), "--no-figure"])
    assert args.func(args) == 2 and f"{missing}: no such file" in capsys.readouterr().err


@pytest.mark.parametrize(("option", "value"), [("--alt", "100000"), ("--acceptance", "1e9"), ("--cruise-speed", "1e9")])
def test_values_no_mission_means_are_refused(option: str, value: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = {"--area": "a", "--vehicles": "2", "--radius": "1", "--turn-radius": "1", "--out": "o", option: value}
    with pytest.raises(SystemExit):
        parse([x for kv in argv.items() for x in kv])
    assert f"argument {option}: must be at most" in capsys.readouterr().err
