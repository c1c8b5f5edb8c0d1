"""Mission uploads to a stub vehicle: `gcs` against MAVSDK, 100 and 500 items, 0 % and 20 % loss.

For every (loss, size) two fresh `sitl_stub` processes are started (px4
habits, plane, the same seed): one for each client. Both clients connect
and see their vehicle, then upload the same items UPLOAD_REPEAT times
(default 5), alternating gcs / MAVSDK with the order swapped every round,
so a busy machine disturbs both alike; the median counts.

* gcs: `Fleet` (udpin link) + `Vehicle.upload_mission`, default
  `TransferSettings` (the dev guide's 1500/250 ms, 5 retries).
* MAVSDK 4.x (native C++ through ctypes): `MissionRaw(system).upload_mission`
  with its own defaults, called in a worker thread of this process.

Reported per case: median and every time, failures (with their errors),
the client's answer time per item request as its stub timed it
(0 % loss only, ``answer_us``: n, median, p90 and mean, from the
request's datagram leaving the stub to the item's arriving, docs/sitl_stub.md; the rest of a round trip is the stub's, the same for
both clients), and retries: ours from the `MissionUpload` machine (`retries`: resends
after our timer ran out; `duplicates`: re-requests answered again), and
from each stub's summary JSON `uploads_ok` / `uploads_failed` and its link
fault stats (frames lost each way). At 20 % loss the stubs re-request an
item after UPLOAD_LOSS_RETRY_MS (default 40 ms, not the dev guide's 250 ms,
which makes a 500-item upload take over a minute). Goal: gcs no slower
than MAVSDK at 0 % loss.

Parts of it: ``UPLOAD_SIZES=100,500``, ``UPLOAD_LOSSES=0,0.2``,
``UPLOAD_REPEAT=5``. The gcs side runs on the loop the `gcs` command uses
(`gcs.event_loop`: uvloop where installed; ``GCS_EVENT_LOOP=asyncio`` for
asyncio's own), reported as ``gcs_loop``.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import statistics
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
from gcs.protocol.dialect import mavlink as M  # noqa: E402
from gcs.protocol.mission import MissionItemInt, MissionUpload  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
REPEAT = int(os.environ.get("UPLOAD_REPEAT", "5"))
SEED = 7
# UPLOAD_SIZES=100,500 UPLOAD_LOSSES=0 to run a part (e.g. while tuning the 0 % case).
SIZES = tuple(int(x) for x in os.environ.get("UPLOAD_SIZES", "100,500").split(","))
LOSSES = tuple(float(x) for x in os.environ.get("UPLOAD_LOSSES", "0,0.2").split(","))
LOOP = loop_name()  # as the CLI runs: GCS_EVENT_LOOP=asyncio|uvloop to choose
LOSS_RETRY_MS = int(os.environ.get("UPLOAD_LOSS_RETRY_MS", "40"))  # 250: the dev guide's (slow: minutes)
HOME_LAT, HOME_LON = 47.397742, 8.545594


class Stub:
    def __init__(self, loss: float, tmp: Path, tag: str, retry_ms: int | None = None) -> None:
        self.port = free_udp_port()
        self.summary = tmp / f"summary-{tag}.json"
        cmd = [sys.executable, "-m", "sitl_stub", "--quiet", "--vehicles", "1", "--autopilot", "px4",
               "--frame", "plane", "--seed", str(SEED), "--gcs", f"udp:127.0.0.1:{self.port}",
               "--summary-json", str(self.summary)]
        if loss:
            cmd += ["--loss", str(loss)]
        if retry_ms:
            cmd += ["--mission-retry-ms", str(retry_ms)]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        if "sitl-stub: world" not in line:
            raise RuntimeError(f"stub did not start: {line}{self.proc.stdout.read() if self.proc.stdout else ''}")

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return json.loads(self.summary.read_text()) if self.summary.exists() else {}


def _items(n: int) -> list[tuple]:
    """(seq, frame, command, current, autocontinue, p1..p4, x, y, z) on a 300 m circle."""
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n
        lat = HOME_LAT + 300 * math.cos(a) / 111_320.0
        lon = HOME_LON + 300 * math.sin(a) / (111_320.0 * math.cos(math.radians(HOME_LAT)))
        out.append((i, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 1 if i == 0 else 0, 1,
                    0.0, 5.0, 0.0, 0.0, int(round(lat * 1e7)), int(round(lon * 1e7)), 40.0 + i % 7))
    return out


# -- the two clients, side by side -------------------------------------------------
def _mavsdk_items(n: int) -> list:
    from mavsdk.plugins.mission_raw import MissionItem

    return [MissionItem(seq=t[0], frame=t[1], command=t[2], current=t[3], autocontinue=t[4], param1=t[5],
                        param2=t[6], param3=t[7], param4=t[8], x=t[9], y=t[10], z=t[11], mission_type=0)
            for t in _items(n)]


def _err(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {getattr(exc, 'result', '') or str(exc)[:120]}"


def case(gcs_port: int, mavsdk_port: int, n: int) -> dict[str, dict]:
    """Both clients up at once (each on its own stub); uploads alternate gcs/MAVSDK, order swapped each round."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw

    ours_items = [MissionItemInt(*t) for t in _items(n)]
    peer_items = _mavsdk_items(n)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    res = {"gcs": {"times": [], "failures": 0, "errors": []}, "mavsdk": {"times": [], "failures": 0, "errors": []}}

    async def main() -> None:
        loop = asyncio.get_running_loop()
        async with Fleet(FleetSettings(connect=(f"udpin:127.0.0.1:{gcs_port}",))) as fleet:
            sdk.add_any_connection_with_handle(f"udpin://127.0.0.1:{mavsdk_port}")
            system = await loop.run_in_executor(None, sdk.first_autopilot, 15.0)
            if system is None:
                raise RuntimeError("MAVSDK saw no autopilot")
            mission = MissionRaw(system)
            v = await fleet.vehicle(1, timeout=15)
            await asyncio.sleep(0.5)  # both sides past discovery
            # Keep the machine of each upload for its counters (Vehicle.upload_mission
            # builds it and runs it through fleet.run_machine; this wrapper only looks).
            machines: list[MissionUpload] = []
            inner = fleet.run_machine

            async def spy(vehicle, machine, progress=None):
                machines.append(machine)
                return await inner(vehicle, machine, progress)

            fleet.run_machine = spy  # type: ignore[method-assign]

            async def ours() -> None:
                t0 = time.perf_counter()
                try:
                    done = await v.upload_mission(ours_items)
                    assert done.count == n
                    res["gcs"]["times"].append(time.perf_counter() - t0)
                except Exception as exc:  # a failed upload counts, and is reported
                    res["gcs"]["failures"] += 1
                    res["gcs"]["errors"].append(_err(exc))

            async def peer() -> None:
                # In a worker thread: the gcs loop keeps reading its own stub meanwhile,
                # as MAVSDK's threads keep reading theirs while gcs uploads.
                t0 = time.perf_counter()
                try:
                    await loop.run_in_executor(None, mission.upload_mission, peer_items)
                    res["mavsdk"]["times"].append(time.perf_counter() - t0)
                except Exception as exc:
                    res["mavsdk"]["failures"] += 1
                    res["mavsdk"]["errors"].append(_err(exc))

            for rep in range(REPEAT):
                for step in ((ours, peer) if rep % 2 == 0 else (peer, ours)):
                    await asyncio.sleep(0.2)
                    await step()
            res["gcs"]["retries"] = sum(m.retries for m in machines)
            res["gcs"]["duplicates"] = sum(m.duplicates for m in machines)

    try:
        run_loop(main())
    finally:
        sdk.destroy()
    return res


