"""`gcs watch --map`: the live map, its file, and how a watch ends (gcs/cli.py)."""

from __future__ import annotations

import asyncio
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as M

from gcs.cli import (
    FileProblem,
    _check_map_file,
    _final_map,
    _refusals,
    _warn_far,
)
from gcs.cli import main as gcs_main
from gcs.fleet.mapping import LiveMapper
from gcs.mapping.session import MappingSession

ROOT = Path(__file__).resolve().parent.parent


def _fix(sysid: int, t_ms: int, lat: float, lon: float = 8.55) -> M.MAVLink_message:
    msg = M.MAVLink_global_position_int_message(t_ms, int(lat * 1e7), int(lon * 1e7), 500_000, 30_000, 0, 0, 0, 0)
    msg._header = M.MAVLink_header(msg.id, srcSystem=sysid, srcComponent=1)
    return msg


def test_the_map_file_is_checked_before_the_watch(tmp_path: Path) -> None:
    tlog = tmp_path / "f.tlog"
    tlog.write_bytes(b"\x00\x05" + bytes(30))
    with pytest.raises(FileProblem, match="is the --tlog too"):
        _check_map_file(tlog, tlog)  # was overwritten with an empty FeatureCollection
    with pytest.raises(FileProblem, match="not a GeoJSON map; not replaced"):
        _check_map_file(tlog, None)  # an old flight's tlog given by mistake
    with pytest.raises(FileProblem, match="cannot write in /proc"):
        _check_map_file(Path("/proc/map.geojson"), None)  # os.access says yes to root there
    with pytest.raises(FileProblem, match="is a directory"):
        _check_map_file(tmp_path, None)
    (tmp_path / "old.geojson").write_text('{"type": "FeatureCollection", "features": []}')
    _check_map_file(tmp_path / "old.geojson", tlog)  # a map of an earlier watch is replaced
    _check_map_file(tmp_path / "new.geojson", tlog)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.tlog", "old.geojson"]  # the probe left nothing


