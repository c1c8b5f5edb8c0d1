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
from dataclasses import dataclass, field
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


#: A record whose timestamp is this far from the previous good one needs the next record to vouch for it.
_RESYNC_WINDOW_US = 86_400 * 10**6


@dataclass
class TlogStats:
    """What a read of a tlog found: its ``records``, the bytes in none of them (``bytes_skipped``:
    damage, or a file that is no tlog), and the codec's counters of the frames (bad CRCs...)."""

    bytes_total: int = 0
    bytes_read: int = 0  # how far the reader has come (progress)
    records: int = 0
    bytes_skipped: int = 0
    frames: LinkCounters = field(default_factory=LinkCounters)


def read_records(path: str | Path, skipped: list[int] | None = None,
                 stats: TlogStats | None = None) -> Iterator[TlogRecord]:
    """Records in file order.

    A damaged record (a byte flipped in a header, a torn write) does not end
    the file: the reader scans forward for the next place where a record
    plausibly starts, so the good records after the damage still come
    through; a frame that passes this test but is not one is caught by its
    CRC in the decoder.  The bytes passed over are added to ``skipped[0]``
    when a list is given (and to ``stats``).  A cut-off last record ends the
    iteration quietly.

    A record plausibly starts where a frame's magic byte follows 8 bytes of
    timestamp and its length fits the file, and either its timestamp is
    within a day of the last good record's, or the next record is well
    formed too and within a day of it.  The second case is a clock that
    jumped (a logger without a real-time clock set by NTP mid-flight, a first
    record stamped 0): the old test, against the last good record only,
    never took another record after such a jump and lost the rest of the
    file without a word.  Random bytes pass it about once in 10^8 tries.
    """
    data = Path(path).read_bytes()
    i = 0
    n = len(data)
    last_us: int | None = None
    if stats is not None:
        stats.bytes_total = n
    while i + 8 < n:
        length = _frame_length(data, i + 8)
        if length is not None and i + 8 + length <= n and _plausible(data, i, length, last_us):
            last_us = _STAMP.unpack_from(data, i)[0]
            i += 8 + length
            if stats is not None:
                stats.records += 1
                stats.bytes_read = i
            yield TlogRecord(last_us * 1e-6, data[i - length:i])
            continue
        j = _resync(data, i + 1, last_us)
        if length is not None and i + 8 + length > n and j is None and (
                last_us is None or abs(_STAMP.unpack_from(data, i)[0] - last_us) <= _RESYNC_WINDOW_US):
            return  # a cut-off last record
        gone = (j if j is not None else n) - i
        if skipped is not None and skipped:
            skipped[0] += gone
        if stats is not None:
            stats.bytes_skipped += gone
        if j is None:
            return
        i = j


def _plausible(data: bytes, i: int, length: int, last_us: int | None) -> bool:
    """Whether the well-formed record at ``i`` (frame ``length``) is taken: see `read_records`."""
    (us,) = _STAMP.unpack_from(data, i)
    if last_us is not None and abs(us - last_us) <= _RESYNC_WINDOW_US:
        return True
    k = i + 8 + length  # the next record vouches for this one
    if k == len(data):
        return True  # the last record
    after = _frame_length(data, k + 8) if k + 8 < len(data) else None
    if after is None or k + 8 + after > len(data):
        return False
    # The file's first record is taken on its form alone: a logger's first stamp may be 0.
    return i == 0 or abs(_STAMP.unpack_from(data, k)[0] - us) <= _RESYNC_WINDOW_US


def _resync(data: bytes, start: int, last_us: int | None) -> int | None:
    """The first offset >= start where a plausible record begins, else None."""
    n = len(data)
    j = start
    while True:
        cands = [k for k in (data.find(b"\xfd", j + 8), data.find(b"\xfe", j + 8)) if k >= 0]
        if not cands:
            return None
        k = min(cands) - 8
        length = _frame_length(data, k + 8)
        if length is not None and k + 8 + length <= n and _plausible(data, k, length, last_us):
            return k
        j = k + 1


def decode_tlog(path: str | Path, stats: TlogStats | None = None) -> Iterator[tuple[float, object]]:
    """(timestamp, pymavlink message) for every frame that decodes; ``stats`` counts what did not."""
    dec = FrameDecoder(datagram=True, counters=stats.frames if stats is not None else LinkCounters())
    for rec in read_records(path, stats=stats):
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
