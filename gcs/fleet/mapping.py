"""Live estimation and mapping on a running `Fleet`: every received message into a `MappingSession`.

    fleet = Fleet(settings)
    mapper = LiveMapper.attach(fleet, home=(lon, lat, alt))  # before the links open: see below
    async with fleet:
        ...
        fc = mapper.map_geojson()     # DESIGN.md map file: the latest fusion done
        pose = mapper.pose(3)         # vehicle 3's EKF pose and covariance
        mapper.fuse(final=True)       # at the end: refit what changed and polish (waits)
        mapper.close()                # unsubscribe, stop the mapping thread

It subscribes to the fleet's router, so it sees what the tlog records, in
the same order, if attached before the links open (a datagram read while
`Fleet.__aenter__` still awaits goes into the tlog before the mapper
could subscribe): `gcs replay` of that tlog rebuilds the same map, and the
same intermediate maps (the session refits at the vehicles' waypoints, or
after 10 s of a vehicle's time without one, fuses where two vehicles'
obstacles meet and every 10 s, all on *message* time, never on the wall
clock).

The router calls us from the link's receive callback, on the event loop.
The session's tracker (the EKF step, a range reading queued: about 12 us
a message) and its schedule stay there; the map builder's work (a refit
of an obstacle at a waypoint, a fusion's group refits: milliseconds each,
about a thousand times a message's; docs/benchmarks.md has the figures)
goes to a thread of its own (`MappingThread`), in the order the session
made it, so the maps are still the ones a replay
builds. Run inline, every refit would stall every link for its length:
heartbeats, the round trips of a mission upload, everyone's telemetry.
numpy, scipy and GEOS release the GIL in their heavy parts; the
pure-Python parts of a fit give it back every switch interval (5 ms), so
the loop waits for the worker about that long at a time (the longest
handler hold measured in `benchmarks/bench_live_mapping.py`: 7-11 ms). The
map read mid-run is the latest fusion the worker has finished; the final
fusion waits for it.
"""

from __future__ import annotations

import concurrent.futures
import logging
import queue
import threading
from collections.abc import Callable
from typing import Any

from gcs.estimation.ekf import Pose
from gcs.estimation.frames import LocalFrame
from gcs.estimation.range_points import RangeReturns
from gcs.mapping.builder import MapBuilder
from gcs.mapping.session import MappingSession, SessionSettings

__all__ = ["LiveMapper", "MappingThread"]

_log = logging.getLogger(__name__)

_STOP = object()


class MappingThread:
    """A `MapBuilder` whose calls run, in the order made, on a worker thread.

    It stands in for the builder inside a `MappingSession` (the calls the
    session makes: `add`, `waypoint`, `fuse`, `to_geojson`). `add`,
    `waypoint` and a periodic `fuse` are queued and return at once (their
    results are not used by the session); a final `fuse` waits for
    everything queued before it and returns the changed ids. The map is
    read from the builder's latest fusion, which the worker replaces whole.
    A call that raises is counted (`errors`) and logged the first time;
    the calls after it still run.
    """

    def __init__(self, builder: MapBuilder) -> None:
        self.builder = builder
        self.settings = builder.settings
        self.errors = 0
        self.queued = 0
        self.done = 0  # calls finished, or dropped because the thread stopped
        self._closed = False
        # Held round "accept a call" and round "stop accepting and fail what is left": a call is
        # either run or failed, never left waiting on a thread that has gone.
        self._gate = threading.Lock()
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="gcs-mapping", daemon=True)
        self._thread.start()

    @property
    def backlog(self) -> int:
        """Calls handed over and not finished yet (the map lags the telemetry by these)."""
        return self.queued - self.done

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def add(self, returns: RangeReturns) -> None:
        self._put(self.builder.add, (returns,))

    def waypoint(self, sysid: int, t: float, *, fuse: bool = False) -> None:
        self._put(self.builder.waypoint, (sysid, t), {"fuse": fuse})

    def fuse(self, t: float, *, final: bool = False) -> list[int]:
        if not final:
            self._put(self.builder.fuse, (t,))
            return []
        done: concurrent.futures.Future[list[int]] = concurrent.futures.Future()
        self._put(self.builder.fuse, (t,), {"final": True}, done)
        return done.result()

    def to_geojson(self, to_lonlat: Callable[..., Any]) -> dict[str, Any]:
        return self.builder.to_geojson(to_lonlat)

    def drain(self, timeout: float | None = None) -> None:
        """Wait until everything queued so far has run."""
        done: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._put(lambda: None, (), None, done)
        done.result(timeout)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self, timeout: float | None = 30.0) -> bool:
        """Finish what is queued and stop the thread (nothing is accepted after this).

        True when the thread has stopped; False when it was still working at ``timeout`` (it then
        stops after what it has queued, and the map keeps what it has done).
        """
        with self._gate:
            if not self._closed:
                self._closed = True
                self._q.put(_STOP)
        self._thread.join(timeout)
        if self._thread.is_alive():
            _log.warning("the mapping thread is still busy after %s s; it stops after %d queued call(s)",
                         timeout, self.backlog)
            return False
        return True

    def _put(self, fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any] | None = None,
             done: concurrent.futures.Future[Any] | None = None) -> None:
        with self._gate:
            if self._closed:
                raise RuntimeError("the mapping thread is closed")
            self.queued += 1
            self._q.put((fn, args, kwargs or {}, done))

    def _run(self) -> None:
        died: BaseException | None = None
        try:
            while True:
                item = self._q.get()
                if item is _STOP:
                    return
                fn, args, kwargs, done = item
                try:
                    out = fn(*args, **kwargs)
                except Exception as exc:  # noqa: BLE001 - a mapping bug must not stop the maps that follow
                    self.done += 1  # before the waiter wakes: it may read the backlog at once
                    self.errors += 1
                    if self.errors == 1:
                        _log.warning("live mapping failed in %s (counted, later calls still run)",
                                     getattr(fn, "__name__", fn), exc_info=True)
                    if done is not None:
                        done.set_exception(exc)
                except BaseException as exc:  # SystemExit, KeyboardInterrupt: the thread ends here
                    self.done += 1
                    self.errors += 1
                    died = exc
                    _log.error("the mapping thread stopped on %s; the map keeps what it had", type(exc).__name__)
                    if done is not None:
                        done.set_exception(RuntimeError("the mapping thread died"))
                    return
                else:
                    self.done += 1
                    if done is not None:
                        done.set_result(out)
        finally:
            with self._gate:
                self._closed = True
                self._fail_pending(died)

    def _fail_pending(self, died: BaseException | None) -> None:
        """Whoever waits on a call that will never run gets an error, not a hang; each counts as done."""
        while True:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                return
            if item is _STOP:
                continue
            self.done += 1
            if item[3] is not None:
                err = RuntimeError("the mapping thread died" if died is not None else "the mapping thread is closed")
                item[3].set_exception(err)


