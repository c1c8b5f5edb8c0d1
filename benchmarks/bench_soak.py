"""Soak: 100 stub vehicles at their default rates into one `Fleet` with two links.

Two `sitl_stub` processes of 50 vehicles each (px4 habits: streaming from
the start, about 210 messages/s per vehicle -- 16 DISTANCE_SENSOR beams at
10 Hz, position and attitude at 10 Hz, the rest slower), each sending to
its own port (`--gcs udp:127.0.0.1:P`); the fleet listens on both
(`udpin:127.0.0.1:P1`, `udpin:127.0.0.1:P2`); the second starts at
`--first-sysid 51`: 100 distinct vehicles.

Measured over the soak, after all 100 are discovered (SOAK_SECONDS, default
60 s wall; the issue's full run is 600 s: `SOAK_SECONDS=600`):

* CPU of this (the gcs) process: `time.process_time()` delta / wall delta.
* Latency from datagram to updated `Vehicle` state: the link's transport
  callback is wrapped to stamp `time.monotonic()` when a datagram is handed
  to the link, and a router subscriber added after the fleet's own stamps
  each message once `Vehicle.ingest` has run (subscribers run in order).
  Kept in a fixed histogram (10 us bins), so measuring costs no memory.
  This is the in-process path; the time a datagram waits in the socket
  while the loop is busy shows as event-loop lag (a 10 ms sleeper's
  overshoot), reported next to it.
* Resident memory (VmRSS) at start, middle and end, sampled every 5 s.

The fleet runs on the loop the `gcs` command uses (`gcs.event_loop`,
reported as ``gcs_loop``; ``GCS_EVENT_LOOP=asyncio`` for asyncio's own).
Goals: p99 < 50 ms, RSS < 400 MB and flat.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Iterator

os.environ.setdefault("MAVLINK20", "1")

from gcs.event_loop import loop_name  # noqa: E402
from gcs.event_loop import run as run_loop  # noqa: E402
from gcs.fleet import Fleet, FleetSettings  # noqa: E402
from tests.conftest import free_udp_port  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PER_STUB = 50
BIN_S = 1e-5  # histogram resolution: 10 us
BINS = 50_000  # up to 500 ms; later ones go to the overflow count

def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _start_stub(port: int, offset: int, seconds: float, summary: Path) -> subprocess.Popen:
    args = ["--quiet", "--vehicles", str(PER_STUB), "--autopilot", "px4", "--frame", "plane",
            "--gcs", f"udp:127.0.0.1:{port}", "--duration", str(seconds + 60), "--seed", str(offset + 1),
            "--summary-json", str(summary), "--first-sysid", str(offset + 1)]
    cmd = [sys.executable, "-m", "sitl_stub", *args]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline() if proc.stdout else ""
    if "sitl-stub: world" not in line:
        raise RuntimeError(f"stub did not start: {line}{proc.stdout.read() if proc.stdout else ''}")
    return proc


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Histogram:
    def __init__(self) -> None:
        self.bins = [0] * BINS
        self.n = 0
        self.over = 0
        self.max = 0.0

    def add(self, x: float) -> None:
        i = int(x / BIN_S)
        if i < BINS:
            self.bins[i] += 1
        else:
            self.over += 1
        if x > self.max:
            self.max = x
        self.n += 1

    def quantile(self, q: float) -> float:
        want = q * self.n
        acc = 0
        for i, c in enumerate(self.bins):
            acc += c
            if acc >= want:
                return (i + 1) * BIN_S  # upper edge of the bin
        return self.max


async def soak(ports: tuple[int, int], seconds: float) -> dict:
    settings = FleetSettings(connect=tuple(f"udpin:127.0.0.1:{p}" for p in ports))
    async with Fleet(settings) as fleet:
        vehicles = await fleet.wait_for_vehicles(2 * PER_STUB, timeout=30)
        assert sorted(v.sysid for v in vehicles)[-1] == 2 * PER_STUB
        await asyncio.sleep(2.0)  # past discovery and the first bursts

        lat = Histogram()
        lag = Histogram()
        arrival = [0.0]
        clock = time.monotonic
        measuring = [False]

        for link in fleet.router.links:
            # UDP: the datagram protocol calls the link's handler directly (bound when the
            # link opened), so the stamp goes on the protocol; other transports call on_data.
            dgram = getattr(link.transport, "_t", None)
            host = dgram.get_protocol() if dgram is not None else link.transport
            attr = "datagram_received" if dgram is not None else "on_data"
            inner = getattr(host, attr)

            def stamped(data: bytes, peer: object, inner=inner) -> None:
                arrival[0] = clock()
                inner(data, peer)

            setattr(host, attr, stamped)

        def after_ingest(msg: object, link: object) -> None:  # runs after Fleet._on_message
            if measuring[0]:
                lat.add(clock() - arrival[0])

        fleet.router.subscribe(after_ingest)

        async def lag_probe() -> None:
            while True:
                t0 = clock()
                await asyncio.sleep(0.01)
                if measuring[0]:
                    lag.add(max(0.0, clock() - t0 - 0.01))

        probe = asyncio.create_task(lag_probe())
        received0 = sum(link.counters.received for link in fleet.router.links)
        rss = [(0.0, _rss_mb())]
        measuring[0] = True
        w0, c0 = time.monotonic(), time.process_time()
        while (el := time.monotonic() - w0) < seconds:
            await asyncio.sleep(min(5.0, seconds - el))
            rss.append((round(time.monotonic() - w0, 1), _rss_mb()))
        wall, cpu = time.monotonic() - w0, time.process_time() - c0
        measuring[0] = False
        probe.cancel()
        now = time.monotonic()
        stale = [v.sysid for v in fleet.vehicles.values() if now - v.telemetry().t > 1.0]
        counters = [link.counters for link in fleet.router.links]
        received = sum(c.received for c in counters) - received0
        return {
            "wall_s": wall, "cpu_s": cpu, "received": received, "lat": lat, "lag": lag, "rss": rss,
            "vehicles": len(fleet.vehicles), "stale": stale,
            "seq_gaps": sum(c.seq_gaps for c in counters), "bad_crc": sum(c.bad_crc for c in counters),
            "unaccounted": sum(c.unaccounted for c in counters),
        }


def run() -> Iterator[dict]:
    env = os.environ.get("SOAK_SECONDS")
    seconds = float(env) if env else 60.0
    print(f"# soak: {seconds:.0f} s wall ({'SOAK_SECONDS' if env else 'default; SOAK_SECONDS=600 for the full run'})",
          file=sys.stderr, flush=True)
    ports = (free_udp_port(), free_udp_port())
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as tmp:
        procs = []
        try:
            for k, port in enumerate(ports):
                procs.append(_start_stub(port, k * PER_STUB, seconds, Path(tmp) / f"s{k}.json"))
            r = run_loop(soak(ports, seconds))
        finally:
            for p in procs:
                _stop(p)
    lat, lag, rss = r["lat"], r["lag"], r["rss"]
    mid = rss[len(rss) // 2][1]
    base = {"soak_s": round(r["wall_s"], 1), "soak_seconds_source": "SOAK_SECONDS" if env else "default",
            "gcs_loop": loop_name()}
    yield {"name": "soak_100_vehicles_cpu", "value": round(r["cpu_s"] / r["wall_s"], 3), "unit": "cores",
           "msgs_per_s": round(r["received"] / r["wall_s"]), "vehicles": r["vehicles"],
           "stale_vehicles": r["stale"], "seq_gaps": r["seq_gaps"], "bad_crc": r["bad_crc"],
           "unaccounted_bytes": r["unaccounted"], **base}
    yield {"name": "soak_100_vehicles_latency_p99", "value": round(lat.quantile(0.99) * 1e3, 3), "unit": "ms",
           "goal": "< 50", "p50_ms": round(lat.quantile(0.5) * 1e3, 3), "max_ms": round(lat.max * 1e3, 3),
           "samples": lat.n, "loop_lag_p50_ms": round(lag.quantile(0.5) * 1e3, 2),
           "loop_lag_p99_ms": round(lag.quantile(0.99) * 1e3, 2), "loop_lag_max_ms": round(lag.max * 1e3, 2),
           **base}
    yield {"name": "soak_100_vehicles_rss_end", "value": round(rss[-1][1], 1), "unit": "MB", "goal": "< 400, flat",
           "rss_start_mb": round(rss[0][1], 1), "rss_mid_mb": round(mid, 1), "rss_end_mb": round(rss[-1][1], 1),
           "rss_max_mb": round(max(m for _, m in rss), 1),
           "rss_samples": [[t, round(m, 1)] for t, m in rss], **base}


if __name__ == "__main__":
    import json

    for fig in run():
        print(json.dumps(fig))
