"""The vehicle's parameters and the MAVLink parameter protocol (vehicle side).

All values travel as MAV_PARAM_TYPE_REAL32: that needs no agreement on
ArduPilot's C-cast versus PX4's byte-wise integer encoding, and every
ground station reads it.  A PARAM_SET out of range is refused by echoing
the old value, which is what ArduPilot and PX4 do (the GCS compares the
echo with what it asked for).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from .mavlink_ext import mavlink


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    lo: float
    hi: float
    doc: str

    def accepts(self, value: float) -> bool:
        return math.isfinite(value) and self.lo <= value <= self.hi


def vehicle_param_specs(frame: str) -> tuple[ParamSpec, ...]:
    speed = 15.0 if frame == "plane" else 10.0
    return (
        ParamSpec("SIM_SPEED", speed, 1.0, 60.0, "cruise airspeed (plane) or max horizontal speed (copter), m/s"),
        ParamSpec("SIM_TURN_RAD", 40.0, 5.0, 500.0, "plane minimum turn radius, m"),
        ParamSpec("SIM_ACCEL_MAX", 3.0, 0.2, 20.0, "copter max horizontal acceleration, m/s^2"),
        ParamSpec("SIM_CLIMB_MAX", 4.0 if frame == "plane" else 3.0, 0.2, 20.0, "max climb rate, m/s"),
        ParamSpec("SIM_WIND_SPD", 0.0, 0.0, 30.0, "steady wind speed, m/s"),
        ParamSpec("SIM_WIND_DIR", 0.0, 0.0, 360.0, "direction the wind blows from, deg"),
        ParamSpec("WP_RADIUS", 10.0, 0.5, 500.0, "default waypoint acceptance radius, m"),
        ParamSpec("LOITER_RAD", 60.0 if frame == "plane" else 0.0, 0.0, 1000.0, "loiter radius, m (plane)"),
        ParamSpec("RTL_ALT", 50.0, 5.0, 1000.0, "return altitude above home, m"),
        ParamSpec("RNG_MAX_M", 120.0, 1.0, 1000.0, "range sensor max range, m"),
        ParamSpec("RNG_SIGMA_M", 0.05, 0.0, 10.0, "range noise sigma, m"),
        ParamSpec("GPS_SIGMA_M", 1.0, 0.0, 50.0, "GPS horizontal noise sigma, m"),
        ParamSpec("HDG_SIGMA_DEG", 1.0, 0.0, 45.0, "heading noise sigma, deg"),
    )


def checked_overrides(specs: tuple[ParamSpec, ...], overrides: dict[str, float]) -> dict[str, float]:
    """Start values held to what PARAM_SET would accept: a value it refuses in flight is no start value."""
    by_name = {s.name: s for s in specs}
    for name, value in overrides.items():
        spec = by_name.get(name)
        if spec is None:
            raise ValueError(f"{name}: no such parameter (parameters: {', '.join(by_name)})")
        if not spec.accepts(value):
            raise ValueError(f"{name}={value:g} is out of range [{spec.lo:g}, {spec.hi:g}] ({spec.doc})")
    return {name: float(value) for name, value in overrides.items()}


class ParamTable:
    """Values by name, in a fixed index order, with change notification."""

    def __init__(self, specs: tuple[ParamSpec, ...], on_change: Callable[[str, float], None] | None = None,
                 overrides: dict[str, float] | None = None) -> None:
        self._specs = {s.name: s for s in specs}
        self._order = [s.name for s in specs]
        self._values = {s.name: float(s.default) for s in specs}
        self._values.update(checked_overrides(specs, overrides or {}))
        self._on_change = on_change

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def names(self) -> list[str]:
        return list(self._order)

    def set(self, name: str, value: float) -> bool:
        spec = self._specs.get(name)
        if spec is None or not spec.accepts(value):
            return False
        if self._values[name] != value:
            self._values[name] = float(value)
            if self._on_change:
                self._on_change(name, float(value))
        return True

    def _value_msg(self, name: str) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_param_value_message(
            name.encode(), self._values[name], mavlink.MAV_PARAM_TYPE_REAL32,
            len(self._order), self._order.index(name))

    def handle(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self._value_msg(n) for n in self._order]
        if kind == "PARAM_REQUEST_READ":
            name = _decode_id(msg.param_id)
            if msg.param_index >= 0:
                if msg.param_index >= len(self._order):
                    return []
                name = self._order[msg.param_index]
            return [self._value_msg(name)] if name in self._values else []
        if kind == "PARAM_SET":
            name = _decode_id(msg.param_id)
            if name not in self._values:
                return []  # unknown names get no answer, as on ArduPilot and PX4
            self.set(name, float(msg.param_value))
            return [self._value_msg(name)]
        return []


def _decode_id(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.rstrip("\x00")
