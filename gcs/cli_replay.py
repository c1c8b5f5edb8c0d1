"""``gcs replay``: rebuild the EKF tracks and the obstacle map from a recorded tlog.

    gcs replay TLOG --out DIR [--home LON,LAT[,ALT]] [--vertices N] [--track-step S] [--quiet]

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
a map); the global map is fused at the end.  Progress goes to stderr.

Bad input ends with exit status 2 and one line saying what is wrong, and
nothing written: a file from which no MAVLink frame decodes (not a tlog),
or an ``--out`` that is not and cannot be made a writable directory,
which is checked before the replay.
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

# The mapping stack (scipy, shapely, filterpy) is imported by the replay itself, not with the parser:
# every `gcs` command builds the parser, and these took most of a second of its start.
if TYPE_CHECKING:
    from gcs.formats.tracks import TrackLog
    from gcs.mapping.local_map import MapSettings
    from gcs.mapping.session import MappingSession

__all__ = ["add_parser", "run", "replay_tlog", "ReplayResult"]


def _home(text: str) -> tuple[float, float, float]:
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
    if not math.isfinite(alt):
        raise argparse.ArgumentTypeError(f"ALT must be a finite number of metres, got {text!r}")
    return lon, lat, alt


def add_parser(sub: Any) -> None:
    r = sub.add_parser("replay", help="rebuild tracks and the obstacle map from a .tlog")
    r.add_argument("tlog", type=Path, help="a .tlog (8-byte big-endian microseconds + raw MAVLink frame)")
    r.add_argument("--out", type=Path, required=True, help="directory for map.geojson, tracks.csv and replay.json")
    r.add_argument("--home", type=_home, default=None,
                   help="local frame origin LON,LAT[,ALT] (default: the first HOME_POSITION or fix heard)")
    r.add_argument("--vertices", type=whole(16, 64, " (splinegon vertices per obstacle)"), default=20,
                   help="splinegon vertices per obstacle (16-64, default 20)")
    r.add_argument("--update-every", type=positive, default=10.0,
                   help="refit a vehicle's local map after this many seconds without a waypoint (default 10)")
    r.add_argument("--track-step", type=non_negative, default=0.2,
                   help="seconds of a vehicle's time between two rows of tracks.csv (default 0.2; 0: every fix)")
    r.add_argument("--quiet", action="store_true", help="no progress on stderr")


class ReplayResult:
    """What a replay produced: the session (tracker, map builder), the EKF tracks and a summary dict."""

    def __init__(self, session: MappingSession, tracks: TrackLog, summary: dict[str, Any]) -> None:
        self.session = session
        self.tracker = session.tracker
        self.builder = session.builder
        self.tracks = tracks
        self.summary = summary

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
    from gcs.estimation.frames import LocalFrame
    from gcs.formats.tracks import TrackLog
    from gcs.link.tlog import decode_tlog
    from gcs.mapping.local_map import MapSettings
    from gcs.mapping.session import MappingSession, SessionSettings

    session = MappingSession(LocalFrame(*home) if home is not None else None,
                             SessionSettings(map=settings or MapSettings(), update_every_s=update_every_s,
                                             fuse_on_update=fuse_on_update))
    tracks = TrackLog(track_step_s)
    tracker = session.tracker
    t0 = time.perf_counter()
    last_report = t0
    size = path.stat().st_size
    for _, msg in decode_tlog(path):
        sysid = msg.get_srcSystem()
        session.feed(sysid, msg)
        if msg.get_type() in _POSITION_MESSAGES:
            t = tracker.time(sysid)
            if t is not None and tracks.due(sysid, t):
                pose = tracker.pose(sysid)
                if pose is not None:
                    tracks.offer(sysid, pose)
        if progress and time.perf_counter() - last_report > 2.0:
            last_report = time.perf_counter()
            print(f"replay: {session.counters['messages']} messages, {len(session.tracker.sysids())} vehicles, "
                  f"{session.builder.counters['hits']} hits", file=sys.stderr)
    session.fuse(final=True)
    wall = time.perf_counter() - t0
    builder = session.builder
    rejects = {str(s): dict(tracker.rejects(s).items()) for s in tracker.sysids()}
    obstacles = builder.global_map.obstacles
    summary: dict[str, Any] = {
        "tlog": str(path),
        "bytes": size,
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
        "track_rows": len(tracks),
        "obstacles_mapped": len(obstacles),
        "obstacles": [{"id": g.id, "kind": g.shape.kind, "vertices": len(g.shape.vertices),
                       "area_m2": round(g.shape.polygon.area, 1), "observed_by": sorted(g.observed_by)}
                      for g in obstacles.values()],
        "sim_time_s": round(session.t_end, 3),
        "wall_time_s": round(wall, 3),
    }
    return ReplayResult(session, tracks, summary)


_POSITION_MESSAGES = frozenset({"GLOBAL_POSITION_INT", "GPS_RAW_INT", "LOCAL_POSITION_NED"})


class _Refused(Exception):
    """Bad input or an unusable output: one line on stderr, exit status 2."""


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except _Refused as exc:
        print(f"gcs replay: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    if not args.tlog.exists():
        raise _Refused(f"{args.tlog}: no such file")
    if not args.tlog.is_file():
        raise _Refused(f"{args.tlog}: not a file (a .tlog)")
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
    except OSError as exc:
        raise _Refused(f"{args.tlog}: cannot read: {exc.strerror or exc}") from None
    s = result.summary
    if s["messages"] == 0:
        # Random bytes, an empty file, a .plan: an empty map from them would pass for a flight that saw nothing.
        raise _Refused(f"{args.tlog}: no MAVLink frames in its {s['bytes']} bytes: not a .tlog?")
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _Refused(f"--out {args.out}: cannot create the directory: {exc.strerror or exc}") from None
    _write(args.out / "map.geojson", json.dumps(result.map_geojson()))
    _write(args.out / "tracks.csv", result.tracks_csv())
    _write(args.out / "replay.json", json.dumps(result.summary, indent=2))
    print(f"gcs replay: {s['messages']} messages from {len(s['vehicles'])} vehicle(s), {s['hits']} obstacle "
          f"returns -> {s['obstacles_mapped']} obstacle(s) in {args.out / 'map.geojson'}, "
          f"{s['track_rows']} track rows in {args.out / 'tracks.csv'} "
          f"({s['wall_time_s']:.1f} s)")
    return 0


def _check_out(out: Path) -> None:
    """Refuse an ``--out`` that is not, and cannot be made, a writable directory (nothing is created yet)."""
    base = out
    while not (base.exists() or base.is_symlink()) and base.parent != base:
        base = base.parent  # where mkdir -p would start
    if not base.is_dir():
        what = "a dangling link" if base.is_symlink() and not base.exists() else "not a directory"
        raise _Refused(f"--out {out}: {what}" if base == out else f"--out {out}: {base} is {what}")
    if not os.access(base, os.W_OK | os.X_OK):
        raise _Refused(f"--out {out}: {base} is not writable")


def _write(path: Path, text: str) -> None:
    """Write through a temporary file: a failed write leaves the previous map whole, not cut off."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise _Refused(f"cannot write {path}: {exc.strerror or exc}") from None
