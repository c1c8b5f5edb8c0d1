"""The ``sitl-stub`` command: run vehicles, score a map, list the bundled worlds."""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import os
import socket
import sys
import tempfile
from pathlib import Path
from collections.abc import Callable, Sequence
from typing import IO, TypeVar

from .faults import FaultConfig
from .sensors import NoiseConfig, RangeSensorConfig
from .params import checked_overrides, vehicle_param_specs
from .server import (NetConfig, RunResult, address_family, answer_summary, parse_signing_key, parse_udp_address, run,
                     udp_text)
from .sim import SimConfig, Simulation, TruthLog
from .world import WorldError, bundled_worlds, load_world


DEFAULT_GCS = "udp:127.0.0.1:14550"
DEFAULT_GCS_V6 = "udp:[::1]:14550"  # the same, from an IPv6 --bind
N = TypeVar("N", int, float)


def _checked(convert: Callable[[str], N], kind: str, what: str, ok: Callable[[N], bool]) -> Callable[[str], N]:
    """An argparse type: ``convert`` the text (a ``kind``), refusing what ``ok`` does not take, said as ``what``."""

    def parse(text: str) -> N:
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
        return v

    return parse


def _real(what: str, low: float = 0.0, high: float = math.inf, *, above: bool = False) -> Callable[[str], float]:
    """A finite number in [low, high], or in (low, high] with ``above``."""
    return _checked(float, "a number", what,
                    lambda v: math.isfinite(v) and low <= v <= high and not (above and v == low))


def _integer(what: str, low: int, high: int | None = None) -> Callable[[str], int]:
    return _checked(int, "an integer", what, lambda v: v >= low and (high is None or v <= high))


_probability = _real("a probability in [0, 1]", 0.0, 1.0)
_nonneg = _real("a number >= 0")
_positive = _real("a number > 0", above=True)
_positive_int = _integer("an integer >= 1", 1)
_port = _integer("a UDP port, 1..65535", 1, 65535)
_RNG_MAX = next(s for s in vehicle_param_specs("plane") if s.name == "RNG_MAX_M")


