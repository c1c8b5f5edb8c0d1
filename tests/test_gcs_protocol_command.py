"""gcs.protocol.command and gcs.protocol.streams, without sockets or sleeping.

Messages cross a real pymavlink encoder/decoder pair; time is passed in.
"""

from __future__ import annotations

import random

import pytest

from gcs.protocol.command import (
    CommandCancelled,
    CommandInt,
    CommandLong,
    CommandResult,
    CommandSettings,
    CommandState,
    CommandTimeout,
    CommandTransaction,
)
from gcs.protocol.dialect import mavlink
from gcs.protocol.errors import UsageError
from gcs.protocol.streams import (
    ARDUPILOT_STREAM_GROUPS,
    DataStreamRequested,
    IntervalSet,
    NoStreamGroup,
    StreamRateRefused,
    StreamRateRequest,
    StreamState,
    interval_us,
)

VEHICLE = (1, 1)
GCS = (255, 190)
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
RESULTS = sorted(mavlink.enums["MAV_RESULT"])  # 0..5, 7..9 in this dialect


def wire(msg: mavlink.MAVLink_message, src: tuple[int, int]) -> mavlink.MAVLink_message:
    dst = GCS if src != GCS else VEHICLE
    (got,) = mavlink.MAVLink(None, *dst).parse_buffer(msg.pack(mavlink.MAVLink(None, *src)))
    return got


def ack(command: int, result: int, progress: int = 0, param2: int = 0, src=VEHICLE, to=GCS) -> mavlink.MAVLink_message:
    return wire(mavlink.MAVLink_command_ack_message(command, result, progress, param2, *to), src)


def arm() -> CommandTransaction:
    return CommandTransaction(CommandLong(ARM, (1, 0, 0, 0, 0, 0, 0)), target_system=1, target_component=1)


# -------------------------------------------------------------- commands


def test_accepted_first_time() -> None:
    tx = arm()
    (msg,) = tx.start(0.0)
    sent = wire(msg, GCS)
    assert (sent.get_type(), sent.command, sent.confirmation, sent.param1) == ("COMMAND_LONG", ARM, 0, 1.0)
    assert (sent.target_system, sent.target_component) == VEHICLE
    assert tx.receive(ack(ARM, 0), 0.2) == []
    assert tx.state is CommandState.DONE and tx.result == CommandResult(0, "MAV_RESULT_ACCEPTED", None, 0)
    assert tx.result.accepted and tx.attempts == 1 and tx.next_deadline() is None


def test_command_long_retries_with_confirmation_then_times_out() -> None:
    tx = arm()
    sent = tx.start(0.0)
    t = 0.0
    while not tx.finished:
        t = tx.next_deadline()
        sent += tx.poll(t)
    confirmations = [wire(m, GCS).confirmation for m in sent]
    assert confirmations == [0, 1, 2, 3]  # 1 + 3 retries, confirmation incremented each time
    assert t == pytest.approx(4.0)  # 1.0 s each
    assert tx.state is CommandState.FAILED and tx.result is None
    assert isinstance(tx.error, CommandTimeout) and tx.error.attempts == 4 and not tx.error.in_progress


def test_command_int_resends_identical_messages() -> None:
    cmd = CommandInt(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 0, 0, float("nan"),
                     473977419, 85455938, 50.0)
    tx = CommandTransaction(cmd, target_system=1, settings=CommandSettings(timeout_s=0.5, retries=2))
    sent = tx.start(0.0) + tx.poll(0.5) + tx.poll(1.0)
    frames = [wire(m, GCS) for m in sent]
    assert {f.get_type() for f in frames} == {"COMMAND_INT"}
    assert len({(f.x, f.y, f.z, f.frame, f.command) for f in frames}) == 1 and frames[0].x == 473977419
    assert tx.poll(1.49) == [] and tx.poll(1.5) == [] and isinstance(tx.error, CommandTimeout)


def test_late_ack_after_a_retry_completes() -> None:
    tx = arm()
    tx.start(0.0)
    tx.poll(1.0)
    tx.receive(ack(ARM, 0), 1.3)
    assert tx.result.accepted and tx.attempts == 2 and tx.retries == 1


