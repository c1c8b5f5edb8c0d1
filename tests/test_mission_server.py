"""MissionServer driven by a scripted GCS: no sockets, time passed in.

Every message goes over the wire format both ways (packed with a real
pymavlink MAVLink instance and parsed back), so field orders are exercised
by every test, not only by the dedicated round-trip test.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_stub.mission_server import (
    Cleared,
    MissionItem,
    MissionServer,
    MissionServerConfig,
    PlanChanged,
    TransferFailed,
    read_opaque_id,
)

VEHICLE = (1, 1)
GCS_ID = (255, 190)
HOME = (-353632620, 1491652300, 584.0)

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
REL_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


# ---------------------------------------------------------------- helpers


def waypoint(seq: int, *, lat: int = 473977419, lon: int = 85455938, z: float = 50.0, mission_type: int = MISSION,
             command: int = mavlink.MAV_CMD_NAV_WAYPOINT, frame: int = REL_INT, param1: float = 0.0) -> MissionItem:
    return MissionItem(seq=seq, frame=frame, command=command, current=0, autocontinue=1, param1=param1,
                       param2=0.0, param3=0.0, param4=0.0, x=lat, y=lon, z=z, mission_type=mission_type)


def mission_plan(n: int, base_lat: int = 473977419) -> list[MissionItem]:
    """Waypoints with a speed change and a jump mixed in (MAV_FRAME_MISSION)."""
    items = []
    for seq in range(n):
        if seq % 50 == 7:
            items.append(waypoint(seq, command=mavlink.MAV_CMD_DO_CHANGE_SPEED, frame=mavlink.MAV_FRAME_MISSION,
                                  lat=0, lon=0, z=0.0, param1=1.0))
        elif seq % 50 == 9:
            items.append(MissionItem(seq, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_JUMP, 0, 1, 2.0, 3.0, 0.0,
                                     0.0, 0, 0, 0.0, MISSION))
        else:
            items.append(waypoint(seq, lat=base_lat + 37 * seq, lon=85455938 - 11 * seq, z=30.0 + 0.25 * seq))
    return items


def fence_plan() -> list[MissionItem]:
    pts = [(473970000, 85450000), (473990000, 85450000), (473990000, 85470000), (473970000, 85470000)]
    return [waypoint(i, lat=la, lon=lo, z=0.0, mission_type=FENCE, frame=mavlink.MAV_FRAME_GLOBAL_INT,
                     command=mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, param1=4.0)
            for i, (la, lo) in enumerate(pts)]


def rally_plan() -> list[MissionItem]:
    return [waypoint(i, lat=473980000 + i, lon=85460000, z=20.0, mission_type=RALLY,
                     command=mavlink.MAV_CMD_NAV_RALLY_POINT) for i in range(3)]


class Gcs:
    """Plays a ground station against a MissionServer, over packed frames."""

    def __init__(self, server: MissionServer, ids: tuple[int, int] = GCS_ID, now: float = 0.0) -> None:
        self.server = server
        self.ids = ids
        self.now = now
        self._tx = mavlink.MAVLink(None, *ids)                       # GCS encoder
        self._vehicle_rx = mavlink.MAVLink(None, *VEHICLE)           # vehicle's decoder
        self._vehicle_tx = mavlink.MAVLink(None, *VEHICLE)           # packs the server's output
        self._rx = mavlink.MAVLink(None, *ids)                       # GCS decoder
        self.produced: list[tuple[mavlink.MAVLink_message, mavlink.MAVLink_message]] = []

    # wire ----------------------------------------------------------------
    def _deliver(self, replies: list[mavlink.MAVLink_message]) -> list[mavlink.MAVLink_message]:
        parsed = []
        for reply in replies:
            frame = reply.pack(self._vehicle_tx)
            got = self._rx.parse_buffer(frame)
            assert got is not None and len(got) == 1, reply
            self.produced.append((reply, got[0]))
            # opaque_id survives the wire even though this pymavlink drops it.
            assert read_opaque_id(got[0]) == read_opaque_id(reply)
            parsed.append(got[0])
        return parsed

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        got = self._vehicle_rx.parse_buffer(msg.pack(self._tx))
        assert got is not None and len(got) == 1
        assert got[0].get_srcSystem() == self.ids[0]
        return self._deliver(self.server.handle(got[0], self.now))

    def poll(self) -> list[mavlink.MAVLink_message]:
        return self._deliver(self.server.poll(self.now))

    def advance_to_deadline(self) -> list[mavlink.MAVLink_message]:
        deadline = self.server.next_deadline()
        assert deadline is not None
        self.now = max(self.now, deadline)
        return self.poll()

    # messages --------------------------------------------------------------
    def count(self, n: int, mission_type: int = MISSION) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_mission_count_message(*VEHICLE, n, mission_type=mission_type)

    def ack(self, result: int = mavlink.MAV_MISSION_ACCEPTED, mission_type: int = MISSION) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_mission_ack_message(*VEHICLE, result, mission_type=mission_type)

    # scripted transfers ----------------------------------------------------
    def upload(
        self,
        items: list[MissionItem],
        mission_type: int = MISSION,
        *,
        legacy_items: bool = False,
        ignore: Callable[[mavlink.MAVLink_message], bool] = lambda req: False,
        answer_twice: bool = False,
        step: float = 0.001,
    ) -> tuple[mavlink.MAVLink_message, list[mavlink.MAVLink_message]]:
        """Upload as a well-behaved GCS would; returns (final ACK, every
        message the vehicle sent)."""
        log: list[mavlink.MAVLink_message] = []
        pending = self.send(self.count(len(items), mission_type))
        while True:
            if not pending:
                pending = self.advance_to_deadline()
                continue
            msg = pending.pop(0)
            log.append(msg)
            if msg.get_type() == "MISSION_ACK":
                return msg, log
            assert msg.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT")
            assert (msg.target_system, msg.target_component) == self.ids
            assert msg.mission_type == mission_type
            if ignore(msg):
                continue
            self.now += step
            item = items[msg.seq]
            out = item.to_item(*VEHICLE) if legacy_items else item.to_item_int(*VEHICLE)
            pending += self.send(out)
            if answer_twice:
                pending += self.send(out)

    def download(
        self, mission_type: int = MISSION, *, use_int: bool = True, order: list[int] | None = None
    ) -> tuple[mavlink.MAVLink_message, list[mavlink.MAVLink_message]]:
        (count,) = self.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE, mission_type=mission_type))
        assert count.get_type() == "MISSION_COUNT"
        assert count.mission_type == mission_type
        got = []
        for seq in order if order is not None else range(count.count):
            self.now += 0.001
            if use_int:
                req = mavlink.MAVLink_mission_request_int_message(*VEHICLE, seq, mission_type=mission_type)
            else:
                req = mavlink.MAVLink_mission_request_message(*VEHICLE, seq, mission_type=mission_type)
            (item,) = self.send(req)
            assert item.get_type() == ("MISSION_ITEM_INT" if use_int else "MISSION_ITEM")
            assert item.seq == seq
            got.append(item)
        assert self.send(self.ack(mission_type=mission_type)) == []
        return count, got


def make_server(flavour: str = "px4", home=lambda: HOME, **kw) -> MissionServer:
    return MissionServer(MissionServerConfig(flavour=flavour, **kw), *VEHICLE, home)


def acks(msgs: list[mavlink.MAVLink_message]) -> list[int]:
    return [m.type for m in msgs if m.get_type() == "MISSION_ACK"]


# ------------------------------------------------------------ upload basics


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_upload_500_items(flavour: str) -> None:
    server = make_server(flavour)
    gcs = Gcs(server)
    plan = mission_plan(500)
    ack, log = gcs.upload(plan)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    opaque = read_opaque_id(ack)
    assert opaque != 0 and opaque == server.opaque_id()
    requests = [m for m in log if m.get_type() != "MISSION_ACK"]
    # PX4 asks with MISSION_REQUEST_INT, ArduPilot with the legacy MISSION_REQUEST (40).
    want = "MISSION_REQUEST" if flavour == "ardupilot" else "MISSION_REQUEST_INT"
    assert {m.get_type() for m in requests} == {want}
    assert [m.seq for m in requests] == list(range(500))
    assert server.uploaded_items() == tuple(plan)
    if flavour == "px4":
        assert server.items() == tuple(plan)
        assert server.first_flown_seq() == 0
    else:
        assert server.items()[1:] == tuple(plan[1:])
        assert server.first_flown_seq() == 1
    assert server.drain_events() == [PlanChanged(MISSION, 500, opaque)]
    c = server.counters
    assert (c.uploads_ok, c.uploads_failed, c.retries, c.nacks_sent) == (1, 0, 0, 0)
    assert not server.busy and server.next_deadline() is None


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_upload_answered_with_legacy_mission_item(flavour: str) -> None:
    server = make_server(flavour)
    plan = mission_plan(60)
    ack, _ = Gcs(server).upload(plan, legacy_items=True)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    for sent, stored in zip(plan, server.uploaded_items()):
        # float32 degrees carry about 7 digits: degE7 comes back within a few units.
        assert abs(sent.x - stored.x) <= 40 and abs(sent.y - stored.y) <= 40
        assert (sent.command, sent.frame, sent.param1, sent.z) == (stored.command, stored.frame, stored.param1, stored.z)


def test_from_msg_conversions() -> None:
    legacy = mavlink.MAVLink_mission_item_message(1, 1, 3, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                  mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, -35.25, 149.5, 10.0)
    item = MissionItem.from_msg(legacy)
    assert (item.x, item.y, item.mission_type) == (-352500000, 1495000000, MISSION)
    local = mavlink.MAVLink_mission_item_message(1, 1, 0, mavlink.MAV_FRAME_LOCAL_NED,
                                                 mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 5.0, -2.5, 1.0)
    assert (MissionItem.from_msg(local).x, MissionItem.from_msg(local).y) == (50000, -25000)
    jump = mavlink.MAVLink_mission_item_message(1, 1, 0, mavlink.MAV_FRAME_MISSION,
                                                mavlink.MAV_CMD_DO_JUMP, 0, 1, 2, 3, 0, 0, 7.0, 0.0, 0.0)
    assert MissionItem.from_msg(jump).x == 7
    back = MissionItem.from_msg(local).to_item(1, 1)
    assert (back.x, back.y) == (5.0, -2.5)


# --------------------------------------------------------------- download


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_download_back_identical(flavour: str) -> None:
    server = make_server(flavour)
    gcs = Gcs(server)
    plan = mission_plan(500)
    ack, _ = gcs.upload(plan)
    count, got = gcs.download()
    assert count.count == 500
    assert read_opaque_id(count) == read_opaque_id(ack) == server.opaque_id()
    items = [MissionItem.from_msg(m) for m in got]
    assert all((m.target_system, m.target_component) == GCS_ID for m in got)
    if flavour == "px4":
        assert items == plan
    else:
        assert items[1:] == plan[1:]
    assert server.counters.downloads == 1
    assert server.next_deadline() is None  # the GCS's ACK ended the session


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_download_legacy_request_gets_float_items(flavour: str) -> None:
    server = make_server(flavour)
    gcs = Gcs(server)
    plan = mission_plan(20)
    gcs.upload(plan)
    _, got = gcs.download(use_int=False)
    assert {m.get_type() for m in got} == {"MISSION_ITEM"}
    for sent, msg in zip(plan[1:], got[1:]):
        if sent.frame in (REL_INT,):
            assert math.isclose(msg.x, sent.x / 1e7, abs_tol=2e-6)  # float32 ulp at 47 deg: 3.8e-6
            assert math.isclose(msg.y, sent.y / 1e7, abs_tol=2e-6)
        else:
            assert (msg.x, msg.y) == (sent.x, sent.y)
        assert msg.command == sent.command and msg.z == sent.z


def test_download_repeated_and_out_of_order_requests_answered() -> None:
    server = make_server()
    gcs = Gcs(server)
    plan = mission_plan(10)
    gcs.upload(plan)
    _, got = gcs.download(order=[3, 0, 3, 9, 1, 1])
    assert [m.seq for m in got] == [3, 0, 3, 9, 1, 1]
    assert [MissionItem.from_msg(m) for m in got] == [plan[i] for i in (3, 0, 3, 9, 1, 1)]
    # A repeated REQUEST_LIST is answered with the same COUNT.
    a = gcs.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE))
    b = gcs.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE))
    assert [m.count for m in a] == [m.count for m in b] == [10]


def test_download_seq_out_of_range_is_invalid_sequence() -> None:
    server = make_server()
    gcs = Gcs(server)
    gcs.upload(mission_plan(3))
    gcs.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE))
    (nack,) = gcs.send(mavlink.MAVLink_mission_request_int_message(*VEHICLE, 3))
    assert nack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_download_session_given_up_silently() -> None:
    server = make_server()
    gcs = Gcs(server)
    gcs.upload(mission_plan(3))
    gcs.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE))
    gcs.send(mavlink.MAVLink_mission_request_int_message(*VEHICLE, 0))
    server.drain_events()
    assert server.next_deadline() == pytest.approx(gcs.now + server.config.download_timeout_s)
    assert gcs.advance_to_deadline() == []
    assert server.drain_events() == [TransferFailed(MISSION, "download", "timeout",
                                                    mavlink.MAV_MISSION_OPERATION_CANCELLED)]
    assert server.counters.downloads == 0 and server.next_deadline() is None


# ---------------------------------------------------- loss, retries, cancel


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_lost_requests_are_retried_then_cancelled(flavour: str) -> None:
    server = make_server(flavour)
    gcs = Gcs(server)
    old = mission_plan(8, base_lat=470000000)
    gcs.upload(old)
    old_id = server.opaque_id()
    server.drain_events()
    times: list[float] = []

    def deaf_at_3(req: mavlink.MAVLink_message) -> bool:
        if req.seq == 3:
            times.append(gcs.now)
            return True
        return False

    ack, log = gcs.upload(mission_plan(8), ignore=deaf_at_3)
    assert ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert ack.target_system == GCS_ID[0]
    cfg = server.config
    assert len(times) == 1 + cfg.max_retries
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert gaps == pytest.approx([cfg.item_timeout_s] * cfg.max_retries)
    assert gcs.now - times[-1] == pytest.approx(cfg.item_timeout_s)
    assert server.counters.retries == cfg.max_retries and server.counters.uploads_failed == 1
    assert not server.busy and server.next_deadline() is None
    events = server.drain_events()
    assert events[0] == TransferFailed(MISSION, "upload", events[0].reason, mavlink.MAV_MISSION_OPERATION_CANCELLED)
    if flavour == "px4":
        assert server.items() == tuple(old) and server.opaque_id() == old_id and len(events) == 1
    else:
        assert server.uploaded_items()[:3] == tuple(mission_plan(8)[:3])
        assert server.uploaded_items()[3:] == tuple(old[3:])
        assert events[1] == PlanChanged(MISSION, 8, server.opaque_id()) and server.opaque_id() != old_id


def test_intermittent_loss_recovers_by_retry() -> None:
    server = make_server()
    gcs = Gcs(server)
    seen: set[int] = set()

    def first_request_lost(req: mavlink.MAVLink_message) -> bool:
        if req.seq in seen:
            return False
        seen.add(req.seq)
        return True

    plan = mission_plan(40)
    ack, _ = gcs.upload(plan, ignore=first_request_lost)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert server.items() == tuple(plan)
    assert server.counters.retries == 40


def test_final_ack_resent_when_gcs_repeats_last_item() -> None:
    server = make_server()
    gcs = Gcs(server)
    plan = mission_plan(5)
    ack, _ = gcs.upload(plan)
    (again,) = gcs.send(plan[-1].to_item_int(*VEHICLE))
    assert again.type == mavlink.MAV_MISSION_ACCEPTED
    assert read_opaque_id(again) == read_opaque_id(ack) != 0
    assert server.counters.duplicates_answered == 1
    # Any other item with no transfer running is an error.
    (nack,) = gcs.send(plan[2].to_item_int(*VEHICLE))
    assert nack.type == mavlink.MAV_MISSION_ERROR


# -------------------------------------------------- duplicates, sequencing


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_duplicated_items_are_ignored(flavour: str) -> None:
    server = make_server(flavour)
    gcs = Gcs(server)
    plan = mission_plan(100)
    ack, log = gcs.upload(plan, answer_twice=True)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    # One request per item: the quick duplicates did not multiply requests.
    assert [m.seq for m in log[:-1]] == list(range(100))
    assert server.counters.duplicates_ignored == 99
    assert server.uploaded_items() == tuple(plan)


def test_late_duplicate_re_requests_expected_item() -> None:
    server = make_server()
    gcs = Gcs(server)
    plan = mission_plan(5)
    gcs.send(gcs.count(5))
    gcs.send(plan[0].to_item_int(*VEHICLE))
    (req,) = gcs.send(plan[1].to_item_int(*VEHICLE))
    assert req.seq == 2
    gcs.now += server.config.item_timeout_s * 0.6  # the GCS timed out and resent item 1
    (again,) = gcs.send(plan[1].to_item_int(*VEHICLE))
    assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 2
    assert server.counters.duplicates_answered == 1


def test_px4_out_of_sequence_item_re_requests_expected() -> None:
    server = make_server("px4")
    gcs = Gcs(server)
    plan = mission_plan(5)
    gcs.send(gcs.count(5))
    gcs.send(plan[0].to_item_int(*VEHICLE))
    (req,) = gcs.send(plan[3].to_item_int(*VEHICLE))
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 1
    assert server.counters.nacks_sent == 0


def test_ardupilot_invalid_sequence_nack_and_transfer_continues() -> None:
    server = make_server("ardupilot")
    gcs = Gcs(server)
    plan = mission_plan(5)
    gcs.send(gcs.count(5))
    gcs.send(plan[0].to_item_int(*VEHICLE))
    (nack,) = gcs.send(plan[3].to_item_int(*VEHICLE))
    assert nack.get_type() == "MISSION_ACK" and nack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    assert server.busy  # ArduPilot carries on after that NACK
    (req,) = gcs.advance_to_deadline()  # its periodic re-request asks for 1 again
    assert req.get_type() == "MISSION_REQUEST" and req.seq == 1
    for seq in range(1, 5):
        out = gcs.send(plan[seq].to_item_int(*VEHICLE))
    assert acks(out) == [mavlink.MAV_MISSION_ACCEPTED]
    assert server.uploaded_items() == tuple(plan)


def test_duplicate_count_before_item0_re_requests_item0() -> None:
    server = make_server()
    gcs = Gcs(server)
    (r1,) = gcs.send(gcs.count(4))
    (r2,) = gcs.send(gcs.count(4))
    assert r1.seq == r2.seq == 0 and server.counters.duplicates_answered == 1
    plan = mission_plan(4)
    for item in plan:
        out = gcs.send(item.to_item_int(*VEHICLE))
    assert acks(out) == [mavlink.MAV_MISSION_ACCEPTED] and server.items() == tuple(plan)


def test_new_count_mid_transfer_restarts_upload() -> None:
    server = make_server()
    gcs = Gcs(server)
    gcs.send(gcs.count(10))
    for item in mission_plan(10)[:4]:
        gcs.send(item.to_item_int(*VEHICLE))
    plan = mission_plan(3, base_lat=480000000)
    ack, log = gcs.upload(plan)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert [m.seq for m in log[:-1]] == [0, 1, 2]
    assert server.items() == tuple(plan)
    events = server.drain_events()
    assert events[0].reason == "restarted by partner"
    assert events[-1] == PlanChanged(MISSION, 3, server.opaque_id())


def test_count_from_other_partner_while_busy_is_denied() -> None:
    server = make_server()
    gcs = Gcs(server)
    intruder = Gcs(server, ids=(254, 1))
    plan = mission_plan(3)
    gcs.send(gcs.count(3))
    (nack,) = intruder.send(intruder.count(7))
    assert nack.type == mavlink.MAV_MISSION_DENIED
    assert (nack.target_system, nack.target_component) == (254, 1)
    # An item from the intruder is denied too; the real upload goes on.
    (nack2,) = intruder.send(plan[0].to_item_int(*VEHICLE))
    assert nack2.type == mavlink.MAV_MISSION_DENIED
    for item in plan:
        out = gcs.send(item.to_item_int(*VEHICLE))
    assert acks(out) == [mavlink.MAV_MISSION_ACCEPTED]


def test_reads_denied_during_upload() -> None:
    server = make_server()
    gcs = Gcs(server)
    other = Gcs(server, ids=(250, 1))
    gcs.send(gcs.count(3))
    (a,) = other.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE))
    (b,) = other.send(mavlink.MAVLink_mission_request_int_message(*VEHICLE, 0))
    assert a.type == b.type == mavlink.MAV_MISSION_DENIED


def test_gcs_ack_cancels_upload() -> None:
    server = make_server()
    gcs = Gcs(server)
    gcs.send(gcs.count(3))
    assert gcs.send(gcs.ack(mavlink.MAV_MISSION_OPERATION_CANCELLED)) == []
    assert not server.busy and server.counters.uploads_failed == 1
    (ev,) = server.drain_events()
    assert isinstance(ev, TransferFailed) and ev.result == mavlink.MAV_MISSION_OPERATION_CANCELLED


# ------------------------------------------------------------- NACK codes


def nack_for(item: MissionItem, flavour: str = "px4", mission_type: int = MISSION) -> int:
    server = make_server(flavour)
    gcs = Gcs(server)
    gcs.send(gcs.count(2, mission_type))
    (ack,) = gcs.send(item.to_item_int(*VEHICLE))
    assert ack.get_type() == "MISSION_ACK"
    assert not server.busy  # every item NACK ends the transfer
    return ack.type


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_item_nacks(flavour: str) -> None:
    assert nack_for(waypoint(0, command=mavlink.MAV_CMD_DO_DIGICAM_CONTROL), flavour) == mavlink.MAV_MISSION_UNSUPPORTED
    fence_in_mission = waypoint(0, command=mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION)
    assert nack_for(fence_in_mission, flavour) == mavlink.MAV_MISSION_UNSUPPORTED
    assert nack_for(waypoint(0, frame=mavlink.MAV_FRAME_LOCAL_NED), flavour) == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    assert nack_for(waypoint(0, lat=905000000), flavour) == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert nack_for(waypoint(0, lon=-1805000000), flavour) == mavlink.MAV_MISSION_INVALID_PARAM6_Y
    # An item of another plan type in a mission upload (PX4 answers ERROR).
    assert nack_for(waypoint(0, mission_type=RALLY), flavour) == mavlink.MAV_MISSION_ERROR


def test_legacy_item_with_nan_position_is_invalid() -> None:
    server = make_server()
    gcs = Gcs(server)
    gcs.send(gcs.count(1))
    bad = mavlink.MAVLink_mission_item_message(*VEHICLE, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                               mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 47.0, math.nan, 10.0)
    (ack,) = gcs.send(bad)
    assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM6_Y


def test_count_nacks() -> None:
    server = make_server(capacity=100)
    gcs = Gcs(server)
    (a,) = gcs.send(gcs.count(101))
    assert a.type == mavlink.MAV_MISSION_NO_SPACE
    (b,) = gcs.send(gcs.count(3, mission_type=7))
    assert b.type == mavlink.MAV_MISSION_UNSUPPORTED
    assert not server.busy and server.counters.nacks_sent == 2


def test_clear_during_upload_is_error() -> None:
    server = make_server()
    gcs = Gcs(server)
    gcs.send(gcs.count(3))
    (ack,) = gcs.send(mavlink.MAVLink_mission_clear_all_message(*VEHICLE))
    assert ack.type == mavlink.MAV_MISSION_ERROR and server.busy


# ----------------------------------------------- atomic vs non-atomic plans


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_failed_upload_atomic_vs_partial(flavour: str) -> None:
    server = make_server(flavour)
    gcs = Gcs(server)
    old = mission_plan(10, base_lat=470000000)
    gcs.upload(old)
    old_id = server.opaque_id()
    server.drain_events()
    new = mission_plan(6)
    new[2] = waypoint(2, frame=mavlink.MAV_FRAME_BODY_NED)  # NACKed: unsupported frame
    ack, _ = gcs.upload(new)
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    events = server.drain_events()
    assert isinstance(events[0], TransferFailed) and events[0].result == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if flavour == "px4":
        # PX4 writes to the inactive slot: the old plan is untouched.
        assert server.items() == tuple(old) and server.opaque_id() == old_id
        assert len(events) == 1
    else:
        # ArduPilot truncated to 6 on MISSION_COUNT, then replaced 0 and 1.
        assert server.uploaded_items() == tuple(new[:2] + old[2:6])
        assert server.opaque_id() not in (0, old_id)
        assert events[1] == PlanChanged(MISSION, 6, server.opaque_id())


# ------------------------------------------------------ ArduPilot item 0


def test_ardupilot_item0_reads_back_as_home() -> None:
    home = list(HOME)
    server = make_server("ardupilot", home=lambda: tuple(home))
    gcs = Gcs(server)
    plan = mission_plan(4)
    gcs.upload(plan)
    oid = server.opaque_id()
    _, got = gcs.download()
    first = MissionItem.from_msg(got[0])
    assert (first.x, first.y, first.z) == (HOME[0], HOME[1], HOME[2])
    assert first.frame == mavlink.MAV_FRAME_GLOBAL and first.command == mavlink.MAV_CMD_NAV_WAYPOINT
    assert server.uploaded_items()[0] == plan[0]
    home[0] += 1000  # home moves: the readback follows, the plan id does not
    assert server.items()[0].x == HOME[0] + 1000
    assert server.opaque_id() == oid
    # Fence and rally have no home slot.
    gcs.upload(rally_plan(), RALLY)
    assert server.items(RALLY) == tuple(rally_plan())


# --------------------------------------------------- opaque_id, plan types


def test_opaque_id_tracks_plan_changes() -> None:
    server = make_server()
    gcs = Gcs(server)
    assert server.opaque_id() == 0
    ack1, _ = gcs.upload(mission_plan(10))
    ack2, _ = gcs.upload(mission_plan(10, base_lat=470000001))
    ids = [read_opaque_id(ack1), read_opaque_id(ack2)]
    assert 0 not in ids and ids[0] != ids[1]
    count, _ = gcs.download()
    assert read_opaque_id(count) == ids[1]
    ack3, _ = gcs.upload(mission_plan(9, base_lat=470000001))
    assert read_opaque_id(ack3) not in ids
    gcs.send(gcs.count(0))
    assert server.opaque_id() == 0


def test_fence_and_rally_are_separate_plans() -> None:
    server = make_server()
    gcs = Gcs(server)
    mission, fence, rally = mission_plan(12), fence_plan(), rally_plan()
    for items, mt in ((mission, MISSION), (fence, FENCE), (rally, RALLY)):
        ack, _ = gcs.upload(items, mt)
        assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == mt
    assert server.items(MISSION) == tuple(mission)
    assert server.items(FENCE) == tuple(fence)
    assert server.items(RALLY) == tuple(rally)
    ids = {server.opaque_id(mt) for mt in (MISSION, FENCE, RALLY)}
    assert len(ids) == 3 and 0 not in ids
    for items, mt in ((fence, FENCE), (rally, RALLY)):
        count, got = gcs.download(mt)
        assert count.count == len(items) and [MissionItem.from_msg(m) for m in got] == items
        assert all(m.mission_type == mt for m in got)
    # A waypoint is not a fence item.
    assert nack_for(waypoint(0, mission_type=FENCE), mission_type=FENCE) == mavlink.MAV_MISSION_UNSUPPORTED


def test_clear_one_type_and_all() -> None:
    server = make_server()
    gcs = Gcs(server)
    gcs.upload(mission_plan(5))
    gcs.upload(fence_plan(), FENCE)
    gcs.upload(rally_plan(), RALLY)
    server.drain_events()
    (ack,) = gcs.send(mavlink.MAVLink_mission_clear_all_message(*VEHICLE, mission_type=FENCE))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == FENCE
    assert server.items(FENCE) == () and len(server.items(MISSION)) == 5 and len(server.items(RALLY)) == 3
    assert server.drain_events() == [Cleared(FENCE)]
    (ack,) = gcs.send(mavlink.MAVLink_mission_clear_all_message(*VEHICLE, mission_type=mavlink.MAV_MISSION_TYPE_ALL))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == mavlink.MAV_MISSION_TYPE_ALL
    assert all(server.items(mt) == () and server.opaque_id(mt) == 0 for mt in (MISSION, FENCE, RALLY))
    assert server.drain_events() == [Cleared(MISSION), Cleared(FENCE), Cleared(RALLY)]
    count, _ = gcs.download()
    assert count.count == 0 and read_opaque_id(count) == 0


def test_count_zero_clears() -> None:
    server = make_server("ardupilot")
    gcs = Gcs(server)
    gcs.upload(mission_plan(5))
    server.drain_events()
    (ack,) = gcs.send(gcs.count(0))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and not server.busy
    assert server.items() == () and server.drain_events() == [Cleared(MISSION)]


def test_addressing() -> None:
    server = make_server()
    gcs = Gcs(server)
    assert gcs.send(mavlink.MAVLink_mission_count_message(2, 1, 3)) == []       # another vehicle
    assert gcs.send(mavlink.MAVLink_mission_count_message(1, 190, 3)) == []     # another component
    assert gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)) == []  # not mission protocol
    (req,) = gcs.send(mavlink.MAVLink_mission_count_message(0, 0, 3))           # broadcast
    assert req.get_type() == "MISSION_REQUEST_INT" and (req.target_system, req.target_component) == GCS_ID


# ------------------------------------------------------------ wire format


def test_every_produced_message_round_trips_through_pymavlink() -> None:
    mav = mavlink.MAVLink(None, 1, 1)
    rx = mavlink.MAVLink(None, 255, 190)
    produced: list[mavlink.MAVLink_message] = []
    for flavour in ("px4", "ardupilot"):
        server = make_server(flavour)
        gcs = Gcs(server)
        gcs.upload(mission_plan(30))
        gcs.upload(fence_plan(), FENCE)
        gcs.download()
        gcs.download(use_int=False)
        gcs.upload(mission_plan(5), ignore=lambda r: r.seq == 2)
        gcs.send(gcs.count(3, mission_type=7))
        gcs.send(mavlink.MAVLink_mission_clear_all_message(*VEHICLE, mission_type=255))
        produced += [orig for orig, _ in gcs.produced]
    kinds = {m.get_type() for m in produced}
    assert kinds == {"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ITEM", "MISSION_ITEM_INT",
                     "MISSION_COUNT", "MISSION_ACK"}
    for msg in produced:
        (back,) = rx.parse_buffer(msg.pack(mav))
        assert back.get_type() == msg.get_type()
        want, got = msg.to_dict(), back.to_dict()
        want.pop("opaque_id", None)
        for key, value in want.items():
            if isinstance(value, float):
                assert math.isclose(got[key], value, rel_tol=1e-6, abs_tol=1e-6), (msg.get_type(), key)
            else:
                assert got[key] == value, (msg.get_type(), key)
        assert read_opaque_id(back) == read_opaque_id(msg)
    assert any(read_opaque_id(m) != 0 for m in produced if m.get_type() == "MISSION_ACK")
    assert any(read_opaque_id(m) != 0 for m in produced if m.get_type() == "MISSION_COUNT")


# ------------------------------------------------ over a faulty link (sim)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_upload_over_lossy_duplicating_link(flavour: str) -> None:
    """A plain GCS (1.5 s timeout, answers every request) against the server
    through FaultyChannels: the upload completes and duplicates do not
    multiply traffic."""
    import numpy as np

    from sitl_stub.faults import FaultConfig, FaultyChannel

    link = FaultConfig(loss=0.1, dup=0.1, reorder=0.05, latency_ms=5, jitter_ms=3)
    rng = np.random.default_rng(2024)
    up, down = FaultyChannel(link, rng), FaultyChannel(link, rng)
    server = make_server(flavour)
    gcs_tx, gcs_rx = mavlink.MAVLink(None, *GCS_ID), mavlink.MAVLink(None, *GCS_ID)
    veh_tx, veh_rx = mavlink.MAVLink(None, *VEHICLE), mavlink.MAVLink(None, *VEHICLE)
    plan = mission_plan(200)
    now, timer, last_sent = 0.0, 0.0, None
    done = False

    def gcs_send(msg: mavlink.MAVLink_message) -> None:
        nonlocal timer, last_sent
        up.submit(msg.pack(gcs_tx), now)
        timer, last_sent = now + 1.5, msg  # dev guide default timeout

    gcs_send(mavlink.MAVLink_mission_count_message(*VEHICLE, len(plan)))
    while not done:
        assert now < 120.0, "upload did not finish"
        for frame in up.due(now):
            for msg in veh_rx.parse_buffer(frame) or []:
                for reply in server.handle(msg, now):
                    down.submit(reply.pack(veh_tx), now)
        for reply in server.poll(now):
            down.submit(reply.pack(veh_tx), now)
        for frame in down.due(now):
            for msg in gcs_rx.parse_buffer(frame) or []:
                if msg.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                    gcs_send(plan[msg.seq].to_item_int(*VEHICLE))
                elif msg.get_type() == "MISSION_ACK":
                    if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                        done = True
                    elif msg.type == mavlink.MAV_MISSION_OPERATION_CANCELLED:
                        gcs_send(mavlink.MAVLink_mission_count_message(*VEHICLE, len(plan)))
                    # INVALID_SEQUENCE (ardupilot) is not terminal: keep going.
        if now >= timer and not done:
            assert last_sent is not None
            gcs_send(last_sent)
        deadlines = [d for d in (up.next_deadline(), down.next_deadline(), server.next_deadline(), timer) if d is not None]
        now = max(now, min(deadlines)) if not done else now
    assert server.uploaded_items() == tuple(plan)
    # Traffic stays linear in the plan: about one request per item plus retries.
    assert down.stats.submitted < 2 * len(plan)
