"""The MAVLink dialect `gcs` speaks, with the extension fields pymavlink lacks.

pymavlink 2.4.50 generates ``ardupilotmega`` from a ``common.xml`` that
predates three MAVLink 2 extensions the mission protocol relies on
(dev guide, "Mission Protocol" > "Detecting Mission/Plan Changes"):

* ``MISSION_COUNT.opaque_id`` (uint32): the id of the plan being sent
  (download) -- we keep it so the caller can tell whether the plan on
  board is still the one it has;
* ``MISSION_ACK.opaque_id`` (uint32): the id the vehicle gave the plan it
  just accepted (final ACK of an upload);
* ``MISSION_CURRENT.mission_id`` / ``fence_id`` / ``rally_points_id``
  (uint32 each): the ids of the plans on board, streamed at ~1 Hz.

Why subclasses are wire-safe: MAVLink 2 extension fields are appended to
the payload after the base fields *in declaration order* (they are not
reordered by size like base fields), and they are excluded from
CRC_EXTRA (dev guide, "Message Extensions" and "CRC_EXTRA"), so a frame
with the extra bytes has the same CRC_EXTRA and verifies at a peer that
does not know them; that peer simply ignores the tail. Conversely MAVLink
2 truncates trailing zero bytes on send and the receiver zero-fills, so a
frame from a peer without the extensions decodes here with the fields 0
(the spec's "not supported" value for opaque_id).

Registering the subclasses in the module-level ``mavlink_map`` makes every
``MAVLink`` decoder of this dialect in the process yield them. That map is
shared process-wide (the simulator patches it with its own, independent,
equivalent classes); both layouts are the same wire layout, so whichever
registration ran last decodes identically. `gcs` code therefore reads the
fields with `opaque_id_of` / plain attribute access, never ``isinstance``.

`gcs` must not import ``sitl_stub`` (DESIGN.md, "Layers"): this is our own
implementation, so a layout bug here cannot be hidden by the same bug in
the simulator.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "MissionAck",
    "MissionCount",
    "MissionCurrent",
    "PrepackedMissionItemInt",
    "Wire",
    "mavlink",
    "mission_ack",
    "mission_count",
    "opaque_id_of",
    "wire_form",
]

# C type names, for the generated class's ``fieldtypes`` (used by
# pymavlink's tooling, e.g. mavlogdump's type display).
_C_TYPES = {"B": "uint8_t", "H": "uint16_t", "I": "uint32_t", "i": "int32_t", "f": "float"}


def _with_extensions(base: type, extensions: tuple[tuple[str, str], ...]) -> type:
    """Subclass of a generated message class with extension fields appended.

    ``extensions`` are (name, struct format char) in the order the XML
    declares them: that order *is* the wire order for extensions.
    """
    ext_names = [name for name, _ in extensions]
    n_base = len(base.fieldnames)
    fmt = base.native_format.decode() + "".join(code for _, code in extensions)
    fieldnames = [*base.fieldnames, *ext_names]
    wire_order = [*base.ordered_fieldnames, *ext_names]

    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        # pymavlink's decoder calls ``cls(*fields)`` in fieldnames order, so
        # extension values arrive positionally after the base fields.
        ext_kwargs = {name: kwargs.pop(name) for name in ext_names if name in kwargs}
        base.__init__(self, *args[:n_base], **kwargs)
        extra = args[n_base:]
        if len(extra) > len(ext_names):
            raise TypeError(f"{base.msgname}: too many positional arguments")
        for i, name in enumerate(ext_names):
            value = extra[i] if i < len(extra) else ext_kwargs.get(name, 0)
            setattr(self, name, value)
        # __str__, __eq__ and to_dict iterate over _fieldnames.
        self._fieldnames = fieldnames

    def pack(self: Any, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(*[getattr(self, name) for name in wire_order])
        if force_mavlink1:
            # MAVLink 1 has no extensions: send the base payload only.
            payload = payload[: base.unpacker.size]
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)

    namespace = {
        "__init__": __init__,
        "pack": pack,
        "__doc__": f"{base.msgname} with the MAVLink 2 extensions {', '.join(ext_names)}.",
        "fieldnames": fieldnames,
        "ordered_fieldnames": wire_order,
        "fieldtypes": [*base.fieldtypes, *(_C_TYPES[code] for _, code in extensions)],
        "native_format": bytearray(fmt.encode()),
        # orders[i]: wire position of fieldnames[i]; extensions are not
        # reordered, so they map to themselves.
        "orders": [*base.orders, *range(n_base, n_base + len(extensions))],
        "lengths": [*base.lengths, *([1] * len(extensions))],
        "array_lengths": [*base.array_lengths, *([0] * len(extensions))],
        "unpacker": struct.Struct(fmt),
        # crc_extra is inherited unchanged: extensions are not part of it.
    }
    cls = type(base.__name__, (base,), namespace)
    mavlink.mavlink_map[base.id] = cls
    return cls


MissionCount: Any = _with_extensions(mavlink.MAVLink_mission_count_message, (("opaque_id", "I"),))
MissionAck: Any = _with_extensions(mavlink.MAVLink_mission_ack_message, (("opaque_id", "I"),))
MissionCurrent: Any = _with_extensions(
    mavlink.MAVLink_mission_current_message,
    (("mission_id", "I"), ("fence_id", "I"), ("rally_points_id", "I")),
)


def mission_count(
    target_system: int, target_component: int, count: int, mission_type: int, opaque_id: int = 0
) -> mavlink.MAVLink_message:
    return MissionCount(target_system, target_component, count, mission_type, opaque_id)


def mission_ack(
    target_system: int, target_component: int, result: int, mission_type: int, opaque_id: int = 0
) -> mavlink.MAVLink_message:
    return MissionAck(target_system, target_component, result, mission_type, opaque_id)


def opaque_id_of(msg: mavlink.MAVLink_message) -> int:
    """``opaque_id`` of a MISSION_COUNT / MISSION_ACK; 0 ("not supported")
    when the sender left it out or the message object predates it."""
    return int(getattr(msg, "opaque_id", 0) or 0)


_ItemInt = mavlink.MAVLink_mission_item_int_message

Wire = tuple[int, bytes, bytes]
"""A payload ready for framing: (length after MAVLink 2 truncation, the three
message id bytes followed by that payload, the CRC_EXTRA byte)."""


def wire_form(msg_id: int, crc_extra: int, payload: bytes) -> Wire:
    """What a MAVLink 2 frame of this payload needs besides the header fields
    that change per send (sequence number, source ids, signing).

    MAVLink 2 drops trailing zero bytes of the payload (keeping at least
    one; the receiver zero-fills), as pymavlink's ``_pack`` does.
    """
    body = payload.rstrip(b"\x00") or payload[:1]
    return len(body), msg_id.to_bytes(3, "little") + body, bytes([crc_extra])


class PrepackedMissionItemInt(_ItemInt):
    """MISSION_ITEM_INT whose payload is struct-packed once, at construction.

    An upload answers every MISSION_REQUEST(_INT) -- including repeats on a
    lossy link -- with the same item, so the payload is invariant; only the
    header (sequence number) and CRC change per send. Packing the payload
    ahead keeps the per-request work to framing (PEERS.md: a client that
    packs every item before the transfer starts matched MAVSDK from Python).
    ``_wire`` holds it in `wire_form`, which the link frames without
    pymavlink (`gcs.link.router.Link.encode`); ``pack`` still works as
    pymavlink's. The fields must not be changed after construction (they
    would no longer match the cached payload).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._prepacked = self.unpacker.pack(*[getattr(self, name) for name in self.ordered_fieldnames])
        self._wire = wire_form(self.id, self.crc_extra, self._prepacked)

    @classmethod
    def of(cls, *fields: Any) -> "PrepackedMissionItemInt":
        """The same object from all fields in constructor order, about twice as
        fast (a 500-item upload builds 500 at its start): the instance dict is
        filled directly, as the generated ``__init__`` would fill it."""
        return _make_item(fields)

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = self._prepacked
        if force_mavlink1:
            # MAVLink 1 has no extension fields (mission_type is one).
            payload = payload[: _MISSION_ITEM_INT_V1_LEN]
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


