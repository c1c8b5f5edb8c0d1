"""Live estimation and mapping on a running `Fleet`: every received message into a `MappingSession`.

    async with Fleet(settings) as fleet:
        mapper = LiveMapper.attach(fleet, home=(lon, lat, alt))
        ...
        fc = mapper.map_geojson()     # DESIGN.md map file, as of the latest fusion (every 10 s)
        pose = mapper.pose(3)         # vehicle 3's EKF pose and covariance
        mapper.fuse(final=True)       # at the end: refit what changed and polish

It subscribes to the fleet's router, so it sees what the tlog records, in
the same order: `gcs replay` of that tlog rebuilds the same map, and the
same intermediate maps (the session refits at the vehicles' waypoints and
fuses every 10 s of *message* time, never on the wall clock).  The
session is pure and cheap per message (about 12 us: the EKF step or a
range reading queued); a refit is 10-30 ms, at waypoints.
"""

from __future__ import annotations

import logging
from typing import Any

from gcs.estimation.ekf import Pose
from gcs.estimation.frames import LocalFrame
from gcs.mapping.session import MappingSession, SessionSettings

__all__ = ["LiveMapper"]

_log = logging.getLogger(__name__)


class LiveMapper:
    def __init__(self, session: MappingSession) -> None:
        self.session = session
        self.errors = 0

    @classmethod
    def attach(cls, fleet: Any, *, home: tuple[float, float, float] | None = None,
               settings: SessionSettings = SessionSettings()) -> LiveMapper:
        """Start mapping everything ``fleet`` receives from now on (``home``: the local frame's origin)."""
        mapper = cls(MappingSession(LocalFrame(*home) if home is not None else None, settings))
        fleet.router.subscribe(mapper._on_message)
        return mapper

    def _on_message(self, msg: Any, link: Any) -> None:
        try:
            self.session.feed(msg.get_srcSystem(), msg)
        except Exception:  # noqa: BLE001 - a mapping bug must not take the link down; it is counted
            self.errors += 1
            if self.errors == 1:  # said once, with the traceback; the count shows the rest
                _log.warning("live mapping failed on a %s (counted, link unaffected)", type(msg).__name__,
                             exc_info=True)

    def pose(self, sysid: int, t: float | None = None) -> Pose | None:
        return self.session.tracker.pose(sysid, t)

    def fuse(self, *, final: bool = False) -> list[int]:
        return self.session.fuse(final=final)

    def map_geojson(self) -> dict[str, Any]:
        return self.session.map_geojson()
