"""Telemetry stream rates: defaults, SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM.

Intervals are in simulated seconds: at ``--speedup K`` a 10 Hz stream
arrives K times as often on the wall clock, as it would from a vehicle
whose world runs K times faster.
"""

from __future__ import annotations

import math

from .mavlink_ext import mavlink

M = mavlink

# Default rates in Hz (PX4-like; the range sensor's rate is its scan rate).
DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR: 10.0,
    M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE: 5.0,
}

# REQUEST_DATA_STREAM groups, as ArduPilot maps them (GCS_Common.cpp).
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_MISSION_CURRENT,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (
        M.MAVLINK_MSG_ID_DISTANCE_SENSOR, M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE, M.MAVLINK_MSG_ID_HOME_POSITION),
}

STREAMABLE = frozenset(DEFAULT_RATES_HZ)
MAX_RATE_HZ = 50.0  # one message per physics step at the default 50 Hz


class StreamTable:
    """Per-message interval and next due time."""

    def __init__(self, streaming: bool) -> None:
        self._interval: dict[int, float | None] = {}
        self._next: dict[int, float] = {}
        for msg_id, hz in DEFAULT_RATES_HZ.items():
            on = streaming or msg_id == M.MAVLINK_MSG_ID_HEARTBEAT
            self._interval[msg_id] = 1.0 / hz if on else None

    def interval(self, msg_id: int) -> float | None:
        return self._interval.get(msg_id)

    def set_interval_us(self, msg_id: int, interval_us: float, now: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 disables, 0 restores the default."""
        if msg_id not in STREAMABLE or not math.isfinite(interval_us):
            return False
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT and interval_us != 0:
            return False  # the heartbeat is the link's pulse: autopilots keep it at 1 Hz
        if interval_us == -1:
            self._interval[msg_id] = None
        elif interval_us == 0:
            self._interval[msg_id] = 1.0 / DEFAULT_RATES_HZ[msg_id]
        elif interval_us > 0:
            self._interval[msg_id] = max(interval_us * 1e-6, 1.0 / MAX_RATE_HZ)
        else:
            return False
        self._next[msg_id] = now
        return True

    def request_data_stream(self, stream_id: int, rate_hz: int, start: bool, now: float) -> bool:
        if stream_id == M.MAV_DATA_STREAM_ALL:
            ids = tuple(i for group in DATA_STREAM_GROUPS.values() for i in group)
        elif stream_id in DATA_STREAM_GROUPS:
            ids = DATA_STREAM_GROUPS[stream_id]
        else:
            return False
        for msg_id in ids:
            if not start or rate_hz <= 0:
                self._interval[msg_id] = None
            else:
                self._interval[msg_id] = max(1.0 / rate_hz, 1.0 / MAX_RATE_HZ)
                self._next[msg_id] = now
        return True

    def due(self, now: float) -> list[int]:
        """Message ids due at ``now``; each is rescheduled on its own grid."""
        out = []
        for msg_id, interval in self._interval.items():
            if interval is None:
                continue
            nxt = self._next.get(msg_id, 0.0)
            if now + 1e-9 >= nxt:
                out.append(msg_id)
                # Keep the grid (no drift) but never queue a backlog.
                nxt += interval
                self._next[msg_id] = nxt if nxt > now else now + interval
        return out
