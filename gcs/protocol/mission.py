"""Mission upload, download and clear, ground-station side, sans I/O.

Each transfer is one machine object (h11 style): ``start(now)`` returns
the first messages to send; ``receive(msg, now)`` takes a decoded message
and returns the answers; ``poll(now)`` runs the timers and returns the
resends; ``next_deadline()`` says when ``poll`` has work to do. The
machine never touches a socket or a clock and never packs bytes: the
caller packs what it gets back with its own ``MAVLink`` encoder (which owns
the source ids, the sequence number and signing).

The rules come from the MAVLink dev guide, "Mission Protocol"
(services/mission.md); section names are quoted where a rule is applied.
The ArduPilot differences ("Implementations" > "ArduPilot") are not tested
here as ``autopilot == 3``: they are flags of a `MissionProfile` that the
caller picks once per vehicle (DESIGN.md, "Style to follow", skybrush).

A finished machine has ``state`` DONE with a typed ``result``
(`UploadDone`, `DownloadDone`, `ClearDone`) or FAILED with a typed
``error`` (`MissionNack`, `MissionTimeout`, `MissionCancelled`,
`MissionProtocolError`). An upload is DONE only on the vehicle's final
``MISSION_ACK(ACCEPTED)``; no number of answered requests makes it done.
"""

from __future__ import annotations

import enum
import math
import operator
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from .dialect import PrepackedMissionItemInt, mavlink, mission_ack, mission_count, opaque_id_of
from .errors import UsageError

__all__ = [
    "ARDUPILOT_PROFILE",
    "ClearDone",
    "ClearState",
    "DownloadDone",
    "DownloadState",
    "FENCE",
    "GENERIC_PROFILE",
    "MISSION",
    "MissionCancelled",
    "MissionClear",
    "MissionDownload",
    "MissionError",
    "MissionItemInt",
    "MissionNack",
    "MissionProfile",
    "MissionProtocolError",
    "MissionTimeout",
    "MissionUpload",
    "PX4_PROFILE",
    "RALLY",
    "TransferSettings",
    "UploadDone",
    "UploadState",
    "home_placeholder",
    "mission_result_name",
]

Msg = mavlink.MAVLink_message

MISSION: int = mavlink.MAV_MISSION_TYPE_MISSION
FENCE: int = mavlink.MAV_MISSION_TYPE_FENCE
RALLY: int = mavlink.MAV_MISSION_TYPE_RALLY
_ALL: int = mavlink.MAV_MISSION_TYPE_ALL
_PLAN_TYPES = frozenset({MISSION, FENCE, RALLY})

_ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
_CANCELLED = mavlink.MAV_MISSION_OPERATION_CANCELLED
_INVALID_SEQUENCE = mavlink.MAV_MISSION_INVALID_SEQUENCE

_ID_ACK = mavlink.MAVLINK_MSG_ID_MISSION_ACK
_ID_COUNT = mavlink.MAVLINK_MSG_ID_MISSION_COUNT
_ID_REQUEST = mavlink.MAVLINK_MSG_ID_MISSION_REQUEST
_ID_REQUEST_INT = mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT
_ID_ITEM = mavlink.MAVLINK_MSG_ID_MISSION_ITEM
_ID_ITEM_INT = mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT


def mission_result_name(code: int) -> str:
    """``MAV_MISSION_RESULT`` name of ``code`` (a number the dialect does
    not know is named, not refused: a newer vehicle may send it)."""
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT_{code}"


# --------------------------------------------------------------------------
# Items
# --------------------------------------------------------------------------

_F32 = struct.Struct("<f")

