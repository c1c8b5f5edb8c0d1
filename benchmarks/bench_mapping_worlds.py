"""Map accuracy on every bundled world: stub flights mapped by `gcs replay`, scored by `sitl-stub score`.

Per world, one stub copter per obstacle cluster flies its stand-off orbit
(tests/mapping_flight.py; x20, x8 with three per cluster; ``MAPPING_FRAME=plane``
flies planes), `gcs` rebuilds the map from the tlog alone, and three maps
are scored against the world's truth:

* ``splinegon``: the map file `gcs` writes;
* ``polygon``: the plain polygon through the same vertices;
* ``hull``: the convex hull of the returns each obstacle's shape was fitted to
  (`GlobalObstacle.fitted_from`).

Three times: with ``--no-gps-bias`` (white GPS, heading and range noise
kept), with the stub's default noise (GPS bias ~2.5 m per axis, which no
filter can see from GPS alone), and with the default noise and three
vehicles per obstacle spread round its orbit (``default_x3``: the global
fusion aligns their views, and the map sits at the mean of their biases;
``MAPPING_PER_CLUSTER_MULTI=1`` skips it).  Figures: mean IoU, worst relative
Hausdorff distance, obstacles found (with the fewest and most vertices of any), per world and variant.  Set
``MAPPING_WORLDS=default,convex`` to run fewer worlds.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from gcs.cli_replay import replay_tlog
from sitl_stub.score import score_map
from sitl_stub.world import load_world
from tests.mapping_flight import fly_world

WORLDS = ("default", "convex", "concave", "thin")


def variants(result: Any) -> dict[str, dict[str, Any]]:
    """The map as written, and the polygon and hull alternatives from the same obstacles."""
    frame = result.tracker.frame
    written = result.map_geojson()
    out = {"splinegon": written}
    for name in ("polygon", "hull"):
        feats = []
        for gid, g in sorted(result.builder.global_map.obstacles.items()):
            if name == "polygon":
                poly = shapely.Polygon(g.shape.vertices)
            else:
                pts = _points_of(result, g)
                poly = shapely.MultiPoint(pts).convex_hull if len(pts) >= 3 else g.shape.polygon
            poly = poly if poly.is_valid else poly.buffer(0)
            if poly.geom_type != "Polygon":
                continue
            ring = frame.lonlat(np.asarray(poly.exterior.coords))
            feats.append({"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring.tolist()]},
                          "properties": {"id": gid}})
        out[name] = {"type": "FeatureCollection", "features": feats}
    return out


def _points_of(result: Any, g: Any) -> np.ndarray:
    """The returns the obstacle's shape was fitted to (as their vehicles sent them: the hull of a group's
    views is taken without the GPS-bias offsets its fit moved them by)."""
    parts = [result.builder.local[sysid].tracks[oid].arrays()[0] for sysid, oid in g.fitted_from
             if oid in result.builder.local[sysid].tracks]
    if len(parts) < len(g.fitted_from):  # a track gone since: no way to know which returns were used
        return np.zeros((0, 2))
    return np.concatenate(parts)[g.shape.points] if parts else np.zeros((0, 2))


def score_world(world_name: str, workdir: Path, *stub_args: str, frame: str = "copter",
                per_cluster: int = 1) -> tuple[dict[str, Any], dict[str, Any]]:
    # Three vehicles per obstacle are 15 for the default world: x8 keeps their telemetry within what one
    # gcs process ingests and maps live without falling behind (x20 for one per obstacle).
    tlog, info = fly_world(world_name, workdir, *stub_args, frame=frame, per_cluster=per_cluster,
                           speedup=20.0 if per_cluster == 1 else 8.0)
    result = replay_tlog(tlog)
    w = load_world(world_name)
    maps = variants(result)
    scores = {name: score_map(w, fc) for name, fc in maps.items()}
    counts = [f["properties"]["vertices"] for f in maps["splinegon"]["features"]]
    return scores, {"crashes": info.get("crashes"), "orbits_done": info.get("orbits_done"),
                    "replay_s": result.summary["wall_time_s"], "hits": result.summary["hits"],
                    "vertices": [min(counts), max(counts)] if counts else None}


def run() -> Iterator[dict[str, Any]]:
    worlds = [w for w in os.environ.get("MAPPING_WORLDS", ",".join(WORLDS)).split(",") if w]
    frame = os.environ.get("MAPPING_FRAME", "copter")
    with tempfile.TemporaryDirectory() as tmp:
        per = int(os.environ.get("MAPPING_PER_CLUSTER_MULTI", "3"))
        for noise, args, k in (("nobias", ("--no-gps-bias",), 1), ("default", (), 1), (f"default_x{per}", (), per)):
            if noise.startswith("default_x") and per <= 1:
                continue
            for world in worlds:
                scores, info = score_world(world, Path(tmp) / noise, *args, frame=frame, per_cluster=k)
                for variant, rep in scores.items():
                    rel = [o.hausdorff_rel for o in rep.obstacles if o.hausdorff_rel is not None]
                    base = f"map_{world}_{noise}_{variant}" + ("" if frame == "copter" else f"_{frame}")
                    yield {"name": f"{base}_mean_iou", "value": round(rep.mean_iou, 4), "unit": "IoU"}
                    yield {"name": f"{base}_max_hausdorff_rel", "value": round(max(rel), 4) if rel else None,
                           "unit": "fraction of size"}
                    if variant == "splinegon":
                        yield {"name": f"{base}_found", "value": rep.found, "unit": f"of {rep.total}",
                               "false_positives": rep.false_positives, "merged": rep.merged, "split": rep.split,
                               "per_obstacle": {o.name: [round(o.iou, 3), None if o.hausdorff_m is None else
                                                         round(o.hausdorff_m, 2)] for o in rep.obstacles},
                               **info}
