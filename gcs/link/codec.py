"""MAVLink frames out of byte chunks, with every byte accounted for.

pymavlink's codec (`MAVLink.decode`) is the source of truth for ids, CRC
extras, layouts and signatures; what this module adds is the framing.
pymavlink's own `parse_buffer` consumes a frame's whole claimed length when
the frame turns out bad, so one corrupt header can swallow the good frames
behind it; here a bad frame costs one byte and the scan resumes at the
next magic, as the MAVLink C library's parser effectively does.

Datagram links (UDP) decode each chunk on its own (a frame never spans
datagrams, so a truncated frame at the end cannot eat the next datagram);
stream links (TCP, serial) carry partial frames over to the next chunk.

Counters add up: ``bytes_in == bytes_good + bytes_bad + bytes_skipped +
pending`` at every moment (`LinkCounters.unaccounted` is zero).
"""

from __future__ import annotations

import hashlib
import struct
import time
from dataclasses import dataclass, field
from typing import Callable

from gcs.protocol.dialect import mavlink

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
SIGNED = 0x01
MAX_FRAME = 10 + 255 + 2 + 13
SIGNING_EPOCH = 1420070400  # 2015-01-01T00:00:00Z; MAVLink 2 signing timestamps count 10 us from here
# Message Signing, "Timestamp Handling": a stream (sysid, compid, link id) not seen
# before is accepted only with a timestamp at most one minute (6e6 x 10 us) behind
# our current timestamp, so that frames recorded earlier cannot be replayed as a
# "new" stream (after a reboot of either side, or under another link id).
NEW_STREAM_WINDOW = 6_000_000


def signing_timestamp_now() -> int:
    return int((time.time() - SIGNING_EPOCH) * 1e5)

_MAP = mavlink.mavlink_map
_ZEROS = [bytes(k) for k in range(256)]
_HEADER = mavlink.MAVLink_header
_CRC = struct.Struct("<H")
try:  # the same CRC routine pymavlink's x25crc uses when fastcrc is there (PEERS.md)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except Exception:  # pragma: no cover - without fastcrc every frame takes pymavlink's own path
    _mcrf4xx = None


class _Layout:
    """How to turn one message class's payload into the object `MAVLink.decode` builds.

    Taken from the class itself (``unpacker``, ``orders``, ``lengths``,
    ``crc_extra``), exactly as pymavlink's decoder reads them, so the dialect
    stays the source of truth; ``build(t)`` maps the unpacked tuple to the
    constructor's arguments (arrays as lists, strings NUL-stripped).

    ``make(t, header)`` builds the message object itself. For the classes
    whose constructor only stores its arguments (all but those with string
    fields, which keep a ``_*_raw`` copy), it fills the instance dict in one
    go instead of running ``MAVLink_message.__init__`` (which allocates a
    header only for us to replace it): the same attributes, checked against
    the real constructor on two payloads when the layout is made, else the
    constructor is used.
    """

    __slots__ = ("cls", "unpack", "size", "crc_extra", "build", "make")

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.unpack = cls.unpacker.unpack
        self.size = cls.unpacker.size
        self.crc_extra = bytes([cls.crc_extra])
        sample = cls.unpacker.unpack(bytes(self.size))
        lengths = cls.lengths
        parts = []
        for order in cls.orders:
            n = lengths[order]
            tip = sum(lengths[:order])
            if n == 1 or isinstance(sample[tip], bytes):
                parts.append(f"t[{tip}].rstrip(b'\\x00')" if isinstance(sample[tip], bytes) else f"t[{tip}]")
            else:
                parts.append(f"list(t[{tip}:{tip + n}])")
        self.build = eval(f"lambda t: ({', '.join(parts)}{',' if len(parts) == 1 else ''})")  # noqa: S307
        self.make = self._direct(parts) or self._via_constructor()

    def _via_constructor(self):  # type: ignore[no-untyped-def]
        cls, build = self.cls, self.build

        def make(t: tuple, header: object) -> object:
            msg = cls(*build(t))
            msg._header = header
            return msg

        return make

    def _direct(self, parts: list[str]):  # type: ignore[no-untyped-def]
        cls = self.cls
        try:
            ref = cls(*self.build(self.unpack(bytes(self.size))))
        except Exception:
            return None
        names = list(cls.fieldnames)
        if set(ref.__dict__) != set(MESSAGE_BASE_ATTRS) | set(names) | {"_instance_offset"} \
                or len(names) != len(parts):
            return None  # the constructor does more than store its arguments
        consts = {k: v for k, v in ref.__dict__.items() if k not in names and k != "_header"}
        # Attribute stores in the constructor's order (3x faster than the constructor,
        # and than assigning a ready dict, which loses CPython's shared-key layout).
        lines = ["def make(t, header):", "    o = _new(_cls)", "    o._header = header"]
        lines += [f"    o.{k} = _c[{k!r}]" for k in consts]
        lines += [f"    o.{n} = {e}" for n, e in zip(names, parts)]
        lines.append("    return o")
        ns = {"_c": consts, "_new": object.__new__, "_cls": cls}
        exec("\n".join(lines), ns)  # noqa: S102
        make = ns["make"]
        # Check against the real constructor (two payloads, so no field is a constant by luck).
        for fill in (0, 0x5A):
            t = self.unpack(bytes([fill]) * self.size)
            try:
                want = cls(*self.build(t)).__dict__
            except Exception:
                return None
            got = make(t, None).__dict__
            want = {k: v for k, v in want.items() if k != "_header"}
            got = {k: v for k, v in got.items() if k != "_header"}
            if repr(want) != repr(got):  # repr: NaN floats compare unequal to themselves
                return None
        return make


