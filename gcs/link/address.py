"""Connection strings: MAVProxy/mavutil style and MAVSDK URLs, parsed into one type.

Accepted (the error message for anything else lists them):

    udpin:HOST:PORT        listen for UDP (vehicles or a radio send to us)
    udpout:HOST:PORT       send UDP to a vehicle that listens there
    tcp:HOST:PORT          connect to a TCP server (e.g. SITL's 5760)
    tcpin:HOST:PORT        accept TCP connections
    serial:DEVICE:BAUD     a serial port (e.g. serial:/dev/ttyACM0:57600)

    udp://[HOST]:PORT      MAVSDK: listen (deprecated in MAVSDK, still common)
    udpin://HOST:PORT      MAVSDK: listen
    udpout://HOST:PORT     MAVSDK: send
    tcp://HOST:PORT        MAVSDK: connect (also tcpout://)
    tcpin://HOST:PORT      MAVSDK: accept
    serial:///DEVICE:BAUD  MAVSDK: serial (also serial://DEVICE:BAUD)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

Kind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]

ACCEPTED_FORMS = (
    "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, serial:DEVICE:BAUD, "
    "or MAVSDK URLs udp://[HOST]:PORT, udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT, "
    "tcpin://HOST:PORT, serial:///DEVICE:BAUD"
)

_BAUDS = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000,
          1500000, 2000000, 3000000)


class AddressError(ValueError):
    """A connection string we cannot use; the message shows what is accepted."""


@dataclass(frozen=True)
class LinkAddress:
    kind: Kind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.kind}:{host}:{self.port}"

    @property
    def is_datagram(self) -> bool:
        return self.kind in ("udpin", "udpout")


def _fail(text: str, why: str) -> AddressError:
    return AddressError(f"bad connection string {text!r}: {why}; accepted forms: {ACCEPTED_FORMS}")


def _host_port(text: str, rest: str, default_host: str, listen: bool) -> tuple[str, int]:
    m = re.fullmatch(r"\[([0-9A-Fa-f:.]+)\]:(\d+)|([^:\[\]]*):(\d+)|(\d+)", rest)
    if not m:
        raise _fail(text, "expected HOST:PORT")
    if m.group(1) is not None:
        host, port = m.group(1), m.group(2)
    elif m.group(4) is not None:
        host, port = m.group(3), m.group(4)
    else:
        host, port = "", m.group(5)
    port_i = int(port)
    if not (0 if listen else 1) <= port_i < 65536:  # listening on port 0: any free port (tests)
        raise _fail(text, f"port {port_i} is not in 1..65535")
    return host or default_host, port_i


def _serial(text: str, rest: str) -> LinkAddress:
    device, sep, baud = rest.rpartition(":")
    if not sep or not device:
        raise _fail(text, "expected DEVICE:BAUD, e.g. serial:/dev/ttyACM0:57600")
    if not baud.isdigit() or int(baud) not in _BAUDS:
        raise _fail(text, f"baud {baud!r} is not one of {', '.join(map(str, _BAUDS))}")
    return LinkAddress("serial", device=device, baud=int(baud))


def parse_address(text: str) -> LinkAddress:
    """Parse a connection string; raise AddressError (a ValueError) naming the accepted forms."""
    t = text.strip()
    if not t:
        raise _fail(text, "empty")
    if "://" in t:
        scheme, _, rest = t.partition("://")
        scheme = scheme.lower()
        if scheme == "serial":
            return _serial(text, rest)
        kinds: dict[str, Kind] = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp",
                                  "tcpout": "tcp", "tcpin": "tcpin"}
        if scheme not in kinds:
            raise _fail(text, f"unknown scheme {scheme!r}")
        kind = kinds[scheme]
        default = "0.0.0.0" if kind in ("udpin", "tcpin") else ""
        host, port = _host_port(text, rest, default, kind in ("udpin", "tcpin"))
        if not host:
            raise _fail(text, f"{scheme}:// needs a host to send to")
        return LinkAddress(kind, host=host, port=port)
    scheme, sep, rest = t.partition(":")
    scheme = scheme.lower()
    if not sep:
        raise _fail(text, "no scheme")
    if scheme == "serial":
        return _serial(text, rest)
    if scheme not in ("udpin", "udpout", "tcp", "tcpin", "udp"):
        raise _fail(text, f"unknown scheme {scheme!r}")
    kind: Kind = "udpin" if scheme in ("udpin", "udp") else scheme  # type: ignore[assignment]
    default = "0.0.0.0" if kind in ("udpin", "tcpin") else ""
    host, port = _host_port(text, rest, default, kind in ("udpin", "tcpin"))
    if not host:
        raise _fail(text, f"{scheme}: needs a host to connect to")
    return LinkAddress(kind, host=host, port=port)