def _kill(text: str) -> tuple[int, float, float | None]:
    sysid, sep, when = text.partition("@")
    start, colon, until = when.partition(":")
    try:
        if not sep:
            raise ValueError
        at = float(start)
        end = float(until) if colon else None
        if not (math.isfinite(at) and at >= 0) or (end is not None and not (math.isfinite(end) and end > at)):
            raise ValueError
        return int(sysid), at, end
    except ValueError:
        raise argparse.ArgumentTypeError(f"--kill {text!r}: expected SYSID@T or SYSID@T:UNTIL, e.g. 2@60 "
                                         "(sysid 2 silent from 60 s) or 2@60:90 (back at 90 s)") from None


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name:
            raise ValueError
        return name.strip().upper(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param {text!r}: expected NAME=VALUE, e.g. SIM_TURN_RAD=50") from None


def _signing_key(text: str) -> bytes:
    if not text.strip():  # an empty key would mean "no signing", the opposite of what was asked
        raise argparse.ArgumentTypeError("an empty key: give 64 hex digits or a passphrase")
    return parse_signing_key(text)


def run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sitl-stub",
        description="Simulated MAVLink 2 vehicles with a hidden world of obstacles. "
                    "Other commands: 'sitl-stub score WORLD MAP', 'sitl-stub worlds'.")
    w = p.add_argument_group("world and vehicles")
    w.add_argument("--world", default="default", help="world GeoJSON file or bundled world name (default: default)")
    w.add_argument("--vehicles", type=_positive_int, default=1, help="number of vehicles, sysid 1..N (default 1)")
    w.add_argument("--first-sysid", type=_positive_int, default=1,
                   help="sysid of the first vehicle (default 1): run several stubs with distinct sysids")
    w.add_argument("--frame", choices=("plane", "copter"), default="plane",
                   help="fixed wing (constant airspeed, bank-limited turns) or multicopter (default plane)")
    w.add_argument("--autopilot", choices=("ardupilot", "px4"), default="px4",
                   help="whose habits to copy (default px4)")
    w.add_argument("--streams", choices=("auto", "on", "off"), default="auto",
                   help="stream telemetry before being asked (auto: px4 yes, ardupilot no)")
    w.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="initial parameter value, e.g. SIM_TURN_RAD=50 (repeatable)")
    t = p.add_argument_group("time")
    t.add_argument("--speedup", type=_nonneg, default=1.0, metavar="K",
                   help="K times faster than real time, 0 = as fast as the machine goes (default 1)")
    t.add_argument("--rate", type=_positive, default=50.0, help="physics step rate, Hz (default 50)")
    t.add_argument("--duration", type=_nonneg, default=None, help="stop after this many simulated seconds")
    t.add_argument("--seed", type=_integer("an integer >= 0", 0), default=0, help="seed for noise and faults (default 0)")
    n = p.add_argument_group("network")
    where = n.add_mutually_exclusive_group()
    where.add_argument("--gcs", default=None, metavar="udp:HOST:PORT",
                       help="all vehicles send to this ground-station address (default udp:127.0.0.1:14550; udp:[::1]:14550 with an IPv6 --bind)")
    where.add_argument("--base-port", type=_port, default=None, metavar="P",
                       help="vehicle sysid i listens on UDP port P+i-1 (like PX4 multi-vehicle SITL)")
    n.add_argument("--bind", default="127.0.0.1", help="local address to bind (default 127.0.0.1)")
    n.add_argument("--signing-key", type=_signing_key, default=None, metavar="KEY",
                   help="MAVLink 2 signing: 64 hex digits, or a passphrase (SHA-256)")
    f = p.add_argument_group("link faults (each direction, deterministic by --seed)")
    for name, fate in (("loss", "is dropped"), ("dup", "is sent twice"), ("reorder", "is swapped with the next one"),
                       ("corrupt", "has 1-3 bytes flipped, so its CRC fails")):
        f.add_argument(f"--{name}", type=_probability, default=0.0, metavar="P",
                       help=f"probability a frame {fate} (default 0)")
    f.add_argument("--latency", type=_nonneg, default=0.0, metavar="MS",
                   help="delay of every frame, wall-clock ms (default 0)")
    f.add_argument("--jitter", type=_nonneg, default=0.0, metavar="MS",
                   help="the delay varies by up to +-MS around --latency, order kept (default 0)")
    f.add_argument("--mission-retry-ms", type=_nonneg, default=250.0, metavar="MS",
                   help="vehicle re-requests a mission item after this long (default 250, the dev guide's)")
    f.add_argument("--kill", type=_kill, action="append", default=[], metavar="SYSID@T[:UNTIL]",
                   help="vehicle SYSID goes silent at simulated time T (until UNTIL if given; repeatable)")
    s = p.add_argument_group("sensors")
    s.add_argument("--beams", type=_positive_int, default=16, help="range sensor beams (default 16)")
    s.add_argument("--fov", type=_real("an angle in (0, 360]", 0.0, 360.0, above=True), default=360.0,
                   help="range sensor field of view, deg (default 360)")
    s.add_argument("--range", type=_real(f"a range in [{_RNG_MAX.lo:g}, {_RNG_MAX.hi:g}] m", _RNG_MAX.lo, _RNG_MAX.hi),
                   default=_RNG_MAX.default, help="range sensor max range, m (default 120; RNG_MAX_M)")
    s.add_argument("--scan-hz", type=_positive, default=10.0, help="scans per simulated second (default 10)")
    s.add_argument("--no-noise", action="store_true", help="turn GPS, heading and range noise off")
    s.add_argument("--no-gps-bias", action="store_true",
                   help="keep the white GPS, heading and range noise but no GPS bias (what a map is scored "
                        "against when the bias, unobservable from GPS alone, should not count)")
    o = p.add_argument_group("output")
    o.add_argument("--truth-log", type=Path, default=None, help="JSON lines of true poses and hits (tests, scoring)")
    o.add_argument("--summary-json", type=Path, default=None, help="write the end-of-run summary as JSON")
    o.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def configs_from_args(args: argparse.Namespace) -> tuple[SimConfig, NetConfig]:
    noise = NoiseConfig.off() if args.no_noise else NoiseConfig()
    if args.no_gps_bias:
        noise = noise.without_bias()
    sensor = dataclasses.replace(RangeSensorConfig(), beams=args.beams, fov_deg=args.fov, max_range_m=args.range,
                                 scan_hz=args.scan_hz)
    streams = {"auto": None, "on": True, "off": False}[args.streams]
    try:
        params = checked_overrides(vehicle_param_specs(args.frame), dict(args.param))
    except ValueError as exc:
        raise ValueError(f"--param {exc}") from None
    params.setdefault("RNG_MAX_M", args.range)
    sim = SimConfig(vehicles=args.vehicles, frame=args.frame, autopilot=args.autopilot,
                    rate_hz=args.rate, seed=args.seed, noise=noise, sensor=sensor, streams=streams,
                    params=params, kills=tuple((k[0], k[1]) for k in args.kill),
                    revives=tuple((k[0], k[2]) for k in args.kill if k[2] is not None),
                    mission_item_timeout_s=max(args.mission_retry_ms, 1.0) / 1000.0, first_sysid=args.first_sysid)
    faults = FaultConfig(loss=args.loss, dup=args.dup, reorder=args.reorder, latency_ms=args.latency,
                         jitter_ms=args.jitter, corrupt=args.corrupt)
    gcs = None
    if args.base_port is None:
        default = DEFAULT_GCS_V6 if address_family(args.bind) == socket.AF_INET6 else DEFAULT_GCS
        gcs = parse_udp_address(args.gcs or default, args.bind)
    net = NetConfig(gcs=gcs, base_port=args.base_port, bind=args.bind, faults=faults, signing_key=args.signing_key,
                    seed=args.seed)
    return sim, net


