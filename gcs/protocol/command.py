"""The command protocol, ground-station side, sans I/O.

One `CommandTransaction` sends one COMMAND_LONG or COMMAND_INT and waits
for the matching COMMAND_ACK (dev guide, "Command Protocol",
services/command.md): "If no acknowledgement is received the command must
be automatically re-sent", and "If the command drops the sender should
increase the confirmation field". COMMAND_INT has no confirmation field,
so its resends are identical.

``MAV_RESULT_IN_PROGRESS`` ("Reporting Progress"): the vehicle is working
on it and will end with a final COMMAND_ACK; "the GCS should have a much
increased timeout after receiving an ACK with MAV_RESULT_IN_PROGRESS".
Each IN_PROGRESS ACK restarts that longer timer, and nothing is resent
while it runs: "a 'repeat' command is typically treated as an update
command", i.e. it would restart the operation.

Every final result is a typed `CommandResult`, ACCEPTED or not: DENIED or
TEMPORARILY_REJECTED is an answer, not a failure of the transaction (the
caller decides, e.g. ArduPilot's arming is retried while its EKF settles).
Only silence is an error: `CommandTimeout`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from .dialect import mavlink
from .errors import UsageError

__all__ = [
    "CommandCancelled",
    "CommandError",
    "CommandInt",
    "CommandLong",
    "CommandResult",
    "CommandSettings",
    "CommandState",
    "CommandTimeout",
    "CommandTransaction",
    "command_result_name",
]

Msg = mavlink.MAVLink_message

_ID_COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
_IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


def command_result_name(code: int) -> str:
    """``MAV_RESULT`` name; codes newer than the dialect (e.g. 6,
    CANCELLED) are named, not refused."""
    entry = mavlink.enums["MAV_RESULT"].get(code)
    return entry.name if entry is not None else f"MAV_RESULT_{code}"


@dataclass(frozen=True)
class CommandSettings:
    """``timeout_s`` and ``retries``: the wait for an ACK and how many
    times the command is resent (MAVSDK and QGC both resend a few times on
    about a second; DESIGN.md notes MAVSDK's 0.5 s breaks long-range
    radios). ``in_progress_timeout_s``: the "much increased timeout" after
    IN_PROGRESS, restarted by every IN_PROGRESS ACK."""

    timeout_s: float = 1.0
    retries: int = 3
    in_progress_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if not (self.timeout_s > 0 and self.in_progress_timeout_s > 0):
            raise ValueError("timeouts must be positive")
        if self.retries < 0:
            raise ValueError("retries must be >= 0")


@dataclass(frozen=True)
class CommandLong:
    """A MAV_CMD with seven float params, sent as COMMAND_LONG."""

    command: int
    params: tuple[float, float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not 0 <= self.command <= 0xFFFF:
            raise ValueError(f"command {self.command} is not a uint16")
        if len(self.params) != 7:
            raise ValueError(f"COMMAND_LONG has 7 params, got {len(self.params)}")

    def message(self, target_system: int, target_component: int, confirmation: int) -> Msg:
        return mavlink.MAVLink_command_long_message(target_system, target_component, self.command, confirmation, *self.params)


@dataclass(frozen=True)
class CommandInt:
    """A MAV_CMD sent as COMMAND_INT: params 5/6 are int32 ``x``/``y``
    (degE7 in global frames), positions are explicit about ``frame``."""

    command: int
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.command <= 0xFFFF:
            raise ValueError(f"command {self.command} is not a uint16")
        for name in ("x", "y"):
            value = getattr(self, name)
            if not isinstance(value, int) or not -(2**31) <= value < 2**31:
                raise ValueError(f"COMMAND_INT.{name}={value!r} is not an int32")

    def message(self, target_system: int, target_component: int, confirmation: int) -> Msg:
        # No confirmation field in COMMAND_INT: every attempt is identical.
        return mavlink.MAVLink_command_int_message(
            target_system,
            target_component,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
        )


@dataclass(frozen=True)
class CommandResult:
    """The vehicle's final answer. ``progress`` is the last progress seen
    (0-100, 255 unknown; None if no IN_PROGRESS came); ``result_param2`` is
    the command-specific detail of a refusal."""

    result: int
    name: str
    progress: int | None = None
    result_param2: int = 0

    @property
    def accepted(self) -> bool:
        return self.result == _ACCEPTED


class CommandError(Exception):
    """Why a transaction ended without an answer (not frozen: ``raise``
    assigns ``__traceback__``)."""


@dataclass(eq=False)
class CommandTimeout(CommandError):
    """No final ACK. ``attempts``: how many times the command went out;
    ``in_progress``: the vehicle had said IN_PROGRESS, then went quiet."""

    command: int
    attempts: int
    in_progress: bool = False

    def __post_init__(self) -> None:
        Exception.__init__(self, self.command, self.attempts, self.in_progress)

    def __str__(self) -> str:
        if self.in_progress:
            return f"command {self.command}: in progress, then no final ACK"
        return f"command {self.command}: no COMMAND_ACK after {self.attempts} attempts"


@dataclass(eq=False)
class CommandCancelled(CommandError):
    """Abandoned by our side (``cancel``)."""

    command: int

    def __post_init__(self) -> None:
        Exception.__init__(self, self.command)

    def __str__(self) -> str:
        return f"command {self.command}: cancelled"


class CommandState(enum.Enum):
    IDLE = "idle"
    WAIT_ACK = "wait_ack"
    IN_PROGRESS = "in_progress"
    DONE = "done"  # ``result`` holds the answer, accepted or not
    FAILED = "failed"  # ``error`` holds the CommandTimeout / CommandCancelled


class CommandTransaction:
    """One command, its resends and its ACK."""

    def __init__(
        self,
        command: CommandLong | CommandInt,
        *,
        target_system: int,
        target_component: int = 1,
        settings: CommandSettings = CommandSettings(),
        gcs_system: int | None = None,
        gcs_component: int | None = None,
    ) -> None:
        if not 1 <= target_system <= 255:
            raise ValueError("target_system must be 1..255")
        self.command = command
        self.target_system = target_system
        self.target_component = target_component
        self.settings = settings
        self._gcs_system = gcs_system
        self._gcs_component = gcs_component
        self.state = CommandState.IDLE
        self.result: CommandResult | None = None
        self.error: CommandError | None = None
        self.progress: int | None = None
        self.attempts = 0  # times the command went out
        self.retries = 0  # of which resends
        self.ignored = 0
        self._deadline: float | None = None

    @property
    def finished(self) -> bool:
        return self.state is CommandState.DONE or self.state is CommandState.FAILED

    def next_deadline(self) -> float | None:
        return self._deadline

    def _send(self, now: float) -> list[Msg]:
        # confirmation: 0 on the first transmission, +1 on each resend; it
        # lets the vehicle tell a resend from a new command. uint8.
        confirmation = min(self.attempts, 255)
        self.attempts += 1
        self._deadline = now + self.settings.timeout_s
        return [self.command.message(self.target_system, self.target_component, confirmation)]

    def start(self, now: float) -> list[Msg]:
        if self.state is not CommandState.IDLE:
            raise UsageError(f"start() in state {self.state.name}")
        self.state = CommandState.WAIT_ACK
        return self._send(now)

    def receive(self, msg: Msg, now: float) -> list[Msg]:
        if msg.get_msgId() != _ID_COMMAND_ACK:
            return []
        if self.state is not CommandState.WAIT_ACK and self.state is not CommandState.IN_PROGRESS:
            return []
        if not self._accepts(msg):
            self.ignored += 1
            return []
        if msg.result == _IN_PROGRESS:
            self.state = CommandState.IN_PROGRESS
            self.progress = msg.progress
            self._deadline = now + self.settings.in_progress_timeout_s
            return []
        self.state = CommandState.DONE
        self._deadline = None
        self.result = CommandResult(msg.result, command_result_name(msg.result), self.progress, msg.result_param2)
        return []

    def _accepts(self, msg: Msg) -> bool:
        if msg.get_srcSystem() != self.target_system:
            return False
        if self.target_component and msg.get_srcComponent() != self.target_component:
            return False
        if msg.command != self.command.command:
            return False
        # COMMAND_ACK.target_system/component (MAVLink 2 extensions) name
        # the commander; 0 from a vehicle that leaves them out.
        if self._gcs_system is not None and msg.target_system not in (0, self._gcs_system):
            return False
        if self._gcs_component is not None and msg.target_component not in (0, self._gcs_component):
            return False
        return True

    def poll(self, now: float) -> list[Msg]:
        deadline = self._deadline
        if deadline is None or now < deadline:
            return []
        if self.state is CommandState.IN_PROGRESS:
            return self._fail(CommandTimeout(self.command.command, self.attempts, in_progress=True))
        if self.attempts > self.settings.retries:
            return self._fail(CommandTimeout(self.command.command, self.attempts))
        self.retries += 1
        return self._send(now)

    def cancel(self, now: float) -> list[Msg]:
        """Stop waiting. Nothing is sent: COMMAND_CANCEL is not in this
        dialect, and a command that reached the vehicle may have acted."""
        if self.state is CommandState.WAIT_ACK or self.state is CommandState.IN_PROGRESS:
            self._fail(CommandCancelled(self.command.command))
        return []

    def _fail(self, error: CommandError) -> list[Msg]:
        self.state = CommandState.FAILED
        self.error = error
        self._deadline = None
        return []
