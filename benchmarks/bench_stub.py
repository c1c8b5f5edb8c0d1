"""sitl_stub capacity: vehicles kept in real time on one core, and the speed-up with 4 vehicles.

Everything a real run does is in the loop: physics at 50 Hz, batched
collision checks and range scans, telemetry at the default rates (PX4
habits: streaming on), MAVLink encoding and UDP sends to a loopback
socket.  Vehicles are airborne, circling (a takeoff, then LOITER), so the
range sensor sees obstacles now and then.
"""

from __future__ import annotations

import asyncio
import socket
from typing import Iterator

from sitl_stub.server import NetConfig
from sitl_stub.server import run as serve
from sitl_stub.sim import SimConfig, Simulation
from sitl_stub.world import load_world


def _fleet(n: int) -> Simulation:
    sim = Simulation(load_world("default"), SimConfig(vehicles=n, frame="plane", autopilot="px4"))
    for v in sim.vehicles:
        v.autopilot.arm(True, True, v.state, 0.0)
        v.autopilot.takeoff(40.0, v.state)
    return sim


def _sink() -> tuple[socket.socket, int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    return s, s.getsockname()[1]


def sim_per_cpu_second(n: int, sim_seconds: float) -> tuple[float, float]:
    """Flat-out run: simulated seconds per CPU second and per wall second."""
    sink, port = _sink()
    sim = _fleet(n)
    # Warm up (takeoff, first scans) outside the measurement.
    asyncio.run(serve(sim, NetConfig(gcs=("127.0.0.1", port)), speedup=0, duration=5.0))
    r = asyncio.run(serve(sim, NetConfig(gcs=("127.0.0.1", port)), speedup=0, duration=5.0 + sim_seconds))
    sink.close()
    return r.sim_time_s / r.cpu_time_s, r.sim_time_s / r.wall_time_s


def realtime_check(n: int, wall_seconds: float) -> tuple[float, float]:
    """At speed-up 1: achieved ratio and the share of one core used."""
    sink, port = _sink()
    sim = _fleet(n)
    r = asyncio.run(serve(sim, NetConfig(gcs=("127.0.0.1", port)), speedup=1.0, duration=wall_seconds))
    sink.close()
    return r.sim_time_s / r.wall_time_s, r.cpu_time_s / r.wall_time_s


def run() -> Iterator[dict]:
    rates = {}
    for n in (10, 50):
        per_cpu, _ = sim_per_cpu_second(n, 20.0 if n <= 10 else 10.0)
        rates[n] = per_cpu
        yield {"name": f"stub_sim_seconds_per_cpu_second_{n}_vehicles", "value": round(per_cpu, 2),
               "unit": "sim s / cpu s"}
    # Cost grows about linearly with vehicles: n * (sim s per cpu s) vehicles fit in one core.
    yield {"name": "stub_vehicles_realtime_one_core", "value": int(50 * rates[50]), "unit": "vehicles",
           "goal": ">= 50"}
    ratio, core = realtime_check(50, 10.0)
    yield {"name": "stub_50_vehicles_realtime_ratio", "value": round(ratio, 3), "unit": "sim s / wall s",
           "goal": ">= 0.99"}
    yield {"name": "stub_50_vehicles_cpu_share", "value": round(core, 3), "unit": "cores"}
    _, wall_rate = sim_per_cpu_second(4, 60.0)
    yield {"name": "stub_speedup_4_vehicles", "value": round(wall_rate, 1), "unit": "x real time",
           "goal": ">= 50"}
