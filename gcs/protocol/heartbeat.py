"""Heartbeats, sans I/O: ours out at 1 Hz, theirs in to tell who is alive.

Dev guide, "Heartbeat/Connection Protocol" (services/heartbeat.md): a
component is connected while its HEARTBEAT is regularly received; a GCS
says ``MAV_TYPE_GCS`` and ``MAV_AUTOPILOT_INVALID`` ("Set to
MAV_AUTOPILOT_INVALID for components that are not flight controllers (e.g.
ground stations, gimbals, etc.)"). How much silence means "lost" is left
to the channel ("On RF telemetry links, components typically publish their
heartbeat at 1 Hz and consider another system to have disconnected if four
or five messages are not received"); DESIGN.md asks for 3 s by default, a
setting.
"""

from __future__ import annotations

from dataclasses import dataclass

from .dialect import mavlink

__all__ = [
    "HeartbeatEmitter",
    "HeartbeatSettings",
    "Liveness",
    "LivenessEvent",
    "LivenessSettings",
    "VehicleBack",
    "VehicleLost",
    "VehicleSeen",
    "VehicleStatus",
]

Msg = mavlink.MAVLink_message


@dataclass(frozen=True)
class HeartbeatSettings:
    interval_s: float = 1.0
    system_status: int = mavlink.MAV_STATE_ACTIVE

    def __post_init__(self) -> None:
        if not self.interval_s > 0:
            raise ValueError("interval_s must be positive")


class HeartbeatEmitter:
    """Our HEARTBEAT, due every ``interval_s``.

    ``due(now)`` returns the heartbeat when one is due and nothing
    otherwise; ``next_deadline()`` says when. After a stall (the caller
    did not call for several intervals) one heartbeat goes out, not a
    burst: the peers want to know we are alive now, not how many we missed.
    """

    def __init__(self, settings: HeartbeatSettings = HeartbeatSettings()) -> None:
        self.settings = settings
        self._next: float | None = None  # None: the first call sends at once
        self.sent = 0
        # Built once: the content never changes (base_mode and custom_mode
        # are 0 for a GCS; mavlink_version is 3 as in every MAVLink 2 peer).
        self._message = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, settings.system_status, 3
        )

    def due(self, now: float) -> list[Msg]:
        if self._next is not None and now < self._next:
            return []
        interval = self.settings.interval_s
        # Keep the 1 Hz phase when on time; restart it after a stall.
        if self._next is None or now - self._next >= interval:
            self._next = now + interval
        else:
            self._next += interval
        self.sent += 1
        return [self._message]

    def next_deadline(self) -> float | None:
        return self._next


@dataclass(frozen=True)
class LivenessSettings:
    """``lost_after_s``: silence after which a vehicle is lost.
    ``autopilots_only``: count only heartbeats of flight controllers --
    not other GCSs (MAV_TYPE_GCS) nor components such as cameras or
    companion computers (MAV_AUTOPILOT_INVALID), which keep beating when
    the autopilot of their system has died."""

    lost_after_s: float = 3.0
    autopilots_only: bool = True

    def __post_init__(self) -> None:
        if not self.lost_after_s > 0:
            raise ValueError("lost_after_s must be positive")


@dataclass(frozen=True)
class VehicleSeen:
    """The first heartbeat of a system."""

    sysid: int
    autopilot: int
    type: int
    compid: int = 1


@dataclass(frozen=True)
class VehicleLost:
    """No heartbeat for ``silent_for`` seconds (>= lost_after_s)."""

    sysid: int
    silent_for: float


@dataclass(frozen=True)
class VehicleBack:
    """Heard again after being lost; ``silent_for``: how long it was quiet."""

    sysid: int
    silent_for: float = 0.0


LivenessEvent = VehicleSeen | VehicleLost | VehicleBack


@dataclass(frozen=True)
class VehicleStatus:
    sysid: int
    compid: int
    autopilot: int
    type: int
    last_heard: float
    lost: bool


@dataclass
class _Tracked:
    compid: int
    autopilot: int
    type: int
    last_heard: float
    lost: bool = False


class Liveness:
    """Which systems are alive, from their heartbeats.

    ``observe`` is fed every HEARTBEAT with its source ids and the time;
    ``poll(now)`` returns what changed since the last poll, in order:
    `VehicleSeen` (first heartbeat), `VehicleBack` (a heartbeat after
    being lost), `VehicleLost` (silence reached ``lost_after_s``).
    """

    def __init__(self, settings: LivenessSettings = LivenessSettings()) -> None:
        self.settings = settings
        self._vehicles: dict[int, _Tracked] = {}
        self._pending: list[LivenessEvent] = []
        self._pending_at = 0.0  # when the first queued event was queued

    def _queue(self, event: LivenessEvent, now: float) -> None:
        if not self._pending:
            self._pending_at = now
        self._pending.append(event)

    def observe(self, sysid: int, compid: int, heartbeat: Msg, now: float) -> None:
        if self.settings.autopilots_only and (
            heartbeat.autopilot == mavlink.MAV_AUTOPILOT_INVALID or heartbeat.type == mavlink.MAV_TYPE_GCS
        ):
            return
        tracked = self._vehicles.get(sysid)
        if tracked is None:
            self._vehicles[sysid] = _Tracked(compid, heartbeat.autopilot, heartbeat.type, now)
            self._queue(VehicleSeen(sysid, heartbeat.autopilot, heartbeat.type, compid), now)
            return
        if tracked.lost:
            tracked.lost = False
            self._queue(VehicleBack(sysid, max(0.0, now - tracked.last_heard)), now)
        # max(): a heartbeat delivered late (reordered) must not move the
        # clock of the vehicle backwards.
        tracked.last_heard = max(tracked.last_heard, now)
        tracked.autopilot = heartbeat.autopilot
        tracked.type = heartbeat.type
        tracked.compid = compid

    def poll(self, now: float) -> list[LivenessEvent]:
        events, self._pending = self._pending, []
        limit = self.settings.lost_after_s
        for sysid, tracked in self._vehicles.items():
            # Compared as in next_deadline (last + limit), not as now - last
            # >= limit: the two can round differently, and a poll at the
            # announced deadline must fire.
            if not tracked.lost and now >= tracked.last_heard + limit:
                tracked.lost = True
                events.append(VehicleLost(sysid, now - tracked.last_heard))
        return events

    def next_deadline(self) -> float | None:
        """When ``poll`` has events: at once if some are queued (the time
        they were queued), else when the next vehicle would be lost."""
        if self._pending:
            return self._pending_at
        deadlines = [t.last_heard + self.settings.lost_after_s for t in self._vehicles.values() if not t.lost]
        return min(deadlines) if deadlines else None

    def status(self, sysid: int) -> VehicleStatus | None:
        tracked = self._vehicles.get(sysid)
        if tracked is None:
            return None
        return VehicleStatus(sysid, tracked.compid, tracked.autopilot, tracked.type, tracked.last_heard, tracked.lost)

    @property
    def sysids(self) -> tuple[int, ...]:
        return tuple(self._vehicles)

    def alive(self) -> tuple[int, ...]:
        return tuple(sysid for sysid, t in self._vehicles.items() if not t.lost)
