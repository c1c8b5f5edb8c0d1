"""Argument types the `gcs` subcommands share: a bad number is refused by argparse, with the rule it broke."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["positive", "whole"]


def positive(text: str) -> float:
    """A finite number > 0 (a NaN or negative duration, radius or speed has no meaning)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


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