class LiveMapper:
    def __init__(self, session: MappingSession, *, thread: bool = True) -> None:
        """``thread``: run the map builder on a `MappingThread` (False: inline, on the caller's thread)."""
        self.session = session
        self.worker: MappingThread | None = None
        if thread:
            self.worker = MappingThread(session.builder)
            session.builder = self.worker  # type: ignore[assignment]
        self._errors = 0
        self._unsubscribe: Callable[[], None] | None = None

    @classmethod
    def attach(cls, fleet: Any, *, home: tuple[float, float, float] | None = None,
               settings: SessionSettings = SessionSettings(), thread: bool = True) -> LiveMapper:
        """Start mapping everything ``fleet`` receives from now on (``home``: the local frame's origin);
        attached before ``async with fleet``, that is everything its tlog records."""
        mapper = cls(MappingSession(LocalFrame(*home) if home is not None else None, settings), thread=thread)
        mapper._unsubscribe = fleet.router.subscribe(mapper._on_message)
        return mapper

    @property
    def errors(self) -> int:
        """Messages the session failed on, plus builder calls that raised on the worker."""
        return self._errors + (self.worker.errors if self.worker is not None else 0)

    def _on_message(self, msg: Any, link: Any) -> None:
        try:
            self.session.feed(msg.get_srcSystem(), msg)
        except Exception:  # noqa: BLE001 - a mapping bug must not take the link down; it is counted
            self._errors += 1
            if self._errors == 1:  # said once, with the traceback; the count shows the rest
                _log.warning("live mapping failed on a %s (counted, link unaffected)", type(msg).__name__,
                             exc_info=True)

    def pose(self, sysid: int, t: float | None = None) -> Pose | None:
        return self.session.tracker.pose(sysid, t)

    def fuse(self, *, final: bool = False) -> list[int]:
        """Fuse now; ``final`` waits for the worker and returns the changed ids (a periodic one: [])."""
        if self.worker is not None and self.worker.closed:
            # Before the session flushes its tracker: those returns would be lost on a closed worker.
            raise RuntimeError("the live mapper is closed")
        return self.session.fuse(final=final)

    def map_geojson(self) -> dict[str, Any]:
        return self.session.map_geojson()

    def close(self, timeout: float | None = 30.0) -> None:
        """Stop listening, then stop the worker after what it has queued (the map stays readable);
        ``timeout``: how long to wait for it (`MappingThread.close`)."""
        try:
            if self._unsubscribe is not None:
                self._unsubscribe, unsubscribe = None, self._unsubscribe
                unsubscribe()
        finally:
            if self.worker is not None:
                self.worker.close(timeout)
