"""gcs.protocol.heartbeat: our 1 Hz heartbeat and vehicle liveness, in simulated time."""

from __future__ import annotations

import random

import pytest

from gcs.protocol.dialect import mavlink
from gcs.protocol.heartbeat import (
    HeartbeatEmitter,
    HeartbeatSettings,
    Liveness,
    LivenessSettings,
    VehicleBack,
    VehicleLost,
    VehicleSeen,
)

GCS = (255, 190)


def heartbeat(src: tuple[int, int] = (1, 1), *, autopilot: int = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
              type_: int = mavlink.MAV_TYPE_FIXED_WING) -> mavlink.MAVLink_message:
    """A vehicle heartbeat as the GCS decodes it."""
    msg = mavlink.MAVLink_heartbeat_message(type_, autopilot, 0, 0, mavlink.MAV_STATE_STANDBY, 3)
    (got,) = mavlink.MAVLink(None, *GCS).parse_buffer(msg.pack(mavlink.MAVLink(None, *src)))
    return got


def feed(live: Liveness, msg: mavlink.MAVLink_message, now: float) -> None:
    live.observe(msg.get_srcSystem(), msg.get_srcComponent(), msg, now)


def test_our_heartbeat_at_1hz() -> None:
    hb = HeartbeatEmitter()
    sent = []
    times = []
    for i in range(0, 1001):  # 10 s, called every 10 ms
        now = i * 0.01
        out = hb.due(now)
        if out:
            times.append(now)
        sent += out
    assert len(sent) == 11 and times == pytest.approx([float(s) for s in range(11)])
    (got,) = mavlink.MAVLink(None, 1, 1).parse_buffer(sent[0].pack(mavlink.MAVLink(None, *GCS)))
    assert (got.type, got.autopilot, got.system_status, got.mavlink_version) == (
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, mavlink.MAV_STATE_ACTIVE, 3)
    assert (got.get_srcSystem(), got.get_srcComponent()) == GCS
    assert hb.next_deadline() == pytest.approx(11.0)


def test_heartbeat_keeps_phase_when_late_and_does_not_burst_after_a_stall() -> None:
    hb = HeartbeatEmitter(HeartbeatSettings(interval_s=1.0))
    assert hb.due(0.0) and not hb.due(0.5)
    assert hb.due(1.3)  # a little late: next still at 2.0
    assert hb.next_deadline() == pytest.approx(2.0)
    assert len(hb.due(9.7)) == 1  # stalled for 7 s: one heartbeat, not seven
    assert hb.next_deadline() == pytest.approx(10.7)
    with pytest.raises(ValueError):
        HeartbeatSettings(interval_s=0)


def test_seen_lost_back() -> None:
    live = Liveness()
    feed(live, heartbeat(), 0.0)
    assert live.next_deadline() == 0.0  # an event is waiting
    assert live.poll(0.0) == [VehicleSeen(1, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_FIXED_WING, 1)]
    for t in (1.0, 2.0, 3.0):
        feed(live, heartbeat(), t)
        assert live.poll(t + 0.5) == []
    assert live.next_deadline() == pytest.approx(6.0)
    assert live.poll(5.99) == []
    assert live.poll(6.0) == [VehicleLost(1, pytest.approx(3.0))]
    assert live.poll(20.0) == []  # lost once, not every poll
    assert live.status(1).lost and live.alive() == ()
    feed(live, heartbeat(), 21.0)
    assert live.poll(21.0) == [VehicleBack(1, pytest.approx(18.0))]
    assert live.alive() == (1,) and not live.status(1).lost


