"""`gcs replay`'s checks of what it was given and warnings on what it found: an empty --out, two
vehicles on one sysid, a vehicle far from the map's origin, no global fix, no autopilot."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from gcs.cli import main as gcs_main
from gcs.link.tlog import TlogWriter
from gcs.protocol.dialect import mavlink as M


def test_an_empty_out_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                 monkeypatch: pytest.MonkeyPatch) -> None:
    # Path('') is '.': an unset "$OUT" wrote the three outputs into the current directory.
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        gcs_main(["replay", str(tmp_path / "x.tlog"), "--out", "", "--quiet"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "argument --out: an empty directory name" in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def _fixes(w: TlogWriter, enc: M.MAVLink, t0: float, n: int, lat: float = 47.4, boot_ms: int = 0,
           lon: float = 8.55, local: bool = False) -> None:
    """``n`` heartbeats and fixes of the vehicle ``enc`` speaks for, 0.1 s apart from boot time ``boot_ms``."""
    for i in range(n):
        t_ms = boot_ms + 100 * i
        fix = M.MAVLink_local_position_ned_message(t_ms, 0.1 * i, 0.0, -20.0, 1.0, 0.0, 0.0) if local else \
            M.MAVLink_global_position_int_message(t_ms, round((lat + 1e-6 * i) * 1e7), round(lon * 1e7), 490000,
                                                  50000, 100, 0, 0, 0)
        for msg in (M.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3), fix):
            w.write(msg.pack(enc), t0 + i * 0.1)
            enc.seq = (enc.seq + 1) & 0xFF


def _replay(tlog: Path, out: Path, *extra: str) -> int:
    return gcs_main(["replay", str(tlog), "--out", str(out), "--quiet", *extra])


def test_replay_json_counts_each_vehicles_reboots(tmp_path: Path) -> None:
    tlog = tmp_path / "twice.tlog"
    enc = M.MAVLink(None, 3, 1)
    with TlogWriter(tlog) as w:  # one flight, then the vehicle rebooted and flew again
        _fixes(w, enc, 1e9, 100, boot_ms=60_000)
        _fixes(w, enc, 1e9 + 20, 100, boot_ms=1_000)
    assert _replay(tlog, tmp_path / "out") == 0
    summary = json.loads((tmp_path / "out" / "replay.json").read_text())
    assert summary["reboots"] == {"3": 1}


@pytest.mark.parametrize("boot_ms_b", [3_600_000, 0])  # their boot clocks an hour apart, or as one
def test_two_vehicles_on_one_sysid_are_said(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            boot_ms_b: int) -> None:
    tlog = tmp_path / "clash.tlog"
    a, b = M.MAVLink(None, 1, 1), M.MAVLink(None, 1, 1)
    with TlogWriter(tlog) as w:
        for i in range(200):
            for enc, boot_ms, lat in ((a, 0, 47.40), (b, boot_ms_b, 47.41)):
                msg = M.MAVLink_global_position_int_message(boot_ms + 100 * i, round(lat * 1e7), 85500000, 490000,
                                                            50000, 0, 0, 0, 0)
                w.write(msg.pack(enc), 1e9 + 0.1 * i)
                enc.seq = (enc.seq + 1) & 0xFF
    assert _replay(tlog, tmp_path / "out") == 0
    err = capsys.readouterr().err
    assert "gcs replay: warning: vehicle 1: " in err and "(two vehicles with one sysid?)" in err
    assert err.count("\n") == 1


def test_one_vehicle_heard_on_two_links_is_no_sysid_clash(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # `gcs watch --connect A --connect B` (or MAVProxy with two masters) logs each frame once per link:
    # copies, sequence number and all, had been said to be two vehicles with one sysid.
    tlog = tmp_path / "two_links.tlog"
    enc = M.MAVLink(None, 1, 1)
    with TlogWriter(tlog) as w:
        for i in range(300):
            frame = M.MAVLink_global_position_int_message(100 * i, 474000000 + 10 * i, 85500000, 490000, 50000,
                                                          0, 0, 0, 0).pack(enc)
            enc.seq = (enc.seq + 1) & 0xFF
            w.write(frame, 1e9 + 0.1 * i)
            w.write(frame, 1e9 + 0.1 * i + 0.002)
    assert _replay(tlog, tmp_path / "out") == 0
    assert "sysid" not in capsys.readouterr().err
    assert json.loads((tmp_path / "out" / "replay.json").read_text())["rejected"] == {"1": {"copy": 300}}


def test_a_reboot_is_no_sysid_clash(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tlog = tmp_path / "twice.tlog"
    enc = M.MAVLink(None, 1, 1)
    with TlogWriter(tlog) as w:
        for k in range(12):  # a dozen power cycles: one refused message each
            _fixes(w, enc, 1e9 + 20 * k, 100, boot_ms=60_000)
    assert _replay(tlog, tmp_path / "out") == 0
    assert "sysid" not in capsys.readouterr().err
    assert json.loads((tmp_path / "out" / "replay.json").read_text())["reboots"] == {"1": 11}


def test_a_vehicle_far_from_the_maps_origin_is_said_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tlog = tmp_path / "far.tlog"
    with TlogWriter(tlog) as w:
        _fixes(w, M.MAVLink(None, 1, 1), 1e9, 50, lat=47.4)
        _fixes(w, M.MAVLink(None, 2, 1), 1e9, 50, lat=49.4)  # 222 km north: another area
    assert _replay(tlog, tmp_path / "out") == 0
    err = capsys.readouterr().err
    assert err.count("gcs replay: warning: vehicle 2 is 222 km from the map's origin 8.55000,47.40000: its map "
                     "is distorted (replay one area per tlog, or give --home near it)\n") == 1
    assert "vehicle 1" not in err


def _local_orbit(path: Path, n: int = 1500) -> Path:
    """A vehicle orbiting a 40 m-radius post at 60 m, seen by its left-looking rangefinder, its position
    in LOCAL_POSITION_NED only (no global fix: no lon/lat for the map)."""
    enc = M.MAVLink(None, 1, 1)
    r, v = 60.0, 15.0
    with TlogWriter(path) as w:
        for k in range(n):
            t = 0.1 * k
            t_ms, th = 1000 + round(1000 * t), v / r * t
            hdg = math.atan2(-math.sin(th), math.cos(th))  # the velocity's compass bearing
            for msg in (M.MAVLink_heartbeat_message(1, 12, 128, 0, 4, 3),  # armed: its ranges are taken
                        M.MAVLink_local_position_ned_message(t_ms, r * math.sin(th), r * math.cos(th), -40.0,
                                                             v * math.cos(th), -v * math.sin(th), 0.0),
                        M.MAVLink_attitude_message(t_ms, 0.0, 0.0, hdg, 0.0, 0.0, 0.0),
                        M.MAVLink_distance_sensor_message(t_ms, 20, 10000, 2000, 0, 0, 6, 0, 0, 0,
                                                          [0.0, 0.0, 0.0, 0.0], 0)):
                w.write(msg.pack(enc), 1e9 + t)
                enc.seq = (enc.seq + 1) & 0xFF
    return path


def test_obstacles_without_a_global_fix_are_not_claimed_for_the_map_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tlog = _local_orbit(tmp_path / "local.tlog")
    assert _replay(tlog, tmp_path / "out") == 0
    cap = capsys.readouterr()
    summary = json.loads((tmp_path / "out" / "replay.json").read_text())
    assert summary["frame"] is None and summary["obstacles_mapped"] >= 1
    assert json.loads((tmp_path / "out" / "map.geojson").read_text())["features"] == []
    assert "-> 0 obstacle(s) in" in cap.out
    assert "warning: no vehicle gave a global position" in cap.err and "give --home LON,LAT" in cap.err


@pytest.mark.parametrize("sysid, compid", [(255, 190), (1, 191)])  # a GCS's own heartbeats, a companion's
def test_a_tlog_without_an_autopilot_is_refused_and_nothing_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], sysid: int, compid: int) -> None:
    tlog = tmp_path / "gcs.tlog"
    enc = M.MAVLink(None, sysid, compid)
    with TlogWriter(tlog) as w:
        for i in range(30):
            w.write(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(enc), 1e9 + i)
    out = tmp_path / "out"
    out.mkdir()
    (out / "map.geojson").write_text("the flight's map")
    assert _replay(tlog, out) == 2
    assert capsys.readouterr().err == (f"gcs replay: {tlog}: all 30 messages came from components other than an "
                                       f"autopilot (compid 1): a GCS, a companion computer; no vehicle to replay\n")
    assert sorted(p.name for p in out.iterdir()) == ["map.geojson"] and (out / "map.geojson").read_text() == \
        "the flight's map"
