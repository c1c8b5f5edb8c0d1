"""FaultyChannel: statistics, determinism, ordering, fast path."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_stub.faults import REORDER_FALLBACK_S, ChannelStats, FaultConfig, FaultyChannel

N = 20_000


def frames(n: int = N) -> list[bytes]:
    # Sequence number up front so tests can tell frames apart after faults.
    return [i.to_bytes(4, "little") + bytes([i % 251]) * (8 + i % 40) for i in range(n)]


def run(config: FaultConfig, seed: int, data: list[bytes], dt: float = 0.001) -> tuple[list[tuple[float, bytes]], ChannelStats]:
    """Submit one frame every dt, poll at every step; ((delivery time, frame)s, stats)."""
    ch = FaultyChannel(config, np.random.default_rng(seed))
    out: list[tuple[float, bytes]] = []
    now = 0.0
    for i, frame in enumerate(data):
        now = i * dt
        ch.submit(frame, now)
        out += [(now, f) for f in ch.due(now)]
    while (deadline := ch.next_deadline()) is not None:
        out += [(deadline, f) for f in ch.due(deadline)]
    assert ch.pending == 0
    return out, ch.stats


def seqs(delivered: list[tuple[float, bytes]]) -> list[int]:
    return [int.from_bytes(f[:4], "little") for _, f in delivered]


def within(count: int, p: float, n: int = N, sigmas: float = 5.0) -> bool:
    return abs(count - p * n) <= sigmas * np.sqrt(n * p * (1 - p)) + 1


def test_zero_config_fast_path() -> None:
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    ch = FaultyChannel(FaultConfig(), rng)
    assert not FaultConfig().active()
    for i, f in enumerate(frames(100)):
        ch.submit(f, 5.0 + i)
        assert ch.due(5.0 + i) == [f]
    assert rng.bit_generator.state == state  # no draws at all
    assert ch.next_deadline() is None
    assert (ch.stats.submitted, ch.stats.delivered) == (100, 100)


def test_config_validation_and_active() -> None:
    assert FaultConfig(latency_ms=1).active() and FaultConfig(loss=0.1).active()
    with pytest.raises(ValueError):
        FaultConfig(loss=1.5)
    with pytest.raises(ValueError):
        FaultConfig(jitter_ms=-1)


def test_loss_rate() -> None:
    data = frames()
    got, st = run(FaultConfig(loss=0.1), 7, data)
    assert within(st.lost, 0.1)
    assert len(got) == st.delivered == N - st.lost
    assert seqs(got) == sorted(seqs(got))  # loss alone never reorders
    assert all(f == data[s] for s, (_, f) in zip(seqs(got), got))


def test_dup_rate() -> None:
    got, st = run(FaultConfig(dup=0.05), 8, frames())
    assert within(st.duplicated, 0.05)
    assert len(got) == N + st.duplicated
    s = seqs(got)
    assert s == sorted(s) and len(set(s)) == N


def test_corrupt_rate_and_extent() -> None:
    data = frames()
    got, st = run(FaultConfig(corrupt=0.05), 9, data)
    assert within(st.corrupted, 0.05)
    assert len(got) == N
    flipped = []
    for i, (_, f) in enumerate(got):  # no reorder: index == submission order
        orig = data[i]
        assert len(f) == len(orig)
        diff = sum(a != b for a, b in zip(f, orig))
        if diff:
            flipped.append(diff)
    assert len(flipped) == st.corrupted
    assert set(flipped) <= {1, 2, 3} and set(flipped) == {1, 2, 3}
    assert data == frames()  # corruption works on copies


def test_reorder_rate_and_shape() -> None:
    p = 0.05
    got, st = run(FaultConfig(reorder=p), 10, frames())
    # A frame is held only when none is held already: fraction p / (1 + p).
    assert within(st.reordered, p / (1 + p))
    s = seqs(got)
    assert sorted(s) == list(range(N))
    swaps = [i for i in range(N - 1) if s[i] > s[i + 1]]
    assert len(swaps) == st.reordered
    # Each held frame comes right after its successor: adjacent swaps only.
    assert all(s[i] == s[i + 1] + 1 for i in swaps)


def test_reorder_one_swaps_pairs_and_fallback_releases() -> None:
    ch = FaultyChannel(FaultConfig(reorder=1.0), np.random.default_rng(0))
    for i in range(6):
        ch.submit(bytes([i]), 0.0)
    assert [f[0] for f in ch.due(0.0)] == [1, 0, 3, 2, 5, 4]
    ch = FaultyChannel(FaultConfig(reorder=1.0, latency_ms=10), np.random.default_rng(0))
    ch.submit(b"alone", 1.0)
    assert ch.due(1.0) == []
    assert ch.next_deadline() == pytest.approx(1.0 + 0.010 + REORDER_FALLBACK_S)
    assert ch.due(1.05) == []
    assert ch.due(1.0 + 0.010 + REORDER_FALLBACK_S) == [b"alone"]


def test_combined_faults_account_for_every_frame() -> None:
    cfg = FaultConfig(loss=0.05, dup=0.05, reorder=0.05, corrupt=0.05, latency_ms=20, jitter_ms=5)
    got, st = run(cfg, 11, frames())
    assert st.submitted == N
    assert st.delivered == len(got) == N - st.lost + st.duplicated
    for count, p in ((st.lost, 0.05), (st.duplicated, 0.05 * 0.95), (st.corrupted, 0.05 * 0.95)):
        assert within(count, p)


def test_determinism_by_seed() -> None:
    cfg = FaultConfig(loss=0.1, dup=0.1, reorder=0.1, corrupt=0.1, latency_ms=30, jitter_ms=20)
    data = frames(5000)
    a, b, c = run(cfg, 42, data)[0], run(cfg, 42, data)[0], run(cfg, 43, data)[0]
    assert a == b
    assert a != c


def test_draws_do_not_depend_on_frame_length() -> None:
    # Same seed, frames of other lengths: the same frames are lost and the
    # same ones corrupted (no latency: delivery time tells the frame).
    cfg = FaultConfig(loss=0.3, corrupt=0.3)
    short = [bytes(4) for _ in range(2000)]
    long = [bytes(4 + i % 300) for i in range(2000)]

    def fate(data: list[bytes]) -> list[tuple[int, bool]]:
        got, _ = run(cfg, 5, data)
        return [(round(t / 0.001), any(f)) for t, f in got]

    assert fate(short) == fate(long)


def test_latency_and_jitter_keep_order() -> None:
    cfg = FaultConfig(latency_ms=50, jitter_ms=30)
    ch = FaultyChannel(cfg, np.random.default_rng(3))
    submitted: dict[int, float] = {}
    delivered: list[tuple[int, float]] = []
    t = 0.0
    step = 0.0005
    for i in range(4000):
        t = i * step
        ch.submit(i.to_bytes(4, "little"), t)
        submitted[i] = t
        delivered += [(int.from_bytes(f, "little"), t) for f in ch.due(t)]
    while (deadline := ch.next_deadline()) is not None:
        delivered += [(int.from_bytes(f, "little"), deadline) for f in ch.due(deadline)]
    order = [i for i, _ in delivered]
    assert order == list(range(4000))  # jitter alone never reorders
    delays = [when - submitted[i] for i, when in delivered]
    assert min(delays) >= 0.050 - 0.030 - step
    assert max(delays) <= 0.050 + 0.030 + step
    assert np.mean(delays) > 0.045  # not everything squeezed to the minimum


def test_latency_zero_jitter_exact() -> None:
    ch = FaultyChannel(FaultConfig(latency_ms=20), np.random.default_rng(0))
    ch.submit(b"a", 1.0)
    assert ch.due(1.0199) == []
    assert ch.next_deadline() == pytest.approx(1.02)
    assert ch.due(1.02) == [b"a"]