def _stub_counters(summary: dict) -> dict:
    v = (summary.get("vehicles") or [{}])[0]
    link = (summary.get("links") or [{}])[0]
    return {"uploads_ok": v.get("uploads_ok"), "uploads_failed": v.get("uploads_failed"),
            "lost_to_client": link.get("faults_out", {}).get("lost"),
            "lost_from_client": link.get("faults_in", {}).get("lost")}


def _ms(ts: list[float]) -> list[float]:
    return [round(t * 1e3, 1) for t in ts]


def run() -> Iterator[dict]:
    with tempfile.TemporaryDirectory(prefix="bench-upload-") as tmp:
        for loss in LOSSES:
            # At 20 % loss about one round trip in three fails, and with the dev guide's
            # 250 ms re-request timer a 500-item upload takes over a minute: by default
            # the stub re-requests after LOSS_RETRY_MS instead (same for both clients).
            retry_ms = None if loss == 0 else LOSS_RETRY_MS
            for n in SIZES:
                print(f"# upload {n} items, loss {loss:.0%}" + (f", stub re-requests after {retry_ms} ms" if retry_ms else ""),
                      file=sys.stderr, flush=True)
                stubs = {c: Stub(loss, Path(tmp), f"{c}-{n}-{loss}", retry_ms) for c in ("gcs", "mavsdk")}
                try:
                    res = case(stubs["gcs"].port, stubs["mavsdk"].port, n)
                finally:
                    summaries = {c: s.stop() for c, s in stubs.items()}
                ours, peer = res["gcs"], res["mavsdk"]
                med = lambda r: round(statistics.median(r["times"]) * 1e3, 1) if r["times"] else None  # noqa: E731
                fig = {"name": f"upload_{n}_items_loss_{int(loss * 100)}pct_median", "value": med(ours),
                       "unit": "ms", "peer": "MAVSDK MissionRaw.upload_mission", "peer_value": med(peer),
                       "repeat": REPEAT, "gcs_loop": LOOP, "stub_mission_retry_ms": retry_ms or 250,
                       "gcs_failures": ours["failures"], "mavsdk_failures": peer["failures"],
                       "gcs_retries": ours.get("retries"), "gcs_rerequests_answered": ours.get("duplicates"),
                       "gcs_times_ms": _ms(ours["times"]), "mavsdk_times_ms": _ms(peer["times"]),
                       "gcs_stub": _stub_counters(summaries["gcs"]), "mavsdk_stub": _stub_counters(summaries["mavsdk"])}
                if ours["errors"] or peer["errors"]:
                    fig["errors"] = {"gcs": ours["errors"], "mavsdk": peer["errors"]}
                if loss == 0:
                    fig["goal"] = "value <= peer_value"
                    # The client's share of each round trip, timed by its stub (request out -> item in):
                    # the stub's own share is the same for both clients.
                    fig["answer_us"] = {c: ((summaries[c].get("links") or [{}])[0]).get("mission_answer_us")
                                        for c in ("gcs", "mavsdk")}
                yield fig


if __name__ == "__main__":
    for fig in run():
        print(json.dumps(fig))
