"""One vehicle's map: its returns grouped into obstacles, each fitted as a splinegon (a pure module).

Returns are added as they arrive (`add`, cheap: association only); the
obstacles they touched are marked dirty and refitted when the vehicle
reaches a waypoint (`update`, DESIGN.md data flow), so an update costs a
refit of what changed and nothing else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from gcs.mapping.association import AssociationSettings, CellTable, associate
from gcs.mapping.fit import FitSettings, FittedShape, fit_pieces
from gcs.mapping.free_space import FreeSpace
from gcs.mapping.holes import HoleSettings

__all__ = ["MapSettings", "ObstacleTrack", "MappedObstacle", "LocalMap"]

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class MapSettings:
    """``min_points`` returns before an obstacle is fitted and reported (single stray returns are not
    obstacles); ``max_points`` per obstacle, oldest dropped first beyond it (bounded memory);
    an obstacle is refitted at a waypoint once it has ``refit_growth`` (fraction) more returns than
    at its last fit, and at least ``refit_min_new``: a refit over a handful of new returns moves
    nothing, and skipping it keeps the per-waypoint update cheap (a fit costs tens of times the
    association of a scan: docs/benchmarks.md).
    In global fusion, a group of local obstacles is taken as the best-observed member's shape, with
    no refit, when ``explain_fraction`` of every other member's returns lie within ``explain_m`` of
    it (``explain_sample`` returns checked per member) once that vehicle's offset (GPS bias against
    the best member's) is estimated in up to ``explain_align_steps`` Gauss-Newton steps on
    ``explain_align_sample`` of its returns (a translation is two numbers); an offset
    over ``explain_max_shift_m`` is taken for another obstacle, not a bias, and the group refitted.  Tracks that stay under ``min_points`` for
    ``stray_after_s`` of vehicle time are dropped (stray returns must not pile up over a long run).
    A group refitted live from several vehicles' returns is moved by those offsets first; the final
    polish also aligns the views from the union's fit (``align_iterations`` rounds of
    one translation per vehicle, from the returns within ``align_gate_m`` of the fitted curve; a
    vehicle whose view fixes a shift in one direction only (normal equations' condition number above
    ``align_max_condition``) is not moved), and the alignment is kept only when it brings the median
    distance of the returns to the fused curve below ``align_gain`` times its unaligned value; of
    the two sets of offsets it keeps the one the vehicles' rays contradict less (``align_iterations``
    0: the decision's)."""

    association: AssociationSettings = field(default_factory=AssociationSettings)
    fit: FitSettings = field(default_factory=FitSettings)
    min_points: int = 40
    max_points: int = 20_000
    refit_growth: float = 0.15
    refit_min_new: int = 40
    stray_after_s: float = 60.0
    align_iterations: int = 3
    align_gate_m: float = 3.0
    align_max_condition: float = 30.0
    align_gain: float = 0.9
    explain_m: float = 1.5
    explain_fraction: float = 0.9
    # 200 and 100 (session 11; were 400 and 150): the cold fusion of 50 obstacles 136 -> 118 ms (median
    # of 12, alternated), and 16 demo replays' final maps 0.9055 -> 0.9054 mean IoU, the bundled worlds'
    # orbit maps within 0.001 but concave with bias, +0.007 (docs/mapping.md, "Speed").
    explain_sample: int = 200
    explain_align_steps: int = 4
    explain_align_sample: int = 100
    # Two vehicles' biases of 2.5 m per axis differ by more than 10 m about one time in fifty; a
    # larger "offset" is more likely the fit sliding along a shape than a bias: refitted instead.
    # (Two like obstacles within the link distance are one group either way, and a refit's outline
    # closing (close_m 4 m) bridges gaps up to 8 m: it merges them too.)
    explain_max_shift_m: float = 10.0
    # The global map fills the unexplored regions that the vehicles' rays enclose (`gcs.mapping.holes`);
    # None: it does not.
    holes: HoleSettings | None = field(default_factory=HoleSettings)


@dataclass(frozen=True, eq=False)
class MappedObstacle:
    """An obstacle as reported: ``shape`` its fit, ``observed_by`` sysids, ``updated`` time s,
    ``version`` bumps with every refit."""

    id: int
    shape: FittedShape
    points: int
    observed_by: frozenset[int]
    updated: float
    version: int


