"""The EKF tracks file of `gcs replay` (gcs/formats/tracks.py)."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from gcs.estimation.ekf import Pose
from gcs.estimation.frames import LocalFrame
from gcs.formats.tracks import COLUMNS, TrackLog

FRAME = LocalFrame(8.55, 47.4, 400.0)


def _pose(t: float, x: float = 0.0, z: float = math.nan, var_z: float = math.nan) -> Pose:
    cov = np.diag([4.0, 9.0, math.radians(2.0) ** 2])
    return Pose(t, x, 0.0, math.pi / 2, 1.0, 2.0, cov, cov, z=z, vz=0.5 if math.isfinite(z) else math.nan,
                var_z=var_z)


def test_one_row_per_step_of_each_vehicles_time_and_a_reboot_starts_again() -> None:
    log = TrackLog(0.5)
    kept = [log.offer(1, _pose(t)) for t in (1.0, 1.2, 1.5, 1.9, 2.0)]
    assert kept == [True, False, True, False, True]
    assert log.offer(2, _pose(1.2))  # its own clock
    assert log.offer(1, _pose(0.1))  # vehicle 1 rebooted: its clock restarted
    assert len(log) == 5
    with pytest.raises(ValueError):
        TrackLog(math.nan)


def test_the_csv_has_the_columns_units_and_empty_fields_for_what_the_filter_does_not_have() -> None:
    log = TrackLog(0.0)
    log.offer(1, _pose(1.0, x=100.0))  # no altitude yet
    log.offer(1, _pose(1.1, x=101.0, z=30.0, var_z=0.25))
    rows = list(csv.DictReader(io.StringIO(log.csv(FRAME, datum=420.0))))
    assert tuple(rows[0]) == COLUMNS and len(rows) == 2
    a, b = rows
    lon, _ = FRAME.to_lonlat(100.0, 0.0)
    assert float(a["lon"]) == pytest.approx(float(lon), abs=1e-7) and float(a["lat"]) == pytest.approx(47.4, abs=1e-6)
    assert a["alt_m"] == a["z_m"] == a["vz_mps"] == a["sigma_z_m"] == ""
    assert float(b["alt_m"]) == 450.0 and float(b["z_m"]) == 30.0 and float(b["sigma_z_m"]) == 0.5
    assert float(a["heading_deg"]) == 0.0  # math pi/2 is north
    assert (float(a["sigma_x_m"]), float(a["sigma_y_m"]), float(a["sigma_heading_deg"])) == (2.0, 3.0, 2.0)
    no_datum = list(csv.DictReader(io.StringIO(log.csv(FRAME, datum=None))))
    assert no_datum[1]["alt_m"] == "" and no_datum[1]["z_m"] == "30.00"
    assert TrackLog().csv(None, None) == ",".join(COLUMNS) + "\n"
