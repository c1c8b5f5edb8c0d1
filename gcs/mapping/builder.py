"""The whole mapping pipeline for a fleet: returns in, local maps per vehicle, one global map out (pure).

Fed `RangeReturns` batches (from `gcs.estimation.tracker.FleetTracker`),
"vehicle reached a waypoint" events and the time; each vehicle's local map
is refitted at its waypoints, and the global map is fused from the local
maps when asked (`fuse`), or at a waypoint whose refit meets another
vehicle's obstacle (`waypoint` with ``fuse``).  The live application and `gcs replay` drive the
same object, so a replayed tlog rebuilds the same map.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from gcs.estimation.range_points import RangeReturns
from gcs.mapping.global_map import GlobalMap
from gcs.mapping.local_map import LocalMap, MapSettings

__all__ = ["MapBuilder"]


class MapBuilder:
    """Every vehicle's `LocalMap` (made when its first returns come) and the `GlobalMap` fused from them;
    ``counters`` what it was fed (returns, hits, free rays, waypoints, fusions a waypoint asked for)."""

    def __init__(self, settings: MapSettings = MapSettings()) -> None:
        self.settings = settings
        self.local: dict[int, LocalMap] = {}
        self.global_map = GlobalMap(settings)
        self.counters = {"returns": 0, "hits": 0, "free": 0, "waypoints": 0, "fusions_on_update": 0}

    def local_map(self, sysid: int) -> LocalMap:
        lm = self.local.get(sysid)
        if lm is None:
            lm = self.local[sysid] = LocalMap(sysid, self.settings)
        return lm

    def add(self, returns: RangeReturns) -> set[tuple[int, int]]:
        """Associate a batch; the (sysid, local obstacle) pairs it touched."""
        self.counters["returns"] += len(returns)
        hits = returns.hit
        self.counters["hits"] += int(hits.sum())
        self.counters["free"] += int((~hits).sum())
        touched: set[tuple[int, int]] = set()
        for sysid, m in _by_vehicle(returns.sysid, ~hits):
            self.local_map(sysid).add_free(returns.origin[m], returns.points[m])
        for sysid, m in _by_vehicle(returns.sysid, hits):
            t = float(returns.t[m].max())
            lm = self.local_map(sysid)
            for oid in lm.add(returns.points[m], returns.cov[m], returns.origin[m], t):
                touched.add((sysid, oid))
        return touched

    def waypoint(self, sysid: int, t: float, *, fuse: bool = False) -> list[int]:
        """``sysid`` reached a waypoint at ``t``: refit its changed obstacles; the local ids refitted.

        ``fuse``: when a refitted obstacle now lies within the association's ``link_m`` of another
        vehicle's, fuse the global map at once, so that the two are decided as one obstacle or
        several now, not at the next periodic fusion (the fusion's other groups come from its
        cache: an unchanged group costs nothing).  Only direct meetings count: a group joined
        through an enclosed region, or through the vehicle's own obstacles, waits for the
        periodic fusion.
        """
        self.counters["waypoints"] += 1
        refitted = self.local_map(sysid).update(t)
        if fuse and refitted and self._meets_another(sysid, refitted):
            self.counters["fusions_on_update"] += 1
            self.fuse(t)
        return refitted

    def _meets_another(self, sysid: int, ids: list[int]) -> bool:
        """Whether one of ``sysid``'s obstacles ``ids`` lies within ``link_m`` of another vehicle's."""
        tracks = self.local[sysid].tracks
        mine = [tracks[i].fit[0].polygon for i in ids if i in tracks and tracks[i].fit]  # a refit may empty one
        others = [ob.shape.polygon for v, lm in self.local.items() if v != sysid for ob in lm.obstacles()]
        if not mine or not others:
            return False
        _, hit = shapely.STRtree(others).query(mine, predicate="dwithin", distance=self.settings.association.link_m)
        return len(hit) > 0

    def fuse(self, t: float, *, final: bool = False) -> list[int]:
        """Fuse the local maps into the global map; the global ids new or changed.

        ``final`` first refits every obstacle that got returns since its last
        fit and then polishes every global obstacle by least squares (the end
        of a mission or of a replay: seconds, not milliseconds); otherwise the
        local maps are taken as their waypoint updates left them.
        """
        if final:
            for lm in self.local.values():
                lm.update(t, force=True)
        return self.global_map.fuse(self.local, t, polish=final)

    def to_geojson(self, to_lonlat: Callable[[NDArray[np.float64]], NDArray[np.float64]]) -> dict[str, Any]:
        return self.global_map.to_geojson(to_lonlat)


def _by_vehicle(sysid: NDArray[np.int64], mask: NDArray[np.bool_]) -> Iterator[tuple[int, NDArray[np.intp]]]:
    """(sysid, indices) of the rows in ``mask``, vehicle by vehicle."""
    rows = np.flatnonzero(mask)
    for v in np.unique(sysid[rows]).tolist():
        yield int(v), rows[sysid[rows] == v]
