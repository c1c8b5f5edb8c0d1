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
from array import array

import numpy as np

from gcs.estimation.ekf import Pose
from gcs.estimation.frames import LocalFrame

__all__ = ["COLUMNS", "TrackLog"]

COLUMNS = ("sysid", "t_s", "lon", "lat", "alt_m", "x_m", "y_m", "z_m", "heading_deg", "vx_mps", "vy_mps",
           "vz_mps", "sigma_x_m", "sigma_y_m", "sigma_z_m", "sigma_heading_deg")


# what a row keeps of a `Pose`, in this order (the CSV's columns are made from them at the end)
_KEPT = ("sysid", "t", "x", "y", "z", "psi", "vx", "vy", "vz", "var_x", "var_y", "var_z", "var_psi")


class TrackLog:
    """Pose samples of many vehicles, at most one per vehicle per ``step_s`` of its own time.

    Kept as columns of doubles, about 110 bytes a row: `Pose` objects (two 3x3 arrays each) took
    560 (tracemalloc), and an hour of 100 vehicles at 5 Hz is 1.8 million rows."""

    def __init__(self, step_s: float = 0.2) -> None:
        if not (math.isfinite(step_s) and step_s >= 0.0):
            raise ValueError(f"TrackLog step_s must be finite and >= 0, got {step_s!r}")
        self.step_s = step_s
        self._last: dict[int, float] = {}
        self._cols = {name: array("d") for name in _KEPT}

    def __len__(self) -> int:
        return len(self._cols["t"])

    def due(self, sysid: int, t: float) -> bool:
        """Whether a pose of ``sysid`` at ``t`` would be kept (cheap: ask before computing the pose).
        A time before the last row's is a reboot (its clock restarted): kept, and counted from."""
        last = self._last.get(sysid)
        # (1 us short of a step is a step: 0.4 + 0.2 is 0.6000000000000001, and stamps are ms.)  Never the
        # last row's time again: with step 0 the fixes of one instant (GLOBAL_POSITION_INT, GPS_RAW_INT,
        # LOCAL_POSITION_NED) wrote the same row three times, and time columns must increase.
        return last is None or (t > last + 1e-6 and t >= last + self.step_s - 1e-6) or t < last - 1e-6

    def offer(self, sysid: int, pose: Pose) -> bool:
        """Keep ``pose`` if it is `due`; whether it was."""
        if not self.due(sysid, pose.t):
            return False
        self._last[sysid] = pose.t
        c, cov = self._cols, pose.cov
        for name, v in (("sysid", sysid), ("t", pose.t), ("x", pose.x), ("y", pose.y), ("z", pose.z),
                        ("psi", pose.psi), ("vx", pose.vx), ("vy", pose.vy), ("vz", pose.vz),
                        ("var_x", cov[0, 0]), ("var_y", cov[1, 1]), ("var_z", pose.var_z),
                        ("var_psi", cov[2, 2])):
            c[name].append(float(v))
        return True

    def csv(self, frame: LocalFrame | None, datum: float | None) -> str:
        """The rows as CSV with a header; lon/lat from ``frame`` and the MSL altitude from ``datum``
        (the altitude a pose's z = 0 stands for), empty where either is unknown."""
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(COLUMNS)
        if not len(self):
            return out.getvalue()
        c = {name: np.frombuffer(col, dtype=np.float64) for name, col in self._cols.items()}
        lonlat = frame.lonlat(np.column_stack([c["x"], c["y"]])) if frame is not None else \
            np.full((len(self), 2), math.nan)
        alt = c["z"] + datum if datum is not None else np.full(len(self), math.nan)
        heading = (90.0 - np.degrees(c["psi"])) % 360.0
        sx, sy, sz = np.sqrt(c["var_x"]), np.sqrt(c["var_y"]), np.sqrt(c["var_z"])
        spsi = np.degrees(np.sqrt(c["var_psi"]))
        for k in range(len(self)):
            w.writerow((int(c["sysid"][k]), _f(c["t"][k], 3), _f(lonlat[k, 0], 7), _f(lonlat[k, 1], 7),
                        _f(alt[k], 2), _f(c["x"][k], 2), _f(c["y"][k], 2), _f(c["z"][k], 2), _f(heading[k], 2),
                        _f(c["vx"][k], 2), _f(c["vy"][k], 2), _f(c["vz"][k], 2), _f(sx[k], 2), _f(sy[k], 2),
                        _f(sz[k], 2), _f(spsi[k], 3)))
        return out.getvalue()


def _f(v: float, digits: int) -> str:
    if not math.isfinite(v):
        return ""  # NaN: the filter has no value there
    text = f"{v:.{digits}f}"
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text  # "-0.00" is 0.00
