"""The MAVLink output's link in these tests: a real :class:`ArduSubLink` on a pymavlink ``udpout`` connection,
not started (no reader, no heartbeat thread) and taken as connected, so a test decides what the link knows
(firmware, clock offset) and reads the bytes the output sends on a pymavlink peer."""

from __future__ import annotations

import os
import sys
from typing import Any

os.environ["MAVLINK20"] = "1"

from drivers.ardusub import mav  # noqa: E402
from drivers.ardusub.link import CONNECTED, ArduSubLink  # noqa: E402
from onboard.clock import ManualClock  # noqa: E402
from onboard.config import AutopilotConfig  # noqa: E402


class UdpLink(ArduSubLink):
    """An ArduSubLink whose autopilot is taken as present with its clock known (``blocker`` says otherwise)."""

    has_odometry: bool | None = None  # set by a test (the real link derives it from AUTOPILOT_VERSION)
    blocker: str | None = None

    def __init__(self, url: str, source_system: int = 1, source_component: int = 197) -> None:
        conn = mav.open_connection(url, source_system, source_component)
        module = sys.modules.get(type(conn.mav).__module__)
        if getattr(module, "WIRE_PROTOCOL_VERSION", "1.0") != "2.0":
            raise ValueError("the pymavlink connection is MAVLink 1: set MAVLINK20=1 before importing pymavlink")
        super().__init__(
            AutopilotConfig(endpoint=url, source_system=source_system, source_component=source_component),
            ManualClock(0),
            connection=conn,
        )
        self.state = CONNECTED

    @property
    def conn(self) -> Any:
        return self._conn

    def output_blocker(self, need_version: bool = False) -> str | None:
        return self.blocker

    def close(self) -> None:
        self._close()
