"""One `Vehicle` per sysid: its latest telemetry, its events, and an awaitable API.

Telemetry is kept as the latest value of each field (no history, so memory
stays flat however long a flight lasts); `telemetry()` hands out a frozen
snapshot. Commands and mission transfers run the sans-I/O machines of
`gcs.protocol` through the fleet's runner; each awaitable returns a typed
result or raises the machine's typed error.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import TYPE_CHECKING, AsyncIterator, Callable, Sequence

from gcs.protocol.command import CommandInt, CommandLong, CommandResult, CommandSettings, CommandTransaction
from gcs.protocol.dialect import mavlink as M
from gcs.protocol.mission import (DownloadDone, MissionClear, MissionDownload, MissionItemInt, MissionUpload,
                                  TransferSettings, UploadDone, ClearDone)
from gcs.protocol.statustext import StatusTextJoiner
from gcs.protocol.streams import StreamRateRequest

from .profiles import UNKNOWN, AutopilotProfile

if TYPE_CHECKING:
    from .fleet import Fleet

NAN = float("nan")
EVENT_QUEUE = 1000  # per subscriber; the oldest events go first when a reader falls behind


@dataclass(frozen=True)
class Telemetry:
    sysid: int
    t: float  # wall time of the latest update (s, monotonic clock of the fleet)
    lat: float = NAN
    lon: float = NAN
    alt_amsl: float = NAN
    alt_rel: float = NAN
    vn: float = NAN
    ve: float = NAN
    vd: float = NAN
    heading_deg: float = NAN
    roll: float = NAN
    pitch: float = NAN
    yaw: float = NAN
    mode: str = ""
    armed: bool = False
    system_status: int = 0
    mission_seq: int = -1
    mission_total: int = 0
    mission_state: int = 0
    gps_fix: int = 0
    satellites: int = 0
    battery_pct: int = -1
    time_boot_ms: int = 0
    link_received: int = 0
    link_seq_gaps: int = 0


@dataclass(frozen=True)
class VehicleEvent:
    sysid: int
    kind: str  # "status_text", "mission_item_reached", "mode", "armed", "lost", "back", ...
    data: dict
    t: float


class CommandRefused(Exception):
    def __init__(self, what: str, result: CommandResult) -> None:
        super().__init__(f"{what}: {result.name}")
        self.result = result


class Vehicle:
    def __init__(self, fleet: "Fleet", sysid: int, compid: int = 1, profile: AutopilotProfile = UNKNOWN,
                 autopilot: int = 0, mav_type: int = 0) -> None:
        self.fleet = fleet
        self.sysid = sysid
        self.compid = compid
        self.profile = profile
        # The heartbeat's MAV_AUTOPILOT and MAV_TYPE at discovery (a .plan's firmwareType and vehicleType).
        self.autopilot = autopilot
        self.mav_type = mav_type
        self.lost = False
        self._v: dict[str, object] = {"sysid": sysid, "t": 0.0}
        self._subscribers: list[asyncio.Queue[VehicleEvent]] = []
        self._telemetry_waiters: list[asyncio.Queue[Telemetry]] = []
        self._mission_lock = asyncio.Lock()
        self._command_locks: dict[int, asyncio.Lock] = {}
        self.messages_seen = 0
        self._last_seq: dict[int, int] = {}
        self._seq_gaps = 0
        self._texts: dict[int, StatusTextJoiner] = {}  # per component: a long STATUSTEXT's chunks joined

    def __repr__(self) -> str:
        return f"Vehicle(sysid={self.sysid}, {self.profile.name})"

    # -- ingest -------------------------------------------------------------
    def ingest(self, msg: M.MAVLink_message, now: float) -> None:
        """Fold a message into the latest state (called by the fleet for every message from us)."""
        self.messages_seen += 1
        v = self._v
        # Link quality as this vehicle sees it: its own sequence numbers, per component.
        hdr = msg._header
        last = self._last_seq.get(hdr.srcComponent)
        self._last_seq[hdr.srcComponent] = hdr.seq
        if last is not None:
            gap = (hdr.seq - last - 1) & 0xFF
            if 0 < gap < 128:
                self._seq_gaps += gap
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT":
            v["lat"], v["lon"] = msg.lat * 1e-7, msg.lon * 1e-7
            v["alt_amsl"], v["alt_rel"] = msg.alt * 1e-3, msg.relative_alt * 1e-3
            v["vn"], v["ve"], v["vd"] = msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01
            if msg.hdg != 65535:
                v["heading_deg"] = msg.hdg * 0.01
            v["time_boot_ms"] = msg.time_boot_ms
        elif kind == "ATTITUDE":
            v["roll"], v["pitch"], v["yaw"] = msg.roll, msg.pitch, msg.yaw
        elif kind == "HEARTBEAT":
            if msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                return
            mode = self.profile.mode_name(msg.custom_mode)
            armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            if mode != v.get("mode"):
                self._event("mode", now, mode=mode, previous=v.get("mode"))
            if armed != v.get("armed", False):
                self._event("armed", now, armed=armed)
            v["mode"], v["armed"], v["system_status"] = mode, armed, msg.system_status
        elif kind == "MISSION_CURRENT":
            v["mission_seq"], v["mission_total"], v["mission_state"] = msg.seq, msg.total, msg.mission_state
        elif kind == "MISSION_ITEM_REACHED":
            self._event("mission_item_reached", now, seq=msg.seq)
        elif kind == "GPS_RAW_INT":
            v["gps_fix"], v["satellites"] = msg.fix_type, msg.satellites_visible
        elif kind == "SYS_STATUS":
            v["battery_pct"] = msg.battery_remaining
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            compid = msg.get_srcComponent()  # chunk ids are per component
            joiner = self._texts.get(compid) or self._texts.setdefault(compid, StatusTextJoiner())
            for severity, whole in joiner.feed(msg.severity, text, getattr(msg, "id", 0), getattr(msg, "chunk_seq", 0),
                                               now):
                self._event("status_text", now, severity=severity, text=whole)
        else:
            return
        v["t"] = now
        if self._telemetry_waiters and kind in ("GLOBAL_POSITION_INT", "HEARTBEAT"):
            snap = self.telemetry()
            for q in self._telemetry_waiters:
                _put_latest(q, snap)

    def count_frame(self, compid: int, seq: int) -> None:
        """What `ingest` books for any message, for one the fleet took on the link's
        express lane (a mission item request) without a message object."""
        self.messages_seen += 1
        last = self._last_seq.get(compid)
        self._last_seq[compid] = seq
        if last is not None:
            gap = (seq - last - 1) & 0xFF
            if 0 < gap < 128:
                self._seq_gaps += gap

    def telemetry(self) -> Telemetry:
        return Telemetry(**self._v, link_received=self.messages_seen, link_seq_gaps=self._seq_gaps)  # type: ignore[arg-type]

    @property
    def link_loss(self) -> float:
        """Fraction of this vehicle's frames that never arrived (from sequence gaps)."""
        total = self.messages_seen + self._seq_gaps
        return self._seq_gaps / total if total else 0.0

    def _event(self, kind: str, now: float, **data: object) -> None:
        ev = VehicleEvent(self.sysid, kind, data, now)
        for q in self._subscribers:
            _put_latest(q, ev)
        self.fleet._vehicle_event(ev)

    def events(self) -> AsyncIterator[VehicleEvent]:
        return subscription(self._subscribers, EVENT_QUEUE)

    def telemetry_updates(self) -> AsyncIterator[Telemetry]:
        """The latest snapshot after each position or heartbeat update (a slow reader skips, never lags)."""
        return subscription(self._telemetry_waiters, 1)

    # -- commands -----------------------------------------------------------
    def _command_lock(self, command_id: int) -> asyncio.Lock:
        """One outstanding command per id: COMMAND_ACK names only the command, so two
        concurrent transactions of the same id would both take the first ack."""
        lock = self._command_locks.get(command_id)
        if lock is None:
            lock = self._command_locks[command_id] = asyncio.Lock()
        return lock

    async def command(self, cmd: CommandLong | CommandInt, settings: CommandSettings | None = None) -> CommandResult:
        tx = CommandTransaction(cmd, target_system=self.sysid, target_component=self.compid,
                                settings=settings or self.fleet.settings.command,
                                gcs_system=self.fleet.settings.sysid, gcs_component=self.fleet.settings.compid)
        async with self._command_lock(cmd.command):
            return await self.fleet.run_machine(self, tx)

    async def _accepted(self, what: str, cmd: CommandLong | CommandInt) -> CommandResult:
        result = await self.command(cmd)
        if not result.accepted:
            raise CommandRefused(what, result)
        return result

    async def arm(self, force: bool = False) -> CommandResult:
        """Arm; refusals are retried for the profile's window (ArduPilot's pre-arm checks pass late)."""
        cmd = CommandLong(M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 21196.0 if force else 0.0, 0, 0, 0, 0, 0))
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.profile.arm_retry_s
        while True:
            result = await self.command(cmd)
            if result.accepted or loop.time() >= deadline or result.result not in (
                    M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_FAILED, M.MAV_RESULT_DENIED):
                break
            await asyncio.sleep(1.0)
        if not result.accepted:
            raise CommandRefused("arm", result)
        return result

    async def disarm(self, force: bool = False) -> CommandResult:
        return await self._accepted("disarm", CommandLong(M.MAV_CMD_COMPONENT_ARM_DISARM,
                                                          (0.0, 21196.0 if force else 0.0, 0, 0, 0, 0, 0)))

    async def set_mode(self, name: str) -> CommandResult:
        p1, p2, p3 = self.profile.mode_params(name)
        return await self._accepted(f"set mode {name}", CommandLong(M.MAV_CMD_DO_SET_MODE, (p1, p2, p3, 0, 0, 0, 0)))

    async def takeoff(self, alt_rel_m: float) -> CommandResult:
        if self.profile.name == "arducopter":
            await self.set_mode("GUIDED")  # ArduCopter takes NAV_TAKEOFF in GUIDED only
        return await self._accepted("takeoff", CommandLong(M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, NAN, NAN, NAN, alt_rel_m)))

    async def start_mission(self, first: int = 0) -> CommandResult:
        return await self._accepted("start mission", CommandLong(M.MAV_CMD_MISSION_START,
                                                                 (float(first), 0, 0, 0, 0, 0, 0)))

    async def rtl(self) -> CommandResult:
        return await self._accepted("return to launch", CommandLong(M.MAV_CMD_NAV_RETURN_TO_LAUNCH))

    async def reposition(self, lat: float, lon: float, alt_rel_m: float, speed: float = -1.0) -> CommandResult:
        cmd = CommandInt(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, speed,
                         float(M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, NAN, int(round(lat * 1e7)),
                         int(round(lon * 1e7)), alt_rel_m)
        return await self._accepted("reposition", cmd)

    async def set_rate(self, message_id: int, hz: float) -> object:
        req = StreamRateRequest(message_id, hz, self.sysid, self.compid, settings=self.fleet.settings.command,
                                gcs_system=self.fleet.settings.sysid, gcs_component=self.fleet.settings.compid)
        async with self._command_lock(M.MAV_CMD_SET_MESSAGE_INTERVAL):
            return await self.fleet.run_machine(self, req)

    async def setup_signing(self, key: bytes, *, require: bool = True) -> None:
        """Install a MAVLink 2 signing key on the vehicle (SETUP_SIGNING) and use it from now on.

        SETUP_SIGNING has no acknowledgement (dev guide, "Message Signing"):
        it is sent three times, then our own frames are signed with the key
        and, with ``require``, the vehicle's unsigned frames are refused.
        """
        if len(key) != 32:
            raise ValueError("a MAVLink 2 signing key is 32 bytes")
        from gcs.link.router import signing_timestamp_now

        msg = M.MAVLink_setup_signing_message(self.sysid, self.compid, key, signing_timestamp_now())
        for _ in range(3):
            self.fleet.router.send(msg, self.sysid)
            await asyncio.sleep(0.05)
        policy = self.fleet.router.signing
        policy.keys[self.sysid] = key
        if require:
            policy.required.add(self.sysid)

    # -- missions -------------------------------------------------------------
    async def upload_mission(self, items: Sequence[MissionItemInt], *, mission_type: int = 0,
                             settings: TransferSettings | None = None,
                             progress: Callable[[int, int], None] | None = None) -> UploadDone:
        async with self._mission_lock:
            m = MissionUpload(items, target_system=self.sysid, target_component=self.compid,
                              mission_type=mission_type, settings=settings or self.fleet.settings.transfer,
                              profile=self.profile.mission, gcs_system=self.fleet.settings.sysid,
                              gcs_component=self.fleet.settings.compid)
            return await self.fleet.run_machine(self, m, progress)

    async def download_mission(self, *, mission_type: int = 0, settings: TransferSettings | None = None,
                               progress: Callable[[int, int], None] | None = None) -> DownloadDone:
        async with self._mission_lock:
            m = MissionDownload(target_system=self.sysid, target_component=self.compid, mission_type=mission_type,
                                settings=settings or self.fleet.settings.transfer, profile=self.profile.mission,
                                gcs_system=self.fleet.settings.sysid, gcs_component=self.fleet.settings.compid)
            return await self.fleet.run_machine(self, m, progress)

    async def clear_mission(self, *, mission_type: int = 0) -> ClearDone:
        async with self._mission_lock:
            m = MissionClear(target_system=self.sysid, target_component=self.compid, mission_type=mission_type,
                             settings=self.fleet.settings.transfer, profile=self.profile.mission,
                             gcs_system=self.fleet.settings.sysid, gcs_component=self.fleet.settings.compid)
            return await self.fleet.run_machine(self, m)


async def subscription(subscribers: list[asyncio.Queue], size: int) -> AsyncIterator:
    """Yield what is put into a bounded queue registered in ``subscribers`` until the reader stops."""
    q: asyncio.Queue = asyncio.Queue(size)
    subscribers.append(q)
    try:
        while True:
            yield await q.get()
    finally:
        subscribers.remove(q)


def _put_latest(q: asyncio.Queue, item: object) -> None:
    if q.full():
        try:
            q.get_nowait()
        except asyncio.QueueEmpty:
            pass
    q.put_nowait(item)

