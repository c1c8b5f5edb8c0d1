"""Framing: good frames survive the garbage around them, and every byte is accounted for."""

from __future__ import annotations

import os
import random

from hypothesis import given, settings
from hypothesis import strategies as st

os.environ["MAVLINK20"] = "1"

from gcs.link.codec import NEW_STREAM_WINDOW, FrameDecoder, LinkCounters, SigningPolicy, signing_timestamp_now  # noqa: E402
from gcs.protocol.dialect import mavlink as M  # noqa: E402


def frames(n: int, seed: int = 0, mav1: bool = False, sysid: int = 1) -> list[bytes]:
    rng = random.Random(seed)
    enc = M.MAVLink(None, sysid, 1)
    out = []
    for i in range(n):
        k = i % 4
        if k == 0:
            msg = M.MAVLink_heartbeat_message(1, 12, 0, 0, 3, 3)
        elif k == 1:
            msg = M.MAVLink_global_position_int_message(i, rng.randint(-900000000, 900000000), 85500000, 440000,
                                                        20000, 1, 2, 3, 9000)
        elif k == 2:
            msg = M.MAVLink_distance_sensor_message(i, 20, 12000, rng.randint(20, 12000), 0, i % 16, 0, 0)
        else:
            msg = M.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        out.append(msg.pack(enc, force_mavlink1=mav1))
        enc.seq = (enc.seq + 1) & 0xFF
    return out


def test_clean_stream_in_odd_chunks_decodes_everything() -> None:
    fs = frames(400) + frames(40, mav1=True, sysid=2)
    data = b"".join(fs)
    dec = FrameDecoder(datagram=False)
    got = []
    rng = random.Random(5)
    i = 0
    while i < len(data):
        step = rng.randint(1, 300)
        got += dec.feed(data[i:i + step])
        i += step
    assert len(got) == len(fs)
    c = dec.counters
    assert c.bad_crc == 0 and c.bytes_skipped == 0 and c.unaccounted == 0 and c.pending == 0
    assert c.seq_gaps == 0


def test_a_lying_header_does_not_swallow_the_next_frames() -> None:
    fs = frames(10)
    # A header claiming 255 bytes of payload, followed by real frames: pymavlink's
    # parse_buffer loses those frames; we resync at the next magic.
    data = b"\xfd\xff\x00\x00\x00\x01\x01\x21\x00\x00" + b"".join(fs)
    dec = FrameDecoder(datagram=True)
    got = dec.feed(data)
    assert len(got) == 10
    assert dec.counters.unaccounted == 0


def test_a_length_that_runs_past_a_datagram_does_not_cost_the_frames_after_it() -> None:
    # A corrupted length byte near a datagram's end: the frame claims more than is left, and the
    # decoder used to stop there, losing the whole frames behind it (the stub packs up to 1200 bytes).
    fs = frames(6)
    for mav1 in (False, True):
        gs = frames(6, mav1=mav1) if mav1 else fs
        lying = bytearray(gs[3])
        lying[1] = min(255, lying[1] + 200)
        dec = FrameDecoder(datagram=True)
        got = dec.feed(b"".join([*gs[:3], bytes(lying), *gs[3 + 1:]]))
        assert [m.get_msgbuf() for m in got] == [*gs[:3], *gs[4:]]
        assert dec.counters.unaccounted == 0 and dec.counters.dropped == 0
    # A frame really cut short at the end still counts as one dropped, its bytes as bad.
    dec = FrameDecoder(datagram=True)
    got = dec.feed(b"".join(fs[:5]) + fs[5][:-4])
    assert len(got) == 5 and dec.counters.dropped == 1 and dec.counters.bytes_bad == len(fs[5]) - 4
    assert dec.counters.bytes_skipped == 0 and dec.counters.unaccounted == 0


def test_bad_crc_is_counted_and_neighbours_survive() -> None:
    fs = frames(30)
    bad = bytearray(fs[10])
    bad[-1] ^= 0x55
    stream = b"".join(fs[:10]) + bytes(bad) + b"".join(fs[11:])
    dec = FrameDecoder(datagram=False)
    got = dec.feed(stream)
    assert len(got) == 29
    assert dec.counters.bad_crc >= 1
    assert dec.counters.seq_gaps == 1
    assert dec.counters.unaccounted == 0


def test_unknown_message_id_is_counted() -> None:
    enc = M.MAVLink(None, 1, 1)
    good = M.MAVLink_heartbeat_message(1, 12, 0, 0, 3, 3).pack(enc)
    unknown = bytearray(good)
    unknown[7:10] = (60000).to_bytes(3, "little")  # no such message in the dialect
    dec = FrameDecoder(datagram=True)
    got = dec.feed(bytes(unknown) + good)
    assert len(got) == 1 and dec.counters.unknown_id == 1 and dec.counters.unaccounted == 0