def test_in_progress_extends_the_wait_without_resending() -> None:
    tx = CommandTransaction(CommandLong(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION), target_system=1,
                            settings=CommandSettings(timeout_s=1.0, retries=3, in_progress_timeout_s=5.0))
    tx.start(0.0)
    tx.receive(ack(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, mavlink.MAV_RESULT_IN_PROGRESS, 10), 0.5)
    assert tx.state is CommandState.IN_PROGRESS and tx.progress == 10
    assert tx.next_deadline() == pytest.approx(5.5)
    assert tx.poll(3.0) == []  # the 1 s ACK timeout no longer applies: nothing resent
    tx.receive(ack(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, mavlink.MAV_RESULT_IN_PROGRESS, 60), 5.0)
    assert tx.poll(9.0) == [] and tx.progress == 60  # restarted by the second IN_PROGRESS
    tx.receive(ack(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, mavlink.MAV_RESULT_ACCEPTED), 9.5)
    assert tx.result.accepted and tx.result.progress == 60 and tx.attempts == 1


def test_in_progress_then_silence_is_a_timeout() -> None:
    tx = arm()
    tx.start(0.0)
    tx.receive(ack(ARM, mavlink.MAV_RESULT_IN_PROGRESS, 255), 0.1)
    assert tx.poll(5.09) == [] and tx.state is CommandState.IN_PROGRESS
    assert tx.poll(5.1) == []
    assert isinstance(tx.error, CommandTimeout) and tx.error.in_progress and tx.attempts == 1


@pytest.mark.parametrize("code", [r for r in RESULTS if r not in (0, mavlink.MAV_RESULT_IN_PROGRESS)] + [6])
def test_every_refusal_is_a_typed_result(code: int) -> None:
    tx = arm()
    tx.start(0.0)
    tx.receive(ack(ARM, code, 0, 7), 0.1)
    assert tx.state is CommandState.DONE and tx.error is None
    assert tx.result.result == code and not tx.result.accepted and tx.result.result_param2 == 7
    expected = mavlink.enums["MAV_RESULT"][code].name if code in mavlink.enums["MAV_RESULT"] else "MAV_RESULT_6"
    assert tx.result.name == expected


def test_acks_for_others_are_ignored() -> None:
    tx = CommandTransaction(CommandLong(ARM), target_system=1, target_component=1, gcs_system=255, gcs_component=190)
    tx.start(0.0)
    for msg in (ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0),  # another command
                ack(ARM, 0, src=(2, 1)),  # another vehicle
                ack(ARM, 0, src=(1, 154)),  # another component
                ack(ARM, 0, to=(254, 190))):  # another GCS's command
        assert tx.receive(msg, 0.1) == []
    assert tx.state is CommandState.WAIT_ACK and tx.ignored == 4
    tx.receive(ack(ARM, 0, to=(0, 0)), 0.2)  # a vehicle leaving target_* out
    assert tx.result.accepted


def test_cancel_and_misuse() -> None:
    tx = arm()
    tx.start(0.0)
    with pytest.raises(UsageError):
        tx.start(0.1)
    assert tx.cancel(0.2) == [] and isinstance(tx.error, CommandCancelled)
    assert tx.receive(ack(ARM, 0), 0.3) == [] and tx.result is None
    with pytest.raises(ValueError):
        CommandLong(ARM, (1.0, 2.0))
    with pytest.raises(ValueError):
        CommandInt(ARM, x=2**31)


def test_lossy_link_against_a_scripted_vehicle() -> None:
    """500 commands through 30 % loss each way (10 % of ACKs duplicated):
    every transaction ends, with the answer or a typed timeout after 1 + 3
    attempts, and the vehicle sees confirmation 0, 1, 2, ... in order."""
    rng = random.Random(5)
    timeouts = 0
    for _ in range(500):
        tx = arm()
        queue: list[tuple[float, int, str, mavlink.MAVLink_message]] = []

        def send(direction: str, msgs, now: float) -> None:
            for msg in msgs:
                if rng.random() < 0.3:
                    continue  # lost
                for _ in range(2 if direction == "down" and rng.random() < 0.1 else 1):
                    queue.append((now + 0.02 + 0.03 * rng.random(), len(queue), direction, msg))

        send("up", tx.start(0.0), 0.0)
        seen: list[int] = []
        while not tx.finished:
            queue.sort()
            deadline = tx.next_deadline()
            if queue and queue[0][0] <= deadline:
                now, _, direction, msg = queue.pop(0)
                if direction == "up":
                    seen.append(wire(msg, GCS).confirmation)
                    send("down", [mavlink.MAVLink_command_ack_message(ARM, 0, 0, 0, *GCS)], now)
                else:
                    send("up", tx.receive(wire(msg, VEHICLE), now), now)
            else:
                send("up", tx.poll(deadline), deadline)
        assert seen == sorted(set(seen)) and all(c < tx.attempts for c in seen)
        if tx.error is not None:
            timeouts += 1
            assert isinstance(tx.error, CommandTimeout) and tx.attempts == 4
        else:
            assert tx.result.accepted
    # P(no round trip in 4 attempts) = (1 - 0.7 * 0.7)**4 = 6.8 %
    assert 0.03 < timeouts / 500 < 0.11