# Dev guide, "Frames & Positional Information": x/y of global frames are
# degE7 in MISSION_ITEM_INT, local frames metres * 1e4; in the deprecated
# float MISSION_ITEM they are sent as-is. Used only to convert a legacy
# MISSION_ITEM that a vehicle might send in answer to our request.
_GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
_LOCAL_FRAMES = frozenset(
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

_UINT8 = range(0, 0x100)
_UINT16 = range(0, 0x10000)
_INT32 = range(-(2**31), 2**31)
_FLOAT_FIELDS = ("param1", "param2", "param3", "param4", "z")


def _wire_float(value: float, name: str) -> float:
    try:
        return _F32.unpack(_F32.pack(value))[0]
    except (OverflowError, struct.error, TypeError) as err:
        raise ValueError(f"{name}={value!r} does not fit a float32") from err


@dataclass(frozen=True, slots=True)
class MissionItemInt:
    """One mission/fence/rally item, the fields of MISSION_ITEM_INT.

    The dev guide ("Mission Items") sends items only as MISSION_ITEM_INT:
    x/y are int32 (degE7 for the global ``*_INT`` frames), the rest float.
    The float fields are rounded to float32 on construction -- the wire
    width -- so an item compares equal to its own download. (NaN params,
    which the guide allows for "default", compare unequal as floats do.)
    Ranges are checked: a value that cannot be sent is refused here, not
    silently wrapped by ``struct`` in the middle of a transfer.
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
    mission_type: int = MISSION

    def __post_init__(self) -> None:
        for name, allowed in (
            ("seq", _UINT16),
            ("command", _UINT16),
            ("frame", _UINT8),
            ("current", _UINT8),
            ("autocontinue", _UINT8),
            ("mission_type", _UINT8),
            ("x", _INT32),
            ("y", _INT32),
        ):
            raw = getattr(self, name)
            try:
                # operator.index: numpy integers (from the planner) are
                # integers; floats are refused, not truncated.
                value = operator.index(raw)
            except TypeError:
                value = None
            if value is None or isinstance(raw, bool) or value not in allowed:
                raise ValueError(f"MissionItemInt.{name}={raw!r} is not an integer in [{allowed.start}, {allowed.stop - 1}]")
            if type(raw) is not int:
                object.__setattr__(self, name, value)
        for name in _FLOAT_FIELDS:
            object.__setattr__(self, name, _wire_float(getattr(self, name), name))

    @classmethod
    def from_msg(cls, msg: Msg) -> MissionItemInt:
        """From a decoded MISSION_ITEM_INT (or, converted, the deprecated
        float MISSION_ITEM, which the dev guide still asks implementations
        to accept). Raises ValueError for an item that cannot be one."""
        msg_id = msg.get_msgId()
        if msg_id == _ID_ITEM_INT:
            x, y = msg.x, msg.y
        elif msg_id == _ID_ITEM:
            scale = 1e7 if msg.frame in _GLOBAL_FRAMES else 1e4 if msg.frame in _LOCAL_FRAMES else 1.0
            if not (math.isfinite(msg.x) and math.isfinite(msg.y)):
                raise ValueError("MISSION_ITEM x/y not finite")
            x, y = round(msg.x * scale), round(msg.y * scale)
        else:
            raise TypeError(f"not a mission item: {msg.get_type()}")
        return cls(
            msg.seq,
            msg.frame,
            msg.command,
            msg.current,
            msg.autocontinue,
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            x,
            y,
            msg.z,
            msg.mission_type,
        )

    def to_msg(self, target_system: int, target_component: int) -> PrepackedMissionItemInt:
        """MISSION_ITEM_INT with its payload packed now, once."""
        return PrepackedMissionItemInt.of(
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
            self.mission_type,
        )


def home_placeholder(mission_type: int = MISSION) -> MissionItemInt:
    """The item 0 we send where ArduPilot keeps home.

    ArduPilot stores home in mission slot 0 and reports home there on
    download whatever was uploaded (dev guide, "Implementations" >
    "ArduPilot": "The first mission sequence number (seq==0) is populated
    with the home position of the vehicle instead of the first mission
    item"). So slot 0 must be filled, but its content does not matter: a
    plain waypoint in MAV_FRAME_GLOBAL (the frame ArduPilot reports home
    in) at 0/0/0, as Mission Planner fills it when no home is known.
    """
    return MissionItemInt(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0, mission_type)


# --------------------------------------------------------------------------
# Settings and profiles
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class TransferSettings:
    """Timing budget of a transfer (dev guide, "Timeouts and Retries":
    "Timeout (default): 1500 ms; Timeout (mission items): 250 ms; Retries
    (max): 5").

    ``timeout_s`` is the wait for anything but an item we asked for: the
    first request after MISSION_COUNT, the next request or the final ACK
    during an upload (the vehicle re-requests on its own 250 ms timer, so
    we resend only when it has gone quiet), MISSION_COUNT after
    MISSION_REQUEST_LIST, the ACK of MISSION_CLEAR_ALL. ``item_timeout_s``
    is the wait for an item we requested (download). ``retries`` is per
    stage: it is refilled whenever the transfer makes progress, so a long
    mission on a lossy link is not failed by losses spread over it.
    """

    timeout_s: float = 1.5
    item_timeout_s: float = 0.25
    retries: int = 5

    def __post_init__(self) -> None:
        if not (self.timeout_s > 0 and self.item_timeout_s > 0):
            raise ValueError("timeouts must be positive")
        if self.retries < 0:
            raise ValueError("retries must be >= 0")


@dataclass(frozen=True)
class MissionProfile:
    """Where a firmware departs from the dev guide's mission protocol.

    ``ardupilot_invalid_sequence_is_not_fatal``: ArduPilot answers an item
    that is not the one it expects (a duplicate or reordered MISSION_ITEM_INT)
    with ``MISSION_ACK(MAV_MISSION_INVALID_SEQUENCE)`` and keeps the upload
    going (dev guide, "Implementations" > "ArduPilot": "A MISSION_ACK
    returning an error value (NACK) does not terminate the upload"). With
    the flag, that one NACK during an upload is counted
    (``tolerated_nacks``) and the transfer goes on; every other NACK, and
    this one with the flag off, ends it ("Errors/Completion": "Errors are
    considered unrecoverable").

    ``home_item0``: ArduPilot keeps home in slot 0 of the *mission* (not of
    fence or rally). On upload, items numbered from 1 get a placeholder
    item 0 prepended (`home_placeholder`, or the caller's own); items
    numbered from 0 are sent as they are (the caller supplied item 0). On
    download, item 0 is taken out of ``items`` into ``DownloadDone.home``.
    Items keep their vehicle sequence numbers throughout (no renumbering,
    so DO_JUMP targets stay right): the mission proper is seq 1..N, and
    uploading ``items`` then downloading gives ``items`` back.
    """

    name: str = "generic"
    ardupilot_invalid_sequence_is_not_fatal: bool = False
    home_item0: bool = False

    def home_applies(self, mission_type: int) -> bool:
        return self.home_item0 and mission_type == MISSION

    def first_seq(self, mission_type: int) -> int:
        """Sequence number of the first item a planner should generate."""
        return 1 if self.home_applies(mission_type) else 0


# The dev guide's protocol; PX4 follows it (atomic uploads, MISSION_REQUEST_INT).
GENERIC_PROFILE = MissionProfile("generic")
PX4_PROFILE = MissionProfile("px4")
ARDUPILOT_PROFILE = MissionProfile("ardupilot", ardupilot_invalid_sequence_is_not_fatal=True, home_item0=True)


# --------------------------------------------------------------------------
# Results and errors
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class UploadDone:
    """The vehicle accepted the plan. ``count`` items went on the wire
    (a placeholder home item included); ``opaque_id`` is the id the
    vehicle gave the plan in its final ACK (0: not supported)."""

    count: int
    opaque_id: int
    mission_type: int = MISSION


@dataclass(frozen=True)
class DownloadDone:
    """The plan as read back; ``opaque_id`` from MISSION_COUNT (0: not
    supported). With ``home_item0``, ``home`` is item 0 and ``items`` the
    rest (seq 1..N); otherwise ``home`` is None."""

    items: tuple[MissionItemInt, ...]
    opaque_id: int
    mission_type: int = MISSION
    home: MissionItemInt | None = None


@dataclass(frozen=True)
class ClearDone:
    mission_type: int = MISSION


class MissionError(Exception):
    """Why a transfer failed. Instances are values (``machine.error``);
    the asyncio layer may raise them.

    Not frozen dataclasses: ``raise`` and ``contextlib`` assign
    ``__traceback__``, which a frozen dataclass refuses.
    """


@dataclass(eq=False)
class MissionNack(MissionError):
    """The vehicle ended the transfer with ``MISSION_ACK(code)``."""

    code: int
    name: str

    def __post_init__(self) -> None:
        Exception.__init__(self, self.code, self.name)

    def __str__(self) -> str:
        return f"vehicle refused the transfer: {self.name} ({self.code})"


@dataclass(eq=False)
class MissionTimeout(MissionError):
    """No answer after the retries. ``stage``: what we waited for
    ("count", "item", "ack"); ``seq``: the item, when one was concerned."""

    stage: str
    retries: int
    seq: int | None = None

    def __post_init__(self) -> None:
        Exception.__init__(self, self.stage, self.retries, self.seq)

    def __str__(self) -> str:
        at = f" (item {self.seq})" if self.seq is not None else ""
        return f"no answer waiting for {self.stage}{at} after {self.retries} retries"


@dataclass(eq=False)
class MissionCancelled(MissionError):
    """Cancelled by our side (``cancel``)."""

    def __str__(self) -> str:
        return "cancelled"


@dataclass(eq=False)
class MissionProtocolError(MissionError):
    """The vehicle broke the protocol (asked for an item that does not
    exist, changed its count mid-download, sent an item that cannot be)."""

    detail: str

    def __post_init__(self) -> None:
        Exception.__init__(self, self.detail)

    def __str__(self) -> str:
        return self.detail


# --------------------------------------------------------------------------
# Machines
# --------------------------------------------------------------------------


class UploadState(enum.Enum):
    IDLE = "idle"
    WAIT_REQUEST = "wait_request"  # MISSION_COUNT sent, nothing asked for yet
    SENDING = "sending"  # answering requests; the final ACK closes it
    DONE = "done"
    FAILED = "failed"


class DownloadState(enum.Enum):
    IDLE = "idle"
    WAIT_COUNT = "wait_count"  # MISSION_REQUEST_LIST sent
    REQUESTING = "requesting"  # one MISSION_REQUEST_INT outstanding at a time
    DONE = "done"
    FAILED = "failed"


class ClearState(enum.Enum):
    IDLE = "idle"
    WAIT_ACK = "wait_ack"
    DONE = "done"
    FAILED = "failed"


class _Transfer:
    """What the three machines share: addressing, filtering, timer, counters."""

    #: the mission types this machine transfers, and how an error names them
    _TYPES: frozenset[int] = _PLAN_TYPES
    _TYPES_NAMED = "mission, fence or rally"

    def __init__(
        self,
        *,
        target_system: int,
        target_component: int,
        mission_type: int,
        settings: TransferSettings,
        profile: MissionProfile,
        gcs_system: int | None,
        gcs_component: int | None,
    ) -> None:
        try:  # (an upload packs its items as they are asked for: a bad id must fail here, not mid-transfer)
            target_system, target_component = operator.index(target_system), operator.index(target_component)
        except TypeError:
            raise ValueError("target_system and target_component must be integers") from None
        if not 1 <= target_system <= 255:
            raise ValueError("target_system must be 1..255")
        if not 0 <= target_component <= 255:
            raise ValueError("target_component must be 0..255")
        if mission_type not in self._TYPES:
            raise ValueError(f"mission_type {mission_type} is not {self._TYPES_NAMED}")
        self.target_system = target_system
        # 0: any component of the system answers (MAV_COMP_ID_ALL).
        self.target_component = target_component
        self.mission_type = mission_type
        self.settings = settings
        self.profile = profile
        self._gcs_system = gcs_system
        self._gcs_component = gcs_component
        self._deadline: float | None = None
        # Resends at the current stage; refilled by progress.
        self._attempts = 0
        self.error: MissionError | None = None
        # Counters, for the link report and the tests.
        self.retries = 0  # messages resent because a timer ran out
        self.duplicates = 0  # repeated messages from the vehicle (answered or dropped)
        self.ignored = 0  # not for this transfer (other source, plan type, stale)

    def _accepts(self, msg: Msg) -> bool:
        """Is ``msg`` from our vehicle, about our plan type, and for us?

        Several vehicles (and several SITLs on sysid 1) share a link, and
        mission, fence and rally are separate plans ("Mission Types": "must
        be stored and handled separately"), so everything else is ignored.
        """
        hdr = msg._header
        return self._accepts_fields(hdr.srcSystem, hdr.srcComponent, msg.mission_type, msg.target_system,
                                    msg.target_component)

    def _accepts_fields(self, src_system: int, src_component: int, mission_type: int, target_system: int,
                        target_component: int) -> bool:
        if src_system != self.target_system:
            return False
        if self.target_component and src_component != self.target_component:
            return False
        if mission_type != self.mission_type:
            return False
        gcs = self._gcs_system
        if gcs is not None and target_system != gcs and target_system != 0:
            return False
        gcs = self._gcs_component
        if gcs is not None and target_component != gcs and target_component != 0:
            return False
        return True

    def next_deadline(self) -> float | None:
        """When ``poll`` next has something to do; None once finished."""
        return self._deadline

    def _ack(self, result: int) -> Msg:
        return mission_ack(self.target_system, self.target_component, result, self.mission_type)


class MissionUpload(_Transfer):
    """Write a plan to the vehicle (dev guide, "Upload a Mission to the Vehicle").

    The vehicle drives the transfer: it asks for each item with
    MISSION_REQUEST_INT -- or, ArduPilot, the deprecated MISSION_REQUEST --
    and we answer both with MISSION_ITEM_INT ("Deprecated Types": "If
    MISSION_REQUEST is received the system should instead respond with
    MISSION_ITEM_INT"). Repeated and out-of-order requests are answered
    again: they mean our item was lost ("Out-of-sequence messages ... are
    recoverable, and are not treated as errors").

    Every item is built and struct-packed once, when first needed: the
    MISSION_COUNT goes out at once (packing 500 items first held it back
    0.8 ms), and `prepare` packs the item the vehicle will ask for next
    while it is busy with the last one (the fleet calls it after each
    answer on the express lane; with a tlog, required signing or a stream
    link each item is packed when its request comes, ~1.6 us). A request
    then costs a list index and the framing.
    """

    def __init__(
        self,
        items: Sequence[MissionItemInt],
        *,
        target_system: int,
        target_component: int = 1,
        mission_type: int = MISSION,
        settings: TransferSettings = TransferSettings(),
        profile: MissionProfile = GENERIC_PROFILE,
        home: MissionItemInt | None = None,
        gcs_system: int | None = None,
        gcs_component: int | None = None,
    ) -> None:
        super().__init__(
            target_system=target_system,
            target_component=target_component,
            mission_type=mission_type,
            settings=settings,
            profile=profile,
            gcs_system=gcs_system,
            gcs_component=gcs_component,
        )
        wire = self._wire_items(tuple(items), home)
        if len(wire) > 0xFFFF:
            raise ValueError("more items than MISSION_COUNT.count (uint16) can announce")
        #: The items as they go on the wire (with the placeholder home, if any).
        self.items: tuple[MissionItemInt, ...] = wire
        self.count = len(wire)
        self._frames: list[Msg | None] = [None] * self.count
        self._count_msg = mission_count(target_system, target_component, self.count, mission_type)
        self.state = UploadState.IDLE
        self.result: UploadDone | None = None
        # Highest seq the vehicle has asked for: it holds every item below.
        self._highest = -1
        self.tolerated_nacks = 0

    def _wire_items(self, items: tuple[MissionItemInt, ...], home: MissionItemInt | None) -> tuple[MissionItemInt, ...]:
        first = 0
        if self.profile.home_applies(self.mission_type) and items and items[0].seq == 1:
            placeholder = home if home is not None else home_placeholder(self.mission_type)
            if placeholder.seq != 0 or placeholder.mission_type != self.mission_type:
                raise ValueError("the home item must be seq 0 of the same mission_type")
            items = (placeholder, *items)
        elif home is not None:
            raise ValueError("home is only used with a home_item0 profile and items numbered from 1")
        for i, item in enumerate(items):
            if item.seq != first + i:
                hint = " (seq 0 is home with this profile: number from 1 or supply item 0)" if self.profile.home_applies(self.mission_type) else ""
                raise ValueError(f"items must be numbered consecutively from 0: item {i} has seq {item.seq}{hint}")
            if item.mission_type != self.mission_type:
                raise ValueError(f"item {item.seq} has mission_type {item.mission_type}, the upload is {self.mission_type}")
        return items

    @property
    def finished(self) -> bool:
        return self.state is UploadState.DONE or self.state is UploadState.FAILED

    @property
    def progress(self) -> tuple[int, int]:
        """(items the vehicle holds, items to send)."""
        if self.state is UploadState.DONE:
            return (self.count, self.count)
        return (max(self._highest, 0), self.count)

    def start(self, now: float) -> list[Msg]:
        if self.state is not UploadState.IDLE:
            raise UsageError(f"start() in state {self.state.name}")
        self.state = UploadState.WAIT_REQUEST
        self._deadline = now + self.settings.timeout_s
        # count = 0 is a valid upload: it clears the plan ("Uploading an
        # empty mission ... has the same effect as clearing the mission").
        return [self._count_msg]

    def receive(self, msg: Msg, now: float) -> list[Msg]:
        msg_id = msg.get_msgId()
        if msg_id != _ID_REQUEST_INT and msg_id != _ID_REQUEST and msg_id != _ID_ACK:
            return []
        if self.state is not UploadState.SENDING and self.state is not UploadState.WAIT_REQUEST:
            return []
        if not self._accepts(msg):
            self.ignored += 1
            return []
        if msg_id == _ID_ACK:
            return self._on_ack(msg)
        return self._on_request(msg.seq, now)

    def receive_request(self, seq: int, src_system: int, src_component: int, target_system: int,
                        target_component: int, mission_type: int, now: float) -> list[Msg]:
        """`receive` of a MISSION_REQUEST or MISSION_REQUEST_INT given as its fields.

        The same rules, without a message object: the link's express lane
        (`gcs.link.router.Router.express`) hands over the fields of a
        request it has checked (CRC, source) straight from the frame, so
        that answering an item costs as little as the framing. Both message
        ids mean the same here ("Deprecated Types").
        """
        if self.state is not UploadState.SENDING and self.state is not UploadState.WAIT_REQUEST:
            return []
        if not self._accepts_fields(src_system, src_component, mission_type, target_system, target_component):
            self.ignored += 1
            return []
        return self._on_request(seq, now)

    def _on_request(self, seq: int, now: float) -> list[Msg]:
        if not 0 <= seq < self.count:
            return self._fail(MissionProtocolError(f"vehicle requested item {seq} of a {self.count}-item upload"), cancel=True)
        self.state = UploadState.SENDING
        if seq > self._highest:
            self._highest = seq
            self._attempts = 0
        else:
            # Our item was lost (or the request duplicated): answer again.
            self.duplicates += 1
        self._deadline = now + self.settings.timeout_s
        return [self._frame(seq)]

    def _frame(self, seq: int) -> Msg:
        msg = self._frames[seq]
        if msg is None:
            msg = self._frames[seq] = self.items[seq].to_msg(self.target_system, self.target_component)
        return msg

    def prepare(self, seq: int) -> None:
        """Pack item ``seq`` ahead of its request (no-op past the end or when packed already)."""
        if 0 <= seq < self.count:
            self._frame(seq)

    def _on_ack(self, msg: Msg) -> list[Msg]:
        code = msg.type
        if code == _ACCEPTED:
            if self.count == 0 or self._highest == self.count - 1:
                self.state = UploadState.DONE
                self.result = UploadDone(self.count, opaque_id_of(msg), self.mission_type)
                self._deadline = None
                return []
            # The vehicle cannot accept a plan it has not asked all items
            # of: this is a late copy of an earlier transfer's ACK.
            self.ignored += 1
            return []
        if code == _INVALID_SEQUENCE and self.state is UploadState.SENDING and self.profile.ardupilot_invalid_sequence_is_not_fatal:
            # ArduPilot (MissionItemProtocol::handle_mission_item) NACKs an
            # item it did not expect and keeps receiving; its own timer
            # re-requests the expected item, so there is nothing to send.
            self.tolerated_nacks += 1
            return []
        # "An error can be signaled in response to any request ... This must
        # cancel the operation": the vehicle is idle again, nothing to send.
        return self._fail(MissionNack(code, mission_result_name(code)), cancel=False)

    def poll(self, now: float) -> list[Msg]:
        deadline = self._deadline
        if deadline is None or now < deadline:
            return []
        if self._attempts >= self.settings.retries:
            return self._fail(MissionTimeout(self._stage(), self._attempts), cancel=True)
        self._attempts += 1
        self.retries += 1
        self._deadline = now + self.settings.timeout_s
        if self.state is UploadState.WAIT_REQUEST:
            return [self._count_msg]
        # The vehicle has gone quiet after our last item: it was lost, or
        # the request or ACK that followed it was. Resending the item makes
        # the vehicle re-request or (PX4, after the last one) re-ACK.
        return [self._frame(self._highest)]

    def _stage(self) -> str:
        if self.count == 0 or self._highest == self.count - 1:
            return "ack"
        return "count" if self._highest < 0 else "item"

    def cancel(self, now: float) -> list[Msg]:
        """Give up ("Canceling Operations": answer with MISSION_ACK
        OPERATION_CANCELLED). ArduPilot ignores it and times out on its own."""
        if self.state is not UploadState.SENDING and self.state is not UploadState.WAIT_REQUEST:
            return []
        return self._fail(MissionCancelled(), cancel=True)

    def _fail(self, error: MissionError, *, cancel: bool) -> list[Msg]:
        self.state = UploadState.FAILED
        self.error = error
        self._deadline = None
        return [self._ack(_CANCELLED)] if cancel else []


class MissionDownload(_Transfer):
    """Read a plan from the vehicle (dev guide, "Download a Mission from the Vehicle").

    We drive it: MISSION_REQUEST_LIST, then after MISSION_COUNT one
    MISSION_REQUEST_INT per item in order, each retried on the 250 ms item
    timer, then our MISSION_ACK(ACCEPTED) closes the transfer.
    """

    def __init__(
        self,
        *,
        target_system: int,
        target_component: int = 1,
        mission_type: int = MISSION,
        settings: TransferSettings = TransferSettings(),
        profile: MissionProfile = GENERIC_PROFILE,
        gcs_system: int | None = None,
        gcs_component: int | None = None,
    ) -> None:
        super().__init__(
            target_system=target_system,
            target_component=target_component,
            mission_type=mission_type,
            settings=settings,
            profile=profile,
            gcs_system=gcs_system,
            gcs_component=gcs_component,
        )
        self.state = DownloadState.IDLE
        self.result: DownloadDone | None = None
        self.count: int | None = None
        self.opaque_id = 0
        self._items: list[MissionItemInt] = []
        self.out_of_sequence = 0

    @property
    def finished(self) -> bool:
        return self.state is DownloadState.DONE or self.state is DownloadState.FAILED

    @property
    def progress(self) -> tuple[int, int]:
        """(items received, items announced; 0 before MISSION_COUNT)."""
        return (len(self._items), self.count or 0)

    def start(self, now: float) -> list[Msg]:
        if self.state is not DownloadState.IDLE:
            raise UsageError(f"start() in state {self.state.name}")
        self.state = DownloadState.WAIT_COUNT
        self._deadline = now + self.settings.timeout_s
        return [self._request_list()]

    def _request_list(self) -> Msg:
        return mavlink.MAVLink_mission_request_list_message(self.target_system, self.target_component, self.mission_type)

    def _request(self, seq: int, now: float) -> Msg:
        self._deadline = now + self.settings.item_timeout_s
        return mavlink.MAVLink_mission_request_int_message(self.target_system, self.target_component, seq, self.mission_type)

    def receive(self, msg: Msg, now: float) -> list[Msg]:
        msg_id = msg.get_msgId()
        if msg_id != _ID_ITEM_INT and msg_id != _ID_COUNT and msg_id != _ID_ACK and msg_id != _ID_ITEM:
            return []
        if self.state is not DownloadState.REQUESTING and self.state is not DownloadState.WAIT_COUNT:
            return []
        if not self._accepts(msg):
            self.ignored += 1
            return []
        if msg_id == _ID_ITEM_INT or msg_id == _ID_ITEM:
            return self._on_item(msg, now)
        if msg_id == _ID_COUNT:
            return self._on_count(msg, now)
        code = msg.type
        if code == _ACCEPTED:
            # Nothing in a download is acknowledged by the vehicle: a late
            # copy of an earlier upload's ACK.
            self.ignored += 1
            return []
        # e.g. DENIED while another GCS uploads, or OPERATION_CANCELLED.
        return self._fail(MissionNack(code, mission_result_name(code)), cancel=False)

    def _on_count(self, msg: Msg, now: float) -> list[Msg]:
        count, opaque_id = msg.count, opaque_id_of(msg)
        if self.state is DownloadState.REQUESTING:
            if count == self.count and opaque_id == self.opaque_id:
                # Our MISSION_REQUEST_LIST was resent and both were answered.
                self.duplicates += 1
                return []
            return self._fail(MissionProtocolError(f"MISSION_COUNT changed from {self.count} to {count} during the download"), cancel=True)
        self.count = count
        # "The GCS should store the value of the ID" (Detecting Mission/Plan Changes).
        self.opaque_id = opaque_id
        if count == 0:
            return self._finish()
        self.state = DownloadState.REQUESTING
        self._attempts = 0
        return [self._request(0, now)]

    def _on_item(self, msg: Msg, now: float) -> list[Msg]:
        if self.state is not DownloadState.REQUESTING:
            self.ignored += 1
            return []
        seq = msg.seq
        expected = len(self._items)
        if seq != expected:
            if seq < expected:
                # Our request was answered twice (resent, or duplicated on
                # the link). Dropped without a new request: answering every
                # duplicate would multiply traffic on a duplicating link.
                self.duplicates += 1
                return []
            # "If an item is received out-of-sequence the expected item
            # should be re-requested by the GCS (the out-of-sequence item is
            # dropped)." Charged to the retry budget so a vehicle that keeps
            # doing it cannot keep us forever.
            self.out_of_sequence += 1
            return self._retry(now)
        try:
            item = MissionItemInt.from_msg(msg)
        except ValueError as err:
            return self._fail(MissionProtocolError(f"item {seq}: {err}"), cancel=True)
        self._items.append(item)
        self._attempts = 0
        if expected + 1 == self.count:
            return self._finish()
        return [self._request(expected + 1, now)]

    def _finish(self) -> list[Msg]:
        items = tuple(self._items)
        home = None
        if items and self.profile.home_applies(self.mission_type):
            home, items = items[0], items[1:]
        self.state = DownloadState.DONE
        self.result = DownloadDone(items, self.opaque_id, self.mission_type, home)
        self._deadline = None
        # "On successful completion, the message must contain type of
        # MAV_MISSION_ACCEPTED; this is sent by the system that is receiving
        # ... the data (e.g. ... the GCS for mission download)". Sent once:
        # if it is lost, the vehicle's download session simply times out.
        return [self._ack(_ACCEPTED)]

    def poll(self, now: float) -> list[Msg]:
        deadline = self._deadline
        if deadline is None or now < deadline:
            return []
        return self._retry(now)

    def _retry(self, now: float) -> list[Msg]:
        if self._attempts >= self.settings.retries:
            if self.state is DownloadState.WAIT_COUNT:
                # The vehicle never started: nothing to cancel on its side.
                return self._fail(MissionTimeout("count", self._attempts), cancel=False)
            return self._fail(MissionTimeout("item", self._attempts, len(self._items)), cancel=True)
        self._attempts += 1
        self.retries += 1
        if self.state is DownloadState.WAIT_COUNT:
            self._deadline = now + self.settings.timeout_s
            return [self._request_list()]
        return [self._request(len(self._items), now)]

    def cancel(self, now: float) -> list[Msg]:
        """Give up; the vehicle is told with OPERATION_CANCELLED ("Canceling Operations")."""
        if self.state is DownloadState.WAIT_COUNT:
            return self._fail(MissionCancelled(), cancel=False)
        if self.state is DownloadState.REQUESTING:
            return self._fail(MissionCancelled(), cancel=True)
        return []

    def _fail(self, error: MissionError, *, cancel: bool) -> list[Msg]:
        self.state = DownloadState.FAILED
        self.error = error
        self._deadline = None
        return [self._ack(_CANCELLED)] if cancel else []


class MissionClear(_Transfer):
    """Delete a plan (dev guide, "Clear Missions"): MISSION_CLEAR_ALL, resent
    on the default timeout, until the vehicle's MISSION_ACK.

    ``mission_type`` may be MAV_MISSION_TYPE_ALL (255) to clear all three;
    the vehicle answers with the same type. (Uploading an empty plan does
    the same for one type and also works on ArduPilot in AUTO, where
    MISSION_CLEAR_ALL is refused.)
    """

    _TYPES = _PLAN_TYPES | {_ALL}
    _TYPES_NAMED = "mission, fence, rally or all"

    def __init__(
        self,
        *,
        target_system: int,
        target_component: int = 1,
        mission_type: int = MISSION,
        settings: TransferSettings = TransferSettings(),
        profile: MissionProfile = GENERIC_PROFILE,
        gcs_system: int | None = None,
        gcs_component: int | None = None,
    ) -> None:
        super().__init__(
            target_system=target_system,
            target_component=target_component,
            mission_type=mission_type,
            settings=settings,
            profile=profile,
            gcs_system=gcs_system,
            gcs_component=gcs_component,
        )
        self.state = ClearState.IDLE
        self.result: ClearDone | None = None

    @property
    def finished(self) -> bool:
        return self.state is ClearState.DONE or self.state is ClearState.FAILED

    @property
    def progress(self) -> tuple[int, int]:
        return (1, 1) if self.state is ClearState.DONE else (0, 1)

    def _clear_all(self) -> Msg:
        return mavlink.MAVLink_mission_clear_all_message(self.target_system, self.target_component, self.mission_type)

    def start(self, now: float) -> list[Msg]:
        if self.state is not ClearState.IDLE:
            raise UsageError(f"start() in state {self.state.name}")
        self.state = ClearState.WAIT_ACK
        self._deadline = now + self.settings.timeout_s
        return [self._clear_all()]

    def receive(self, msg: Msg, now: float) -> list[Msg]:
        if msg.get_msgId() != _ID_ACK or self.state is not ClearState.WAIT_ACK:
            return []
        if not self._accepts(msg):
            self.ignored += 1
            return []
        self._deadline = None
        if msg.type == _ACCEPTED:
            self.state = ClearState.DONE
            self.result = ClearDone(self.mission_type)
        else:
            # e.g. ArduPilot refuses while the mission runs; "The GCS record
            # of the mission (if any) should be retained".
            self.state = ClearState.FAILED
            self.error = MissionNack(msg.type, mission_result_name(msg.type))
        return []

    def poll(self, now: float) -> list[Msg]:
        deadline = self._deadline
        if deadline is None or now < deadline:
            return []
        if self._attempts >= self.settings.retries:
            self.state = ClearState.FAILED
            self.error = MissionTimeout("ack", self._attempts)
            self._deadline = None
            return []
        self._attempts += 1
        self.retries += 1
        self._deadline = now + self.settings.timeout_s
        return [self._clear_all()]

    def cancel(self, now: float) -> list[Msg]:
        """Stop waiting. Nothing is sent: the clear may already have happened."""
        if self.state is ClearState.WAIT_ACK:
            self.state = ClearState.FAILED
            self.error = MissionCancelled()
            self._deadline = None
        return []
