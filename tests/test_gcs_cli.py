"""The `gcs` command end to end: plan missions, upload them to stub vehicles, read them back."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def gcs(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def planned(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plan")
    world = json.loads((ROOT / "sitl_stub/worlds/default.geojson").read_text())
    area = {"type": "FeatureCollection",
            "features": [f for f in world["features"] if f["properties"].get("role") == "area"]}
    (out / "area.geojson").write_text(json.dumps(area))
    r = gcs("plan", "--area", str(out / "area.geojson"), "--vehicles", "2", "--radius", "60", "--turn-radius", "40",
            "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def _body(path: Path) -> list[list[str]]:
    """The .waypoints lines after home, without the seq column."""
    return [line.split("\t")[1:] for line in path.read_text().splitlines()[2:]]


@pytest.mark.e2e
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_plan_upload_download_roundtrip(stub, planned: Path, tmp_path: Path, autopilot: str) -> None:
    s = stub("--autopilot", autopilot)
    url = f"udpin:127.0.0.1:{s.port}"
    up = gcs("mission", "upload", "--connect", url, "--sysid", "1", str(planned / "vehicle_1.waypoints"))
    assert up.returncode == 0, up.stderr
    assert "uploaded" in up.stdout and "items" in up.stderr  # progress goes to stderr
    back = tmp_path / "back.waypoints"
    down = gcs("mission", "download", "--connect", url, "--sysid", "1", str(back))
    assert down.returncode == 0, down.stderr
    assert _body(back) == _body(planned / "vehicle_1.waypoints")
    up_plan = gcs("mission", "upload", "--connect", url, str(planned / "vehicle_2.plan"))
    assert up_plan.returncode == 0, up_plan.stderr
    show = gcs("mission", "show", "--connect", url)
    assert show.returncode == 0 and len(show.stdout.splitlines()) > 10
    clear = gcs("mission", "clear", "--connect", url)
    assert clear.returncode == 0 and "cleared" in clear.stdout


def test_clear_errors(tmp_path: Path) -> None:
    r = gcs("mission", "upload", "--connect", "udpin:nope", str(tmp_path / "x.plan"))
    assert r.returncode == 2 and "accepted forms" in r.stderr
    r = gcs("mission", "clear", "--connect", "udpin:127.0.0.1:1", "--sysid", "3", "--timeout", "0.5")
    assert r.returncode == 1 and "no heartbeat from sysid 3" in r.stderr
    bad = tmp_path / "bad.waypoints"
    bad.write_text("QGC WPL 110\n0\t1\t0\tsixteen\n")
    r = gcs("mission", "show", str(bad))
    assert r.returncode != 0 and "line 2" in r.stderr
    # A plan without a geoFence, uploaded as a fence, had emptied the vehicle's fence ("uploaded 0 fence items").
    empty = tmp_path / "no_fence.plan"
    empty.write_text(json.dumps({**FENCE_PLAN, "geoFence": {"version": 2, "circles": [], "polygons": []}}))
    r = gcs("mission", "upload", "--connect", "udpin:127.0.0.1:1", "--type", "fence", str(empty), "--timeout", "0.5")
    assert r.returncode == 2 and "no geoFence to upload; the vehicle's are left as they are" in r.stderr, r.stderr
    assert "gcs mission clear --type fence" in r.stderr


FENCE_PLAN = {
    "fileType": "Plan", "version": 1, "groundStation": "test",
    "mission": {"version": 2, "firmwareType": 12, "vehicleType": 1, "plannedHomePosition": [47.3977, 8.5456, 488.0],
                "items": []},
    "geoFence": {"version": 2, "breachReturn": [47.3981, 8.5449, 60.0],
                 "polygons": [{"inclusion": True, "version": 1,
                               "polygon": [[47.396, 8.543], [47.396, 8.548], [47.400, 8.548], [47.400, 8.543]]},
                              {"inclusion": False, "version": 1,
                               "polygon": [[47.397, 8.545], [47.397, 8.546], [47.398, 8.5455]]}],
                 "circles": [{"inclusion": False, "version": 1, "circle": {"center": [47.3985, 8.544], "radius": 30.0}}]},
    "rallyPoints": {"version": 2, "points": [[47.3979, 8.5451, 40.0], [47.3990, 8.5470, 55.0]]},
}


@pytest.mark.e2e
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_fence_and_rally_go_up_and_come_back_as_the_plan_had_them(stub, tmp_path: Path, autopilot: str) -> None:
    s = stub("--autopilot", autopilot)
    url = f"udpin:127.0.0.1:{s.port}"
    plan = tmp_path / "fence.plan"
    plan.write_text(json.dumps(FENCE_PLAN))
    for kind, count in (("fence", 9), ("rally", 2)):
        up = gcs("mission", "upload", "--connect", url, "--type", kind, str(plan))
        assert up.returncode == 0, up.stderr
        assert f"uploaded {count} {kind} items to" in up.stdout  # no home item in a fence or rally points
        back = tmp_path / f"back-{kind}.plan"
        down = gcs("mission", "download", "--connect", url, "--type", kind, str(back))
        assert down.returncode == 0, down.stderr
        got = json.loads(back.read_text())
        if kind == "fence":
            assert got["geoFence"]["polygons"] == [
                {**p, "polygon": [[pytest.approx(c, abs=1e-7) for c in v] for v in p["polygon"]]}
                for p in FENCE_PLAN["geoFence"]["polygons"]]
            (c,) = got["geoFence"]["circles"]
            assert c["inclusion"] is False and c["circle"]["radius"] == 30.0
            assert got["geoFence"]["breachReturn"] == [pytest.approx(v, abs=1e-6) for v in (47.3981, 8.5449, 60.0)]
            assert got["mission"]["items"] == [] and got["mission"]["firmwareType"] == (12 if autopilot == "px4" else 3)
        else:
            assert [[pytest.approx(c, abs=1e-6) for c in p] for p in got["rallyPoints"]["points"]] == \
                FENCE_PLAN["rallyPoints"]["points"]
        # The same items in MAVProxy's form: a .waypoints file numbered from 0, no home line.
        wp = tmp_path / f"back-{kind}.waypoints"
        assert gcs("mission", "download", "--connect", url, "--type", kind, str(wp)).returncode == 0
        lines = wp.read_text().splitlines()
        assert lines[0] == "QGC WPL 110" and len(lines) == 1 + count and lines[1].startswith("0\t")
        again = gcs("mission", "upload", "--connect", url, "--type", kind, str(wp))
        assert again.returncode == 0 and f"uploaded {count} {kind} items" in again.stdout, again.stderr
    # The mission itself was not touched by either.
    show = gcs("mission", "show", "--connect", url)
    assert show.returncode == 0 and len(show.stdout.splitlines()) == 1
    # A fence downloaded into a site's plan replaces its fence only: the plan's mission and rally stay.
    site = tmp_path / "site.plan"
    site.write_text(json.dumps({**FENCE_PLAN, "geoFence": {"version": 2, "circles": [], "polygons": []},
                                "mission": {**FENCE_PLAN["mission"], "items": [
                                    {"type": "SimpleItem", "autoContinue": True, "command": 16, "doJumpId": 1,
                                     "frame": 3, "params": [0, 0, 0, None, 47.3979, 8.5452, 50]}]}}))
    assert gcs("mission", "download", "--connect", url, "--type", "fence", str(site)).returncode == 0
    merged = json.loads(site.read_text())
    assert len(merged["geoFence"]["polygons"]) == 2 and len(merged["mission"]["items"]) == 1
    assert len(merged["rallyPoints"]["points"]) == 2
    # A mission's waypoints are no fence: refused before any link opens.
    mission = tmp_path / "mission.waypoints"
    mission.write_text("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\t47.3979\t8.5452\t50\t1\n")
    wrong = gcs("mission", "upload", "--connect", url, "--type", "fence", str(mission))
    assert wrong.returncode == 2 and "which a fence does not hold" in wrong.stderr


def test_a_bad_mission_file_is_one_line_before_any_link_opens(tmp_path: Path) -> None:
    cases = {
        "empty.waypoints": "",
        "v120.waypoints": "QGC WPL 120\n",
        "inf.waypoints": "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.1\t8.5\tinf\t1\n",
        "lat.waypoints": "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t123.0\t8.5\t40\t1\n",
        "flag.waypoints": "QGC WPL 110\n0\t2\t0\t16\t0\t0\t0\t0\t47.1\t8.5\t40\t1\n",
        "huge.plan": '{"fileType": "Plan", "version": 1, "mission": {"version": 2, "cruiseSpeed": 1' + "0" * 400 + "}}",
        "deep.plan": "[" * 100_000,
    }
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "binary.plan").write_bytes(bytes(range(256)))
    os.mkfifo(tmp_path / "fifo.plan")  # no writer: the read had hung
    for f in sorted(tmp_path.iterdir()):
        # udpin on a port nobody sends to: were the file read after the heartbeat wait, this would time out.
        r = gcs("mission", "upload", "--connect", "udpin:127.0.0.1:9", "--timeout", "30", str(f), timeout=20)
        assert r.returncode == 2, (f.name, r.stderr)
        assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"gcs: {f}: "), (f.name, r.stderr)
        assert "Traceback" not in r.stderr
    bom = tmp_path / "bom.waypoints"
    bom.write_text("\ufeffQGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.1\t8.5\t40\t1\n"  # line 0: home
                   "1\t0\t3\t16\t0\t0\t0\t0\tnan\tnan\t40\t1\n", encoding="utf-8")
    r = gcs("mission", "show", str(bom))
    assert r.returncode == 0 and "nan" in r.stdout and "214.748" not in r.stdout, r.stdout + r.stderr
    r = gcs("mission", "download", "--connect", "udpin:127.0.0.1:9", str(tmp_path / "no" / "such.plan"))
    assert r.returncode == 2 and "no directory" in r.stderr


@pytest.mark.e2e
def test_signing_key_from_the_command_line(stub) -> None:
    s = stub("--signing-key", "mysecret")
    url = f"udpin:127.0.0.1:{s.port}"
    unsigned = gcs("mission", "show", "--connect", url, "--retries", "1")
    assert unsigned.returncode == 1 and "--signing-key" in unsigned.stderr
    signed = gcs("mission", "show", "--connect", url, "--signing-key", "mysecret")
    assert signed.returncode == 0, signed.stderr


@pytest.mark.e2e
def test_sigterm_ends_a_watch_with_its_final_map(stub, tmp_path: Path) -> None:
    import signal
    import time

    s = stub()
    out = tmp_path / "m.geojson"
    proc = subprocess.Popen([sys.executable, "-m", "gcs", "watch", "--connect", f"udpin:127.0.0.1:{s.port}",
                             "--map", str(out), "--map-every", "1000"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    proc.send_signal(signal.SIGTERM)
    from tests.conftest import communicate_or_kill

    _, err = communicate_or_kill(proc)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert json.loads(out.read_text())["type"] == "FeatureCollection"
    assert "map:" in err and "Traceback" not in err


def test_an_upload_far_from_the_vehicle_is_warned_of(capsys: pytest.CaptureFixture[str]) -> None:
    import math
    from types import SimpleNamespace

    from gcs.cli import _warn_far_items
    from gcs.protocol.mission import MissionItemInt

    boulder = [MissionItemInt(1, 3, 22, 0, 1, 15.0, 0.0, 0.0, math.nan, 400150000, -1052700000, 50.0),
               MissionItemInt(2, 3, 16, 0, 1, 0.0, 10.0, 0.0, math.nan, 400160000, -1052710000, 50.0)]
    zurich = SimpleNamespace(lat=47.4, lon=8.55)
    _warn_far_items(boulder, zurich, Path("boulder.plan"), 1)
    err = capsys.readouterr().err
    assert "boulder.plan's item 1 is 8" in err and "km from sysid 1 (47.40000, 8.55000): a plan of another site?" in err
    _warn_far_items(boulder, SimpleNamespace(lat=40.02, lon=-105.27), Path("boulder.plan"), 1)  # on site
    _warn_far_items(boulder, SimpleNamespace(lat=math.nan, lon=math.nan), Path("boulder.plan"), 1)  # no fix yet
    _warn_far_items(boulder, SimpleNamespace(lat=0.0, lon=0.0), Path("boulder.plan"), 1)  # what comes before one
    # A gimbal's pitch (92 deg) and a camera's trigger distance in PARAM5 are no position: not read as one
    # (the pitch had crashed the upload in the distance's arithmetic).
    gimbal = MissionItemInt(1, 3, 1000, 0, 1, 0.0, 0.0, 0.0, 0.0, 92, 0, 0.0)
    camera = MissionItemInt(1, 3, 206, 0, 1, 0.0, 0.0, 0.0, 0.0, 1, 0, 0.0)
    _warn_far_items([gimbal, camera], zurich, Path("gimbal.waypoints"), 1)
    assert capsys.readouterr().err == ""


def test_an_option_error_is_one_line_that_names_the_help() -> None:
    # argparse's usage block above it (nine lines for `gcs plan`) buried the one line that mattered.
    for argv, words in ((["watch", "--interval", "-1"], "gcs watch: error: argument --interval: must be"),
                        (["plan", "--area", "a.geojson"], "gcs plan: error: the following arguments are required")):
        r = gcs(*argv)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith(words), r.stderr
        assert r.stderr.rstrip().endswith(f"(see gcs {argv[0]} --help)")


def test_a_plan_for_the_other_firmware_is_warned_of(planned: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from gcs.cli import _warn_firmware, read_mission

    plan = planned / "vehicle_1.plan"  # `gcs plan`'s default firmware: ArduPilot (3)
    for_plan = read_mission(plan)[1]
    _warn_firmware(plan, for_plan, 12, 1, "PX4")
    assert f"{plan} was planned for ardupilot (firmwareType 3); sysid 1 is PX4" in capsys.readouterr().err
    _warn_firmware(plan, for_plan, 3, 1, "ArduPilot")
    wps = planned / "vehicle_1.waypoints"
    _warn_firmware(wps, read_mission(wps)[1], 12, 1, "PX4")  # no firmware in a .waypoints
    assert capsys.readouterr().err == ""