class ObstacleTrack:
    """The returns of one obstacle (points, covariances, sensor origins) and its fit (one vehicle's: a
    local map holds one vehicle's returns, so who saw them is the map's sysid, not a column)."""

    def __init__(self, oid: int) -> None:
        self.id = oid
        self._chunks: list[tuple[F64, F64, F64]] = []
        self._cache: tuple[F64, F64, F64] | None = None
        self.version = 0  # bumps when returns are added
        self.total = 0  # returns ever added (trimming drops old ones, this keeps counting)
        self.first_seen = math.inf
        self.fitted_version = -1
        self.fit: list[FittedShape] = []
        self.updated = 0.0

    def add(self, points: F64, cov: F64, origins: F64, t: float) -> None:
        if len(points):
            self._chunks.append((points, cov, origins))
            self._cache = None
            self.version += 1
            self.total += len(points)
            self.updated = max(self.updated, t)
            self.first_seen = min(self.first_seen, t)

    def arrays(self) -> tuple[F64, F64, F64]:
        if self._cache is None:
            if not self._chunks:
                self._cache = (np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros((0, 2)))
            else:
                self._cache = tuple(np.concatenate(c) for c in zip(*self._chunks))  # type: ignore[assignment]
                self._chunks = [self._cache]  # type: ignore[list-item]
        return self._cache  # type: ignore[return-value]

    def trim(self, max_points: int) -> None:
        p, c, o = self.arrays()
        if len(p) > max_points:
            self._cache = (p[-max_points:], c[-max_points:], o[-max_points:])
            self._chunks = [self._cache]

    def __len__(self) -> int:
        return sum(len(c[0]) for c in self._chunks)



