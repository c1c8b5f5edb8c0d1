"""Real stub flights mapped by `gcs replay`, scored by `sitl-stub score` (e2e: live stub processes).

One copter per obstacle cluster flies its stand-off orbit (the test reads
the world to know where: tests/mapping_flight.py); `gcs` builds the map
from nothing but the recorded MAVLink telemetry.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import pytest

from gcs.cli import main as gcs_main
from gcs.cli_replay import replay_tlog
from gcs.fleet.mapping import LiveMapper
from gcs.link.tlog import TlogWriter
from gcs.protocol.dialect import mavlink as M
from sitl_stub.score import score_map
from sitl_stub.world import load_world
from tests.mapping_flight import fly_world

@pytest.mark.e2e
def test_default_world_is_mapped_live_and_the_replay_gives_the_same_map(tmp_path: Path) -> None:
    live: list[LiveMapper] = []
    # x5: at x20 the five vehicles' telemetry (16k messages/s of wall time) plus the live mapper
    # nearly fill a core, and on a loaded machine the stub then cancels uploads it got no answer for;
    # at x10 a ground station given half this machine's CPU fell seconds behind and never uploaded.
    tlog, info = fly_world("default", tmp_path, "--no-gps-bias", frame="copter", speedup=5.0,
                           on_fleet=lambda fleet: live.append(LiveMapper.attach(fleet)))
    assert all(info["orbits_done"].values()), info["orbits_done"]
    w = load_world("default")
    (mapper,) = live
    mapper.fuse(final=True)  # waits for the mapping thread
    mapper.close()
    assert mapper.errors == 0
    for sysid in range(1, 6):
        pose = mapper.pose(sysid)
        assert pose is not None and pose.cov.shape == (3, 3)
    result = replay_tlog(tlog)
    # The live run and the replay saw the same messages in the same order.
    assert json.dumps(mapper.map_geojson()) == json.dumps(result.map_geojson())
    # The global map was fused along the way (where the orbits' obstacles met, and every 10 s of
    # message time), live and in the replay alike.
    built = result.builder
    assert built.global_map.counters["fusions"] > 3
    assert mapper.worker is not None
    assert mapper.worker.builder.counters == built.counters
    assert mapper.worker.builder.global_map.counters == built.global_map.counters
    rep = score_map(w, result.map_geojson())
    assert rep.found == rep.total == 6 and rep.false_positives == 0 and rep.merged == 0
    # Regression floors; the figures themselves are in docs/mapping.md.
    assert rep.mean_iou >= 0.97, rep.to_dict()
    for ob in rep.obstacles:
        assert ob.iou >= 0.95 and ob.hausdorff_rel is not None and ob.hausdorff_rel <= 0.03, ob
    for f in result.map_geojson()["features"]:
        assert 16 <= f["properties"]["vertices"] <= 20
    # The CLI writes the same map: everything after the tlog is pure and runs on message time.
    assert gcs_main(["replay", str(tlog), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    again = json.loads((tmp_path / "out" / "map.geojson").read_text())
    assert again == json.loads(json.dumps(result.map_geojson()))
    summary = json.loads((tmp_path / "out" / "replay.json").read_text())
    assert summary["obstacles_mapped"] == 6 and summary["hits"] > 5000
    local = summary["local_maps"]  # the map's own work is counted: refits, and those that failed
    assert sum(c["refits"] for c in local.values()) > 0 and all(c["fit_errors"] == 0 for c in local.values())
    assert summary["fusions"] >= 1 and summary["group_refits"] >= 0


@pytest.mark.e2e
@pytest.mark.parametrize(("world", "floor"), [("convex", 0.97), ("concave", 0.97), ("thin", 0.94)])
def test_every_bundled_world_is_found_whole_within_the_hausdorff_goal(tmp_path: Path, world: str,
                                                                       floor: float) -> None:
    # The goal, per world (GPS bias off): every obstacle found, Hausdorff <= 3 % of its size,
    # 16-20 vertices each, and mean IoU >= 0.95.  The IoU is asserted as a regression floor: the thin
    # world's walls scored 0.953-0.973 over eight flights (session 9), the others 0.99.
    tlog, info = fly_world(world, tmp_path, "--no-gps-bias", frame="copter", speedup=20.0)
    assert all(info["orbits_done"].values()), info["orbits_done"]
    fc = replay_tlog(tlog).map_geojson()
    rep = score_map(load_world(world), fc)
    assert rep.found == rep.total and rep.false_positives == rep.merged == rep.split == 0, rep.to_dict()
    assert rep.mean_iou >= floor, rep.to_dict()
    for ob in rep.obstacles:
        assert ob.hausdorff_rel is not None and ob.hausdorff_rel <= 0.03, ob
    assert all(16 <= f["properties"]["vertices"] <= 20 for f in fc["features"])


def test_replay_refuses_a_missing_tlog_and_a_bad_home(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert gcs_main(["replay", str(tmp_path / "nope.tlog"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        gcs_main(["replay", str(tmp_path / "x.tlog"), "--out", str(tmp_path), "--home", "north"])
    assert "LON,LAT" in capsys.readouterr().err


def _quiet_flight(path: Path, n: int = 50) -> Path:
    """A real tlog of one vehicle flying, with no range sensor: heartbeats and fixes only."""
    enc = M.MAVLink(None, 3, 1)
    t0 = time.time()
    with TlogWriter(path) as w:
        for i in range(n):
            for msg in (M.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3),
                        M.MAVLink_global_position_int_message(i * 100, 474000000 + 10 * i, 85500000, 490000,
                                                              50000, 100, 0, 0, 0)):
                w.write(msg.pack(enc), t0 + i * 0.1)
                enc.seq = (enc.seq + 1) & 0xFF
    return path


def test_a_tlog_without_range_data_still_gives_an_empty_map(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    tlog = _quiet_flight(tmp_path / "flight.tlog")
    assert gcs_main(["replay", str(tlog), "--out", str(tmp_path / "new" / "out"), "--quiet"]) == 0
    assert "100 messages from 1 vehicle(s), 0 obstacle returns -> 0 obstacle(s)" in capsys.readouterr().out
    fc = json.loads((tmp_path / "new" / "out" / "map.geojson").read_text())
    assert fc["type"] == "FeatureCollection" and fc["features"] == []
    assert json.loads((tmp_path / "new" / "out" / "replay.json").read_text())["vehicles"] == [3]
    # The EKF track: a row every 0.2 s of the vehicle's time, its altitude from the fixes (490 m MSL).
    rows = list(csv.DictReader((tmp_path / "new" / "out" / "tracks.csv").open()))
    assert len(rows) == 25 and {r["sysid"] for r in rows} == {"3"}
    assert [float(r["t_s"]) for r in rows[:3]] == [0.0, 0.2, 0.4]
    assert float(rows[-1]["alt_m"]) == pytest.approx(490.0, abs=0.5) and float(rows[-1]["sigma_z_m"]) < 0.5
    assert float(rows[-1]["lat"]) > float(rows[0]["lat"]) and float(rows[-1]["vy_mps"]) == pytest.approx(1.0, abs=0.1)


@pytest.mark.parametrize("content", [b"", bytes(range(256)) * 20, b'{"fileType": "Plan", "mission": {}}'])
def test_a_file_without_any_mavlink_frame_is_refused_and_nothing_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes) -> None:
    bad = tmp_path / "x.tlog"
    bad.write_bytes(content)
    out = tmp_path / "out"
    out.mkdir()
    (out / "map.geojson").write_text("the previous map")
    assert gcs_main(["replay", str(bad), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == f"gcs replay: {bad}: no MAVLink frames in its {len(content)} bytes: not a .tlog?\n"
    assert sorted(p.name for p in out.iterdir()) == ["map.geojson"]
    assert (out / "map.geojson").read_text() == "the previous map"
    assert gcs_main(["replay", str(bad), "--out", str(tmp_path / "fresh"), "--quiet"]) == 2
    assert not (tmp_path / "fresh").exists()


def test_an_out_that_cannot_be_a_directory_is_refused_before_the_replay(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    tlog = _quiet_flight(tmp_path / "flight.tlog")
    monkeypatch.setattr("gcs.cli_replay.replay_tlog", lambda *a, **k: pytest.fail("replayed before --out was checked"))
    a_file = tmp_path / "passwd"
    a_file.write_text("root:x:0:0")
    (tmp_path / "dangling").symlink_to(tmp_path / "gone")
    for out, words in ((a_file, f"--out {a_file}: not a directory"),
                       (a_file / "sub" / "dir", f"--out {a_file / 'sub' / 'dir'}: {a_file} is not a directory"),
                       (tmp_path / "dangling", "a dangling link")):
        assert gcs_main(["replay", str(tlog), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("gcs replay: ") and words in err and err.count("\n") == 1
    assert a_file.read_text() == "root:x:0:0"


def _outputs(out: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(out.iterdir())}


def _replayed(tmp_path: Path) -> tuple[Path, Path, dict[str, str]]:
    """A quiet flight's tlog, an --out it was replayed into, and the outputs there."""
    tlog = _quiet_flight(tmp_path / "flight.tlog")
    out = tmp_path / "out"
    assert gcs_main(["replay", str(tlog), "--out", str(out), "--quiet"]) == 0
    return tlog, out, _outputs(out)


