"""gcs.protocol.mission driven without sockets or sleeping.

Every message crosses a real wire: packed by a pymavlink ``MAVLink``
encoder on one side and parsed back by another on the other side, so field
orders and the MAVLink 2 extensions (opaque_id, mission_type) are the real
ones. Time is simulated: the driver jumps from deadline to deadline.

Three kinds of peer:
* scripted exchanges, message by message (NACKs, edge cases);
* `ToyVehicle`, a few dozen lines of vehicle written here, behind a seeded
  `LossyChannel` (loss, duplication, reordering, delay);
* the simulator's own, independently written vehicle side,
  ``sitl_stub.mission_server.MissionServer``, in both flavours, behind
  ``sitl_stub.faults.FaultyChannel`` -- the cross-check.
"""

from __future__ import annotations

import ast
import heapq
import random
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from gcs.protocol.dialect import MissionAck, MissionCount, MissionCurrent, PrepackedMissionItemInt, mavlink, mission_ack, mission_count
from gcs.protocol.errors import UsageError
from gcs.protocol.mission import (
    ARDUPILOT_PROFILE,
    FENCE,
    PX4_PROFILE,
    GENERIC_PROFILE,
    MISSION,
    RALLY,
    ClearState,
    DownloadState,
    MissionCancelled,
    MissionClear,
    MissionDownload,
    MissionItemInt,
    MissionNack,
    MissionProfile,
    MissionProtocolError,
    MissionTimeout,
    MissionUpload,
    TransferSettings,
    UploadState,
    home_placeholder,
)

VEHICLE = (1, 1)
GCS = (255, 190)
HOME = (-353632620, 1491652300, 584.0)
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
NACK_CODES = [code for code in mavlink.enums["MAV_MISSION_RESULT"] if 0 < code < mavlink.MAV_MISSION_RESULT_ENUM_END]
# For 30 % loss each way a round trip succeeds 49 % of the time: with the
# dev guide's 5 retries an item request fails outright with p = 0.51**6 =
# 1.8 %, so a 500-item download would almost never finish. 20 retries put
# that at 7e-7 per item (the simulator uses 20 on its side for the same reason).
LOSSY = TransferSettings(retries=20)


# ------------------------------------------------------------------ items


def plan(n: int, *, first: int = 0, mission_type: int = MISSION) -> list[MissionItemInt]:
    """Waypoints with float params, a speed change and a jump mixed in."""
    items = []
    for seq in range(first, first + n):
        if mission_type == FENCE:
            items.append(MissionItemInt(seq, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                                        0, 1, float(n), 0.0, 0.0, 0.0, 473970000 + 100 * seq, 85450000 - 50 * seq, 0.0, FENCE))
        elif mission_type == RALLY:
            items.append(MissionItemInt(seq, REL, mavlink.MAV_CMD_NAV_RALLY_POINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                                        473980000 + seq, 85460000, 20.0 + seq, RALLY))
        elif seq % 50 == 7:
            items.append(MissionItemInt(seq, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 1,
                                        1.0, 12.5, -1.0, 0.0, 0, 0, 0.0))
        elif seq % 50 == 9:
            items.append(MissionItemInt(seq, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_JUMP, 0, 1,
                                        float(first + 2), 3.0, 0.0, 0.0, 0, 0, 0.0))
        else:
            items.append(MissionItemInt(seq, REL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.1 * seq, 2.0, 0.0, 0.3,
                                        473977419 + 37 * seq, 85455938 - 11 * seq, 30.0 + 0.1 * seq))
    return items


# -------------------------------------------------------------- the wire


