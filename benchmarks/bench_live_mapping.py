"""Live mapping on a running fleet: what it costs the event loop, with the builder on its thread and inline.

The flight of the mapping tests (tests/mapping_flight.py: five stub
copters orbit the `default` world's obstacle clusters, x10 real time) is
flown twice, with a `LiveMapper` attached: once as `gcs` runs it (the map
builder on its `MappingThread`), once with the builder inline in the
router's callback, as it ran before. Reported for each:

* the event loop's lag: how late a 10 ms sleeper wakes (p50, p99, max,
  and when in the flight the max was); every datagram of every link waits
  at least that long;
* the time the mapper's message handler holds the loop per message (p99,
  max): the tracker alone with the thread; tracker, refits and fusions
  inline;
* the worker's backlog at the end of the flight and the final map's size.

Figures are wall-clock on a shared 2-core machine: the stub takes one
core, so the mapping thread and the loop share the other. The flight
harness runs the fleet with `asyncio.run` (asyncio's own loop, reported as
``gcs_loop``), in both runs alike.
"""

from __future__ import annotations

import asyncio
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gcs.fleet.mapping import LiveMapper
from tests.mapping_flight import fly_world

SPEEDUP = float(os.environ.get("LIVE_MAPPING_SPEEDUP", "10"))


def _flight(thread: bool, out: Path) -> dict[str, Any]:
    lags: list[float] = []
    stamps: list[float] = []
    holds: list[float] = []
    mappers: list[LiveMapper] = []

    async def sampler() -> None:
        while True:
            t = time.perf_counter()
            await asyncio.sleep(0.01)
            lags.append(time.perf_counter() - t - 0.01)
            stamps.append(t)

    def on_fleet(fleet: Any) -> None:
        mapper = LiveMapper.attach(fleet, thread=thread)
        feed = mapper.session.feed

        def timed(sysid: int, msg: Any) -> None:
            t = time.perf_counter()
            try:
                feed(sysid, msg)
            finally:
                holds.append(time.perf_counter() - t)

        mapper.session.feed = timed  # type: ignore[method-assign]
        mappers.append(mapper)
        asyncio.get_running_loop().create_task(sampler())

    _, info = fly_world("default", out, frame="copter", speedup=SPEEDUP, on_fleet=on_fleet)
    (mapper,) = mappers
    backlog = mapper.worker.backlog if mapper.worker is not None else 0
    t0 = time.perf_counter()
    mapper.fuse(final=True)
    final_s = time.perf_counter() - t0
    mapper.close()
    lag, hold = np.array(lags) * 1e3, np.array(holds) * 1e3
    return {"lag_p50": float(np.percentile(lag, 50)), "lag_p99": float(np.percentile(lag, 99)),
            "lag_max": float(lag.max()), "lag_max_at_s": float(stamps[int(lag.argmax())] - stamps[0]),
            "flight_s": float(stamps[-1] - stamps[0]), "hold_p99": float(np.percentile(hold, 99)), "hold_max": float(hold.max()),
            "messages": len(holds), "backlog_at_end": backlog, "final_fuse_s": final_s,
            "obstacles": len(mapper.map_geojson()["features"]), "errors": mapper.errors,
            "orbits_done": sum(info["orbits_done"].values())}


def run() -> Iterator[dict[str, Any]]:
    with tempfile.TemporaryDirectory(prefix="bench-live-mapping-") as tmp:
        res = {mode: _flight(mode == "thread", Path(tmp) / mode) for mode in ("thread", "inline")}
    r, i = res["thread"], res["inline"]
    extra = {"gcs_loop": "asyncio", "speedup": SPEEDUP, "messages": r["messages"], "backlog_at_end": r["backlog_at_end"],
             "obstacles": r["obstacles"], "errors": r["errors"], "orbits_done": r["orbits_done"],
             "final_fuse_s": round(r["final_fuse_s"], 2)}
    yield {"name": "live_mapping_loop_lag_p99", "value": round(r["lag_p99"], 2), "unit": "ms",
           "peer": "builder inline in the router callback", "peer_value": round(i["lag_p99"], 2),
           "ratio": round(r["lag_p99"] / i["lag_p99"], 3) if i["lag_p99"] > 0 else None,
           "p50_ms": round(r["lag_p50"], 2), "max_ms": round(r["lag_max"], 2),
           "max_at_s": round(r["lag_max_at_s"], 1), "flight_s": round(r["flight_s"], 1),
           "inline_p50_ms": round(i["lag_p50"], 2), "inline_max_ms": round(i["lag_max"], 2),
           "inline_max_at_s": round(i["lag_max_at_s"], 1), **extra}
    yield {"name": "live_mapping_handler_hold_max", "value": round(r["hold_max"], 2), "unit": "ms per message",
           "peer": "builder inline in the router callback", "peer_value": round(i["hold_max"], 2),
           "ratio": round(r["hold_max"] / i["hold_max"], 3) if i["hold_max"] > 0 else None,
           "p99_ms": round(r["hold_p99"], 3), "inline_p99_ms": round(i["hold_p99"], 3)}
