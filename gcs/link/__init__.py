"""Links: asyncio transports, MAVLink framing, routing by sysid, tlogs (not a pure layer)."""
