"""The global map: local maps of all vehicles fused where they meet (a pure module).

Local obstacles whose shapes come within the association link distance
are one *group*, across vehicles.  A group of one is taken as it is (unless
it borders an enclosed region, below), and so are the members of a group
of one vehicle's obstacles (its local map
holds them apart; `_apart` has the exceptions); a group of several
vehicles' obstacles whose members agree (the best-observed member's curve
explains the others' returns once each vehicle's GPS-bias offset is
estimated) is that member's shape, moved to the mean of the vehicles'
offsets (a vehicle whose offset is not observable counts as zero);
otherwise it is refitted from the union of its members' returns, each
vehicle's moved by the offset estimated for it, and the outline of that
union decides whether it is one obstacle or several (its pieces).
Obstacles that border one unexplored region the vehicles' rays enclose
(`gcs.mapping.holes`: the inside of an obstacle that lanes saw in
fragments) are one group too, and its refit fills the region; a group
bordering a region is refitted in every fusion that does not find it
cached, live ones too (no member's own fit holds the region).  A group
whose members, their versions and the regions it fills (`Hole.key`: the
region's cells) are the same as at the last fusion keeps its result, so
only what changed is refitted: the regions are in the key because another
vehicle's rays can close one round a group none of whose members changed.
Each obstacle's `GlobalObstacle.fitted_from` names the local obstacles
whose returns its ``shape.points`` index.  Global ids stay with the
obstacle they named: a new result takes the id of the previous obstacle it
overlaps most.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np
import shapely
import shapely.affinity
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from gcs.mapping.fit import FittedShape, fit_pieces, thin_evenly
from gcs.mapping.free_space import counts_at
from gcs.mapping.holes import Hole, enclosed_holes
from gcs.mapping.local_map import LocalMap, MapSettings
from gcs.mapping.registration import Curve, CurveIndex, Residuals

__all__ = ["GlobalObstacle", "GlobalMap"]

F64 = NDArray[np.float64]
Member = tuple[int, int, int]  # sysid, local obstacle id, version
# A group's cache key: its members, the enclosed regions it fills (`Hole.key`), and whether polished.
GroupKey = tuple[tuple[Member, ...], tuple[Hashable, ...], bool]
Source = tuple[int, int]  # sysid, local obstacle id


@dataclass(frozen=True, eq=False)
class GlobalObstacle:
    """One obstacle of the global map: ``members`` the local obstacles of its group (several
    obstacles may share one group), ``fitted_from`` the local obstacles whose returns, joined in this
    order, ``shape.points`` indexed when it was fitted (each vehicle's as it sent them: the fusion may
    have moved them by its GPS-bias offset for the fit).  Kept from the cache, the shape was fitted
    earlier: returns since added to a source before the last shift the others' indices."""

    id: int
    shape: FittedShape
    observed_by: frozenset[int]
    updated: float
    members: tuple[Member, ...]
    fitted_from: tuple[Source, ...] = ()


class _Fused(NamedTuple):
    shape: FittedShape
    observed_by: frozenset[int]
    updated: float
    key: GroupKey
    kept: int | None  # its id, when unchanged since the last fusion
    fitted_from: tuple[Source, ...]


class _Decision(NamedTuple):
    shape: FittedShape | None  # the group's shape, or None: refit it
    moves: dict[int, F64]  # per vehicle, the offset to move its returns by for a refit
    best: Source | None  # whose fit ``shape`` is


def _overlap(a: shapely.Geometry, b: shapely.Geometry) -> float:
    """Area of a & b; a polygon GEOS finds a topology fault in (a sliver at 0.05 m) is repaired first."""
    try:
        return float(a.intersection(b).area) if a.intersects(b) else 0.0
    except shapely.errors.GEOSException:
        return float(shapely.make_valid(a).intersection(shapely.make_valid(b)).area)


