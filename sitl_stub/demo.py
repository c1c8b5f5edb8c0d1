"""The stub's demo: vehicles flying the bundled default world, driven over real MAVLink.

A stand-in for the ground station until `gcs` can fly the whole mission:
a small pymavlink `mavutil` client that knows only the search *area* (as
any operator does, never the obstacles), splits it into one lawnmower
strip per vehicle, uploads the missions with the raw mission protocol,
arms, starts them, watches telemetry and range returns, and prints a
summary.  Its avoidance is naive (turn away from what the range sensor
sees ahead); the ground station's own is the real one.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import BinaryIO

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import shapely  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from .cli import _integer, _nonneg, _positive, _positive_int  # noqa: E402
from .datagrams import parse_datagram  # noqa: E402
from .world import World, WorldError, load_world  # noqa: E402

M = mavutil.mavlink
LANE_SPACING_M = 100.0
LANE_ALT_M = 40.0


def lawnmower(world: World, n: int, spacing: float, alt: float) -> list[list[tuple[float, float, float]]]:
    """One boustrophedon strip per vehicle, in local metres, clipped to the area shrunk by 60 m."""
    area = world.area.buffer(-60.0)
    minx, miny, maxx, maxy = area.bounds
    width = (maxx - minx) / n
    plans = []
    for i in range(n):
        x0 = minx + i * width + spacing / 2
        lanes = []
        x = x0
        while x < minx + (i + 1) * width:
            seg = shapely.intersection(area, shapely.LineString([(x, miny - 1), (x, maxy + 1)]))
            if not seg.is_empty:
                coords = np.asarray(shapely.get_coordinates(seg))
                lanes.append((float(coords[:, 1].min()), float(coords[:, 1].max()), x))
            x += spacing
        wps = []
        for k, (y0, y1, lx) in enumerate(lanes):
            ys = (y0, y1) if k % 2 == 0 else (y1, y0)
            wps += [(lx, ys[0], alt), (lx, ys[1], alt)]
        plans.append(wps)
    return plans


def mission_items(world: World, wps: list[tuple[float, float, float]], autopilot: str) -> list[tuple]:
    """(frame, command, p1..p4, lat_e7, lon_e7, alt) rows: takeoff, the strip, RTL."""
    xs = np.array([w[0] for w in wps])
    ys = np.array([w[1] for w in wps])
    lon, lat = world.frame.to_lonlat(xs, ys)
    rows = []
    if autopilot == "ardupilot":
        rows.append((M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 0.0))  # item 0: home
    rows.append((M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, wps[0][2]))
    for (x, y, alt), lo, la in zip(wps, np.atleast_1d(lon), np.atleast_1d(lat)):
        rows.append((M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 10, 0, math.nan,
                     int(round(la * 1e7)), int(round(lo * 1e7)), alt))
    rows.append((M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0.0))
    return rows


def beam_angle(msg) -> float:
    """A DISTANCE_SENSOR's direction from the nose, deg clockwise: the enum or the quaternion's yaw."""
    if msg.orientation == M.MAV_SENSOR_ROTATION_CUSTOM:
        w, _, _, z = msg.quaternion
        return round(math.degrees(2 * math.atan2(z, w)), 1) % 360.0
    return (45.0 * msg.orientation) % 360.0


class Avoider:
    """The demo's naive reactive avoidance: turn away from what the range sensor sees ahead.

    Not the ground station's planner (that replans paths around mapped
    obstacles); just enough to keep blind lawnmower lanes from ending in a
    wall.  An obstacle nearer than ``trigger_m`` within 50 deg of the nose
    sends the vehicle (GUIDED / reposition) to a point off to the freer
    side; once the view ahead has stayed clear for a while it resumes the
    mission where it was.

    ``trigger_m`` 90: at 119 (nearly the sensor's reach) the planes turned
    away from everything 100 m off, flew circles in the open, and in three
    of six flights never came near the barn and the silo; at 70 one or two
    of four crashed in each of three flights, at 80-90 none in nine.
    """

    def __init__(self, client: "Client", world: World, clock, trigger_m: float = 90.0) -> None:
        self.client = client
        self.world = world
        self.clock = clock  # simulated seconds (the vehicles' message time)
        self.trigger = trigger_m
        self.avoiding: dict[int, tuple[float, float]] = {}  # sysid -> (turn started, view ahead last blocked)
        self.events = 0
        self.turns_on_item: dict[int, tuple[int, int]] = {}  # sysid -> (seq, turns while flying to it)
        self.skipped = 0

    def _sector(self, sysid: int, lo: float, hi: float) -> float:
        vals = [d for a, d in self.client.beams.get(sysid, {}).items() if lo <= ((a + 180) % 360) - 180 <= hi]
        return min(vals) if vals else math.inf

    def step(self, sysid: int) -> None:
        c = self.client
        if sysid not in c.pos or sysid not in c.heading:
            return
        seq = c.current.get(sysid, (0, 0, 0))[0]
        if seq < 1 and sysid not in self.avoiding:
            return  # still taking off: the climb-out heading is the stub's to choose
        ahead = self._sector(sysid, -50, 50)
        now = self.clock()
        if ahead < self.trigger:
            if sysid not in self.avoiding:
                left, right = self._sector(sysid, -135, -60), self._sector(sysid, 60, 135)
                turn = -120.0 if left > right else 120.0
                hdg = math.radians(c.heading[sysid] + turn)
                lat, lon, alt = c.pos[sysid]
                x, y = (float(a) for a in self.world.frame.to_enu(lon, lat))
                tlon, tlat = (float(a) for a in self.world.frame.to_lonlat(x + 250 * math.sin(hdg),
                                                                           y + 250 * math.cos(hdg)))
                c.conn.mav.command_int_send(sysid, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION,
                                            0, 0, -1, 0, 0, math.nan, int(tlat * 1e7), int(tlon * 1e7), alt)
                self.events += 1
                self.avoiding[sysid] = (now, now)
            elif now - self.avoiding[sysid][0] > 6.0:  # still blocked after the turn: turn again
                del self.avoiding[sysid]
                self.step(sysid)
                return
            else:
                self.avoiding[sysid] = (self.avoiding[sysid][0], now)
        elif sysid in self.avoiding and now - self.avoiding[sysid][0] > 8.0 and now - self.avoiding[sysid][1] > 3.0:
            del self.avoiding[sysid]
            last_seq, turns = self.turns_on_item.get(sysid, (-1, 0))
            turns = turns + 1 if last_seq == seq else 1
            self.turns_on_item[sysid] = (seq, turns)
            if turns >= 4:  # this waypoint is behind something we keep turning away from: give it up
                c.conn.mav.command_long_send(sysid, 1, M.MAV_CMD_DO_SET_MISSION_CURRENT, 0, seq + 1, 0, 0, 0, 0, 0, 0)
                self.skipped += 1
            self._resume(sysid)

    def _resume(self, sysid: int) -> None:
        """Back to the mission after a turn; or, its mission done, to the return home (MISSION_START on a
        finished mission had left a plane loitering where the demo ended, "mission done")."""
        done = self.client.current.get(sysid, (0, 0, 0))[2] == M.MISSION_STATE_COMPLETE
        cmd = M.MAV_CMD_NAV_RETURN_TO_LAUNCH if done else M.MAV_CMD_MISSION_START
        self.client.conn.mav.command_long_send(sysid, 1, cmd, 0, 0, 0, 0, 0, 0, 0, 0)

    def release(self) -> None:
        """Send home the finished vehicles still in an avoidance turn as the demo ends: its end came
        before their resume, and left them loitering where they turned."""
        for sysid in list(self.avoiding):
            del self.avoiding[sysid]
            if self.client.current.get(sysid, (0, 0, 0))[2] == M.MISSION_STATE_COMPLETE:
                self._resume(sysid)


class Client:
    """Just enough of a ground station, on mavutil, for the demo."""

    def __init__(self, url: str) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        try:  # room for a burst: what overflows the default 208 KiB is dropped, from the tlog too
            self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        except (AttributeError, OSError):
            pass
        self.pos: dict[int, tuple[float, float, float]] = {}
        self.current: dict[int, tuple[int, int, int]] = {}
        self.returns: dict[int, int] = {}
        self.texts: list[tuple[int, str]] = []
        self.beams: dict[int, dict[float, float]] = {}  # sysid -> beam angle (deg, from the nose) -> metres
        self.heading: dict[int, float] = {}
        # parsed from the last datagram, not yet tracked
        self.unread: collections.deque[mavutil.mavlink.MAVLink_message] = collections.deque()
        self.rx_bad = 0  # damaged pieces of datagrams dropped: bad CRC or length, garbage, a frame cut short
        # The simulated clock, as the vehicles' messages tell it: the avoidance's timers are simulated
        # seconds of what it has read, and a stub that falls behind x speedup (its summary says what it
        # reached) leaves the wall clock's estimate ahead of the flight.
        self.sim_s = 0.0
        self.tlog: BinaryIO | None = None  # mavutil's UDP link does not write its logfile: we do

    def pump(self, timeout: float = 0.05, want: list[str] | None = None, cond=None):
        # A datagram at a time: mavutil's UDP recv_msg reads one for every message it returns, so a
        # demo that fell behind kept its backlog (seconds of flight) in the parser's buffer, unseen on
        # the socket, and paid mavutil's bookkeeping (a copy of most messages) on top of the parsing.
        end = time.monotonic() + timeout
        while True:
            while not self.unread:
                if self._read():
                    continue
                left = end - time.monotonic()
                if left <= 0:
                    return None
                select.select([self.conn.port], [], [], left)
            msg = self.unread.popleft()
            self._track(msg)
            if want and msg.get_type() in want and (cond is None or cond(msg)):
                return msg
            if time.monotonic() >= end:
                return None

    def drain(self) -> None:
        """Track what has arrived and not been read yet: the parsed rest of the last datagram and
        what waits on the socket (after the stub stopped, the flight's last telemetry)."""
        while True:
            while self.unread:
                self._track(self.unread.popleft())
            if not self._read():
                return

    def _read(self) -> bool:
        """Parse the next datagram waiting on the socket into `unread`; False when none waits.

        Each datagram on its own (see `datagrams`): fed on into mavutil's parser, a frame cut short
        at the end of one took the next datagram's first frame with it.  Damaged pieces are counted
        in `rx_bad` and kept out of `unread` and so out of the tlog, as mavutil keeps BAD_DATA out
        of its own logs.
        """
        data = self.conn.recv()  # mavutil's UDP link notes the sender here (its replies go there)
        if not data:
            return False
        msgs, cut = parse_datagram(self.conn.mav, data)
        self.rx_bad += cut
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.rx_bad += 1
            else:
                self.unread.append(msg)
        return True

    def _track(self, msg) -> None:
        if self.tlog is not None:  # the standard tlog record: big-endian microseconds, then the frame
            self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())
        kind, src = msg.get_type(), msg.get_srcSystem()
        if kind == "GLOBAL_POSITION_INT":
            self.pos[src] = (msg.lat * 1e-7, msg.lon * 1e-7, msg.relative_alt / 1000.0)
            self.sim_s = max(self.sim_s, msg.time_boot_ms / 1000.0)
        elif kind == "MISSION_CURRENT":
            self.current[src] = (msg.seq, msg.total, msg.mission_state)
        elif kind == "DISTANCE_SENSOR":
            angle = beam_angle(msg)
            hit = msg.current_distance < msg.max_distance
            self.beams.setdefault(src, {})[angle] = msg.current_distance / 100.0 if hit else math.inf
            if hit:
                self.returns[src] = self.returns.get(src, 0) + 1
        elif kind == "VFR_HUD":
            self.heading[src] = float(msg.heading)
        elif kind == "STATUSTEXT":
            self.texts.append((src, msg.text))

    def command(self, sysid: int, cmd: int, *params: float, tries: int = 20) -> int:
        result = -1
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(tries):
            self.conn.mav.command_long_send(sysid, 1, cmd, attempt, *p)
            ack = self.pump(1.0, ["COMMAND_ACK"], lambda m: m.command == cmd and m.get_srcSystem() == sysid)
            if ack is None:
                continue
            result = ack.result
            if result == M.MAV_RESULT_ACCEPTED:
                return result
            time.sleep(0.3)  # e.g. ArduPilot's pre-arm checks: try again shortly
        return result

    def upload(self, sysid: int, rows: list[tuple]) -> bool:
        self.conn.mav.mission_count_send(sysid, 1, len(rows), M.MAV_MISSION_TYPE_MISSION)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            msg = self.pump(1.5, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                            lambda m: m.get_srcSystem() == sysid)
            if msg is None:
                self.conn.mav.mission_count_send(sysid, 1, len(rows), M.MAV_MISSION_TYPE_MISSION)
                continue
            if msg.get_type() == "MISSION_ACK":
                return msg.type == M.MAV_MISSION_ACCEPTED
            frame, cmd, p1, p2, p3, p4, x, y, z = rows[msg.seq]
            self.conn.mav.mission_item_int_send(sysid, 1, msg.seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z,
                                                M.MAV_MISSION_TYPE_MISSION)
        return False


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sitl_stub.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", default="default", help="a bundled world's name or a world GeoJSON (default: default)")
    ap.add_argument("--vehicles", type=_positive_int, default=4, help="one lawnmower strip each (default 4)")
    ap.add_argument("--frame", choices=("plane", "copter"), default="plane",
                    help="plane (default) or copter; the naive avoidance is tuned for planes: copters give up "
                         "waypoints behind obstacles and map less (one flight: 5 of 6 found, mean IoU 0.59)")
    ap.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    ap.add_argument("--speedup", type=_nonneg, default=20.0, help="times real time (0: as fast as it goes; default 20)")
    ap.add_argument("--max-sim-time", type=_positive, default=900.0, help="stop after this many simulated seconds")
    # Port 0 by default: a fixed 14550 heard any autopilot or stub already sending there, and flew it.
    ap.add_argument("--port", type=_integer("a UDP port, 0..65535", 0, 65535), default=0,
                    help="UDP port the demo listens on for its stub (default 0: any free one)")
    ap.add_argument("--avoid-m", type=_nonneg, default=90.0,
                    help="turn away from anything the range sensor sees nearer than this within 50 deg of the nose")
    ap.add_argument("--tlog", type=Path, default=None,
                    help="record every message received to this .tlog (what `gcs replay` maps from)")
    args = ap.parse_args(argv)

    try:
        world = load_world(args.world)
    except (WorldError, OSError) as e:
        ap.error(f"--world {args.world}: {e}")
    if not all(lawnmower(world, 1, LANE_SPACING_M, LANE_ALT_M)):
        ap.error(f"--world {args.world}: the search area is too small for one {LANE_SPACING_M:g} m lane "
                 "60 m inside its edge")
    # A strip narrower than half a lane spacing may hold no lane (each strip's first lies half a spacing in).
    x0, _, x1, _ = world.area.buffer(-60.0).bounds
    upper = int(2 * (x1 - x0) / LANE_SPACING_M) + 1
    plans = lawnmower(world, args.vehicles, LANE_SPACING_M, LANE_ALT_M) if args.vehicles <= upper else []
    if not plans or not all(plans):
        most = next(n for n in range(min(args.vehicles, upper), 0, -1)
                    if all(lawnmower(world, n, LANE_SPACING_M, LANE_ALT_M)))
        ap.error(f"--vehicles {args.vehicles}: world '{world.name}' has room for at most {most} "
                 f"(one {LANE_SPACING_M:g} m lane each at least)")
    try:
        if args.port:
            # Asked first without SO_REUSEADDR, which mavutil sets: a mavutil tool holding the port (MAVProxy)
            # would otherwise share it, each taking part of the datagrams.
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.bind(("127.0.0.1", args.port))
        client = Client(f"udpin:127.0.0.1:{args.port}")
    except OSError as e:
        ap.error(f"--port {args.port}: cannot listen on 127.0.0.1:{args.port} ({e.strerror or e}); "
                 "a ground station or another stub may hold it: --port 0 takes any free one")
    port = client.conn.port.getsockname()[1]
    scratch = tempfile.TemporaryDirectory(prefix="stub-demo-")  # the stub's summary, read at the end
    summary_path = Path(scratch.name) / "summary.json"
    cmd = [sys.executable, "-m", "sitl_stub", "--world", args.world, "--vehicles", str(args.vehicles),
           "--frame", args.frame, "--autopilot", args.autopilot, "--speedup", str(args.speedup),
           "--gcs", f"udp:127.0.0.1:{port}", "--quiet", "--summary-json", str(summary_path),
           "--streams", "on"]
    print(f"demo: {args.vehicles} {args.autopilot} {args.frame}s over world '{world.name}' "
          f"({world.area.area / 1e6:.2f} km^2), x{args.speedup:g} real time, on udp port {port}", flush=True)
    if args.tlog is not None:
        try:
            args.tlog.parent.mkdir(parents=True, exist_ok=True)
            client.tlog = args.tlog.open("wb")
        except OSError as e:
            ap.error(f"--tlog {args.tlog}: cannot write it ({e.strerror or e})")
    stub = subprocess.Popen(cmd)
    interrupted = False
    terminated: list[int] = []

    def _terminate(signum: int, _frame: object) -> None:
        # SIGTERM (`kill`, a service manager) ends the flight as Ctrl-C does. By default it killed the
        # demo alone: its stub flew on, orphaned, and the tlog lost its unwritten tail.
        terminated.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    avoider: Avoider | None = None
    try:
        seen: set[int] = set()
        while len(seen) < args.vehicles:
            hb = client.pump(5.0, ["HEARTBEAT"])
            if hb is None:
                print("demo: the stub sent no heartbeat within 5 s", file=sys.stderr)
                return 1
            seen.add(hb.get_srcSystem())
        for sysid, wps in enumerate(plans, start=1):
            rows = mission_items(world, wps, args.autopilot)
            ok = client.upload(sysid, rows)
            print(f"demo: vehicle {sysid}: mission of {len(rows)} items {'uploaded' if ok else 'FAILED'}",
                  flush=True)
        for sysid in range(1, args.vehicles + 1):
            r = client.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            r2 = client.command(sysid, M.MAV_CMD_MISSION_START)
            print(f"demo: vehicle {sysid}: arm {'ok' if r == 0 else r}, start {'ok' if r2 == 0 else r2}", flush=True)
        last_print = 0.0
        avoider = Avoider(client, world, lambda: client.sim_s, args.avoid_m)
        while True:
            # 5 ms of wall time is 0.1 s of flight at x20 (20 ms was 0.4 s: 6 m before a turn begins)
            client.pump(0.005)
            for sysid in range(1, args.vehicles + 1):
                avoider.step(sysid)
            sim_t = client.sim_s
            crashed = {src for src, text in client.texts if "Crash" in text}
            done = [s for s, c in client.current.items() if c[2] == M.MISSION_STATE_COMPLETE or s in crashed]
            if time.monotonic() - last_print > 2.0:
                last_print = time.monotonic()
                parts = [f"{s}:{c[0]}/{c[1]}" for s, c in sorted(client.current.items())]
                print(f"demo: ~{sim_t:5.0f} s  items {' '.join(parts)}  range returns "
                      f"{sum(client.returns.values())}", flush=True)
            if len(done) == args.vehicles or sim_t > args.max_sim_time or stub.poll() is not None:
                avoider.release()
                client.pump(0.3)  # the stub takes the commands before it is stopped
                break
    except KeyboardInterrupt:  # the operator stopped the flight: keep what was recorded, and say so
        interrupted = True
        print(f"\ndemo: {'terminated' if terminated else 'interrupted'} at ~{client.sim_s:.0f} s simulated; "
              "stopping the stub", flush=True)
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second one must not cut the stopping short
        if stub.poll() is None:
            stub.send_signal(2)
            try:
                stub.wait(15)
            except subprocess.TimeoutExpired:
                stub.kill()
        client.drain()  # into the tlog too: nothing received is lost
    crashes = [t for t in client.texts if "Crash" in t[1]]
    turns = f"{avoider.events} avoidance turns, {avoider.skipped} waypoints given up; " if avoider else ""
    print(f"demo: {sum(client.returns.values())} range returns received; {turns}"
          f"{len(crashes)} vehicle(s) reported a crash")
    if client.rx_bad:  # the stub's --corrupt fault, or a sick link: what was lost is only these pieces
        print(f"demo: {client.rx_bad} damaged frame(s) or datagram tail(s) received and dropped")
    if crashes and args.speedup > 5:
        # Beside two CPU hogs, 2-4 of 4 planes crashed in every flight while this client read a datagram
        # per message (its backlog hid in mavutil's buffer) and the stub ran 25 steps between looks at
        # its sockets; none in 10 since.  A machine too busy for the stub's pace can still do it.
        print(f"demo: at x{args.speedup:g} a busy machine's pauses are {args.speedup:g} times longer in flight and "
              f"the avoidance turns late; --speedup {args.speedup / 2:g} gives it more time", flush=True)
    s = json.loads(summary_path.read_text()) if summary_path.exists() else None
    scratch.cleanup()
    if s is not None:
        sent = sum(link["tx_messages"] for link in s["links"])  # telemetry and replies: the links' own count
        print(f"demo: stub ran {s['sim_time_s']:.0f} s simulated in {s['wall_time_s']:.1f} s wall "
              f"(x{s['speedup']:.1f}), {sent} messages sent")
    if client.tlog is not None:
        client.tlog.close()
        print(f"demo: telemetry recorded in {args.tlog}")
        if interrupted:
            print(f"demo: map the flight so far with: gcs replay {args.tlog} --out DIR")
    return 128 + signal.SIGTERM if terminated else 130 if interrupted else 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # before the flight started (or a second Ctrl-C while stopping)
        sys.exit(130)
