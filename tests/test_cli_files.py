"""Output files replaced whole: gcs/cli_files.py."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from gcs.cli_files import replace_files


def test_new_files_get_the_umasks_permissions_and_replaced_ones_keep_theirs(tmp_path: Path) -> None:
    mask = os.umask(0o022)
    os.umask(mask)
    kept = tmp_path / "kept.json"
    kept.write_text("old")
    kept.chmod(0o600)
    replace_files({tmp_path / "map.geojson": "{}", kept: "new"})
    # mkstemp's own 0600 would have hidden a live map from a web server running as another user.
    assert stat.S_IMODE((tmp_path / "map.geojson").stat().st_mode) == 0o666 & ~mask
    assert stat.S_IMODE(kept.stat().st_mode) == 0o600 and kept.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.json", "map.geojson"]  # no temporaries
