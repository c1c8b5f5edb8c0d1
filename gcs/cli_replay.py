"""``gcs replay``: rebuild the EKF tracks and the obstacle map from a recorded tlog.

    gcs replay TLOG --out DIR [--home LON,LAT[,ALT]] [--vertices N] [--update-every S] [--track-step S] [--quiet]

Writes ``DIR/map.geojson`` (the map file of DESIGN.md: one Polygon per
obstacle, arcs in the properties), ``DIR/tracks.csv`` (each vehicle's EKF
pose every ``--track-step`` seconds of its time: `gcs.formats.tracks`)
and ``DIR/replay.json`` (what was read, what was rejected and why, what
was mapped, how long it took).  The map
is a function of the telemetry: the same tlog gives the same map, because
every step downstream of the tlog reader is pure and runs on the
vehicles' own message time.

Each vehicle's local map is refitted when the vehicle reports a reached
waypoint (MISSION_ITEM_REACHED), or after ``--update-every`` seconds of
its time without one (a loitering or a manually flown vehicle still gets
a map).  The global map is fused as the live mapper fuses it, so that the
replay rebuilds the live run's intermediate maps and global ids too: when
a refit leaves an obstacle within the link distance of another vehicle's,
every ``fuse_every_s`` (10 s) of message time, and once more at the end,
with the final polish (`gcs.mapping.session.MappingSession`).  Progress
goes to stderr.

Bad input ends with exit status 2 and one line saying what is wrong, and
nothing written: a file from which no MAVLink frame decodes, or most of
whose first 64 kB are in no tlog record (not a tlog), or whose first
64 kB read as a raw MAVLink stream give far more frames than read as a
tlog (a capture without time stamps), both checked before the replay,
or whose messages all come from components other than an autopilot (a
GCS's or a companion's log), a ``--home`` over 100 km from a vehicle's
first global fix, or an ``--out`` that is empty, or is not and cannot be
made a writable
directory, which is checked before the replay.  A damaged tlog is
replayed from the records that are whole, however much of it is damaged
after a good start, with a warning saying how many bytes and frames were
passed over (and ``replay.json`` counting them).
A vehicle that flew over 100 km from the map's origin (its map is
distorted), and two vehicles on one sysid (`sysid_clash`), are warned of
as `gcs watch` warns of them; so is a map of obstacles without a global
fix to place them (LOCAL_POSITION_NED alone): ``map.geojson`` is empty
then, and ``--home`` gives it its lon/lat.
The three outputs are renamed into place one after another once all three
are written (a Ctrl-C then waits for the renames); an interrupted or
refused replay leaves the previous ones as they were.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs.cli_args import non_negative, positive, whole
from gcs.cli_files import probe_directory, replace_files

# The mapping stack (scipy, shapely, filterpy) is imported by the replay itself, not with the parser:
# every `gcs` command builds the parser, and these took most of a second of its start.
if TYPE_CHECKING:
    from gcs.estimation.ekf import Pose
    from gcs.estimation.tracker import FleetTracker
    from gcs.formats.tracks import TrackLog
    from gcs.mapping.local_map import MapSettings
    from gcs.mapping.session import MappingSession

__all__ = ["add_parser", "run", "replay_tlog", "ReplayResult"]


def home_option(text: str) -> tuple[float, float, float]:
    """``--home LON,LAT[,ALT]``: the local frame's origin, checked."""
    try:
        parts = [float(p) for p in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f"--home wants LON,LAT or LON,LAT,ALT in degrees and metres, got {text!r}")
    lon, lat, alt = parts[0], parts[1], parts[2] if len(parts) == 3 else 0.0
    # Checked here, not left to LocalFrame: its ValueError would come out of the replay as a traceback.
    if not (math.isfinite(lon) and abs(lon) <= 180.0 and math.isfinite(lat) and abs(lat) <= 90.0):
        raise argparse.ArgumentTypeError(
            f"LON,LAT must be within -180..180, -90..90 degrees (longitude first), got {text!r}")
    # The altitudes the EKF takes from a fix.  Imported here, only when --home is given: every `gcs`
    # command builds this parser, and the ingest brings pymavlink's dialect with it.
    from gcs.estimation.ingest import IngestSettings

    defaults = IngestSettings()
    lo, hi = defaults.min_alt_m, defaults.max_alt_m
    if not (math.isfinite(alt) and lo <= alt <= hi):
        raise argparse.ArgumentTypeError(f"ALT must be {lo:.0f}..{hi:.0f} metres above mean sea level, got {text!r}")
    return lon, lat, alt


def out_option(text: str) -> Path:
    """``--out DIR``; an empty one is refused: Path('') is '.', and the replay wrote into the current
    directory of whatever shell left a variable unset (``--out "$OUT"``)."""
    if not text:
        raise argparse.ArgumentTypeError("an empty directory name (say . for the current directory)")
    return Path(text)


def add_parser(sub: Any) -> None:
    r = sub.add_parser("replay", help="rebuild tracks and the obstacle map from a .tlog")
    r.add_argument("tlog", type=Path, help="a .tlog (8-byte big-endian microseconds + raw MAVLink frame)")
    r.add_argument("--out", type=out_option, required=True, help="directory for map.geojson, tracks.csv and replay.json")
    r.add_argument("--home", type=home_option, default=None,
                   help="local frame origin LON,LAT[,ALT] in degrees and metres MSL (ALT default 0; default: "
                        "the first HOME_POSITION or fix heard); refused when a vehicle's first fix is over 100 km "
                        "from it")
    r.add_argument("--vertices", type=whole(16, 64, " (splinegon vertices per obstacle)"), default=20,
                   help="splinegon vertices per obstacle (16-64, default 20)")
    r.add_argument("--update-every", type=positive, default=10.0,
                   help="refit a vehicle's local map after this many seconds without a waypoint (default 10)")
    r.add_argument("--track-step", type=non_negative, default=0.2,
                   help="seconds of a vehicle's time between two rows of tracks.csv (default 0.2; 0: every fix)")
    r.add_argument("--quiet", action="store_true", help="no progress on stderr")


class ReplayResult:
    """What a replay produced: the session (tracker, map builder), the EKF tracks and a summary dict."""

    def __init__(self, session: MappingSession, tracks: TrackLog, summary: dict[str, Any],
                 far: dict[int, str] | None = None) -> None:
        self.session = session
        self.tracker = session.tracker
        self.builder = session.builder
        self.tracks = tracks
        self.summary = summary
        self.far = far or {}  # `far_from_origin` of each vehicle that flew too far, as first found

    def tracks_csv(self) -> str:
        return self.tracks.csv(self.tracker.frame, self.tracker.altitude_datum)

    def map_geojson(self) -> dict[str, Any]:
        return self.session.map_geojson()