def summary_dict(r: RunResult) -> dict:
    sim = r.sim
    links = []
    for ep in r.endpoints:
        links.append({"name": ep.name, **dataclasses.asdict(ep.stats),
                      "mission_answer_us": answer_summary(ep.answer_times),
                      "faults_out": dataclasses.asdict(ep.outbound.stats),
                      "faults_in": dataclasses.asdict(ep.inbound.stats)})
    vehicles = []
    for v in sim.vehicles:
        s = v.state
        vehicles.append({
            "sysid": v.sysid, "mode": v.profile.mode_name(v.autopilot.mode), "armed": v.autopilot.armed,
            "crashed": s.crashed, "silent": v.silent, "distance_m": round(s.distance_flown, 1),
            "mission_items": len(v.autopilot.items), "mission_seq": v.autopilot.cursor.seq,
            "mission_done": v.autopilot.cursor.finished, "received": v.counters.received, "sent": v.counters.sent,
            "uploads_ok": v.mission.counters.uploads_ok, "uploads_failed": v.mission.counters.uploads_failed,
        })
    return {
        "sim_time_s": round(r.sim_time_s, 3), "wall_time_s": round(r.wall_time_s, 3),
        "cpu_time_s": round(r.cpu_time_s, 3), "speedup": round(r.speedup, 2),
        "crashes": sim.counters.crashes, "rays": sim.counters.rays, "hits": sim.counters.hits,
        "messages": sim.counters.messages, "links": links, "vehicles": vehicles,
    }


