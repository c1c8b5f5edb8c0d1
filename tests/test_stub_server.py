"""The stub's run loop and addresses: a stop wakes it at once, --duration ends it, only usable addresses."""

from __future__ import annotations

import asyncio
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl_stub.datagrams import parse_datagram
from sitl_stub.mavlink_ext import mavlink
from sitl_stub.server import Horizon, NetConfig, RunResult, parse_udp_address, run
from sitl_stub.sim import SimConfig, Simulation
from sitl_stub.world import load_world
from tests.conftest import free_udp_port

ROOT = Path(__file__).resolve().parent.parent
WORLD = load_world("default")
DISCARD = NetConfig(gcs=("127.0.0.1", 9))  # nobody listens: sends succeed and go nowhere


def _run(rate_hz: float, *, speedup: float, duration: float | None = None,
         stop_after: float | None = None) -> tuple[RunResult, float]:
    """A run of one vehicle, and how long it took on the wall clock."""
    sim = Simulation(WORLD, SimConfig(rate_hz=rate_hz))

    async def go() -> RunResult:
        stop = asyncio.Event()
        if stop_after is not None:
            asyncio.get_running_loop().call_later(stop_after, stop.set)
        return await run(sim, DISCARD, speedup=speedup, duration=duration, stop=stop)

    start = time.monotonic()
    result = asyncio.run(go())
    return result, time.monotonic() - start


def test_a_stop_wakes_a_run_whose_next_step_is_seconds_away() -> None:
    result, wall = _run(50.0, speedup=0.002, stop_after=0.1)  # a step every 10 s of wall clock
    assert wall < 1.5
    assert result.sim_time_s == pytest.approx(0.0)


def test_a_duration_shorter_than_one_step_ends_on_the_wall_clock() -> None:
    result, wall = _run(0.001, speedup=1.0, duration=0.3)  # one step is 1000 s
    assert 0.25 < wall < 1.5
    assert result.sim.counters.ticks == 0


@pytest.mark.parametrize("speedup", [0.0, 20.0])
def test_a_duration_ends_on_the_last_step_at_or_before_it(speedup: float) -> None:
    whole, _ = _run(50.0, speedup=speedup, duration=0.2)
    assert whole.sim.counters.ticks == 10 and whole.sim.t == pytest.approx(0.2)
    part, _ = _run(50.0, speedup=speedup, duration=0.21)
    assert part.sim.counters.ticks == 10  # never simulated past the duration


def test_after_a_stall_the_clock_slips_and_the_run_still_ends_on_time() -> None:
    # A 1 s stall of one step at x1 (the machine was busy): the stub does not race through the 49
    # steps it fell behind, it runs at most 25 of them at once and then keeps its pace; the run ends
    # on its last step, with about one loop turn per step (a horizon left 25 steps behind the schedule
    # had the loop spin 0.5 s and 28,000 turns before ending).
    sim = Simulation(WORLD, SimConfig(rate_hz=50.0))
    tick, stamps = sim.tick, []

    def slow_tick():  # type: ignore[no-untyped-def]
        out = tick()
        stamps.append(time.monotonic())
        if sim.counters.ticks == 50:
            time.sleep(1.0)
        return out

    sim.tick = slow_tick  # type: ignore[method-assign]
    turns, behind = [0], []
    cap = Horizon.cap

    def counted(self, target: int, now: float) -> int:  # type: ignore[no-untyped-def]
        turns[0] += 1
        out = cap(self, target, now)
        behind.append(out - sim.counters.ticks)  # the steps the loop is to run back to back from here
        return out

    start = time.monotonic()
    try:
        Horizon.cap = counted  # type: ignore[method-assign]
        asyncio.run(run(sim, DISCARD, speedup=1.0, duration=2.0))
    finally:
        Horizon.cap = cap  # type: ignore[method-assign]
    wall = time.monotonic() - start
    assert sim.counters.ticks == 100
    # How far behind its schedule the loop was, from its own targets rather than a wall-clock window
    # (a 40 ms pause of the test's process under load had pushed the catch-up out of a 50 ms window).
    assert max(behind) == 25  # the 25 caught up, not the 49 it fell behind
    assert 2.4 < wall < 2.8 and stamps[-1] - start > 2.4  # 1 s late, as slipped; not ended early
    assert turns[0] < 300