def replay_tlog(path: Path, *, home: tuple[float, float, float] | None = None,
                settings: MapSettings | None = None, update_every_s: float = 10.0,
                fuse_on_update: bool = True, track_step_s: float = 0.2, progress: bool = False) -> ReplayResult:
    """Stream a tlog through a `MappingSession` (the I/O shell round the pure layers); ``settings``
    default to `MapSettings()`; ``update_every_s`` and ``fuse_on_update`` are `SessionSettings`'
    (a live run with other settings is rebuilt with the same ones)."""
    from gcs.estimation.frames import LocalFrame, ground_distance_m
    from gcs.formats.tracks import TrackLog
    from gcs.link.tlog import TlogStats, decode_tlog
    from gcs.mapping.local_map import MapSettings
    from gcs.mapping.session import MappingSession, SessionSettings

    session = MappingSession(LocalFrame(*home) if home is not None else None,
                             SessionSettings(map=settings or MapSettings(), update_every_s=update_every_s,
                                             fuse_on_update=fuse_on_update))
    tracks = TrackLog(track_step_s)
    tracker = session.tracker
    t0 = time.perf_counter()
    last_report = t0
    stats = TlogStats()
    near_home: set[int] = set()  # vehicles whose first global fix was checked against ``home``
    far: dict[int, str] = {}
    for _, msg in decode_tlog(path, stats):
        sysid = msg.get_srcSystem()
        session.feed(sysid, msg)
        if home is not None and sysid not in near_home and session.frame is not None \
                and msg.get_srcComponent() == 1:  # the autopilot's, as the session takes them
            lonlat = _global_fix(msg)
            if lonlat is not None:
                near_home.add(sysid)
                _check_home(home, sysid, ground_distance_m(home[0], home[1], *lonlat))
        if msg.get_type() in _POSITION_MESSAGES:
            t = tracker.time(sysid)
            if t is not None and tracks.due(sysid, t):
                pose = tracker.pose(sysid)  # a pose per track row, not per message (a prediction each)
                if pose is not None:
                    tracks.offer(sysid, pose)
                if sysid not in far and (said := far_from_origin(tracker, sysid, pose)) is not None:
                    far[sysid] = said
        if progress and time.perf_counter() - last_report > 2.0:
            last_report = time.perf_counter()
            n = len(session.tracker.sysids())
            print(f"replay: {100 * stats.bytes_read / max(stats.bytes_total, 1):.0f} % of the tlog, "
                  f"{session.counters['messages']} messages, {n} vehicle{'s' if n != 1 else ''}, "
                  f"{session.builder.counters['hits']} hits", file=sys.stderr)
    if progress and session.counters["messages"]:  # none: not a tlog, which the caller says
        # No count here: the final fusion first takes the returns still batched (the summary counts them).
        print(f"replay: the tlog read ({session.counters['messages']} messages); the final fusion", file=sys.stderr)
    session.fuse(final=True)
    wall = time.perf_counter() - t0
    builder = session.builder
    rejects = {str(s): dict(tracker.rejects(s).items()) for s in tracker.sysids()}
    obstacles = builder.global_map.obstacles
    summary: dict[str, Any] = {
        "tlog": str(path),
        "bytes": stats.bytes_total,
        "records": stats.records,
        # damage: bytes in no record (passed over to the next good one), frames whose CRC failed
        "bytes_skipped": stats.bytes_skipped,
        "bytes_tail": stats.bytes_tail,  # the log's end: a last record cut off, or zeros (not damage)
        "bad_stamps": stats.bad_stamps,  # records kept whose time stamp alone was wrong (the message is good)
        "bad_crc": stats.frames.bad_crc,
        "unknown_ids": stats.frames.unknown_id,  # frames of messages the dialect does not define
        "messages": session.counters["messages"],
        "skipped_other_components": session.counters["other_components"],
        "vehicles": tracker.sysids(),
        "frame": None if tracker.frame is None else
        {"lon": tracker.frame.lon, "lat": tracker.frame.lat, "alt": tracker.frame.alt},
        "returns": builder.counters["returns"],
        "hits": builder.counters["hits"],
        "waypoint_updates": builder.counters["waypoints"],
        "rejected": rejects,
        # a bad altitude or climb rate, the rest of its message used
        "altitudes_dropped": {str(s): tracker.vehicles[s].ingest.counters.altitudes_dropped
                              for s in tracker.sysids()},
        "headings_dropped": {str(s): tracker.vehicles[s].ingest.counters.headings_dropped
                             for s in tracker.sysids()},
        # each restarted the vehicle's track (a flight's tlog appended to another's, a power cycle)
        "reboots": {str(s): tracker.vehicles[s].ingest.counters.reboots for s in tracker.sysids()},
        "track_rows": len(tracks),
        # the map's own work: per vehicle its local map's, and the global map's fusions
        "local_maps": {str(s): dict(lm.counters) for s, lm in sorted(builder.local.items())},
        "fusions": builder.global_map.counters["fusions"],
        "group_refits": builder.global_map.counters["group_refits"],
        "obstacles_mapped": len(obstacles),
        "obstacles": [{"id": g.id, "kind": g.shape.kind, "vertices": len(g.shape.vertices),
                       "area_m2": round(_area(g.shape), 1), "observed_by": sorted(g.observed_by)}
                      for _, g in sorted(obstacles.items())],
        "sim_time_s": round(session.t_end, 3),
        "wall_time_s": round(wall, 3),
    }
    return ReplayResult(session, tracks, summary, far)


