"""The `sitl-stub` command line: clear errors for bad input, scoring, the world list."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_stub.cli import configs_from_args, main, run_parser
from sitl_stub.world import LocalFrame, load_world

ROOT = Path(__file__).resolve().parent.parent


def test_bad_world_file_names_the_feature_and_rule(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "w.geojson"
    bad.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "obstacle", "name": "rock"},
         "geometry": {"type": "Polygon", "coordinates": [[[8.5, 47.4], [8.51, 47.4], [8.51, 47.41], [8.5, 47.4]]]}},
    ]}))
    assert main(["--world", str(bad), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "area" in err and "w.geojson" in err


def test_missing_world_and_not_json(tmp_path: Path, capsys) -> None:
    assert main(["--world", str(tmp_path / "nope.geojson")]) == 2
    assert "nope.geojson" in capsys.readouterr().err
    junk = tmp_path / "junk.geojson"
    junk.write_text("{not json")
    assert main(["--world", str(junk)]) == 2
    assert "JSON" in capsys.readouterr().err


@pytest.mark.parametrize("args, needle", [
    (["--gcs", "14550"], "udp:HOST:PORT"),
    (["--gcs", "udp:localhost:99999"], "udp:HOST:PORT"),
    (["--gcs", "udpin:127.0.0.1:24550"], "udp:HOST:PORT"),
    (["--gcs", "tcp:127.0.0.1:24550"], "udp:HOST:PORT"),
    (["--gcs", "[::1]:24550"], "udp:HOST:PORT"),
    (["--gcs", "udp://127.0.0.1:24550"], "udp:HOST:PORT"),
    (["--gcs", "udp:[::1]:24550"], "no IPv4 address"),
    (["--gcs", "udp:nosuch.invalid:24550"], "'nosuch.invalid' has no IPv4 address"),
    (["--bind", "nosuch.invalid"], "--bind 'nosuch.invalid': not a local address"),
    (["--kill", "2"], "SYSID@T"),
    (["--kill", "1@nan"], "SYSID@T"),
    (["--kill", "1@5:3"], "SYSID@T"),
    (["--kill", "5@1"], "no vehicle has sysid 5 (sysids 1..1)"),
    (["--loss", "1.5"], "probability"),
    (["--param", "SIM_SPEED"], "NAME=VALUE"),
    (["--param", "SIM_SPEED=-5"], "SIM_SPEED=-5 is out of range [1, 60]"),
    (["--param", "SIM_SPEED=nan"], "SIM_SPEED=nan is out of range"),
    (["--param", "RNG_MAX_M=1e308"], "RNG_MAX_M=1e+308 is out of range [1, 1000]"),
    (["--param", "NOPE=3"], "NOPE: no such parameter"),
    (["--range", "0"], "not a range in [1, 1000] m"),
    (["--vehicles", "0"], ">= 1"),
    (["--frame", "blimp"], "invalid choice"),
    (["--base-port", "70000"], "a UDP port, 1..65535"),
    (["--base-port", "-5"], "a UDP port, 1..65535"),
    (["--base-port", "65535", "--vehicles", "3"], "goes past UDP port 65535"),
    (["--seed", "-1"], "--seed: '-1' is not an integer >= 0"),
    (["--signing-key", ""], "an empty key"),
    (["--signing-key", "  "], "an empty key"),
    (["--scan-hz", "0"], "--scan-hz: '0' is not a number > 0"),
    (["--rate", "0"], "--rate: '0' is not a number > 0"),
    (["--fov", "0"], "not an angle in (0, 360]"),
    (["--truth-log", "/missing/dir/t.jsonl"], "--truth-log /missing/dir/t.jsonl: there is no directory /missing/dir"),
    (["--summary-json", "/missing/dir/s.json"], "--summary-json /missing/dir/s.json: there is no directory"),
    (["--summary-json", "."], "--summary-json .: is a directory"),
    # os.access says yes to root there; the summary's write, after the whole run, said no
    (["--summary-json", "/proc/s.json"], "--summary-json /proc/s.json: not writable"),
    (["--gcs", "udp:255.255.255.255:14550"], "sends only to this machine (--bind 0.0.0.0 sends off it)"),
    (["--bind", "192.0.2.99"], "--bind 192.0.2.99: not an address of this machine"),
])
def test_bad_options_say_what_is_accepted(args: list[str], needle: str, capsys) -> None:
    try:
        rc = main(args + ["--duration", "0.1"])
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    assert rc == 2
    out = capsys.readouterr()
    assert needle in out.err + out.out
    said = [line for line in out.err.splitlines() if line.startswith("sitl-stub")]
    assert len(said) == 1 and "Traceback" not in out.err and not out.out  # one line, and nothing ran


def _world_file(tmp_path: Path, name: str, home: tuple[float, float, float], half_m: float) -> Path:
    """A square area of 2 * half_m about home, and nothing else."""
    frame = LocalFrame(*home)
    lon, lat = frame.to_lonlat([-half_m, half_m, half_m, -half_m, -half_m], [-half_m, -half_m, half_m, half_m, -half_m])
    ring = [[float(a), float(b)] for a, b in zip(lon, lat)]
    path = tmp_path / f"{name}.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "area", "home": list(home)},
         "geometry": {"type": "Polygon", "coordinates": [ring]}}]}))
    return path


@pytest.mark.parametrize("home, half_m, vehicles, needle", [
    ((8.5, 47.4, 400.0), 2.0, 3, "world 'w' has room for 1 of the 3 vehicles"),
    ((179.98, 47.0, 0.0), 500.0, 1, "cross the antimeridian"),
    ((8.5, 89.95, 0.0), 500.0, 1, "too close to the north pole"),
])
def test_a_world_the_fleet_cannot_start_in_is_one_line(tmp_path: Path, capsys, home, half_m, vehicles,
                                                       needle) -> None:
    path = _world_file(tmp_path, "w", home, half_m)
    assert main(["--world", str(path), "--vehicles", str(vehicles), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_failed_sends_are_reported_not_counted_as_sent(capsys, monkeypatch) -> None:
    # Broadcast without SO_BROADCAST: every sendto is refused (EACCES).  The start's check refuses that
    # address (below); a route that goes away in flight fails the same way, so the check is skipped here.
    import sitl_stub.cli

    monkeypatch.setattr(sitl_stub.cli, "parse_udp_address", lambda text, bind: ("255.255.255.255", 14550))
    assert main(["--gcs", "udp:255.255.255.255:14550", "--speedup", "0", "--duration", "0.2", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "failed to send" in out and "Permission denied" in out and "sent " not in out


def test_an_ipv6_bind_sends_to_the_ipv6_loopback_by_default() -> None:
    _, net = configs_from_args(run_parser().parse_args(["--bind", "::1"]))
    assert net.gcs == ("::1", 14550)
    _, net = configs_from_args(run_parser().parse_args([]))
    assert net.gcs == ("127.0.0.1", 14550)


def test_every_option_says_what_it_does_and_its_default() -> None:
    from sitl_stub.cli import run_parser

    for action in run_parser()._actions:
        assert action.help, action.option_strings
    text = " ".join(run_parser().format_help().split())
    for option in ("--loss P", "--dup P", "--reorder P", "--corrupt P", "--latency MS", "--jitter MS"):
        start = text.index(option + " ")
        assert "(default 0)" in text[start:start + 120], option
    assert "(default plane)" in text and "0 = as fast as the machine goes (default 1)" in text


def test_worlds_lists_the_bundled_worlds(capsys) -> None:
    assert main(["worlds"]) == 0
    out = capsys.readouterr().out
    for name in ("default", "convex", "concave", "thin"):
        assert name in out


def test_worlds_help_is_help(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["worlds", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: sitl-stub worlds") and "default:" not in out


def test_score_refuses_json_nested_too_deeply(tmp_path: Path, capsys) -> None:
    path = tmp_path / "map.geojson"
    path.write_text("[" * 100_000 + "]" * 100_000)
    assert main(["score", "default", str(path)]) == 2
    err = capsys.readouterr().err
    assert "map.geojson: JSON nested too deeply" in err and err.count("\n") == 1


def test_score_the_truth_against_itself(tmp_path: Path) -> None:
    world = load_world("default")
    features = [{"type": "Feature", "properties": {"id": o.id},
                 "geometry": json.loads(json.dumps(world.obstacle_lonlat(o).__geo_interface__))}
                for o in world.obstacles]
    path = tmp_path / "map.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    out = subprocess.run([sys.executable, "-m", "sitl_stub", "score", "default", str(path), "--json"],
                         cwd=ROOT, capture_output=True, text=True, check=True)
    report = json.loads(out.stdout)
    assert report["found"] == report["total"] == len(world.obstacles)
    assert report["mean_iou"] > 0.999
    table = subprocess.run([sys.executable, "-m", "sitl_stub", "score", "default", str(path)],
                           cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert "IoU" in table or "iou" in table


def test_score_refuses_a_bad_map(tmp_path: Path) -> None:
    path = tmp_path / "map.geojson"
    path.write_text(json.dumps({"type": "Feature"}))
    out = subprocess.run([sys.executable, "-m", "sitl_stub", "score", "default", str(path)],
                         cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 2 and "FeatureCollection" in out.stderr


def test_a_short_run_prints_a_summary(tmp_path: Path) -> None:
    summary = tmp_path / "s.json"
    out = subprocess.run([sys.executable, "-m", "sitl_stub", "--vehicles", "3", "--speedup", "0", "--duration", "5",
                          "--gcs", "udp:127.0.0.1:9", "--summary-json", str(summary), "--quiet"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "5.0 s simulated" in out.stdout
    d = json.loads(summary.read_text())
    assert len(d["vehicles"]) == 3 and d["sim_time_s"] == pytest.approx(5.0, abs=0.05)


@pytest.mark.parametrize("package", ["sitl_stub", "gcs"])
def test_ctrl_c_while_the_command_is_still_loading_ends_with_130(package: str, monkeypatch) -> None:
    import importlib

    def interrupted(argv: object = None) -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(importlib.import_module(f"{package}.cli"), "main", interrupted)
    assert importlib.import_module(f"{package}.__main__").run() == 130


@pytest.mark.parametrize("speedup", ["0", "1"])
def test_a_reader_that_goes_away_stops_the_stub_quietly(speedup: str) -> None:
    # `sitl-stub | head -1`: what is printed after the reader left (the summary of a run as fast as it
    # goes; a progress line of a run in real time) ends the stub quietly, not with a traceback or an error.
    p = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--speedup", speedup, "--duration", "20",
                          "--vehicles", "2", "--gcs", "udp:127.0.0.1:9"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert p.stdout is not None and p.stdout.readline()
    p.stdout.close()
    _, err = p.communicate(timeout=60)
    assert p.returncode == 128 + 13 and not err, err.decode()


def _processes_with(text: str) -> list[str]:
    """The command lines of this machine's processes that hold ``text``."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if proc.name.isdigit() and text in cmdline:
            found.append(cmdline)
    return found


