"""The global map: local maps of all vehicles fused where they meet (a pure module).

Local obstacles whose shapes come within the association link distance
are one *group*, across vehicles.  A group of one is taken as it is, and
so are the members of a group of one vehicle's obstacles (its local map
holds them apart; `_apart` has the exceptions); a group of several
vehicles' obstacles whose members agree (the best-observed member's curve
explains the others' returns once each vehicle's GPS-bias offset is
estimated) is that member's shape, moved to the mean of the vehicles'
offsets (a vehicle whose offset is not observable counts as zero);
otherwise it is refitted from the union of its members' returns, and the
outline of that union decides whether it is one obstacle or several (its
pieces).  A group whose members and their versions are the same as at the
last fusion keeps its result, so only what changed is refitted.  Global ids
stay with the obstacle they named: a new result takes the id of the
previous obstacle it overlaps most.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import shapely
import shapely.affinity
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from gcs.mapping.fit import FittedShape, fit_pieces
from gcs.mapping.local_map import LocalMap, MapSettings
from gcs.mapping.registration import CurveIndex

__all__ = ["GlobalObstacle", "GlobalMap"]

F64 = NDArray[np.float64]
Member = tuple[int, int, int]  # sysid, local obstacle id, version


@dataclass(frozen=True, eq=False)
class GlobalObstacle:
    id: int
    shape: FittedShape
    observed_by: frozenset[int]
    updated: float
    members: tuple[Member, ...]


def _overlap(a: shapely.Geometry, b: shapely.Geometry) -> float:
    """Area of a & b; a polygon GEOS finds a topology fault in (a sliver at 0.05 m) is repaired first."""
    try:
        return float(a.intersection(b).area) if a.intersects(b) else 0.0
    except shapely.errors.GEOSException:
        return float(shapely.make_valid(a).intersection(shapely.make_valid(b)).area)


class GlobalMap:
    def __init__(self, settings: MapSettings = MapSettings()) -> None:
        self.settings = settings
        self.obstacles: dict[int, GlobalObstacle] = {}
        # cache: (members with versions, polished) -> what that group fitted to
        self._groups: dict[tuple[tuple[Member, ...], bool], list[GlobalObstacle]] = {}
        self._next_id = 1
        self.counters = {"fusions": 0, "group_refits": 0}

    def fuse(self, local_maps: Mapping[int, LocalMap], t: float, *, polish: bool = False) -> list[int]:
        """Fuse the local maps; returns the ids of global obstacles that are new or changed.

        ``polish``: every group not polished yet is refitted from its returns
        with the least-squares refinement (`gcs.mapping.fit.polish_splinegon`),
        single-vehicle groups too; the result is cached like any other.
        """
        self.counters["fusions"] += 1
        entries = [(sysid, ob) for sysid, lm in sorted(local_maps.items()) for ob in lm.obstacles()]
        if not entries:
            changed = sorted(self.obstacles)
            # Replaced, not cleared: `to_geojson` may be reading the old dict on another thread.
            self.obstacles = {}
            self._groups = {}
            return changed
        polys = np.array([ob.shape.polygon for _, ob in entries], dtype=object)
        # Shapes closer than the link distance are one group: the tree query does it exactly
        # (buffering every polygon first cost more than the rest of an unchanged fusion).
        left, right = shapely.STRtree(polys).query(polys, predicate="dwithin",
                                                   distance=self.settings.association.link_m)
        n = len(entries)
        ncomp, comp = connected_components(coo_matrix((np.ones(len(left)), (left, right)), shape=(n, n)),
                                           directed=False)
        groups: dict[tuple[Member, ...], list[int]] = {}
        for k in range(ncomp):
            idx = np.flatnonzero(comp == k).tolist()
            key = tuple(sorted((entries[i][0], entries[i][1].id, entries[i][1].version) for i in idx))
            groups[key] = idx
        new_groups: dict[tuple[tuple[Member, ...], bool], list[GlobalObstacle]] = {}
        # (shape, observed by, updated, group key, its id when unchanged since the last fusion)
        results: list[tuple[FittedShape, frozenset[int], float, tuple[Member, ...], int | None]] = []
        for key, idx in groups.items():
            # A polished fit also serves later unpolished fusions of the same returns.
            ck = (key, True) if (key, True) in self._groups else (key, False)
            cached = self._groups.get(ck) if ck[1] or not polish else None
            if cached is not None:
                new_groups[ck] = cached
                results.extend((g.shape, g.observed_by, g.updated, key, g.id) for g in cached)
                continue
            members = [entries[i][1] for i in idx]
            if len({entries[i][0] for i in idx}) == 1 and len(idx) > 1 and _apart(members):
                # One vehicle's obstacles only: there is nothing across vehicles to decide, and its local
                # map holds them apart (its association merges what grew together).  Refitted as one,
                # the barn and the silo 12 m apart, seen by one search pass from the north, became one:
                # their shadows, both unseen, meet south of the gap.
                sysid = entries[idx[0]][0]
                for m in members:
                    shapes = [m.shape]
                    if polish:
                        shapes = self._refit([(sysid, m.id)], local_maps, True)
                        self.counters["group_refits"] += 1
                    results.extend((s, m.observed_by, m.updated, key, None) for s in shapes)
                new_groups[(key, polish)] = []
                continue
            updated = max(m.updated for m in members)
            observed = frozenset().union(*(m.observed_by for m in members))
            explained = None if polish else self._explained([(entries[i][0], entries[i][1]) for i in idx],
                                                             local_maps)
            if explained is not None:
                shapes = [explained]
            else:
                shapes = self._refit([(entries[i][0], entries[i][1].id) for i in idx], local_maps, polish)
                self.counters["group_refits"] += 1
            results.extend((s, observed, updated, key, None) for s in shapes)
            new_groups[(key, polish)] = []
        return self._assign_ids(results, new_groups, polish)

    def _explained(self, members: list[tuple[int, Any]], local_maps: Mapping[int, LocalMap]) -> FittedShape | None:
        """The best-observed member's shape when it explains every other member's returns, else None.

        Deciding "one obstacle" this way costs about 1.5 ms instead of a
        refit's 15-30: two vehicles that saw the same obstacle whole agree, up
        to the offset between their GPS biases.  That offset is estimated
        first (`_offset`: one translation per vehicle, up to
        ``explain_align_steps`` point-to-plane steps on
        ``explain_align_sample`` of its returns against the best member's
        curve, `CurveIndex`), and the shape returned is moved by the mean of
        the vehicles' offsets, so it sits at the average of their biases, as a refit of
        their aligned returns would (`_align`).  Where they saw different
        parts, or still disagree by more than ``explain_m``, the group is
        refitted from its returns.
        """
        best_sysid, best = max(members, key=lambda m: m[1].points)
        if len(members) == 1:
            return best.shape
        sg = best.shape.splinegon
        if sg is None:
            return None
        s = self.settings
        curve = CurveIndex(sg)
        views: dict[int, list[F64]] = {}
        for sysid, ob in members:
            if ob is not best:
                views.setdefault(sysid, []).append(
                    _spread(local_maps[sysid].tracks[ob.id].arrays()[0], s.explain_sample))
        shifts = [np.zeros(2)]  # the best member's vehicle
        for sysid in sorted(views):
            shift = np.zeros(2)
            if sysid != best_sysid:  # one vehicle's tracks share its bias: no offset between them
                # A whole view's centroid is off by the bias: a start within the gate of offsets past it.
                start = _centroid(best.shape) - np.mean([_centroid(ob.shape) for v, ob in members
                                                          if v == sysid], axis=0)
                shift = self._offset(curve, _spread(np.concatenate(views[sysid]), s.explain_align_sample), start)
                if shift is None:
                    return None
                shifts.append(shift)
            # Each member on its own: a small obstacle next to a big one must not hide in a pooled fraction.
            for pts in views[sysid]:
                if not len(pts) or np.mean(curve.residuals(pts + shift).distance(s.align_gate_m) <= s.explain_m) < s.explain_fraction:
                    return None
        off = -np.mean(shifts, axis=0)
        return best.shape if not off.any() else _translate(best.shape, off)

    def _offset(self, curve: CurveIndex, pts: F64, start: F64 | None = None) -> F64 | None:
        """The translation that puts one vehicle's returns ``pts`` on ``curve``: zero when none helps, None
        when it would exceed ``explain_max_shift_m`` (more likely a slide along the shape than a bias).

        The steps start from zero, or from ``start`` when the returns lie closer to the curve there:
        only returns within ``align_gate_m`` pull, and two vehicles' biases can differ by more (7.4 m
        between the benchmark's two views of the kidney: no return within the gate, no step)."""
        s = self.settings
        first = moved = curve.residuals(pts)
        shift = np.zeros(2)
        if start is not None and np.all(np.isfinite(start)) and np.hypot(*start) <= s.explain_max_shift_m:
            there = curve.residuals(pts + start)
            if there.spread(s.align_gate_m) < first.spread(s.align_gate_m):
                moved, shift = there, np.asarray(start, dtype=np.float64)
        for _ in range(s.explain_align_steps):  # offsets of 4-5 m take 3-4 steps
            step = moved.translation(s.align_gate_m, s.align_max_condition)
            if step is None:
                break
            shift = shift + step
            moved = curve.residuals(pts + shift)
            if np.hypot(*step) < 0.05:
                break
        if moved.spread(s.align_gate_m) > s.align_gain * first.spread(s.align_gate_m):  # kept only if it helps
            return np.zeros(2)
        if np.hypot(*shift) > s.explain_max_shift_m:
            return None
        return shift

    def _refit(self, members: list[tuple[int, int]], local_maps: Mapping[int, LocalMap],
               polish: bool = False) -> list[FittedShape]:
        arrays = [local_maps[sysid].tracks[oid].arrays() for sysid, oid in members]
        p = np.concatenate([a[0] for a in arrays])
        o = np.concatenate([a[2] for a in arrays])
        who = np.concatenate([np.full(len(a[0]), sysid) for (sysid, _), a in zip(members, arrays)])
        # Aligning costs several fits; it is part of the final polish, not of every live fusion.
        seen_by = [int(v) for v in np.unique(who)]
        shift = {v: np.zeros(2) for v in seen_by}
        if polish and len(seen_by) > 1 and self.settings.align_iterations > 0:
            p, o, shift = self._align(p, o, who)
        # Each vehicle's rays move with its returns (to the nearest cell: the grids' lattice).
        free = tuple(local_maps[v].free.shifted(shift[v]) for v in seen_by)
        pieces = fit_pieces(p, o, self.settings.fit, polish=polish, free=free)
        return [f for f in pieces if len(f.points) >= self.settings.min_points] or pieces[:1]

    def _align(self, p: F64, o: F64, who: NDArray[np.int64]) -> tuple[F64, F64, dict[int, F64]]:
        """Shift each vehicle's returns onto the others' (one translation per vehicle): the shifted
        returns and sensor origins, and each vehicle's shift (zeros when the alignment is not kept).

        Every position message of a vehicle carries the same slowly wandering
        GPS bias, so each vehicle's returns are displaced as a whole, and the
        union of two vehicles' views of one obstacle is a blurred double
        outline.  The relative displacement *is* observable where the views
        overlap: fit the union, move each vehicle's returns by the least-
        squares translation that puts them on the curve (point-to-plane
        steps, `gcs.mapping.registration`), refit, repeat.  The mean of the
        translations is removed: the common part of the biases stays
        unobservable, so the fused shape sits at the average of the vehicles'
        biases (sigma / sqrt(k) off for k vehicles) rather than at any one's.
        """
        s = self.settings
        ids = np.unique(who)
        shift = {int(v): np.zeros(2) for v in ids}
        base: float | None = None
        for _ in range(s.align_iterations + 1):
            q = p + np.array([shift[int(v)] for v in who])
            pieces = fit_pieces(q, o, s.fit)
            if not pieces or pieces[0].splinegon is None:
                break
            curve = CurveIndex(pieces[0].splinegon)
            if base is None:  # how well the unaligned views agree: what the alignment must beat
                base = curve.residuals(q).spread(s.align_gate_m)
            step = {}
            for v in ids:
                got = curve.residuals(_spread(q[who == v], s.explain_sample)).translation(
                    s.align_gate_m, s.align_max_condition)
                step[int(v)] = np.zeros(2) if got is None else got
            mean = np.mean([step[int(v)] for v in ids], axis=0)
            moved = 0.0
            for v in ids:
                delta = step[int(v)] - mean
                shift[int(v)] = shift[int(v)] + delta
                moved = max(moved, float(np.hypot(*delta)))
            if moved < 0.05:
                break
        # Kept only when the views agree better for it: on a thin wall a view can latch onto the
        # wrong face, and a shift that makes the union fit worse is no alignment.
        q = p + np.array([shift[int(v)] for v in who])
        pieces = fit_pieces(q, o, s.fit)
        none = {int(v): np.zeros(2) for v in ids}
        if base is None or not pieces or pieces[0].splinegon is None:
            return p, o, none
        if CurveIndex(pieces[0].splinegon).residuals(q).spread(s.align_gate_m) > s.align_gain * base:
            return p, o, none
        off = np.array([shift[int(v)] for v in who])
        return p + off, o + off, shift

    def _assign_ids(self, results: list[tuple[FittedShape, frozenset[int], float, tuple[Member, ...], int | None]],
                    new_groups: dict[tuple[tuple[Member, ...], bool], list[GlobalObstacle]],
                    polish: bool) -> list[int]:
        old = dict(self.obstacles)
        taken: set[int] = set()
        out: dict[int, GlobalObstacle] = {}
        changed: list[int] = []
        ids: list[int | None] = [None] * len(results)
        # Unchanged results keep their ids outright (the cache holds the last fusion's groups only).
        for i, (*_, kept) in enumerate(results):
            if kept is not None and kept in old and kept not in taken:
                ids[i] = kept
                taken.add(kept)
        # Changed ones inherit old ids by overlap, largest overlaps first (a wall that split into the
        # wall and a stub keeps its id on the wall, whichever piece is listed first).
        pairs = []
        free_old = [g for g in old.values() if g.id not in taken]
        for i, (shape, *_rest) in enumerate(results):
            if ids[i] is not None:
                continue
            for g in free_old:
                area = _overlap(g.shape.polygon, shape.polygon)
                if area > 0:
                    pairs.append((area, i, g.id))
        for area, i, gid in sorted(pairs, key=lambda p: (-p[0], p[1], p[2])):
            if ids[i] is None and gid not in taken and area > 0:
                ids[i] = gid
                taken.add(gid)
        for i, (shape, observed, updated, key, kept) in enumerate(results):
            gid = ids[i]
            if gid is None:
                gid = self._take_id()
            g = GlobalObstacle(gid, shape, observed, updated, key)
            out[gid] = g
            if kept is None:  # fresh: new or refitted
                changed.append(gid)
                new_groups[(key, polish)].append(g)
        changed.extend(gid for gid in old if gid not in out)
        self.obstacles = out
        self._groups = new_groups
        return sorted(set(changed))

    def _take_id(self) -> int:
        gid = self._next_id
        self._next_id += 1
        return gid

    def to_geojson(self, to_lonlat: Callable[[F64], F64]) -> dict[str, Any]:
        """The map file of DESIGN.md: one Polygon feature per obstacle, lon/lat."""
        features = []
        obstacles = self.obstacles  # one fusion's: a fusion on another thread replaces the dict, never edits it
        for gid in sorted(obstacles):
            g = obstacles[gid]
            props = {"id": gid, "observed_by": sorted(g.observed_by), "updated": round(g.updated, 3),
                     "kind": g.shape.kind}
            if g.shape.splinegon is not None:
                features.append(g.shape.splinegon.to_feature(to_lonlat, **props))
            else:
                poly = shapely.geometry.polygon.orient(g.shape.polygon, 1.0)  # RFC 7946: exterior CCW
                ring = to_lonlat(np.asarray(poly.exterior.coords))
                features.append({"type": "Feature",
                                 "geometry": {"type": "Polygon", "coordinates": [ring.tolist()]},
                                 "properties": {**props, "vertices": len(g.shape.vertices), "arcs": [],
                                                "area_m2": round(g.shape.polygon.area, 3)}})
        return {"type": "FeatureCollection", "features": features}


