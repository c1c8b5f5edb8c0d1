"""Telemetry logs (.tlog): every frame in and out, as MAVProxy and QGroundControl write them.

The format is a plain concatenation of records: an 8-byte big-endian
count of microseconds since the Unix epoch, then the raw MAVLink frame.
pymavlink's ``mavutil.mavlink_connection("x.tlog")`` reads it (and so do
MAVExplorer and mavlogdump), which is the test that ours are standard.
"""

from __future__ import annotations

import asyncio
import re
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
_MAGIC = re.compile(rb"[\xfd\xfe]")  # one pass finds the next of either (two finds rescanned the rarer one)


@dataclass
class TlogStats:
    """What a read of a tlog found: its ``records``; ``bytes_skipped``, bytes in none of them before
    the last (damage, or a file that is no tlog); ``bytes_tail``, what the file ends with that is no
    whole record, the normal ends of a log (a last record cut off, the zeros of a preallocated or
    power-cut file, the 0xFF of erased flash); ``bad_stamps``, records taken whose time stamp alone
    was wrong (`read_records`); and the codec's counters of the frames (bad CRCs...)."""

    bytes_total: int = 0
    bytes_read: int = 0  # how far the reader has come (progress)
    records: int = 0
    bytes_skipped: int = 0
    bytes_tail: int = 0
    bad_stamps: int = 0
    frames: LinkCounters = field(default_factory=LinkCounters)


def read_records(path: str | Path, stats: TlogStats | None = None) -> Iterator[TlogRecord]:
    """Records in file order; ``stats``, when given, counts what was read and passed over.

    A damaged record (a byte flipped in a header, a torn write) does not end
    the file: the reader scans forward for the next place where a record
    plausibly starts, so the good records after the damage still come
    through; a frame that passes this test but is not one is caught by its
    CRC in the decoder.  A file that ends in a cut-off record or in fill
    (zeros, or the 0xFF of erased flash), a record cut off and the fill
    after it making up its length included, ends the iteration quietly
    (``bytes_tail``).

    A record plausibly starts where a frame's magic byte follows 8 bytes of
    timestamp and its length fits the file, and either its timestamp is
    within a day of the last good record's, or the next record starts with
    a magic byte too and is within a day of it.  The second case is a clock
    that jumped (a logger without a real-time clock set by NTP mid-flight):
    the old test, against the last good record only, never took another
    record after such a jump and lost the rest of the file without a word.
    The file's first record, and a last one right after a good one, are
    taken on their form alone (a logger's first stamp may be 0).  Random
    bytes pass about once in 10^10 tries; periodic garbage with equal
    "stamps" passes more often, and its frames fail their CRC.

    A record right after a good one whose stamp alone is off (a glitch: the
    next record is within a day of the last good one, not of it) is taken
    too, with the last good stamp in place of its own (``bad_stamps``): its
    frame is whole, and a stamp years off would have `play` wait for years.
    So is the file's last record when its stamp is over a day off (no next
    record to tell a glitch from a jump); `play` also skips any gap over
    `MAX_PLAY_GAP_S` or backwards (a first record stamped 0).
    """
    yield from _records(Path(path).read_bytes(), stats)


def _records(data: bytes, stats: TlogStats | None) -> Iterator[TlogRecord]:
    """`read_records` of the bytes ``data``."""
    i = 0
    n = len(data)
    last_us: int | None = None
    if stats is None:
        stats = TlogStats()
    stats.bytes_total = n
    fill = _fill_start(data)
    while i + 8 < n:
        length = _frame_length(data, i + 8)
        if length is not None and i + 8 + length <= n:
            us: int | None = None
            if _plausible(data, i, length, last_us, after_good=True):
                us = _STAMP.unpack_from(data, i)[0]
                if last_us is not None and i + 8 + length == n and abs(us - last_us) > _RESYNC_WINDOW_US:
                    us = last_us  # the last record, taken on its form: its stamp alone is off
                    stats.bad_stamps += 1
            elif _stray_stamp(data, i, length, last_us):
                us = last_us
                stats.bad_stamps += 1
            if us is not None:
                if i + 8 + length > fill and not _decodes(data[i + 8:i + 8 + length]):
                    break  # the last record, cut off, made up to its length by the fill after it
                last_us = us
                i += 8 + length
                stats.records += 1
                stats.bytes_read = i
                yield TlogRecord(us * 1e-6, data[i - length:i])
                continue
        j = _resync(data, i + 1, last_us)
        if j is None and (_cut_off(data, i, length) or i >= fill):
            break  # the log's end: a record cut off, or fill
        gone = (j if j is not None else n) - i
        stats.bytes_skipped += gone
        if j is None:
            return
        i = j
    stats.bytes_tail = n - i


def _fill_start(data: bytes) -> int:
    """Where the run of one fill byte the file ends with begins: zeros (a preallocated or power-cut
    file) or 0xFF (erased flash, what a logger's storage reads back past its last write); else its
    length."""
    if not data or data[-1] not in (0x00, 0xFF):
        return len(data)
    return len(data.rstrip(data[-1:]))