@pytest.mark.e2e
@pytest.mark.parametrize("stop", ["SIGINT", "SIGTERM"])
def test_ctrl_c_in_the_demo_keeps_the_flight_recorded(tmp_path: Path, stop: str) -> None:
    import signal

    tlog, scratch = tmp_path / "flight.tlog", tmp_path / "tmp"
    scratch.mkdir()
    # Another stub already sends to 14550: the demo listens on a free port of its own, and flies only its own.
    decoy = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--vehicles", "3", "--speedup", "1", "--duration", "60",
                              "--gcs", "udp:127.0.0.1:14550", "--quiet"], cwd=ROOT,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    p = subprocess.Popen([sys.executable, "-m", "sitl_stub.demo", "--vehicles", "2", "--tlog", str(tlog)],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "TMPDIR": str(scratch)})
    assert p.stdout is not None
    port = None
    try:
        for line in p.stdout:  # interrupted in flight, once the missions are up
            if "on udp port" in line:
                port = int(line.rsplit(" ", 1)[1])
                assert port != 14550, line
            if "start ok" in line:
                break
    finally:
        decoy.kill()
        decoy.wait()
    # To the demo alone (Ctrl-C goes to the terminal's whole group; `kill` to one process): SIGTERM had
    # killed the demo and left its stub flying, and the demo's scratch folder behind.
    p.send_signal(getattr(signal, stop))
    try:
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.terminate()  # the demo stops its stub on SIGTERM: nothing is left flying
            p.wait(30)
    assert p.returncode == (130 if stop == "SIGINT" else 143) and "Traceback" not in err, err
    assert ("interrupted at" if stop == "SIGINT" else "terminated at") in out and f"gcs replay {tlog}" in out
    assert not _processes_with(f"--gcs udp:127.0.0.1:{port} ") and not list(scratch.iterdir())
    # What was received up to the interrupt is in the tlog: both vehicles' positions, decodable.
    from gcs.link.tlog import decode_tlog

    seen = {(m.get_srcSystem(), m.get_type()) for _, m in decode_tlog(tlog)}
    assert {(1, "GLOBAL_POSITION_INT"), (2, "GLOBAL_POSITION_INT"), (1, "HEARTBEAT")} <= seen, sorted(seen)
    assert {src for src, _ in seen} <= {1, 2, 255}, sorted(seen)  # the decoy's vehicle 3 never heard


