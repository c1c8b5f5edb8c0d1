"""``gcs plan``: cover an area with sensor circles, split them among vehicles, write their missions.

    gcs plan --area AREA.geojson --vehicles N --radius R --turn-radius RHO --out DIR
             [--alt M] [--spacing M] [--max-deviation M] [--straight-spacing M]
             [--acceptance M] [--end loiter|rtl] [--heading DEG] [--firmware ardupilot|px4]
             [--frame plane|copter] [--headings dp|bisector] [--no-figure]

Writes into DIR: ``coverage.geojson`` (one Point per circle centre with
``radius_m``, ``vehicle`` (1..N) and ``order`` in that vehicle's tour),
``vehicle_<i>.plan`` (QGroundControl) and ``vehicle_<i>.waypoints``
(``QGC WPL 110``, line 0 = home) for i = 1..N, and ``plan.png`` (area,
circles coloured by vehicle, Dubins tracks).  All vehicles start at the
area's ``home`` heading ``--heading`` (compass degrees, default north).
Prints a short summary.  Bad input (a broken area file, impossible
settings) ends with exit status 2 and one line saying what is wrong.

This module is the I/O shell round the pure planner: it reads and writes
files; everything it computes comes from `gcs.planner` and `gcs.formats`.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from gcs.cli_plan_args import add_parser
from gcs.formats import MissionFileError
from gcs.formats.qgc_plan import FIRMWARE, VEHICLE, QgcPlan, dump_plan
from gcs.formats.waypoints import dump_waypoints
from gcs.geometry.coverage import hex_cover
from gcs.geometry.dubins import compass_to_math, sample_all
from gcs.planner.allocation import Allocation, AllocationSettings, allocate
from gcs.planner.area import (
    MAX_CIRCLES,
    AreaError,
    SearchArea,
    check_radius,
    parse_area,
)
from gcs.planner.mission_items import (
    MissionSettings,
    home_item,
    leg_deviation,
    mission_items,
)

__all__ = ["add_parser", "run"]


class _InputError(Exception):
    """Bad input: reported on one line, exit status 2."""


DEVIATION_STEP_M = 0.5  # the curve's sampling for the legs' measured deviation (`leg_deviation`)
# The settings' own names in their messages, as the user typed them
_OPTION_NAMES = {"max_deviation_m": "--max-deviation", "straight_spacing_m": "--straight-spacing",
                 "acceptance_radius_m": "--acceptance", "altitude_m": "--alt", "spacing_m": "--spacing"}  # in order


def run(args: argparse.Namespace) -> int:
    """Carry out ``gcs plan``; 0 on success, 2 on bad input (the message on stderr)."""
    try:
        return _run(args)
    except (_InputError, AreaError, MissionFileError, ValueError) as err:
        print(f"gcs plan: error: {err}", file=sys.stderr)
        return 2


def _as_options(err: ValueError) -> _InputError:
    """A settings error in the words of the command line (only the settings' own messages: a file
    path holding "altitude_m" stays as it is)."""
    text = str(err)
    for name, option in _OPTION_NAMES.items():
        text = re.sub(rf"\b{name}\b", option, text)
    return _InputError(text)


def _run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    area = _read_area(args.area, args.radius, args.max_circles or MAX_CIRCLES)
    if not math.isfinite(args.heading):
        raise _InputError(f"--heading must be finite, got {args.heading}")
    try:
        msettings = MissionSettings(
            altitude_m=args.alt, max_deviation_m=args.max_deviation, spacing_m=args.spacing,
            straight_spacing_m=args.straight_spacing, acceptance_radius_m=args.acceptance, end=args.end,
        )
        msettings.arc_step(args.turn_radius)  # refuse an impossible --spacing before any work
    except ValueError as err:
        raise _as_options(err) from None
    centres = hex_cover(area.polygon, args.radius)
    if len(centres) < args.vehicles:  # the others would get empty missions, refused only at upload
        raise _InputError(f"--vehicles {args.vehicles}: the area takes {len(centres)} circle(s) of R {args.radius:g} m, "
                          f"one vehicle each at most (fewer vehicles, or a smaller --radius)")
    if len(centres) > 2000:  # tens of seconds for the largest plans: say what is going on
        print(f"gcs plan: {len(centres)} circles to share among {args.vehicles} vehicle(s)...", file=sys.stderr,
              flush=True)
    starts = np.tile([0.0, 0.0, float(compass_to_math(math.radians(args.heading)))], (args.vehicles, 1))
    alloc = allocate(centres, starts, args.turn_radius, args.radius, AllocationSettings(headings=args.headings))
    missions = []
    for v in range(args.vehicles):
        try:
            missions.append(mission_items(alloc.paths(v), area.frame, msettings) if len(alloc.tours[v]) else ())
        except ValueError as err:
            raise _as_options(ValueError(f"vehicle {v + 1}'s mission: {err}")) from None
    t_plan = time.perf_counter() - t0
    devs = [leg_deviation(m, area.frame, alloc.paths(v), step=DEVIATION_STEP_M) for v, m in enumerate(missions) if m]
    # The check of the whole chain, before any file; measured against the curve sampled every
    # DEVIATION_STEP_M, it reads up to half a step over (a 0.2 m plan read 0.25): allowed for.
    if max(devs, default=0.0) > args.max_deviation + 0.5 * DEVIATION_STEP_M + 0.01:
        raise _InputError(f"the missions' legs stray {max(devs):.2f} m from the curves, more than --max-deviation "
                          f"{args.max_deviation:g} m (the area too far from home for one flat frame?)")

    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise _InputError(f"cannot create output directory {out}: {err.strerror or err}") from None
    _write(out / "coverage.geojson", json.dumps(_coverage_geojson(area, alloc, args.radius), indent=1) + "\n")
    lon, lat, alt = area.home
    for v, items in enumerate(missions, start=1):
        plan = QgcPlan(items=tuple(items), planned_home=(lat, lon, alt), firmware_type=FIRMWARE[args.firmware],
                       vehicle_type=VEHICLE["fixed_wing" if args.frame == "plane" else "quadrotor"],
                       cruise_speed=args.cruise_speed)
        _write(out / f"vehicle_{v}.plan", dump_plan(plan))
        _write(out / f"vehicle_{v}.waypoints", dump_waypoints((home_item(area.home), *items)))
    if not args.no_figure:
        _figure(out / "plan.png", area, alloc, args.radius)
    stale = _stale_outputs(out, args.vehicles, args.no_figure)
    print(f"gcs plan: {len(centres)} circles of R {args.radius:g} m over {area.area_m2 / 1e6:.3f} km2, "
          f"{args.vehicles} vehicles, turn radius {args.turn_radius:g} m; planned in {t_plan:.2f} s")
    for v in range(args.vehicles):
        print(f"  vehicle {v + 1}: {len(alloc.tours[v]):4d} circles, tour {alloc.tour_length[v] / 1000:7.2f} km "
              f"+ transit {alloc.transit[v] / 1000:5.2f} km, {len(missions[v])} items")
    print(f"  balance (max/min cost) {alloc.balance:.3f}; legs within {max(devs, default=0.0):.2f} m of the curves "
          f"(stated {args.max_deviation:g} m); written to {out}")
    if stale:
        print(f"  removed {', '.join(stale)}: an earlier plan's, in the same folder", flush=True)
    return 0


def _stale_outputs(out: Path, vehicles: int, no_figure: bool) -> list[str]:
    """Remove what an earlier plan wrote into ``out`` that this one did not (its vehicle_7.plan beside
    this plan's six was a mission of another plan, ready to upload); the names removed."""
    gone = []
    for path in sorted(out.glob("vehicle_*.*")):
        number = path.stem.removeprefix("vehicle_")
        # only the names this command writes: vehicle_7, not vehicle_007 or vehicle_7.plan.bak
        if path.suffix in (".plan", ".waypoints") and re.fullmatch(r"[1-9][0-9]*", number) and int(number) > vehicles:
            gone.append(path)
    if no_figure and (out / "plan.png").exists():
        gone.append(out / "plan.png")
    for path in gone:
        try:
            path.unlink()
        except OSError as err:
            raise _InputError(f"cannot remove {path}, an earlier plan's: {err.strerror or err}") from None
    return [p.name for p in gone]


def _read_area(path: Path, radius: float, max_circles: int) -> SearchArea:
    from .cli_files import InputFileError, read_text_file

    try:
        text = read_text_file(path, what="an area file")
    except InputFileError as err:
        raise _InputError(str(err)) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise _InputError(f"{path}: not JSON: {err.msg} at line {err.lineno} column {err.colno}") from None
    except RecursionError:  # the C decoder recurses once per nesting level
        raise _InputError(f"{path}: JSON nested too deeply to read (no area file nests more than a few levels)") from None
    except ValueError as err:  # an integer of more digits than Python converts (sys.get_int_max_str_digits)
        raise _InputError(f"{path}: JSON not readable: {err}") from None
    area = parse_area(data, source=path.name)
    check_radius(area, radius, label=path.name, max_circles=max_circles)
    return area


def _write(path: Path, text: str) -> None:
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as err:
        raise _InputError(f"cannot write {path}: {err.strerror or err}") from None


def _coverage_geojson(area: SearchArea, alloc: Allocation, radius: float) -> dict[str, Any]:
    c = alloc.centres
    lon, lat = area.frame.to_lonlat(c[:, 0], c[:, 1])
    lon, lat = np.atleast_1d(lon), np.atleast_1d(lat)
    order = np.full(len(c), -1)
    for t in alloc.tours:
        order[t] = np.arange(len(t))
    owner = alloc.owner
    feats = [
        {
            "type": "Feature",
            "properties": {"role": "circle", "radius_m": radius, "vehicle": int(owner[i]) + 1, "order": int(order[i])},
            "geometry": {"type": "Point", "coordinates": [round(float(lon[i]), 8), round(float(lat[i]), 8)]},
        }
        for i in range(len(c))
    ]
    return {"type": "FeatureCollection", "name": f"coverage of {area.name}", "radius_m": radius,
            "vehicles": len(alloc.tours), "features": feats}


def _figure(path: Path, area: SearchArea, alloc: Allocation, radius: float) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.collections import PatchCollection
        from matplotlib.patches import Circle
    except ImportError:
        raise _InputError("plan.png needs matplotlib (pip install matplotlib), or pass --no-figure") from None
    fig, ax = plt.subplots(figsize=(9, 9))
    cmap = plt.get_cmap("tab20" if len(alloc.tours) > 10 else "tab10")
    for part in getattr(area.polygon, "geoms", (area.polygon,)):  # a MultiPolygon's fields, or the one
        for ring in (part.exterior, *part.interiors):
            x, y = ring.xy
            ax.plot(x, y, color="black", lw=1.2)
    owner = alloc.owner
    colours = [cmap(int(o) % cmap.N) for o in owner]
    patches = [Circle((float(x), float(y)), radius) for x, y in alloc.centres]
    ax.add_collection(PatchCollection(patches, facecolor=colours, edgecolor=colours, alpha=0.18, lw=0.5))
    for v in range(len(alloc.tours)):
        if not len(alloc.tours[v]):
            continue
        pts, _ = sample_all(alloc.paths(v), 2.0)
        col = cmap(v % cmap.N)
        ax.plot(pts[:, 0], pts[:, 1], color=col, lw=0.9)
        ax.plot(alloc.centres[alloc.tours[v], 0], alloc.centres[alloc.tours[v], 1], ".", color=col, ms=2.5)
    ax.plot([0.0], [0.0], marker="*", color="black", ms=12, ls="none", label="home")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"{area.name}: {len(alloc.centres)} circles, {len(alloc.tours)} vehicles, balance {alloc.balance:.3f}")
    ax.legend(loc="upper right")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except OSError as err:
        raise _InputError(f"cannot write {path}: {err.strerror or err}") from None
    finally:
        plt.close(fig)
