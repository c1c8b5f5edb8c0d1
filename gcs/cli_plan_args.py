"""The options of ``gcs plan`` (see `gcs.cli_plan`, which carries the command out).

Apart from the planner because every `gcs` command builds the whole parser:
importing the planner (numpy, shapely, the geometry) to declare its options
cost every command a fraction of a second before it did anything.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from gcs.cli_args import positive, positive_up_to, whole

__all__ = ["add_parser"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``plan`` subcommand to an argparse subparsers object (sets ``func=run``)."""
    p = subparsers.add_parser(
        "plan",
        help="plan a coverage search: circles, allocation, Dubins tours, missions",
        description="Cover the area with the thinnest hexagonal covering of sensor circles, split them among "
        "the vehicles into shares of equal flying cost, join each share with Dubins curves and write "
        "one mission per vehicle (.plan and .waypoints), coverage.geojson and plan.png.",
    )
    p.add_argument("--area", required=True, type=Path,
                   help="GeoJSON FeatureCollection whose one Polygon (or MultiPolygon) feature has properties {\"role\": \"area\", "
                        "\"home\": [lon, lat, alt_m]} (the launch site; a world file will do; docs/formats.md)")
    p.add_argument("--vehicles", required=True, type=whole(1, 255, " (one MAVLink system id each)"),
                   help="number of vehicles (1-255)")
    p.add_argument("--radius", required=True, type=positive, help="sensor circle radius R (m)")
    p.add_argument("--turn-radius", required=True, type=positive, help="minimum turn radius rho (m)")
    p.add_argument("--out", required=True, type=Path, help="output directory (created if missing)")
    p.add_argument("--alt", type=positive_up_to(10_000.0, "metres above home"), default=50.0,
                   help="flight altitude above home (m, default 50)")
    p.add_argument("--spacing", type=positive, default=None,
                   help="arc length between waypoints on turns (m; default: the largest --max-deviation allows)")
    p.add_argument("--max-deviation", type=positive, default=2.0,
                   help="straight legs between waypoints stay within this of the Dubins curve (m, default 2)")
    p.add_argument("--straight-spacing", type=positive, default=None, help="also put waypoints along straights every M m")
    p.add_argument("--acceptance", type=positive_up_to(1_000.0, "metres: past that every waypoint is reached at once"),
                   default=10.0, help="waypoint acceptance radius (m, default 10)")
    p.add_argument("--end", choices=("loiter", "rtl"), default="loiter", help="last item: loiter at the end or return to launch")
    p.add_argument("--heading", type=float, default=0.0, help="start heading of every vehicle, compass degrees (default 0, north)")
    p.add_argument("--firmware", choices=("ardupilot", "px4"), default="ardupilot",
                   help="firmwareType written into .plan (default ardupilot; `gcs mission upload` warns of a plan "
                        "for the other firmware)")
    p.add_argument("--frame", choices=("plane", "copter"), default="plane", help="vehicleType written into .plan")
    p.add_argument("--cruise-speed", type=positive_up_to(150.0, "m/s"), default=15.0, help="cruiseSpeed in .plan (m/s)")
    p.add_argument("--headings", choices=("dp", "bisector"), default="dp", help="heading choice along tours")
    p.add_argument("--no-figure", action="store_true", help="do not draw plan.png")
    p.add_argument("--max-circles", type=whole(1), default=None,  # None: gcs.planner.area.MAX_CIRCLES
                   help="refuse a plan needing more sensor circles than this (default 20000, about 20 s of "
                        "planning on two cores; memory grows with it)")
    p.set_defaults(func=_run_plan)
    return p


def _run_plan(args: argparse.Namespace) -> int:
    from gcs.cli_plan import run  # the planner, only when a plan is made

    return run(args)
