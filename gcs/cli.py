"""The `gcs` command. Only `gcs --version` exists so far: the subcommands
(`mission`, `watch`, `plan`, `run`, `replay`) arrive with their issues."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from . import __version__


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs", description="Swarm ground station (under construction).")
    p.add_argument("--version", action="version", version=f"gcs {__version__}")
    p.parse_args(argv)
    print("gcs: no subcommands yet; the simulator is ready: try 'sitl-stub --help' or scripts/demo",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