def test_one_megabyte_of_mutated_and_random_frames_never_raises() -> None:
    rng = random.Random(2026)
    base = frames(200, seed=1)
    chunks = []
    total = 0
    while total < 1_000_000:
        r = rng.random()
        if r < 0.4:
            b = bytearray(rng.choice(base))
            for _ in range(rng.randint(1, 4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            chunk = bytes(b)
        elif r < 0.6:
            chunk = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
        elif r < 0.7:
            f = rng.choice(base)
            chunk = f[: rng.randint(1, len(f))]
        elif r < 0.75:
            chunk = bytes([0xFD, rng.randrange(256), rng.randrange(256)]) + bytes(rng.getrandbits(8) for _ in range(20))
        else:
            chunk = rng.choice(base)
        chunks.append(chunk)
        total += len(chunk)
    for datagram in (True, False):
        counters = LinkCounters()
        dec = FrameDecoder(datagram=datagram, counters=counters)
        n = 0
        for i in range(0, len(chunks), 3):
            n += len(dec.feed(b"".join(chunks[i:i + 3])))
        assert counters.unaccounted == 0
        assert counters.received == n
        assert n >= sum(1 for c in chunks if c in base) * 0.9  # nearly every clean frame comes through
        assert counters.bad_crc > 0


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=2000), st.booleans())
def test_any_bytes_keep_the_books(data: bytes, datagram: bool) -> None:
    dec = FrameDecoder(datagram=datagram)
    dec.feed(data)
    dec.feed(data[::-1])
    assert dec.counters.unaccounted == 0


def test_signing_required_refuses_unsigned_and_wrong_keys() -> None:
    key = bytes(range(32))
    pol = SigningPolicy(keys={1: key}, required={1})
    signed = M.MAVLink(None, 1, 1)
    signed.signing.secret_key = key
    signed.signing.sign_outgoing = True
    signed.signing.timestamp = signing_timestamp_now()
    wrong = M.MAVLink(None, 1, 1)
    wrong.signing.secret_key = bytes(32 * [7])
    wrong.signing.sign_outgoing = True
    wrong.signing.timestamp = signing_timestamp_now() + 500
    plain = M.MAVLink(None, 1, 1)
    hb = M.MAVLink_heartbeat_message(1, 12, 0, 0, 3, 3)
    dec = FrameDecoder(datagram=True, signing=pol)
    assert len(dec.feed(hb.pack(signed))) == 1
    assert dec.feed(hb.pack(plain)) == []
    assert dec.feed(hb.pack(wrong)) == []
    c = dec.counters
    assert c.unsigned_rejected == 1 and c.bad_signature == 1 and c.unaccounted == 0


# ------------------------------------------------------------------ fast paths
# The decoder builds message objects without pymavlink's decode, and the link frames
# prepacked payloads without pymavlink's pack: both must give what pymavlink gives.


def _fields(msg: object) -> str:
    d = {k: v for k, v in msg.__dict__.items() if k not in ("_header", "_msgbuf", "_payload")}
    return repr(sorted(d.items()))  # repr: NaN floats equal themselves


def test_fast_decode_builds_what_pymavlink_builds_for_every_message() -> None:
    rng = random.Random(11)
    checked = 0
    for msg_id, cls in sorted(M.mavlink_map.items()):
        for _ in range(3):
            payload = bytes(rng.getrandbits(8) for _ in range(cls.unpacker.size))
            try:
                ref = M.MAVLink(None, 0, 0).decode(bytearray(_frame(cls, payload, seq=9)))
            except Exception:
                continue  # a payload pymavlink refuses (e.g. bad UTF-8 in a string field)
            got = FrameDecoder(datagram=True).feed(_frame(cls, payload, seq=9))
            assert len(got) == 1, cls.msgname
            msg = got[0]
            assert type(msg) is type(ref) and _fields(msg) == _fields(ref), cls.msgname
            h, r = msg.get_header(), ref.get_header()
            assert (h.msgId, h.seq, h.srcSystem, h.srcComponent, h.mlen) == (r.msgId, r.seq, r.srcSystem,
                                                                                r.srcComponent, r.mlen)
            assert bytes(msg.get_msgbuf()) == bytes(ref.get_msgbuf()) and msg.get_crc() == ref.get_crc()
            checked += 1
    assert checked > 2 * len(M.mavlink_map)


def _frame(cls: type, payload: bytes, seq: int) -> bytes:
    """A MAVLink 2 frame of a raw payload (truncated as MAVLink 2 does), from sysid 3 comp 4."""
    from fastcrc.crc16 import mcrf4xx

    body = payload.rstrip(b"\x00") or payload[:1]
    head = bytes((0xFD, len(body), 0, 0, seq, 3, 4)) + cls.id.to_bytes(3, "little")
    crc = mcrf4xx(bytes([cls.crc_extra]), mcrf4xx(head[1:] + body, 0xFFFF))
    return head + body + crc.to_bytes(2, "little")


