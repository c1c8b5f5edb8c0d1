"""The event loop `gcs` runs on: uvloop where it is installed (Linux, macOS), else asyncio's own.

A mission upload is one round trip per item, and between round trips the
process sleeps in the loop's poll; libuv's loop turns a datagram into our
handler's call in about a fifth less CPU than asyncio's selector loop, which
is most of the difference that is left against MAVSDK's C++
(docs/benchmarks.md, "upload"). Nothing in `gcs` depends on uvloop: the
library's API is plain asyncio, and ``GCS_EVENT_LOOP=asyncio`` (or a
machine without uvloop, such as Windows) runs the same code on asyncio's
loop.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

__all__ = ["ENV", "EventLoopError", "loop_factory", "loop_name", "run"]

ENV = "GCS_EVENT_LOOP"
T = TypeVar("T")
_CHOICES = ("auto", "uvloop", "asyncio")


class EventLoopError(ValueError):
    """``GCS_EVENT_LOOP`` names no loop, or one that is not installed."""


def loop_name() -> str:
    """"uvloop" or "asyncio": what `run` uses here (``GCS_EVENT_LOOP``: auto (default), uvloop, asyncio)."""
    want = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if want not in _CHOICES:
        raise EventLoopError(f"{ENV}={want!r}: expected one of {', '.join(_CHOICES)}")
    if want == "asyncio":
        return "asyncio"
    try:
        import uvloop  # noqa: F401
    except ImportError:
        if want == "uvloop":
            raise EventLoopError(f"{ENV}=uvloop but uvloop is not installed (pip install uvloop)") from None
        return "asyncio"
    return "uvloop"


def loop_factory() -> Callable[[], asyncio.AbstractEventLoop] | None:
    """The factory for `asyncio.Runner`, None for asyncio's default loop."""
    if loop_name() == "uvloop":
        import uvloop

        return uvloop.new_event_loop
    return None


def run(main: Coroutine[Any, Any, T]) -> T:
    """`asyncio.run` on the chosen loop."""
    try:
        factory = loop_factory()
    except EventLoopError:
        main.close()  # never started: no "coroutine was never awaited" on top of the error
        raise
    with asyncio.Runner(loop_factory=factory) as runner:
        return runner.run(main)
