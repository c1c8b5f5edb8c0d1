"""Output files of the `gcs` commands, replaced so that a reader never sees half of one.

Each text goes to a temporary file of its own beside its path (``mkstemp``:
two commands writing into one directory never share one), and is renamed
into place once every one is written.  A failure or a Ctrl-C before the
renames leaves the previous files as they were and no temporary behind.
A new file gets the permissions the umask gives any other (``mkstemp``'s own
are the owner's only: a web server could not read a live map); a replaced
one keeps its own.
"""

from __future__ import annotations

import contextlib
import os
import signal
import stat
import tempfile
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path

__all__ = ["probe_directory", "replace_files"]


def _read_umask() -> int:
    # Only settable to be read; read once, at import (before any thread of ours writes a file).
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def replace_files(files: Mapping[Path, str]) -> None:
    """Write each text, then rename them all into place; raises the OSError of what failed.

    A Ctrl-C during the renames (microseconds) is ignored: after the first,
    stopping would leave a mix of new and old files, and the work is done.
    A rename can still fail after another succeeded (a file of another owner
    in a sticky directory); the error names it.
    """
    tmps: dict[Path, Path] = {}
    try:
        for path, text in files.items():
            fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            tmps[path] = Path(name)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
                os.fchmod(f.fileno(), _mode_for(path))
        with _sigint_ignored():
            for path, tmp in tmps.items():
                os.replace(tmp, path)
    finally:
        for tmp in tmps.values():
            tmp.unlink(missing_ok=True)


def probe_directory(directory: Path) -> None:
    """Raise the OSError that writing a file in ``directory`` would (`replace_files` makes its
    temporaries there): ``os.access`` says yes to root everywhere, /proc included, so a file is made
    and removed."""
    fd, probe = tempfile.mkstemp(prefix=".gcs-probe-", dir=directory)
    try:
        os.close(fd)
    finally:
        os.unlink(probe)


def _mode_for(path: Path) -> int:
    """The permissions ``path`` has, or a new file's under the umask."""
    try:
        return stat.S_IMODE(path.stat().st_mode)
    except OSError:
        return 0o666 & ~_UMASK


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ctrl-C does nothing inside the block (signal handlers belong to the main thread: elsewhere
    there is none to change)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