@pytest.mark.parametrize(("args", "says"), [
    (["--world", "nosuch"], "--world nosuch: nosuch: world file not found"),
    (["--vehicles", "0"], "--vehicles: '0' is not an integer >= 1"),
    (["--vehicles", "40"], "--vehicles 40: world 'default' has room for at most 18"),
    (["--vehicles", "100000"], "--vehicles 100000: world 'default' has room for at most 18"),
    (["--speedup", "nan"], "--speedup: 'nan' is not a number >= 0"),
    (["--tlog", "/proc/no/such/flight.tlog"], "--tlog /proc/no/such/flight.tlog: cannot write it"),
])
def test_the_demo_refuses_bad_options_before_it_flies(args: list[str], says: str) -> None:
    r = subprocess.run([sys.executable, "-m", "sitl_stub.demo", *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("reuse", [False, True])
def test_the_demo_names_a_port_that_is_taken(reuse: bool) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        if reuse:  # as mavutil (MAVProxy) holds one: the demo's own mavutil socket would have shared it
            held.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "sitl_stub.demo", "--port", str(port)], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"--port {port}: cannot listen" in r.stderr and "--port 0" in r.stderr, r.stderr


def test_a_fifo_as_the_summary_file_gets_the_summary(tmp_path: Path) -> None:
    # The start's write check opened and closed the FIFO: its reader took that for the end and left,
    # and the summary's write then blocked for ever.
    import os
    import threading

    fifo = tmp_path / "summary.fifo"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()), daemon=True)
    reader.start()
    r = subprocess.run([sys.executable, "-m", "sitl_stub", "--speedup", "0", "--duration", "0.2", "--quiet",
                        "--summary-json", str(fifo)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    reader.join(10)
    assert r.returncode == 0, r.stderr
    assert got and json.loads(got[0])["sim_time_s"] == pytest.approx(0.2)


def test_the_demo_refuses_an_area_too_small_for_a_lane(tmp_path: Path) -> None:
    w = json.loads((ROOT / "sitl_stub" / "worlds" / "default.geojson").read_text())
    area = next(f for f in w["features"] if f["properties"].get("role") == "area")
    lon, lat = area["properties"]["home"][0] - 0.0005, area["properties"]["home"][1] - 0.0004
    area["geometry"]["coordinates"] = [[[lon, lat], [lon + 0.0013, lat], [lon + 0.0013, lat + 0.0009],
                                        [lon, lat + 0.0009], [lon, lat]]]  # about 100 x 100 m
    w["features"] = [area]
    tiny = tmp_path / "tiny.geojson"
    tiny.write_text(json.dumps(w))
    r = subprocess.run([sys.executable, "-m", "sitl_stub.demo", "--world", str(tiny)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "too small for one 100 m lane" in r.stderr and "Traceback" not in r.stderr, r.stderr
