"""`python -m sitl_stub` and the `sitl-stub` command.

The command-line module is imported here, inside the guard: Ctrl-C while
numpy and the rest are still loading (the first half second) ends with
status 130, like Ctrl-C later, instead of a traceback.
"""

import sys


def run() -> int:
    try:
        from .cli import main

        return main()
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(run())