class GlobalMap:
    """The fused map: ``obstacles`` by global id, replaced whole by each `fuse` (a reader on another
    thread keeps the dict it took); ``counters`` the fusions run and the groups refitted in them."""

    def __init__(self, settings: MapSettings = MapSettings()) -> None:
        self.settings = settings
        self.obstacles: dict[int, GlobalObstacle] = {}
        # cache: the last fusion's groups, by what their fits depend on -> what each fitted to
        self._groups: dict[GroupKey, list[GlobalObstacle]] = {}
        self._next_id = 1
        self._hole_memo: dict[Any, Any] = {}  # `enclosed_holes`'s, from the last fusion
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
        holes = self._enclosed(entries, polys, local_maps) if self.settings.holes is not None else []
        holes_of: dict[int, list[Hole]] = {}  # entry -> the enclosed regions it borders
        for hole in holes:  # the obstacles that border one region are one group
            for m in hole.members:
                holes_of.setdefault(m, []).append(hole)
            left = np.concatenate([left, np.full(len(hole.members) - 1, hole.members[0])])
            right = np.concatenate([right, np.array(hole.members[1:], dtype=left.dtype)])
        ncomp, comp = connected_components(coo_matrix((np.ones(len(left)), (left, right)), shape=(n, n)),
                                           directed=False)
        groups: dict[tuple[Member, ...], list[int]] = {}
        for k in range(ncomp):
            idx = np.flatnonzero(comp == k).tolist()
            key = tuple(sorted((entries[i][0], entries[i][1].id, entries[i][1].version) for i in idx))
            groups[key] = idx
        new_groups: dict[GroupKey, list[GlobalObstacle]] = {}
        # Per group, in order, what it fused to.  The groups to decide are filled in after, all decided at once.
        results: list[list[_Fused]] = []
        # groups to decide: their slot in results, cache key, members, and the enclosed regions these border
        todo: list[tuple[int, GroupKey, list[tuple[int, Any]], list[Hole]]] = []
        for key, idx in groups.items():
            results.append([])
            around = list({id(h): h for i in idx for h in holes_of.get(i, [])}.values())
            # A group's fit depends on the regions it fills as much as on its members' returns: the rays
            # of a vehicle that is not in the group can close one round it (a fourth vehicle's lane past
            # three vehicles' views of a disc: IoU 0.70 kept from the cache where a refit gave 0.93).
            regions = tuple(sorted(h.key for h in around))
            # A polished fit also serves later unpolished fusions of the same returns.
            ck = (key, regions, True) if (key, regions, True) in self._groups else (key, regions, False)
            cached = self._groups.get(ck) if ck[2] or not polish else None
            if cached is not None:
                new_groups[ck] = cached
                results[-1].extend(_Fused(g.shape, g.observed_by, g.updated, ck, g.id, g.fitted_from) for g in cached)
                continue
            ck = (key, regions, polish)
            new_groups[ck] = []
            members = [entries[i][1] for i in idx]
            joined = any(len(set(h.members) & set(idx)) > 1 for h in around)  # a region two of them border
            if len({entries[i][0] for i in idx}) == 1 and len(idx) > 1 and not joined and _apart(members):
                # One vehicle's obstacles only: there is nothing across vehicles to decide, and its local
                # map holds them apart (its association merges what grew together).  Refitted as one,
                # the barn and the silo 12 m apart, seen by one search pass from the north, became one:
                # their shadows, both unseen, meet south of the gap.  One that borders a region on its
                # own is refitted alone, to fill it.
                sysid = entries[idx[0]][0]
                for i, m in zip(idx, members, strict=True):
                    shapes = [m.shape]
                    if polish or i in holes_of:
                        shapes = self._refit([(sysid, m.id)], local_maps, polish, fill=holes_of.get(i, []))
                        self.counters["group_refits"] += 1
                    results[-1].extend(_Fused(s, m.observed_by, m.updated, ck, None, ((sysid, m.id),))
                                       for s in shapes)
                continue
            todo.append((len(results) - 1, ck, [(entries[i][0], entries[i][1]) for i in idx], around))
        decisions = self._explained([m for _, _, m, _ in todo], local_maps)
        for (slot, ck, members, around), decided in zip(todo, decisions, strict=True):
            updated = max(ob.updated for _, ob in members)
            observed = frozenset().union(*(ob.observed_by for _, ob in members))
            # Refitted: every group when polishing (`_refit` chooses the views' offsets), one the decision
            # did not explain, and one bordering a region (no member's fit holds it: `HoleSettings.filled`).
            if not (polish or around) and decided.shape is not None and decided.best is not None:
                shapes, sources = [decided.shape], (decided.best,)
            else:
                sources = tuple((sysid, ob.id) for sysid, ob in members)
                shapes = self._refit(list(sources), local_maps, polish, decided.moves, around)
                self.counters["group_refits"] += 1
            results[slot].extend(_Fused(s, observed, updated, ck, None, sources) for s in shapes)
        return self._assign_ids([r for group in results for r in group], new_groups)

    def _enclosed(self, entries: list[tuple[int, Any]], polys: NDArray[np.object_],
                  local_maps: Mapping[int, LocalMap]) -> list[Hole]:
        """The unexplored regions the vehicles' rays enclose that the obstacles ``entries`` border,
        except those already inside their fits (`gcs.mapping.holes`); unchanged rasters are reused
        from the last fusion."""
        assert self.settings.holes is not None
        arrays = [local_maps[sysid].tracks[ob.id].arrays() for sysid, ob in entries]
        memo: dict[Any, Any] = {}
        found = enclosed_holes([a[0] for a in arrays], [a[2] for a in arrays],
                               [lm.free for _, lm in sorted(local_maps.items())], self.settings.holes,
                               shapes=list(polys), keys=[_returns_key(local_maps[sysid], sysid, ob)
                                                         for sysid, ob in entries],
                               memo=(self._hole_memo, memo))
        self._hole_memo = memo
        return found

    def _explained(self, groups: list[list[tuple[int, Any]]],
                   local_maps: Mapping[int, LocalMap]) -> list[_Decision]:
        """Per group (its members, (sysid, local obstacle)): the best-observed member's shape when it
        explains every other member's returns, else None; and how far to move each vehicle's returns
        for a refit of the group, explained or not (empty: nothing estimated, do not move).

        Deciding "one obstacle" this way costs a fraction of a refit (about
        10 ms): two vehicles that saw the same obstacle whole agree, up to the
        offset between their GPS biases.  That offset is estimated first
        (`_offsets`: one translation per vehicle, up to
        ``explain_align_steps`` point-to-plane steps on
        ``explain_align_sample`` of its returns against the best member's
        curve, `CurveIndex`), and the shape returned is moved by the mean of
        the vehicles' offsets, so it sits at the average of their biases, as a refit of
        their aligned returns would (`_align`).  Where they saw different
        parts, or still disagree by more than ``explain_m``, the group is
        refitted from its returns, each vehicle's moved by the same offsets
        (without them the refit of two views 7 m apart was the blur between
        them).  Every group is decided in the same numpy passes, all the best
        members' curves in one tree (one group at a time was 61-71 ms for the
        benchmark's 50, this 53 when it came in, session 8; most of what is
        left is the tree's search per return; docs/mapping.md, "Speed", has
        the latest figure).
        """
        s = self.settings
        out = [_Decision(None, {}, None)] * len(groups)
        curves: list[Any] = []
        # per alignment unit (a group, and a vehicle other than its best member's): returns, start, curve
        unit_pts: list[F64] = []
        unit_start: list[F64] = []
        unit_curve: list[int] = []
        # per member checked: returns, curve, alignment unit (-1: the best member's vehicle, no offset)
        check_pts: list[F64] = []
        check_curve: list[int] = []
        check_unit: list[int] = []
        # group, best, its vehicles (the best member's first), its units (one per vehicle after the first), its checks
        decided: list[tuple[int, FittedShape, Source, list[int], list[int], list[int]]] = []
        for gi, members in enumerate(groups):
            best_sysid, best = max(members, key=lambda m: m[1].points)
            if len(members) == 1:
                out[gi] = _Decision(best.shape, {}, (best_sysid, best.id))
                continue
            ci = len(curves)
            curves.append(_curve(best.shape))
            views: dict[int, list[F64]] = {}
            for sysid, ob in members:
                if ob is not best:
                    views.setdefault(sysid, []).append(
                        thin_evenly(local_maps[sysid].tracks[ob.id].arrays()[0], s.explain_sample))
            vehicles, units, checks = [best_sysid], [], []
            for sysid in sorted(views):
                u = -1
                if sysid != best_sysid:  # one vehicle's tracks share its bias: no offset between them
                    u = len(unit_pts)
                    vehicles.append(sysid)
                    units.append(u)
                    # A whole view's centroid is off by the bias: a start within the gate of offsets past it.
                    unit_start.append(_centroid(best.shape) - np.mean(
                        [_centroid(ob.shape) for v, ob in members if v == sysid], axis=0))
                    unit_pts.append(thin_evenly(np.concatenate(views[sysid]), s.explain_align_sample))
                    unit_curve.append(ci)
                # Each member on its own: a small obstacle next to a big one must not hide in a pooled fraction.
                for pts in views[sysid]:
                    checks.append(len(check_pts))
                    check_pts.append(pts)
                    check_curve.append(ci)
                    check_unit.append(u)
            decided.append((gi, best.shape, (best_sysid, best.id), vehicles, units, checks))
        if not decided:
            return out
        index = CurveIndex(curves)
        shift, shift_ok = self._offsets(index, unit_pts, np.array(unit_curve, dtype=np.int64),
                                        np.array(unit_start).reshape(-1, 2))
        cu = np.array(check_unit, dtype=np.int64)
        sizes = np.array([len(p) for p in check_pts])
        member = np.repeat(np.arange(len(check_pts)), sizes)
        moved = np.concatenate(check_pts) + np.vstack([shift, np.zeros(2)])[cu][member]  # unit -1: the zero row
        near = index.residuals(moved, np.array(check_curve, dtype=np.int64)[member]).distance(s.align_gate_m) <= s.explain_m
        fraction = np.bincount(member, weights=near, minlength=len(check_pts)) / np.maximum(sizes, 1)
        check_ok = (sizes > 0) & (fraction >= s.explain_fraction)
        for gi, shape, source, vehicles, units, checks in decided:
            if not shift_ok[units].all():  # an offset past what a bias can be: no alignment either
                continue
            shifts = [np.zeros(2), *shift[units]]  # the best member's vehicle counts as zero
            off = -np.mean(shifts, axis=0)
            moves = {v: sh + off for v, sh in zip(vehicles, shifts, strict=True)}
            if check_ok[checks].all():
                out[gi] = _Decision(shape if not off.any() else _translate(shape, off), moves, source)
            else:
                out[gi] = _Decision(None, moves, None)
        return out

    def _offsets(self, index: CurveIndex, views: list[F64], curve: NDArray[np.int64],
                 start: F64) -> tuple[F64, NDArray[np.bool_]]:
        """The translation that puts each vehicle's returns ``views[u]`` on ``index``'s curve
        ``curve[u]``: zero where none helps, and whether it is within ``explain_max_shift_m`` (beyond,
        more likely a slide along the shape than a bias).

        The steps start from zero, or from ``start[u]`` when the returns lie closer to the curve there:
        only returns within ``align_gate_m`` pull, and two vehicles' biases can differ by more (7.4 m
        between the benchmark's two views of the kidney: no return within the gate, no step)."""
        s = self.settings
        n = len(views)
        if n == 0:
            return np.zeros((0, 2)), np.ones(0, dtype=bool)
        unit = np.repeat(np.arange(n), [len(v) for v in views])
        pts = np.concatenate(views)
        which = curve[unit]
        first = index.residuals(pts, which)
        base = first.spreads(s.align_gate_m, unit, n)
        usable = np.isfinite(start).all(axis=1)
        usable[usable] = np.hypot(start[usable, 0], start[usable, 1]) <= s.explain_max_shift_m
        shift = np.where(usable[:, None], start, 0.0)
        there = index.residuals(pts + shift[unit], which)
        take = usable & (there.spreads(s.align_gate_m, unit, n) < base)
        shift[~take] = 0.0
        t = take[unit]
        moved = first.updated(t, Residuals(there.signed[t], there.dist[t], there.normal[t]))
        going = np.ones(n, dtype=bool)
        for _ in range(s.explain_align_steps):  # offsets of 4-5 m take 3-4 steps
            step, ok = moved.translations(s.align_gate_m, s.align_max_condition, unit, n)
            going &= ok
            if not going.any():
                break
            shift[going] += step[going]
            sel = going[unit]
            moved = moved.updated(sel, index.residuals(pts[sel] + shift[unit[sel]], which[sel]))
            going &= np.hypot(step[:, 0], step[:, 1]) >= 0.05
        shift[moved.spreads(s.align_gate_m, unit, n) > s.align_gain * base] = 0.0  # kept only if it helps
        return shift, np.hypot(shift[:, 0], shift[:, 1]) <= s.explain_max_shift_m

    def _refit(self, members: list[tuple[int, int]], local_maps: Mapping[int, LocalMap],
               polish: bool = False, moves: Mapping[int, F64] | None = None,
               fill: Sequence[Hole] = ()) -> list[FittedShape]:
        """The group's pieces, fitted from its members' returns, each vehicle's moved by ``moves``
        (its GPS-bias offset, from `_explained`) or, with ``polish``, by `_align`'s where the
        vehicles' rays contradict those less (`_contradicted`).

        Either estimate fails somewhere.  `_align` fits the union of the views,
        and found no alignment worth keeping for the copse, half of it seen by
        two search passes, whose union fitted only as a plain polygon: it lost
        0.10-0.17 IoU to the live map in three of eight recorded demo flights,
        unaligned.  The decision registers a view onto one member's curve, fill and all,
        and two unbiased halves of a disc came out 2.4 m apart (IoU 0.94
        where the union's alignment gives 0.998).  A wrong offset puts one
        vehicle's returns where another's rays went through."""
        arrays = [local_maps[sysid].tracks[oid].arrays() for sysid, oid in members]
        p = np.concatenate([a[0] for a in arrays])
        o = np.concatenate([a[2] for a in arrays])
        who = np.concatenate([np.full(len(a[0]), sysid) for (sysid, _), a in zip(members, arrays)])
        # Aligning costs several fits; it is part of the final polish, not of every live fusion.
        seen_by = [int(v) for v in np.unique(who)]
        shift = {v: np.zeros(2) for v in seen_by}
        if moves:
            shift.update((v, np.asarray(moves[v], dtype=np.float64)) for v in seen_by if v in moves)
        if polish and len(seen_by) > 1 and self.settings.align_iterations > 0:
            # Two estimates of the offsets: the decision's, from the best member's curve, and
            # `_align`'s, from the union's fit.  The one the vehicles' rays contradict least is kept.
            aligned = self._align(p, o, who)
            if not moves or _contradicted(p, who, local_maps, aligned) < _contradicted(p, who, local_maps, shift):
                shift = aligned
        if any(d.any() for d in shift.values()):
            off = np.array([shift[int(v)] for v in who])
            p, o = p + off, o + off
        # Each vehicle's rays move with its returns (to the nearest cell: the grids' lattice).
        free = tuple(local_maps[v].free.shifted(shift[v]) for v in seen_by)
        pieces = fit_pieces(p, o, self.settings.fit, polish=polish, free=free, fill=fill)
        return [f for f in pieces if len(f.points) >= self.settings.min_points] or pieces[:1]

    def _align(self, p: F64, o: F64, who: NDArray[np.int64]) -> dict[int, F64]:
        """The shift of each vehicle's returns ``p`` (seen from ``o``) onto the others' (one
        translation per vehicle; zeros when the alignment is not kept).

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
            if not pieces:
                break
            curve = CurveIndex(_curve(pieces[0]))
            if base is None:  # how well the unaligned views agree: what the alignment must beat
                base = curve.residuals(q).spread(s.align_gate_m)
            step = {}
            for v in ids:
                got = curve.residuals(thin_evenly(q[who == v], s.explain_sample)).translation(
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
        if base is None or not pieces:
            return none
        if CurveIndex(_curve(pieces[0])).residuals(q).spread(s.align_gate_m) > s.align_gain * base:
            return none
        return shift

    def _assign_ids(self, results: list[_Fused], new_groups: dict[GroupKey, list[GlobalObstacle]]) -> list[int]:
        old = dict(self.obstacles)
        taken: set[int] = set()
        out: dict[int, GlobalObstacle] = {}
        changed: list[int] = []
        ids: list[int | None] = [None] * len(results)
        # Unchanged results keep their ids outright (the cache holds the last fusion's groups only).
        for i, r in enumerate(results):
            if r.kept is not None and r.kept in old and r.kept not in taken:
                ids[i] = r.kept
                taken.add(r.kept)
        # Changed ones inherit old ids by overlap, largest overlaps first (a wall that split into the
        # wall and a stub keeps its id on the wall, whichever piece is listed first).
        pairs = []
        free_old = [g for g in old.values() if g.id not in taken]
        for i, r in enumerate(results):
            if ids[i] is not None:
                continue
            for g in free_old:
                area = _overlap(g.shape.polygon, r.shape.polygon)
                if area > 0:
                    pairs.append((area, i, g.id))
        for area, i, gid in sorted(pairs, key=lambda p: (-p[0], p[1], p[2])):
            if ids[i] is None and gid not in taken and area > 0:
                ids[i] = gid
                taken.add(gid)
        for i, r in enumerate(results):
            gid = ids[i]
            if gid is None:
                gid = self._take_id()
            g = GlobalObstacle(gid, r.shape, r.observed_by, r.updated, r.key[0], r.fitted_from)
            out[gid] = g
            if r.kept is None:  # fresh: new or refitted
                changed.append(gid)
                new_groups[r.key].append(g)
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
                ring = to_lonlat(np.asarray(poly.exterior.coords)).tolist()
                if not shapely.LinearRing(ring).is_ccw:  # a mirroring projection, as `to_feature` checks
                    ring = ring[::-1]
                # The map format's arcs all the same: each edge a straight segment (no radius).
                arcs = [{"start": a, "end": b, "radius_m": None, "ccw": False} for a, b in itertools.pairwise(ring)]
                features.append({"type": "Feature",
                                 "geometry": {"type": "Polygon", "coordinates": [ring]},
                                 "properties": {**props, "vertices": len(g.shape.vertices), "arcs": arcs,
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


def _returns_key(lm: LocalMap, sysid: int, ob: Any) -> tuple[int, ...]:
    """What names an obstacle's returns now and its fit: the fit's version does not move between refits,
    while returns arrive (the track's version) and the oldest are trimmed (its length)."""
    track = lm.tracks[ob.id]
    return sysid, ob.id, ob.version, track.version, track.total, len(track)


def _contradicted(p: F64, who: NDArray[np.int64], local_maps: Mapping[int, LocalMap],
                  shift: Mapping[int, F64]) -> float:
    """The fraction of the returns ``p`` (of vehicles ``who``), each vehicle's moved by its ``shift``,
    that lie in a cell another of them sent a ray through (its rays moved alike, to the nearest
    cell).  Any ray sample counts: a stricter score (four samples at least) was measured too, and
    picked the worse offsets for three obstacles of two of the eight demo replays."""
    vehicles = np.unique(who).tolist()
    bad = 0
    for v in vehicles:
        others = [local_maps[w].free.shifted(shift[w]) for w in vehicles if w != v]
        bad += int(np.count_nonzero(counts_at(others, p[who == v] + shift[v])))
    return bad / max(len(p), 1)


def _curve(shape: FittedShape) -> Curve:
    """The fitted boundary: its splinegon, or the plain polygon the guards fell back to."""
    return shape.splinegon if shape.splinegon is not None else shape.polygon


def _centroid(shape: FittedShape) -> F64:
    c = shape.polygon.centroid
    return np.array([c.x, c.y])


def _translate(shape: FittedShape, off: F64) -> FittedShape:
    sg = shape.splinegon
    moved = None if sg is None else sg.translated(off)
    return replace(shape, splinegon=moved, vertices=shape.vertices + off,
                   polygon=shapely.affinity.translate(shape.polygon, float(off[0]), float(off[1])))