def test_one_frame_datagrams_and_multi_frame_datagrams_count_alike() -> None:
    fs = frames(40)
    one, many = FrameDecoder(datagram=True), FrameDecoder(datagram=True)
    got_one = [m for f in fs for m in one.feed(f)]
    got_many = many.feed(b"".join(fs))
    assert [_fields(m) for m in got_one] == [_fields(m) for m in got_many]
    a, b = one.counters, many.counters
    assert (a.received, a.bytes_in, a.bytes_good, a.seq_gaps, a.unaccounted) == \
        (b.received, b.bytes_in, b.bytes_good, b.seq_gaps, 0)
    bad = bytearray(fs[3])
    bad[-1] ^= 1  # bad CRC in a one-frame datagram: the scan counts it as before
    assert one.feed(bytes(bad)) == [] and one.counters.bad_crc == 1 and one.counters.unaccounted == 0


def test_prepacked_frames_match_pymavlink_signed_and_unsigned() -> None:
    from gcs.link.codec import frame_v2
    from gcs.protocol.dialect import PrepackedMissionItemInt

    rng = random.Random(3)
    key = bytes(rng.getrandbits(8) for _ in range(32))
    for i in range(50):
        fields = (rng.randrange(256), rng.randrange(256), rng.randrange(65536), rng.randrange(20), rng.randrange(65536),
                  rng.randrange(2), rng.randrange(2), rng.random(), 0.0, -rng.random(), float(i), rng.randrange(-2**31, 2**31),
                  0 if i % 3 else rng.randrange(2**31), 0.0 if i % 5 == 0 else 1.5, rng.randrange(3) if i % 2 else 0)
        item = PrepackedMissionItemInt.of(*fields)
        ref = PrepackedMissionItemInt(*fields)
        assert _fields(item) == _fields(ref)
        mav = M.MAVLink(None, 255, 190)
        mav.seq = i
        assert frame_v2(item._wire, i, 255, 190) == ref.pack(mav)
        mav.seq = i
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.link_id, mav.signing.timestamp = 2, 10**12 + i
        assert frame_v2(item._wire, i, 255, 190, key, 2, 10**12 + i) == ref.pack(mav)
    # all-zero payload: MAVLink 2 keeps one byte
    zero = PrepackedMissionItemInt.of(*([0] * 15))
    assert frame_v2(zero._wire, 0, 1, 1) == PrepackedMissionItemInt(*([0] * 15)).pack(M.MAVLink(None, 1, 1))


def test_signed_frames_old_for_a_new_stream_or_replayed_are_refused() -> None:
    # Message Signing, "Timestamp Handling": a new (sysid, compid, link) stream is
    # accepted only within a minute of our current timestamp; a known stream only forward.
    key = bytes(range(32))
    now = [10**12]
    pol = SigningPolicy(keys={1: key}, required={1})

    def signer(ts: int, link_id: int = 0) -> M.MAVLink:
        mav = M.MAVLink(None, 1, 1)
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp, mav.signing.link_id = ts, link_id
        return mav

    hb = M.MAVLink_heartbeat_message(1, 12, 0, 0, 3, 3)
    dec = FrameDecoder(datagram=True, signing=pol, clock=lambda: now[0])
    recorded = hb.pack(signer(now[0] - NEW_STREAM_WINDOW - 1))  # captured more than a minute ago
    assert dec.feed(recorded) == [] and dec.counters.old_timestamp == 1
    fresh = hb.pack(signer(now[0] - NEW_STREAM_WINDOW // 2))  # 30 s behind: a new stream may start there
    assert len(dec.feed(fresh)) == 1
    assert dec.feed(fresh) == [] and dec.counters.old_timestamp == 2  # the same frame again: a replay
    # The same old frames on another link id are a new stream, and still too old.
    assert dec.feed(hb.pack(signer(now[0] - NEW_STREAM_WINDOW - 1, link_id=3))) == []
    # A restarted decoder (a new FrameDecoder, e.g. the TCP link reconnected) keeps the rule:
    # frames recorded before are not accepted because the stream is "new" again.
    now[0] += 10 * NEW_STREAM_WINDOW
    again = FrameDecoder(datagram=True, signing=pol, clock=lambda: now[0])
    assert again.feed(fresh) == [] and again.counters.old_timestamp == 1
    assert len(again.feed(hb.pack(signer(now[0])))) == 1
    c = again.counters
    assert c.bad_signature == 0 and c.unaccounted == 0
