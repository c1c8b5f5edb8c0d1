"""Map accuracy from search flights: the demo's flight, mapped by `gcs replay`, scored by `sitl-stub score`.

`bench_mapping_worlds` flies orbits round every obstacle; a search flight
does not: four stub planes fly lawnmower lanes 100 m apart over the
`default` world (`python -m sitl_stub.demo`, what `scripts/demo` runs,
with the stub's default noise and GPS bias, avoiding obstacles in real
time at x20), so every obstacle is seen from a side or two, and no two
flights are alike.  Each flight is recorded, `gcs` rebuilds the map from
the tlog alone, and the stub scores it.  Figures: per flight, mean IoU,
obstacles found, merged and split; and over the flights, the mean, the
worst and the best mean IoU.  ``MAPPING_SEARCH_FLIGHTS`` sets how many
(default 3; about 40 s each); ``MAPPING_SEARCH_KEEP=DIR`` keeps the tlogs
there (``search_K.tlog``: `gcs replay` maps them again).  ``map_search_replay_msgs_per_s``: how fast
`replay_tlog` maps a flight, the whole pipeline (decode, EKFs, range points, local and global maps,
the final polished fusion) over the tlog's messages, median over the flights.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gcs.cli_replay import replay_tlog
from sitl_stub.score import score_map
from sitl_stub.world import load_world


def run() -> Iterator[dict[str, Any]]:
    flights = int(os.environ.get("MAPPING_SEARCH_FLIGHTS", "3"))
    world = load_world("default")
    means = []
    rates = []
    keep = os.environ.get("MAPPING_SEARCH_KEEP")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(keep or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for k in range(1, flights + 1):
            tlog = folder / f"search_{k}.tlog"
            done = subprocess.run([sys.executable, "-m", "sitl_stub.demo", "--tlog", str(tlog)],
                                  capture_output=True, text=True, timeout=600, check=False)
            if done.returncode != 0 or not tlog.exists():
                yield {"name": f"map_search_{k}_mean_iou", "value": None, "unit": "IoU",
                       "error": (done.stderr or done.stdout)[-300:]}
                continue
            t0 = time.perf_counter()
            result = replay_tlog(tlog)
            rates.append(result.summary["messages"] / (time.perf_counter() - t0))
            rep = score_map(world, result.map_geojson())
            means.append(rep.mean_iou)
            said = re.findall(r"(\d+) vehicle\(s\) reported a crash", done.stdout)
            crashes = int(said[-1]) if said else None
            yield {"name": f"map_search_{k}_mean_iou", "value": round(rep.mean_iou, 4), "unit": "IoU",
                   "found": f"{rep.found}/{rep.total}", "merged": rep.merged, "split": rep.split,
                   "crashes": crashes,
                   "per_obstacle": {o.name: round(o.iou, 3) for o in rep.obstacles}}
    if rates:
        yield {"name": "map_search_replay_msgs_per_s", "value": round(float(np.median(rates))), "unit": "messages/s",
               "flights": len(rates), "min": round(min(rates)), "max": round(max(rates))}
    if means:
        yield {"name": "map_search_mean_iou", "value": round(float(np.mean(means)), 4), "unit": "IoU",
               "flights": len(means), "worst": round(min(means), 4), "best": round(max(means), 4)}