def test_several_vehicles_and_what_is_not_a_vehicle() -> None:
    live = Liveness(LivenessSettings(lost_after_s=5.0))
    feed(live, heartbeat((1, 1)), 0.0)
    feed(live, heartbeat((2, 1), autopilot=mavlink.MAV_AUTOPILOT_PX4, type_=mavlink.MAV_TYPE_QUADROTOR), 0.2)
    # Another ground station, and the camera of vehicle 3: not vehicles.
    feed(live, heartbeat((254, 190), autopilot=mavlink.MAV_AUTOPILOT_INVALID, type_=mavlink.MAV_TYPE_GCS), 0.3)
    feed(live, heartbeat((3, 100), autopilot=mavlink.MAV_AUTOPILOT_INVALID, type_=mavlink.MAV_TYPE_CAMERA), 0.3)
    events = live.poll(0.5)
    assert [e.sysid for e in events] == [1, 2] and events[1].autopilot == mavlink.MAV_AUTOPILOT_PX4
    # The camera of vehicle 1 keeping on does not keep a dead autopilot alive.
    for t in range(1, 7):
        feed(live, heartbeat((1, 100), autopilot=mavlink.MAV_AUTOPILOT_INVALID, type_=mavlink.MAV_TYPE_CAMERA), t)
        feed(live, heartbeat((2, 1), autopilot=mavlink.MAV_AUTOPILOT_PX4, type_=mavlink.MAV_TYPE_QUADROTOR), t)
    assert live.poll(6.0) == [VehicleLost(1, pytest.approx(6.0))]
    everything = Liveness(LivenessSettings(autopilots_only=False))
    feed(everything, heartbeat((254, 190), autopilot=mavlink.MAV_AUTOPILOT_INVALID, type_=mavlink.MAV_TYPE_GCS), 0.0)
    assert [e.sysid for e in everything.poll(0.0)] == [254]


def test_late_heartbeat_does_not_turn_the_clock_back() -> None:
    live = Liveness()
    feed(live, heartbeat(), 10.0)
    feed(live, heartbeat(), 9.0)  # a reordered, older frame delivered late
    assert live.status(1).last_heard == 10.0


def test_scripted_loss_duplication_reordering_and_a_kill() -> None:
    """20 vehicles at 1 Hz over a seeded link with 20 % loss, 10 %
    duplication and up to 300 ms jitter (which reorders); vehicle 7 dies at
    t = 60 s. Lost/back events alternate per vehicle, a loss is reported at
    least 3 s after the last heartbeat, and vehicle 7 is reported lost
    within 3 s of its last delivered heartbeat and never back."""
    rng = random.Random(42)
    arrivals: list[tuple[float, int]] = []
    for sysid in range(1, 21):
        phase = rng.random()
        for k in range(120):
            t = phase + k
            if sysid == 7 and t > 60.0:
                break
            if rng.random() < 0.2:
                continue
            for _ in range(2 if rng.random() < 0.1 else 1):
                arrivals.append((t + 0.3 * rng.random(), sysid))
    arrivals.sort()
    live = Liveness()
    msgs = {sysid: heartbeat((sysid, 1)) for sysid in range(1, 21)}
    events = []
    last_heard = {}
    now = 0.0
    for t, sysid in arrivals:
        while (d := live.next_deadline()) is not None and d <= t:
            now = max(now, d)
            events += [(now, e) for e in live.poll(now)]
        now = t
        feed(live, msgs[sysid], now)
        last_heard[sysid] = max(last_heard.get(sysid, 0.0), now)
        events += [(now, e) for e in live.poll(now)]
    end = 130.0
    events += [(end, e) for e in live.poll(end)]
    assert sorted(e.sysid for _, e in events if isinstance(e, VehicleSeen)) == list(range(1, 21))
    for sysid in range(1, 21):
        mine = [e for _, e in events if e.sysid == sysid and not isinstance(e, VehicleSeen)]
        kinds = [type(e) for e in mine]
        assert all(a is not b for a, b in zip(kinds, kinds[1:])), (sysid, kinds)
        assert all(e.silent_for >= 3.0 - 1e-9 for e in mine if isinstance(e, VehicleLost))
    lost7 = [(t, e) for t, e in events if e.sysid == 7 and isinstance(e, VehicleLost)]
    t7, e7 = lost7[-1]
    assert t7 == pytest.approx(last_heard[7] + 3.0) and t7 < 65.0
    assert not any(isinstance(e, VehicleBack) and e.sysid == 7 and t > t7 for t, e in events)
    # Everyone stopped at t = 120: by t = 130 all are lost, each reported once more.
    assert live.alive() == () and live.next_deadline() is None