def _apart(members: list[Any], share: float = 0.25, overlap: float = 0.3) -> bool:
    """Whether one vehicle's obstacles in a group are several: each has at least ``share`` of the
    largest one's returns (a sliver next to a big obstacle is a fragment its association missed),
    and no two overlap by more than ``overlap`` of the smaller (two tracks of one obstacle)."""
    most = max(m.points for m in members)
    if any(m.points < share * most for m in members):
        return False
    for i, a in enumerate(members):
        for b in members[i + 1:]:
            if _overlap(a.shape.polygon, b.shape.polygon) > overlap * min(a.shape.polygon.area, b.shape.polygon.area):
                return False
    return True


def _centroid(shape: FittedShape) -> F64:
    c = shape.polygon.centroid
    return np.array([c.x, c.y])


def _spread(points: F64, n: int) -> F64:
    """At most ``n`` of ``points``, every k-th of the array (a track's returns are in arrival order)."""
    if len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).astype(np.int64)]


def _translate(shape: FittedShape, off: F64) -> FittedShape:
    sg = shape.splinegon
    moved = None if sg is None else sg.translated(off)
    return replace(shape, splinegon=moved, vertices=shape.vertices + off,
                   polygon=shapely.affinity.translate(shape.polygon, float(off[0]), float(off[1])))