_POSITION_MESSAGES = frozenset({"GLOBAL_POSITION_INT", "GPS_RAW_INT", "LOCAL_POSITION_NED"})
# A vehicle's first global fix farther than this from --home: a wrong home (LON,LAT swapped is
# hundreds to thousands of km off; a search area is tens of km across).
MAX_HOME_DISTANCE_M = 100_000.0
MAX_SKIPPED_SHARE = 0.5  # of a file's first HEAD_BYTES in no tlog record: it is not a tlog
# Enough for hundreds of frames (the decision is cheap and comes before the replay); a tlog's damage
# after them is replayed round, however much there is.
HEAD_BYTES = 1 << 16
# A raw stream's head read as a tlog gives a quarter to a half of its frames, a tlog's the same as
# read as a stream (the stamps skipped as junk): far from either.
RAW_FRAMES_RATIO = 1.5


# Refusals of a message that came on another clock than the vehicle's: another frame with its stream's
# last stamp, one from behind that stamp, one far behind its clock.  Not `copy`, the same frame again:
# one vehicle heard on two links logs every frame twice.
_CLASH_REASONS = ("duplicate", "out_of_order", "clock_backwards")
# A link duplicates or reorders a frame now and then, and a reboot costs one message; two vehicles on
# one sysid have a quarter to a half of their messages refused so (a recorded demo flight with one
# vehicle's sysid rewritten as another's: 47 %; two boot clocks apart: 25 %; that flight appended to
# itself, a reboot per vehicle: 1 message in 33,000).
CLASH_SHARE = 0.05
CLASH_MIN = 10


def far_from_origin(tracker: FleetTracker, sysid: int, pose: Pose | None) -> str | None:
    """What to say of a vehicle farther from the map's origin than --home may be from a vehicle, at
    ``pose`` (its latest, as its caller has it): the map is one flat local frame, and so far out its
    east and north turn against the vehicle's own (its map is distorted); None while it is nearer.
    `gcs watch` and `gcs replay` say it once a vehicle."""
    frame = tracker.frame
    if frame is None or pose is None:
        return None
    dist_m = math.hypot(pose.x, pose.y)
    if dist_m <= MAX_HOME_DISTANCE_M:
        return None
    return (f"vehicle {sysid} is {dist_m / 1e3:.0f} km from the map's origin {frame.lon:.5f},{frame.lat:.5f}: "
            f"its map is distorted")


def sysid_clash(tracker: FleetTracker, sysid: int) -> str | None:
    """What to say of a vehicle whose messages keep landing on another clock than its own, more than a
    link explains (two vehicles with one sysid, whose mixed messages spoil its track and its map); None
    for one that is fine.  `gcs watch` says it on each map line, `gcs replay` at the end."""
    vehicle = tracker.vehicles.get(sysid)
    if vehicle is None:
        return None
    rejects = vehicle.rejects
    clashed = sum(rejects[r] for r in _CLASH_REASONS)
    heard = vehicle.ingest.counters.accepted + vehicle.ingest.counters.ignored + rejects.total
    if clashed <= CLASH_MIN or clashed <= CLASH_SHARE * heard:
        return None
    return (f"vehicle {sysid}: {clashed} of its {heard} messages refused as repeated stamps, out of order or far behind "
            f"its clock (two vehicles with one sysid?)")


class FarFromHome(ValueError):
    """The ``home`` given is not where the vehicles are (`replay_tlog`)."""


def _check_home(home: tuple[float, float, float], sysid: int, dist_m: float) -> None:
    # A local frame 200 km off (LON,LAT swapped) still "works", but its east and north turn by 2
    # degrees against the vehicles' own and every ray swings with them: no obstacle was found.
    if dist_m > MAX_HOME_DISTANCE_M:
        raise FarFromHome(f"vehicle {sysid}'s first fix is {dist_m / 1e3:.0f} km from --home "
                          f"{home[0]},{home[1]} (LON,LAT swapped?); leave --home out to take the vehicles' own")


def _global_fix(msg: Any) -> tuple[float, float] | None:
    """(lon, lat) of a GLOBAL_POSITION_INT or a GPS_RAW_INT with a fix; None for other messages.
    Read here, not from the filter: a first pose from LOCAL_POSITION_NED sits at the frame's origin."""
    kind = msg.get_type()
    if kind == "GLOBAL_POSITION_INT" or (kind == "GPS_RAW_INT" and msg.fix_type >= 2):
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
        if (lat, lon) != (0.0, 0.0) and abs(lat) <= 90.0 and abs(lon) <= 180.0:
            return lon, lat
    return None