class LocalMap:
    """The obstacles seen by one vehicle (or, for the global map's use, by any set of vehicles)."""

    def __init__(self, sysid: int, settings: MapSettings = MapSettings()) -> None:
        self.sysid = sysid
        self.settings = settings
        self.cells = CellTable(settings.association.cell_m)
        self.tracks: dict[int, ObstacleTrack] = {}
        self._next_id = 1
        self.dirty: set[int] = set()
        self._fitted_size: dict[int, int] = {}
        self.counters = {"returns": 0, "rejected": 0, "merges": 0, "splits": 0, "refits": 0, "fit_errors": 0,
                         "strays_dropped": 0}
        # Every ray this vehicle sent, hits stopped margin_m short as the outline stops them.
        self.free = FreeSpace(settings.fit.outline.cell_m)

    # -- returns --------------------------------------------------------------

    def add(self, points: F64, cov: F64, origins: F64, t: float) -> set[int]:
        """Associate a batch of hit returns (n, 2) with covariances (n, 2, 2) and sensor origins (n, 2)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        cov = np.asarray(cov, dtype=np.float64).reshape(-1, 2, 2)
        org = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
        if not (len(cov) == len(org) == len(pts)):
            raise ValueError(f"LocalMap.add: {len(pts)} points, {len(cov)} covariances, {len(org)} origins")
        # The estimation layer rejects bad values before they become points; this is the last line:
        # a NaN in the cell table would poison every later gate test.
        det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] * cov[:, 1, 0]
        good = (np.isfinite(pts).all(axis=1) & np.isfinite(org).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
                & (cov[:, 0, 0] > 0) & (cov[:, 1, 1] > 0) & (det > 0)
                & np.isclose(cov[:, 0, 1], cov[:, 1, 0], rtol=1e-6, atol=1e-12))
        if not good.all():
            self.counters["rejected"] += int((~good).sum())
            pts, cov, org = pts[good], cov[good], org[good]
        if len(pts) == 0:
            return set()
        self.free.add(org, pts, self.settings.fit.outline.margin_m)
        comp, gated = associate(self.cells, pts, cov, self.settings.association)
        owner = np.empty(len(pts), dtype=np.int64)
        alias: dict[int, int] = {}  # obstacles merged away during this batch -> where they went

        def live(oid: int) -> int:
            while oid in alias:
                oid = alias[oid]
            return oid

        for k, targets in enumerate(gated):
            members = comp == k
            if not targets:
                oid = self._new_track()
            else:
                alive = {live(o) for o in targets}
                oid = min(alive)
                if len(alive) > 1:
                    self._merge(oid, alive - {oid})
                    alias.update({o: oid for o in alive - {oid}})
            owner[members] = oid
        owner = np.array([live(int(o)) for o in owner], dtype=np.int64) if alias else owner
        touched = set(np.unique(owner).tolist())
        for oid in touched:
            m = owner == oid
            self.tracks[oid].add(pts[m], cov[m], org[m], t)
        self.cells.add(pts, cov, owner)
        self.counters["returns"] += len(pts)
        self.dirty |= touched
        return touched

    def add_free(self, origins: F64, ends: F64) -> None:
        """Rays that hit nothing (a max-range reading), sensor ``origins`` to ``ends`` (n, 2): free space."""
        org = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
        end = np.asarray(ends, dtype=np.float64).reshape(-1, 2)
        if len(org) != len(end):
            raise ValueError(f"LocalMap.add_free: {len(org)} origins, {len(end)} ends")
        self.free.add(org, end)

    def _new_track(self) -> int:
        oid = self._next_id
        self._next_id += 1
        self.tracks[oid] = ObstacleTrack(oid)
        return oid

    def _merge(self, into: int, others: set[int]) -> None:
        keep = self.tracks[into]
        sizes = [self._fitted_size.pop(oid, 0) for oid in others] + [self._fitted_size.get(into, 0)]
        for oid in others:
            gone = self.tracks.pop(oid)
            p, c, o = gone.arrays()
            keep.add(p, c, o, gone.updated)
            keep.first_seen = min(keep.first_seen, gone.first_seen)  # `add` took the newest returns' time
            self.dirty.discard(oid)
            self.counters["merges"] += 1
        self.cells.relabel({oid: into for oid in others})
        self.dirty.add(into)
        # Two fitted obstacles that merge are refitted at the next update (else the one absorbed would
        # vanish from the map until the merged one grew 15 %); fragments that were never fitted joining
        # a fitted one are new returns like any others.
        if sum(1 for n in sizes if n) >= 2:
            self._fitted_size.pop(into, None)
        else:
            self._fitted_size[into] = max(sizes)

    # -- fitting --------------------------------------------------------------

    def update(self, t: float, *, force: bool = False) -> list[int]:
        """The waypoint event: refit the obstacles that grew enough since their last fit (all that changed
        with ``force``); the ids refitted.  Obstacles not refitted stay dirty for the next update."""
        done: list[int] = []
        keep: set[int] = set()
        s = self.settings
        for oid in sorted(self.dirty):
            track = self.tracks.get(oid)
            if track is None:
                continue
            track.trim(s.max_points)
            if len(track) < s.min_points:
                if not track.fit and t - track.first_seen > s.stray_after_s:
                    self._drop(oid)  # a few strays that never became an obstacle: forget them
                else:
                    keep.add(oid)
                continue
            before = self._fitted_size.get(oid, 0)
            if not force and before and track.total - before < max(s.refit_min_new, s.refit_growth * before):
                keep.add(oid)
                continue
            try:
                ids = self._refit(track, t)
            except (ValueError, FloatingPointError, np.linalg.LinAlgError):
                # A degenerate cloud must not stop the other obstacles' refits; it is counted and
                # its old fit kept.
                self.counters["fit_errors"] += 1
                continue
            done.extend(ids)
        self.dirty = keep
        for oid in done:
            self._fitted_size[oid] = self.tracks[oid].total
        return done

    def _drop(self, oid: int) -> None:
        self.tracks.pop(oid, None)
        self._fitted_size.pop(oid, None)
        self.cells.drop(oid)
        self.counters["strays_dropped"] += 1

    def _refit(self, track: ObstacleTrack, t: float) -> list[int]:
        p, c, o = track.arrays()
        pieces = fit_pieces(p, o, self.settings.fit, free=(self.free,))
        self.counters["refits"] += 1
        pieces = [f for f in pieces if len(f.points) >= self.settings.min_points]
        track.fit = pieces[:1]
        track.fitted_version = track.version
        if len(pieces) <= 1:
            return [track.id]
        # The returns fell apart into pieces: each further piece becomes an obstacle of its own.
        ids = [track.id]
        claimed = np.zeros(len(p), dtype=bool)
        for f in pieces[1:]:
            claimed[f.points] = True
            new = self.tracks[self._new_track()]
            # The returns' own times are not kept: the piece's span is taken as its parent's (`updated`
            # is the time of the newest returns, not of the refit).
            new.add(p[f.points], c[f.points], o[f.points], track.updated)
            new.first_seen = track.first_seen
            new.fit = [FittedShape(f.splinegon, f.vertices, f.polygon, f.kind, np.arange(len(f.points)))]
            new.fitted_version = new.version
            ids.append(new.id)
            self.counters["splits"] += 1
        keep = ~claimed
        track._chunks, track._cache = [(p[keep], c[keep], o[keep])], None
        # Its fit's points index the returns it kept now (the pieces are disjoint: none of them was claimed).
        track.fit = [replace(track.fit[0], points=(np.cumsum(keep) - 1)[track.fit[0].points])]
        track.fitted_version = track.version
        self.cells.drop(track.id)
        for oid in ids:
            q, qc, _ = self.tracks[oid].arrays()
            self.cells.add(q, qc, np.full(len(q), oid, dtype=np.int64))
        return ids

    # -- reading --------------------------------------------------------------

    def obstacles(self) -> list[MappedObstacle]:
        """The fitted obstacles, by id."""
        out = []
        seen = frozenset({self.sysid})
        for oid in sorted(self.tracks):
            tr = self.tracks[oid]
            if tr.fit:
                out.append(MappedObstacle(oid, tr.fit[0], len(tr), seen, tr.updated, tr.fitted_version))
        return out
