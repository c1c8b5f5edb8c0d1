"""The stub on the network: UDP endpoints, fault injection, signing and the run loop.

Two ways to put vehicles on the network (README "Connecting"):

* ``--gcs udp:HOST:PORT``: every vehicle talks through one socket to one
  ground-station address, like a radio network; incoming frames are routed
  by ``target_system`` (0 = every vehicle).
* ``--base-port P``: vehicle *i* (sysid i) listens on its own port P+i-1,
  like PX4 multi-vehicle SITL, and answers whoever last sent to it.

The flight runs in simulated time (K times faster than the wall clock at
``--speedup K``); the radio runs on the wall clock: fault latencies and the
mission protocol's timeouts are real milliseconds, so a ground station's
retries behave the same at any speed-up.
"""

from __future__ import annotations

import asyncio
import errno
import hashlib
import ipaddress
import math
import signal
import socket
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .datagrams import parse_datagram, reset_parser
from .faults import FaultConfig, FaultyChannel
from .mavlink_ext import mavlink
from .sim import Simulation
from .vehicle import COMPONENT_ID, SimVehicle

M = mavlink
MAX_DATAGRAM = 1200  # bytes of frames packed into one datagram
MAX_TICKS_PER_TURN = 25  # flat out (--speedup 0): physics steps between two looks at the sockets
MAX_LAG_TICKS = 25  # paced: further behind the schedule than this, the clock slips (see `run`)
MAX_READ_PER_TURN = 1000  # datagrams read from one socket between two steps: a flood must not stop the flight
SIGNING_EPOCH = 1420070400  # 2015-01-01T00:00:00Z, MAVLink 2 signing timestamps count from here


def signing_timestamp_now() -> int:
    return int((time.time() - SIGNING_EPOCH) * 1e5)  # 10 microsecond units


def parse_signing_key(text: str) -> bytes:
    """64 hex digits are the key itself; anything else is a passphrase (SHA-256, as MAVProxy does)."""
    t = text.strip()
    if len(t) == 64:
        try:
            return bytes.fromhex(t)
        except ValueError:
            pass
    return hashlib.sha256(t.encode()).digest()


