"""Deterministic link fault injection, sans I/O.

A `FaultyChannel` is one direction of one link: frames go in with
``submit(frame, now)`` and come out of ``due(now)`` when their delivery time
has come. No sockets, no sleeping, no clock: the caller passes ``now`` and
asks `next_deadline` when to come back.

Determinism: every submitted frame (on an active config) consumes exactly
`_DRAWS_PER_FRAME` uniform numbers from the generator, in one call and in a
fixed order, whatever the frame's length and whichever faults fire. So a
seed gives the same faults for the same frame sequence, and changing one
probability moves the threshold a draw is compared with, not the stream
every later frame sees.

Faults are independent per frame (no burst model): loss, duplication,
corruption (1-3 bytes of a copy XORed with a non-zero value) and reordering
(the frame is held back and delivered right after the next one). Latency
and jitter delay frames but never reorder them: delivery times are kept
monotone, so only the reorder fault changes the order.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["ChannelStats", "FaultConfig", "FaultyChannel", "REORDER_FALLBACK_S"]

# A held-back frame with no successor is released after latency + this.
REORDER_FALLBACK_S = 0.050

# Draw layout per frame, one rng.random(_DRAWS_PER_FRAME) call.
_LOSS, _DUP, _CORRUPT, _REORDER, _JITTER, _JITTER_DUP, _NFLIP = range(7)
_POS = 7  # 3 draws: byte positions
_XOR = 10  # 3 draws: XOR values
_DRAWS_PER_FRAME = 13
_MAX_FLIPS = 3


@dataclass(frozen=True)
class FaultConfig:
    """Probabilities in [0, 1] per frame; times in milliseconds."""

    loss: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    corrupt: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "dup", "reorder", "corrupt"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability, got {value}")
        if self.latency_ms < 0 or self.jitter_ms < 0:
            raise ValueError("latency_ms and jitter_ms must be >= 0")

    def active(self) -> bool:
        return any((self.loss, self.dup, self.reorder, self.latency_ms, self.jitter_ms, self.corrupt))


@dataclass
class ChannelStats:
    submitted: int = 0
    delivered: int = 0
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0


def _corrupt(frame: bytes, draws: np.ndarray) -> bytes:
    """Flip 1-3 distinct bytes of a copy of ``frame``."""
    length = len(frame)
    n = min(1 + int(draws[_NFLIP] * _MAX_FLIPS), _MAX_FLIPS, length)
    out = bytearray(frame)
    chosen: list[int] = []
    for k in range(n):
        # Sampling without replacement: pick among the length - k bytes not
        # chosen yet, then step over the chosen ones.
        pos = min(int(draws[_POS + k] * (length - k)), length - k - 1)
        for c in sorted(chosen):
            if pos >= c:
                pos += 1
        chosen.append(pos)
        out[pos] ^= 1 + min(int(draws[_XOR + k] * 255), 254)  # never 0: the byte must change
    return bytes(out)


class FaultyChannel:
    """One direction of one link. Frames go in with submit(frame, now);
    deliveries come out with due(now)."""

    def __init__(self, config: FaultConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._active = config.active()
        self._latency = config.latency_ms / 1000.0
        self._jitter = config.jitter_ms / 1000.0
        # (delivery time, frame), delivery times non-decreasing.
        self._queue: deque[tuple[float, bytes]] = deque()
        self._last_time = -float("inf")
        # Frames held back by the reorder fault (original and its duplicate)
        # and the time they go anyway if no next frame comes.
        self._held: list[bytes] = []
        self._held_deadline = 0.0
        self.stats = ChannelStats()

    # ------------------------------------------------------------------ api

    def submit(self, frame: bytes, now: float) -> None:
        self.stats.submitted += 1
        if not self._active:
            # Fast path: no draws, delivered at once.
            self._schedule(now, frame)
            return
        if self._held and now >= self._held_deadline:
            self._release_held(self._held_deadline)
        draws = self._rng.random(_DRAWS_PER_FRAME)
        cfg = self.config
        if draws[_LOSS] < cfg.loss:
            self.stats.lost += 1
            if self._held:
                # The held frame goes "right after" the one that was lost.
                self._release_held(self._delivery_time(now, draws[_JITTER]))
            return
        copies = [frame]
        if draws[_CORRUPT] < cfg.corrupt and frame:
            copies[0] = _corrupt(frame, draws)
            self.stats.corrupted += 1
        if draws[_DUP] < cfg.dup:
            # The duplicate is a clean copy: a second transmission is
            # corrupted (or not) independently, and we keep it simple.
            copies.append(frame)
            self.stats.duplicated += 1
        if draws[_REORDER] < cfg.reorder and not self._held:
            # Held back until the next frame has been scheduled. While a
            # frame is held, the next one is its swap partner and is sent
            # normally (so reorder = 1 swaps pairs: B A D C ...), which is
            # why the held fraction is reorder / (1 + reorder).
            self.stats.reordered += 1
            self._held = copies
            self._held_deadline = now + self._latency + REORDER_FALLBACK_S
            return
        t = self._delivery_time(now, draws[_JITTER])
        self._schedule(t, copies[0])
        if len(copies) > 1:
            self._schedule(self._delivery_time(now, draws[_JITTER_DUP]), copies[1])
        if self._held:
            self._release_held(t)

    def due(self, now: float) -> list[bytes]:
        if self._held and now >= self._held_deadline:
            self._release_held(self._held_deadline)
        out: list[bytes] = []
        queue = self._queue
        while queue and queue[0][0] <= now:
            out.append(queue.popleft()[1])
        self.stats.delivered += len(out)
        return out

    def next_deadline(self) -> float | None:
        candidates = []
        if self._queue:
            candidates.append(self._queue[0][0])
        if self._held:
            candidates.append(self._held_deadline)
        return min(candidates) if candidates else None

    @property
    def pending(self) -> int:
        return len(self._queue) + len(self._held)

    # -------------------------------------------------------------- helpers

    def _delivery_time(self, now: float, u: float) -> float:
        jitter = (2.0 * u - 1.0) * self._jitter if self._jitter else 0.0
        return max(now, now + self._latency + jitter)

    def _schedule(self, t: float, frame: bytes) -> None:
        # Monotone delivery times: jitter delays frames but never overtakes.
        t = max(t, self._last_time)
        self._last_time = t
        self._queue.append((t, frame))

    def _release_held(self, t: float) -> None:
        held, self._held = self._held, []
        for frame in held:
            self._schedule(t, frame)
