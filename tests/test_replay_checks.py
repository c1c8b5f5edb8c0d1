"""`gcs replay`'s checks of what it was given and warnings on what it found: an empty --out, two
vehicles on one sysid, a vehicle far from the map's origin, no global fix, no autopilot."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from gcs.cli import main as gcs_main
from gcs.link.tlog import TlogWriter
from gcs.protocol.dialect import mavlink as M


def test_an_empty_out_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                 monkeypatch: pytest.MonkeyPatch) -> None:
    # Path('') is '.': an unset "$OUT" wrote the three outputs into the current directory.
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        gcs_main(["replay", str(tmp_path / "x.tlog"), "--out", "", "--quiet"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "argument --out: an empty directory name" in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []
