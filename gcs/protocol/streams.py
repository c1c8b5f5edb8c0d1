"""Telemetry rates, sans I/O: SET_MESSAGE_INTERVAL, else REQUEST_DATA_STREAM.

ArduPilot streams nothing but HEARTBEAT until asked (DESIGN.md, "Protocol
notes"). The current way to ask is ``MAV_CMD_SET_MESSAGE_INTERVAL`` (511)
through the command protocol (dev guide, "Message Intervals",
services/message_interval.md): param1 the message id, param2 the interval
in microseconds (-1 disables, 0 restores the default). It is ACKed, so we
know whether it worked. Older firmware only knows the deprecated
``REQUEST_DATA_STREAM``, which sets the rate of a whole *group* of
messages and is never acknowledged.

`StreamRateRequest` tries 511 first (a `CommandTransaction`, with its
retries) and falls back to REQUEST_DATA_STREAM for the group that carries
the message when the vehicle answers UNSUPPORTED or DENIED, or does not
answer at all. Other answers (FAILED, TEMPORARILY_REJECTED) mean the
vehicle knows the command and refused this rate: they are returned, not
papered over by the fallback.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass

from .command import CommandLong, CommandResult, CommandSettings, CommandState, CommandTimeout, CommandTransaction
from .dialect import mavlink
from .errors import UsageError

__all__ = [
    "ARDUPILOT_STREAM_GROUPS",
    "DataStreamRequested",
    "IntervalSet",
    "NoStreamGroup",
    "StreamRateError",
    "StreamRateRefused",
    "StreamRateRequest",
    "StreamState",
    "interval_us",
]

Msg = mavlink.MAVLink_message
M = mavlink

# Which REQUEST_DATA_STREAM group carries a message, as ArduPilot groups
# them (GCS_Common.cpp, the ``STREAM_*`` ap_message tables), for the
# messages this project asks for.
ARDUPILOT_STREAM_GROUPS: Mapping[int, int] = {
    M.MAVLINK_MSG_ID_SYS_STATUS: M.MAV_DATA_STREAM_EXTENDED_STATUS,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: M.MAV_DATA_STREAM_EXTENDED_STATUS,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: M.MAV_DATA_STREAM_EXTENDED_STATUS,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: M.MAV_DATA_STREAM_POSITION,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: M.MAV_DATA_STREAM_POSITION,
    M.MAVLINK_MSG_ID_ATTITUDE: M.MAV_DATA_STREAM_EXTRA1,
    M.MAVLINK_MSG_ID_VFR_HUD: M.MAV_DATA_STREAM_EXTRA2,
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR: M.MAV_DATA_STREAM_EXTRA3,
    M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE: M.MAV_DATA_STREAM_EXTRA3,
}

# Results after which the old request is worth a try: the vehicle does not
# know 511 (UNSUPPORTED) or will not take it for this message (DENIED:
# ArduPilot answers so for a message it cannot schedule by id).
_FALLBACK_RESULTS = frozenset({M.MAV_RESULT_UNSUPPORTED, M.MAV_RESULT_DENIED})


def interval_us(hz: float) -> float:
    """SET_MESSAGE_INTERVAL param2 for a rate: 1e6/hz, and -1 (disable) for 0."""
    if not (math.isfinite(hz) and hz >= 0):
        raise ValueError(f"rate must be a finite number >= 0 Hz, got {hz!r}")
    return -1.0 if hz == 0 else 1e6 / hz


@dataclass(frozen=True)
class IntervalSet:
    """SET_MESSAGE_INTERVAL was ACCEPTED."""

    message_id: int
    interval_us: float
    result: CommandResult


@dataclass(frozen=True)
class DataStreamRequested:
    """REQUEST_DATA_STREAM went out (it has no ACK: whether the rate took
    is seen only in the telemetry). It changes every message of the group.
    ``because``: the refusal of SET_MESSAGE_INTERVAL, None if it went
    unanswered."""

    message_id: int
    stream_id: int
    rate_hz: int
    because: CommandResult | None


class StreamRateError(Exception):
    """Why no rate request could be made (not frozen: see mission.py)."""


@dataclass(eq=False)
class StreamRateRefused(StreamRateError):
    """The vehicle knows SET_MESSAGE_INTERVAL and refused (no fallback)."""

    result: CommandResult

    def __post_init__(self) -> None:
        Exception.__init__(self, self.result)

    def __str__(self) -> str:
        return f"SET_MESSAGE_INTERVAL refused: {self.result.name}"


@dataclass(eq=False)
class NoStreamGroup(StreamRateError):
    """The fallback was needed but no data stream carries the message.
    ``because``: the refusal, None for a timeout."""

    message_id: int
    because: CommandResult | None

    def __post_init__(self) -> None:
        Exception.__init__(self, self.message_id, self.because)

    def __str__(self) -> str:
        return f"message {self.message_id}: SET_MESSAGE_INTERVAL failed and no data stream carries it"


class StreamState(enum.Enum):
    IDLE = "idle"
    SETTING_INTERVAL = "setting_interval"
    DONE = "done"
    FAILED = "failed"


class StreamRateRequest:
    """Ask the vehicle for ``message_id`` at ``hz`` (0 stops it)."""

    def __init__(
        self,
        message_id: int,
        hz: float,
        target_system: int,
        target_component: int = 1,
        *,
        settings: CommandSettings = CommandSettings(),
        fallback: bool = True,
        groups: Mapping[int, int] = ARDUPILOT_STREAM_GROUPS,
        gcs_system: int | None = None,
        gcs_component: int | None = None,
    ) -> None:
        self.message_id = message_id
        self.hz = hz
        self.interval_us = interval_us(hz)
        self.target_system = target_system
        self.target_component = target_component
        self.fallback = fallback
        self._groups = groups
        # param7 = 0: "response target" is the requester (dev guide, MAV_CMD_SET_MESSAGE_INTERVAL).
        command = CommandLong(M.MAV_CMD_SET_MESSAGE_INTERVAL, (float(message_id), self.interval_us, 0.0, 0.0, 0.0, 0.0, 0.0))
        self.command = CommandTransaction(
            command,
            target_system=target_system,
            target_component=target_component,
            settings=settings,
            gcs_system=gcs_system,
            gcs_component=gcs_component,
        )
        self.state = StreamState.IDLE
        self.result: IntervalSet | DataStreamRequested | None = None
        self.error: StreamRateError | CommandTimeout | None = None

    @property
    def finished(self) -> bool:
        return self.state is StreamState.DONE or self.state is StreamState.FAILED

    def next_deadline(self) -> float | None:
        return self.command.next_deadline() if self.state is StreamState.SETTING_INTERVAL else None

    def start(self, now: float) -> list[Msg]:
        if self.state is not StreamState.IDLE:
            raise UsageError(f"start() in state {self.state.name}")
        self.state = StreamState.SETTING_INTERVAL
        return self.command.start(now)

    def receive(self, msg: Msg, now: float) -> list[Msg]:
        if self.state is not StreamState.SETTING_INTERVAL:
            return []
        out = self.command.receive(msg, now)
        return out + self._settle()

    def poll(self, now: float) -> list[Msg]:
        if self.state is not StreamState.SETTING_INTERVAL:
            return []
        out = self.command.poll(now)
        return out + self._settle()

    def _settle(self) -> list[Msg]:
        cmd = self.command
        if cmd.state is CommandState.DONE:
            assert cmd.result is not None
            if cmd.result.accepted:
                self.state = StreamState.DONE
                self.result = IntervalSet(self.message_id, self.interval_us, cmd.result)
                return []
            if cmd.result.result in _FALLBACK_RESULTS:
                return self._fall_back(cmd.result, cmd.error)
            self.state = StreamState.FAILED
            self.error = StreamRateRefused(cmd.result)
            return []
        if cmd.state is CommandState.FAILED:
            return self._fall_back(None, cmd.error)
        return []

    def _fall_back(self, because: CommandResult | None, timeout: object) -> list[Msg]:
        stream_id = self._groups.get(self.message_id)
        if not self.fallback or stream_id is None:
            self.state = StreamState.FAILED
            if not self.fallback and isinstance(timeout, CommandTimeout):
                self.error = timeout
            elif not self.fallback and because is not None:
                self.error = StreamRateRefused(because)
            else:
                self.error = NoStreamGroup(self.message_id, because)
            return []
        # req_message_rate is whole Hz (uint16): a rate below 1 Hz cannot
        # be asked for this way, 1 Hz is the nearest. start_stop 0 stops
        # the group.
        rate = 0 if self.hz == 0 else min(max(1, round(self.hz)), 0xFFFF)
        self.state = StreamState.DONE
        self.result = DataStreamRequested(self.message_id, stream_id, rate, because)
        return [M.MAVLink_request_data_stream_message(self.target_system, self.target_component, stream_id, rate, 1 if rate else 0)]
