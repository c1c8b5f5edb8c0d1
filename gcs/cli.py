"""The `gcs` command: mission transfer, a live vehicle table, and planning.

    gcs watch   --connect URL [--connect URL ...] [--duration S]
    gcs mission upload   --connect URL --sysid N FILE   (.waypoints or .plan)
    gcs mission download --connect URL --sysid N FILE
    gcs mission clear    --connect URL --sysid N
    gcs mission show     [--connect URL --sysid N] [FILE]
    gcs plan --area AREA.geojson --vehicles N --radius R --turn-radius RHO --out DIR
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from . import __version__
from .event_loop import EventLoopError
from .event_loop import run as run_loop

if TYPE_CHECKING:
    from .fleet.mapping import LiveMapper
from .link.address import AddressError, parse_address
from .link.transport import TransportError


def _connect_arg(text: str) -> str:
    try:
        parse_address(text)
    except AddressError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _add_link_args(p: argparse.ArgumentParser, sysid: bool = True) -> None:
    p.add_argument("--connect", type=_connect_arg, action="append", metavar="URL",
                   help="link to the vehicles (repeatable), e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, "
                        "serial:/dev/ttyACM0:57600, udp://:14540")
    if sysid:
        p.add_argument("--sysid", type=int, default=1, help="the vehicle's system id (default 1)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the vehicle (default 10)")
    p.add_argument("--tlog", default=None, help="also write every frame to this .tlog")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gcs", description="Swarm ground station: missions, telemetry, planning.")
    p.add_argument("--version", action="version", version=f"gcs {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    w = sub.add_parser("watch", help="print a live table of the vehicles heard")
    _add_link_args(w, sysid=False)
    w.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    w.add_argument("--interval", type=float, default=1.0, help="seconds between tables (default 1)")
    w.add_argument("--map", type=Path, default=None,
                   help="map the obstacles live (EKF per vehicle, range returns -> splinegons) and keep this "
                        "GeoJSON map file up to date; the final map is written on exit")
    w.add_argument("--map-every", type=float, default=10.0,
                   help="seconds between rewrites of the map file (default 10)")

    m = sub.add_parser("mission", help="upload, download, clear or show a mission")
    msub = m.add_subparsers(dest="action", metavar="ACTION")
    for action, needs_file in (("upload", True), ("download", True), ("clear", False), ("show", None)):
        a = msub.add_parser(action, help=f"{action} a mission")
        _add_link_args(a)
        a.add_argument("--type", choices=("mission", "fence", "rally"), default="mission")
        if needs_file:
            a.add_argument("file", type=Path, help="a .waypoints (QGC WPL 110) or .plan (QGroundControl) file")
        elif needs_file is None:
            a.add_argument("file", type=Path, nargs="?", help="show a file instead of the vehicle's mission")

    try:
        from .cli_plan import add_parser as add_plan
    except ImportError:  # the planner is optional until it lands
        add_plan = None
    if add_plan is not None:
        add_plan(sub)
    from .cli_replay import add_parser as add_replay

    add_replay(sub)
    return p


# -- mission files --------------------------------------------------------------
MISSION_TYPES = {"mission": 0, "fence": 1, "rally": 2}


def read_mission_file(path: Path, first_seq: int = 0) -> list:
    """Items as the vehicle numbers them: from 1 where it keeps home in item 0 (ArduPilot), else from 0.

    A .waypoints file holds home in its line 0 (Mission Planner and MAVProxy
    write it so): ArduPilot takes it as item 0; for PX4 it is dropped and
    the rest numbered from 0, as QGroundControl does. A .plan has no home
    item (plannedHomePosition is separate).
    """
    from dataclasses import replace

    from .formats import qgc_plan, waypoints

    text = path.read_text()
    if path.suffix.lower() == ".plan":
        return list(qgc_plan.parse_plan(text, first_seq=first_seq).items)
    items = list(waypoints.parse_waypoints(text))
    if first_seq == 0 and items and items[0].seq == 0:
        items = [replace(it, seq=k) for k, it in enumerate(items[1:])]
    return items


def write_mission_file(path: Path, items: Sequence, home: tuple[float, float, float]) -> None:
    """``home``: (lat, lon, alt AMSL); the .plan's plannedHomePosition, the .waypoints' line 0."""
    from dataclasses import replace

    from .formats import qgc_plan, waypoints
    from .protocol.dialect import mavlink as M
    from .protocol.mission import MissionItemInt

    if path.suffix.lower() == ".plan":
        path.write_text(qgc_plan.dump_plan(qgc_plan.QgcPlan(items=tuple(items), planned_home=home)))
        return
    first = items[0].seq if items else 1
    body = [replace(it, seq=k + 1) for k, it in enumerate(items)] if first == 0 else list(items)
    home_item = MissionItemInt(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 1, 1, 0.0, 0.0, 0.0, 0.0,
                               int(round(home[0] * 1e7)), int(round(home[1] * 1e7)), float(home[2]))
    path.write_text(waypoints.dump_waypoints((home_item, *body)))


def format_items(items: Sequence) -> str:
    lines = [f"{'seq':>4} {'frame':>5} {'command':>7} {'p1':>8} {'p2':>8} {'lat':>12} {'lon':>12} {'alt':>8}"]
    for it in items:
        lines.append(f"{it.seq:>4} {it.frame:>5} {it.command:>7} {it.param1:>8.2f} {it.param2:>8.2f} "
                     f"{it.x * 1e-7:>12.7f} {it.y * 1e-7:>12.7f} {it.z:>8.2f}")
    return "\n".join(lines)


class Progress:
    """One updating line on stderr for long transfers."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.last = 0.0
        self.tty = sys.stderr.isatty()

    def __call__(self, done: int, total: int) -> None:
        if total == 0:
            return  # a download before the vehicle said how many
        now = time.monotonic()
        if done < total and now - self.last < 0.2:
            return
        self.last = now
        end = "\n" if done >= total or not self.tty else "\r"
        print(f"{self.what}: {done}/{total} items", end=end, file=sys.stderr, flush=True)