def test_a_final_fusion_that_fails_still_writes_the_latest_map_and_says_how_to_rebuild(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mapper = LiveMapper(MappingSession(), thread=False)

    def broken(*, final: bool = False) -> list[int]:
        raise ValueError("a degenerate cloud")

    mapper.session.fuse = broken  # type: ignore[method-assign]
    tlog = tmp_path / "f.tlog"
    tlog.write_bytes(b"")
    out = tmp_path / "map.geojson"
    assert _final_map(mapper, out, 0, tlog) is False
    err = capsys.readouterr().err
    assert "the final fusion failed (ValueError: a degenerate cloud)" in err and f"gcs replay {tlog}" in err
    assert json.loads(out.read_text())["type"] == "FeatureCollection"
    mapper = LiveMapper(MappingSession(), thread=False)
    assert _final_map(mapper, tmp_path / "gone" / "map.geojson", 2, tmp_path / "gone" / "f.tlog") is False
    err = capsys.readouterr().err  # the tlog went with its directory: no hint at a file that is not there
    assert "could not be written (2 earlier write(s) failed too); it is lost" in err


def test_the_map_line_says_what_was_refused_and_a_clock_that_keeps_going_back(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mapper = LiveMapper(MappingSession(), thread=False)
    feed = mapper.session.feed
    for k in range(40):  # two vehicles on sysid 1, their boot clocks an hour apart
        feed(1, _fix(1, 3_600_000 + 200 * k, 47.40))
        feed(1, _fix(1, 200 * k, 47.40))
    feed(1, _fix(1, 3_600_000 + 8000, 47.40))  # a copy of one already heard
    feed(1, _fix(1, 3_600_000 + 8000, 47.40))
    line = _refusals(mapper)
    assert re.search(r"refused: .*clock_backwards \d+", line) and "duplicate" in line
    assert "vehicle 1: " in line and "(two vehicles with one sysid?)" in line
    assert _refusals(LiveMapper(MappingSession(), thread=False)) == ""


def test_a_vehicle_far_from_the_maps_origin_is_said_once(capsys: pytest.CaptureFixture[str]) -> None:
    mapper = LiveMapper(MappingSession(), thread=False)
    for k in range(5):
        mapper.session.feed(1, _fix(1, 1000 + 200 * k, 47.40))
        mapper.session.feed(2, _fix(2, 1000 + 200 * k, 51.90))  # 500 km north: another area
    warned: set[int] = set()
    _warn_far(mapper, warned)
    _warn_far(mapper, warned)
    err = capsys.readouterr().err
    assert err.count("map: vehicle 2 is 50") == 1 and "km from the map's origin" in err and "vehicle 1" not in err


@pytest.mark.e2e
def test_the_live_map_is_built_from_what_its_tlog_recorded(stub, tmp_path: Path, monkeypatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    # The final fusion ran with the links open: what arrived meanwhile (6-9 s of a busy flight) went
    # into the tlog but not into the map, and `gcs replay` of the tlog was another map.
    from gcs.cli_replay import replay_tlog
    from gcs.mapping.builder import MapBuilder

    from gcs.link.router import Router

    slow, opening = MapBuilder.fuse, Router.open

    def fuse(self: MapBuilder, t: float, *, final: bool = False) -> list[int]:
        if final:
            time.sleep(1.5)  # while the vehicles go on sending
        return slow(self, t, final=final)

    async def open_slowly(self: Router, address: object) -> object:
        # A link's datagrams read while the fleet still opens (another link, here a wait) had gone into
        # the tlog before the live mapper subscribed (CI: 4 of 4,174 messages).
        link = await opening(self, address)
        await asyncio.sleep(0.5)
        return link

    monkeypatch.setattr(MapBuilder, "fuse", fuse)
    monkeypatch.setattr(Router, "open", open_slowly)
    s = stub("--speedup", "5", vehicles=2)
    tlog, out = tmp_path / "f.tlog", tmp_path / "m.geojson"
    assert gcs_main(["watch", "--connect", f"udpin:127.0.0.1:{s.port}", "--duration", "2", "--interval", "1",
                     "--map", str(out), "--tlog", str(tlog)]) == 0
    fed = int(re.search(r"map: final: \d+ obstacle\(s\) from (\d+) autopilot messages",
                        capsys.readouterr().err).group(1))
    summary = replay_tlog(tlog).summary  # the tlog also holds our own frames, which the session skips
    assert fed > 100 and summary["messages"] - summary["skipped_other_components"] == fed


@pytest.mark.e2e
def test_ctrl_c_still_reports_a_final_map_that_could_not_be_written(stub, tmp_path: Path) -> None:
    s = stub()
    where = tmp_path / "gone"
    where.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "gcs", "watch", "--connect", f"udpin:127.0.0.1:{s.port}",
                             "--map", str(where / "m.geojson"), "--map-every", "1000", "--tlog",
                             str(tmp_path / "f.tlog")], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    time.sleep(3.0)
    where.rmdir()  # its directory removed mid-run
    proc.send_signal(signal.SIGINT)
    from tests.conftest import communicate_or_kill

    _, err = communicate_or_kill(proc)
    assert proc.returncode == 1, err  # asyncio's cancellation had skipped the report: exit 130, no word
    assert "the final map could not be written" in err and f"gcs replay {tmp_path / 'f.tlog'}" in err
    assert "Traceback" not in err


class _QuietFleet:
    """A fleet that hears nothing (what the watch's ending needs of one)."""

    def __init__(self, settings: object) -> None:
        self.router = type("Router", (), {"tlog": None, "links": [], "subscribe": lambda self, fn: lambda: None})()
        self.vehicles: dict[int, object] = {}

    async def __aenter__(self) -> _QuietFleet:
        return self

    async def events(self):  # type: ignore[no-untyped-def]
        await asyncio.Event().wait()  # nothing is ever said
        yield

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.sleep(0)


class _HangingFleet(_QuietFleet):
    """A fleet whose link never opens (a TCP connect to a vehicle that drops SYNs)."""

    async def __aenter__(self) -> _HangingFleet:
        await asyncio.Event().wait()
        return self


def test_ctrl_c_while_the_links_open_leaves_the_map_file_as_it_was(
        tmp_path: Path, monkeypatch, capsys: pytest.CaptureFixture[str]) -> None:
    # The live mapper is attached before the links open; a Ctrl-C then had written its empty final map
    # over yesterday's.
    import os
    import threading

    import gcs.fleet

    monkeypatch.setattr(gcs.fleet, "Fleet", _HangingFleet)
    out = tmp_path / "m.geojson"
    yesterday = json.dumps({"type": "FeatureCollection", "features": [], "properties": {"flight": "yesterday"}})
    out.write_text(yesterday)
    threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()
    assert gcs_main(["watch", "--connect", "tcp:127.0.0.1:1", "--map", str(out)]) == 130
    assert out.read_text() == yesterday and "not touched" in capsys.readouterr().err


def test_a_watch_that_breaks_off_still_writes_its_final_map(tmp_path: Path, monkeypatch) -> None:
    # `gcs watch --map m.geojson | head`: the table's print raised out of the loop, past the final map.
    import gcs.cli
    import gcs.fleet

    monkeypatch.setattr(gcs.fleet, "Fleet", _QuietFleet)

    def broken(fleet: object) -> str:
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(gcs.cli, "watch_table", broken)
    out = tmp_path / "m.geojson"
    assert gcs_main(["watch", "--connect", "udpin:127.0.0.1:1", "--interval", "0.1", "--map", str(out)]) == 141
    assert json.loads(out.read_text())["type"] == "FeatureCollection"


def test_ctrl_c_during_the_final_fusion_leaves_the_map_file_at_once(
        tmp_path: Path, monkeypatch, capsys: pytest.CaptureFixture[str]) -> None:
    import os
    import threading

    import gcs.fleet
    from gcs.mapping.builder import MapBuilder

    monkeypatch.setattr(gcs.fleet, "Fleet", _QuietFleet)
    slow = MapBuilder.fuse

    def fuse(self: MapBuilder, t: float, *, final: bool = False) -> list[int]:
        if final:
            threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()
            time.sleep(5.0)  # a backlog of refits, say
        return slow(self, t, final=final)

    monkeypatch.setattr(MapBuilder, "fuse", fuse)
    out = tmp_path / "m.geojson"
    t0 = time.monotonic()
    assert gcs_main(["watch", "--connect", "udpin:127.0.0.1:1", "--duration", "0.2", "--interval", "0.1",
                     "--map", str(out)]) == 130
    assert time.monotonic() - t0 < 4.0 and not out.exists()
    assert "interrupted: " in capsys.readouterr().err
    for thread in threading.enumerate():  # left to run on (the command exits); here, not into the next test
        if thread.name == "gcs-final-map":
            thread.join(15)


def _watch_hearing(send: object, *args: str) -> str:
    """`gcs watch` for 4 s on a free port, while ``send(mav)`` is called every 0.2 s for 3 s; its output."""
    from pymavlink import mavutil

    from tests.conftest import free_udp_port

    port = free_udp_port()  # below the ephemeral range: the sender's own socket cannot take it
    watch = subprocess.Popen([sys.executable, "-m", "gcs", "watch", "--connect", f"udpin:127.0.0.1:{port}",
                              "--interval", "0.3", "--duration", "4", *args], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=7, source_component=1)
    try:
        # Sent once the watch listens (its port taken): a slow start (a loaded machine) had eaten into
        # the 3 s, and the vehicle read LOST before its texts.
        # (Read from the kernel's table: a probe bind of our own could take the port from the watch.)
        give_up = time.monotonic() + 30.0
        bound = f":{port:04X}"  # local_address, hex
        while watch.poll() is None and time.monotonic() < give_up:
            if any(line.split()[1].endswith(bound) for line in
                   Path("/proc/net/udp").read_text().splitlines()[1:]):
                break
            time.sleep(0.05)
        end = time.monotonic() + 3.0
        while time.monotonic() < end and watch.poll() is None:
            send(sender.mav, end - time.monotonic())  # type: ignore[operator]
            time.sleep(0.2)
        out, err = watch.communicate(timeout=30)
    finally:
        sender.close()
        if watch.poll() is None:
            watch.kill()
    assert watch.returncode == 0, err
    return out


def test_the_watch_shows_a_vehicle_in_emergency_and_what_it_said() -> None:
    # Four planes crashed into obstacles: their heartbeats said EMERGENCY, their STATUSTEXT "Crash", and
    # the table showed them "ok", with no text anywhere.
    def send(mav: object, left: float) -> None:
        mav.heartbeat_send(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                           0, M.MAV_STATE_EMERGENCY)
        if left < 1.0:
            mav.statustext_send(M.MAV_SEVERITY_EMERGENCY, b"Crash: collision detected, vehicle down")
            mav.statustext_send(M.MAV_SEVERITY_INFO, b"Takeoff detected")
            long = b"Failsafe: battery 9.8 V below BATT_LOW_VOLT 10.5 V, returning to launch"  # two chunks
            mav.statustext_send(M.MAV_SEVERITY_CRITICAL, long[:50], 42, 0)
            mav.statustext_send(M.MAV_SEVERITY_CRITICAL, long[50:], 42, 1)

    out = _watch_hearing(send)
    rows = [line for line in out.splitlines() if line.split()[:1] == ["7"]]
    assert rows and rows[-1].split()[-1] == "EMERG", out
    assert "vehicle 7: EMERGENCY: Crash: collision detected, vehicle down" in out, out
    assert "Takeoff detected" not in out  # INFO is chatter
    # A long text is one line, whole, however many chunks it came in (and once, however often it came)
    lines = [line for line in out.splitlines() if "Failsafe: battery" in line]
    assert lines and all(line.startswith("vehicle 7: CRITICAL: Failsafe: battery 9.8 V below BATT_LOW_VOLT 10.5 V, "
                                         "returning to launch") for line in lines), lines


def test_the_watch_says_why_a_signed_link_hears_nothing() -> None:
    def send(mav: object, left: float) -> None:
        mav.heartbeat_send(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, 0, 0, M.MAV_STATE_ACTIVE)

    out = _watch_hearing(send, "--signing-key", "a passphrase")
    assert "unsigned refused" in out and "(the vehicle does not sign)" in out, out
    assert not [line for line in out.splitlines() if line.split()[:1] == ["7"]]  # refused, not shown


@pytest.mark.parametrize(("args", "says"), [
    (["watch", "--tlog", "/proc/flight.tlog"], "--tlog /proc/flight.tlog: cannot write in /proc"),
    (["watch", "--tlog", "."], "--tlog .: is a directory"),
    (["mission", "download", "--connect", "udpin:127.0.0.1:1", "/proc/back.plan"], "/proc/back.plan: cannot write in"),
])
def test_files_the_command_cannot_write_are_refused_before_the_links_open(
        args: list[str], says: str, capsys: pytest.CaptureFixture[str]) -> None:
    # os.access says yes to root in /proc: the tlog had failed as the fleet started, with a bare errno, exit 1
    assert gcs_main([*args, "--duration", "0.1"] if args[0] == "watch" else args) == 2
    assert says in capsys.readouterr().err


def test_the_watch_says_when_signed_frames_are_refused_for_their_time() -> None:
    # The right key, but a signing clock an hour behind ours: every frame refused, the table empty, no word.
    from gcs.cli import signing_key

    behind = int((time.time() - 1_420_070_400 - 3600) * 100_000)  # 10 us since 2015-01-01, an hour ago

    def send(mav: object, left: float) -> None:
        if mav.signing.secret_key is None:
            mav.signing.secret_key = signing_key("a passphrase")
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = behind
        mav.heartbeat_send(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, 0, 0, M.MAV_STATE_ACTIVE)

    out = _watch_hearing(send, "--signing-key", "a passphrase")
    assert "old signature time" in out and "signing clock behind?" in out, out


def test_status_lines_and_states_as_the_table_shows_them() -> None:
    from gcs.cli import status_lines, vehicle_state
    from gcs.fleet.vehicle import VehicleEvent

    said = [VehicleEvent(2, "status_text", {"severity": 0, "text": "Crash\x1b[2J down"}, 0.0),
            VehicleEvent(2, "status_text", {"severity": 6, "text": "Takeoff detected"}, 0.0),
            VehicleEvent(2, "status_text", {"severity": 9, "text": "past the enum"}, 0.0),
            VehicleEvent(3, "mode", {"mode": "RTL"}, 0.0)]
    assert status_lines(said) == ["vehicle 2: EMERGENCY: Crash?[2J down"]  # no escape code reaches the terminal
    again = [VehicleEvent(2, "status_text", {"severity": 2, "text": "Battery failsafe"}, 0.0)] * 5
    assert status_lines(again + said) == ["vehicle 2: CRITICAL: Battery failsafe (x5)", "vehicle 2: EMERGENCY: Crash?[2J down"]
    assert [vehicle_state(False, s) for s in (0, 3, 4, 5, 6, 42)] == ["ok", "ok", "ok", "CRIT", "EMERG", "ok"]
    assert vehicle_state(True, 6) == "LOST"
