"""Argument types the `gcs` subcommands share: a bad number is refused by argparse, with the rule it broke."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["non_negative", "positive", "positive_up_to", "whole"]


def _finite(text: str, low: float, strict: bool) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and (v > low if strict else v >= low)):
        raise argparse.ArgumentTypeError(f"must be a finite number {'>' if strict else '>='} {low:g}, got {text}")
    return v


def positive(text: str) -> float:
    """A finite number > 0 (a NaN or negative duration, radius or speed has no meaning)."""
    return _finite(text, 0.0, strict=True)


def positive_up_to(high: float, what: str) -> Callable[[str], float]:
    """A finite number in (0, ``high``]; ``what`` says why the bound (a 100 km altitude, a 1e9 m/s cruise
    speed went into the files as given)."""
    def parse(text: str) -> float:
        v = positive(text)
        if v > high:
            raise argparse.ArgumentTypeError(f"must be at most {high:g} ({what}), got {text}")
        return v

    return parse


def non_negative(text: str) -> float:
    """A finite number >= 0 (``--duration 0``: connect, report, stop)."""
    return _finite(text, 0.0, strict=False)


def whole(low: int, high: int | None = None, what: str = "") -> Callable[[str], int]:
    """An integer in ``low``..``high`` (no upper bound when None); ``what`` explains the range."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if v < low or (high is not None and v > high):
            span = f">= {low}" if high is None else f"{low}-{high}"
            raise argparse.ArgumentTypeError(f"must be {span}{what}, got {text}")
        return v

    return parse
