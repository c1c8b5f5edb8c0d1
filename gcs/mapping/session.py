"""Telemetry in, map out: the tracker, the map builder and the waypoint rule in one pure object.

The live fleet (`gcs.fleet.mapping.LiveMapper`) and `gcs replay` both feed
a `MappingSession` the autopilots' messages in arrival order, so a tlog
replayed gives the map the live run built: same messages, same order,
same rule for when a local map is refitted, and no clock but the
vehicles' own message time.

The rules: a vehicle's local map is refitted when it reports a reached
waypoint (MISSION_ITEM_REACHED), or after ``update_every_s`` of its own
time without one (a loitering or hand-flown vehicle still gets a map);
when a refit leaves one of its obstacles within the association's
``link_m`` of another vehicle's (``fuse_on_update``), the global map is
fused at once, so the two are decided as one obstacle or several then;
and it is fused every ``fuse_every_s`` of message time (the latest
vehicle time heard, counted on from where it was across a reboot)
whatever happened, for what changes between refits
(new obstacles of one vehicle, the rays that enclose unexplored regions).
The schedule looks at the time on each GLOBAL_POSITION_INT, or, from a
vehicle that has sent none yet, on each GPS_RAW_INT and LOCAL_POSITION_NED.
All of it runs on message time, so the schedule, and with it every
intermediate map and every global id, is the same live and in a replay.

Fusing on the event costs little: on the recording of a `scripts/demo`
flight (4 planes, 286 s) 55 fusions instead of 28, 0.65 s more fusion
CPU (2.36 -> 3.01 s; the replay 10.2 -> 11.0 s), the same final map;
on a 900 s one 61 instead of 32 (2.7 -> 3.8 s).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from gcs.estimation.frames import LocalFrame
from gcs.estimation.tracker import FleetTracker, TrackerSettings
from gcs.mapping.builder import MapBuilder
from gcs.mapping.local_map import MapSettings

__all__ = ["SessionSettings", "MappingSession"]

_AUTOPILOT = 1  # MAV_COMP_ID_AUTOPILOT1: a component has its own boot clock; the autopilot's is the one
_OTHER_FIXES = frozenset({"GPS_RAW_INT", "LOCAL_POSITION_NED"})
MAX_STEP_S = 60.0  # a vehicle's clock moving on farther at once is not its flight time (see `feed`)


@dataclass(frozen=True, slots=True)
class SessionSettings:
    map: MapSettings = field(default_factory=MapSettings)
    tracker: TrackerSettings = field(default_factory=lambda: TrackerSettings(min_batch=512))
    update_every_s: float = 10.0
    fuse_every_s: float = 10.0
    fuse_on_update: bool = True


class MappingSession:
    """One session's tracker and map builder, fed every received message (`feed`) and run on the
    schedule of the module docstring; ``t_end`` is its clock, ``counters`` the messages it took and
    those of other components it skipped."""

    def __init__(self, frame: LocalFrame | None = None, settings: SessionSettings = SessionSettings()) -> None:
        self.settings = settings
        self.tracker = FleetTracker(frame, settings.tracker)
        self.builder = MapBuilder(settings.map)
        self._last_update: dict[int, float] = {}
        self._last_fuse: float | None = None
        self._global_fixes: set[int] = set()  # vehicles heard sending GLOBAL_POSITION_INT
        # Per vehicle, its last time and its time on the schedule's clock, which runs on its steps
        # forward of up to `MAX_STEP_S` only: a reboot restarts the vehicle's clock (the schedule's
        # was held at the old clock's latest time, no fusion for as long as it had flown), and two
        # vehicles on one sysid swing it an hour each way (each swing a fusion, t_end 540,000 s).
        self._clock: dict[int, tuple[float, float]] = {}
        self.t_end = 0.0
        self.counters = {"messages": 0, "other_components": 0}

    @property
    def frame(self) -> LocalFrame | None:
        return self.tracker.frame

    def feed(self, sysid: int, msg: Any) -> None:
        """One received message, in arrival order."""
        self.counters["messages"] += 1
        if msg.get_srcComponent() != _AUTOPILOT:
            self.counters["other_components"] += 1
            return
        got = self.tracker.feed(sysid, msg)
        if got is not None and len(got):
            self.builder.add(got)
        kind = msg.get_type()
        # The schedule's clock ticks on the vehicle's GLOBAL_POSITION_INT, or where it sends none (yet),
        # on its other fixes: without, a vehicle sending GPS_RAW_INT or LOCAL_POSITION_NED alone
        # was refitted only at its waypoints, and never fused on time.
        if kind == "GLOBAL_POSITION_INT":
            self._global_fixes.add(sysid)
        elif kind != "MISSION_ITEM_REACHED" and (kind not in _OTHER_FIXES or sysid in self._global_fixes):
            return
        t = self.tracker.time(sysid)  # the schedule needs the time only, not a pose prediction
        if t is None:
            return
        last_t, on_clock = self._clock.get(sysid, (t, t))
        if 0.0 <= t - last_t <= MAX_STEP_S:
            on_clock += t - last_t
        self._clock[sysid] = (t, on_clock)
        self.t_end = max(self.t_end, on_clock)
        if self._last_fuse is None:
            self._last_fuse = self.t_end
        elif self.t_end - self._last_fuse >= self.settings.fuse_every_s:
            self._last_fuse = self.t_end
            self.builder.fuse(self.t_end)  # no flush: see `fuse`
        last = self._last_update.setdefault(sysid, t)
        if t < last:  # the vehicle rebooted (its clock restarted): start its period again
            self._last_update[sysid] = last = t
        if kind == "MISSION_ITEM_REACHED" or t - last >= self.settings.update_every_s:
            # Marked first: a refit that raises is not retried on every position message.
            self._last_update[sysid] = t
            # No tracker flush here: it would close other vehicles' half-received scans early.
            self.builder.waypoint(sysid, t, fuse=self.settings.fuse_on_update)

    def _flush(self) -> None:
        got = self.tracker.flush()
        if len(got):
            self.builder.add(got)

    def fuse(self, *, final: bool = False) -> list[int]:
        """The global map from the local maps now; the global ids new or changed (with the builder on
        a `gcs.fleet.mapping.MappingThread`, a fusion that is not ``final`` is queued and returns []).

        The session fuses by itself (where a refit meets another vehicle's
        obstacle, and every ``fuse_every_s`` of message time); call this for the final map (``final``), or for an extra fusion (which
        a replay will not repeat: its global ids may then differ).

        Only ``final`` flushes the tracker's half-filled batch: a flush closes
        every vehicle's open scan early and moves all later batch boundaries,
        and association depends on them, so a mid-flight flush would make the
        live map differ from the replay of its tlog.  Before the final fuse
        the map lags by at most one batch (``tracker.min_batch`` returns).
        """
        if final:
            self._flush()
        return self.builder.fuse(self.t_end, final=final)

    def map_geojson(self) -> dict[str, Any]:
        """The global map file (DESIGN.md map format) as of the last `fuse`."""
        if self.frame is None:
            return {"type": "FeatureCollection", "features": []}
        return self.builder.to_geojson(self.frame.lonlat)