# The attributes `MAVLink_message.__init__` gives every message.
MESSAGE_BASE_ATTRS = tuple(mavlink.MAVLink_message(0, "x").__dict__)


_LAYOUTS: dict[type, _Layout] = {}
_BY_ID: dict[int, _Layout] = {}  # the express lane's lookup: message id -> layout


def _layout(cls: type) -> _Layout:
    lay = _LAYOUTS.get(cls)
    if lay is None:
        lay = _LAYOUTS[cls] = _Layout(cls)
    return lay


def single_frame_fields(data: bytes) -> tuple | None:
    """The payload fields (in wire order) of a datagram that is exactly one sound,
    unsigned MAVLink 2 frame of a known message, else None. For the express lane:
    the CRC is checked with the dialect's CRC_EXTRA, nothing else is built."""
    n = len(data)
    if n < 12 or data[0] != MAGIC_V2 or data[2] != 0 or data[1] + 12 != n or _mcrf4xx is None:
        return None
    msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
    lay = _BY_ID.get(msg_id)
    if lay is None:
        # Cached by id: only the wire layout is used here, and a class registered
        # later for the same id (dialect.py's extensions, the stub's) has the same one.
        cls = _MAP.get(msg_id)
        if cls is None:
            return None
        lay = _BY_ID[msg_id] = _LAYOUTS.get(cls) or _layout(cls)
    pend = n - 2
    if _mcrf4xx(lay.crc_extra, _mcrf4xx(data[1:pend], 0xFFFF)) != data[pend] | (data[n - 1] << 8):
        return None
    size = lay.size
    payload = data[10:pend]
    if n - 12 < size:
        payload += _ZEROS[size - n + 12]
    elif n - 12 > size:
        payload = payload[:size]
    return lay.unpack(payload)


def frame_v2(wire: tuple[int, bytes, bytes], seq: int, sysid: int, compid: int,
             key: bytes | None = None, link_id: int = 0, timestamp: int = 0) -> bytes:
    """A MAVLink 2 frame around a payload packed ahead (`gcs.protocol.dialect.wire_form`).

    The per-send work of a frame whose payload is known: ten header bytes,
    the CRC (over the header after the magic, the id and payload, then
    CRC_EXTRA) and, with a key, the signature: link id, 48-bit timestamp
    and the first 6 bytes of SHA-256(key + frame + link id + timestamp)
    (MAVLink 2 signing, the same bytes pymavlink's ``sign_packet`` makes).
    Needs fastcrc (`FAST_FRAMING`); callers fall back to pymavlink without it.
    """
    plen, tail, crc_extra = wire
    head = bytes((MAGIC_V2, plen, SIGNED if key is not None else 0, 0, seq, sysid, compid))
    crc = _mcrf4xx(crc_extra, _mcrf4xx(tail, _mcrf4xx(head[1:], 0xFFFF)))
    frame = head + tail + _CRC.pack(crc)
    if key is None:
        return frame
    stamp = bytes((link_id,)) + (timestamp & 0xFFFFFFFFFFFF).to_bytes(6, "little")
    frame += stamp
    return frame + hashlib.sha256(key + frame).digest()[:6]


