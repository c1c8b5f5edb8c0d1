"""MAVLink over UDP, parsed a datagram at a time (the stub's endpoints and the demo's client).

Over UDP every datagram holds whole frames: PX4, ArduPilot (its UDP ports
send "on MAVLink packet boundaries", AP_HAL's packetise), mavlink-router and
this stub all send so.  pymavlink's parser is made for a byte stream: what it
cannot parse yet waits in its buffer for the next call, and mavutil's UDP link
feeds it datagram after datagram.  Over UDP that joins a frame cut short at
the end of one datagram (or one whose corrupted length byte claims more
bytes than came) with the start of the next, and costs the next datagram's
first good frame: it comes out as BAD_DATA, sometimes with a garbage frame of
an unknown id beside it.  So each datagram is parsed from an empty buffer, a
frame that claims more bytes than are left is looked past, and whatever is
left at its end is dropped: a damaged datagram costs only its damaged frames.
"""

from __future__ import annotations

from typing import Any

_FRESH_EXPECTED_LENGTH = 6 + 2  # a new parser's: HEADER_LEN_V1 + 2, the same in every dialect


def reset_parser(parser: Any) -> None:
    """Empty a pymavlink ``MAVLink`` parser's buffer, as if nothing had been fed to it yet."""
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = _FRESH_EXPECTED_LENGTH
    parser.have_prefix_error = False


def parse_datagram(parser: Any, data: bytes) -> tuple[list[Any], bool]:
    """The messages in one datagram, and whether a partial frame was left at its end (dropped).

    The messages are pymavlink's, BAD_DATA included (with ``robust_parsing``);
    the parser's buffer is empty again afterwards.  A frame that runs past the
    datagram's end lied about its length (a corrupted length byte) unless
    nothing sound follows: the frames after its magic byte are looked for a
    byte on, where pymavlink would wait for more bytes and so lose them.
    Exceptions from pymavlink (none seen in robust mode, over 200,000 randomly
    corrupted datagrams) are the caller's.
    """
    msgs: list[Any] = []
    cut = False
    rest = data
    while rest:
        reset_parser(parser)  # in case anyone else fed it, and after a frame that ran past the end
        msgs.extend(parser.parse_buffer(rest) or ())
        if parser.buf_len() == 0:
            break
        cut = True
        rest = bytes(parser.buf[parser.buf_index + 1:])  # what follows the overrunning frame's magic
    reset_parser(parser)
    return msgs, cut