def format_summary(d: dict) -> str:
    lines = [f"sitl-stub: {d['sim_time_s']:.1f} s simulated in {d['wall_time_s']:.1f} s "
             f"(x{d['speedup']:.1f}, cpu {d['cpu_time_s']:.1f} s), crashes {d['crashes']}, "
             f"range rays {d['rays']} ({d['hits']} hits)"]
    lines += [_link_line(link) for link in d["links"]]
    for v in d["vehicles"]:
        state = "CRASHED" if v["crashed"] else ("silent" if v["silent"] else ("armed" if v["armed"] else "disarmed"))
        lines.append(f"  vehicle {v['sysid']}: {v['mode']:<12} {state:<8} flew {v['distance_m']:.0f} m, "
                     f"mission {v['mission_seq']}/{v['mission_items']}{' done' if v['mission_done'] else ''}")
    return "\n".join(lines)


def _link_line(link: dict) -> str:
    if link["send_errors"]:  # what was queued is not what went out: say so, and why
        sent = (f"queued {link['tx_messages']} msgs but {link['send_errors']} of {link['tx_datagrams']} datagrams "
                f"failed to send ({link['last_send_error']})")
    else:
        sent = f"sent {link['tx_messages']} msgs"
    bad = link["rx_bad"] + link["rx_bad_signature"] + link["rx_unsigned_rejected"]
    return (f"  link {link['name']}: {sent}, received {link['rx_messages']}, rejected {bad} (bad {link['rx_bad']}, "
            f"bad signature {link['rx_bad_signature']}, unsigned {link['rx_unsigned_rejected']})")


def check_args(args: argparse.Namespace) -> None:
    """What no option can check alone; a ValueError names the options."""
    last = args.first_sysid + args.vehicles - 1
    if last > 255:
        raise ValueError(f"--first-sysid {args.first_sysid} with {args.vehicles} vehicles goes past sysid 255")
    if args.base_port is not None and args.base_port + args.vehicles - 1 > 65535:
        raise ValueError(f"--base-port {args.base_port} with {args.vehicles} vehicles goes past UDP port 65535")
    for sysid, at, _ in args.kill:
        if not args.first_sysid <= sysid <= last:
            raise ValueError(f"--kill {sysid}@{at:g}: no vehicle has sysid {sysid} (sysids {args.first_sysid}..{last})")
    _check_writable(args.truth_log, "--truth-log")
    _check_writable(args.summary_json, "--summary-json")


def _check_writable(path: Path | None, option: str) -> None:
    """Refuse at start a file the run could not write: the summary is written after a run of hours."""
    if path is None:
        return
    if path.is_dir():
        raise ValueError(f"{option} {path}: is a directory")
    if not path.parent.is_dir():
        raise ValueError(f"{option} {path}: there is no directory {path.parent}")
    if path.exists() and not path.is_file():  # a FIFO: its reader takes an open and close for the end
        if not os.access(path, os.W_OK):
            raise ValueError(f"{option} {path}: not writable")
        return
    # Tried, not asked: os.access says yes to root in /sys or /proc, where the write then fails.
    try:
        if path.exists():
            with open(path, "ab"):  # appends nothing: the file is as it was
                pass
        else:
            fd, probe = tempfile.mkstemp(dir=path.parent, prefix=".sitl-stub-probe-")
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{option} {path}: not writable ({exc.strerror or exc})") from None


def _start(args: argparse.Namespace) -> tuple[Simulation, NetConfig, IO[str] | None]:
    """Everything a run needs, checked before the first step; a ValueError says what is wrong."""
    check_args(args)
    world = load_world(args.world)
    sim_cfg, net = configs_from_args(args)
    sim = Simulation(world, sim_cfg)
    if not args.truth_log:
        return sim, net, None
    try:
        truth_file = open(args.truth_log, "w", buffering=1 << 16)
    except OSError as exc:
        raise ValueError(f"--truth-log {args.truth_log}: {exc.strerror or exc}") from None
    sim.truth = TruthLog(truth_file, world)
    return sim, net, truth_file