class LossyChannel:
    """One direction of a link: seeded loss, duplication, reordering, delay.

    Each frame is dropped with ``loss``; survivors are delivered after
    ``latency`` plus up to ``jitter`` (frames overtake each other when the
    jitter exceeds their spacing), a ``reorder`` share of them a further
    ``reorder_delay`` late (overtaken by the frames sent just after), and a
    ``dup`` share twice, the copy with its own delay.
    """

    def __init__(self, seed: int, *, loss: float = 0.0, dup: float = 0.0, reorder: float = 0.0,
                 latency: float = 0.002, jitter: float = 0.0, reorder_delay: float = 0.02) -> None:
        self.rng = random.Random(seed)
        self.loss, self.dup, self.reorder = loss, dup, reorder
        self.latency, self.jitter, self.reorder_delay = latency, jitter, reorder_delay
        self._heap: list[tuple[float, int, bytes]] = []
        self._n = 0
        self.sent = self.lost = self.duplicated = self.reordered = 0

    def submit(self, frame: bytes, now: float) -> None:
        self.sent += 1
        rng = self.rng
        draws = [rng.random() for _ in range(6)]  # fixed draws per frame: a seed means the same faults
        if draws[0] < self.loss:
            self.lost += 1
            return
        copies = [draws[2]]
        if draws[1] < self.dup:
            self.duplicated += 1
            copies.append(draws[3])
        for u in copies:
            t = now + self.latency + u * self.jitter
            if draws[4] < self.reorder:
                self.reordered += 1
                t += self.reorder_delay
            heapq.heappush(self._heap, (t, self._n, frame))
            self._n += 1

    def due(self, now: float) -> list[bytes]:
        out = []
        while self._heap and self._heap[0][0] <= now:
            out.append(heapq.heappop(self._heap)[2])
        return out

    def next_deadline(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    @property
    def pending(self) -> int:
        return len(self._heap)


class Endpoint:
    """A MAVLink encoder and decoder with one side's ids."""

    def __init__(self, ids: tuple[int, int]) -> None:
        self.tx = mavlink.MAVLink(None, *ids)
        self.rx = mavlink.MAVLink(None, *ids)

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        return msg.pack(self.tx)

    def parse(self, frame: bytes) -> list[mavlink.MAVLink_message]:
        return self.rx.parse_buffer(frame) or []


def over_wire(msg: mavlink.MAVLink_message, src: tuple[int, int] = VEHICLE) -> mavlink.MAVLink_message:
    """``msg`` as the other side decodes it, sent by ``src``."""
    (got,) = Endpoint(GCS if src != GCS else VEHICLE).parse(Endpoint(src).pack(msg))
    return got


class Link:
    """A GCS machine and a vehicle joined by two channels, in simulated time."""

    def __init__(self, vehicle, up=None, down=None) -> None:
        self.vehicle = vehicle
        self.up = up if up is not None else LossyChannel(0)
        self.down = down if down is not None else LossyChannel(1)
        self.gcs_end = Endpoint(GCS)
        self.vehicle_end = Endpoint(VEHICLE)
        self.now = 0.0
        self.to_vehicle: list[mavlink.MAVLink_message] = []  # as the vehicle decoded them
        self.to_gcs: list[mavlink.MAVLink_message] = []
        self.from_gcs: list[mavlink.MAVLink_message] = []  # as the GCS machine produced them
        self.inject_up: Callable[[mavlink.MAVLink_message, float], list[mavlink.MAVLink_message]] | None = None

    def _up(self, msgs, now) -> None:
        for msg in msgs:
            self.from_gcs.append(msg)
            self.up.submit(self.gcs_end.pack(msg), now)
            if self.inject_up is not None:
                for extra in self.inject_up(msg, now):
                    self.up.submit(self.gcs_end.pack(extra), now)

    def _down(self, msgs, now) -> None:
        for msg in msgs:
            self.down.submit(self.vehicle_end.pack(msg), now)

    def run(self, machine, *, limit: float = 2000.0, settle: bool = False):
        now = self.now
        self._up(machine.start(now), now)
        while True:
            for frame in self.up.due(now):
                for msg in self.vehicle_end.parse(frame):
                    self.to_vehicle.append(msg)
                    self._down(self.vehicle.handle(msg, now), now)
            for frame in self.down.due(now):
                for msg in self.gcs_end.parse(frame):
                    self.to_gcs.append(msg)
                    self._up(machine.receive(msg, now), now)
            self._up(machine.poll(now), now)
            self._down(self.vehicle.poll(now), now)
            if machine.finished and not self.up.pending and not self.down.pending:
                if not settle or self.vehicle.next_deadline() is None:
                    break
            deadlines = [d for d in (machine.next_deadline(), self.vehicle.next_deadline(),
                                     self.up.next_deadline(), self.down.next_deadline()) if d is not None]
            assert deadlines, f"deadlock in {machine.state}"
            now = max(now, min(deadlines))
            assert now < limit, f"no end by t={now}: {machine.state} {machine.progress}"
        self.now = now
        return machine


# --------------------------------------------------------- a toy vehicle


class ToyVehicle:
    """A small vehicle side written for these tests (not the simulator's).

    Upload: requests each item in order, re-requests on a 250 ms timer
    (``retries`` times, then OPERATION_CANCELLED), re-ACKs a repeated last
    item, and with ``nack_out_of_order`` NACKs an unexpected item with
    INVALID_SEQUENCE and carries on (ArduPilot). ``legacy`` asks with
    MISSION_REQUEST. Download: answers every request. ``home``: item 0 reads
    back as home. The plan id is the crc32 of the items.
    """

    def __init__(self, *, legacy: bool = False, nack_out_of_order: bool = False, home: bool = False,
                 retries: int = 40, nack: dict[str, int] | None = None) -> None:
        self.legacy, self.nack_out_of_order, self.home = legacy, nack_out_of_order, home
        self.retries = retries
        self.nack = nack or {}
        self.plans: dict[int, list[MissionItemInt]] = {MISSION: [], FENCE: [], RALLY: []}
        self.ids: dict[int, int] = {MISSION: 0, FENCE: 0, RALLY: 0}
        self.up: dict | None = None
        self.last_done: tuple[int, int, int] | None = None  # (type, count, id)
        self.requests = 0
        self.nacks_sent: list[int] = []

    def _ack(self, code: int, mt: int, opaque: int = 0):
        if code:
            self.nacks_sent.append(code)
        return mission_ack(*GCS, code, mt, opaque)

    def _request(self, now: float):
        up = self.up
        up["deadline"] = now + 0.25
        up["last"] = now
        self.requests += 1
        cls = mavlink.MAVLink_mission_request_message if self.legacy else mavlink.MAVLink_mission_request_int_message
        return cls(*GCS, up["expected"], up["type"])

    def handle(self, msg, now: float):
        kind = msg.get_type()
        mt = getattr(msg, "mission_type", 0)
        if kind == "MISSION_COUNT":
            if "count" in self.nack:
                return [self._ack(self.nack["count"], mt)]
            if self.up and self.up["expected"] == 0 and self.up["count"] == msg.count:
                return [self._request(now)]
            if msg.count == 0:
                self.plans[mt], self.ids[mt] = [], 0
                return [self._ack(0, mt)]
            self.up = {"type": mt, "count": msg.count, "expected": 0, "items": [], "retries": 0}
            return [self._request(now)]
        if kind == "MISSION_ITEM_INT":
            up = self.up
            if up is None:
                if self.last_done and self.last_done[:2] == (mt, msg.seq + 1):
                    return [self._ack(0, mt, self.last_done[2])]
                return [self._ack(mavlink.MAV_MISSION_ERROR, mt)]
            if msg.seq != up["expected"]:
                if msg.seq > up["expected"] and self.nack_out_of_order:
                    return [self._ack(mavlink.MAV_MISSION_INVALID_SEQUENCE, mt)]
                if now - up["last"] >= 0.1:
                    return [self._request(now)]
                return []
            if self.nack.get("item") is not None and msg.seq == self.nack.get("at", 0):
                self.up = None
                return [self._ack(self.nack["item"], mt)]
            up["items"].append(MissionItemInt.from_msg(msg))
            up["expected"] += 1
            up["retries"] = 0
            if up["expected"] < up["count"]:
                return [self._request(now)]
            self.up = None
            self.plans[mt] = up["items"]
            self.ids[mt] = zlib.crc32(repr(up["items"]).encode()) or 1
            self.last_done = (mt, up["count"], self.ids[mt])
            return [self._ack(0, mt, self.ids[mt])]
        if kind == "MISSION_REQUEST_LIST":
            if "list" in self.nack:
                return [self._ack(self.nack["list"], mt)]
            return [mission_count(*GCS, len(self.plans[mt]), mt, self.ids[mt])]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self.plans[mt]
            if msg.seq >= len(items):
                return [self._ack(mavlink.MAV_MISSION_INVALID_SEQUENCE, mt)]
            item = items[msg.seq]
            if self.home and mt == MISSION and msg.seq == 0:
                item = MissionItemInt(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                      HOME[0], HOME[1], HOME[2], MISSION)
            return [item.to_msg(*GCS)]
        if kind == "MISSION_CLEAR_ALL":
            if "clear" in self.nack:
                return [self._ack(self.nack["clear"], mt)]
            for t in (MISSION, FENCE, RALLY) if mt == mavlink.MAV_MISSION_TYPE_ALL else (mt,):
                self.plans[t], self.ids[t] = [], 0
            return [self._ack(0, mt)]
        if kind == "MISSION_ACK" and self.up is not None:
            self.up = None  # cancelled by the GCS
        return []

    def poll(self, now: float):
        up = self.up
        if up is None or now < up["deadline"]:
            return []
        if up["retries"] >= self.retries:
            self.up = None
            return [self._ack(mavlink.MAV_MISSION_OPERATION_CANCELLED, up["type"])]
        up["retries"] += 1
        return [self._request(now)]

    def next_deadline(self):
        return self.up["deadline"] if self.up else None


def upload(items, **kw) -> MissionUpload:
    return MissionUpload(items, target_system=1, target_component=1, **kw)


def download(**kw) -> MissionDownload:
    return MissionDownload(target_system=1, target_component=1, **kw)


# ------------------------------------------------------------- dialect


def test_extension_fields_round_trip_and_stay_compatible() -> None:
    ack = over_wire(mission_ack(*GCS, 0, FENCE, 0xDEADBEEF))
    assert (ack.type, ack.mission_type, ack.opaque_id) == (0, FENCE, 0xDEADBEEF)
    count = over_wire(mission_count(*GCS, 501, RALLY, 77))
    assert (count.count, count.mission_type, count.opaque_id) == (501, RALLY, 77)
    cur = over_wire(MissionCurrent(5, 10, 2, 1, 11, 22, 33))
    assert (cur.seq, cur.total, cur.mission_id, cur.fence_id, cur.rally_points_id) == (5, 10, 11, 22, 33)
    # A peer without the extension: the base frame decodes with opaque_id 0.
    plain = over_wire(mavlink.MAVLink_mission_ack_message(*GCS, 0, MISSION))
    assert plain.opaque_id == 0
    # CRC_EXTRA is unchanged (extensions are not part of it) and the
    # extended frame differs from the base one only by the appended bytes.
    assert MissionAck.crc_extra == mavlink.MAVLink_mission_ack_message.crc_extra
    enc = mavlink.MAVLink(None, *VEHICLE)
    base = mavlink.MAVLink_mission_count_message(*GCS, 3, FENCE).pack(enc)
    ext = MissionCount(*GCS, 3, FENCE, 0x01020304)
    enc.seq = 0
    framed = ext.pack(enc)
    assert framed[10:10 + 5] == base[10:10 + 5] and framed[15:19] == (0x01020304).to_bytes(4, "little")


def test_dialect_matches_the_simulators_independent_one_byte_for_byte() -> None:
    from sitl_stub import mavlink_ext as theirs

    for ours, other, args in [
        (MissionAck, theirs.MissionAck, (255, 190, 13, 2, 123456789)),
        (MissionCount, theirs.MissionCount, (255, 190, 65535, 1, 4294967295)),
        (MissionCurrent, theirs.MissionCurrent, (17, 500, 3, 1, 1, 2, 3)),
    ]:
        a, b = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 1, 1)
        assert ours(*args).pack(a) == other(*args).pack(b)


