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

import struct
from dataclasses import dataclass, field

from gcs.protocol.dialect import mavlink

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
SIGNED = 0x01
MAX_FRAME = 10 + 255 + 2 + 13

_MAP = mavlink.mavlink_map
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
    """

    __slots__ = ("cls", "unpack", "size", "crc_extra", "build")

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


_LAYOUTS: dict[type, _Layout] = {}


def _layout(cls: type) -> _Layout:
    lay = _LAYOUTS.get(cls)
    if lay is None:
        lay = _LAYOUTS[cls] = _Layout(cls)
    return lay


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
                 signing: SigningPolicy | None = None) -> None:
        self.datagram = datagram
        self.counters = counters or LinkCounters()
        self.signing = signing
        self._mav = mavlink.MAVLink(None, 0, 0)
        self._buf = b""
        self._last_seq: dict[tuple[int, int], int] = {}

    def feed(self, data: bytes) -> list[mavlink.MAVLink_message]:
        c = self.counters
        c.bytes_in += len(data)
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
            if b == MAGIC_V2:
                if n - j < 10:
                    break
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
                if n - j < 6:
                    break
                length = buf[j + 1]
                incompat = 0
                total = 8 + length
                msg_id = buf[j + 5]
                sysid, compid, seq = buf[j + 3], buf[j + 4], buf[j + 2]
                hlen = 6
            if n - j < total:
                break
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
                        payload += bytes(size - plen)
                    elif plen > size:
                        payload = payload[:size]
                    try:
                        msg = lay.cls(*lay.build(lay.unpack(payload)))
                    except Exception:  # a payload the class refuses: treat as corrupt
                        msg = None
                    else:
                        frame = bytearray(buf[j:end])
                        msg._signed = False
                        msg._msgbuf = frame
                        msg._payload = frame[6:-2]  # (sic) as pymavlink's decode sets it
                        msg._crc = crc
                        msg._header = _HEADER(msg_id, incompat, buf[j + 3] if hlen == 10 else 0, length, seq,
                                              sysid, compid)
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
