"""The `gcs` commands' files: input text read with limits, output replaced so that a reader never
sees half of one.

An input (a mission, a search area) is a regular file or the pipe of a
shell's ``<(...)``, read up to `MAX_INPUT_BYTES`: a named FIFO without a
writer had hung the command, and /dev/zero filled the memory.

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

__all__ = ["InputFileError", "probe_directory", "read_text_file", "replace_files"]

#: A mission or an area file is kilobytes; more is no file of ours (or /dev/zero piped in).
MAX_INPUT_BYTES = 64 * 1024 * 1024
#: Where a shell's process substitution and a pipe into stdin name a pipe that has its writer.
_INHERITED_PIPES = ("/dev/fd/", "/proc/self/fd/", "/dev/stdin")


class InputFileError(ValueError):
    """An input file that cannot be read as text: the message names it and says why, in one line."""


def read_text_file(path: Path, *, what: str) -> str:
    """The UTF-8 text of ``path`` (a BOM skipped), or `InputFileError`; ``what`` names the file's kind
    for the messages ("a .plan or .waypoints file")."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(mode):
        raise InputFileError(f"{path}: is a directory ({what} is a file)")
    if not stat.S_ISREG(mode) and not (stat.S_ISFIFO(mode) and str(path).startswith(_INHERITED_PIPES)):
        raise InputFileError(f"{path}: not a regular file ({what} is text in a file)")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_INPUT_BYTES + 1)
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_INPUT_BYTES:
        raise InputFileError(f"{path}: too big for {what} (over {MAX_INPUT_BYTES // 2**20} MB)")
    try:
        return raw.decode("utf-8-sig")  # a BOM, as some editors on Windows write
    except UnicodeDecodeError:
        raise InputFileError(f"{path}: not a text file ({what} is UTF-8 text)") from None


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
