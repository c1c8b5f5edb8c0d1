"""The `gcs` command end to end: plan missions, upload them to stub vehicles, read them back."""

from __future__ import annotations

import json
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
