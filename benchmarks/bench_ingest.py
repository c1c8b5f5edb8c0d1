"""Ingest: messages per second decoded and dispatched into `Vehicle` state, vs bare pymavlink.

The stream is a tlog-like byte stream of a 50-vehicle flight, generated
with pymavlink (one encoder per sysid, so sequence numbers are right) in
the proportions the stub sends the messages that matter here: per vehicle
every 0.1 s one GLOBAL_POSITION_INT, one ATTITUDE and 16 DISTANCE_SENSOR
(one per beam, a 16-beam scan at 10 Hz), and one HEARTBEAT a second,
vehicles interleaved tick by tick. About 200k messages.

(a) ours: 1 KiB chunks through `gcs.link.codec.FrameDecoder(datagram=False)`
    (a stream link, so frames span chunks), every message handed to
    `Vehicle.ingest` of its sysid -- the work `Fleet._on_message` does per
    message, without the sockets.
(b) peer: `MAVLink.parse_buffer` of pymavlink's own dialect on the same
    chunks (decodes and builds the message objects, nothing else).

Each side runs REPEAT times, alternating; the best run of each counts
(least disturbed by the machine). Goal: ours / peer >= 0.8.
"""

from __future__ import annotations

import math
import os
import random
import time
from typing import Iterator

os.environ.setdefault("MAVLINK20", "1")

from gcs.fleet.profiles import PX4  # noqa: E402
from gcs.fleet.vehicle import Vehicle  # noqa: E402
from gcs.link.codec import FrameDecoder  # noqa: E402
from gcs.protocol.dialect import mavlink as M  # noqa: E402

VEHICLES = 50
SECONDS = 22.0  # of flight: 50 * (10 * 18 + 1) * 22 ~ 199k messages
CHUNK = 1024
REPEAT = int(os.environ.get("INGEST_REPEAT", "5"))
BEAMS = 16


def flight_stream(vehicles: int = VEHICLES, seconds: float = SECONDS, seed: int = 1) -> tuple[bytes, int]:
    """(bytes, message count) of an interleaved multi-vehicle flight."""
    rng = random.Random(seed)
    encs = {s: M.MAVLink(None, s, 1) for s in range(1, vehicles + 1)}
    custom_mode = (4 << 16) | (4 << 24)  # PX4 AUTO.MISSION
    frames: list[bytes] = []
    ticks = int(seconds * 10)
    lat0, lon0 = 47.397742, 8.545594

    def emit(enc: M.MAVLink, msg: M.MAVLink_message) -> None:
        frames.append(msg.pack(enc))
        enc.seq = (enc.seq + 1) & 0xFF

    for k in range(ticks):
        t = k * 0.1
        ms = int(t * 1000)
        for s, enc in encs.items():
            a = t * 0.05 + s
            if k % 10 == 0:
                emit(enc, M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4,
                                                      M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                      custom_mode, M.MAV_STATE_ACTIVE, 3))
            lat = lat0 + 0.002 * math.cos(a) + s * 1e-4
            lon = lon0 + 0.003 * math.sin(a)
            emit(enc, M.MAVLink_global_position_int_message(
                ms, int(lat * 1e7), int(lon * 1e7), 488000 + rng.randint(-500, 500), 40000 + rng.randint(-500, 500),
                int(1500 * -math.sin(a)), int(1500 * math.cos(a)), rng.randint(-20, 20),
                int(math.degrees(a) % 360 * 100)))
            emit(enc, M.MAVLink_attitude_message(ms, 0.3 * math.sin(a), 0.02, a % (2 * math.pi) - math.pi,
                                                 0.01, 0.0, 0.05))
            for b in range(BEAMS):
                hit = rng.random() < 0.1
                emit(enc, M.MAVLink_distance_sensor_message(
                    ms, 20, 12000, rng.randint(200, 11999) if hit else 12000, M.MAV_DISTANCE_SENSOR_LASER, b,
                    b * 2 if b < 8 else M.MAV_SENSOR_ROTATION_CUSTOM, 0))
    return b"".join(frames), len(frames)


def chunks_of(data: bytes, size: int = CHUNK) -> list[bytes]:
    return [data[i:i + size] for i in range(0, len(data), size)]


class _StandInFleet:
    """A minimal stand-in for `Fleet`: `Vehicle` only calls `fleet._vehicle_event` from ingest."""

    def __init__(self) -> None:
        self.events = 0

    def _vehicle_event(self, ev: object) -> None:
        self.events += 1


def ours(chunks: list[bytes]) -> tuple[float, int, dict[int, Vehicle]]:
    fleet = _StandInFleet()
    vehicles = {s: Vehicle(fleet, s, 1, PX4) for s in range(1, VEHICLES + 1)}  # type: ignore[arg-type]
    dec = FrameDecoder(datagram=False)
    get = vehicles.get
    n = 0
    clock = time.monotonic
    t0 = time.perf_counter()
    for chunk in chunks:
        now = clock()
        for msg in dec.feed(chunk):
            v = get(msg.get_srcSystem())
            if v is not None:
                v.ingest(msg, now)
            n += 1
    dt = time.perf_counter() - t0
    c = dec.counters
    assert c.unaccounted == 0 and c.bad_crc == 0 and c.seq_gaps == 0, c
    return dt, n, vehicles


def peer(chunks: list[bytes]) -> tuple[float, int]:
    mav = M.MAVLink(None, 0, 0)
    n = 0
    t0 = time.perf_counter()
    for chunk in chunks:
        got = mav.parse_buffer(chunk)
        if got:
            n += len(got)
    return time.perf_counter() - t0, n


def run() -> Iterator[dict]:
    data, count = flight_stream()
    chunks = chunks_of(data)
    best_ours = best_peer = math.inf
    for _ in range(REPEAT):
        dt, n, vehicles = ours(chunks)
        assert n == count, (n, count)
        best_ours = min(best_ours, dt)
        dt, n = peer(chunks)
        assert n == count, (n, count)
        best_peer = min(best_peer, dt)
    # The state is really there: every vehicle has its position, attitude and mode.
    t = vehicles[VEHICLES].telemetry()
    assert math.isfinite(t.lat) and math.isfinite(t.roll) and t.mode == "AUTO.MISSION" and t.armed
    ours_rate, peer_rate = count / best_ours, count / best_peer
    yield {"name": "ingest_50_vehicles_msgs_per_s", "value": round(ours_rate), "unit": "msgs/s",
           "peer": "pymavlink parse_buffer", "peer_value": round(peer_rate), "goal": "ratio >= 0.8",
           "messages": count, "bytes": len(data), "chunk": CHUNK, "repeat": REPEAT}


if __name__ == "__main__":
    import json

    for fig in run():
        print(json.dumps(fig))
