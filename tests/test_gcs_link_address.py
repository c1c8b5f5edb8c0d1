"""Connection strings: every accepted form, and errors that show the accepted forms."""

from __future__ import annotations

import pytest

from gcs.link.address import AddressError, LinkAddress, parse_address


@pytest.mark.parametrize("text, expected", [
    ("udpin:0.0.0.0:14550", LinkAddress("udpin", "0.0.0.0", 14550)),
    ("udpin::14550", LinkAddress("udpin", "0.0.0.0", 14550)),
    ("udp:127.0.0.1:14550", LinkAddress("udpin", "127.0.0.1", 14550)),
    ("udpout:10.0.0.2:14555", LinkAddress("udpout", "10.0.0.2", 14555)),
    ("tcp:localhost:5760", LinkAddress("tcp", "localhost", 5760)),
    ("tcpin:0.0.0.0:5760", LinkAddress("tcpin", "0.0.0.0", 5760)),
    ("serial:/dev/ttyACM0:57600", LinkAddress("serial", device="/dev/ttyACM0", baud=57600)),
    ("serial:COM3:115200", LinkAddress("serial", device="COM3", baud=115200)),
    ("udp://:14540", LinkAddress("udpin", "0.0.0.0", 14540)),
    ("udpin://0.0.0.0:14550", LinkAddress("udpin", "0.0.0.0", 14550)),
    ("udpout://127.0.0.1:14540", LinkAddress("udpout", "127.0.0.1", 14540)),
    ("tcp://192.168.1.10:5760", LinkAddress("tcp", "192.168.1.10", 5760)),
    ("tcpout://host:5760", LinkAddress("tcp", "host", 5760)),
    ("tcpin://0.0.0.0:5760", LinkAddress("tcpin", "0.0.0.0", 5760)),
    ("serial:///dev/ttyUSB0:57600", LinkAddress("serial", device="/dev/ttyUSB0", baud=57600)),
    ("udpin:[::1]:14550", LinkAddress("udpin", "::1", 14550)),
])
def test_accepted_forms(text: str, expected: LinkAddress) -> None:
    assert parse_address(text) == expected
    assert parse_address(str(expected)) == expected  # str() is itself accepted


@pytest.mark.parametrize("text", [
    "", "14550", "udp", "udpin:0.0.0.0", "udpout:1.2.3.4:0", "udpin:0.0.0.0:70000", "udpout::14550",
    "tcp::5760", "bluetooth:aa:bb", "serial:/dev/ttyACM0", "serial:/dev/ttyACM0:12345", "http://x:80",
    "udpout://:14540",
])
def test_bad_strings_name_the_accepted_forms(text: str) -> None:
    with pytest.raises(AddressError) as err:
        parse_address(text)
    msg = str(err.value)
    assert repr(text) in msg and "udpin:HOST:PORT" in msg and "serial:DEVICE:BAUD" in msg