FAST_FRAMING = _mcrf4xx is not None


@dataclass
class LinkCounters:
    bytes_in: int = 0
    bytes_out: int = 0
    bytes_good: int = 0  # in frames that decoded
    bytes_bad: int = 0  # in frames that failed (CRC, signature, length)
    bytes_skipped: int = 0  # between frames: garbage, or the first byte of a bad frame header
    received: int = 0  # messages decoded and handed on
    sent: int = 0
    bad_crc: int = 0
    bad_signature: int = 0
    unsigned_rejected: int = 0
    old_timestamp: int = 0  # signed frames refused for their timestamp (replayed, or too old for a new stream)
    unknown_id: int = 0
    dropped: int = 0  # frames cut short (end of a datagram) or refused after decoding
    seq_gaps: int = 0  # missing sequence numbers, summed over senders
    seq_repeats: int = 0  # repeated or late sequence numbers (duplication, reordering)

    pending: int = 0  # bytes held for the next chunk (stream links only)

    @property
    def unaccounted(self) -> int:
        return self.bytes_in - self.bytes_good - self.bytes_bad - self.bytes_skipped - self.pending


@dataclass
class SigningPolicy:
    """Keys by vehicle sysid; with ``required`` a vehicle's unsigned frames are refused."""

    keys: dict[int, bytes] = field(default_factory=dict)
    required: set[int] = field(default_factory=set)

    def key_for(self, sysid: int) -> bytes | None:
        return self.keys.get(sysid)


def _accept_unsigned(mav: object, msg_id: int) -> bool:
    return True


