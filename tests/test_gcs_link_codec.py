"""Framing: good frames survive the garbage around them, and every byte is accounted for."""

from __future__ import annotations

import os
import random

from hypothesis import given, settings
from hypothesis import strategies as st

os.environ["MAVLINK20"] = "1"

from gcs.link.codec import FrameDecoder, LinkCounters, SigningPolicy  # noqa: E402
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
    signed.signing.timestamp = 1000
    wrong = M.MAVLink(None, 1, 1)
    wrong.signing.secret_key = bytes(32 * [7])
    wrong.signing.sign_outgoing = True
    wrong.signing.timestamp = 5000
    plain = M.MAVLink(None, 1, 1)
    hb = M.MAVLink_heartbeat_message(1, 12, 0, 0, 3, 3)
    dec = FrameDecoder(datagram=True, signing=pol)
    assert len(dec.feed(hb.pack(signed))) == 1
    assert dec.feed(hb.pack(plain)) == []
    assert dec.feed(hb.pack(wrong)) == []
    c = dec.counters
    assert c.unsigned_rejected == 1 and c.bad_signature == 1 and c.unaccounted == 0
