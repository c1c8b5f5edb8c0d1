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
import os
import signal
import sys
import time
from collections.abc import AsyncIterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from . import __version__
from .event_loop import EventLoopError
from .event_loop import run as run_loop

if TYPE_CHECKING:
    from .fleet.mapping import LiveMapper
from .cli_args import non_negative, positive, whole
from .cli_files import probe_directory, replace_files
from .link.address import AddressError, parse_address
from .link.transport import TransportError
from .protocol.mission import FENCE, MISSION, RALLY


def _connect_arg(text: str) -> str:
    try:
        parse_address(text)
    except AddressError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _add_link_args(p: argparse.ArgumentParser, sysid: bool = True) -> None:
    p.add_argument("--connect", type=_connect_arg, action="append", metavar="URL",
                   help="link to the vehicles (repeatable), e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, "
                        "serial:/dev/ttyACM0:57600, udp://:14540" + ("" if sysid else
                                                                      " (default udpin:0.0.0.0:14550)"))
    if sysid:
        p.add_argument("--sysid", type=whole(1, 255, " (0 is broadcast)"), default=1, help="the vehicle's system id (default 1)")
        p.add_argument("--timeout", type=positive, default=10.0,
                       help="seconds to wait for the vehicle's heartbeat (default 10)")
    else:  # `gcs watch` waits for nobody; the option it once took (and ignored) still parses
        p.add_argument("--timeout", type=positive, default=None, help=argparse.SUPPRESS)
    p.add_argument("--signing-key", type=signing_key, default=None, metavar="KEY",
                   help="MAVLink 2 signing: 64 hex digits, or a passphrase (its SHA-256, as MAVProxy and "
                        "sitl-stub take it); our frames are signed and the vehicles' must be" +
                        ("" if sysid else " (every vehicle heard shares the key)"))
    p.add_argument("--tlog", default=None, help="also write every frame to this .tlog")


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (the usage block above it buried the error), naming the
    --help to read; subcommands' parsers are of this class too."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="gcs", description="Swarm ground station: missions, telemetry, planning.")
    p.add_argument("--version", action="version", version=f"gcs {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    from .cli_replay import home_option

    w = sub.add_parser("watch", help="print a live table of the vehicles heard")
    _add_link_args(w, sysid=False)
    w.add_argument("--duration", type=non_negative, default=None, help="stop after this many seconds")
    w.add_argument("--interval", type=positive, default=1.0, help="seconds between tables (default 1)")
    w.add_argument("--map", type=Path, default=None,
                   help="map the obstacles live (EKF per vehicle, range returns -> splinegons) and keep this "
                        "GeoJSON map file up to date; the final map is written on exit")
    w.add_argument("--map-every", type=positive, default=10.0,
                   help="seconds between rewrites of the map file (default 10)")
    w.add_argument("--home", type=home_option, default=None,
                   help="with --map: the local frame's origin LON,LAT[,ALT] in degrees and metres MSL (default: the "
                        "first HOME_POSITION or fix heard); a vehicle over 100 km from it is warned of")

    m = sub.add_parser("mission", help="upload, download, clear or show a mission")
    msub = m.add_subparsers(dest="action", metavar="ACTION")
    for action, needs_file in (("upload", True), ("download", True), ("clear", False), ("show", None)):
        a = msub.add_parser(action, help=f"{action} a mission")
        _add_link_args(a)
        a.add_argument("--type", choices=("mission", "fence", "rally"), default="mission",
                       help="what to transfer (default mission); a .plan's geoFence or rallyPoints for fence or "
                            "rally, a .waypoints file's items as they are")
        a.add_argument("--retries", type=whole(0), default=5,
                       help="resends per stage before a transfer fails (default 5, the dev guide's; "
                            "raise it on a lossy long-range link)")
        if needs_file:
            a.add_argument("file", type=Path, help="a .waypoints (QGC WPL 110) or .plan (QGroundControl) file")
        elif needs_file is None:
            a.add_argument("file", type=Path, nargs="?", help="show a file instead of the vehicle's mission")

    from .cli_plan_args import add_parser as add_plan
    from .cli_replay import add_parser as add_replay

    add_plan(sub)

    add_replay(sub)
    return p


# -- mission files --------------------------------------------------------------
MISSION_TYPES = {"mission": MISSION, "fence": FENCE, "rally": RALLY}


class FileProblem(Exception):
    """A mission file that cannot be read or written: the message says which and why, in one line."""


def _text(path: Path) -> str:
    from .cli_files import InputFileError, read_text_file

    try:
        return read_text_file(path, what="a .waypoints or .plan file")
    except InputFileError as exc:
        raise FileProblem(str(exc)) from None


def read_mission_file(path: Path, first_seq: int = 0, mission_type: int = 0) -> list:
    """`read_mission`'s items."""
    return read_mission(path, first_seq, mission_type)[0]


def read_mission(path: Path, first_seq: int = 0, mission_type: int = 0) -> tuple[list, int | None]:
    """Items as the vehicle numbers them, and a .plan's ``firmwareType`` (None for a .waypoints file, which
    has none): items from 1 where the vehicle keeps home in item 0 (ArduPilot), else from 0.

    A .waypoints file holds home in its line 0 (Mission Planner and MAVProxy
    write it so): ArduPilot takes it as item 0; for PX4 it is dropped and
    the rest numbered from 0, as QGroundControl does. A .plan has no home
    item (plannedHomePosition is separate). A fence or rally points come
    from a .plan's geoFence or rallyPoints (`gcs.formats.fence_rally`), or
    from a .waypoints file's items as they are (MAVProxy saves them so,
    numbered from 0, without a home line). `FileProblem` says what is wrong.
    """
    from dataclasses import replace

    from .formats import fence_rally, qgc_plan, waypoints
    from .formats._common import MissionFileError

    text = _text(path)
    try:
        if path.suffix.lower() == ".plan":
            # A fence or rally points come from their own parts: the plan's survey need not be readable.
            plan = qgc_plan.parse_plan(text, first_seq=first_seq, items=mission_type == MISSION)
            if mission_type == FENCE:
                return fence_rally.fence_items(plan.fence_circles, plan.fence_polygons, plan.breach_return), \
                    plan.firmware_type
            if mission_type == RALLY:
                return fence_rally.rally_items(plan.rally_points), plan.firmware_type
            return list(plan.items), plan.firmware_type
        items = list(waypoints.parse_waypoints(text, mission_type))
        fence_rally.check_items(items, mission_type)
    except MissionFileError as exc:
        raise FileProblem(f"{path}: {exc}") from None
    if mission_type == MISSION and first_seq == 0 and items and items[0].seq == 0:
        items = [replace(it, seq=k) for k, it in enumerate(items[1:])]
    return items, None


def write_mission_file(path: Path, items: Sequence, home: tuple[float, float, float], mission_type: int = 0,
                       *, firmware_type: int | None = None, vehicle_type: int | None = None) -> None:
    """``home``: (lat, lon, alt AMSL); the .plan's plannedHomePosition, the .waypoints' line 0 (a mission's
    only). ``firmware_type``/``vehicle_type`` (MAV_AUTOPILOT, MAV_TYPE) go into a .plan as QGC writes them.

    Into an existing .plan only the part transferred is written: a fence downloaded into a site's plan
    keeps its mission and rally points (and a mission its fence). An existing .plan this reader cannot
    read whole is not overwritten: what it holds would be lost.
    """
    from dataclasses import replace

    from .formats import fence_rally, qgc_plan, waypoints
    from .formats._common import MissionFileError
    from .protocol.dialect import mavlink as M
    from .protocol.mission import MissionItemInt

    try:
        if path.suffix.lower() == ".plan":
            meta = {k: v for k, v in (("firmware_type", firmware_type), ("vehicle_type", vehicle_type)) if v is not None}
            plan = qgc_plan.QgcPlan(items=(), planned_home=home, **meta)
            if path.exists():
                try:
                    plan = replace(qgc_plan.parse_plan(_text(path)), planned_home=home, **meta)
                except MissionFileError as exc:
                    raise MissionFileError(f"exists and cannot be read whole ({exc}), so it is not overwritten: "
                                           "give a new file name") from None
            if mission_type == FENCE:
                circles, polygons, breach = fence_rally.fence_from_items(items)
                plan = replace(plan, fence_circles=circles, fence_polygons=polygons, breach_return=breach)
            elif mission_type == RALLY:
                plan = replace(plan, rally_points=fence_rally.rally_from_items(items))
            else:  # QGC numbers a plan's items from 1 (doJumpId), whichever way the vehicle does
                plan = replace(plan, items=tuple(replace(it, seq=k + 1) for k, it in enumerate(items)))
            text = qgc_plan.dump_plan(plan)
        elif mission_type != MISSION:
            text = waypoints.dump_waypoints(items)
        else:
            first = items[0].seq if items else 1
            body = [replace(it, seq=k + 1) for k, it in enumerate(items)] if first == 0 else list(items)
            home_item = MissionItemInt(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 1, 1, 0.0, 0.0, 0.0, 0.0,
                                       int(round(home[0] * 1e7)), int(round(home[1] * 1e7)), float(home[2]))
            text = waypoints.dump_waypoints((home_item, *body))
    except MissionFileError as exc:
        raise FileProblem(f"{path}: {exc}") from None
    try:
        path.write_text(text)
    except OSError as exc:
        raise FileProblem(f"{path}: {exc.strerror or exc}") from None


def _check_writable(path: Path) -> None:
    """Before a download: a file we could not write would lose the mission fetched. (The file itself is
    written, not a temporary beside it: a writable file in a read-only directory will do.)  Tried, not
    asked: ``os.access`` says yes to root in /sys and /proc."""
    if path.is_dir():
        raise FileProblem(f"{path}: is a directory")
    if path.exists():
        if not path.is_file():  # a FIFO: its reader takes an open and close for the end of what it reads
            if not os.access(path, os.W_OK):
                raise FileProblem(f"{path}: not writable")
            return
        try:
            with open(path, "ab"):  # appends nothing
                pass
        except OSError as exc:
            raise FileProblem(f"{path}: not writable ({exc.strerror or exc})") from None
        return
    parent = path.parent
    if not parent.is_dir():
        raise FileProblem(f"{path}: no directory {parent}")
    _can_write_in(parent, str(path))


def _can_write_in(directory: Path, label: str) -> None:
    """Make and remove a file in ``directory`` (`probe_directory`), or say in a `FileProblem` why not."""
    try:
        probe_directory(directory)
    except OSError as exc:
        raise FileProblem(f"{label}: cannot write in {directory} ({exc.strerror or exc})") from None


def _check_tlog(path: Path) -> None:
    """Before the links open: the tlog is a new file (`TlogWriter` makes its directory and never writes
    over a file), so its directory must take one; it had failed as the fleet started, with a bare errno."""
    if path.is_dir():
        raise FileProblem(f"--tlog {path}: is a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FileProblem(f"--tlog {path}: cannot write in {path.parent} ({exc.strerror or exc})") from None
    _can_write_in(path.parent, f"--tlog {path}")


def _check_map_file(path: Path, tlog: str | Path | None) -> None:
    """Before a watch: the map file is replaced whole from a temporary beside it, so its directory must
    take a file; and what it replaces must be a map (a tlog named by mistake was overwritten)."""
    if path.is_dir():
        raise FileProblem(f"--map {path}: is a directory")
    if not path.parent.is_dir():
        raise FileProblem(f"--map {path}: no directory {path.parent}")
    if tlog is not None and path.resolve() == Path(tlog).resolve():
        raise FileProblem(f"--map {path}: is the --tlog too")
    _can_write_in(path.parent, f"--map {path}")
    if path.exists():
        try:
            with open(path, "rb") as f:
                head = f.read(64).lstrip()
        except OSError as exc:
            raise FileProblem(f"--map {path}: cannot read what it would replace: {exc.strerror or exc}") from None
        if head and not head.startswith(b"{"):
            raise FileProblem(f"--map {path}: exists and is not a GeoJSON map; not replaced")


def _warn_far_items(items: Sequence, t: object, path: Path, sysid: int) -> None:
    """Say so, before the upload, when the file's first positioned item is far from where the vehicle is:
    a plan of another site (a Boulder plan went up to a vehicle in Zurich without a word).  Only when the
    vehicle has sent its position; the upload goes ahead (a plan made in the office is legitimate)."""
    from .estimation.frames import ground_distance_m
    from .formats._common import GLOBAL_FRAMES, NAN_XY, POSITIONAL_COMMANDS
    from .planner.area import MAX_HOME_DISTANCE_M  # where another site begins, as `gcs plan` has it

    if not (math.isfinite(t.lat) and math.isfinite(t.lon)) or (t.lat, t.lon) == (0.0, 0.0):
        return  # no fix yet: 0, 0 is what autopilots send before one (common.xml: "not available")
    for it in items:
        # A positional command's x/y only (a gimbal's pitch or a camera's trigger distance is no latitude);
        # the file's reader has refused one out of range (`check_file_item`).
        if it.command in POSITIONAL_COMMANDS and it.frame in GLOBAL_FRAMES and NAN_XY not in (it.x, it.y) \
                and (it.x, it.y) != (0, 0):
            d = ground_distance_m(t.lon, t.lat, it.y * 1e-7, it.x * 1e-7)
            if d > MAX_HOME_DISTANCE_M:
                print(f"gcs mission: warning: {path}'s item {it.seq} is {d / 1000:.0f} km from sysid {sysid} "
                      f"({t.lat:.5f}, {t.lon:.5f}): a plan of another site?", file=sys.stderr, flush=True)
            return


def _warn_firmware(path: Path, planned: int | None, autopilot: int, sysid: int, name: str) -> None:
    """Say so when a .plan was made for the other firmware (its ``firmwareType``, ``planned``): ArduPilot
    and PX4 read some commands and the home item differently.  The upload goes ahead."""
    from .formats.qgc_plan import FIRMWARE

    names = {v: k for k, v in FIRMWARE.items()}
    if planned in (FIRMWARE["ardupilot"], FIRMWARE["px4"]) and autopilot in names and planned != autopilot:
        print(f"gcs mission: warning: {path} was planned for {names[planned]} (firmwareType {planned}); sysid "
              f"{sysid} is {name}", file=sys.stderr, flush=True)


def format_items(items: Sequence) -> str:
    from .formats._common import xy_to_file

    lines = [f"{'seq':>4} {'frame':>5} {'command':>7} {'p1':>8} {'p2':>8} {'lat':>12} {'lon':>12} {'alt':>8}"]
    for it in items:
        lat, lon = (xy_to_file(v, it.frame) for v in (it.x, it.y))  # unset (NaN) prints as nan, not INT32_MAX
        lines.append(f"{it.seq:>4} {it.frame:>5} {it.command:>7} {it.param1:>8.2f} {it.param2:>8.2f} "
                     f"{lat:>12.7f} {lon:>12.7f} {it.z:>8.2f}")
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


def _fleet_settings(args: argparse.Namespace, sysids: Sequence[int] = ()) -> object:
    from .fleet import FleetSettings
    from .protocol.mission import TransferSettings

    if args.tlog is not None:
        _check_tlog(Path(args.tlog))
    keys: tuple[tuple[int, bytes], ...] = ()
    if args.signing_key is not None:
        keys = tuple((sysid, args.signing_key) for sysid in (sysids or range(1, 256)))
    extra = {"transfer": TransferSettings(retries=args.retries)} if hasattr(args, "retries") else {}
    return FleetSettings(connect=tuple(args.connect), tlog=args.tlog, signing_keys=keys,
                         signing_required=tuple(s for s, _ in keys), **extra)


def signing_key(text: str) -> bytes:
    """64 hex digits are the key itself; anything else is a passphrase, hashed with SHA-256 (MAVProxy's
    ``signing setup``, and sitl-stub's ``--signing-key``, which sitl_stub writes for itself: it never
    imports gcs)."""
    import hashlib

    t = text.strip()
    if not t:
        raise argparse.ArgumentTypeError("empty: give 64 hex digits or a passphrase")
    if len(t) == 64:
        try:
            return bytes.fromhex(t)
        except ValueError:
            pass
    return hashlib.sha256(t.encode()).digest()


def _counted(v: object, mtype: int, kind: str, count: int) -> str:
    """"12 mission items and home as item 0": what was transferred, ArduPilot's home item named apart."""
    home = v.profile.mission.home_applies(mtype) and count > 0  # type: ignore[attr-defined]
    n = count - 1 if home else count
    return f"{n} {kind} item{'s' if n != 1 else ''}{' and home as item 0' if home else ''}"


async def _mission(args: argparse.Namespace) -> int:
    from .fleet import Fleet
    from .protocol.mission import MissionError, MissionTimeout

    mtype = MISSION_TYPES[args.type]
    if args.action == "show" and args.file is not None:
        if args.connect:
            print(f"gcs mission show: showing {args.file}; --connect is not used with a FILE", file=sys.stderr)
        print(format_items(read_mission_file(args.file, mission_type=mtype)))
        return 0
    if not args.connect:
        print("gcs mission: --connect URL is needed (e.g. --connect udpin:0.0.0.0:14550)", file=sys.stderr)
        return 2
    # The file is checked before any link opens: a typo must not wait out a heartbeat first.
    if args.action == "upload" and not read_mission_file(args.file, mission_type=mtype):
        # An empty upload replaces what the vehicle holds with nothing: a plan without a geoFence
        # given with --type fence cleared the vehicle's fence, and said "uploaded 0 fence items".
        part = {"mission": "mission items", "fence": "geoFence", "rally": "rallyPoints"}[args.type]
        raise FileProblem(f"{args.file}: no {part} to upload; the vehicle's are left as they are "
                          f"(`gcs mission clear --type {args.type}` empties them)")
    elif args.action == "download":
        _check_writable(args.file)
    async with Fleet(_fleet_settings(args, (args.sysid,))) as fleet:
        _say_tlog(fleet)
        try:
            v = await fleet.vehicle(args.sysid, timeout=args.timeout)
        except asyncio.TimeoutError:
            hint = " (with --signing-key, a vehicle signing with another key is not heard)" if args.signing_key else ""
            print(f"gcs mission: no heartbeat from sysid {args.sysid} on {', '.join(args.connect)} "
                  f"within {args.timeout:g} s{hint}", file=sys.stderr)
            return 1
        try:
            if args.action == "upload":
                first = v.profile.mission.first_seq(mtype)
                items, planned_for = read_mission(args.file, first_seq=first, mission_type=mtype)
                _warn_far_items(items, v.telemetry(), args.file, v.sysid)
                _warn_firmware(args.file, planned_for, v.autopilot, v.sysid, v.profile.name)
                done = await v.upload_mission(items, mission_type=mtype, progress=Progress("upload"))
                print(f"uploaded {_counted(v, mtype, args.type, done.count)} to sysid {v.sysid} "
                      f"({v.profile.name}), plan id {done.opaque_id}")
            elif args.action == "download" or args.action == "show":
                got = await v.download_mission(mission_type=mtype, progress=Progress("download"))
                if args.action == "download":
                    t = v.telemetry()
                    home = (t.lat, t.lon, t.alt_amsl) if math.isfinite(t.lat) else (0.0, 0.0, 0.0)
                    if got.home is not None:
                        home = (got.home.x * 1e-7, got.home.y * 1e-7, got.home.z)
                    write_mission_file(args.file, got.items, home, mtype, firmware_type=v.autopilot,
                                       vehicle_type=v.mav_type)
                    n = len(got.items) + (got.home is not None)
                    print(f"downloaded {_counted(v, mtype, args.type, n)} from sysid {v.sysid} to {args.file}")
                else:
                    print(format_items(got.items))
            else:
                await v.clear_mission(mission_type=mtype)
                print(f"cleared the {args.type} on sysid {v.sysid}")
        except MissionError as exc:
            print(f"gcs mission {args.action}: {exc}", file=sys.stderr)
            if isinstance(exc, MissionTimeout) and args.signing_key is None:
                # Heard but not answering: a vehicle that requires signing drops our unsigned frames.
                print("gcs mission: if the vehicle requires MAVLink signing, give its key with --signing-key; on a "
                      "lossy link, raise --retries", file=sys.stderr)
            return 1
    return 0


async def _watch(args: argparse.Namespace) -> int:
    if not args.connect:
        args.connect = ["udpin:0.0.0.0:14550"]
    if args.map is not None:
        _check_map_file(args.map, args.tlog)  # at the start, not at the first rewrite minutes later
    # SIGTERM (a service manager, `timeout`) ends the watch as Ctrl-C does: the final map is still
    # written. The handler stays until the fleet has closed, so a second SIGTERM cannot cut that short.
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    try:
        loop.add_signal_handler(signal.SIGTERM, stop.set)
    except (NotImplementedError, RuntimeError):  # no signal handlers on this loop (Windows)
        pass
    try:
        return await _watch_fleet(args, stop)
    finally:
        try:
            loop.remove_signal_handler(signal.SIGTERM)
        except (NotImplementedError, RuntimeError):
            pass


async def _watch_fleet(args: argparse.Namespace, stop: asyncio.Event) -> int:
    from .fleet import Fleet

    mapper = None
    map_failures = 0
    interrupted = False
    failure: Exception | None = None
    fleet = Fleet(_fleet_settings(args))
    if args.map is not None:
        from .fleet.mapping import LiveMapper

        # Before the links open: a datagram read while they still open went into the tlog, and had not
        # been mapped (the final map was then not the one `gcs replay` of the tlog rebuilds).
        mapper = LiveMapper.attach(fleet, home=args.home)
    opened = False
    try:
        async with fleet:
            opened = True
            _say_tlog(fleet)
            t0 = last_map = time.monotonic()
            far: set[int] = set()
            texts: list[object] = []  # what the vehicles said since the last table (a crash, a failsafe)
            listener = asyncio.create_task(_collect(fleet.events(), texts))
            try:
                while args.duration is None or time.monotonic() - t0 < args.duration:
                    try:
                        await asyncio.wait_for(stop.wait(), args.interval)
                        break
                    except asyncio.TimeoutError:
                        pass
                    for line in status_lines(texts):
                        print(line)
                    texts.clear()
                    print(watch_table(fleet), flush=True)
                    if mapper is not None:
                        _warn_far(mapper, far)
                        if time.monotonic() - last_map >= args.map_every:
                            last_map = time.monotonic()
                            map_failures += not _write_map(mapper, args.map)  # the latest fusion
            except asyncio.CancelledError:
                # Ctrl-C: asyncio.Runner cancels this task. The links close as on any stop, and the final
                # map is still made.
                _uncancel()
                interrupted = True
            except Exception as exc:  # noqa: BLE001 - e.g. a broken pipe under `| head`: raised after the map
                failure = exc
            finally:
                listener.cancel()
            if failure is None:
                try:
                    for line in status_lines(texts):  # said after the last table
                        print(line, flush=True)
                except Exception as exc:  # noqa: BLE001 - the reader went away
                    failure = exc
    except asyncio.CancelledError:  # a Ctrl-C as the links opened or closed
        _uncancel()
        interrupted = True
    except BaseException:  # a link that would not open: no map to make
        if mapper is not None:
            mapper.close()
        raise
    code = 130 if interrupted else 128 + signal.SIGTERM if stop.is_set() else 0
    if mapper is not None and not opened:
        # A Ctrl-C as a link still opened (a TCP connect to a vehicle that drops SYNs hangs for minutes):
        # nothing was heard, and a final map would have replaced the map file with an empty one.
        mapper.close()
        print(f"gcs watch: interrupted before the links opened: {args.map} not touched", file=sys.stderr)
        mapper = None
    if mapper is not None:
        # Fused once the links are closed: the mapper was fed everything the tlog recorded, up to the
        # last datagram read as they closed (fused while they were open, the replay of the tlog had
        # seconds of telemetry the live map had not).
        tlog = getattr(fleet.router, "tlog", None)
        ok = await _final_phase(mapper, args.map, map_failures, None if tlog is None else tlog.path)
        code = 130 if ok is None else code if ok else 1
    if failure is not None:
        raise failure
    return code


def _uncancel() -> None:
    """Take back the cancel that asyncio.Runner made of a Ctrl-C: the watch ends in its own time."""
    task = asyncio.current_task()
    if task is not None:
        task.uncancel()


async def _final_phase(mapper: LiveMapper, path: Path, failures: int, tlog: Path | None) -> bool | None:
    """`_final_map` on a thread of its own, so that a Ctrl-C still ends the wait for it (the fusion is one
    call: it cannot be cut short, only left); None when one did."""
    import contextlib
    import threading

    loop = asyncio.get_running_loop()
    done: asyncio.Future[bool] = loop.create_future()

    def settle(ok: bool | None, exc: BaseException | None) -> None:
        if done.done():
            return
        if exc is None:
            done.set_result(bool(ok))
        else:
            done.set_exception(exc)

    def work() -> None:
        exc: BaseException | None = None
        ok = None
        try:
            ok = _final_map(mapper, path, failures, tlog)
        except BaseException as err:  # noqa: BLE001 - handed to the loop that waits for it
            exc = err
        with contextlib.suppress(RuntimeError):  # the loop is gone: a Ctrl-C ended the wait for this
            loop.call_soon_threadsafe(settle, ok, exc)

    if mapper.worker is not None and (queued := mapper.worker.backlog):
        print(f"gcs watch: the final map after {queued} queued mapping call(s) (Ctrl-C to keep the map file "
              f"as it is)", file=sys.stderr, flush=True)
    interrupt = asyncio.Event()
    try:  # in place of asyncio.Runner's handler, whose second Ctrl-C raises wherever the loop is
        loop.add_signal_handler(signal.SIGINT, interrupt.set)
        ours = True
    except (NotImplementedError, RuntimeError, ValueError):  # no handlers on this loop, or not the main thread
        ours = False
    threading.Thread(target=work, name="gcs-final-map", daemon=True).start()
    waiter = asyncio.ensure_future(interrupt.wait())
    try:
        await asyncio.wait({done, waiter}, return_when=asyncio.FIRST_COMPLETED)
    except asyncio.CancelledError:
        _uncancel()
    finally:
        waiter.cancel()
        if ours:
            loop.remove_signal_handler(signal.SIGINT)
    if done.done():
        return done.result()
    print(f"gcs watch: interrupted: {path} is as its last write left it, without the final fusion; "
          f"{_rebuild_hint(tlog)}", file=sys.stderr, flush=True)
    return None


def _rebuild_hint(tlog: Path | None) -> str:
    return f"`gcs replay {tlog} --out DIR` rebuilds it" if tlog is not None and tlog.exists() else "it is lost"


def _final_map(mapper: LiveMapper, path: Path, failures: int, tlog: Path | None) -> bool:
    """The final fusion, written; whether both went through. A fusion that fails leaves the latest
    live one to write."""
    again = _rebuild_hint(tlog)
    try:
        try:
            mapper.fuse(final=True)
            fused = True
        except Exception as exc:  # noqa: BLE001 - a mapping bug must not lose the map the watch has
            print(f"gcs watch: the final fusion failed ({type(exc).__name__}: {exc}); writing the latest live "
                  f"map instead; {again}", file=sys.stderr)
            fused = False
        written = _write_map(mapper, path, final=True)
    finally:
        mapper.close()
    if not written:
        print(f"gcs watch: the final map could not be written ({failures} earlier write(s) failed too); "
              f"{again}", file=sys.stderr)
    return fused and written


def _warn_far(mapper: LiveMapper, warned: set[int]) -> None:
    """Say once of each vehicle that flies too far from the map's origin (`far_from_origin`, which
    `gcs replay` says too)."""
    from .cli_replay import far_from_origin

    tracker = mapper.session.tracker
    for sysid in tracker.sysids():
        said = None if sysid in warned else far_from_origin(tracker, sysid, tracker.pose(sysid))
        if said is None:
            continue
        warned.add(sysid)
        print(f"map: {said} (map one area per watch, or give --home near it)", file=sys.stderr, flush=True)


def _say_tlog(fleet: object) -> None:
    tlog = getattr(fleet.router, "tlog", None)  # type: ignore[attr-defined]
    if tlog is None:
        return
    if tlog.path != tlog.requested:
        print(f"tlog: {tlog.requested} exists, not touched; this session goes to {tlog.path}", file=sys.stderr)
    else:
        print(f"tlog: {tlog.path}", file=sys.stderr)


def _write_map(mapper: LiveMapper, path: Path, *, final: bool = False) -> bool:
    """Write the map file atomically (a reader never sees half a file), with a line on how the mapping
    goes. Whether it was written: a full disk or a removed directory is said and the watch goes on (the
    telemetry matters more than this copy of the map), with the next write trying again.

    Mid-run, the map is the latest fusion the mapping thread has finished
    (the session fuses where a refit meets another vehicle's obstacle, and
    every 10 s of message time), one of the maps `gcs replay` of the tlog
    rebuilds.
    """
    import json

    fc = mapper.map_geojson()
    try:
        replace_files({path: json.dumps(fc)})
    except OSError as exc:
        print(f"map: cannot write {path}: {exc.strerror or exc}; the watch goes on", file=sys.stderr, flush=True)
        return False
    health = ""
    worker = mapper.worker
    if worker is not None and not worker.alive:
        health += ", the mapping thread has stopped (the map is as of then)"
    elif worker is not None and (queued := worker.backlog):
        health += f", {queued} mapping call(s) queued"  # the map lags the telemetry
    if mapper.errors:
        health += f", {mapper.errors} mapping error(s) (logged once, with the first one's traceback)"
    # The final map says what it was built from: `gcs replay` of the tlog takes the same messages (its
    # replay.json: `messages` less `skipped_other_components`, which there holds our own frames too).
    used = mapper.session.counters["messages"] - mapper.session.counters["other_components"]
    what = f"final: {len(fc['features'])} obstacle(s) from {used} autopilot messages" if final \
        else f"{len(fc['features'])} obstacle(s)"
    print(f"map: {what} -> {path}{health}{_refusals(mapper)}", file=sys.stderr, flush=True)
    return True


def _refusals(mapper: LiveMapper) -> str:
    """What the estimation refused, by reason over all vehicles (as `gcs replay`'s replay.json has them per
    vehicle), and a vehicle whose messages keep landing on another clock than its own (`sysid_clash`,
    which `gcs replay` says too)."""
    from collections import Counter

    from .cli_replay import sysid_clash

    tracker = mapper.session.tracker
    total: Counter[str] = Counter()
    clash = []
    for sysid in tracker.sysids():
        total.update(dict(tracker.rejects(sysid).items()))
        said = sysid_clash(tracker, sysid)
        if said is not None:
            clash.append(said)
    out = "; refused: " + ", ".join(f"{k} {n}" for k, n in sorted(total.items()) if n) if sum(total.values()) else ""
    return out + "".join(f"; {c}" for c in clash)


# HEARTBEAT.system_status as the table's state column shows it (MAV_STATE); standby, active, uninitialised
# (a vehicle heard before its heartbeat) and values past the enum show "ok"
_STATES = {1: "BOOT", 2: "CALIB", 5: "CRIT", 6: "EMERG", 7: "OFF", 8: "TERM"}
# MAV_SEVERITY by value; the watch shows warnings and worse (INFO is chatter: "Takeoff detected")
_SEVERITIES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
_TEXT_SEVERITY = 4


def vehicle_state(lost: bool, system_status: int) -> str:
    """The state column: LOST (no heartbeat), ok (standby or active), else MAV_STATE's short name."""
    return "LOST" if lost else _STATES.get(system_status, "ok")


def status_lines(events: list[object]) -> list[str]:
    """A line per status_text text of warning severity or worse, as the watch prints them (repeats once)."""
    said: dict[str, int] = {}  # a line, and how often it came since the last table (a failsafe repeats)
    for ev in events:
        if ev.kind == "status_text" and 0 <= ev.data["severity"] <= _TEXT_SEVERITY:
            line = f"vehicle {ev.sysid}: {_SEVERITIES[ev.data['severity']]}: {_printable(ev.data['text'])}"
            said[line] = said.get(line, 0) + 1
    return [line if n == 1 else f"{line} (x{n})" for line, n in said.items()]


def _printable(text: str) -> str:
    """What a vehicle said, without the control characters (a terminal's escape codes) it may hold."""
    return "".join(ch if ch.isprintable() else "?" for ch in text)


async def _collect(events: AsyncIterator[object], into: list[object]) -> None:
    async for ev in events:
        into.append(ev)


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
                    f"{mission:>9} {v.messages_seen:>7} {v.link_loss:>5.1%} {vehicle_state(v.lost, t.system_status):<5}")
    links = "  ".join(_link_summary(link) for link in fleet.router.links)
    return "\n".join(rows + [links, ""])


def _link_summary(link: object) -> str:
    c = link.counters
    text = f"{link.address}: rx {c.received} tx {c.sent} bad crc {c.bad_crc}"
    if c.bad_signature:  # a wrong --signing-key: every frame refused, and the table stays empty
        text += f" bad signature {c.bad_signature} (another --signing-key?)"
    if c.unsigned_rejected:
        text += f" unsigned refused {c.unsigned_rejected} (the vehicle does not sign)"
    if c.old_timestamp:  # the right key, but a signing clock over a minute behind ours (or replayed frames)
        text += f" old signature time {c.old_timestamp} (the vehicle's signing clock behind?)"
    return text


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
                print("gcs mission: give an action: upload, download, clear or show (see gcs mission --help)",
                      file=sys.stderr)
                return 2
            return run_loop(_mission(args))
        if args.command == "plan":
            from .cli_plan import run as run_plan

            return run_plan(args)
        if args.command == "replay":
            from .cli_replay import run as run_replay

            return run_replay(args)
    except (TransportError, AddressError, EventLoopError, FileProblem) as exc:
        print(f"gcs: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `gcs watch | head`: the reader went away; stop quietly, as a killed pipe would
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # or the last flush fails again
        return 128 + 13  # SIGPIPE
    except OSError as exc:
        print(f"gcs: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