# --------------------------------------------------------------- streams


def stream(message_id: int, hz: float, **kw) -> StreamRateRequest:
    return StreamRateRequest(message_id, hz, 1, 1, **kw)


def test_set_message_interval_accepted() -> None:
    req = stream(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0)
    (msg,) = req.start(0.0)
    cmd = wire(msg, GCS)
    assert (cmd.command, cmd.param1, cmd.param2, cmd.confirmation) == (511, 33.0, 100000.0, 0)
    req.receive(ack(511, 0), 0.1)
    assert req.state is StreamState.DONE and isinstance(req.result, IntervalSet)
    assert req.result.interval_us == 100000.0 and req.next_deadline() is None


@pytest.mark.parametrize("refusal", [mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_DENIED])
def test_refusal_falls_back_to_request_data_stream(refusal: int) -> None:
    req = stream(mavlink.MAVLINK_MSG_ID_ATTITUDE, 4.4)
    req.start(0.0)
    (fallback,) = req.receive(ack(511, refusal), 0.1)
    rds = wire(fallback, GCS)
    assert rds.get_type() == "REQUEST_DATA_STREAM"
    assert (rds.req_stream_id, rds.req_message_rate, rds.start_stop) == (mavlink.MAV_DATA_STREAM_EXTRA1, 4, 1)
    assert isinstance(req.result, DataStreamRequested) and req.result.because.result == refusal


def test_timeout_falls_back_after_the_command_retries() -> None:
    req = stream(mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR, 10.0)
    out = req.start(0.0)
    while not req.finished:
        out += req.poll(req.next_deadline())
    assert [m.get_type() for m in out] == ["COMMAND_LONG"] * 4 + ["REQUEST_DATA_STREAM"]
    assert out[-1].req_stream_id == mavlink.MAV_DATA_STREAM_EXTRA3
    assert req.result.because is None


def test_other_refusals_and_missing_groups_are_errors() -> None:
    req = stream(mavlink.MAVLINK_MSG_ID_VFR_HUD, 2.0)
    req.start(0.0)
    assert req.receive(ack(511, mavlink.MAV_RESULT_FAILED), 0.1) == []
    assert req.state is StreamState.FAILED and isinstance(req.error, StreamRateRefused)
    req = stream(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 50.0)
    req.start(0.0)
    req.receive(ack(511, mavlink.MAV_RESULT_UNSUPPORTED), 0.1)
    assert isinstance(req.error, NoStreamGroup)
    req = stream(mavlink.MAVLINK_MSG_ID_ATTITUDE, 2.0, fallback=False)
    req.start(0.0)
    while not req.finished:
        req.poll(req.next_deadline())
    assert isinstance(req.error, CommandTimeout)


def test_stop_and_sub_hertz_rates() -> None:
    assert interval_us(0) == -1 and interval_us(0.5) == 2e6
    with pytest.raises(ValueError):
        interval_us(-1)
    req = stream(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 0.0)
    req.start(0.0)
    (rds,) = req.receive(ack(511, mavlink.MAV_RESULT_UNSUPPORTED), 0.1)
    assert (rds.req_stream_id, rds.req_message_rate, rds.start_stop) == (mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, 0, 0)
    req = stream(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 0.2)
    req.start(0.0)
    (rds,) = req.receive(ack(511, mavlink.MAV_RESULT_UNSUPPORTED), 0.1)
    assert rds.req_message_rate == 1 and rds.start_stop == 1


def test_stream_groups_agree_with_the_simulator() -> None:
    from sitl_stub.streams import DATA_STREAM_GROUPS

    for message_id, stream_id in ARDUPILOT_STREAM_GROUPS.items():
        assert message_id in DATA_STREAM_GROUPS[stream_id], (message_id, stream_id)
    expected = {
        mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: {1, 24, 42},
        mavlink.MAV_DATA_STREAM_POSITION: {33, 32},
        mavlink.MAV_DATA_STREAM_EXTRA1: {30},
        mavlink.MAV_DATA_STREAM_EXTRA2: {74},
        mavlink.MAV_DATA_STREAM_EXTRA3: {132, 330},
    }
    got: dict[int, set[int]] = {}
    for message_id, stream_id in ARDUPILOT_STREAM_GROUPS.items():
        got.setdefault(stream_id, set()).add(message_id)
    assert got == expected
