"""Estimation: range returns turned into points per second, and the filter's cost per position + attitude pair.

(a) ``range_points_per_s``: N DISTANCE_SENSOR returns given as the raw
    message fields of many messages (distance cm, limits, orientation
    enum or CUSTOM quaternion, covariance) through
    `distance_sensor_polar` and `polar_to_points` with per-return pose
    covariances: the batched numpy path.  Goal: >= 200,000 returns/s.
(b) ``tracker_returns_per_s``: the same work from pymavlink message
    objects through `FleetTracker.feed` (validation, grouping by time, the
    pose at each group, conversion in batches of 4096), a 50-vehicle
    stream of 16 beams + position + attitude at 10 Hz.  This one pays the
    Python cost per message; it is here so that (a) is not mistaken for
    the end-to-end rate.
(c) ``ekf_update_us``: microseconds per GLOBAL_POSITION_INT + ATTITUDE
    pair through `FleetTracker.feed` (ingest, predict, two filterpy
    updates with their innovation gates).

Best of REPEAT runs each.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from gcs.estimation.frames import LocalFrame
from gcs.estimation.range_points import distance_sensor_polar, polar_to_points
from gcs.estimation.tracker import FleetTracker, TrackerSettings
from gcs.protocol.dialect import mavlink as M

REPEAT = int(os.environ.get("ESTIMATION_REPEAT", "5"))
N_RETURNS = 200_000
VEHICLES = 50
SECONDS = 4.0
BEAMS = 16
FRAME = LocalFrame(8.55, 47.4, 440.0)


def raw_fields(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    orient = rng.integers(0, 8, n)
    custom = rng.random(n) < 0.5  # half the beams at odd angles: CUSTOM with the quaternion
    ang = rng.uniform(0, 2 * math.pi, n)
    orient[custom] = M.MAV_SENSOR_ROTATION_CUSTOM
    q = np.stack([np.cos(ang / 2), np.zeros(n), np.zeros(n), np.sin(ang / 2)], axis=1)
    hit = rng.random(n) < 0.3
    d = np.where(hit, rng.integers(20, 12000, n), 12000)
    A = rng.normal(size=(n, 3, 3)) * np.array([1.0, 1.0, 0.01])[None, :, None]
    P = A @ A.transpose(0, 2, 1) + np.diag([4.0, 4.0, 1e-4])
    return {"d": d, "orient": orient, "q": q, "P": P, "x": rng.uniform(-500, 500, n), "y": rng.uniform(-500, 500, n),
            "psi": rng.uniform(-math.pi, math.pi, n)}


def batch(f: dict[str, np.ndarray]) -> int:
    beta, r, hit, sr, sb, valid = distance_sensor_polar(f["d"], 20, 12000, f["orient"], f["q"], 25)
    out = polar_to_points(0.0, 1, f["x"], f["y"], f["psi"], f["P"], r, beta, sr, sb, hit)
    assert valid.all()
    return len(out)


def stream(vehicles: int = VEHICLES, seconds: float = SECONDS) -> tuple[list[tuple[int, object]], int, int]:
    """(sysid, message) in arrival order, and the count of DISTANCE_SENSOR and position+attitude pairs."""
    msgs: list[tuple[int, object]] = []
    n_ds = n_pairs = 0
    rng = np.random.default_rng(1)
    for k in range(int(seconds * 10)):
        ms = 1000 + k * 100
        for s in range(1, vehicles + 1):
            a = k * 0.01 + s
            x, y = 300 * math.cos(a), 300 * math.sin(a)
            lon, lat = FRAME.to_lonlat(x, y)
            msgs.append((s, M.MAVLink_global_position_int_message(ms, int(float(lat) * 1e7), int(float(lon) * 1e7),
                                                                   470000, 30000, 1500, 0, 0, 9000)))
            msgs.append((s, M.MAVLink_attitude_message(ms, 0.0, 0.0, 0.01 * k, 0.0, 0.0, 0.1)))
            n_pairs += 1
            for b in range(BEAMS):
                hit = rng.random() < 0.3
                orient = b // 2 if b % 2 == 0 else M.MAV_SENSOR_ROTATION_CUSTOM
                half = math.radians(22.5 * b) / 2
                msgs.append((s, M.MAVLink_distance_sensor_message(
                    ms, 20, 12000, int(rng.integers(200, 11999)) if hit else 12000, M.MAV_DISTANCE_SENSOR_LASER, b,
                    orient, 25, 0.39, 0.017, [math.cos(half), 0.0, 0.0, math.sin(half)], 100)))
                n_ds += 1
    return msgs, n_ds, n_pairs


def run() -> Iterator[dict]:
    f = raw_fields(N_RETURNS)
    best = math.inf
    for _ in range(REPEAT):
        t0 = time.perf_counter()
        n = batch(f)
        best = min(best, time.perf_counter() - t0)
    assert n == N_RETURNS
    yield {"name": "range_points_per_s", "value": round(N_RETURNS / best), "unit": "returns/s",
           "goal": ">= 200000", "returns": N_RETURNS, "repeat": REPEAT}

    msgs, n_ds, _ = stream()
    best = math.inf
    for _ in range(REPEAT):
        tr = FleetTracker(FRAME, TrackerSettings(min_batch=4096))
        got = 0
        t0 = time.perf_counter()
        for sysid, m in msgs:
            out = tr.feed(sysid, m)
            if out is not None:
                got += len(out)
        got += len(tr.flush())
        best = min(best, time.perf_counter() - t0)
    assert got == n_ds, (got, n_ds)
    yield {"name": "tracker_returns_per_s", "value": round(n_ds / best), "unit": "returns/s",
           "messages": len(msgs), "vehicles": VEHICLES, "note": "from message objects, all messages included",
           "repeat": REPEAT}

    pairs = [(s, m) for s, m in msgs if m.get_type() in ("GLOBAL_POSITION_INT", "ATTITUDE")]
    best = math.inf
    for _ in range(REPEAT):
        tr = FleetTracker(FRAME)
        t0 = time.perf_counter()
        for sysid, m in pairs:
            tr.feed(sysid, m)
        best = min(best, time.perf_counter() - t0)
    assert all(tr.pose(s) is not None for s in range(1, VEHICLES + 1))
    yield {"name": "ekf_update_us", "value": round(best / (len(pairs) / 2) * 1e6, 1), "unit": "us/pair",
           "pairs": len(pairs) // 2, "note": "GLOBAL_POSITION_INT + ATTITUDE through FleetTracker.feed",
           "repeat": REPEAT}


if __name__ == "__main__":
    import json

    for fig in run():
        print(json.dumps(fig))