@pytest.mark.parametrize("speedup, tick_s", [(0.0, 0.0), (20.0, 0.002)])
def test_a_burst_of_requests_is_handled_in_the_step_it_arrived_before(speedup: float, tick_s: float) -> None:
    # asyncio's selector loop reads one datagram per socket per loop iteration, and a busy stub (flat
    # out, or here behind its pace: a 2 ms step due every 1 ms) iterates it once between two turns of
    # physics: 20 requests sent together took 10 steps to be read paced, 250 flat out (25 steps a
    # turn).  Read dry before each turn, all 20 are answered at the step that was next when they came.
    # TIMESYNC's answer carries the simulated time it was handled at (tc1, ns).
    sim = Simulation(WORLD, SimConfig(rate_hz=50.0))
    if tick_s:
        tick = sim.tick

        def slow_tick():  # type: ignore[no-untyped-def]
            time.sleep(tick_s)  # a busy machine
            return tick()

        sim.tick = slow_tick  # type: ignore[method-assign]
    port = free_udp_port()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # room for the telemetry besides
    gcs.bind(("127.0.0.1", port))
    gcs.setblocking(False)
    enc, parser = mavlink.MAVLink(None, 255, 190), mavlink.MAVLink(None)
    parser.robust_parsing = True
    stub: list[tuple[str, int]] = []
    answered: dict[int, int] = {}  # ts1 -> the step it was handled at
    sent_at = [-1]

    async def gcs_side(stop: asyncio.Event) -> None:
        loop = asyncio.get_running_loop()
        try:
            await asyncio.sleep(0.2)  # the run is under way
            sent_at[0] = sim.counters.ticks  # the stub waits in its loop turn's yield: no step till it is back
            for i in range(20):
                gcs.sendto(mavlink.MAVLink_timesync_message(0, 1000 + i).pack(enc), stub[0])
            while len(answered) < 20:
                data = await asyncio.wait_for(loop.sock_recv(gcs, 65535), 5.0)
                for msg in parse_datagram(parser, data)[0]:
                    if msg.get_type() == "TIMESYNC" and msg.ts1 >= 1000:
                        answered[msg.ts1] = round(msg.tc1 / 1e9 * 50.0)
        finally:
            stop.set()

    async def go() -> None:
        stop = asyncio.Event()
        tasks = []

        def ready(endpoints: list) -> None:  # type: ignore[type-arg]
            stub.append(endpoints[0].transport.get_extra_info("sockname"))
            tasks.append(asyncio.get_running_loop().create_task(gcs_side(stop)))

        await run(sim, NetConfig(gcs=("127.0.0.1", port)), speedup=speedup, stop=stop, ready=ready)
        await tasks[0]

    try:
        asyncio.run(go())
    finally:
        gcs.close()
    assert sent_at[0] > 0 and len(answered) == 20
    assert set(answered.values()) == {sent_at[0]}, sorted(answered.values())


def test_sigterm_stops_a_slow_stub_at_once() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--quiet", "--rate", "0.001", "--duration", "600",
                             "--gcs", "udp:127.0.0.1:9"], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and "sitl-stub: world" in proc.stdout.readline()
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert time.monotonic() - sent < 2.0
        assert "simulated in" in proc.stdout.read()  # the summary still comes
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("text, bind, address", [
    ("udp:127.0.0.1:14550", "127.0.0.1", ("127.0.0.1", 14550)),
    ("  udp:localhost:9 ", "127.0.0.1", ("127.0.0.1", 9)),
    ("udp:[::1]:14550", "::1", ("::1", 14550)),
])
def test_the_documented_address_is_resolved_at_start(text: str, bind: str, address: tuple[str, int]) -> None:
    assert parse_udp_address(text, bind) == address


@pytest.mark.parametrize("text, bind, needle", [
    ("udpin:127.0.0.1:14550", "127.0.0.1", "expected udp:HOST:PORT"),
    ("udpout:127.0.0.1:14550", "127.0.0.1", "expected udp:HOST:PORT"),
    ("tcp:127.0.0.1:5760", "127.0.0.1", "expected udp:HOST:PORT"),
    ("udp://127.0.0.1:14550", "127.0.0.1", "expected udp:HOST:PORT"),
    ("127.0.0.1:14550", "127.0.0.1", "expected udp:HOST:PORT"),
    ("udp:127.0.0.1:0", "127.0.0.1", "expected udp:HOST:PORT"),
    ("udp:127.0.0.1", "127.0.0.1", "expected udp:HOST:PORT"),
    ("udp:[::1]:14550", "127.0.0.1", "'::1' has no IPv4 address to send to from --bind 127.0.0.1"),
    ("udp:127.0.0.1:14550", "::1", "'127.0.0.1' has no IPv6 address"),
    ("udp:nosuch.invalid:14550", "127.0.0.1", "'nosuch.invalid' has no IPv4 address"),
    ("udp:a..b:14550", "127.0.0.1", "'a..b' has no IPv4 address"),
    # a laptop's QGC from a stub bound to loopback: every datagram of the flight had failed, said at its end
    ("udp:192.0.2.10:14550", "127.0.0.1", "sends only to this machine (--bind 0.0.0.0 sends off it)"),
    ("udp:[2001:db8::1]:14550", "::1", "sends only to this machine (--bind :: sends off it)"),
])
def test_an_address_this_socket_cannot_send_to_is_refused(text: str, bind: str, needle: str) -> None:
    with pytest.raises(ValueError, match=r"ground-station address") as info:
        parse_udp_address(text, bind)
    assert needle in str(info.value)