def _decodes(frame: bytes) -> bool:
    """Whether ``frame`` is a sound frame (its CRC holds)."""
    counters = LinkCounters()
    FrameDecoder(datagram=True, counters=counters).feed(frame)
    return counters.received > 0 or counters.unknown_id > 0


def _cut_off(data: bytes, i: int, length: int | None) -> bool:
    """Whether a record starts at ``i`` and the file ends before its frame does (whatever its stamp)."""
    return i + 8 < len(data) and data[i + 8] in (0xFD, 0xFE) and (length is None or i + 8 + length > len(data))


def _plausible(data: bytes, i: int, length: int, last_us: int | None, *, after_good: bool = False) -> bool:
    """Whether the well-formed record at ``i`` (frame ``length``) is taken (`read_records`);
    ``after_good``: it starts where the last good record ended (or the file does)."""
    (us,) = _STAMP.unpack_from(data, i)
    if (last_us is not None and abs(us - last_us) <= _RESYNC_WINDOW_US) or i == 0:
        return True
    k = i + 8 + length  # the next record vouches for this one, cut off by the file's end or not
    if k == len(data):
        return after_good  # the last record: in a damaged tail, form alone is not enough
    return k + 8 < len(data) and data[k + 8] in (0xFD, 0xFE) \
        and abs(_STAMP.unpack_from(data, k)[0] - us) <= _RESYNC_WINDOW_US


def _stray_stamp(data: bytes, i: int, length: int, last_us: int | None) -> bool:
    """Whether the well-formed record at ``i``, right after a good one, has a wrong stamp alone: the
    next record starts with a magic byte and is within a day of the last good one (a clock that jumped
    stays where it jumped, and `_plausible` takes it)."""
    k = i + 8 + length
    return last_us is not None and k + 8 < len(data) and data[k + 8] in (0xFD, 0xFE) \
        and abs(_STAMP.unpack_from(data, k)[0] - last_us) <= _RESYNC_WINDOW_US


def _resync(data: bytes, start: int, last_us: int | None) -> int | None:
    """The first offset >= start where a plausible record begins, else None."""
    n = len(data)
    pos = start + 8
    while (m := _MAGIC.search(data, pos)) is not None:
        k = m.start() - 8
        length = _frame_length(data, k + 8)
        if length is not None and k + 8 + length <= n and _plausible(data, k, length, last_us):
            return k
        pos = m.start() + 1
    return None


def decode_tlog(path: str | Path, stats: TlogStats | None = None) -> Iterator[tuple[float, object]]:
    """(timestamp, pymavlink message) for every frame that decodes; ``stats`` counts what did not."""
    dec = FrameDecoder(datagram=True, counters=stats.frames if stats is not None else LinkCounters())
    for rec in read_records(path, stats=stats):
        for msg in dec.feed(rec.frame):
            yield rec.t, msg


def read_head(head: bytes) -> tuple[TlogStats, int]:
    """What the first bytes of a file hold: read as a tlog (its `TlogStats`, frames counted), and the
    frames that decode from them read as a raw MAVLink stream, stamps and all.

    The two tell a tlog from a raw stream (a serial dump, `mavlink-routerd`
    without --log) whatever its first byte: in a tlog both readings find
    the same frames (the raw one skips the stamps as junk).  In a raw stream
    the tlog reading takes the 8 bytes before a frame's magic as its stamp
    and the frame after them as its record, which in the frames of one
    kind, alike but for their last bytes, passes for a stamp within a day of
    the last; every frame taken so hides the one that ended in its "stamp",
    and the tlog reading finds about half of what the raw one does.
    """
    stats = TlogStats()
    dec = FrameDecoder(datagram=True, counters=stats.frames)
    for rec in _records(head, stats):
        dec.feed(rec.frame)
    raw = LinkCounters()
    FrameDecoder(datagram=False, counters=raw).feed(head)
    return stats, raw.received


#: `play` keeps gaps up to this long (a link that dropped out for a while); a longer one, or a stamp
#: going back, is the logger's clock jumping (or a first record stamped 0): played without a wait, s
MAX_PLAY_GAP_S = 60.0


async def play(path: str | Path, speed: float = 1.0) -> AsyncIterator[TlogRecord]:
    """Replay records keeping their spacing divided by ``speed`` (0 or inf: as fast as possible)."""
    loop = asyncio.get_running_loop()
    start_wall = loop.time()
    first: float | None = None
    prev = 0.0
    skipped = 0.0  # the clock's jumps so far, left out of the schedule
    for rec in read_records(path):
        if first is None:
            first = rec.t
        elif not 0.0 <= rec.t - prev <= MAX_PLAY_GAP_S:
            skipped += rec.t - prev
        prev = rec.t
        if speed and speed != float("inf"):
            due = start_wall + (rec.t - skipped - first) / speed
            delay = due - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
        yield rec