def _banner(sim: Simulation, net: NetConfig, speedup: float) -> str:
    if net.gcs is None:
        where = f"vehicle i listens on udp {net.bind}:{net.base_port}+i-1 " \
                f"(connect e.g. udpout:{net.bind}:{net.base_port})"
    else:
        where = f"sending to udp:{udp_text(net.gcs)} (connect e.g. udpin:{udp_text(net.gcs)})"
    cfg, world = sim.config, sim.world
    return (f"sitl-stub: world '{world.name}' ({len(world.obstacles)} obstacles), {cfg.vehicles} "
            f"{cfg.autopilot} {cfg.frame}(s), x{speedup or 'max'}; {where}")


def cmd_run(argv: Sequence[str]) -> int:
    args = run_parser().parse_args(argv)
    try:
        sim, net, truth_file = _start(args)
    except ValueError as exc:  # WorldError is one
        print(f"sitl-stub: {exc}", file=sys.stderr)
        return 2
    banner = _banner(sim, net, args.speedup)

    def progress(s: Simulation, wall: float) -> None:
        if not args.quiet and int(wall) % 5 == 0:
            print(f"  t={s.t:7.1f} s  msgs {s.counters.messages}  crashes {s.counters.crashes}", flush=True)

    try:
        result = asyncio.run(run(sim, net, speedup=args.speedup, duration=args.duration, progress=progress,
                                 ready=lambda eps: print(banner, flush=True)))
    except BrokenPipeError:
        raise  # our reader went away: `main` stops quietly
    except OSError as exc:
        print(f"sitl-stub: {exc}", file=sys.stderr)
        return 1
    finally:
        if truth_file:
            truth_file.close()
    summary = summary_dict(result)
    print(format_summary(summary), flush=True)
    if args.summary_json:
        try:
            args.summary_json.write_text(json.dumps(summary, indent=2))
        except OSError as exc:
            print(f"sitl-stub: --summary-json {args.summary_json}: {exc.strerror or exc}", file=sys.stderr)
            return 1
    return 0


def cmd_score(argv: Sequence[str]) -> int:
    from .score import MapError, format_table, score_files

    p = argparse.ArgumentParser(prog="sitl-stub score",
                                description="Score a map file against a world's true obstacles.")
    p.add_argument("world", help="world GeoJSON file or bundled world name")
    p.add_argument("map", type=Path, help="map.geojson written by the ground station")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    args = p.parse_args(argv)
    try:
        report = score_files(args.world, args.map)
    except (WorldError, MapError, OSError, ValueError) as exc:
        print(f"sitl-stub score: {exc}", file=sys.stderr)
        return 2
    try:
        print(json.dumps(report.to_dict(), indent=2) if args.json else format_table(report), flush=True)
    except BrokenPipeError:
        raise  # our reader went away: `main` stops quietly
    except OSError as exc:  # a full disk, a closed terminal
        print(f"sitl-stub score: cannot write the report: {exc.strerror or exc}", file=sys.stderr)
        return 1
    return 0


def cmd_worlds(argv: Sequence[str]) -> int:
    argparse.ArgumentParser(prog="sitl-stub worlds", description="List the bundled worlds.").parse_args(argv)
    for name in bundled_worlds():
        w = load_world(name)
        print(f"{name}: {len(w.obstacles)} obstacles, area {w.area.area / 1e6:.2f} km^2")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "score":
            return cmd_score(argv[1:])
        if argv and argv[0] == "worlds":
            return cmd_worlds(argv[1:])
        if argv and argv[0] == "run":
            argv = argv[1:]
        return cmd_run(argv)
    except BrokenPipeError:
        return closed_stdout()


def closed_stdout() -> int:
    """The reader of our output went away (``sitl-stub | head``): stop quietly, as a killed pipe would.

    stdout is pointed at /dev/null so that the interpreter's last flush does not fail again."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 128 + 13  # SIGPIPE


if __name__ == "__main__":
    sys.exit(main())