async def _mission(args: argparse.Namespace) -> int:
    from .fleet import Fleet, FleetSettings
    from .protocol.mission import MissionError

    if args.action == "show" and args.file is not None and not args.connect:
        print(format_items(read_mission_file(args.file)))
        return 0
    if not args.connect:
        print("gcs mission: --connect URL is needed (e.g. --connect udpin:0.0.0.0:14550)", file=sys.stderr)
        return 2
    mtype = MISSION_TYPES[args.type]
    async with Fleet(FleetSettings(connect=tuple(args.connect), tlog=args.tlog)) as fleet:
        _say_tlog(fleet)
        try:
            v = await fleet.vehicle(args.sysid, timeout=args.timeout)
        except asyncio.TimeoutError:
            print(f"gcs mission: no heartbeat from sysid {args.sysid} on {', '.join(args.connect)} "
                  f"within {args.timeout:g} s", file=sys.stderr)
            return 1
        try:
            if args.action == "upload":
                items = read_mission_file(args.file, first_seq=v.profile.mission.first_seq(mtype))
                done = await v.upload_mission(items, mission_type=mtype, progress=Progress("upload"))
                print(f"uploaded {done.count} items to sysid {v.sysid} ({v.profile.name}), plan id {done.opaque_id}")
            elif args.action == "download" or args.action == "show":
                got = await v.download_mission(mission_type=mtype, progress=Progress("download"))
                if args.action == "download":
                    t = v.telemetry()
                    home = (t.lat, t.lon, t.alt_amsl) if math.isfinite(t.lat) else (0.0, 0.0, 0.0)
                    if got.home is not None:
                        home = (got.home.x * 1e-7, got.home.y * 1e-7, got.home.z)
                    write_mission_file(args.file, got.items, home)
                    print(f"downloaded {len(got.items)} items from sysid {v.sysid} to {args.file}")
                else:
                    print(format_items(got.items))
            else:
                await v.clear_mission(mission_type=mtype)
                print(f"cleared the {args.type} on sysid {v.sysid}")
        except MissionError as exc:
            print(f"gcs mission {args.action}: {exc}", file=sys.stderr)
            return 1
    return 0


