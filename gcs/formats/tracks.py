"""The EKF tracks file: each vehicle's filtered pose, a row per step of its message time (CSV).

``gcs replay`` writes it as ``tracks.csv`` (docs/formats.md has the
columns).  Rows are the filter's pose right after a position message, at
most one per vehicle per ``step_s`` of that vehicle's time, so the file
is what the map was built from: the same tlog gives the same rows.  A
value the filter does not have (an altitude never heard) is an empty
field, never a made-up number.
"""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from gcs.estimation.ekf import Pose
from gcs.estimation.frames import LocalFrame

__all__ = ["COLUMNS", "TrackLog"]

COLUMNS = ("sysid", "t_s", "lon", "lat", "alt_m", "x_m", "y_m", "z_m", "heading_deg", "vx_mps", "vy_mps",
           "vz_mps", "sigma_x_m", "sigma_y_m", "sigma_z_m", "sigma_heading_deg")


class TrackLog:
    """Pose samples of many vehicles, at most one per vehicle per ``step_s`` of its own time."""

    def __init__(self, step_s: float = 0.2) -> None:
        if not (math.isfinite(step_s) and step_s >= 0.0):
            raise ValueError(f"TrackLog step_s must be finite and >= 0, got {step_s!r}")
        self.step_s = step_s
        self._last: dict[int, float] = {}
        self._rows: list[tuple[int, Pose]] = []

    def __len__(self) -> int:
        return len(self._rows)

    def due(self, sysid: int, t: float) -> bool:
        """Whether a pose of ``sysid`` at ``t`` would be kept (cheap: ask before computing the pose).
        A time before the last row's is a reboot (its clock restarted): kept, and counted from."""
        last = self._last.get(sysid)
        # (1 us short of a step is a step: 0.4 + 0.2 is 0.6000000000000001, and stamps are ms)
        return last is None or t >= last + self.step_s - 1e-6 or t < last

    def offer(self, sysid: int, pose: Pose) -> bool:
        """Keep ``pose`` if it is `due`; whether it was."""
        if not self.due(sysid, pose.t):
            return False
        self._last[sysid] = pose.t
        self._rows.append((sysid, pose))
        return True

    def csv(self, frame: LocalFrame | None, datum: float | None) -> str:
        """The rows as CSV with a header; lon/lat from ``frame`` and the MSL altitude from ``datum``
        (the altitude a pose's z = 0 stands for), empty where either is unknown."""
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(COLUMNS)
        if not self._rows:
            return out.getvalue()
        xy = np.array([(p.x, p.y) for _, p in self._rows], dtype=np.float64)
        lonlat = frame.lonlat(xy) if frame is not None else np.full((len(xy), 2), math.nan)
        for (sysid, p), (lon, lat) in zip(self._rows, lonlat.tolist(), strict=True):
            alt = p.z + datum if datum is not None else math.nan
            w.writerow((sysid, _f(p.t, 3), _f(lon, 7), _f(lat, 7), _f(alt, 2), _f(p.x, 2), _f(p.y, 2),
                        _f(p.z, 2), _f((90.0 - math.degrees(p.psi)) % 360.0, 2), _f(p.vx, 2), _f(p.vy, 2),
                        _f(p.vz, 2), _f(math.sqrt(p.cov[0, 0]), 2), _f(math.sqrt(p.cov[1, 1]), 2),
                        _f(math.sqrt(p.var_z), 2), _f(math.degrees(math.sqrt(p.cov[2, 2])), 3)))
        return out.getvalue()


def _f(v: float, digits: int) -> str:
    return f"{v:.{digits}f}" if math.isfinite(v) else ""
