"""Fleet: a Vehicle per sysid over the links, running the protocol machines (not a pure layer)."""

from .fleet import Fleet, FleetSettings
from .vehicle import CommandRefused, Telemetry, Vehicle, VehicleEvent

__all__ = ["Fleet", "FleetSettings", "Vehicle", "VehicleEvent", "Telemetry", "CommandRefused"]
