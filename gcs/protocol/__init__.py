"""Sans-I/O MAVLink protocol machines of the ground station.

Pure layer (DESIGN.md, "Layers"): no sockets, no asyncio, no clock; time is
passed in as ``now`` (seconds), messages in and out are pymavlink message
objects of the dialect in `gcs.protocol.dialect`, which the caller packs.
"""

from .dialect import mavlink

__all__ = ["mavlink"]