def parse_udp_address(text: str, bind: str = "127.0.0.1") -> tuple[str, int]:
    """``udp:HOST:PORT`` (an IPv6 HOST in brackets) to the address a socket bound to ``bind`` sends to.

    Only that form: mavutil's ``udpin:`` or ``tcp:`` name a way of connecting
    this one sending socket cannot take.  The host is resolved here, once,
    because a name that does not resolve would fail every datagram in silence.
    """
    scheme, _, rest = text.strip().partition(":")
    host, _, port = rest.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if scheme != "udp" or not host or "/" in host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"bad ground-station address {text!r}: expected udp:HOST:PORT, e.g. udp:127.0.0.1:14550")
    family = address_family(bind)
    try:
        info = socket.getaddrinfo(host, int(port), family, socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as exc:
        version = "IPv6" if family == socket.AF_INET6 else "IPv4"
        raise ValueError(f"ground-station address {text!r}: {host!r} has no {version} address to send to from "
                         f"--bind {bind} ({getattr(exc, 'strerror', None) or exc})") from None
    target = info[0][4]
    _check_can_send(text, bind, family, target)
    return target[0], target[1]


def _check_can_send(text: str, bind: str, family: int, target: tuple) -> None:
    """Refuse what every datagram of the flight would fail on, said once at start instead of at the end:
    another machine from a loopback ``bind`` (EINVAL on each send), a broadcast address (EACCES).
    Anything else a throwaway socket's connect() reports (no route yet) is left to the run: the
    network may come up, and the run counts what fails."""
    bind_sa = socket.getaddrinfo(bind, 0, family, socket.SOCK_DGRAM)[0][4]  # keeps an IPv6 scope id
    anywhere = "::" if family == socket.AF_INET6 else "0.0.0.0"
    if _is_loopback(bind_sa[0]) and not _is_loopback(target[0]):  # decided here: no route is needed to see it
        raise ValueError(f"ground-station address {text!r}: a socket bound to --bind {bind} sends only to this "
                         f"machine (--bind {anywhere} sends off it)")
    with socket.socket(family, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(bind_sa)
        except OSError as exc:
            raise ValueError(f"--bind {bind}: not an address of this machine ({exc.strerror or exc})") from None
        try:
            probe.connect(target)
        except OSError as exc:
            if exc.errno in (errno.EINVAL, errno.EACCES):
                raise ValueError(f"ground-station address {text!r}: a socket bound to --bind {bind} cannot send "
                                 f"there ({exc.strerror or exc})") from None


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.partition("%")[0]).is_loopback
    except ValueError:
        return False


def address_family(bind: str) -> int:
    """The address family of the socket that will be bound to ``bind``."""
    try:
        return socket.getaddrinfo(bind, 0, type=socket.SOCK_DGRAM)[0][0]
    except (OSError, UnicodeError) as exc:
        raise ValueError(f"--bind {bind!r}: not a local address ({getattr(exc, 'strerror', None) or exc})") from None


def udp_text(address: tuple[str, int]) -> str:
    """``HOST:PORT`` as a connection string writes it (an IPv6 host in brackets)."""
    host, port = address
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


@dataclass
class LinkStats:
    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0
    rx_bad: int = 0  # bad CRC, bad length, garbage
    rx_unknown: int = 0
    rx_bad_signature: int = 0
    rx_unsigned_rejected: int = 0
    tx_messages: int = 0
    tx_datagrams: int = 0
    tx_bytes: int = 0
    tx_no_peer: int = 0  # messages dropped because nobody has spoken to a listening port yet
    send_errors: int = 0  # datagrams the OS refused to send
    last_send_error: str = ""
    handler_errors: int = 0  # a message our vehicle code could not digest (a stub bug: logged once)


_REQUEST_IDS = (M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT)
_ITEM_IDS = (M.MAVLINK_MSG_ID_MISSION_ITEM, M.MAVLINK_MSG_ID_MISSION_ITEM_INT)


def _mission_key(frame: bytes) -> tuple[bool, int, int] | None:
    """(is a request, vehicle sysid, seq) when ``frame`` starts with a MISSION_REQUEST(_INT) (sent by
    the vehicle) or a MISSION_ITEM(_INT) (sent to it), else None.  Wire order puts a request's seq
    first, and an item's seq at byte 28 and target_system at 32 (after params, x, y, z)."""
    # Every frame the stub sends passes here: the id decides before anything is sliced.
    if len(frame) >= 10 and frame[0] == 0xFD:
        msg_id, sysid, start = frame[7] | (frame[8] << 8) | (frame[9] << 16), frame[5], 10
    elif len(frame) >= 6 and frame[0] == 0xFE:
        msg_id, sysid, start = frame[5], frame[3], 6
    else:
        return None
    request = msg_id in _REQUEST_IDS
    if not request and msg_id not in _ITEM_IDS:
        return None
    payload = frame[start:start + frame[1]].ljust(34, b"\0")  # MAVLink 2 cuts trailing zero bytes
    if request:
        return True, sysid, payload[0] | (payload[1] << 8)
    return False, payload[32], payload[28] | (payload[29] << 8)


def answer_summary(times: deque[float]) -> dict | None:
    """Median, p90 and mean of the answer times in microseconds, and how many (None if none)."""
    if not times:
        return None
    us = np.asarray(times) * 1e6
    return {"n": len(us), "median": round(float(np.median(us)), 1), "p90": round(float(np.percentile(us, 90)), 1),
            "mean": round(float(us.mean()), 1)}


class Endpoint(asyncio.DatagramProtocol):
    """One UDP socket and the vehicles behind it."""

    def __init__(self, name: str, vehicles: list[SimVehicle], remote: tuple[str, int] | None,
                 faults: FaultConfig, seed: int, signing_key: bytes | None, clock: "Clock") -> None:
        self.name = name
        self.vehicles = {v.sysid: v for v in vehicles}
        self.remote = remote
        self.peer = remote
        self.stats = LinkStats()
        self.clock = clock
        ss = np.random.SeedSequence([seed, 0x11C, min(self.vehicles)])
        rin, rout = ss.spawn(2)
        self.inbound = FaultyChannel(faults, np.random.default_rng(rin))
        self.outbound = FaultyChannel(faults, np.random.default_rng(rout))
        self.parser = M.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.encoders = {v.sysid: M.MAVLink(None, v.sysid, COMPONENT_ID) for v in vehicles}
        self.transport: asyncio.DatagramTransport | None = None
        self.sock: socket.socket | None = None  # the transport's socket, which `read_waiting` reads too
        self._ready: list[bytes] = []
        # How long the ground station takes to answer a mission item request: from the datagram
        # holding the request leaving this socket to the datagram with that item (vehicle, seq)
        # arriving, perf_counter seconds.  The stub's own share of an upload's round trip is the
        # same for every client; this is the client's (its code, its event loop, both kernel
        # crossings), plus however long this loop was busy before it read the socket.
        self.answer_times: deque[float] = deque(maxlen=20_000)
        self._requests: dict[tuple[int, int], float] = {}  # (vehicle sysid, seq) -> when sent
        self.set_signing_key(signing_key)

    # -- signing -------------------------------------------------------------
    def set_signing_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        if key is not None and not any(key):
            key = None  # an all-zero key switches signing off (ArduPilot's convention)
        ts = max(signing_timestamp_now(), initial_timestamp)
        self.signing_key = key
        self.parser.signing.secret_key = key
        self.parser.signing.timestamp = ts
        # Reject every unsigned frame; counting through the callback separates
        # unsigned frames from badly signed ones.
        self.parser.signing.allow_unsigned_callback = (lambda mav, msg_id: False) if key else None
        for enc in self.encoders.values():
            enc.signing.secret_key = key
            enc.signing.sign_outgoing = key is not None
            enc.signing.link_id = 0
            enc.signing.timestamp = max(enc.signing.timestamp, ts)

    # -- asyncio --------------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        sock = transport.get_extra_info("socket")
        if sock is not None:  # room for a ground station's bursts (mission uploads to 100 vehicles)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            except OSError:
                pass

    def error_received(self, exc: Exception) -> None:
        # asyncio reports a failed sendto here, not to the sender.  (Port
        # unreachable never gets here: Linux tells only connected sockets.)
        self.stats.send_errors += 1
        self.stats.last_send_error = str(exc)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self._requests:
            key = _mission_key(data)
            if key is not None and not key[0]:
                sent = self._requests.pop(key[1:], None)
                if sent is not None:
                    self.answer_times.append(time.perf_counter() - sent)
        self.stats.rx_datagrams += 1
        self.stats.rx_bytes += len(data)
        if self.remote is None:
            self.peer = addr
        now = self.clock.wall()
        self.inbound.submit(data, now)
        self.deliver_inbound(now)
        self.flush(now)

    def read_waiting(self) -> None:
        """Handle every datagram waiting on the socket now (up to MAX_READ_PER_TURN).

        asyncio's selector loop reads one datagram per socket per loop iteration, and a busy run
        loop (flat out, or behind its pace) lets it iterate only once between two turns of physics:
        a burst of 20 commands sent together took 10 steps to be read, 250 flat out.  Read here,
        before the next step, they all take effect in it (as uvloop, which reads a socket dry, did).
        """
        if self.sock is None or self.transport is None or self.transport.is_closing():
            return
        for _ in range(MAX_READ_PER_TURN):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return  # dry
            except OSError as exc:  # as asyncio's own read does
                self.error_received(exc)
                return
            self.datagram_received(data, addr)

    # -- incoming ---------------------------------------------------------------
    def deliver_inbound(self, now: float) -> None:
        for data in self.inbound.due(now):
            self._ingest(data, now)

    def _ingest(self, data: bytes, now: float) -> None:
        sig = self.parser.signing
        badsig0, reject0 = sig.badsig_count, sig.reject_count
        # A UDP datagram holds whole frames: start every datagram afresh, so a
        # truncated or lying frame at the end of one cannot swallow the next.
        try:
            msgs, cut = parse_datagram(self.parser, data)
        except Exception:  # pymavlink raises on some malformed input even in robust mode
            reset_parser(self.parser)
            self.stats.rx_bad += 1
            return
        if cut:
            self.stats.rx_bad += 1  # a partial frame left at the end of the datagram
        badsig = sig.badsig_count - badsig0
        unsigned = (sig.reject_count - reject0) - badsig
        self.stats.rx_bad_signature += badsig
        self.stats.rx_unsigned_rejected += max(unsigned, 0)
        t = self.clock.sim()
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                if "signature" not in str(getattr(msg, "reason", "")):
                    self.stats.rx_bad += 1
                continue
            if kind.startswith("UNKNOWN"):
                self.stats.rx_unknown += 1
                continue
            self.stats.rx_messages += 1
            target = getattr(msg, "target_system", 0)
            for v in (self.vehicles.values() if target == 0 else
                      [self.vehicles[target]] if target in self.vehicles else []):
                if v.silent:
                    continue
                if kind == "SETUP_SIGNING":
                    self.set_signing_key(bytes(msg.secret_key), int(msg.initial_timestamp))
                    continue
                try:
                    replies = v.handle(msg, now, t)
                except Exception as exc:  # one bad message must never take the vehicles down
                    self.stats.handler_errors += 1
                    if self.stats.handler_errors <= 3:
                        print(f"sitl-stub: vehicle {v.sysid} could not handle {kind}: {exc!r}", file=sys.stderr)
                    continue
                self.queue(v, replies, now)

    # -- outgoing ---------------------------------------------------------------
    def queue(self, v: SimVehicle, msgs: list[M.MAVLink_message], now: float) -> None:
        if not msgs or v.silent:
            return
        if self.peer is None:
            self.stats.tx_no_peer += len(msgs)
            return
        enc = self.encoders[v.sysid]
        out = self.outbound
        for msg in msgs:
            frame = msg.pack(enc)
            enc.seq = (enc.seq + 1) % 256
            out.submit(frame, now)
        v.counters.sent += len(msgs)
        self.stats.tx_messages += len(msgs)

    def flush(self, now: float) -> None:
        frames = self.outbound.due(now)
        if not frames or self.transport is None or self.peer is None:
            return
        batch: list[bytes] = []
        size = 0
        for frame in frames:
            if size + len(frame) > MAX_DATAGRAM and batch:
                self._send_batch(batch)
                batch, size = [], 0
            batch.append(frame)
            size += len(frame)
        if batch:
            self._send_batch(batch)

    def _send_batch(self, batch: list[bytes]) -> None:
        self._send(b"".join(batch))
        sent = None
        for frame in batch:
            key = _mission_key(frame)
            if key is not None and key[0]:
                if sent is None:
                    sent = time.perf_counter()
                    if len(self._requests) > 1000:  # requests nobody answered: forget them
                        self._requests.clear()
                self._requests[key[1:]] = sent

    def _send(self, datagram: bytes) -> None:
        assert self.transport is not None
        self.stats.tx_datagrams += 1
        self.stats.tx_bytes += len(datagram)
        self.transport.sendto(datagram, self.peer)

    def next_deadline(self) -> float | None:
        ds = [d for d in (self.inbound.next_deadline(), self.outbound.next_deadline()) if d is not None]
        return min(ds) if ds else None


class Clock:
    """Wall clock of the radio and the simulated time of the flight."""

    def __init__(self, sim: Simulation) -> None:
        self._sim = sim

    @staticmethod
    def wall() -> float:
        return time.monotonic()

    def sim(self) -> float:
        return self._sim.t


@dataclass(frozen=True)
class NetConfig:
    gcs: tuple[str, int] | None = ("127.0.0.1", 14550)
    base_port: int | None = None
    bind: str = "127.0.0.1"
    faults: FaultConfig = field(default_factory=FaultConfig)
    signing_key: bytes | None = None
    seed: int = 0


@dataclass
class RunResult:
    sim_time_s: float
    wall_time_s: float
    cpu_time_s: float
    endpoints: list[Endpoint]
    sim: Simulation

    @property
    def speedup(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf


def bound_socket(local: tuple[str, int]) -> socket.socket:
    """A non-blocking UDP socket bound to ``local`` (its first address, as `address_family` takes).

    Made here, not by asyncio, so that the endpoint can read it itself (`Endpoint.read_waiting`):
    the socket a transport hands out does not read.
    """
    family, kind, proto, _, addr = socket.getaddrinfo(local[0], local[1], type=socket.SOCK_DGRAM)[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.bind(addr)
    except OSError:
        sock.close()
        raise
    sock.setblocking(False)
    return sock


async def open_endpoints(sim: Simulation, net: NetConfig, clock: Clock) -> list[Endpoint]:
    loop = asyncio.get_running_loop()
    endpoints: list[Endpoint] = []
    groups: list[tuple[str, list[SimVehicle], tuple[str, int] | None, tuple[str, int]]]
    if net.base_port is not None:
        groups = [(f"udpin:{net.bind}:{net.base_port + i}", [v], None, (net.bind, net.base_port + i))
                  for i, v in enumerate(sim.vehicles)]
    else:
        assert net.gcs is not None
        groups = [(f"udp:{udp_text(net.gcs)}", list(sim.vehicles), net.gcs, (net.bind, 0))]
    for name, vehicles, remote, local in groups:
        ep = Endpoint(name, vehicles, remote, net.faults, net.seed, net.signing_key, clock)
        try:
            ep.sock = bound_socket(local)
            await loop.create_datagram_endpoint(lambda ep=ep: ep, sock=ep.sock)  # the transport closes it
        except OSError as exc:
            if ep.sock is not None:
                ep.sock.close()
            for other in endpoints:
                if other.transport:
                    other.transport.close()
            raise OSError(f"cannot open {name} (local {local[0]}:{local[1]}): {exc.strerror or exc}") from exc
        endpoints.append(ep)
    return endpoints


@dataclass(frozen=True)
class Horizon:
    """Where a run of ``duration`` simulated seconds ends: at the last physics step at or before it
    and, in real time, not before the wall clock gets there (one step may outlast the whole run)."""

    last_tick: int | None = None
    end_wall: float | None = None

    @classmethod
    def of(cls, duration: float | None, sim: Simulation, wall0: float, speedup: float | None) -> Horizon:
        """``speedup`` None: flat out, where only the steps count."""
        if duration is None:
            return cls()
        last = math.floor(duration / sim.dt + 1e-6)  # a duration of whole steps ends on its last one
        return cls(last, None if speedup is None else wall0 + max(duration - sim.t, 0.0) / speedup)

    def cap(self, target: int, now: float) -> int:
        """The steps due by ``now`` (``target``), none past the end; all that are left once it has come."""
        if self.last_tick is None:
            return target
        if self.end_wall is not None and now >= self.end_wall:
            return self.last_tick
        return min(target, self.last_tick)

    def reached(self, ticks: int, now: float) -> bool:
        return self.last_tick is not None and ticks >= self.last_tick and \
            (self.end_wall is None or now >= self.end_wall)

    def wake(self, wake: float) -> float:
        return wake if self.end_wall is None else min(wake, self.end_wall)


async def run(sim: Simulation, net: NetConfig, *, speedup: float = 1.0, duration: float | None = None,
              stop: asyncio.Event | None = None, progress: Callable[[Simulation, float], None] | None = None,
              ready: Callable[[list[Endpoint]], None] | None = None) -> RunResult:
    """Run until ``duration`` simulated seconds, or until ``stop`` is set (SIGINT/SIGTERM set it too).

    ``speedup`` 0 (or inf) runs as fast as the machine allows.  The stop wakes the
    loop at once, even when the next step is minutes of wall clock away.
    """
    loop = asyncio.get_running_loop()
    stop = stop or asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError, ValueError):
            pass
    clock = Clock(sim)
    endpoints = await open_endpoints(sim, net, clock)
    if ready is not None:
        ready(endpoints)  # sockets are bound: a peer may send now
    ep_of = {sysid: ep for ep in endpoints for sysid in ep.vehicles}
    flat_out = not speedup or math.isinf(speedup)
    rate = 1.0 / sim.dt
    wall0, cpu0 = time.monotonic(), time.process_time()
    t0 = sim.t
    horizon = Horizon.of(duration, sim, wall0, None if flat_out else speedup)
    sched_wall, sched_tick = wall0, int(t0 * rate)  # the schedule: this step is due at this wall time
    stopped = loop.create_task(stop.wait())
    next_progress = wall0 + 1.0
    try:
        while not stop.is_set():
            for ep in endpoints:  # what came while we were away takes effect in the next step, all of it
                ep.read_waiting()
            now = time.monotonic()
            target = sim.counters.ticks + MAX_TICKS_PER_TURN if flat_out else \
                int((now - sched_wall) * speedup * rate) + sched_tick
            if not flat_out and target - sim.counters.ticks > MAX_LAG_TICKS:
                # Further behind than that (a busy machine), the clock slips: catching up would send
                # seconds of flight at many times the speed-up, faster than a ground station reads.
                # It catches up MAX_LAG_TICKS steps at most, so the catch-up grows with the lag up to
                # there and stays there.  The end moves with the schedule: from the wall time the
                # current step is due at, not from now (25 steps later: the loop spun till then).
                sched_wall, sched_tick = now, sim.counters.ticks + MAX_LAG_TICKS
                target = sched_tick
                horizon = Horizon.of(duration, sim, now - MAX_LAG_TICKS / (rate * speedup), speedup)
            target = horizon.cap(target, now)
            n = 0
            # Paced, the sockets are looked at after every step, behind time too (a busy machine): 25
            # steps in a row held back their first steps' telemetry and any command sent meanwhile by
            # up to 0.5 s of flight, and a command that came during them waited for the next 25 too.
            limit = MAX_TICKS_PER_TURN if flat_out else 1
            while sim.counters.ticks < target and n < limit:
                for v, msgs in sim.tick():
                    ep_of[v.sysid].queue(v, msgs, now)
                n += 1
            if horizon.reached(sim.counters.ticks, now):
                stop.set()
            deadline = None
            for v in sim.vehicles:
                d = v.mission.next_deadline()
                if d is not None:
                    if d <= now:
                        ep_of[v.sysid].queue(v, v.poll(now, sim.t), now)
                        d = v.mission.next_deadline()
                    if d is not None:
                        deadline = d if deadline is None else min(deadline, d)
            for ep in endpoints:
                ep.deliver_inbound(now)
                ep.flush(now)
                d = ep.next_deadline()
                if d is not None:
                    deadline = d if deadline is None else min(deadline, d)
            for v in sim.vehicles:
                v.link_errors = ep_of[v.sysid].stats.rx_bad
            if progress is not None and now >= next_progress:
                progress(sim, now - wall0)
                next_progress = now + 1.0
            if flat_out or (n >= limit and sim.counters.ticks < target):
                # Let the loop run what else is due (the stop, signals, timers); the sockets are read
                # dry at the top of the next turn, not only a datagram per loop iteration as asyncio does.
                await asyncio.sleep(0)
                continue
            wake = horizon.wake(sched_wall + (sim.counters.ticks + 1 - sched_tick) / (rate * speedup))
            if deadline is not None:
                wake = min(wake, deadline)
            await asyncio.wait((stopped,), timeout=max(0.0, wake - time.monotonic()))
    finally:
        stopped.cancel()
        for ep in endpoints:
            ep.flush(time.monotonic() + 3600)  # what is still held back by latency goes out now
            if ep.transport:
                ep.transport.close()
        if sim.truth:
            sim.truth.flush()
    return RunResult(sim.t - t0, time.monotonic() - wall0, time.process_time() - cpu0, endpoints, sim)