async def _watch(args: argparse.Namespace) -> int:
    from .fleet import Fleet, FleetSettings

    if not args.connect:
        args.connect = ["udpin:0.0.0.0:14550"]
    async with Fleet(FleetSettings(connect=tuple(args.connect), tlog=args.tlog)) as fleet:
        _say_tlog(fleet)
        mapper = None
        if args.map is not None:
            from .fleet.mapping import LiveMapper

            mapper = LiveMapper.attach(fleet)
        t0 = last_map = time.monotonic()
        try:
            while args.duration is None or time.monotonic() - t0 < args.duration:
                await asyncio.sleep(args.interval)
                print(watch_table(fleet), flush=True)
                if mapper is not None and time.monotonic() - last_map >= args.map_every:
                    last_map = time.monotonic()
                    _write_map(mapper, args.map, final=False)  # the session's latest fusion
        finally:
            if mapper is not None:
                try:
                    _write_map(mapper, args.map, final=True)
                finally:
                    mapper.close()
    return 0


def _say_tlog(fleet: object) -> None:
    tlog = getattr(fleet.router, "tlog", None)  # type: ignore[attr-defined]
    if tlog is None:
        return
    if tlog.path != tlog.requested:
        print(f"tlog: {tlog.requested} exists, not touched; this session goes to {tlog.path}", file=sys.stderr)
    else:
        print(f"tlog: {tlog.path}", file=sys.stderr)


def _write_map(mapper: LiveMapper, path: Path, *, final: bool) -> None:
    """Write the map file atomically (a reader never sees half a file); ``final`` fuses first.

    Mid-run, the map is the latest fusion the mapping thread has finished
    (the session fuses every 10 s of message time), one of the maps `gcs
    replay` of the tlog rebuilds.
    """
    import json

    if final:
        mapper.fuse(final=True)
    fc = mapper.map_geojson()
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(fc))
    tmp.replace(path)
    health = ""
    worker = mapper.worker
    if worker is not None and not worker.alive:
        health += ", the mapping thread has stopped (the map is as of then)"
    elif worker is not None and (queued := worker.backlog):
        health += f", {queued} mapping call(s) queued"  # the map lags the telemetry
    if mapper.errors:
        health += f", {mapper.errors} mapping error(s) (see the log)"
    print(f"map: {len(fc['features'])} obstacle(s) -> {path}{health}", file=sys.stderr, flush=True)


def watch_table(fleet: object) -> str:
    rows = [f"{'sysid':>5} {'firmware':<10} {'mode':<13} {'armed':<5} {'lat':>11} {'lon':>11} {'alt':>6} "
            f"{'hdg':>5} {'mission':>9} {'msgs':>7} {'loss':>5} {'state':<5}"]
    for sysid in sorted(fleet.vehicles):
        v = fleet.vehicles[sysid]
        t = v.telemetry()
        pos = (f"{t.lat:>11.6f} {t.lon:>11.6f} {t.alt_rel:>6.1f}" if math.isfinite(t.lat)
               else f"{'-':>11} {'-':>11} {'-':>6}")
        hdg = f"{t.heading_deg:>5.0f}" if math.isfinite(t.heading_deg) else f"{'-':>5}"
        mission = f"{t.mission_seq}/{t.mission_total}" if t.mission_total else "-"
        rows.append(f"{sysid:>5} {v.profile.name:<10} {t.mode:<13} {'yes' if t.armed else 'no':<5} {pos} {hdg} "
                    f"{mission:>9} {v.messages_seen:>7} {v.link_loss:>5.1%} {'LOST' if v.lost else 'ok':<5}")
    links = "  ".join(f"{l.address}: rx {l.counters.received} tx {l.counters.sent} bad crc {l.counters.bad_crc}"
                      for l in fleet.router.links)
    return "\n".join(rows + [links, ""])


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        if args.command == "watch":
            return run_loop(_watch(args))
        if args.command == "mission":
            if args.action is None:
                parser.parse_args(["mission", "--help"])
            return run_loop(_mission(args))
        if args.command == "plan":
            from .cli_plan import run as run_plan

            return run_plan(args)
        if args.command == "replay":
            from .cli_replay import run as run_replay

            return run_replay(args)
    except (TransportError, AddressError, EventLoopError) as exc:
        print(f"gcs: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"gcs: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
