"""The event loop the `gcs` command runs on (gcs/event_loop.py)."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import warnings

import pytest

from gcs.event_loop import ENV, EventLoopError, loop_name, run


async def _loop_type() -> str:
    return type(asyncio.get_running_loop()).__module__.split(".")[0]


def test_auto_takes_uvloop_where_it_is_installed(monkeypatch) -> None:
    monkeypatch.delenv(ENV, raising=False)
    try:
        import uvloop  # noqa: F401
    except ImportError:
        assert loop_name() == "asyncio"
    else:
        assert loop_name() == "uvloop" and run(_loop_type()) == "uvloop"


def test_asyncio_can_be_chosen(monkeypatch) -> None:
    monkeypatch.setenv(ENV, "asyncio")
    assert loop_name() == "asyncio" and run(_loop_type()) == "asyncio"


def test_a_bad_choice_is_a_clear_error_and_leaves_no_coroutine_behind(monkeypatch) -> None:
    monkeypatch.setenv(ENV, "twisted")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "coroutine ... was never awaited" would be a RuntimeWarning
        with pytest.raises(EventLoopError, match="expected one of auto, uvloop, asyncio"):
            run(_loop_type())


def test_the_cli_says_what_was_wrong_with_the_choice() -> None:
    out = subprocess.run([sys.executable, "-m", "gcs", "watch", "--connect", "udpin:127.0.0.1:0", "--duration", "0"],
                         env={**os.environ, ENV: "nope"}, capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 2
    assert "GCS_EVENT_LOOP='nope'" in out.stderr and "Traceback" not in out.stderr