# MISSION_ITEM_INT without its ``mission_type`` extension (37 bytes).
_MISSION_ITEM_INT_V1_LEN = _ItemInt.unpacker.size - 1
_ITEM_FIELDS = tuple(_ItemInt.fieldnames)
_ITEM_WIRE_INDEX = tuple(_ITEM_FIELDS.index(name) for name in _ItemInt.ordered_fieldnames)
_ITEM_PACK = _ItemInt.unpacker.pack
_ITEM_CONSTS = {k: v for k, v in PrepackedMissionItemInt(*range(len(_ITEM_FIELDS))).__dict__.items()
                if k not in _ITEM_FIELDS and k not in ("_header", "_prepacked", "_wire")}


def _item_maker() -> Any:
    # One generated function (field names and wire order from the dialect's class):
    # attribute stores as the generated ``__init__`` makes them, one struct pack and
    # the truncation, without the base constructor's throw-away header and buffers.
    f = [f"f[{i}]" for i in range(len(_ITEM_FIELDS))]
    lines = ["def make(f):",
             f"    p = _pack({', '.join(f[i] for i in _ITEM_WIRE_INDEX)})",
             "    b = p.rstrip(b'\\x00') or p[:1]",
             "    o = _new(_cls)",
             "    o._header = _hdr(_id)"]
    lines += [f"    o.{k} = _c[{k!r}]" for k in _ITEM_CONSTS]
    lines += [f"    o.{n} = {f[i]}" for i, n in enumerate(_ITEM_FIELDS)]
    lines += ["    o._prepacked = p", "    o._wire = (len(b), _ident + b, _crcx)", "    return o"]
    ns = {"_c": _ITEM_CONSTS, "_pack": _ITEM_PACK, "_new": object.__new__, "_cls": PrepackedMissionItemInt,
          "_hdr": mavlink.MAVLink_header, "_id": _ItemInt.id, "_ident": _ItemInt.id.to_bytes(3, "little"),
          "_crcx": bytes([_ItemInt.crc_extra])}
    exec("\n".join(lines), ns)  # noqa: S102
    return ns["make"]


_make_item = _item_maker()
