"""Errors shared by the protocol machines."""

from __future__ import annotations

__all__ = ["UsageError"]


class UsageError(RuntimeError):
    """The caller drove a machine wrongly (e.g. ``start`` twice).

    As h11's ``LocalProtocolError``: a bug in the code using the machine,
    raised at once, never a condition of the link or the vehicle (those
    end the machine with a typed ``error`` value instead).
    """
