"""The fleet: links, vehicles discovered by sysid, heartbeats, and the runner of protocol machines.

    async with Fleet(FleetSettings(connect=("udpin:0.0.0.0:14550",))) as fleet:
        v = await fleet.vehicle(1, timeout=10)
        await v.upload_mission(items)
        async for ev in fleet.events():
            ...

The protocol machines decide; this module only moves their messages and
wakes them at their deadlines (one timer task for all of them), so a
hundred vehicles cost one task, not a hundred.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass, field
from typing import AsyncIterator, Callable, Protocol

from gcs.link.codec import SigningPolicy
from gcs.link.router import Link, Router, RouterSettings
from gcs.link.tlog import TlogWriter
from gcs.protocol.command import CommandSettings
from gcs.protocol.dialect import mavlink as M
from gcs.protocol.heartbeat import (HeartbeatEmitter, Liveness, LivenessSettings, VehicleBack, VehicleLost)
from gcs.protocol.mission import TransferSettings
from gcs.protocol.streams import StreamRateRequest

from .profiles import profile_for
from .vehicle import EVENT_QUEUE, Vehicle, VehicleEvent, _put_latest, subscription

log = logging.getLogger(__name__)
_HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
# Wire order of the request fields (the express lane hands them over unpacked).
_REQUEST_FIELDS = {i: list(M.mavlink_map[i].ordered_fieldnames)
                   for i in (M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT)}


class Machine(Protocol):
    finished: bool
    result: object
    error: object

    def start(self, now: float) -> list: ...
    def receive(self, msg: object, now: float) -> list: ...
    def poll(self, now: float) -> list: ...
    def next_deadline(self) -> float | None: ...


@dataclass(frozen=True)
class FleetSettings:
    connect: tuple[str, ...] = ("udpin:0.0.0.0:14550",)
    sysid: int = 255
    compid: int = 190
    lost_after_s: float = 3.0
    transfer: TransferSettings = field(default_factory=TransferSettings)
    command: CommandSettings = field(default_factory=CommandSettings)
    tlog: str | None = None
    # ArduPilot streams nothing until asked: these rates (Hz) are requested from
    # every vehicle whose profile does not stream by default.
    request_streams: tuple[tuple[int, float], ...] = (
        (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0), (M.MAVLINK_MSG_ID_ATTITUDE, 10.0),
        (M.MAVLINK_MSG_ID_SYS_STATUS, 1.0), (M.MAVLINK_MSG_ID_VFR_HUD, 4.0),
        (M.MAVLINK_MSG_ID_DISTANCE_SENSOR, 10.0))
    signing_keys: tuple[tuple[int, bytes], ...] = ()
    signing_required: tuple[int, ...] = ()


@dataclass
class _Running:
    vehicle: Vehicle
    machine: Machine
    future: asyncio.Future
    progress: Callable[[int, int], None] | None


class Fleet:
    def __init__(self, settings: FleetSettings | None = None) -> None:
        self.settings = settings or FleetSettings()
        s = self.settings
        self.router = Router(RouterSettings(s.sysid, s.compid), tlog=TlogWriter(s.tlog) if s.tlog else None,
                             signing=SigningPolicy(dict(s.signing_keys), set(s.signing_required)))
        self.vehicles: dict[int, Vehicle] = {}
        self._heartbeat = HeartbeatEmitter()
        self._liveness = Liveness(LivenessSettings(lost_after_s=s.lost_after_s))
        self._running: list[_Running] = []
        self._by_vehicle: dict[int, list[_Running]] = {}  # sysid -> its running machines (ingest path)
        self._tasks: set[asyncio.Task] = set()
        self._wake = asyncio.Event()
        self._task: asyncio.Task | None = None
        self._closing = False
        self._subscribers: list[asyncio.Queue[VehicleEvent]] = []
        self._seen = asyncio.Condition()

    # -- lifecycle ----------------------------------------------------------
    async def __aenter__(self) -> "Fleet":
        try:
            for address in self.settings.connect:
                await self.router.open(address)
        except BaseException:
            await self.router.close()
            raise
        self.router.subscribe(self._on_message)
        self._task = asyncio.create_task(self._timers(), name="fleet-timers")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task:
            # Python 3.11's wait_for swallows a cancel that lands just as its awaitable
            # completes (the wake event set by run_machine): the flag ends the loop anyway.
            self._closing = True
            self._wake.set()
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
        for r in list(self._running):
            if not r.machine.finished:
                self._abandon(r)  # while the links are still open
            if not r.future.done():
                r.future.cancel()
        for task in list(self._tasks):
            task.cancel()
        await self.router.close()

    async def open_link(self, address: str) -> Link:
        return await self.router.open(address)

    # -- vehicles -------------------------------------------------------------
    async def vehicle(self, sysid: int, timeout: float = 10.0) -> Vehicle:
        """The vehicle with this sysid, once its autopilot has sent a heartbeat."""
        async with self._seen:
            await asyncio.wait_for(self._seen.wait_for(lambda: sysid in self.vehicles), timeout)
        return self.vehicles[sysid]

    async def wait_for_vehicles(self, count: int, timeout: float = 10.0) -> list[Vehicle]:
        async with self._seen:
            await asyncio.wait_for(self._seen.wait_for(lambda: len(self.vehicles) >= count), timeout)
        return [self.vehicles[k] for k in sorted(self.vehicles)]

    def events(self) -> AsyncIterator[VehicleEvent]:
        """Every vehicle's events (discovered, mode, armed, status_text, mission_item_reached, lost, back)."""
        return subscription(self._subscribers, EVENT_QUEUE)

    def _vehicle_event(self, ev: VehicleEvent) -> None:
        for q in self._subscribers:
            _put_latest(q, ev)

    # -- messages in ------------------------------------------------------------
    def _on_message(self, msg: M.MAVLink_message, link: Link) -> None:
        # Every received message passes here (a mission upload: one per item), so it
        # reads the header directly rather than through pymavlink's getters.
        now = time.monotonic()
        hdr = msg._header
        sysid = hdr.srcSystem
        if hdr.msgId == _HEARTBEAT:
            self._liveness.observe(sysid, hdr.srcComponent, msg, now)
            if sysid not in self.vehicles and msg.autopilot != M.MAV_AUTOPILOT_INVALID \
                    and msg.type != M.MAV_TYPE_GCS:
                self._discovered(sysid, msg, now)
        v = self.vehicles.get(sysid)
        if v is None:
            return
        running = self._by_vehicle.get(sysid)
        if running:
            # Machines before the telemetry: an answer (the next mission item) goes out
            # first, and the bookkeeping after it overlaps the vehicle's own turnaround.
            for r in list(running):
                if not r.machine.finished and not r.future.done():
                    self._step(r, r.machine.receive, msg, now)
        v.ingest(msg, now)

    def _discovered(self, sysid: int, hb: M.MAVLink_message, now: float) -> None:
        profile = profile_for(hb.autopilot, hb.type)
        v = Vehicle(self, sysid, hb.get_srcComponent(), profile, int(hb.autopilot), int(hb.type))
        self.vehicles[sysid] = v
        v._event("discovered", now, profile=profile.name)
        if not profile.streams_by_default and self.settings.request_streams:
            # One after another: every SET_MESSAGE_INTERVAL is acked by a COMMAND_ACK that
            # names only the command, so concurrent requests would all settle on the first ack.
            self._background(self._request_streams(v))

        async def notify() -> None:
            async with self._seen:
                self._seen.notify_all()

        self._background(notify())

    def _background(self, coro) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)  # the loop keeps only a weak reference
        task.add_done_callback(self._tasks.discard)

    async def _request_streams(self, v: Vehicle) -> None:
        for msg_id, hz in self.settings.request_streams:
            await self._request_stream(v, msg_id, hz)

    async def _request_stream(self, v: Vehicle, msg_id: int, hz: float) -> None:
        req = StreamRateRequest(msg_id, hz, v.sysid, v.compid, settings=self.settings.command,
                                gcs_system=self.settings.sysid, gcs_component=self.settings.compid)
        try:
            async with v._command_lock(M.MAV_CMD_SET_MESSAGE_INTERVAL):
                await self.run_machine(v, req)
        except Exception:
            pass  # reported through the vehicle's counters; telemetry simply stays missing

    # -- machines ---------------------------------------------------------------
    async def run_machine(self, v: Vehicle, machine: Machine,
                          progress: Callable[[int, int], None] | None = None) -> object:
        """Start a protocol machine for a vehicle and wait for its result (or raise its error)."""
        fut: asyncio.Future = asyncio.get_running_loop().create_future()
        r = _Running(v, machine, fut, progress)
        self._running.append(r)
        self._by_vehicle.setdefault(v.sysid, []).append(r)
        express: list[tuple[tuple[int, int], Callable[[tuple, bytes], list | None]]] = []
        try:
            express = self._express_keys(r)
            self._send(v, machine.start(time.monotonic()))
            self._after_step(r)
            self._wake.set()
            return await fut
        finally:  # also when the caller is cancelled, or start() raised
            if not machine.finished:
                self._abandon(r)
            for key, handler in express:
                if self.router.express.get(key) is handler:
                    del self.router.express[key]
            if r in self._running:
                self._running.remove(r)
            mine = self._by_vehicle.get(v.sysid)
            if mine is not None and r in mine:
                mine.remove(r)
                if not mine:
                    del self._by_vehicle[v.sysid]

    def _express_keys(self, r: _Running) -> list[tuple[tuple[int, int], Callable[[tuple, bytes], list | None]]]:
        """Register a mission upload's item requests on the router's express lane.

        An upload is a round trip per item, and at 0 % loss the round trip is
        all it costs: the vehicle's MISSION_REQUEST(_INT) goes from the datagram
        to ``receive_request`` (the machine's own rules, fed the frame's
        fields) and the item goes out, without building a message or passing
        it through the subscribers. Other machines of the vehicle do not see
        these requests; none of them reads a mission request.
        """
        m = r.machine
        if not hasattr(m, "receive_request"):
            return []
        v = r.vehicle
        out = []
        # The next item is packed while the vehicle works on the last (call_soon: after our answer
        # has gone out, before the loop sleeps), the first one while it reads the MISSION_COUNT.
        soon = asyncio.get_running_loop().call_soon
        prepare = getattr(m, "prepare", None) or (lambda seq: None)
        soon(prepare, 0)
        for msg_id in (M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT):
            i_seq, i_ts, i_tc, i_mt = (_REQUEST_FIELDS[msg_id].index(name) for name in
                                       ("seq", "target_system", "target_component", "mission_type"))

            def handler(f: tuple, frame: bytes, i_seq: int = i_seq, i_ts: int = i_ts, i_tc: int = i_tc,
                        i_mt: int = i_mt) -> list | None:
                if r.future.done() or m.finished:
                    return None
                try:  # `_step`, inlined (this runs once per item); the link sends the answers
                    seq = f[i_seq]
                    answers = m.receive_request(seq, frame[5], frame[6], f[i_ts], f[i_tc], f[i_mt],
                                                time.monotonic())
                    soon(prepare, seq + 1)
                    if r.progress is not None or m.finished:
                        self._after_step(r)
                except Exception as exc:
                    log.exception("machine %r for sysid %d failed", m, v.sysid)
                    if not r.future.done():
                        r.future.set_exception(exc)
                    answers = []
                v.count_frame(frame[6], frame[4])
                return answers

            key = (v.sysid, msg_id)
            self.router.express[key] = handler
            out.append((key, handler))
        return out

    def _abandon(self, r: _Running) -> None:
        """The caller gave up (its task was cancelled, or the fleet closes): end the
        machine the protocol's way, so the vehicle is not left mid-transfer. A mission
        upload or download sends MISSION_ACK(OPERATION_CANCELLED) (dev guide,
        "Canceling Operations"); a command has nothing to send."""
        cancel = getattr(r.machine, "cancel", None)
        if cancel is None:
            return
        try:
            self._send(r.vehicle, cancel(time.monotonic()))
        except Exception:
            log.exception("cancelling %r for sysid %d failed", r.machine, r.vehicle.sysid)

    def _step(self, r: _Running, step: Callable, *args: object) -> None:
        """One receive/poll of a machine; a machine (or progress callback) that raises fails its
        own future instead of escaping into the link callback or the timer task."""
        try:
            out = step(*args)
            if out:
                self._send(r.vehicle, out)
            if r.progress is not None or r.machine.finished:
                self._after_step(r)
        except Exception as exc:
            log.exception("machine %r for sysid %d failed", r.machine, r.vehicle.sysid)
            if not r.future.done():
                r.future.set_exception(exc)

    def _after_step(self, r: _Running) -> None:
        m = r.machine
        if r.progress is not None and hasattr(m, "progress"):
            r.progress(*m.progress)
        if m.finished and not r.future.done():
            if m.error is not None:
                r.future.set_exception(m.error if isinstance(m.error, BaseException) else RuntimeError(m.error))
            else:
                r.future.set_result(m.result)

    def _send(self, v: Vehicle, msgs: list) -> None:
        send, sysid = self.router.send, v.sysid
        for msg in msgs:
            send(msg, sysid)

    async def _timers(self) -> None:
        """One task wakes every machine, the heartbeat and the liveness monitor at their deadlines."""
        while not self._closing:
            now = time.monotonic()
            for hb in self._heartbeat.due(now):
                self.router.broadcast(hb)
            for ev in self._liveness.poll(now):
                self._liveness_event(ev, now)
            deadline = self._heartbeat.next_deadline()
            for cand in (self._liveness.next_deadline(),):
                if cand is not None:
                    deadline = cand if deadline is None else min(deadline, cand)
            for r in list(self._running):
                m = r.machine
                if m.finished or r.future.done():
                    continue
                d = m.next_deadline()
                if d is not None and d <= now:
                    self._step(r, m.poll, now)
                    if r.future.done():
                        continue
                    d = m.next_deadline()
                if d is not None:
                    deadline = d if deadline is None else min(deadline, d)
            self._wake.clear()
            delay = 0.5 if deadline is None else max(0.0, min(0.5, deadline - time.monotonic()))
            try:
                await asyncio.wait_for(self._wake.wait(), delay)
            except asyncio.TimeoutError:
                pass

    def _liveness_event(self, ev: object, now: float) -> None:
        if isinstance(ev, VehicleLost):
            v = self.vehicles.get(ev.sysid)
            if v is not None:
                v.lost = True
                v._event("lost", now, silent_for=ev.silent_for)
        elif isinstance(ev, VehicleBack):
            v = self.vehicles.get(ev.sysid)
            if v is not None:
                v.lost = False
                v._event("back", now)