class FrameDecoder:
    """Feed byte chunks; get decoded pymavlink messages (each with its raw frame in ``_msgbuf``)."""

    def __init__(self, *, datagram: bool, counters: LinkCounters | None = None,
                 signing: SigningPolicy | None = None, clock: Callable[[], int] = signing_timestamp_now) -> None:
        self.datagram = datagram
        self.counters = counters or LinkCounters()
        self.signing = signing
        self._clock = clock  # signing time (10 us since 2015), for the new-stream window
        self._mav = mavlink.MAVLink(None, 0, 0)
        # Our current timestamp: the clock, or the newest accepted frame if that is later
        # (pymavlink's starts at 0, which lets any old frame open a new stream).
        self._mav.signing.timestamp = clock()
        self._buf = b""
        self._last_seq: dict[tuple[int, int], int] = {}

    def feed(self, data: bytes) -> list[mavlink.MAVLink_message]:
        c = self.counters
        n = len(data)
        if self.datagram and n >= 12 and data[0] == MAGIC_V2 and data[2] == 0 and data[1] + 12 == n \
                and _mcrf4xx is not None:
            # One unsigned MAVLink 2 frame filling the datagram, the common case (and
            # every request of a mission upload): decoded without the scan below. Any
            # doubt (bad CRC, signing required, unknown id) takes the scan, which counts it.
            pol = self.signing
            if pol is None or data[5] not in pol.required:
                msg = self._single(data if type(data) is bytes else bytes(data), n)
                if msg is not None:
                    self.count_single(data, n)
                    return [msg]
        c.bytes_in += n
        if self.datagram:
            buf = data
        else:
            buf = self._buf + data if self._buf else data
        out: list[mavlink.MAVLink_message] = []
        n = len(buf)
        i = 0
        find = buf.find
        pol = self.signing
        # Fast path: unsigned frames we need not check a signature on are decoded
        # here (the work of `MAVLink.decode`, minus what the framing above already
        # did); everything else goes through pymavlink's decoder (`_decode`).
        open_all = _mcrf4xx is not None and (pol is None or (not pol.keys and not pol.required))
        may_fast = _mcrf4xx is not None
        crc16 = _mcrf4xx
        layouts = _LAYOUTS
        last_seq = self._last_seq
        # A datagram holds whole frames: one that claims more bytes than are left is damaged (a
        # corrupted length byte), and the frames after it are looked for a byte on instead of
        # dropping the rest of the datagram with it. Where none follows, it was a frame cut short:
        # the books are put back as they stood there (``cut``) and it counts as one dropped.
        cut: tuple[int, int, int, int, int] | None = None
        while i < n:
            b = buf[i]
            if b == MAGIC_V2 or b == MAGIC_V1:
                j = i
            else:
                j2 = find(b"\xfd", i)
                j1 = find(b"\xfe", i)
                if j2 < 0 and j1 < 0:
                    c.bytes_skipped += n - i
                    i = n
                    break
                j = j1 if j2 < 0 or 0 <= j1 < j2 else j2
                c.bytes_skipped += j - i
                i = j
                b = buf[j]
            if (b == MAGIC_V2 and n - j < 10) or (b == MAGIC_V1 and n - j < 6):
                total = n - j + 1  # the header itself runs past the end
            elif b == MAGIC_V2:
                length, incompat = buf[j + 1], buf[j + 2]
                if incompat & ~SIGNED:
                    c.bytes_skipped += 1  # unknown incompatibility flag: not a frame we may parse
                    i = j + 1
                    continue
                total = 12 + length + (13 if incompat & SIGNED else 0)
                msg_id = buf[j + 7] | (buf[j + 8] << 8) | (buf[j + 9] << 16)
                sysid, compid, seq = buf[j + 5], buf[j + 6], buf[j + 4]
                hlen = 10
            else:
                length = buf[j + 1]
                incompat = 0
                total = 8 + length
                msg_id = buf[j + 5]
                sysid, compid, seq = buf[j + 3], buf[j + 4], buf[j + 2]
                hlen = 6
            if n - j < total:
                if not self.datagram:
                    break
                cut = cut or (j, c.bytes_skipped, c.bytes_bad, c.unknown_id, c.bad_crc)
                c.bytes_skipped += 1
                i = j + 1
                continue
            end = j + total
            cls = _MAP.get(msg_id)
            if cls is None:
                # No CRC_EXTRA to check it with: believe it is a frame of another
                # dialect only if another frame (or the end) follows it.
                if end == n or buf[end] in (MAGIC_V1, MAGIC_V2):
                    c.unknown_id += 1
                    c.bytes_bad += total
                    i = end
                else:
                    c.bytes_skipped += 1
                    i = j + 1
                continue
            # An unsigned frame from a vehicle whose signing is not required is
            # accepted whether or not we hold its key: no signature to check.
            if not incompat and (open_all or (may_fast and sysid not in pol.required)):
                lay = layouts.get(cls) or _layout(cls)
                pend = end - 2
                crc = crc16(lay.crc_extra, crc16(buf[j + 1:pend], 0xFFFF))
                if crc != buf[pend] | (buf[pend + 1] << 8):
                    msg = None
                else:
                    size = lay.size
                    plen = length
                    payload = buf[j + hlen:pend]
                    if plen < size:  # MAVLink 2 truncates trailing zeros: pad them back
                        payload += _ZEROS[size - plen]
                    elif plen > size:
                        payload = payload[:size]
                    try:
                        msg = lay.make(lay.unpack(payload), _HEADER(msg_id, incompat, buf[j + 3] if hlen == 10 else 0,
                                                                    length, seq, sysid, compid))
                    except Exception:  # a payload the class refuses: treat as corrupt
                        msg = None
                    else:
                        # bytes, not pymavlink's bytearray: slicing a whole datagram is free,
                        # and nobody may edit a received frame anyway.
                        frame = buf[j:end] if type(buf) is bytes else bytes(buf[j:end])
                        msg._msgbuf = frame
                        msg._payload = frame[6:-2]  # (sic) as pymavlink's decode sets it
                        msg._crc = crc
            else:
                msg = self._decode(bytearray(buf[j:end]), sysid)
            if msg is None:  # bad CRC: resync one byte on
                c.bad_crc += 1
                c.bytes_skipped += 1
                i = j + 1
                continue
            if msg is False:  # signature refused: the frame itself was sound
                c.bytes_bad += total
                i = end
                cut = None
                continue
            c.bytes_good += total
            c.received += 1
            # Sequence tracking (inline `_track_seq`: this loop runs for every frame).
            key = (sysid, compid)
            last = last_seq.get(key)
            last_seq[key] = seq
            if last is not None:
                gap = (seq - last - 1) & 0xFF
                if gap:
                    if gap < 128:
                        c.seq_gaps += gap
                    else:
                        c.seq_repeats += 1
            out.append(msg)
            i = end
            cut = None
        if cut is not None:  # nothing sound after the frame that ran past the end: it was cut short
            i, c.bytes_skipped, c.bytes_bad, c.unknown_id, c.bad_crc = cut
        rest = n - i
        if rest:
            if self.datagram:
                c.dropped += 1  # a frame cut short at the end of a datagram
                c.bytes_bad += rest
                self._buf = b""
            else:
                self._buf = bytes(buf[i:]) if rest <= MAX_FRAME else b""
                if rest > MAX_FRAME:  # cannot happen with a sound header; keep the books right anyway
                    c.bytes_skipped += rest
        else:
            self._buf = b""
        c.pending = len(self._buf)
        return out

    def count_single(self, data: bytes, n: int) -> None:
        """Book a sound one-frame datagram (unsigned MAVLink 2) taken by the caller."""
        c = self.counters
        c.bytes_in += n
        c.bytes_good += n
        c.received += 1
        self._track_seq(data[5], data[6], data[4])
        c.pending = 0

    @staticmethod
    def _single(data: bytes, n: int) -> mavlink.MAVLink_message | None:
        """The message of a datagram that is exactly one unsigned MAVLink 2 frame, or None."""
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        cls = _MAP.get(msg_id)
        if cls is None:
            return None
        lay = _LAYOUTS.get(cls) or _layout(cls)
        pend = n - 2
        crc = _mcrf4xx(lay.crc_extra, _mcrf4xx(data[1:pend], 0xFFFF))
        if crc != data[pend] | (data[n - 1] << 8):
            return None
        size = lay.size
        plen = data[1]
        payload = data[10:pend]
        if plen < size:  # MAVLink 2 truncates trailing zeros: pad them back
            payload += _ZEROS[size - plen]
        elif plen > size:
            payload = payload[:size]
        try:
            msg = lay.make(lay.unpack(payload), _HEADER(msg_id, 0, data[3], plen, data[4], data[5], data[6]))
        except Exception:
            return None
        msg._msgbuf = data
        msg._payload = data[6:pend]  # (sic) as pymavlink's decode sets it
        msg._crc = crc
        return msg

    def _decode(self, frame: bytearray, sysid: int) -> mavlink.MAVLink_message | None | bool:
        mav = self._mav
        pol = self.signing
        signed = frame[0] == MAGIC_V2 and bool(frame[2] & SIGNED)
        stream = prev_ts = None
        if pol is not None:
            key = pol.key_for(sysid)
            mav.signing.secret_key = key
            # pymavlink asks allow_unsigned_callback also for a *signed* frame whose
            # signature failed: only an unsigned frame of a not-required vehicle may pass.
            mav.signing.allow_unsigned_callback = None if sysid in pol.required or key is None or signed \
                else _accept_unsigned
            if key is None and sysid in pol.required:
                self.counters.unsigned_rejected += 1  # required but we hold no key: refuse all
                return False
            if key is not None and signed and len(frame) >= 23:
                # pymavlink stores a stream's timestamp before checking the hash: a
                # forged frame with a huge timestamp would lock out the real stream.
                stream = (frame[-13], sysid, frame[6])
                prev_ts = mav.signing.stream_timestamps.get(stream)
                ts = int.from_bytes(frame[-12:-6], "little")
                now_ts = self._clock()
                if now_ts > mav.signing.timestamp:
                    mav.signing.timestamp = now_ts
                if (ts <= prev_ts) if prev_ts is not None else (ts + NEW_STREAM_WINDOW < mav.signing.timestamp):
                    self.counters.old_timestamp += 1  # a replay, or a stream that starts too far back
                    return False
        try:
            return mav.decode(frame)
        except mavlink.MAVError as exc:
            reason = str(exc)
            if "signature" in reason:
                if stream is not None:
                    if prev_ts is None:
                        mav.signing.stream_timestamps.pop(stream, None)
                    else:
                        mav.signing.stream_timestamps[stream] = prev_ts
                if frame[0] == MAGIC_V2 and frame[2] & SIGNED:
                    self.counters.bad_signature += 1
                else:
                    self.counters.unsigned_rejected += 1
                return False
            if "CRC" in reason:
                return None
            return None
        except Exception:  # a payload pymavlink cannot unpack: treat as corrupt
            return None

    def _track_seq(self, sysid: int, compid: int, seq: int) -> None:
        key = (sysid, compid)
        last = self._last_seq.get(key)
        self._last_seq[key] = seq
        if last is None:
            return
        gap = (seq - last - 1) & 0xFF
        if gap == 0:
            return
        if gap < 128:
            self.counters.seq_gaps += gap
        else:
            self.counters.seq_repeats += 1
