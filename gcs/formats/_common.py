"""What the two mission file formats share: the error type, x/y scaling by frame, number text."""

from __future__ import annotations

import math
from typing import Final

import numpy as np

__all__ = [
    "MissionFileError",
    "GLOBAL_FRAMES",
    "LOCAL_FRAMES",
    "NAN_XY",
    "xy_scale",
    "xy_from_file",
    "xy_to_file",
    "float32_text",
    "check_file_item",
]


class MissionFileError(ValueError):
    """A mission file that breaks a rule of its format.

    ``line`` (1-based, ``.waypoints``) or ``path`` (a JSON path such as
    ``mission.items[3].params[4]``, ``.plan``) says where; the message
    names the place and the rule.
    """

    def __init__(self, message: str, *, line: int | None = None, path: str | None = None) -> None:
        where = f"line {line}: " if line is not None else f"{path}: " if path else ""
        super().__init__(where + message)
        self.line = line
        self.path = path


# MAVLink "Frames & Positional Information": in MISSION_ITEM_INT, x/y of the
# global frames are degE7, of the local frames metres * 1e4; every other
# frame (MAV_FRAME_MISSION = 2 for commands without a position, and frames
# this table does not know) carries PARAM5/6 as plain integers.  The same
# table as `gcs.protocol.mission.MissionItemInt.from_msg`, so a file and a
# legacy float MISSION_ITEM convert alike.  Both file formats store the
# float value (degrees for global frames, whatever the frame number -- a
# Mission Planner file says frame 3, MAV_FRAME_GLOBAL_RELATIVE_ALT, not 6):
# the frame number is kept as the file has it, only x/y are scaled.
GLOBAL_FRAMES: Final = frozenset({0, 3, 5, 6, 10, 11})
LOCAL_FRAMES: Final = frozenset({1, 4, 7, 8, 9, 12, 20, 21})

#: x/y of an item whose PARAM5/6 is NaN ("unset" in both file formats).
#: MISSION_ITEM_INT has no NaN; INT32_MAX is MAVLink's "not used" for int
#: position fields (COMMAND_INT), and no degE7 or 1e-4 m value reaches it.
NAN_XY: Final = 2**31 - 1

_INT32_MIN: Final = -(2**31)


def xy_scale(frame: int) -> float:
    """File value * scale = MISSION_ITEM_INT x/y."""
    return 1e7 if frame in GLOBAL_FRAMES else 1e4 if frame in LOCAL_FRAMES else 1.0


def xy_from_file(value: float, frame: int, what: str) -> int:
    """A PARAM5/6 value from a file -> the int32 MISSION_ITEM_INT carries.

    Raises ValueError (the callers add the line or path) when the value
    cannot be carried exactly enough: out of int32 after scaling, or, for a
    frame without scaling, not an integer (truncating it silently would
    change the command).
    """
    if math.isnan(value):
        return NAN_XY
    if not math.isfinite(value):
        raise ValueError(f"{what} {value!r} is not finite")
    scale = xy_scale(frame)
    scaled = value * scale
    if scale == 1.0 and scaled != round(scaled):
        raise ValueError(
            f"{what} {value!r} is not an integer; frame {frame} carries PARAM5/6 unscaled in MISSION_ITEM_INT"
        )
    out = round(scaled)
    if not _INT32_MIN <= out < NAN_XY:
        unit = "degE7" if scale == 1e7 else "1e-4 m" if scale == 1e4 else "integer"
        raise ValueError(f"{what} {value!r} does not fit an int32 {unit} (frame {frame})")
    return out


def xy_to_file(value: int, frame: int) -> float:
    """MISSION_ITEM_INT x/y -> the float a file stores (NaN for `NAN_XY`)."""
    if value == NAN_XY:
        return math.nan
    return value / xy_scale(frame)


def float32_text(value: float, decimals: int) -> str:
    """Text for a float32 field that reads back to the same float32.

    ``decimals`` fixed decimals (Mission Planner's look) when that text
    rounds back to the same float32, else the shortest text that does
    (numpy's Dragon4, positional, so no exponent a strict reader chokes on).
    """
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    text = f"{value:.{decimals}f}"
    if np.float32(float(text)) == np.float32(value):
        return text
    return np.format_float_positional(np.float32(value), unique=True, trim="-")


# Commands whose PARAM5/6 are a latitude and longitude: the NAV range (MAV_CMD_NAV_LAST is 95),
# DO_SET_HOME, DO_LAND_START, DO_REPOSITION, DO_SET_ROI_LOCATION, DO_SET_ROI, the fence and rally
# items. Other commands in a global frame use PARAM5/6 for other things (Mission Planner writes
# frame 3 for every line: a DO_GIMBAL_MANAGER_PITCHYAW's flags of 92 are no latitude).
POSITIONAL_COMMANDS: Final = frozenset(range(16, 96)) | {179, 189, 192, 195, 201, 5000, 5001, 5002, 5003, 5004, 5100}


def check_file_item(current: int, autocontinue: int, params: tuple[float, ...], x: int, y: int, frame: int,
                    command: int) -> None:
    """The rules a file's item must keep beyond what MISSION_ITEM_INT can carry; ValueError names the one broken.

    ``current`` and ``autocontinue`` are flags in both formats (0 or 1: a
    2 is a typo, not an ArduPilot guided item); a parameter may be NaN
    ("unset") but never infinite (no command reads it); a positional
    command's x/y in a global frame (degE7) must be a latitude and a
    longitude, or unset.
    """
    for name, flag in (("current", current), ("autocontinue", autocontinue)):
        if flag not in (0, 1):
            raise ValueError(f"{name} must be 0 or 1, got {flag}")
    for k, v in enumerate(params, start=1):
        if math.isinf(v):
            raise ValueError(f"param{k} {v!r} is infinite (NaN means unset; inf means nothing)")
    if frame in GLOBAL_FRAMES and command in POSITIONAL_COMMANDS:
        if x != NAN_XY and abs(x) > 900_000_000:
            raise ValueError(f"latitude {x / 1e7!r} is outside -90..90 degrees")
        if y != NAN_XY and abs(y) > 1_800_000_000:
            raise ValueError(f"longitude {y / 1e7!r} is outside -180..180 degrees")
