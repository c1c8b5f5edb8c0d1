"""The live mapper's worker thread: the builder's calls in order, off the caller's thread (no sockets)."""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

import numpy as np
import pytest

from gcs.estimation.frames import LocalFrame
from gcs.estimation.range_points import RangeReturns
from gcs.fleet.mapping import LiveMapper, MappingThread
from gcs.mapping.builder import MapBuilder
from gcs.mapping.session import MappingSession
from tests.scenes import scan_world


def _batches() -> list[RangeReturns]:
    s = scan_world("convex", seed=2, bias_sigma=0.5)
    out = []
    for t0 in np.unique(np.floor(s.t / 5.0)):  # 5 s of every vehicle's returns a batch
        m = np.floor(s.t / 5.0) == t0
        n = int(m.sum())
        out.append(RangeReturns(s.t[m], s.vehicle[m].astype(np.int64), s.origin[m], s.points[m], s.cov[m],
                                np.ones(n, bool), np.hypot(*(s.points[m] - s.origin[m]).T), np.zeros(n)))
    return out


def _drive(builder: MapBuilder | MappingThread, batches: list[RangeReturns]) -> list[int]:
    for k, b in enumerate(batches):
        builder.add(b)
        t = float(b.t.max())
        for sysid in np.unique(b.sysid).tolist():
            builder.waypoint(int(sysid), t)
        if k % 4 == 3:
            builder.fuse(t)
    return builder.fuse(float(batches[-1].t.max()), final=True)


def test_the_thread_builds_the_map_the_inline_builder_builds() -> None:
    batches = _batches()
    inline = MapBuilder()
    threaded = MappingThread(MapBuilder())
    try:
        assert _drive(threaded, batches) == _drive(inline, batches)
        frame = LocalFrame(8.5, 47.4, 0.0)
        a, b = inline.to_geojson(frame.lonlat), threaded.to_geojson(frame.lonlat)
        assert len(a["features"]) >= 3 and json.dumps(a) == json.dumps(b)
        assert threaded.errors == 0 and threaded.backlog == 0
    finally:
        threaded.close()


def test_a_waypoint_returns_before_its_refit_has_run() -> None:
    release = threading.Event()
    started = threading.Event()

    class Slow(MapBuilder):
        def waypoint(self, sysid: int, t: float, **kw: Any) -> list[int]:
            started.set()
            release.wait(10)
            return super().waypoint(sysid, t, **kw)

    worker = MappingThread(Slow())
    try:
        worker.waypoint(1, 1.0)  # returns while the "refit" is still held
        assert started.wait(10) and worker.backlog == 1
        release.set()
        worker.drain(10)
        assert worker.backlog == 0
    finally:
        release.set()
        worker.close()


def test_a_call_that_raises_is_counted_said_once_and_the_next_ones_still_run(caplog) -> None:
    class Broken(MapBuilder):
        def waypoint(self, sysid: int, t: float, **kw: Any) -> list[int]:
            raise RuntimeError("refit bug")

    worker = MappingThread(Broken())
    try:
        with caplog.at_level(logging.WARNING):
            for _ in range(3):
                worker.waypoint(1, 1.0)
            assert worker.fuse(2.0, final=True) == []  # runs after the failures: an empty map
        assert worker.errors == 3
        assert sum("live mapping failed" in r.message for r in caplog.records) == 1
    finally:
        worker.close()


def test_a_final_fusion_that_raises_raises_to_its_caller_and_the_mapper_counts_it() -> None:
    class Broken(MapBuilder):
        def fuse(self, t: float, *, final: bool = False) -> list[int]:
            raise ValueError("fusion bug")

    mapper = LiveMapper(MappingSession(), thread=False)
    mapper.session.builder = mapper.worker = MappingThread(Broken())  # type: ignore[assignment]
    try:
        with pytest.raises(ValueError, match="fusion bug"):
            mapper.fuse(final=True)
        assert mapper.errors == 1
    finally:
        mapper.close()
    with pytest.raises(RuntimeError, match="closed"):
        mapper.worker.waypoint(1, 1.0)


def test_after_close_nothing_is_taken_and_nobody_waits_forever() -> None:
    release = threading.Event()

    class Slow(MapBuilder):
        def waypoint(self, sysid: int, t: float, **kw: Any) -> list[int]:
            release.wait(10)
            return super().waypoint(sysid, t, **kw)

    worker = MappingThread(Slow())
    try:
        worker.waypoint(1, 1.0)
        assert worker.close(timeout=0.01) is False  # still busy: says so, and takes nothing more
        assert worker.closed
        with pytest.raises(RuntimeError, match="closed"):
            worker.fuse(2.0, final=True)
    finally:
        release.set()
    assert worker.close() is True
    assert worker.close() is True  # twice is fine
    assert worker.backlog == 0


def test_a_thread_that_dies_fails_its_waiter_and_takes_nothing_more(caplog) -> None:
    class Dying(MapBuilder):
        def fuse(self, t: float, *, final: bool = False) -> list[int]:
            raise SystemExit("interpreter leaving")

    worker = MappingThread(Dying())
    with caplog.at_level(logging.ERROR):
        with pytest.raises(RuntimeError, match="died"):
            worker.fuse(1.0, final=True)
    worker._thread.join(10)
    assert not worker.alive and worker.closed and worker.errors == 1 and worker.backlog == 0
    assert any("mapping thread stopped on SystemExit" in r.message for r in caplog.records)
    with pytest.raises(RuntimeError, match="closed"):
        worker.waypoint(1, 1.0)


def test_a_closed_live_mapper_refuses_a_final_fusion_before_touching_the_tracker() -> None:
    mapper = LiveMapper(MappingSession())
    mapper.close()
    flushed: list[int] = []
    mapper.session._flush = lambda: flushed.append(1)  # type: ignore[method-assign]
    with pytest.raises(RuntimeError, match="live mapper is closed"):
        mapper.fuse(final=True)
    assert flushed == []  # the tracker's half-filled batch is still there, not lost on a closed worker


def test_the_watch_map_line_says_when_the_map_lags_or_the_thread_stopped(tmp_path, capsys) -> None:
    from gcs.cli import _write_map

    release = threading.Event()

    class Slow(MapBuilder):
        def waypoint(self, sysid: int, t: float, **kw: Any) -> list[int]:
            release.wait(10)
            return super().waypoint(sysid, t, **kw)

    mapper = LiveMapper(MappingSession(), thread=False)
    mapper.session.builder = mapper.worker = MappingThread(Slow())  # type: ignore[assignment]
    try:
        mapper.worker.waypoint(1, 1.0)
        mapper.worker.waypoint(1, 2.0)
        _write_map(mapper, tmp_path / "map.geojson")
        err = capsys.readouterr().err  # one call held in the builder, one behind it
        assert "map: 0 obstacle(s)" in err and "2 mapping call(s) queued" in err
    finally:
        release.set()
    mapper.worker.drain(10)
    _write_map(mapper, tmp_path / "map.geojson")
    assert "queued" not in capsys.readouterr().err
    mapper.close()
    _write_map(mapper, tmp_path / "map.geojson")
    assert "the mapping thread has stopped" in capsys.readouterr().err
