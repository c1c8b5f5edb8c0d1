"""Closed-form Dubins paths, batched over numpy arrays.

**Headings are MATH angles**: radians, counter-clockwise from +x (east in
a local ENU frame).  MAVLink (``VFR_HUD.heading``, ``GLOBAL_POSITION_INT.hdg``,
``ATTITUDE.yaw``) uses COMPASS headings: 0 = north, clockwise.  Convert at
the edge with `compass_to_math` / `math_to_compass` (radians both ways);
nothing in this module takes a compass heading.

A pose is ``(x, y, heading)``; arrays of poses have shape ``(n, 3)``.  The
turn radius ``rho`` may be a scalar or one value per pair.  Lengths are in
the units of x and y (metres).

Words, and their index in every ``(n, 6)`` array here (`WORDS`)::

    0 LSL   1 RSR   2 LSR   3 RSL   4 RLR   5 LRL

The formulas are those of Shkel & Lumelsky, "Classification of the Dubins
set" (2001), in the normalised frame (start at the origin heading alpha,
goal at (d, 0) heading beta, unit radius), in the arrangement of
A. Walker's ``dubins.c``.  Pitfalls, from DESIGN.md "Algorithm notes":

* a squared middle length in [-1e-10, 0) is rounding, not infeasibility:
  clamp it to 0, else a goal on the turning circle returns a longer wrong
  word in about a third of such cases;
* CCC words use p = 2*pi - acos(tau) (the middle arc of an optimal CCC is
  longer than pi);
* angles are reduced with a floor-based mod 2*pi (`_mod2pi`): ``np.fmod``
  keeps the sign and ``np.mod(-1e-17, 2*pi)`` rounds to 2*pi itself;
* sin and cos of each angle are computed once.

Speed (PEERS.md: a careful batch reaches 2.7M shortest lengths/s here, a
straightforward one 0.36M/s): numpy's float64 ``sin``/``cos`` are scalar
loops on this build (about 15 ns an element) while ``tan``, ``arctan2``,
``arccos`` and ``sqrt`` are vectorised (1-3 ns), so sin/cos come from one
``tan`` of the half angle; the six words share their sub-expressions (the
CCC words reuse the CSC words' centre distances and angles); the work runs
in cache-sized chunks into preallocated buffers (``out=``), because an
800 KB temporary per operation costs more in page faults than the
arithmetic on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "WORDS",
    "WORD_TURNS",
    "DubinsPaths",
    "compass_to_math",
    "math_to_compass",
    "wrap_angle",
    "dubins_lengths",
    "shortest_length",
    "dubins_shortest",
    "segment_starts",
    "end_pose",
    "endpoints_of",
    "sample",
    "sample_all",
    "bisector_headings",
    "dp_headings",
    "tour_length",
]

F64 = NDArray[np.float64]

TWO_PI: Final = 2.0 * np.pi
_INV_TWO_PI: Final = 1.0 / TWO_PI
# A value a rounding error short of a whole turn is a zero-length arc, not
# a full loop: the floor gets this nudge (in turns), so 2*pi - 1e-15 maps to
# about -1e-15 instead of 2*pi - 1e-15.  6e-13 rad is far below anything
# the closed forms resolve (their inputs carry ~1e-15 rad of rounding).
_SNAP_TURNS: Final = 1e-13
_P2_CLAMP: Final = -1e-10  # DESIGN.md: squared middle length in [-1e-10, 0) -> 0
_TAU_SLACK: Final = 1e-10  # the same rounding allowance for CCC's cos(middle arc)
# Normalised centre distance under which the two circles of an LSL/RSR are
# one circle: the straight has no direction, and atan2 of rounding noise
# would put a spurious full turn into t or q.
_SAME_CIRCLE: Final = 1e-9
_CHUNK: Final = 8192  # elements per pass: the ~30 live buffers stay in L2

WORDS: Final[tuple[str, ...]] = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")
# Turn direction of each segment: +1 left (CCW), -1 right (CW), 0 straight.
WORD_TURNS: Final = np.array(
    [[1, 0, 1], [-1, 0, -1], [1, 0, -1], [-1, 0, 1], [-1, 1, -1], [1, -1, 1]], dtype=np.int8
)
WORD_TURNS.setflags(write=False)


# --------------------------------------------------------------------------- angles


def compass_to_math(compass: ArrayLike) -> F64:
    """Compass heading (radians, 0 = north, clockwise) -> math angle (CCW from +x, east), in [0, 2*pi)."""
    return wrap_angle(0.5 * np.pi - np.asarray(compass, dtype=np.float64))


def math_to_compass(heading: ArrayLike) -> F64:
    """Math angle (CCW from +x, east) -> compass heading (0 = north, clockwise), radians in [0, 2*pi)."""
    # The map h -> pi/2 - h is its own inverse.
    return wrap_angle(0.5 * np.pi - np.asarray(heading, dtype=np.float64))


def wrap_angle(a: ArrayLike) -> F64:
    """Angles into [0, 2*pi), floor-based (``np.mod`` can return 2*pi itself for tiny negatives)."""
    a = np.asarray(a, dtype=np.float64)
    r = a - TWO_PI * np.floor(a * _INV_TWO_PI)
    return np.where((r >= TWO_PI) | (r < 0.0), 0.0, r)


def _mod2pi(x: F64, tmp: F64) -> None:
    """In place: x <- x mod 2*pi in [~-6e-13, 2*pi) (see `_SNAP_TURNS`); `tmp` is scratch."""
    np.multiply(x, _INV_TWO_PI, out=tmp)
    tmp += _SNAP_TURNS
    np.floor(tmp, out=tmp)
    tmp *= TWO_PI
    x -= tmp


# --------------------------------------------------------------------------- inputs


def _poses(a: ArrayLike, name: str) -> F64:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name}: expected poses of shape (n, 3) (x, y, heading), got {p.shape}")
    return p


def _inputs(start: ArrayLike, goal: ArrayLike, rho: ArrayLike) -> tuple[F64, F64, F64 | float]:
    s, g = _poses(start, "start"), _poses(goal, "goal")
    n = max(len(s), len(g))
    if len(s) not in (1, n) or len(g) not in (1, n):
        raise ValueError(f"start has {len(s)} poses and goal {len(g)}: give the same number (or one)")
    s = np.broadcast_to(s, (n, 3))
    g = np.broadcast_to(g, (n, 3))
    r = np.asarray(rho, dtype=np.float64)
    if not np.all(r > 0.0) or not np.all(np.isfinite(r)):
        raise ValueError("rho: turn radius must be > 0 and finite")
    if r.ndim == 0:
        return s, g, float(r)  # a scalar broadcasts inside the ufuncs for free
    if r.shape != (n,):
        r = np.broadcast_to(r.reshape(-1), (n,))
    return s, g, np.ascontiguousarray(r)


# --------------------------------------------------------------------------- the six words


class _Work:
    """Scratch buffers for one chunk (reused across chunks: no allocation per operation)."""

    def __init__(self, m: int) -> None:
        self.m = m
        self.T = np.empty((6, m))
        self.P = np.empty((6, m))
        self.Q = np.empty((6, m))
        self.bad = np.empty((6, m), dtype=bool)
        self.v = np.empty((16, m))  # named temporaries below
        self.blk = np.empty((6, m))  # scratch for the block operations


def _words(x0: F64, y0: F64, h0: F64, x1: F64, y1: F64, h1: F64, rho: F64 | float, w: _Work, m: int) -> None:
    """Normalised segment lengths (t, p, q) of all six words into w.T, w.P, w.Q[:, :m]; w.bad marks infeasible."""
    T, P, Q, bad = w.T[:, :m], w.P[:, :m], w.Q[:, :m], w.bad[:, :m]
    (d, th, al, be, sa, ca, sb, cb, u, v, s, phl, phr, e, f, g) = (w.v[i, :m] for i in range(16))
    blk = w.blk[:, :m]

    # Normalised frame: d = |goal - start| / rho, theta = bearing start -> goal.
    np.subtract(x1, x0, out=u)
    np.subtract(y1, y0, out=v)
    np.arctan2(v, u, out=th)
    np.multiply(u, u, out=d)
    np.multiply(v, v, out=e)
    d += e
    np.sqrt(d, out=d)
    d /= rho
    # alpha, beta are left unreduced: every use below ends in a mod 2*pi.
    np.subtract(h0, th, out=al)
    np.subtract(h1, th, out=be)
    # sin/cos from t = tan(angle/2): sin = 2t/(1+t^2), cos = (1-t^2)/(1+t^2).
    # One fast vectorised tan instead of numpy's slow float64 sin and cos.
    # At angle = pi, t ~ 1.6e16 (finite): sin ~ 1e-16, cos = -1, as wanted.
    for ang, sn, cs in ((al, sa, ca), (be, sb, cb)):
        np.multiply(ang, 0.5, out=e)
        np.tan(e, out=e)
        np.multiply(e, e, out=f)
        np.add(f, 1.0, out=g)
        np.reciprocal(g, out=g)
        np.multiply(e, g, out=sn)
        sn *= 2.0
        np.subtract(1.0, f, out=cs)
        cs *= g

    # LSL: centre-to-centre vector (u, v) = (d + sa - sb, cb - ca); p = |(u, v)|.
    np.add(d, sa, out=u)
    u -= sb
    np.subtract(cb, ca, out=v)
    np.arctan2(v, u, out=phl)
    np.multiply(u, u, out=e)
    np.multiply(v, v, out=f)
    e += f
    np.sqrt(e, out=P[0])
    # RSR: (d - sa + sb, ca - cb) = (2d - u, -v).
    np.subtract(d, sa, out=u)
    u += sb
    np.negative(v, out=v)
    np.arctan2(v, u, out=phr)
    np.multiply(u, u, out=e)
    np.multiply(v, v, out=f)
    e += f
    np.sqrt(e, out=P[1])
    # One circle for both turns: the straight has no direction; take it along
    # the start heading so that t = 0 and q is the whole arc (not t + q = 2*pi + arc).
    np.less(P[0], _SAME_CIRCLE, out=bad[0])
    np.copyto(phl, al, where=bad[0])
    np.less(P[1], _SAME_CIRCLE, out=bad[1])
    np.copyto(phr, al, where=bad[1])
    np.subtract(phl, al, out=T[0])
    np.subtract(be, phl, out=Q[0])
    np.subtract(al, phr, out=T[1])
    np.subtract(phr, be, out=Q[1])

    # CCC words reuse the CSC centre distances: the centres form a triangle with
    # sides 2, 2, |c0 c1| (unit radius), whose angle at the middle circle has
    # cosine tau = 1 - |c0 c1|^2 / 8; the middle arc is p = 2*pi - acos(tau).
    # RLR uses the right circles (RSR's vector and angle), LRL the left ones
    # (LSL's, with the angle negated: atan2(ca - cb, d + sa - sb) = -phl).
    for k, pk in ((4, P[1]), (5, P[0])):
        np.multiply(pk, pk, out=e)
        np.multiply(e, -0.125, out=f)
        f += 1.0
        np.less(f, -1.0 - _TAU_SLACK, out=bad[k])  # tau <= 1 always; < -1: circles > 4 rho apart
        np.clip(f, -1.0, 1.0, out=f)
        np.arccos(f, out=f)
        np.subtract(TWO_PI, f, out=P[k])  # p = 2*pi - acos(tau), DESIGN.md
    _mod2pi(P[4:6], blk[4:6])
    # RLR: t = alpha - phi + p/2;  LRL: t = -alpha - phi_LRL + p/2 = phl - alpha + p/2.
    np.subtract(al, phr, out=T[4])
    np.subtract(phl, al, out=T[5])
    np.multiply(P[4:6], 0.5, out=blk[4:6])
    T[4:6] += blk[4:6]
    _mod2pi(T[4:6], blk[4:6])
    # RLR: q = alpha - beta - t + p;  LRL: q = beta - alpha - t + p.
    np.subtract(al, be, out=Q[4])
    np.subtract(be, al, out=Q[5])
    Q[4:6] -= T[4:6]
    Q[4:6] += P[4:6]

    # LSR: (u, v) = (d + sa + sb, -(ca + cb)), p^2 = u^2 + v^2 - 4 (inner tangent).
    np.add(sa, sb, out=s)
    np.add(ca, cb, out=g)
    for k, sgn in ((2, 1.0), (3, -1.0)):
        if sgn > 0:
            np.add(d, s, out=u)
            np.negative(g, out=v)
        else:  # RSL: (d - sa - sb, ca + cb)
            np.subtract(d, s, out=u)
            np.copyto(v, g)
        ph = phl if k == 2 else phr
        np.arctan2(v, u, out=ph)
        np.multiply(u, u, out=e)
        np.multiply(v, v, out=f)
        e += f
        e -= 4.0
        np.less(e, _P2_CLAMP, out=bad[k])
        np.maximum(e, 0.0, out=e)  # the [-1e-10, 0) clamp (below -1e-10 is marked infeasible)
        np.sqrt(e, out=P[k])
        # LSR: phi = atan2(v, u) - atan2(-2, p), t = phi - alpha, q = phi - beta.
        # RSL: phi = atan2(v, u) - atan2(2, p),  t = alpha - phi, q = beta - phi.
        np.arctan2(-2.0 * sgn, P[k], out=f)
        ph -= f
        if sgn > 0:
            np.subtract(ph, al, out=T[k])
            np.subtract(ph, be, out=Q[k])
        else:
            np.subtract(al, ph, out=T[k])
            np.subtract(be, ph, out=Q[k])
    bad[0:2] = False
    _mod2pi(T[0:4], blk[0:4])
    _mod2pi(Q, blk)


def _argmin6(L: F64, key: NDArray[np.int64], best: NDArray[np.int64], word: NDArray[np.intp]) -> None:
    """word <- argmin over the 6 rows of L (L >= 0; +inf allowed).

    ``np.argmin(L, axis=0)`` runs a 6-element loop per column (about 25 ns a
    pair, more than all six words cost).  Non-negative doubles order like
    their int64 bit patterns, so the row index goes into the 3 lowest
    mantissa bits and one row-wise integer min finds both; the keys differ
    from the lengths by < 8 ulps, which only matters between words that tie
    to 1e-15 relative.
    """
    np.bitwise_and(L.view(np.int64), ~np.int64(7), out=key)
    key |= np.arange(6, dtype=np.int64)[:, None]
    np.minimum.reduce(key, axis=0, out=best)
    np.bitwise_and(best, 7, out=word)


def _run(
    start: F64, goal: F64, rho: F64 | float, want_all: bool, want_segments: bool
) -> tuple[F64 | None, F64, NDArray[np.intp], F64 | None]:
    """Word lengths (6, n) if asked (metres, inf = infeasible), the shortest, its word, optionally its (t, p, q)."""
    n = len(start)
    lengths = np.empty((6, n)) if want_all else None
    shortest = np.empty(n)
    word = np.empty(n, dtype=np.intp)
    segs = np.empty((3, n)) if want_segments else None
    w = _Work(min(_CHUNK, max(n, 1)))
    m0 = w.m
    Lbuf = np.empty((6, m0))
    key = np.empty((6, m0), dtype=np.int64)
    best = np.empty(m0, dtype=np.int64)
    flat = np.empty(m0, dtype=np.intp)
    base = np.arange(m0)
    scalar = np.ndim(rho) == 0
    for a in range(0, n, _CHUNK):
        b = min(a + _CHUNK, n)
        m = b - a
        r = rho if scalar else rho[a:b]  # type: ignore[index]
        # Strided column views go straight into the ufuncs: copying them out costs more.
        _words(start[a:b, 0], start[a:b, 1], start[a:b, 2], goal[a:b, 0], goal[a:b, 1], goal[a:b, 2], r, w, m)
        L = lengths[:, a:b] if lengths is not None else Lbuf[:, :m]
        np.add(w.T[:, :m], w.P[:, :m], out=L)
        L += w.Q[:, :m]
        np.maximum(L, 0.0, out=L)  # a degenerate (zero) path can sum to -1e-12 after the snap
        np.copyto(L, np.inf, where=w.bad[:, :m])
        L *= r
        _argmin6(L, key[:, :m], best[:m], word[a:b])
        # Flat index of (word, column) into the (6, chunk) buffers: one take per array.
        np.multiply(word[a:b], m0, out=flat[:m])
        flat[:m] += base[:m]
        if lengths is None:
            np.take(Lbuf, flat[:m], out=shortest[a:b])
        else:
            np.take(lengths, word[a:b] * n + (a + base[:m]), out=shortest[a:b])
        if segs is not None:
            for j, buf in enumerate((w.T, w.P, w.Q)):
                np.take(buf, flat[:m], out=segs[j, a:b])
    if segs is not None:
        # Undo the snap's tiny negatives (>= -6e-13 rad) and scale to metres.
        np.maximum(segs, 0.0, out=segs)
        segs *= rho
        segs = segs.T
    return lengths, shortest, word, segs


def dubins_lengths(start: ArrayLike, goal: ArrayLike, rho: ArrayLike) -> F64:
    """Length of each word, shape (n, 6) in `WORDS` order; ``inf`` where the word does not exist."""
    s, g, r = _inputs(start, goal, rho)
    lengths = _run(s, g, r, True, False)[0]
    assert lengths is not None
    return lengths.T


def shortest_length(start: ArrayLike, goal: ArrayLike, rho: ArrayLike) -> F64:
    """Shortest Dubins length per pair, shape (n,)."""
    s, g, r = _inputs(start, goal, rho)
    return _run(s, g, r, False, False)[1]


# --------------------------------------------------------------------------- paths


@dataclass(frozen=True, eq=False)
class DubinsPaths:
    """n shortest Dubins paths (arrays are read-only).

    ``start`` (n, 3) start poses (math headings); ``word`` (n,) index into
    `WORDS`; ``segments`` (n, 3) segment lengths in metres; ``length`` (n,)
    total; ``rho`` (n,) turn radius.  ``start`` is kept (beyond the word and
    lengths) so that a path can be sampled and its end computed on its own.
    """

    start: F64
    word: NDArray[np.intp]
    segments: F64
    length: F64
    rho: F64

    def __post_init__(self) -> None:
        for a in (self.start, self.word, self.segments, self.length, self.rho):
            a.setflags(write=False)

    def __len__(self) -> int:
        return len(self.word)

    @property
    def turns(self) -> NDArray[np.int8]:
        """(n, 3): +1 left, -1 right, 0 straight per segment."""
        return WORD_TURNS[self.word]

    @property
    def curvatures(self) -> F64:
        """(n, 3) signed curvature of each segment: +-1/rho or 0 (never tighter than the turn radius)."""
        return self.turns / self.rho[:, None]

    def names(self) -> list[str]:
        return [WORDS[k] for k in self.word]


def dubins_shortest(start: ArrayLike, goal: ArrayLike, rho: ArrayLike) -> DubinsPaths:
    """The shortest of the six words for each (start, goal) pair."""
    s, g, r = _inputs(start, goal, rho)
    _, shortest, word, segs = _run(s, g, r, False, True)
    assert segs is not None
    return DubinsPaths(
        start=np.array(s), word=word, segments=np.ascontiguousarray(segs), length=shortest,
        rho=np.broadcast_to(np.asarray(r, dtype=np.float64), (len(s),)).copy(),
    )


def _advance(x: F64, y: F64, h: F64, turn: ArrayLike, ell: F64, rho: F64) -> tuple[F64, F64, F64]:
    """Pose after length `ell` along a segment of direction `turn` from (x, y, h), in closed form.

    Arc: h' = h + turn*ell/rho, x' = x + turn*rho*(sin h' - sin h), y' = y - turn*rho*(cos h' - cos h).
    Straight: x' = x + ell cos h, y' = y + ell sin h.  Evaluated from the
    segment's own start (DESIGN.md): no error accumulates along a path.
    """
    turn = np.asarray(turn, dtype=np.float64)
    h2 = h + turn * ell / rho
    sh, ch, sh2, ch2 = np.sin(h), np.cos(h), np.sin(h2), np.cos(h2)
    straight = turn == 0.0
    tr = turn * rho
    x2 = x + np.where(straight, ell * ch, tr * (sh2 - sh))
    y2 = y + np.where(straight, ell * sh, -tr * (ch2 - ch))
    return x2, y2, h2


def segment_starts(paths: DubinsPaths, start: ArrayLike | None = None) -> F64:
    """Start pose of each segment plus the end pose, shape (n, 4, 3) (headings unwrapped)."""
    s = paths.start if start is None else _poses(start, "start")
    if len(s) != len(paths):
        raise ValueError(f"start has {len(s)} poses for {len(paths)} paths")
    out = np.empty((len(paths), 4, 3))
    out[:, 0] = s
    turns = paths.turns
    x, y, h = s[:, 0], s[:, 1], s[:, 2]
    for k in range(3):
        x, y, h = _advance(x, y, h, turns[:, k], paths.segments[:, k], paths.rho)
        out[:, k + 1, 0], out[:, k + 1, 1], out[:, k + 1, 2] = x, y, h
    return out


def end_pose(start: ArrayLike, paths: DubinsPaths) -> F64:
    """End pose (n, 3) of each path flown from `start`, closed form; heading in [0, 2*pi)."""
    e = segment_starts(paths, start)[:, 3]
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def endpoints_of(paths: DubinsPaths) -> F64:
    """End pose (n, 3) of each path from its own start (equals the goal to rounding)."""
    return end_pose(paths.start, paths)


def sample_all(paths: DubinsPaths, step: float) -> tuple[F64, NDArray[np.intp]]:
    """Points (M, 3) every `step` of arc length along every path, and the path index of each.

    Each path gives s = 0, step, 2 step, ... < length, then its end point
    (a regular sample within 1e-9 * step of the end is replaced by it, so
    the end is never doubled).  Every point is evaluated in closed form from
    the start pose of its own segment; the end point is the closed-form end
    pose, bit for bit the same as `endpoints_of`.  Headings in [0, 2*pi).
    """
    if not step > 0.0:
        raise ValueError("step must be > 0")
    n = len(paths)
    L = paths.length
    regular = np.floor(L / step).astype(np.intp) + 1  # samples at k*step <= L
    last_regular = (regular - 1) * step
    extra = (L - last_regular > 1e-9 * step).astype(np.intp)  # end point beyond the last regular sample
    counts = regular + extra
    idx = np.repeat(np.arange(n), counts)
    first = np.cumsum(counts) - counts
    k = np.arange(len(idx)) - first[idx]
    s = k * step
    is_end = k == counts[idx] - 1
    s[is_end] = L[idx[is_end]]

    seg = paths.segments[idx]
    c1 = seg[:, 0]
    c2 = c1 + seg[:, 1]
    which = (s >= c1).astype(np.intp) + (s >= c2)
    which[is_end] = 2
    cum = np.stack([np.zeros_like(c1), c1, c2], axis=1)
    rows = np.arange(len(idx))
    local = s - cum[rows, which]
    local[is_end] = seg[is_end, 2]  # the end: exactly the last segment's length, as in end_pose
    np.clip(local, 0.0, seg[rows, which], out=local)

    starts = segment_starts(paths)  # (n, 4, 3)
    p0 = starts[idx, which]
    turn = paths.turns[idx, which]
    x, y, h = _advance(p0[:, 0], p0[:, 1], p0[:, 2], turn, local, paths.rho[idx])
    return np.stack([x, y, wrap_angle(h)], axis=1), idx


def sample(paths: DubinsPaths, i: int | None, step: float) -> F64:
    """Points (m, 3) every `step` along path `i` (see `sample_all`); ``i=None``: all paths, concatenated."""
    if i is None:
        return sample_all(paths, step)[0]
    n = len(paths)
    if not -n <= i < n:
        raise IndexError(f"path {i} of {n}")
    i %= n
    one = DubinsPaths(
        start=paths.start[i : i + 1].copy(),
        word=paths.word[i : i + 1].copy(),
        segments=paths.segments[i : i + 1].copy(),
        length=paths.length[i : i + 1].copy(),
        rho=paths.rho[i : i + 1].copy(),
    )
    return sample_all(one, step)[0]


# --------------------------------------------------------------------------- headings along a tour


def _unit(v: F64) -> F64:
    n = np.hypot(v[..., 0], v[..., 1])[..., None]
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0.0)


def bisector_headings(points: ArrayLike) -> F64:
    """Heading (math, [0, 2*pi)) at each waypoint: the bisector of the incoming and outgoing legs.

    First and last waypoints take the first and last leg's direction.  At
    a full reversal the bisector is undefined; the incoming leg's direction
    turned left by 90 degrees is used.  Zero-length legs contribute nothing.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(p)
    if n == 0:
        return np.empty(0)
    if n == 1:
        return np.zeros(1)
    leg = _unit(np.diff(p, axis=0))  # (n-1, 2)
    dirs = np.empty((n, 2))
    dirs[0], dirs[-1] = leg[0], leg[-1]
    inner = leg[:-1] + leg[1:]
    flat = np.hypot(inner[:, 0], inner[:, 1]) < 1e-12
    inner[flat] = np.stack([-leg[:-1][flat, 1], leg[:-1][flat, 0]], axis=1)
    dirs[1:-1] = inner
    return wrap_angle(np.arctan2(dirs[:, 1], dirs[:, 0]))


def tour_length(points: ArrayLike, headings: ArrayLike, rho: float) -> float:
    """Total shortest Dubins length through the waypoints in order with the given headings."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    h = np.asarray(headings, dtype=np.float64).reshape(-1)
    if len(p) < 2:
        return 0.0
    poses = np.column_stack([p, h])
    return float(shortest_length(poses[:-1], poses[1:], rho).sum())


def dp_headings(points: ArrayLike, rho: float, k: int = 36) -> F64:
    """Headings minimising the total Dubins length through the waypoints (a dynamic programme).

    Candidates at each waypoint: k evenly spaced headings plus the
    bisector heading, so the result is never longer than `bisector_headings`
    (DESIGN.md: the bisector is within a fraction of a percent of a
    36-heading DP on hex tours; the DP is the better option).  All
    (k+1)^2 transitions of all stages go to Dubins in one batch; the
    recursion over stages is a (k+1) x (k+1) min per waypoint.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(p)
    if n < 2:
        return bisector_headings(p)
    if k < 1:
        raise ValueError("k must be >= 1")
    cand = np.empty((n, k + 1))
    cand[:, :k] = np.arange(k) * (TWO_PI / k)
    cand[:, k] = bisector_headings(p)
    c = k + 1
    # Pairs (stage i, heading a at i, heading b at i+1), flattened.
    a_pose = np.empty((n - 1, c, c, 3))
    b_pose = np.empty((n - 1, c, c, 3))
    a_pose[..., 0] = p[:-1, 0, None, None]
    a_pose[..., 1] = p[:-1, 1, None, None]
    a_pose[..., 2] = cand[:-1, :, None]
    b_pose[..., 0] = p[1:, 0, None, None]
    b_pose[..., 1] = p[1:, 1, None, None]
    b_pose[..., 2] = cand[1:, None, :]
    cost = shortest_length(a_pose.reshape(-1, 3), b_pose.reshape(-1, 3), rho).reshape(n - 1, c, c)
    best = np.zeros(c)
    back = np.empty((n - 1, c), dtype=np.intp)
    for i in range(n - 1):
        tot = best[:, None] + cost[i]
        back[i] = np.argmin(tot, axis=0)
        best = tot[back[i], np.arange(c)]
    choice = np.empty(n, dtype=np.intp)
    choice[-1] = int(np.argmin(best))
    for i in range(n - 2, -1, -1):
        choice[i] = back[i, choice[i + 1]]
    return wrap_angle(cand[np.arange(n), choice])
