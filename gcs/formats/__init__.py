"""Mission file formats (a pure layer): text in, `MissionItemInt` tuples out, and back.

* `waypoints`: the ``QGC WPL 110`` text format that Mission Planner and
  MAVProxy read and write (``.waypoints``).
* `qgc_plan`: QGroundControl's ``.plan`` JSON.

Nothing here opens a file: parsers take a string, dumpers return one, and
the CLI does the I/O.  Malformed input raises `MissionFileError` (a
``ValueError``) naming the line or the JSON path and the rule.
"""

from ._common import MissionFileError

__all__ = ["MissionFileError"]