def _area(shape: Any) -> float:
    """The obstacle's area as the map file gives it: the splinegon's exact one, else the polygon's."""
    return shape.splinegon.area if shape.splinegon is not None else shape.polygon.area


class _Refused(Exception):
    """Bad input or an unusable output: one line on stderr, exit status 2."""


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except _Refused as exc:
        print(f"gcs replay: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gcs replay: interrupted; nothing written to {args.out}", file=sys.stderr)
        return 130


def _run(args: argparse.Namespace) -> int:
    if not args.tlog.exists():
        raise _Refused(f"{args.tlog}: no such file")
    if not args.tlog.is_file():
        raise _Refused(f"{args.tlog}: not a file (a .tlog)")
    _check_not_raw(args.tlog)
    # Before the replay, which can take minutes: a bad --out found only at the end loses all that work.
    _check_out(args.out)
    from gcs.mapping.fit import FitSettings
    from gcs.mapping.local_map import MapSettings

    try:
        settings = MapSettings(fit=FitSettings(vertices=args.vertices))
    except ValueError as exc:
        raise _Refused(str(exc)) from None
    try:
        result = replay_tlog(args.tlog, home=args.home, settings=settings, update_every_s=args.update_every,
                             track_step_s=args.track_step, progress=not args.quiet)
    except BrokenPipeError:
        raise  # the progress lines' reader went away: `gcs` stops quietly
    except FarFromHome as exc:
        raise _Refused(str(exc)) from None
    except OSError as exc:
        raise _Refused(f"{args.tlog}: cannot read: {exc.strerror or exc}") from None
    s = result.summary
    if s["messages"] == 0:
        # Random bytes, an empty file, a .plan: an empty map from them would pass for a flight that saw nothing.
        raise _Refused(f"{args.tlog}: no MAVLink frames in its {s['bytes']} bytes: not a .tlog?")
    # No refusal for the share of damage here: the file's head was a tlog (`_check_not_raw`), and its
    # good records are kept however long the damaged tail after them.
    if s["bytes_skipped"] or s["bad_crc"]:
        share = f" ({100 * s['bytes_skipped'] / s['bytes']:.0f} % of the file)" if s["bytes_skipped"] else ""
        print(f"gcs replay: warning: {args.tlog} is damaged: {s['bytes_skipped']} bytes{share} in no record and "
              f"{s['bad_crc']} frame(s) with a bad CRC were passed over; the rest was replayed "
              f"(counted in replay.json)", file=sys.stderr)
    if s["messages"] == s["skipped_other_components"]:
        # A GCS's or a companion's own log: an empty map from it replaced the flight's, with a warning of
        # no position fix that sent one looking at the vehicles.
        raise _Refused(f"{args.tlog}: all {s['messages']} messages came from components other than an autopilot "
                       f"(compid 1): a GCS, a companion computer; no vehicle to replay")
    fc = result.map_geojson()
    if s["frame"] is None and s["obstacles_mapped"]:
        print(f"gcs replay: warning: no vehicle gave a global position (GLOBAL_POSITION_INT, GPS_RAW_INT, "
              f"HOME_POSITION, GPS_GLOBAL_ORIGIN), so the map has no lon/lat: map.geojson holds none of the "
              f"{s['obstacles_mapped']} obstacle(s) mapped (replay.json has them); give --home LON,LAT, the "
              f"vehicles' EKF origin", file=sys.stderr)
    if s["track_rows"] == 0:
        print(f"gcs replay: warning: no vehicle in {args.tlog} gave a usable position fix "
              f"({', '.join(sorted(_POSITION_MESSAGES))}): the map and the tracks are empty", file=sys.stderr)
    for said in result.far.values():
        print(f"gcs replay: warning: {said} (replay one area per tlog, or give --home near it)", file=sys.stderr)
    for sysid in s["vehicles"]:
        clash = sysid_clash(result.tracker, sysid)
        if clash is not None:
            print(f"gcs replay: warning: {clash}: its track and map mix two vehicles' (give each its own "
                  f"sysid, SYSID_THISMAV); the refusals are counted in replay.json", file=sys.stderr)
    failed = {v: c["fit_errors"] for v, c in s["local_maps"].items() if c["fit_errors"]}
    if failed:
        print(f"gcs replay: warning: {sum(failed.values())} refit(s) of vehicle(s) {', '.join(failed)} failed on "
              f"degenerate returns; those obstacles keep their previous fits (counted in replay.json)",
              file=sys.stderr)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _Refused(f"--out {args.out}: cannot create the directory: {exc.strerror or exc}") from None
    _write_all({args.out / "map.geojson": json.dumps(fc),
                args.out / "tracks.csv": result.tracks_csv(),
                args.out / "replay.json": json.dumps(result.summary, indent=2)})
    print(f"gcs replay: {s['messages']} messages from {len(s['vehicles'])} vehicle(s), {s['hits']} obstacle "
          f"returns -> {len(fc['features'])} obstacle(s) in {args.out / 'map.geojson'}, "
          f"{s['track_rows']} track rows in {args.out / 'tracks.csv'} "
          f"({s['wall_time_s']:.1f} s)")
    return 0


