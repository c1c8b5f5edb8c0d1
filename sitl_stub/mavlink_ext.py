"""MAVLink extension fields that pymavlink 2.4.50's generated dialect lacks.

The current MAVLink ``common.xml`` carries a plan id (``opaque_id``) in
MISSION_COUNT and MISSION_ACK and the on-board plan ids in MISSION_CURRENT
(``mission_id``, ``fence_id``, ``rally_points_id``); the dialect shipped
with pymavlink predates them.  Extension fields are appended on the wire in
declaration order and are not part of CRC_EXTRA, so a subclass that adds
them stays wire-compatible with peers that do not know them (MAVLink 2
zero-fills truncated payloads).  Importing this module registers the
extended classes in the dialect's decoder map, so decoding yields them too.

Use ``mavlink`` from this module as *the* dialect in the stub.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["mavlink", "MissionCount", "MissionAck", "MissionCurrent"]

_CTYPES = {"B": "uint8_t", "H": "uint16_t", "I": "uint32_t", "i": "int32_t", "f": "float"}


def _extend(base: type, extra: list[tuple[str, str]]) -> type:
    """A subclass of a generated message class with extension fields appended."""
    names = [n for n, _ in extra]
    fmt = base.native_format.decode() + "".join(f for _, f in extra)
    fieldnames = list(base.fieldnames) + names
    ordered = list(base.ordered_fieldnames) + names
    n_base = len(base.fieldnames)

    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        base_args = list(args[:n_base])
        ext_args = list(args[n_base:])
        base_kwargs = {k: v for k, v in kwargs.items() if k not in names}
        base.__init__(self, *base_args, **base_kwargs)
        for i, name in enumerate(names):
            setattr(self, name, ext_args[i] if i < len(ext_args) else kwargs.get(name, 0))
        self._fieldnames = fieldnames

    def pack(self: Any, mav: Any, force_mavlink1: bool = False) -> bytes:
        values = [getattr(self, n) for n in ordered]
        return self._pack(mav, self.crc_extra, self.unpacker.pack(*values), force_mavlink1=force_mavlink1)

    attrs = {
        "fieldnames": fieldnames,
        "ordered_fieldnames": ordered,
        "fieldtypes": list(base.fieldtypes) + [_CTYPES[f] for _, f in extra],
        "native_format": bytearray(fmt.encode()),
        "orders": list(base.orders) + list(range(n_base, n_base + len(extra))),
        "lengths": list(base.lengths) + [1] * len(extra),
        "array_lengths": list(base.array_lengths) + [0] * len(extra),
        "unpacker": struct.Struct(fmt),
        "__init__": __init__,
        "pack": pack,
    }
    cls = type(base.__name__, (base,), attrs)
    mavlink.mavlink_map[base.id] = cls
    return cls


MissionCount = _extend(mavlink.MAVLink_mission_count_message, [("opaque_id", "I")])
MissionAck = _extend(mavlink.MAVLink_mission_ack_message, [("opaque_id", "I")])
MissionCurrent = _extend(
    mavlink.MAVLink_mission_current_message,
    [("mission_id", "I"), ("fence_id", "I"), ("rally_points_id", "I")],
)
