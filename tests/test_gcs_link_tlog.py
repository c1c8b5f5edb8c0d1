"""Our tlogs are standard: pymavlink's mavutil reads them back, and so does our reader."""

from __future__ import annotations

import asyncio
import itertools
import os
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
import pytest  # noqa: E402

from gcs.link.tlog import TlogStats, TlogWriter, decode_tlog, play, read_records  # noqa: E402
from gcs.protocol.dialect import mavlink as M  # noqa: E402


def _write(path: Path, n: int) -> list[bytes]:
    enc = M.MAVLink(None, 3, 1)
    out = []
    t0 = time.time()
    with TlogWriter(path) as w:
        for i in range(n):
            msg = M.MAVLink_global_position_int_message(i, 474000000 + i, 85500000, 440000, 20000, 0, 0, 0, i)
            frame = msg.pack(enc)
            enc.seq = (enc.seq + 1) & 0xFF
            w.write(frame, t0 + i * 0.01)
            out.append(frame)
    return out


def test_mavutil_reads_our_tlog(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    _write(path, 300)
    conn = mavutil.mavlink_connection(str(path))
    got = []
    while True:
        m = conn.recv_match(type=["GLOBAL_POSITION_INT"])
        if m is None:
            break
        got.append(m.hdg)
    assert got == list(range(300))


def test_our_reader_and_player(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    frames = _write(path, 120)
    assert [r.frame for r in read_records(path)] == frames
    assert len(list(decode_tlog(path))) == 120

    async def replay() -> tuple[int, float]:
        t0 = time.monotonic()
        n = 0
        async for _ in play(path, speed=4.0):  # 1.2 s of log at 4x
            n += 1
        return n, time.monotonic() - t0

    n, dt = asyncio.run(replay())
    assert n == 120 and 0.2 < dt < 1.0


def test_a_clock_jump_or_a_bad_stamp_is_played_without_a_wait(tmp_path: Path) -> None:
    # A first record stamped 0 before real stamps (54 years to wait), a last one stamped a year ahead, a
    # logger's clock set back an hour: the gaps between them are no flight to keep.
    enc = M.MAVLink(None, 3, 1)
    path = tmp_path / "jumps.tlog"
    t0 = time.time()
    stamps = [0.0, *(t0 + 0.01 * i for i in range(1, 30)), *(t0 - 3600 + 0.01 * i for i in range(30)), t0 + 3e7]
    with TlogWriter(path) as w:
        for i, t in enumerate(stamps):
            w.write(M.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3).pack(enc), t)
            enc.seq = (enc.seq + 1) & 0xFF
    stats = TlogStats()
    assert len(list(read_records(path, stats))) == len(stamps) and stats.bad_stamps == 1  # the last one's

    async def replay() -> float:
        t_start = time.monotonic()
        async for _ in play(path, speed=1.0):
            pass
        return time.monotonic() - t_start

    assert asyncio.run(replay()) < 2.0  # 0.58 s of flight between the jumps


def test_a_cut_off_tail_is_ignored(tmp_path: Path) -> None:
    path = tmp_path / "cut.tlog"
    _write(path, 10)
    data = path.read_bytes()
    path.write_bytes(data[:-7])
    assert len(list(read_records(path))) == 9


def test_a_damaged_record_in_the_middle_loses_only_itself(tmp_path: Path) -> None:
    path = tmp_path / "hurt.tlog"
    _write(path, 20)
    good = list(read_records(path))
    data = bytearray(path.read_bytes())
    off = sum(8 + len(r.frame) for r in good[:7])
    data[off + 8] = 0x00  # record 8's frame magic: the old reader stopped here and lost 13 records
    path.write_bytes(bytes(data))
    stats = TlogStats()
    got = list(read_records(path, stats))
    assert [r.frame for r in got] == [r.frame for r in good[:7] + good[8:]]
    assert stats.bytes_skipped == 8 + len(good[7].frame) and stats.bytes_tail == 0


def test_a_tlog_with_random_damage_replays_what_is_left(tmp_path: Path) -> None:
    import random

    path = tmp_path / "fuzz.tlog"
    frames = _write(path, 2000)
    data = bytearray(path.read_bytes())
    rng = random.Random(7)
    for _ in range(60):  # 60 flipped bytes anywhere: headers, payloads, timestamps
        data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
    path.write_bytes(bytes(data))
    decoded = [m for _, m in decode_tlog(path)]
    # Each flip costs at most a record or two (CRC or framing); everything else still decodes.
    assert len(decoded) >= len(frames) - 2 * 60
    assert all(m.get_type() == "GLOBAL_POSITION_INT" for m in decoded)


def test_a_second_session_never_writes_into_an_existing_log(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    first = _write(path, 5)
    before = path.read_bytes()
    with TlogWriter(path) as w:  # same name again: the first flight stays as it was
        w.write(first[0])
    assert path.read_bytes() == before
    assert w.requested == path and w.path == tmp_path / "flight-1.tlog"
    assert len(list(read_records(w.path))) == 1
    with TlogWriter(path) as w3:
        pass
    assert w3.path == tmp_path / "flight-2.tlog"
    # An empty file may be a session that has not flushed yet: not written into either.
    (tmp_path / "empty.tlog").touch()
    with TlogWriter(tmp_path / "empty.tlog") as we, TlogWriter(tmp_path / "empty.tlog") as we2:
        pass
    assert (we.path.name, we2.path.name) == ("empty-1.tlog", "empty-2.tlog")
    (tmp_path / "dangling.tlog").symlink_to(tmp_path / "nowhere" / "x.tlog")
    with TlogWriter(tmp_path / "dangling.tlog") as wd:  # taken, as the open would find it: next name
        pass
    assert wd.path.name == "dangling-1.tlog"
    with pytest.raises(IsADirectoryError, match="is a directory"):
        TlogWriter(tmp_path)
    with TlogWriter(path, append=True) as wa:  # on purpose
        wa.write(first[1])
    assert wa.path == path and len(list(read_records(path))) == 6


def test_the_cli_says_where_a_session_log_went(tmp_path: Path, capsys) -> None:
    from gcs.cli import main as gcs_main

    path = tmp_path / "watch.tlog"
    path.write_bytes(b"\x00" * 8)  # somebody's earlier log
    assert gcs_main(["watch", "--connect", "udpin:127.0.0.1:0", "--duration", "0", "--tlog", str(path)]) == 0
    err = capsys.readouterr().err
    assert f"{path} exists, not touched; this session goes to {tmp_path / 'watch-1.tlog'}" in err
    assert path.read_bytes() == b"\x00" * 8


def _restamp(path: Path, stamp) -> None:
    """Rewrite every record's time stamp as ``stamp(index, old_us)``."""
    data = bytearray(path.read_bytes())
    i = k = 0
    while i < len(data):
        length = 12 + data[i + 9] + (13 if data[i + 10] & 1 else 0)
        old = int.from_bytes(data[i:i + 8], "big")
        data[i:i + 8] = int(stamp(k, old)).to_bytes(8, "big")
        i += 8 + length
        k += 1
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("stamp", [
    lambda k, us: us + (10 * 365 * 86_400 * 10**6 if k >= 40 else 0),  # the clock jumps 10 years at record 40
    lambda k, us: us - 1_700_000_000 * 10**6 if k < 50 else us,  # a logger without a clock, set by NTP mid-way
    lambda k, us: 0 if k == 0 else us,  # the first record stamped 0
])
def test_a_clock_that_jumps_loses_no_record(tmp_path: Path, stamp) -> None:
    # The old reader took a record only within a day of the last good one: after a jump it never
    # took another, and lost the rest of the file without a word.
    path = tmp_path / "jump.tlog"
    frames = _write(path, 100)
    _restamp(path, stamp)
    stats = TlogStats()
    assert [r.frame for r in read_records(path, stats=stats)] == frames
    assert stats.records == 100 and stats.bytes_skipped == 0 and stats.bytes_read == stats.bytes_total


def test_the_stats_count_what_damage_cost(tmp_path: Path) -> None:
    path = tmp_path / "hurt.tlog"
    frames = _write(path, 30)
    data = bytearray(path.read_bytes())
    off = sum(8 + len(f) for f in frames[:10])
    data[off + 8] = 0x00  # record 11's magic: the record is passed over
    data[off + 8 + len(frames[10]) + 8 + 20] ^= 0xFF  # record 12's payload: its CRC fails
    path.write_bytes(bytes(data))
    stats = TlogStats()
    assert len(list(decode_tlog(path, stats))) == 28
    assert stats.records == 29 and stats.bytes_skipped == 8 + len(frames[10]) and stats.frames.bad_crc == 1


@pytest.mark.parametrize("tail", [b"", b"\0" * 2000, "stamp+1", "stamp+2", "half"])
def test_a_log_that_ends_in_a_cut_record_or_zeros_loses_nothing_and_is_not_damage(tmp_path: Path, tail) -> None:
    # A power cut leaves zeros after the last record, a killed logger a record cut anywhere (after 1 or
    # 2 bytes of its frame, the header is not even whole): the normal ends of a log.
    path = tmp_path / "end.tlog"
    frames = _write(path, 20)
    data = path.read_bytes()
    last = data[-(8 + len(frames[-1])):]
    cut = {"stamp+1": last[:9], "stamp+2": last[:10], "half": last[:20]}
    path.write_bytes(data + (tail if isinstance(tail, bytes) else cut[tail]))
    stats = TlogStats()
    assert [r.frame for r in read_records(path, stats)] == frames
    assert stats.bytes_skipped == 0 and stats.bytes_tail == path.stat().st_size - len(data)


def test_one_record_then_a_torn_one_keeps_the_first(tmp_path: Path) -> None:
    path = tmp_path / "torn.tlog"
    frames = _write(path, 2)
    data = path.read_bytes()
    path.write_bytes(data[:-5])
    stats = TlogStats()
    assert [r.frame for r in read_records(path, stats)] == frames[:1] and stats.bytes_skipped == 0


def test_finding_the_next_record_is_linear_in_the_damage(tmp_path: Path) -> None:
    # Every 0xFD a candidate that fails, and no 0xFE at all: the reader looked for the next 0xFE from
    # every candidate again, so 1.6 MB took 8.5 s (4x the bytes, 12x the time).
    path = tmp_path / "fd.tlog"
    frames = _write(path, 1)
    path.write_bytes(path.read_bytes() + b"\xfd\x00" * 400_000)
    t0 = time.process_time()
    stats = TlogStats()
    assert [r.frame for r in read_records(path, stats)] == frames
    assert stats.bytes_skipped == 800_000 and time.process_time() - t0 < 5.0


@pytest.mark.parametrize("fill", [b"\0", b"\xff"])
def test_a_power_cut_record_made_up_by_the_fill_after_it_is_the_end_not_damage(tmp_path: Path, fill: bytes) -> None:
    # A last record cut off, then zeros (a power cut) or 0xFF (erased flash): the fill made the cut
    # frame whole in length, so it was taken as a record and counted as a bad CRC (the replay called
    # the normal end of a log damage), and after 0xFF the rest counted as bytes in no record.
    path = tmp_path / "cut.tlog"
    frames = _write(path, 20)
    data = path.read_bytes()
    path.write_bytes(data[:-7] + fill * 5000)
    stats = TlogStats()
    assert [m.hdg for _, m in decode_tlog(path, stats)] == list(range(19))
    assert stats.records == 19 and stats.frames.bad_crc == 0 and stats.bytes_skipped == 0
    assert stats.bytes_tail == 8 + len(frames[-1]) - 7 + 5000
    path.write_bytes(data + fill * 5000)  # a whole last record before the fill is kept
    assert [r.frame for r in read_records(path)] == frames


def test_a_whole_record_with_a_wrong_stamp_alone_is_kept(tmp_path: Path) -> None:
    # One record in 10 stamped 0 between good ones, each record where the last ended: the reader
    # passed over each of them as damage (and its message was lost), though its frame is whole.
    path = tmp_path / "glitch.tlog"
    frames = _write(path, 100)
    _restamp(path, lambda k, us: 0 if k % 10 == 5 else us)
    stats = TlogStats()
    got = list(read_records(path, stats))
    assert [r.frame for r in got] == frames
    assert stats.bad_stamps == 10 and stats.bytes_skipped == 0
    # The glitch takes the last good stamp: `play` keeps the spacing and waits no years.
    assert all(b.t >= a.t for a, b in itertools.pairwise(got)) and got[5].t == got[4].t


def test_the_head_of_a_raw_stream_reads_as_half_a_tlog(tmp_path: Path) -> None:
    from gcs.link.tlog import read_head

    path = tmp_path / "flight.tlog"
    frames = _write(path, 500)
    stats, raw = read_head(path.read_bytes())
    assert stats.frames.received == raw == 500
    for junk in (b"\x01", frames[0][5:]):  # one junk byte first; or starting mid-frame
        stats, raw = read_head(junk + b"".join(frames[1:]))
        assert raw >= 498 and stats.frames.received < raw / 1.5, (stats.frames.received, raw)
