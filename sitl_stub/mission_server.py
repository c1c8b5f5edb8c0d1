"""Vehicle side of the MAVLink mission protocol, sans I/O.

`MissionServer` takes decoded pymavlink messages (`handle`) and the passage
of time (`poll`), and returns the pymavlink messages the vehicle would send.
It never touches a socket or a clock: the caller passes ``now`` (seconds, any
monotonic origin) and packs what comes back. That keeps every timing case
(lost requests, retries, cancels) scriptable in tests.

Reference: MAVLink dev guide, "Mission Protocol" (services/mission.md).
Firmware precedent: PX4 ``src/modules/mavlink/mavlink_mission.cpp`` and
ArduPilot ``libraries/GCS_MAVLink/MissionItemProtocol.cpp``. Where the two
autopilots differ, the difference lives in `_Profile` and nowhere else.

pymavlink 2.4.50 predates the ``opaque_id`` extension of MISSION_COUNT and
MISSION_ACK (MAVLink common.xml, "Detecting Mission/Plan Changes");
`mavlink_ext` adds it as a MAVLink 2 extension field, for sending and
decoding alike.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from .mavlink_ext import MissionAck, MissionCount, mavlink

__all__ = [
    "Cleared",
    "DEFAULT_COMMANDS",
    "DEFAULT_FRAMES",
    "GLOBAL_FRAMES",
    "InvalidItem",
    "MissionCounters",
    "MissionEvent",
    "MissionItem",
    "MissionServer",
    "MissionServerConfig",
    "PlanChanged",
    "TransferFailed",
    "make_mission_ack",
    "make_mission_count",
    "read_opaque_id",
]

Flavour = Literal["px4", "ardupilot"]
Direction = Literal["upload", "download"]

# --------------------------------------------------------------------------
# Frames and commands
# --------------------------------------------------------------------------

# Frames whose x/y are latitude/longitude. The non-INT variants are meant for
# float messages, but the dev guide ("Frames & Positional Information") notes
# that in practice systems treat x/y of MISSION_ITEM_INT as degE7 whatever the
# frame, and so do we.
GLOBAL_FRAMES: frozenset[int] = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)

# Local frames: the dev guide says integer fields carry metres * 1e4.
_LOCAL_FRAMES: frozenset[int] = frozenset(
    {
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_LOCAL_ENU,
        mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
        mavlink.MAV_FRAME_BODY_NED,
        mavlink.MAV_FRAME_BODY_OFFSET_NED,
        mavlink.MAV_FRAME_BODY_FRD,
        mavlink.MAV_FRAME_LOCAL_FRD,
        mavlink.MAV_FRAME_LOCAL_FLU,
    }
)
_LOCAL_SCALE = 1e4
_DEG_E7 = 1e7

DEFAULT_FRAMES: frozenset[int] = GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}

_FENCE_COMMANDS: frozenset[int] = frozenset(
    {
        mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT,
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    }
)
_RALLY_COMMANDS: frozenset[int] = frozenset({mavlink.MAV_CMD_NAV_RALLY_POINT})

DEFAULT_COMMANDS: frozenset[int] = frozenset(
    {
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM,
        mavlink.MAV_CMD_NAV_LOITER_TURNS,
        mavlink.MAV_CMD_NAV_LOITER_TIME,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        mavlink.MAV_CMD_NAV_LAND,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        mavlink.MAV_CMD_NAV_LOITER_TO_ALT,
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
        mavlink.MAV_CMD_DO_JUMP,
        mavlink.MAV_CMD_DO_SET_HOME,
    }
    | _FENCE_COMMANDS
    | _RALLY_COMMANDS
)

_PLAN_TYPES: tuple[int, ...] = (
    mavlink.MAV_MISSION_TYPE_MISSION,
    mavlink.MAV_MISSION_TYPE_FENCE,
    mavlink.MAV_MISSION_TYPE_RALLY,
)

_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_F32 = struct.Struct("<f")


def _f32(value: float) -> float:
    """Round to float32, the wire width, so stored items equal what a GCS
    gets back on download (bit for bit, NaN aside)."""
    return _F32.unpack(_F32.pack(value))[0]


def make_mission_count(
    target_system: int, target_component: int, count: int, mission_type: int, opaque_id: int = 0
) -> mavlink.MAVLink_message:
    return MissionCount(target_system, target_component, count, mission_type, opaque_id)


def make_mission_ack(
    target_system: int, target_component: int, result: int, mission_type: int, opaque_id: int = 0
) -> mavlink.MAVLink_message:
    return MissionAck(target_system, target_component, result, mission_type, opaque_id)


def read_opaque_id(msg: mavlink.MAVLink_message) -> int:
    """``opaque_id`` of a MISSION_COUNT / MISSION_ACK, 0 when the sender left it out."""
    return int(getattr(msg, "opaque_id", 0) or 0)


# --------------------------------------------------------------------------
# Mission items
# --------------------------------------------------------------------------


class InvalidItem(ValueError):
    """An item that cannot be stored; ``result`` is the MAV_MISSION_RESULT
    the vehicle NACKs it with."""

    def __init__(self, result: int, detail: str) -> None:
        super().__init__(detail)
        self.result = result


def _float_to_fixed(value: float, scale: float, result: int, name: str) -> int:
    if not math.isfinite(value):
        raise InvalidItem(result, f"{name} is not finite")
    fixed = round(value * scale)
    if not _INT32_MIN <= fixed <= _INT32_MAX:
        raise InvalidItem(result, f"{name} out of int32 range")
    return fixed


_ITEM_PACKER = struct.Struct("<HBHBBffffiifB")


@dataclass(frozen=True, slots=True)
class MissionItem:
    """A mission item as stored on board: the MISSION_ITEM_INT layout.

    Positions are integers as in MISSION_ITEM_INT. Converting from the legacy
    float MISSION_ITEM:

    * global frames: degrees -> degE7, rounded to nearest;
    * local frames (LOCAL_NED, BODY_*, ...): metres * 1e4, the dev guide's
      encoding for local positions in integer fields;
    * MAV_FRAME_MISSION (and anything else): params 5/6 are free-use
      integers "sent as-is/unscaled" (dev guide, "Param 5, 6 For
      Non-Positional Data"), so x/y are only rounded.

    Float fields are rounded to float32 so an item equals its own download.
    """

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    @classmethod
    def from_msg(cls, msg: mavlink.MAVLink_message) -> MissionItem:
        """From MISSION_ITEM_INT or legacy MISSION_ITEM; raises `InvalidItem`
        when a float position cannot be represented."""
        msg_id = msg.get_msgId()
        if msg_id == mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT:
            x, y = int(msg.x), int(msg.y)
        elif msg_id == mavlink.MAVLINK_MSG_ID_MISSION_ITEM:
            if msg.frame in GLOBAL_FRAMES:
                scale = _DEG_E7
            elif msg.frame in _LOCAL_FRAMES:
                scale = _LOCAL_SCALE
            else:
                scale = 1.0
            x = _float_to_fixed(msg.x, scale, mavlink.MAV_MISSION_INVALID_PARAM5_X, "x")
            y = _float_to_fixed(msg.y, scale, mavlink.MAV_MISSION_INVALID_PARAM6_Y, "y")
        else:
            raise TypeError(f"not a mission item: {msg.get_type()}")
        return cls(
            seq=int(msg.seq),
            frame=int(msg.frame),
            command=int(msg.command),
            current=int(msg.current),
            autocontinue=int(msg.autocontinue),
            param1=_f32(msg.param1),
            param2=_f32(msg.param2),
            param3=_f32(msg.param3),
            param4=_f32(msg.param4),
            x=x,
            y=y,
            z=_f32(msg.z),
            mission_type=int(getattr(msg, "mission_type", 0)),
        )

    def to_item_int(self, target_system: int, target_component: int) -> mavlink.MAVLink_mission_item_int_message:
        return mavlink.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            mission_type=self.mission_type,
        )

    def to_item(self, target_system: int, target_component: int) -> mavlink.MAVLink_mission_item_message:
        """Legacy float form; inverse of the conversions in `from_msg`."""
        if self.frame in GLOBAL_FRAMES:
            scale = _DEG_E7
        elif self.frame in _LOCAL_FRAMES:
            scale = _LOCAL_SCALE
        else:
            scale = 1.0
        return mavlink.MAVLink_mission_item_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x / scale,
            self.y / scale,
            self.z,
            mission_type=self.mission_type,
        )

    def packed(self) -> bytes:
        """Canonical bytes of the item (used for the plan's opaque_id)."""
        return _ITEM_PACKER.pack(
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )


# --------------------------------------------------------------------------
# Settings, events, counters
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class MissionServerConfig:
    flavour: Flavour = "px4"
    # Dev guide "Timeouts and Retries": re-request an item after 250 ms. The
    # guide's 5 retries is the GCS's budget; as the receiving side the vehicle
    # keeps asking for PX4's whole protocol timeout (5 s, i.e. 20 requests):
    # with 5 retries a 100-item upload over a 20 %-loss link fails one time in
    # five because of the vehicle alone.
    item_timeout_s: float = 0.25
    max_retries: int = 20
    capacity: int = 10000
    supported_commands: frozenset[int] = DEFAULT_COMMANDS
    supported_frames: frozenset[int] = DEFAULT_FRAMES
    # The vehicle does not retry downloads (the GCS drives them); it only
    # forgets a download session after this much silence (PX4 and ArduPilot
    # both drop back to idle after a few seconds).
    download_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if self.flavour not in ("px4", "ardupilot"):
            raise ValueError(f"unknown flavour {self.flavour!r}")
        if self.item_timeout_s <= 0 or self.download_timeout_s <= 0:
            raise ValueError("timeouts must be positive")
        if self.max_retries < 0:
            raise ValueError("max_retries must be >= 0")
        if not 0 <= self.capacity <= 0xFFFF:
            raise ValueError("capacity must fit MISSION_COUNT.count (uint16)")


@dataclass(frozen=True)
class PlanChanged:
    mission_type: int
    count: int
    opaque_id: int


@dataclass(frozen=True)
class TransferFailed:
    mission_type: int
    direction: Direction
    reason: str
    # The MAV_MISSION_RESULT sent (upload) or received from the GCS
    # (download); MAV_MISSION_OPERATION_CANCELLED for timeouts.
    result: int = mavlink.MAV_MISSION_ERROR


@dataclass(frozen=True)
class Cleared:
    mission_type: int


MissionEvent = PlanChanged | TransferFailed | Cleared


@dataclass
class MissionCounters:
    uploads_ok: int = 0
    uploads_failed: int = 0
    downloads: int = 0
    duplicates_answered: int = 0
    duplicates_ignored: int = 0
    nacks_sent: int = 0
    retries: int = 0


@dataclass(frozen=True)
class _Profile:
    """Every PX4 / ArduPilot difference of the mission protocol, in one place."""

    # ArduPilot requests items with the legacy MISSION_REQUEST (40) even
    # though it takes MISSION_ITEM_INT in answer (MissionItemProtocol::
    # queued_request_send); PX4 uses MISSION_REQUEST_INT.
    legacy_requests: bool
    # PX4 writes into the inactive dataman slot and switches only on
    # success; ArduPilot truncates on MISSION_COUNT and replaces items in
    # storage as they arrive (replace_item / append_item).
    atomic: bool
    # ArduPilot answers any item whose seq is not the expected one with
    # MISSION_ACK INVALID_SEQUENCE and keeps receiving; PX4 drops it.
    nack_out_of_sequence: bool
    # ArduPilot keeps home in mission slot 0: it reads back as home and the
    # flown mission starts at seq 1.
    item0_is_home: bool


_PROFILES: dict[str, _Profile] = {
    "px4": _Profile(legacy_requests=False, atomic=True, nack_out_of_sequence=False, item0_is_home=False),
    "ardupilot": _Profile(legacy_requests=True, atomic=False, nack_out_of_sequence=True, item0_is_home=True),
}


Partner = tuple[int, int]


@dataclass
class _Upload:
    partner: Partner
    mission_type: int
    count: int
    expected: int
    deadline: float
    last_request: float
    retries: int
    buffer: list[MissionItem]  # px4: the new plan being built
    snapshot: bytes  # ardupilot: packed plan before the upload, to tell if a failure changed it


@dataclass
class _Download:
    mission_type: int
    last_seen: float


@dataclass(frozen=True)
class _Completed:
    partner: Partner
    mission_type: int
    count: int
    opaque_id: int


@dataclass
class _Plan:
    items: list[MissionItem] = field(default_factory=list)
    opaque_id: int = 0
    content: bytes = b""
    dirty: bool = False


def _plan_bytes(mission_type: int, items: list[MissionItem] | tuple[MissionItem, ...]) -> bytes:
    return bytes([mission_type]) + b"".join(item.packed() for item in items)


# --------------------------------------------------------------------------
# The server
# --------------------------------------------------------------------------


class MissionServer:
    """Vehicle side of the mission protocol for one (system, component).

    One transfer at a time (PX4 has one state machine for all plan types);
    downloads are answered statelessly from the plan on board, so any number
    of GCSs may read while no upload is running.
    """

    def __init__(
        self,
        config: MissionServerConfig,
        system_id: int,
        component_id: int,
        home: Callable[[], tuple[int, int, float]],
    ) -> None:
        self.config = config
        self.system_id = system_id
        self.component_id = component_id
        self._home = home
        self._profile = _PROFILES[config.flavour]
        self._plans: dict[int, _Plan] = {mt: _Plan() for mt in _PLAN_TYPES}
        self._upload: _Upload | None = None
        self._downloads: dict[tuple[Partner, int], _Download] = {}
        self._completed: _Completed | None = None
        self._events: list[MissionEvent] = []
        self.counters = MissionCounters()
        self._handlers: dict[int, Callable[[mavlink.MAVLink_message, Partner, float], list[mavlink.MAVLink_message]]] = {
            mavlink.MAVLINK_MSG_ID_MISSION_COUNT: self._on_count,
            mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._on_item,
            mavlink.MAVLINK_MSG_ID_MISSION_ITEM: self._on_item,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_request_list,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._on_request,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST: self._on_request,
            mavlink.MAVLINK_MSG_ID_MISSION_ACK: self._on_ack,
            mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_clear_all,
        }

    # ---------------------------------------------------------------- public

    def handle(self, msg: mavlink.MAVLink_message, now: float) -> list[mavlink.MAVLink_message]:
        handler = self._handlers.get(msg.get_msgId())
        if handler is None:
            return []
        # Broadcast (0) or us: the addressing rule of the dev guide's
        # "Routing" section; PX4's CHECK_SYSID_COMPID_MISSION does the same.
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, self.component_id):
            return []
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        return handler(msg, partner, now)

    def poll(self, now: float) -> list[mavlink.MAVLink_message]:
        out: list[mavlink.MAVLink_message] = []
        up = self._upload
        if up is not None and now >= up.deadline:
            if up.retries < self.config.max_retries:
                up.retries += 1
                self.counters.retries += 1
                out.append(self._request(up, now))
            else:
                # Dev guide "Timeouts and Retries": after the retries the
                # operation is cancelled; "Canceling Operations": by a
                # MISSION_ACK with MAV_MISSION_OPERATION_CANCELLED.
                out.append(self._fail_upload(mavlink.MAV_MISSION_OPERATION_CANCELLED, f"no item {up.expected} after {up.retries} retries"))
        expired = [key for key, dl in self._downloads.items() if now - dl.last_seen >= self.config.download_timeout_s]
        for key in expired:
            dl = self._downloads.pop(key)
            # Silent on the wire: the GCS owns download retries.
            self._events.append(TransferFailed(dl.mission_type, "download", "timeout", mavlink.MAV_MISSION_OPERATION_CANCELLED))
        return out

    def next_deadline(self) -> float | None:
        deadlines = [dl.last_seen + self.config.download_timeout_s for dl in self._downloads.values()]
        if self._upload is not None:
            deadlines.append(self._upload.deadline)
        return min(deadlines) if deadlines else None

    def items(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> tuple[MissionItem, ...]:
        """The plan as a GCS downloads it (ArduPilot: item 0 = home).

        With the ardupilot flavour this may be a partial mix of old and new
        items while, or after a failed, upload: that is what ArduPilot has
        in storage then.
        """
        stored = self._plans[mission_type].items
        return tuple(self._readback(mission_type, seq) for seq in range(len(stored)))

    def uploaded_items(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> tuple[MissionItem, ...]:
        """The plan as stored, item 0 included as it was uploaded."""
        return tuple(self._plans[mission_type].items)

    def first_flown_seq(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> int:
        """Where execution starts: 1 on ArduPilot missions (0 is home)."""
        return 1 if self._profile.item0_is_home and mission_type == mavlink.MAV_MISSION_TYPE_MISSION else 0

    def opaque_id(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> int:
        """Id of the plan on board, 0 when empty (dev guide, "Detecting
        Mission/Plan Changes"). crc32 of the stored items, never 0 for a
        non-empty plan, and bumped if a different plan hashes to the id of
        the previous one, so it always changes when the plan does."""
        plan = self._plans[mission_type]
        if plan.dirty:
            plan.dirty = False
            if not plan.items:
                plan.opaque_id, plan.content = 0, b""
            else:
                content = _plan_bytes(mission_type, plan.items)
                if content != plan.content:
                    new_id = zlib.crc32(content) or 1
                    if new_id == plan.opaque_id:
                        new_id = (new_id % 0xFFFFFFFF) + 1
                    plan.opaque_id, plan.content = new_id, content
        return plan.opaque_id

    @property
    def busy(self) -> bool:
        return self._upload is not None

    def drain_events(self) -> list[MissionEvent]:
        events, self._events = self._events, []
        return events

    # -------------------------------------------------------------- helpers

    def _readback(self, mission_type: int, seq: int) -> MissionItem:
        item = self._plans[mission_type].items[seq]
        if seq == 0 and mission_type == mavlink.MAV_MISSION_TYPE_MISSION and self._profile.item0_is_home:
            lat, lon, alt = self._home()
            # ArduPilot reports home as a plain waypoint in MAV_FRAME_GLOBAL
            # (absolute altitude), whatever was uploaded in slot 0.
            return MissionItem(
                seq=0,
                frame=mavlink.MAV_FRAME_GLOBAL,
                command=mavlink.MAV_CMD_NAV_WAYPOINT,
                current=0,
                autocontinue=1,
                param1=0.0,
                param2=0.0,
                param3=0.0,
                param4=0.0,
                x=int(lat),
                y=int(lon),
                z=_f32(alt),
                mission_type=mission_type,
            )
        return item

    def _ack(self, partner: Partner, result: int, mission_type: int, opaque_id: int = 0) -> mavlink.MAVLink_message:
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self.counters.nacks_sent += 1
        return make_mission_ack(partner[0], partner[1], result, mission_type, opaque_id)

    def _request(self, up: _Upload, now: float) -> mavlink.MAVLink_message:
        up.last_request = now
        up.deadline = now + self.config.item_timeout_s
        if self._profile.legacy_requests:
            return mavlink.MAVLink_mission_request_message(up.partner[0], up.partner[1], up.expected, mission_type=up.mission_type)
        return mavlink.MAVLink_mission_request_int_message(up.partner[0], up.partner[1], up.expected, mission_type=up.mission_type)

    def _touch(self, mission_type: int) -> None:
        self._plans[mission_type].dirty = True
        # A resent final ACK must not vouch for a plan that has changed since.
        self._completed = None

    def _set_plan(self, mission_type: int, items: list[MissionItem]) -> None:
        self._plans[mission_type].items = items
        self._touch(mission_type)

    def _clear(self, mission_type: int) -> None:
        self._set_plan(mission_type, [])
        self._events.append(Cleared(mission_type))

    def _fail_upload(self, result: int, reason: str) -> mavlink.MAVLink_message:
        up = self._upload
        assert up is not None
        self._upload = None
        self.counters.uploads_failed += 1
        self._events.append(TransferFailed(up.mission_type, "upload", reason, result))
        self._note_partial(up)
        return self._ack(up.partner, result, up.mission_type)

    def _note_partial(self, up: _Upload) -> None:
        # ArduPilot: what was written stays written (non-atomic upload), so a
        # failed transfer can still have changed the plan on board.
        if not self._profile.atomic:
            plan = self._plans[up.mission_type]
            if _plan_bytes(up.mission_type, plan.items) != up.snapshot:
                self._events.append(PlanChanged(up.mission_type, len(plan.items), self.opaque_id(up.mission_type)))

    # ------------------------------------------------------------- handlers

    def _on_count(self, msg: mavlink.MAVLink_message, partner: Partner, now: float) -> list[mavlink.MAVLink_message]:
        mission_type = int(getattr(msg, "mission_type", 0))
        count = int(msg.count)
        up = self._upload
        if up is not None:
            if partner != up.partner:
                # ArduPilot MissionItemProtocol::handle_mission_count: one
                # uploader at a time, others are DENIED until it finishes.
                return [self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)]
            if up.expected == 0 and count == up.count and mission_type == up.mission_type:
                # PX4: "looks like our MISSION_REQUEST was lost, try again".
                self.counters.duplicates_answered += 1
                return [self._request(up, now)]
            # Same partner, new COUNT mid-transfer: the GCS restarted the
            # upload (ArduPilot frees and re-allocates; we do the same). The
            # first attempt is abandoned without an ACK of its own.
            self._upload = None
            self.counters.uploads_failed += 1
            self._events.append(TransferFailed(up.mission_type, "upload", "restarted by partner", mavlink.MAV_MISSION_OPERATION_CANCELLED))
            self._note_partial(up)
        if mission_type not in _PLAN_TYPES:
            return [self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        if count > self.config.capacity:
            return [self._ack(partner, mavlink.MAV_MISSION_NO_SPACE, mission_type)]
        # The GCS has moved on from any download it had running.
        for key in [k for k in self._downloads if k[0] == partner]:
            del self._downloads[key]
        if count == 0:
            # Dev guide: uploading an empty plan is the same as clearing it.
            self._clear(mission_type)
            self.counters.uploads_ok += 1
            return [self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type, 0)]
        plan = self._plans[mission_type]
        snapshot = b""
        if not self._profile.atomic:
            snapshot = _plan_bytes(mission_type, plan.items)
            # ArduPilot truncate(packet): items beyond the new count go now.
            if len(plan.items) > count:
                del plan.items[count:]
                self._touch(mission_type)
        self._upload = _Upload(
            partner=partner,
            mission_type=mission_type,
            count=count,
            expected=0,
            deadline=now,
            last_request=now,
            retries=0,
            buffer=[],
            snapshot=snapshot,
        )
        return [self._request(self._upload, now)]

    def _validate(self, item: MissionItem) -> None:
        cfg = self.config
        if item.command not in cfg.supported_commands:
            raise InvalidItem(mavlink.MAV_MISSION_UNSUPPORTED, f"command {item.command} not supported")
        # PX4 refuses fence/rally items in a mission and vice versa
        # ("hardening against wrong client implementations").
        kind_ok = {
            mavlink.MAV_MISSION_TYPE_MISSION: item.command not in _FENCE_COMMANDS | _RALLY_COMMANDS,
            mavlink.MAV_MISSION_TYPE_FENCE: item.command in _FENCE_COMMANDS,
            mavlink.MAV_MISSION_TYPE_RALLY: item.command in _RALLY_COMMANDS,
        }[item.mission_type]
        if not kind_ok:
            raise InvalidItem(mavlink.MAV_MISSION_UNSUPPORTED, f"command {item.command} not allowed in plan type {item.mission_type}")
        if item.frame not in cfg.supported_frames:
            raise InvalidItem(mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} not supported")
        if item.frame in GLOBAL_FRAMES:
            if not -90 * _DEG_E7 <= item.x <= 90 * _DEG_E7:
                raise InvalidItem(mavlink.MAV_MISSION_INVALID_PARAM5_X, f"latitude {item.x / _DEG_E7} out of range")
            if not -180 * _DEG_E7 <= item.y <= 180 * _DEG_E7:
                raise InvalidItem(mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {item.y / _DEG_E7} out of range")

    def _on_item(self, msg: mavlink.MAVLink_message, partner: Partner, now: float) -> list[mavlink.MAVLink_message]:
        seq = int(msg.seq)
        mission_type = int(getattr(msg, "mission_type", 0))
        up = self._upload
        if up is None:
            done = self._completed
            if done is not None and done.partner == partner and done.mission_type == mission_type and seq == done.count - 1:
                # PX4: the GCS repeats the last item because it missed our
                # final ACK; send it again.
                self.counters.duplicates_answered += 1
                return [self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type, done.opaque_id)]
            # No transfer: PX4 and ArduPilot both answer MAV_MISSION_ERROR.
            return [self._ack(partner, mavlink.MAV_MISSION_ERROR, mission_type)]
        if partner != up.partner:
            # ArduPilot: items must come from the system that started the upload.
            return [self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)]
        if mission_type != up.mission_type:
            # PX4 answers MAV_MISSION_ERROR for an item of another plan type
            # (MAV_MISSION_INVALID is "a parameter has an invalid value");
            # as for every NACK here, the transfer ends.
            return [self._fail_upload(mavlink.MAV_MISSION_ERROR, f"item of plan type {mission_type} in a type {up.mission_type} upload")]
        if seq != up.expected:
            return self._out_of_sequence(up, seq, now)
        try:
            item = MissionItem.from_msg(msg)
            self._validate(item)
        except InvalidItem as err:
            return [self._fail_upload(err.result, f"item {seq}: {err}")]
        if self._profile.atomic:
            up.buffer.append(item)
        else:
            plan = self._plans[up.mission_type]
            # replace_item / append_item: storage changes item by item.
            if seq < len(plan.items):
                plan.items[seq] = item
            else:
                plan.items.append(item)
            self._touch(up.mission_type)
        up.expected += 1
        up.retries = 0
        if up.expected < up.count:
            return [self._request(up, now)]
        # Last item: the new plan becomes the plan on board, and the ACK
        # carries its id (dev guide, upload step 5).
        self._upload = None
        if self._profile.atomic:
            self._set_plan(up.mission_type, up.buffer)
        opaque_id = self.opaque_id(up.mission_type)
        self._completed = _Completed(partner, up.mission_type, up.count, opaque_id)
        self.counters.uploads_ok += 1
        self._events.append(PlanChanged(up.mission_type, up.count, opaque_id))
        return [self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, up.mission_type, opaque_id)]

    def _out_of_sequence(self, up: _Upload, seq: int, now: float) -> list[mavlink.MAVLink_message]:
        if seq < up.expected:
            # A duplicate of an item we already have (the GCS retried, or the
            # link duplicated it). Dev guide: drop it and re-request the
            # expected item. Rate-limited: if every duplicate triggered a
            # request, each request would trigger an item and duplicates
            # would multiply along the upload on a duplicating link.
            if now - up.last_request >= self.config.item_timeout_s / 2:
                self.counters.duplicates_answered += 1
                return [self._request(up, now)]
            self.counters.duplicates_ignored += 1
            return []
        if self._profile.nack_out_of_sequence:
            # ArduPilot MissionItemProtocol::handle_mission_item: NACK with
            # INVALID_SEQUENCE and carry on; the periodic re-request asks
            # for the expected item again. A GCS that takes every NACK as
            # the end of the transfer gives up here.
            return [self._ack(up.partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, up.mission_type)]
        # Dev guide: "the expected item should be re-requested by the
        # vehicle (the out-of-sequence item is dropped)".
        return [self._request(up, now)]

    def _on_request_list(self, msg: mavlink.MAVLink_message, partner: Partner, now: float) -> list[mavlink.MAVLink_message]:
        mission_type = int(getattr(msg, "mission_type", 0))
        if self._upload is not None:
            # ArduPilot handle_mission_request_list: reading is refused
            # while someone is writing.
            return [self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)]
        if mission_type not in _PLAN_TYPES:
            return [self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        self._downloads[(partner, mission_type)] = _Download(mission_type, now)
        count = len(self._plans[mission_type].items)
        return [make_mission_count(partner[0], partner[1], count, mission_type, self.opaque_id(mission_type))]

    def _on_request(self, msg: mavlink.MAVLink_message, partner: Partner, now: float) -> list[mavlink.MAVLink_message]:
        mission_type = int(getattr(msg, "mission_type", 0))
        seq = int(msg.seq)
        if self._upload is not None:
            return [self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)]
        if mission_type not in _PLAN_TYPES:
            return [self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        dl = self._downloads.get((partner, mission_type))
        if dl is not None:
            dl.last_seen = now
        if seq >= len(self._plans[mission_type].items):
            return [self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
        item = self._readback(mission_type, seq)
        # Each request is answered as it comes, repeated or out of order
        # (dev guide: out-of-sequence requests are re-answered, not errors).
        # The legacy request gets the legacy float item, as ArduPilot and
        # PX4 do; the dev guide now suggests MISSION_ITEM_INT for both.
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_MISSION_REQUEST:
            return [item.to_item(partner[0], partner[1])]
        return [item.to_item_int(partner[0], partner[1])]

    def _on_ack(self, msg: mavlink.MAVLink_message, partner: Partner, now: float) -> list[mavlink.MAVLink_message]:
        mission_type = int(getattr(msg, "mission_type", 0))
        up = self._upload
        if up is not None and partner == up.partner and mission_type == up.mission_type:
            # Dev guide "Canceling Operations": the GCS answers a request
            # with an ACK (normally OPERATION_CANCELLED): back to idle.
            self._upload = None
            self.counters.uploads_failed += 1
            self._events.append(TransferFailed(up.mission_type, "upload", f"cancelled by partner (result {msg.type})", int(msg.type)))
            self._note_partial(up)
            return []
        dl = self._downloads.pop((partner, mission_type), None)
        if dl is not None:
            if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                self.counters.downloads += 1
            else:
                self._events.append(TransferFailed(mission_type, "download", f"partner NACK {msg.type}", int(msg.type)))
        return []

    def _on_clear_all(self, msg: mavlink.MAVLink_message, partner: Partner, now: float) -> list[mavlink.MAVLink_message]:
        mission_type = int(getattr(msg, "mission_type", 0))
        if self._upload is not None:
            # ArduPilot handle_mission_clear_all: success requires !receiving.
            return [self._ack(partner, mavlink.MAV_MISSION_ERROR, mission_type)]
        if mission_type == mavlink.MAV_MISSION_TYPE_ALL:
            targets: tuple[int, ...] = _PLAN_TYPES
        elif mission_type in _PLAN_TYPES:
            targets = (mission_type,)
        else:
            return [self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        for mt in targets:
            self._clear(mt)
        return [self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
