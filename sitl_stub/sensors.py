"""Sensor models for the SITL stub: GPS with a wandering bias, heading noise,
a scanning range sensor (batched ray casting) and obstacle contact.

Frames as in ``sitl_stub/__init__.py``: ENU metres about home, headings in
radians clockwise from north (a heading ``h`` points along ``(sin h, cos h)``),
beam angles relative to the nose, positive clockwise.  Obstacles are shapely
Polygons/MultiPolygons already in local ENU metres (the world loader does
the geodetic conversion; this module does not depend on it).

Defaults follow DESIGN.md "Stub noise defaults" (GPS 1 m + a bias walk of a
few metres, vertical 2 m, heading 1 deg, range 0.05 m, 120 m max range), so
scores computed against the stub mean something.  Every random draw comes
from a caller-supplied ``numpy.random.Generator``: a run is reproducible from
its seed and the call times, never from the wall clock.

Ray casting is the hot path (50 vehicles x 16 beams x 10 Hz in real time plus
4 vehicles at 50x), so it is batched: one :meth:`RayCaster.cast` call takes
every ray of every vehicle of a tick and does the geometry in a few numpy
passes.  See :class:`RayCaster` for the culling scheme and why it beat an
STRtree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

from .kinematics import VehicleState

__all__ = [
    "NoiseConfig",
    "GpsFix",
    "GpsModel",
    "heading_noise",
    "RangeSensorConfig",
    "add_range_noise",
    "RayCaster",
    "ObstacleContact",
]


# --------------------------------------------------------------------------
# Noise settings
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class NoiseConfig:
    """Sensor noise (1-sigma values).

    The GPS error is white noise (``gps_sigma_m`` per horizontal axis) plus a
    per-axis bias that is a first-order Gauss-Markov process: a random walk
    of intensity ``gps_bias_walk_m_per_sqrt_s`` pulled back toward zero with
    time constant ``gps_bias_tau_s``.  It starts drawn from its stationary
    distribution (~2.5 m, 1 sigma, :attr:`gps_bias_steady_sigma_m`) and
    stays there, which is how a real receiver's multipath/ionospheric error
    wanders: slow, metres, not unbounded -- and already present at power-up
    (a receiver does not boot with a perfect fix and degrade over ten
    minutes).  A pure random walk (``tau <= 0``) has no stationary law and
    starts at zero.
    ``gps_bias_tau_s <= 0`` means a pure (unbounded) random walk.
    """

    gps_sigma_m: float = 1.0
    #: 2.5 m * sqrt(2 / 300 s): steady-state sigma 2.5 m with tau 300 s
    gps_bias_walk_m_per_sqrt_s: float = 0.2041
    gps_bias_tau_s: float = 300.0
    gps_vertical_sigma_m: float = 2.0
    gps_velocity_sigma_mps: float = 0.1
    heading_sigma_deg: float = 1.0
    range_sigma_m: float = 0.05

    def __post_init__(self) -> None:
        for name in (
            "gps_sigma_m", "gps_bias_walk_m_per_sqrt_s", "gps_vertical_sigma_m",
            "gps_velocity_sigma_mps", "heading_sigma_deg", "range_sigma_m",
        ):
            v = getattr(self, name)
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"NoiseConfig.{name} must be finite and >= 0, got {v!r}")

    @classmethod
    def off(cls) -> NoiseConfig:
        """All noise off (for tests that need exact truth)."""
        return cls(
            gps_sigma_m=0.0, gps_bias_walk_m_per_sqrt_s=0.0, gps_bias_tau_s=0.0,
            gps_vertical_sigma_m=0.0, gps_velocity_sigma_mps=0.0,
            heading_sigma_deg=0.0, range_sigma_m=0.0,
        )

    def without_bias(self) -> NoiseConfig:
        return replace(self, gps_bias_walk_m_per_sqrt_s=0.0)

    @property
    def gps_bias_steady_sigma_m(self) -> float:
        """Per-axis steady-state bias sigma ``q sqrt(tau / 2)`` (inf for a pure walk)."""
        q = self.gps_bias_walk_m_per_sqrt_s
        if q == 0.0:
            return 0.0
        if self.gps_bias_tau_s <= 0.0 or math.isinf(self.gps_bias_tau_s):
            return math.inf
        return q * math.sqrt(0.5 * self.gps_bias_tau_s)


# --------------------------------------------------------------------------
# GPS
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GpsFix:
    """One GPS solution in local ENU (what GPS_RAW_INT / GLOBAL_POSITION_INT
    are built from).  ``eph_m``/``epv_m`` are the 1-sigma position error
    the receiver would claim (per horizontal axis / vertical); ``bias`` is
    the true current horizontal bias (east, north), for diagnostics and
    scoring only."""

    t: float
    x: float
    y: float
    alt: float
    ve: float
    vn: float
    vu: float
    eph_m: float
    epv_m: float
    bias: tuple[float, float]


class GpsModel:
    """Noisy GPS fixes of a vehicle's truth state.

    The bias is integrated exactly between successive calls (the discrete
    Gauss-Markov step ``b' = b e^{-dt/tau} + sigma sqrt(1 - e^{-2 dt/tau}) n``),
    so the statistics do not depend on the sample rate and the sequence is
    deterministic given the generator and the call times.  The first call
    draws the bias from the process's stationary law N(0, steady sigma^2)
    per axis, from the same two normals a later call spends on the step, so
    the number of draws per call (and every other stream) is unchanged.
    """

    __slots__ = ("_rng", "config", "_t", "_be", "_bn", "_eph", "_epv")

    def __init__(self, rng: np.random.Generator, config: NoiseConfig | None = None) -> None:
        self._rng = rng
        self.config = config if config is not None else NoiseConfig()
        self._t: float | None = None
        self._be = 0.0
        self._bn = 0.0
        c = self.config
        steady = c.gps_bias_steady_sigma_m
        # claim the steady-state total error; an unbounded walk has no
        # steady value, so claim the white part only
        self._eph = math.hypot(c.gps_sigma_m, steady) if math.isfinite(steady) else c.gps_sigma_m
        self._epv = c.gps_vertical_sigma_m

    @property
    def bias(self) -> tuple[float, float]:
        return (self._be, self._bn)

    def _start_bias(self, n_e: float, n_n: float) -> None:
        # Stationary start: the Gauss-Markov process has been running since
        # long before the vehicle booted.  Without this a ground station's
        # filter that models the bias honestly (stationary sigma) would look
        # over-cautious for the first tau seconds of every run.
        steady = self.config.gps_bias_steady_sigma_m
        if 0.0 < steady < math.inf:
            self._be = steady * n_e
            self._bn = steady * n_n

    def _advance_bias(self, dt: float, n_e: float, n_n: float) -> None:
        c = self.config
        q = c.gps_bias_walk_m_per_sqrt_s
        if q == 0.0 or dt <= 0.0:
            return
        tau = c.gps_bias_tau_s
        if tau <= 0.0 or math.isinf(tau):
            k = q * math.sqrt(dt)
            self._be += k * n_e
            self._bn += k * n_n
            return
        phi = math.exp(-dt / tau)
        k = q * math.sqrt(0.5 * tau * (1.0 - phi * phi))
        self._be = self._be * phi + k * n_e
        self._bn = self._bn * phi + k * n_n

    def sample(self, state: VehicleState, t: float) -> GpsFix:
        """A fix of ``state`` at sim time ``t`` (s, non-decreasing across calls)."""
        first = self._t is None
        if first:
            dt = 0.0
        else:
            dt = t - self._t
            if dt < 0.0:
                raise ValueError(f"GpsModel.sample: time went backwards ({self._t} -> {t})")
        self._t = t
        # always draw the same count, so the stream stays aligned whatever
        # the config (turning one noise off does not reshuffle the others)
        n = self._rng.standard_normal(8).tolist()
        if first:
            self._start_bias(n[0], n[1])
        else:
            self._advance_bias(dt, n[0], n[1])
        c = self.config
        sh = c.gps_sigma_m
        sv = c.gps_velocity_sigma_mps
        return GpsFix(
            t=t,
            x=state.x + self._be + sh * n[2],
            y=state.y + self._bn + sh * n[3],
            alt=state.alt + c.gps_vertical_sigma_m * n[4],
            ve=state.ve + sv * n[5],
            vn=state.vn + sv * n[6],
            vu=state.vu + sv * n[7],
            eph_m=self._eph,
            epv_m=self._epv,
            bias=(self._be, self._bn),
        )


def heading_noise(rng: np.random.Generator, config: NoiseConfig | None = None) -> float:
    """One draw of compass/AHRS heading error (radians)."""
    c = config if config is not None else _DEFAULT_NOISE
    if c.heading_sigma_deg == 0.0:
        return 0.0
    return math.radians(c.heading_sigma_deg) * float(rng.standard_normal())


_DEFAULT_NOISE = NoiseConfig()


# --------------------------------------------------------------------------
# Range sensor
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class RangeSensorConfig:
    """A scanning range sensor (lidar-like).  The range noise sigma comes
    from :class:`NoiseConfig` so all noise is switched in one place."""

    beams: int = 16
    fov_deg: float = 360.0
    max_range_m: float = 120.0
    min_range_m: float = 0.2
    scan_hz: float = 10.0

    def __post_init__(self) -> None:
        if self.beams < 1:
            raise ValueError("RangeSensorConfig.beams must be >= 1")
        if not 0.0 < self.fov_deg <= 360.0:
            raise ValueError("RangeSensorConfig.fov_deg must be in (0, 360]")
        if not 0.0 <= self.min_range_m < self.max_range_m:
            raise ValueError("RangeSensorConfig needs 0 <= min_range_m < max_range_m")
        if not self.scan_hz > 0.0:
            raise ValueError("RangeSensorConfig.scan_hz must be > 0")

    def beam_angles(self) -> np.ndarray:
        """Beam angles (rad, relative to the nose, clockwise positive), ascending.

        A full circle is split into ``beams`` equal sectors with a beam on the
        nose and none duplicated at +-180 deg (180 is included, -180 is not);
        a partial fov is centred on the nose with both ends included.
        """
        n = self.beams
        if self.fov_deg >= 360.0:
            k = np.arange(-((n - 1) // 2), n // 2 + 1, dtype=float)
            return k * (2.0 * math.pi / n)
        if n == 1:
            return np.zeros(1)
        half = math.radians(self.fov_deg) / 2.0
        return np.linspace(-half, half, n)


def add_range_noise(
    rng: np.random.Generator,
    distances: np.ndarray,
    sensor: RangeSensorConfig,
    noise: NoiseConfig | None = None,
) -> np.ndarray:
    """Measured ranges from true ones: Gaussian noise on every return, then
    clipped to the sensor's window.  A return nearer than ``min_range_m``
    (including the 0 of a ray that starts inside an obstacle) reads
    ``min_range_m``, a safe "something is right here"; beyond
    ``max_range_m`` (or no hit, ``inf``) reads ``inf`` = no return."""
    c = noise if noise is not None else _DEFAULT_NOISE
    d = np.array(distances, dtype=float, copy=True)
    hit = np.isfinite(d)
    if c.range_sigma_m > 0.0:
        # draw for every ray so the stream does not depend on the hit pattern
        d += c.range_sigma_m * rng.standard_normal(d.shape)
    d[~hit] = np.inf
    d[hit & (d < sensor.min_range_m)] = sensor.min_range_m
    d[d > sensor.max_range_m] = np.inf
    return d


# --------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------


def _polygons(obstacles: Sequence[Polygon | MultiPolygon]) -> list[list[Polygon]]:
    out: list[list[Polygon]] = []
    for i, g in enumerate(obstacles):
        if isinstance(g, Polygon):
            out.append([g])
        elif isinstance(g, MultiPolygon):
            out.append(list(g.geoms))
        else:
            raise TypeError(f"obstacle {i}: expected a shapely Polygon or MultiPolygon, got {type(g).__name__}")
    return out


def _ring_edges(ring_coords: np.ndarray) -> np.ndarray:
    """(k, 4) segments x1, y1, x2, y2 of a closed ring, zero-length ones dropped."""
    c = np.asarray(ring_coords, dtype=float)[:, :2]
    seg = np.hstack([c[:-1], c[1:]])
    keep = (seg[:, 0] != seg[:, 2]) | (seg[:, 1] != seg[:, 3])
    return seg[keep]


class ObstacleContact:
    """Which obstacle (if any) contains each point: crash detection.

    Each obstacle is prepared once; a query first keeps the points inside the
    obstacle's bounding box (most vehicles are nowhere near most obstacles)
    and only those reach ``shapely.contains_xy``.  A point exactly on the
    boundary is not inside (shapely's ``contains``); the range sensor reads 0
    there anyway.
    """

    def __init__(self, obstacles: Sequence[Polygon | MultiPolygon]) -> None:
        _polygons(obstacles)  # type check with a message naming the obstacle
        self._geoms = list(obstacles)
        for g in self._geoms:
            shapely.prepare(g)
        self._bounds = np.array([g.bounds for g in self._geoms], dtype=float).reshape(-1, 4)

    def __len__(self) -> int:
        return len(self._geoms)

    def inside(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Index of the obstacle containing each point ``(x[i], y[i])``, or -1."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        x, y = np.broadcast_arrays(x, y)
        out = np.full(x.shape, -1, dtype=np.intp)
        xf = x.ravel()
        yf = y.ravel()
        of = out.reshape(-1)
        for i, g in enumerate(self._geoms):
            x0, y0, x1, y1 = self._bounds[i]
            cand = np.flatnonzero((xf >= x0) & (xf <= x1) & (yf >= y0) & (yf <= y1) & (of < 0))
            if cand.size:
                hit = shapely.contains_xy(g, xf[cand], yf[cand])
                of[cand[hit]] = i
        return out


# --------------------------------------------------------------------------
# Ray casting
# --------------------------------------------------------------------------


class RayCaster:
    """Exact batched ray casting against obstacle boundaries.

    All boundary edges (exterior and interior rings) are kept as flat numpy
    arrays plus a shapely ``STRtree`` of the edges.  A cast

    1. builds every ray as a 2-point LineString (one vectorised call) and
       asks the tree for the edges whose envelope meets the ray's envelope
       (a bulk query in C; no predicate: GEOS' exact ``intersects`` per pair
       costs more than doing the exact test ourselves),
    2. intersects each candidate pair exactly in numpy,
    3. reduces the hits to the nearest per ray with ``np.minimum.at`` over
       the actual hits only.

    Measured against the alternative of bounding circles over runs of
    consecutive edges (a dense rays x runs pass in numpy, then the runs'
    edges), on 6 dense obstacles (~1500 edges, 2 m spacing) with 120 m rays:
    the tree was 1.2-1.4x faster for 16 to 800 rays per call (one tick of
    4 to 50 vehicles), on par at 8000, and its query grows with
    log(edges) where the dense pass grows with the edge count.  A uniform
    grid needs a per-ray cell walk, which does not vectorise.  About
    0.5-0.8 M rays/s on one core; ``tests/test_sensors.py`` prints the
    rate.

    Rays whose origin lies inside an obstacle return distance 0 and that
    obstacle's index.  A ray collinear with an edge does not hit that edge
    (zero denominator); it hits the neighbouring edges at their shared
    vertex instead, which gives the same distance.
    """

    def __init__(self, obstacles: Sequence[Polygon | MultiPolygon]) -> None:
        polys = _polygons(obstacles)
        self.contact = ObstacleContact(obstacles)
        self.n_obstacles = len(polys)
        segs: list[np.ndarray] = []
        owner: list[np.ndarray] = []
        for oi, parts in enumerate(polys):
            for poly in parts:
                if poly.is_empty:
                    continue
                for ring in (poly.exterior, *poly.interiors):
                    e = _ring_edges(np.asarray(ring.coords))
                    if len(e):
                        segs.append(e)
                        owner.append(np.full(len(e), oi, dtype=np.intp))
        seg = np.vstack(segs) if segs else np.zeros((0, 4))
        #: (E, 4) edges x1, y1, x2, y2 (read-only by convention)
        self.segments = seg
        #: (E,) obstacle index of each edge
        self.edge_obstacle = np.concatenate(owner) if owner else np.zeros(0, dtype=np.intp)
        self.n_edges = len(seg)
        self._px = np.ascontiguousarray(seg[:, 0])
        self._py = np.ascontiguousarray(seg[:, 1])
        self._ex = np.ascontiguousarray(seg[:, 2] - seg[:, 0])
        self._ey = np.ascontiguousarray(seg[:, 3] - seg[:, 1])
        self._tree = shapely.STRtree(shapely.linestrings(seg.reshape(-1, 2, 2))) if len(seg) else None

    # -- public ---------------------------------------------------------------

    def cast(
        self,
        origins: np.ndarray,
        headings_rad: np.ndarray,
        max_range: float | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cast rays; return ``(distances, obstacle_index)``.

        ``origins`` (n, 2) ENU metres, ``headings_rad`` (n,) clockwise from
        north, ``max_range`` scalar or (n,).  Distances are exact to the
        first boundary crossing within the range, ``np.inf`` for no hit
        (index -1), 0 for a ray starting inside an obstacle.
        """
        o = np.asarray(origins, dtype=float).reshape(-1, 2)
        h = np.asarray(headings_rad, dtype=float).reshape(-1)
        if len(h) != len(o):
            raise ValueError(f"cast: {len(o)} origins but {len(h)} headings")
        ox = np.ascontiguousarray(o[:, 0])
        oy = np.ascontiguousarray(o[:, 1])
        dist, obst = self._cast(ox, oy, h, max_range)
        if len(o) and self.n_obstacles:
            inside = self.contact.inside(ox, oy)
            m = inside >= 0
            if m.any():
                dist[m] = 0.0
                obst[m] = inside[m]
        return dist, obst

    def scan(
        self,
        x: np.ndarray,
        y: np.ndarray,
        yaw: np.ndarray,
        beam_angles: np.ndarray,
        max_range: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Every beam of every vehicle in one cast: (n_vehicles, n_beams)
        distances and obstacle indices.  Beam ``j`` of vehicle ``i`` points
        along heading ``yaw[i] + beam_angles[j]``.  The inside-an-obstacle
        test runs once per vehicle, not once per beam."""
        x = np.ascontiguousarray(x, dtype=float).reshape(-1)
        y = np.ascontiguousarray(y, dtype=float).reshape(-1)
        yaw = np.asarray(yaw, dtype=float).reshape(-1)
        ang = np.asarray(beam_angles, dtype=float).reshape(-1)
        nv, nb = len(x), len(ang)
        heads = (yaw[:, None] + ang[None, :]).reshape(-1)
        dist, obst = self._cast(np.repeat(x, nb), np.repeat(y, nb), heads, max_range)
        dist = dist.reshape(nv, nb)
        obst = obst.reshape(nv, nb)
        if nv and self.n_obstacles:
            inside = self.contact.inside(x, y)
            m = inside >= 0
            if m.any():
                dist[m, :] = 0.0
                obst[m, :] = inside[m, None]
        return dist, obst

    # -- internals ------------------------------------------------------------

    def _cast(self, ox: np.ndarray, oy: np.ndarray, h: np.ndarray,
              max_range: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(ox)
        dist = np.full(n, np.inf)
        obst = np.full(n, -1, dtype=np.intp)
        if n == 0 or self._tree is None:
            return dist, obst
        L = np.broadcast_to(np.asarray(max_range, dtype=float), (n,))
        if np.any(L < 0.0):
            raise ValueError("cast: max_range must be >= 0")
        dx = np.sin(h)
        dy = np.cos(h)
        ends = np.empty((n, 2, 2))
        ends[:, 0, 0] = ox
        ends[:, 0, 1] = oy
        ends[:, 1, 0] = ox + L * dx
        ends[:, 1, 1] = oy + L * dy
        ri, ei = self._tree.query(shapely.linestrings(ends))
        if len(ri) == 0:
            return dist, obst
        # exact ray/segment intersection on the candidate pairs:
        # o + t d = p + u e  =>  t = (w x e) / (d x e), u = (w x d) / (d x e)
        # with w = p - o and a x b = a_x b_y - a_y b_x
        rdx = dx[ri]
        rdy = dy[ri]
        wx = self._px[ei] - ox[ri]
        wy = self._py[ei] - oy[ri]
        ex = self._ex[ei]
        ey = self._ey[ei]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / (rdx * ey - rdy * ex)
            t = (wx * ey - wy * ex) * inv
            u = (wx * rdy - wy * rdx) * inv
            ok = (u >= 0.0) & (u <= 1.0) & (t >= 0.0) & (t <= L[ri])
        rv = ri[ok]
        if len(rv) == 0:
            return dist, obst
        tv = t[ok]
        np.minimum.at(dist, rv, tv)
        # obstacle of the nearest hit: among the hits equal to the minimum
        # any one will do (a tie means two obstacles touch at that point)
        best = tv == dist[rv]
        obst[rv[best]] = self.edge_obstacle[ei[ok][best]]
        return dist, obst
