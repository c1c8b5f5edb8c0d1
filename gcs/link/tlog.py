"""Telemetry logs (.tlog): every frame in and out, as MAVProxy and QGroundControl write them.

The format is a plain concatenation of records: an 8-byte big-endian
count of microseconds since the Unix epoch, then the raw MAVLink frame.
pymavlink's ``mavutil.mavlink_connection("x.tlog")`` reads it (and so do
MAVExplorer and mavlogdump), which is the test that ours are standard.
"""

from __future__ import annotations

import asyncio
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import AsyncIterator, BinaryIO, Iterator

from .codec import FrameDecoder, LinkCounters

_STAMP = struct.Struct(">Q")


def _candidates(path: Path) -> Iterator[Path]:
    yield path
    n = 1
    while True:
        yield path.with_name(f"{path.stem}-{n}{path.suffix}")
        n += 1


class TlogWriter:
    """Writes frames with their timestamps; buffered, flushed on close (and every ``flush_every`` records).

    An existing log is never written over or into, even an empty one (a
    session that has not flushed yet looks empty): a second session with the
    same ``path`` goes to ``flight-1.tlog`` (then ``-2``...) beside it, and
    `path` says where (``requested`` is what was asked for). Appending would
    make one file of two flights, and a replay of it one map of both.
    ``append=True`` appends on purpose.
    """

    def __init__(self, path: str | Path, flush_every: int = 256, *, append: bool = False) -> None:
        self.requested = Path(path)
        if self.requested.is_dir():
            raise IsADirectoryError(f"tlog {self.requested}: is a directory, not a file name")
        self.requested.parent.mkdir(parents=True, exist_ok=True)
        if append:
            self.path = self.requested
            self._f: BinaryIO = open(self.path, "ab", buffering=1 << 16)
        else:
            # "x": created here or not at all, so two sessions started together get two files
            # (a dangling link counts as taken, as the open would).
            for candidate in _candidates(self.requested):
                try:
                    self._f = open(candidate, "xb", buffering=1 << 16)
                except FileExistsError:
                    continue
                self.path = candidate
                break
        self._n = 0
        self._flush_every = flush_every
        self.records = 0

    def write(self, frame: bytes, t: float | None = None) -> None:
        """``t``: seconds since the epoch (defaults to now)."""
        us = int((time.time() if t is None else t) * 1e6)
        self._f.write(_STAMP.pack(us))
        self._f.write(frame)
        self.records += 1
        self._n += 1
        if self._n >= self._flush_every:
            self._f.flush()
            self._n = 0

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class TlogRecord:
    t: float  # seconds since the epoch
    frame: bytes


def _frame_length(data: bytes, i: int) -> int | None:
    """Length of the frame starting at data[i], from its header; None if it does not look like one."""
    if i >= len(data):
        return None
    magic = data[i]
    if magic == 0xFD and i + 3 <= len(data):
        return 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
    if magic == 0xFE and i + 2 <= len(data):
        return 8 + data[i + 1]
    return None


#: A record whose timestamp is this far from the previous good one is not taken as a resync point.
_RESYNC_WINDOW_US = 86_400 * 10**6


def read_records(path: str | Path, skipped: list[int] | None = None) -> Iterator[TlogRecord]:
    """Records in file order.

    A damaged record (a byte flipped in a header, a torn write) does not end
    the file: the reader scans forward for the next place where a record
    plausibly starts (a frame magic after 8 bytes whose timestamp is within a
    day of the last good record), so the good records after the damage still
    come through; a frame that passes this test but is not one is caught by
    its CRC in the decoder.  The bytes passed over are added to
    ``skipped[0]`` when a list is given.  A cut-off last record ends the
    iteration quietly.
    """
    data = Path(path).read_bytes()
    i = 0
    n = len(data)
    last_us: int | None = None
    while i + 8 < n:
        (us,) = _STAMP.unpack_from(data, i)
        length = _frame_length(data, i + 8)
        plausible = last_us is None or abs(us - last_us) <= _RESYNC_WINDOW_US
        if length is not None and plausible and i + 8 + length <= n:
            yield TlogRecord(us * 1e-6, data[i + 8:i + 8 + length])
            last_us = us
            i += 8 + length
            continue
        if length is not None and plausible and i + 8 + length > n and _tail_only(data, i, last_us):
            return  # a cut-off last record
        j = _resync(data, i + 1, last_us)
        if skipped is not None and skipped:
            skipped[0] += (j if j is not None else n) - i
        if j is None:
            return
        i = j


def _tail_only(data: bytes, i: int, last_us: int | None) -> bool:
    """Whether no plausible record starts after ``i`` (so the record at ``i`` is just cut off)."""
    return _resync(data, i + 1, last_us) is None


def _resync(data: bytes, start: int, last_us: int | None) -> int | None:
    """The first offset >= start where a plausible record begins, else None."""
    n = len(data)
    j = start
    while True:
        cands = [k for k in (data.find(b"\xfd", j + 8), data.find(b"\xfe", j + 8)) if k >= 0]
        if not cands:
            return None
        k = min(cands) - 8
        (us,) = _STAMP.unpack_from(data, k)
        length = _frame_length(data, k + 8)
        if length is not None and k + 8 + length <= n and (last_us is None or abs(us - last_us) <= _RESYNC_WINDOW_US):
            return k
        j = k + 1


def decode_tlog(path: str | Path) -> Iterator[tuple[float, object]]:
    """(timestamp, pymavlink message) for every frame that decodes."""
    dec = FrameDecoder(datagram=True, counters=LinkCounters())
    for rec in read_records(path):
        for msg in dec.feed(rec.frame):
            yield rec.t, msg


async def play(path: str | Path, speed: float = 1.0) -> AsyncIterator[TlogRecord]:
    """Replay records keeping their spacing divided by ``speed`` (0 or inf: as fast as possible)."""
    loop = asyncio.get_running_loop()
    start_wall = loop.time()
    first: float | None = None
    for rec in read_records(path):
        if first is None:
            first = rec.t
        if speed and speed != float("inf"):
            due = start_wall + (rec.t - first) / speed
            delay = due - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
        yield rec