OUTPUTS = ("map.geojson", "tracks.csv", "replay.json")


def _check_not_raw(path: Path) -> None:
    """Refuse a raw MAVLink stream, or a file that is no tlog, from its first `HEAD_BYTES`, before the
    replay: a refusal after it threw the work away, and a flight whose log ends in megabytes of
    damage (a failing card) with it.  A tlog's first byte is its time stamp's top one, 0 until the
    year 2540; a frame's magic there is a capture without stamps (`mavlink-routerd` without --log, a
    serial dump).  One that starts with another byte (a junk byte, mid-frame) is told by its frames:
    read as a raw stream its head gives far more of them than read as a tlog (`read_head`)."""
    try:
        with open(path, "rb") as f:
            head = f.read(HEAD_BYTES)
    except OSError as exc:
        raise _Refused(f"{path}: cannot read: {exc.strerror or exc}") from None
    raw_words = "a raw MAVLink stream, not a .tlog (8-byte big-endian microseconds before every frame)"
    if head[:1] in (b"\xfd", b"\xfe"):
        raise _Refused(f"{path}: starts with a MAVLink frame, not a time stamp: {raw_words}")
    from gcs.link.tlog import read_head

    stats, raw_frames = read_head(head)
    as_tlog = stats.frames.received
    if raw_frames > RAW_FRAMES_RATIO * as_tlog:
        raise _Refused(f"{path}: its first {len(head)} bytes hold {raw_frames} MAVLink frames read as a stream "
                       f"and {as_tlog} read as tlog records: {raw_words}")
    # None at all is left to the replay, which says so of the whole file.
    if as_tlog and stats.bytes_skipped > MAX_SKIPPED_SHARE * len(head):
        of = "its" if len(head) < HEAD_BYTES else f"its first {len(head)}"
        raise _Refused(f"{path}: {100 * stats.bytes_skipped / len(head):.0f} % of {of} bytes are in no tlog "
                       f"record (8-byte time stamp + MAVLink frame): not a .tlog?")


def _check_out(out: Path) -> None:
    """Refuse an ``--out`` that is not, and cannot be made, a writable directory, or where an output
    file's name is taken by a directory (nothing is left behind)."""
    base = out
    while not (base.exists() or base.is_symlink()) and base.parent != base:
        base = base.parent  # where mkdir -p would start
    if not base.is_dir():
        what = "a dangling link" if base.is_symlink() and not base.exists() else "not a directory"
        raise _Refused(f"--out {out}: {what}" if base == out else f"--out {out}: {base} is {what}")
    if not os.access(base, os.W_OK | os.X_OK):
        raise _Refused(f"--out {out}: {base} is not writable")
    try:
        probe_directory(base)
    except OSError as exc:
        raise _Refused(f"--out {out}: cannot write in {base}: {exc.strerror or exc}") from None
    for name in OUTPUTS:
        if (out / name).is_dir():
            raise _Refused(f"--out {out}: {out / name} is a directory")


def _write_all(files: dict[Path, str]) -> None:
    """The three outputs put in place (`gcs.cli_files.replace_files`); a failure is a refusal."""
    try:
        replace_files(files)
    except OSError as exc:
        raise _Refused(f"cannot write {exc.filename or 'the outputs'}: {exc.strerror or exc}") from None