def test_prepacked_item_packs_like_pymavlink_and_is_not_reencoded() -> None:
    item = plan(10)[3]
    a, b = mavlink.MAVLink(None, *GCS), mavlink.MAVLink(None, *GCS)
    pre = item.to_msg(*VEHICLE)
    reference = mavlink.MAVLink_mission_item_int_message(*VEHICLE, item.seq, item.frame, item.command, item.current,
                                                         item.autocontinue, item.param1, item.param2, item.param3,
                                                         item.param4, item.x, item.y, item.z, item.mission_type)
    assert pre.pack(a) == reference.pack(b)
    assert pre.pack(a) == reference.pack(b)  # next sequence number, same payload
    v1 = PrepackedMissionItemInt(*VEHICLE, 1, REL, 16, 0, 1, 0, 0, 0, 0, 1, 2, 3.0, FENCE).pack(a, force_mavlink1=True)
    assert v1[0] == 0xFE and v1[1] == 37  # MAVLink 1: no mission_type extension


def test_item_validation_and_float32_rounding() -> None:
    item = MissionItemInt(0, REL, 16, 0, 1, 0.1, 0, 0, 0, 1, 2, 10.1)
    assert item.param1 != 0.1 and item.param1 == pytest.approx(0.1)
    assert MissionItemInt.from_msg(over_wire(item.to_msg(*GCS))) == item
    with pytest.raises(ValueError):
        MissionItemInt(0, REL, 16, 0, 1, 0, 0, 0, 0, 2**31, 0, 0)
    with pytest.raises(ValueError):
        MissionItemInt(70000, REL, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(ValueError):
        MissionItemInt(0, REL, 16, 0, 1, 1e39, 0, 0, 0, 0, 0, 0)
    with pytest.raises(ValueError):
        MissionItemInt(0, REL, 16, 0, 1, 0, 0, 0, 0, 1.5, 0, 0)  # a float latitude is refused, not truncated
    # numpy integers (what a planner produces) are integers.
    assert MissionItemInt(np.int64(0), REL, 16, 0, 1, 0, 0, 0, 0, np.int32(5), 0, 0).x == 5
    # The deprecated float MISSION_ITEM is converted (degrees -> degE7).
    legacy = mavlink.MAVLink_mission_item_message(*GCS, 4, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1,
                                                  0, 0, 0, 0, 47.3977419, 8.5455938, 50.0)
    conv = MissionItemInt.from_msg(over_wire(legacy))
    # float32 degrees carry ~1e-6 deg: the reason MISSION_ITEM is deprecated.
    assert abs(conv.x - 473977419) < 50 and abs(conv.y - 85455938) < 50 and conv.z == 50.0


def test_protocol_layer_is_pure() -> None:
    """No sockets, no asyncio, no clock, no simulator in gcs/protocol/."""
    root = Path(__file__).resolve().parent.parent / "gcs" / "protocol"
    banned = {"socket", "asyncio", "time", "datetime", "selectors", "threading", "sitl_stub", "gcs.link", "gcs.fleet"}
    for path in root.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for name in names:
                assert not any(name == b or name.startswith(b + ".") for b in banned), f"{path.name} imports {name}"


# ------------------------------------------------------ scripted: upload


def test_upload_scripted_happy_path_answers_legacy_and_int_requests() -> None:
    items = plan(3)
    up = upload(items)
    (count,) = up.start(0.0)
    count = over_wire(count, GCS)
    assert (count.get_type(), count.count, count.mission_type, count.opaque_id) == ("MISSION_COUNT", 3, MISSION, 0)
    assert up.state is UploadState.WAIT_REQUEST
    r0 = over_wire(mavlink.MAVLink_mission_request_int_message(*GCS, 0, MISSION))
    (i0,) = up.receive(r0, 0.1)
    assert i0.get_type() == "MISSION_ITEM_INT" and i0.seq == 0
    # ArduPilot's MISSION_REQUEST (40) gets a MISSION_ITEM_INT too.
    r1 = over_wire(mavlink.MAVLink_mission_request_message(*GCS, 1, MISSION))
    (i1,) = up.receive(r1, 0.2)
    assert i1.get_type() == "MISSION_ITEM_INT" and i1.seq == 1
    # Repeated and out-of-order requests are answered again, not errors;
    # the very same pre-packed message object comes back (no re-encoding).
    (again,) = up.receive(r0, 0.25)
    assert again is i0 and up.duplicates == 1
    (i2,) = up.receive(over_wire(mavlink.MAVLink_mission_request_int_message(*GCS, 2, MISSION)), 0.3)
    assert up.progress == (2, 3) and up.state is UploadState.SENDING
    assert MissionItemInt.from_msg(over_wire(i2, GCS)) == items[2]
    assert up.receive(over_wire(mission_ack(*GCS, 0, MISSION, 4242)), 0.4) == []
    assert up.state is UploadState.DONE and up.result.count == 3 and up.result.opaque_id == 4242
    assert up.progress == (3, 3) and up.next_deadline() is None and up.error is None


def test_items_are_packed_when_first_needed_or_prepared_ahead() -> None:
    # The MISSION_COUNT does not wait for 500 items to be packed; each item is packed once, on its
    # first request or ahead of it (`prepare`, which the fleet calls after each answer).
    items = plan(5)
    up = upload(items)
    up.start(0.0)
    assert up._frames == [None] * 5
    up.prepare(0)
    up.prepare(0)  # packed already: the same object stays
    first = up._frames[0]
    assert first is not None and up._frames[1:] == [None] * 4
    up.prepare(5)  # past the end: nothing
    up.prepare(-1)
    (i0,) = up.receive_request(0, *VEHICLE, *GCS, MISSION, 0.1)
    assert i0 is first
    (i3,) = up.receive_request(3, *VEHICLE, *GCS, MISSION, 0.2)  # not prepared: packed on demand
    assert MissionItemInt.from_msg(over_wire(i3, GCS)) == items[3] and up._frames[3] is i3
    # A resend after silence is the same packed item.
    (again,) = up.poll(0.2 + up.settings.timeout_s + 1e-6)
    assert again is i3
    # Nothing is packed before the first request, so bad target ids must fail at construction.
    for bad in (1.5, "1", None):
        with pytest.raises(ValueError, match="integers"):
            MissionUpload(items, target_system=bad)  # type: ignore[arg-type]
    # A negative seq (only a direct caller can send one: the wire's is unsigned) is an error too.
    other = upload(items)
    other.start(0.0)
    other.receive_request(-1, *VEHICLE, *GCS, MISSION, 0.1)
    assert other.state is UploadState.FAILED and isinstance(other.error, MissionProtocolError)


def test_receive_request_from_fields_follows_the_same_rules_as_receive() -> None:
    # The fleet's express lane feeds requests as frame fields; every answer, counter
    # and state must be what the message path gives.
    script = [(0, VEHICLE, GCS, MISSION), (1, VEHICLE, GCS, MISSION), (0, VEHICLE, GCS, MISSION),  # a repeat
              (1, (2, 1), GCS, MISSION), (1, VEHICLE, GCS, FENCE), (1, VEHICLE, (254, 190), MISSION),  # not ours
              (2, VEHICLE, (0, 0), MISSION), (9, VEHICLE, GCS, MISSION)]  # broadcast target; beyond the count
    a = upload(plan(3), gcs_system=255, gcs_component=190)
    b = upload(plan(3), gcs_system=255, gcs_component=190)
    a.start(0.0)
    b.start(0.0)
    for k, (seq, src, dst, mt) in enumerate(script):
        msg = Endpoint(GCS).parse(Endpoint(src).pack(mavlink.MAVLink_mission_request_int_message(*dst, seq, mt)))[0]
        got_a = a.receive(msg, 0.1 * k)
        got_b = b.receive_request(seq, *src, *dst, mt, 0.1 * k)
        assert [(m.get_type(), getattr(m, "seq", None), getattr(m, "type", None)) for m in got_a] == \
            [(m.get_type(), getattr(m, "seq", None), getattr(m, "type", None)) for m in got_b]
        assert (a.state, a.duplicates, a.ignored, a.progress, a.next_deadline()) == \
            (b.state, b.duplicates, b.ignored, b.progress, b.next_deadline())
    assert isinstance(b.error, MissionProtocolError)


def test_upload_without_final_ack_fails_never_done() -> None:
    up = upload(plan(2))
    up.start(0.0)
    up.receive(over_wire(mavlink.MAVLink_mission_request_int_message(*GCS, 0, MISSION)), 0.0)
    up.receive(over_wire(mavlink.MAVLink_mission_request_int_message(*GCS, 1, MISSION)), 0.0)
    sent = []
    t = 0.0
    while not up.finished:
        t = up.next_deadline()
        sent += up.poll(t)
    # The last item is resent 5 times (1.5 s apart), then we cancel.
    assert [m.get_type() for m in sent] == ["MISSION_ITEM_INT"] * 5 + ["MISSION_ACK"]
    assert sent[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert t == pytest.approx(6 * 1.5)
    assert up.state is UploadState.FAILED and up.result is None
    assert isinstance(up.error, MissionTimeout) and (up.error.stage, up.error.retries) == ("ack", 5)


def test_upload_resends_count_when_unanswered() -> None:
    up = upload(plan(2), settings=TransferSettings(timeout_s=1.0, retries=2))
    up.start(0.0)
    assert up.poll(0.99) == []
    assert [m.get_type() for m in up.poll(1.0)] == ["MISSION_COUNT"]
    assert [m.get_type() for m in up.poll(2.0)] == ["MISSION_COUNT"]
    assert [m.type for m in up.poll(3.0)] == [mavlink.MAV_MISSION_OPERATION_CANCELLED]
    assert isinstance(up.error, MissionTimeout) and up.error.stage == "count" and up.retries == 2


def test_stale_accept_before_last_item_is_not_completion() -> None:
    up = upload(plan(3))
    up.start(0.0)
    up.receive(over_wire(mavlink.MAVLink_mission_request_int_message(*GCS, 0, MISSION)), 0.0)
    up.receive(over_wire(mission_ack(*GCS, 0, MISSION, 9)), 0.0)
    assert up.state is UploadState.SENDING and up.ignored == 1


@pytest.mark.parametrize("code", NACK_CODES)
@pytest.mark.parametrize("when", ["count", "mid"])
@pytest.mark.parametrize("profile", [GENERIC_PROFILE, ARDUPILOT_PROFILE], ids=["generic", "ardupilot"])
def test_upload_every_nack_ends_the_transfer(code: int, when: str, profile: MissionProfile) -> None:
    up = upload(plan(4, first=profile.first_seq(MISSION)), profile=profile)
    up.start(0.0)
    if when == "mid":
        up.receive(over_wire(mavlink.MAVLink_mission_request_int_message(*GCS, 0, MISSION)), 0.1)
        up.receive(over_wire(mavlink.MAVLink_mission_request_int_message(*GCS, 1, MISSION)), 0.2)
    out = up.receive(over_wire(mission_ack(*GCS, code, MISSION)), 0.3)
    if code == mavlink.MAV_MISSION_INVALID_SEQUENCE and when == "mid" and profile.ardupilot_invalid_sequence_is_not_fatal:
        # ArduPilot NACKs an unexpected item and carries on.
        assert out == [] and up.state is UploadState.SENDING and up.tolerated_nacks == 1
        (item,) = up.receive(over_wire(mavlink.MAVLink_mission_request_message(*GCS, 2, MISSION)), 0.4)
        assert item.seq == 2
        return
    assert out == []  # the vehicle ended it: nothing to send back
    assert up.state is UploadState.FAILED and up.result is None
    assert isinstance(up.error, MissionNack) and up.error.code == code
    assert up.error.name == mavlink.enums["MAV_MISSION_RESULT"][code].name
    assert up.poll(100.0) == [] and up.next_deadline() is None


def test_upload_filters_source_plan_type_and_addressee() -> None:
    up = upload(plan(2), gcs_system=255, gcs_component=190)
    up.start(0.0)
    other_vehicle = Endpoint((2, 1)).pack(mavlink.MAVLink_mission_request_int_message(*GCS, 0, MISSION))
    other_type = mavlink.MAVLink_mission_request_int_message(*GCS, 0, FENCE)
    other_gcs = mavlink.MAVLink_mission_request_int_message(254, 190, 0, MISSION)
    for msg in (Endpoint(GCS).parse(other_vehicle)[0], over_wire(other_type), over_wire(other_gcs)):
        assert up.receive(msg, 0.1) == []
    assert up.state is UploadState.WAIT_REQUEST and up.ignored == 3
    # A NACK for the fence does not end a mission upload.
    assert up.receive(over_wire(mission_ack(*GCS, mavlink.MAV_MISSION_DENIED, FENCE)), 0.2) == []
    assert up.state is UploadState.WAIT_REQUEST


def test_upload_request_beyond_count_is_a_protocol_error() -> None:
    up = upload(plan(2))
    up.start(0.0)
    out = up.receive(over_wire(mavlink.MAVLink_mission_request_int_message(*GCS, 2, MISSION)), 0.1)
    assert [m.type for m in out] == [mavlink.MAV_MISSION_OPERATION_CANCELLED]
    assert isinstance(up.error, MissionProtocolError)


def test_upload_cancel_and_misuse() -> None:
    up = upload(plan(2))
    # Before start() nothing is answered and nothing can be cancelled.
    assert up.receive(over_wire(mavlink.MAVLink_mission_request_int_message(*GCS, 0, MISSION)), 0.0) == []
    assert up.cancel(0.0) == []
    up.start(0.0)
    with pytest.raises(UsageError):
        up.start(0.5)
    (ack,) = up.cancel(1.0)
    assert ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED and isinstance(up.error, MissionCancelled)
    assert up.cancel(2.0) == []
    with pytest.raises(ValueError):
        upload([plan(3)[0], plan(3)[2]])  # a gap in seq
    with pytest.raises(ValueError):
        upload(plan(2, first=1))  # numbered from 1 without a home_item0 profile
    with pytest.raises(ValueError):
        upload(plan(2), mission_type=FENCE)  # mission items in a fence upload


def test_empty_upload_is_a_clear_and_needs_its_ack() -> None:
    up = upload([])
    (count,) = up.start(0.0)
    assert count.count == 0
    up.receive(over_wire(mission_ack(*GCS, 0, MISSION, 0)), 0.1)
    assert up.state is UploadState.DONE and up.result.count == 0


def test_ardupilot_home_item0_placeholder_is_explicit() -> None:
    items = plan(3, first=1)
    up = upload(items, profile=ARDUPILOT_PROFILE)
    assert up.count == 4 and up.items[0] == home_placeholder() and up.items[1:] == tuple(items)
    own_home = MissionItemInt(0, mavlink.MAV_FRAME_GLOBAL, 16, 0, 1, 0, 0, 0, 0, HOME[0], HOME[1], HOME[2])
    assert upload(items, profile=ARDUPILOT_PROFILE, home=own_home).items[0] == own_home
    # Items numbered from 0 under the profile: the caller's item 0 goes as is.
    assert upload([own_home, *items], profile=ARDUPILOT_PROFILE).items[0] == own_home
    # Fence and rally have no home slot.
    fence = plan(3, mission_type=FENCE)
    assert upload(fence, mission_type=FENCE, profile=ARDUPILOT_PROFILE).count == 3
    assert ARDUPILOT_PROFILE.first_seq(MISSION) == 1 and ARDUPILOT_PROFILE.first_seq(FENCE) == 0


# ---------------------------------------------------- scripted: download


def test_download_scripted_with_retries_and_duplicates() -> None:
    items = plan(3)
    dl = download()
    (req_list,) = dl.start(0.0)
    assert req_list.get_type() == "MISSION_REQUEST_LIST"
    (r0,) = dl.receive(over_wire(mission_count(*GCS, 3, MISSION, 99)), 0.1)
    assert r0.get_type() == "MISSION_REQUEST_INT" and r0.seq == 0 and dl.opaque_id == 99
    assert dl.next_deadline() == pytest.approx(0.35)  # the 250 ms item timeout
    (r0b,) = dl.poll(0.35)
    assert r0b.seq == 0 and dl.retries == 1
    (r1,) = dl.receive(over_wire(items[0].to_msg(*GCS)), 0.4)
    assert r1.seq == 1
    assert dl.receive(over_wire(items[0].to_msg(*GCS)), 0.41) == []  # the answer to the resend
    assert dl.duplicates == 1
    # An item ahead of the expected one is dropped and the expected one re-requested.
    (again,) = dl.receive(over_wire(items[2].to_msg(*GCS)), 0.42)
    assert again.seq == 1 and dl.out_of_sequence == 1
    # A repeated MISSION_COUNT (our REQUEST_LIST answered twice) is ignored.
    assert dl.receive(over_wire(mission_count(*GCS, 3, MISSION, 99)), 0.43) == []
    (r2,) = dl.receive(over_wire(items[1].to_msg(*GCS)), 0.5)
    (ack,) = dl.receive(over_wire(items[2].to_msg(*GCS)), 0.6)
    assert (ack.get_type(), ack.type, ack.mission_type) == ("MISSION_ACK", 0, MISSION)
    assert dl.state is DownloadState.DONE and dl.result.items == tuple(items) and dl.result.opaque_id == 99
    assert dl.result.home is None and dl.progress == (3, 3)


def test_download_count_zero_and_legacy_items_and_home() -> None:
    dl = download()
    dl.start(0.0)
    (ack,) = dl.receive(over_wire(mission_count(*GCS, 0, MISSION, 0)), 0.1)
    assert ack.type == 0 and dl.result.items == () and dl.result.home is None
    dl = download(profile=ARDUPILOT_PROFILE)
    dl.start(0.0)
    dl.receive(over_wire(mission_count(*GCS, 2, MISSION, 5)), 0.0)
    home = mavlink.MAVLink_mission_item_message(*GCS, 0, mavlink.MAV_FRAME_GLOBAL, 16, 0, 1, 0, 0, 0, 0, -35.363262, 149.16523, 584.0)
    dl.receive(over_wire(home), 0.1)
    dl.receive(over_wire(plan(1, first=1)[0].to_msg(*GCS)), 0.2)
    assert abs(dl.result.home.x - -353632620) < 50 and dl.result.items == tuple(plan(1, first=1))


def test_download_timeouts() -> None:
    dl = download()
    dl.start(0.0)
    out = []
    while not dl.finished:
        out += dl.poll(dl.next_deadline())
    assert [m.get_type() for m in out] == ["MISSION_REQUEST_LIST"] * 5
    assert isinstance(dl.error, MissionTimeout) and dl.error.stage == "count"
    dl = download()
    dl.start(0.0)
    dl.receive(over_wire(mission_count(*GCS, 3, MISSION)), 0.0)
    out = []
    while not dl.finished:
        out += dl.poll(dl.next_deadline())
    assert [m.get_type() for m in out] == ["MISSION_REQUEST_INT"] * 5 + ["MISSION_ACK"]
    assert out[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert (dl.error.stage, dl.error.seq, dl.error.retries) == ("item", 0, 5)


@pytest.mark.parametrize("code", NACK_CODES)
def test_download_every_nack_ends_the_transfer(code: int) -> None:
    for after_count in (False, True):
        dl = download(profile=ARDUPILOT_PROFILE)
        dl.start(0.0)
        if after_count:
            dl.receive(over_wire(mission_count(*GCS, 3, MISSION)), 0.0)
        assert dl.receive(over_wire(mission_ack(*GCS, code, MISSION)), 0.1) == []
        assert dl.state is DownloadState.FAILED and isinstance(dl.error, MissionNack) and dl.error.code == code


def test_download_count_change_is_a_protocol_error() -> None:
    dl = download()
    dl.start(0.0)
    dl.receive(over_wire(mission_count(*GCS, 3, MISSION, 1)), 0.0)
    out = dl.receive(over_wire(mission_count(*GCS, 4, MISSION, 2)), 0.1)
    assert out[0].type == mavlink.MAV_MISSION_OPERATION_CANCELLED and isinstance(dl.error, MissionProtocolError)


# ------------------------------------------------------- scripted: clear


@pytest.mark.parametrize("code", NACK_CODES)
def test_clear_every_nack(code: int) -> None:
    cl = MissionClear(target_system=1)
    (msg,) = cl.start(0.0)
    assert msg.get_type() == "MISSION_CLEAR_ALL"
    cl.receive(over_wire(mission_ack(*GCS, code, MISSION)), 0.1)
    assert cl.state is ClearState.FAILED and isinstance(cl.error, MissionNack) and cl.error.code == code


def test_clear_retries_then_times_out_and_accepts() -> None:
    cl = MissionClear(target_system=1, mission_type=mavlink.MAV_MISSION_TYPE_ALL)
    cl.start(0.0)
    assert [m.get_type() for m in cl.poll(1.5)] == ["MISSION_CLEAR_ALL"]
    cl.receive(over_wire(mission_ack(*GCS, 0, mavlink.MAV_MISSION_TYPE_ALL)), 1.6)
    assert cl.state is ClearState.DONE and cl.result.mission_type == mavlink.MAV_MISSION_TYPE_ALL
    cl = MissionClear(target_system=1)
    cl.start(0.0)
    while not cl.finished:
        cl.poll(cl.next_deadline())
    assert isinstance(cl.error, MissionTimeout) and cl.retries == 5


# ------------------------------------------- lossy links, toy vehicle


CONDITIONS = [
    pytest.param(0.0, 0.0, 0.0, TransferSettings(), id="clean"),
    pytest.param(0.10, 0.05, 0.10, TransferSettings(), id="10%"),
    pytest.param(0.30, 0.10, 0.20, LOSSY, id="30%"),
]


def lossy(seed: int, loss: float, dup: float, reorder: float) -> tuple[LossyChannel, LossyChannel]:
    return (LossyChannel(seed, loss=loss, dup=dup, reorder=reorder, latency=0.005, jitter=0.004),
            LossyChannel(seed + 1000, loss=loss, dup=dup, reorder=reorder, latency=0.005, jitter=0.004))


@pytest.mark.parametrize("loss,dup,reorder,settings", CONDITIONS)
@pytest.mark.parametrize("ardupilot", [False, True], ids=["generic", "ardupilot"])
def test_500_items_up_and_down_through_a_lossy_link(loss, dup, reorder, settings, ardupilot) -> None:
    profile = ARDUPILOT_PROFILE if ardupilot else GENERIC_PROFILE
    vehicle = ToyVehicle(legacy=ardupilot, nack_out_of_order=ardupilot, home=ardupilot)
    link = Link(vehicle, *lossy(7, loss, dup, reorder))
    items = plan(500, first=profile.first_seq(MISSION))
    up = link.run(upload(items, settings=settings, profile=profile))
    assert up.state is UploadState.DONE, up.error
    assert up.result.opaque_id == vehicle.ids[MISSION] != 0
    assert vehicle.plans[MISSION] == list(up.items)
    dl = link.run(download(settings=settings, profile=profile))
    assert dl.state is DownloadState.DONE, dl.error
    assert dl.result.items == tuple(items)  # item for item, floats included
    assert dl.result.opaque_id == up.result.opaque_id
    if ardupilot:
        assert dl.result.home.x == HOME[0]
    if loss:
        assert up.duplicates + dl.retries > 0 and link.up.lost and link.down.lost
        assert link.up.duplicated and link.up.reordered


def test_fence_and_rally_are_separate_plans() -> None:
    vehicle = ToyVehicle()
    link = Link(vehicle, *lossy(3, 0.1, 0.05, 0.1))
    fence, rally = plan(12, mission_type=FENCE), plan(4, mission_type=RALLY)
    assert link.run(upload(fence, mission_type=FENCE)).state is UploadState.DONE
    assert link.run(upload(rally, mission_type=RALLY)).state is UploadState.DONE
    assert link.run(download(mission_type=FENCE)).result.items == tuple(fence)
    assert link.run(download(mission_type=RALLY)).result.items == tuple(rally)
    assert link.run(download(mission_type=MISSION)).result.items == ()
    assert link.run(MissionClear(target_system=1, mission_type=FENCE)).state is ClearState.DONE
    assert vehicle.plans[FENCE] == [] and vehicle.plans[RALLY] == rally


def test_vehicle_nacks_through_the_link() -> None:
    for nack, machine in [({"count": mavlink.MAV_MISSION_NO_SPACE}, lambda: upload(plan(5))),
                          ({"item": mavlink.MAV_MISSION_UNSUPPORTED_FRAME, "at": 3}, lambda: upload(plan(5))),
                          ({"list": mavlink.MAV_MISSION_DENIED}, lambda: download()),
                          ({"clear": mavlink.MAV_MISSION_ERROR}, lambda: MissionClear(target_system=1))]:
        done = Link(ToyVehicle(nack=nack)).run(machine())
        assert done.state.name == "FAILED" and isinstance(done.error, MissionNack)
        assert done.error.code == next(iter(v for k, v in nack.items() if k != "at"))


def test_dead_vehicle_upload_fails_with_timeout() -> None:
    class Silent:
        def handle(self, msg, now):
            return []

        def poll(self, now):
            return []

        def next_deadline(self):
            return None

    up = Link(Silent()).run(upload(plan(3)))
    assert up.state is UploadState.FAILED and isinstance(up.error, MissionTimeout) and up.error.stage == "count"


def test_default_retries_at_30_percent_fail_honestly() -> None:
    """The dev guide's 5 retries cannot carry a 500-item download over a
    30 %-loss link (see LOSSY): it must end FAILED with a typed timeout
    and a cancel to the vehicle, never DONE with a partial plan."""
    vehicle = ToyVehicle()
    vehicle.plans[MISSION] = plan(500)
    link = Link(vehicle, *lossy(11, 0.3, 0.1, 0.2))
    dl = link.run(download())
    assert dl.state is DownloadState.FAILED and dl.result is None
    assert isinstance(dl.error, MissionTimeout) and dl.error.stage == "item"
    assert dl.progress[0] < 500
    last = link.from_gcs[-1]
    assert last.get_type() == "MISSION_ACK" and last.type == mavlink.MAV_MISSION_OPERATION_CANCELLED


# ------------------------------------ cross-check: the simulator's vehicle


def stub_server(flavour: str):
    from sitl_stub.mission_server import MissionServer, MissionServerConfig

    return MissionServer(MissionServerConfig(flavour=flavour), *VEHICLE, lambda: HOME)


def faulty(seed: int, loss: float, dup: float, reorder: float):
    from sitl_stub.faults import FaultConfig, FaultyChannel

    cfg = FaultConfig(loss=loss, dup=dup, reorder=reorder, latency_ms=5.0, jitter_ms=3.0)
    return (FaultyChannel(cfg, np.random.default_rng(seed)), FaultyChannel(cfg, np.random.default_rng(seed + 1)))


@pytest.mark.parametrize("loss,dup,reorder,settings", CONDITIONS)
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_cross_check_with_simulator_mission_server(loss, dup, reorder, settings, flavour) -> None:
    server = stub_server(flavour)
    profile = ARDUPILOT_PROFILE if flavour == "ardupilot" else PX4_PROFILE
    link = Link(server, *faulty(21, loss, dup, reorder))
    items = plan(500, first=profile.first_seq(MISSION))
    up = link.run(upload(items, settings=settings, profile=profile))
    assert up.state is UploadState.DONE, up.error
    assert up.result.opaque_id == server.opaque_id(MISSION) != 0
    # What the simulator stored is what we sent (placeholder home included).
    assert [MissionItemInt.from_msg(i.to_item_int(*GCS)) for i in server.uploaded_items()] == list(up.items)
    dl = link.run(download(settings=settings, profile=profile))
    assert dl.state is DownloadState.DONE, dl.error
    assert dl.result.items == tuple(items)
    assert dl.result.opaque_id == up.result.opaque_id
    if flavour == "ardupilot":
        # The simulator reports home in slot 0, whatever we uploaded there.
        assert (dl.result.home.x, dl.result.home.y) == HOME[:2]
        assert {m.get_type() for m in link.to_gcs} >= {"MISSION_REQUEST"}
    # Also fence and rally, to the same vehicle (ArduPilot has no home slot there).
    fence = plan(6, mission_type=FENCE)
    assert link.run(upload(fence, mission_type=FENCE, settings=settings, profile=profile)).state is UploadState.DONE
    assert link.run(download(mission_type=FENCE, settings=settings, profile=profile)).result.items == tuple(fence)
    clear = link.run(MissionClear(target_system=1, mission_type=FENCE, settings=settings))
    assert clear.state is ClearState.DONE and server.items(FENCE) == ()


def out_of_order_injector():
    """Once, right after item 10, also send item 40: an out-of-order item."""
    done = []

    def inject(msg, now):
        if not done and msg.get_type() == "MISSION_ITEM_INT" and msg.seq == 10:
            done.append(now)
            return [plan(60, first=1)[39].to_msg(*VEHICLE)]
        return []

    return inject


def test_simulator_ardupilot_invalid_sequence_does_not_fail_the_upload() -> None:
    server = stub_server("ardupilot")
    link = Link(server)
    link.inject_up = out_of_order_injector()
    items = plan(60, first=1)
    up = link.run(upload(items, profile=ARDUPILOT_PROFILE))
    assert up.state is UploadState.DONE, up.error
    assert up.tolerated_nacks == 1 and server.counters.nacks_sent == 1
    assert link.run(download(profile=ARDUPILOT_PROFILE)).result.items == tuple(items)


def test_same_invalid_sequence_is_fatal_without_the_flag() -> None:
    server = stub_server("ardupilot")
    link = Link(server)
    link.inject_up = out_of_order_injector()
    strict = MissionProfile("ardupilot-strict", ardupilot_invalid_sequence_is_not_fatal=False, home_item0=True)
    up = link.run(upload(plan(60, first=1), profile=strict))
    assert up.state is UploadState.FAILED and up.error.code == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_simulator_nacks_are_typed() -> None:
    from sitl_stub.mission_server import MissionServerConfig, MissionServer

    small = MissionServer(MissionServerConfig(flavour="px4", capacity=10), *VEHICLE, lambda: HOME)
    up = Link(small).run(upload(plan(11)))
    assert isinstance(up.error, MissionNack) and up.error.name == "MAV_MISSION_NO_SPACE"
    bad = plan(3)
    bad[1] = MissionItemInt(1, REL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 91 * 10**7, 0, 10)
    up = Link(stub_server("px4")).run(upload(bad))
    assert up.error.code == mavlink.MAV_MISSION_INVALID_PARAM5_X and up.progress == (1, 3)