def test_a_damaged_tlog_is_replayed_with_a_warning_and_the_damage_counted(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tlog = _quiet_flight(tmp_path / "flight.tlog")
    data = bytearray(tlog.read_bytes())
    data[8] = 0x00  # the first record's frame magic: passed over
    data[len(data) // 2] ^= 0xFF  # a byte of a frame in the middle: its CRC fails, or its record is passed over
    tlog.write_bytes(bytes(data))
    assert gcs_main(["replay", str(tlog), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    cap = capsys.readouterr()
    assert cap.err.startswith(f"gcs replay: warning: {tlog} is damaged: ") and "the rest was replayed" in cap.err
    summary = json.loads((tmp_path / "out" / "replay.json").read_text())
    assert summary["bytes_skipped"] >= 8 + 21 and summary["records"] + 2 >= 100 and summary["messages"] >= 97
    assert summary["messages"] <= summary["records"] and summary["bytes_tail"] == 0 and summary["bad_stamps"] <= 1  # the flip may hit a stamp
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.endswith(".tmp")]


def test_a_tlog_without_a_position_fix_says_its_outputs_are_empty(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    enc = M.MAVLink(None, 3, 1)
    with TlogWriter(tmp_path / "hb.tlog") as w:
        for i in range(20):
            w.write(M.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3).pack(enc), 1e9 + i)
    assert gcs_main(["replay", str(tmp_path / "hb.tlog"), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    cap = capsys.readouterr()
    assert "warning: no vehicle in" in cap.err and "the map and the tracks are empty" in cap.err
    assert "20 messages from 1 vehicle(s)" in cap.out


@pytest.mark.parametrize("start", ["frame", "junk byte", "mid-frame"])
def test_a_raw_mavlink_stream_is_refused_at_once(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                monkeypatch: pytest.MonkeyPatch, start: str) -> None:
    # Not from its first byte alone: with one junk byte first, or cut mid-frame, it was replayed as a
    # damaged tlog (about half its frames taken, with the frame before each as its "time stamp").
    tlog = _quiet_flight(tmp_path / "flight.tlog", n=300)
    data, frames, i = tlog.read_bytes(), [], 0
    while i < len(data):  # the same frames without their time stamps: what a serial dump holds
        n = 12 + data[i + 9] + (13 if data[i + 10] & 1 else 0)
        frames.append(data[i + 8:i + 8 + n])
        i += 8 + n
    raw = tmp_path / "flight.mav"
    raw.write_bytes({"frame": b"", "junk byte": b"\x01", "mid-frame": frames[0][5:]}[start]
                    + b"".join(frames[start != "frame":]))
    monkeypatch.setattr("gcs.cli_replay.replay_tlog", lambda *a, **k: pytest.fail("replayed a raw stream"))
    assert gcs_main(["replay", str(raw), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert "a raw MAVLink stream, not a .tlog" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_file_mostly_of_no_records_is_refused_before_the_replay(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    tlog = _quiet_flight(tmp_path / "flight.tlog", n=5)
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(tlog.read_bytes() + bytes(range(1, 256)) * 40)  # ten records, then 10 kB of no tlog
    monkeypatch.setattr("gcs.cli_replay.replay_tlog", lambda *a, **k: pytest.fail("replayed, then refused"))
    assert gcs_main(["replay", str(junk), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert "% of its bytes are in no tlog record" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("tail", ["random", "0xFF"])
def test_a_good_log_with_a_long_damaged_tail_is_replayed_not_thrown_away(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], tail: str) -> None:
    # The share of bytes in no record was checked after the whole replay: a flight whose log ends in
    # more junk than records (a failing card) was refused at the end, its good records lost with it.
    import random

    tlog = _quiet_flight(tmp_path / "flight.tlog", n=1000)  # 77 kB: the head the replay judges is all tlog
    good = tlog.read_bytes()
    junk = random.Random(3).randbytes(2 * len(good)) if tail == "random" else b"\xff" * (2 * len(good))
    tlog.write_bytes(good + junk)
    assert gcs_main(["replay", str(tlog), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    cap = capsys.readouterr()
    assert "2000 messages from 1 vehicle(s)" in cap.out
    summary = json.loads((tmp_path / "out" / "replay.json").read_text())
    if tail == "random":  # damage, and said with its counts
        assert f"warning: {tlog} is damaged: " in cap.err and "% of the file) in no record" in cap.err
        assert summary["bytes_skipped"] > len(good)
    else:  # erased flash: the log's end, as zeros are
        assert "damaged" not in cap.err and summary["bytes_skipped"] == 0 and summary["bytes_tail"] == len(junk)


def test_a_power_cut_log_is_replayed_without_a_damage_warning(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Its last record cut off, then zeros: the normal end of a log, which was called damage (a bad CRC).
    tlog = _quiet_flight(tmp_path / "flight.tlog")
    tlog.write_bytes(tlog.read_bytes()[:-7] + bytes(5000))
    assert gcs_main(["replay", str(tlog), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    assert "damaged" not in capsys.readouterr().err
    summary = json.loads((tmp_path / "out" / "replay.json").read_text())
    assert summary["bad_crc"] == 0 and summary["bytes_skipped"] == 0 and summary["messages"] == 99


def test_a_home_far_from_the_vehicles_is_refused_and_nothing_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tlog = _quiet_flight(tmp_path / "flight.tlog")  # flies at 8.55 E, 47.40 N
    out = tmp_path / "out"
    assert gcs_main(["replay", str(tlog), "--out", str(out), "--quiet", "--home", "47.4,8.55"]) == 2
    err = capsys.readouterr().err
    assert "vehicle 3's first fix is" in err and "LON,LAT swapped?" in err and not out.exists()
    assert gcs_main(["replay", str(tlog), "--out", str(out), "--quiet", "--home", "8.56,47.41"]) == 0  # 1.4 km
    # The first pose from LOCAL_POSITION_NED sits at the frame's origin: the global fixes are what is checked.
    enc = M.MAVLink(None, 3, 1)
    first = tmp_path / "lpn_first.tlog"
    with TlogWriter(first) as w:
        w.write(M.MAVLink_local_position_ned_message(0, 0.0, 0.0, -50.0, 0.0, 0.0, 0.0).pack(enc), 1e9)
    first.write_bytes(first.read_bytes() + tlog.read_bytes())
    assert gcs_main(["replay", str(first), "--out", str(tmp_path / "o2"), "--quiet", "--home", "8.55,46.4"]) == 2
    assert "vehicle 3's first fix is 111 km from --home" in capsys.readouterr().err
    # Measured on the ellipsoid: the ENU plane's east and north had read 4716 km for Zurich from 0,0 (5317 km).
    assert gcs_main(["replay", str(tlog), "--out", str(tmp_path / "o3"), "--quiet", "--home", "0,0"]) == 2
    assert "first fix is 5317 km from --home 0.0,0.0" in capsys.readouterr().err


def test_outputs_are_put_in_place_together_or_not_at_all(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    tlog, out, before = _replayed(tmp_path)
    assert sorted(before) == ["map.geojson", "replay.json", "tracks.csv"]
    # An output's name taken by a directory: refused before the replay, the others untouched.
    (out / "tracks.csv").unlink()
    (out / "tracks.csv").mkdir()
    monkeypatch.setattr("gcs.cli_replay.replay_tlog", lambda *a, **k: pytest.fail("replayed before --out was checked"))
    assert gcs_main(["replay", str(tlog), "--out", str(out), "--quiet"]) == 2
    assert f"{out / 'tracks.csv'} is a directory" in capsys.readouterr().err
    assert (out / "map.geojson").read_text() == before["map.geojson"]
    # Ctrl-C during the replay: one line, and nothing written.
    monkeypatch.undo()
    (out / "tracks.csv").rmdir()

    def interrupted(*a: object, **k: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr("gcs.cli_replay.replay_tlog", interrupted)
    assert gcs_main(["replay", str(tlog), "--out", str(out), "--quiet"]) == 130
    assert capsys.readouterr().err == f"gcs replay: interrupted; nothing written to {out}\n"
    assert sorted(_outputs(out)) == ["map.geojson", "replay.json"]


def test_a_write_that_fails_leaves_the_previous_outputs_and_no_temporary_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import tempfile

    tlog, out, before = _replayed(tmp_path)
    made = []
    real = tempfile.mkstemp

    def full_disk(*a: object, **k: object) -> tuple[int, str]:
        if len(made) == 2:
            raise OSError(28, "No space left on device", str(out / ".replay.json.x.tmp"))
        made.append(1)
        return real(*a, **k)

    monkeypatch.setattr(tempfile, "mkstemp", full_disk)  # the probe's and the outputs' (gcs.cli_files)
    assert gcs_main(["replay", str(tlog), "--out", str(out), "--quiet", "--track-step", "1"]) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert _outputs(out) == before  # (after the probe and one output) the temporary removed, nothing renamed


def test_an_out_where_nothing_can_be_made_is_refused_before_the_replay(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    # /proc takes no new entry, even from root, for whom os.access says every directory is writable.
    tlog = _quiet_flight(tmp_path / "flight.tlog")
    monkeypatch.setattr("gcs.cli_replay.replay_tlog", lambda *a, **k: pytest.fail("replayed before --out was checked"))
    assert gcs_main(["replay", str(tlog), "--out", "/proc/gcs-replay-out", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gcs replay: --out /proc/gcs-replay-out: ") and err.count("\n") == 1


@pytest.mark.parametrize("argv, words", [
    (["--home", "500,47"], "LON,LAT must be within -180..180, -90..90"),
    (["--home", "8.5,-91"], "LON,LAT must be within"),
    (["--home", "nan,47"], "LON,LAT must be within"),
    (["--home", "8.5,47,inf"], "ALT must be -500..50000 metres"),
    (["--update-every", "nan"], "argument --update-every: must be a finite number > 0"),
    (["--update-every", "-1"], "argument --update-every: must be a finite number > 0"),
    (["--update-every", "0"], "argument --update-every: must be a finite number > 0"),
    (["--vertices", "-5"], "argument --vertices: must be 16-64"),
    (["--vertices", "65"], "argument --vertices: must be 16-64"),
    (["--track-step", "-0.1"], "argument --track-step: must be a finite number >= 0"),
    (["--track-step", "inf"], "argument --track-step: must be a finite number >= 0"),
])
def test_replay_options_out_of_range_are_refused_by_argparse(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], words: str) -> None:
    with pytest.raises(SystemExit) as exc:
        gcs_main(["replay", str(tmp_path / "x.tlog"), "--out", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and words in err and "Traceback" not in err


@pytest.mark.e2e
def test_watch_keeps_a_live_map_file(stub, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    s = stub("--world", "convex", "--speedup", "5", vehicles=2)
    out = tmp_path / "live.geojson"
    assert gcs_main(["watch", "--connect", f"udpin:127.0.0.1:{s.port}", "--duration", "3", "--interval", "1",
                     "--map", str(out), "--map-every", "1"]) == 0
    fc = json.loads(out.read_text())
    assert fc["type"] == "FeatureCollection" and isinstance(fc["features"], list)
    assert "map: " in capsys.readouterr().err


def test_a_live_map_that_cannot_be_written_is_said_and_the_watch_goes_on(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from gcs.cli import _write_map
    from gcs.fleet.mapping import LiveMapper
    from gcs.mapping.session import MappingSession

    mapper = LiveMapper(MappingSession(), thread=False)
    gone = tmp_path / "gone" / "live.geojson"  # its directory removed mid-run (or a full disk)
    assert _write_map(mapper, gone) is False
    assert capsys.readouterr().err == f"map: cannot write {gone}: No such file or directory; the watch goes on\n"
    gone.parent.mkdir()
    assert _write_map(mapper, gone, final=True) is True
    assert json.loads(gone.read_text())["features"] == [] and [p.name for p in gone.parent.iterdir()] == [gone.name]
    assert capsys.readouterr().err == f"map: final: 0 obstacle(s) from 0 autopilot messages -> {gone}\n"


