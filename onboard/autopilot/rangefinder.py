"""The DVL altitude to ArduSub as ``DISTANCE_SENSOR`` (132), as the BlueOS Water Linked DVL extension does.

ArduSub takes a MAVLink rangefinder (``RNGFND1_TYPE = 10``) pointing down and shows it as the
altitude in QGroundControl and Cockpit. One message per valid DVL report (``dvl/velocity`` with
``valid`` and ``altitude_m`` above ``rangefinder.min_distance_m``), thinned to
``rangefinder.rate_hz``: distances in centimetres, orientation ``MAV_SENSOR_ROTATION_PITCH_270``
(down), type ultrasound (acoustic), covariance 255 (unknown). Invalid, non-finite or
out-of-range altitudes are not sent (counted), so the autopilot never sees a stale or NaN range:
ArduPilot marks the rangefinder unhealthy when the messages stop.

``rangefinder.distance_sensor = "auto"`` sends unless the Water Linked DVL extension runs on the
vehicle (it sends its own DISTANCE_SENSOR): :func:`water_linked_extension_running` asks it once at
start (``rangefinder.wl_extension_url``, local HTTP, 0.5 s).

Reference: [bluerobotics/BlueOS-Water-Linked-DVL: dvl-a50/dvl.py] (altitude in cm, PITCH_270,
max 5000 cm) and [mavlink/mavlink: common.xml] DISTANCE_SENSOR.
"""

from __future__ import annotations

import json
import logging
import math
import time
import urllib.error
import urllib.request
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from onboard.config import OasisConfig

log = logging.getLogger("oasis.autopilot.rangefinder")
SENSOR_ID = 1
COVARIANCE_UNKNOWN = 255


def water_linked_extension_running(url: str, timeout_s: float = 0.5) -> bool:
    """Whether the BlueOS Water Linked DVL extension answers its ``/register_service`` at ``url``."""
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as resp:
            info = json.loads(resp.read(65536).decode("utf-8", "replace"))
    except (urllib.error.URLError, OSError, ValueError):
        return False
    text = (
        " ".join(str(info.get(k, "")) for k in ("name", "description", "company")).lower()
        if isinstance(info, dict)
        else ""
    )
    return "dvl" in text or "water linked" in text


def distance_sensor_wanted(config: OasisConfig) -> bool:
    """The ``rangefinder.distance_sensor`` decision (auto: off when the Water Linked extension runs)."""
    mode = config.rangefinder.distance_sensor
    if mode != "auto":
        return mode == "on"
    if water_linked_extension_running(config.rangefinder.wl_extension_url):
        log.info("the Water Linked DVL extension runs: it sends DISTANCE_SENSOR, OASIS does not")
        return False
    return True


class DistanceSensorOutput:
    """Sends DISTANCE_SENSOR from ``dvl/velocity`` messages through a sender (``send(msg) -> bool``)."""

    def __init__(self, config: OasisConfig, sender: Any, *, monotonic: Any = time.monotonic) -> None:
        self.cfg = config.rangefinder
        self.sender = sender
        self._monotonic = monotonic
        self._t0 = monotonic()
        self._last_sent: float | None = None
        self.sent = 0
        self.skipped = 0  # no lock, non-finite or out of range
        self.thinned = 0  # above rate_hz
        self.failed = 0

    def message(self, altitude_m: float) -> Any:
        """The DISTANCE_SENSOR for ``altitude_m`` (metres below the DVL)."""
        cm = int(round(altitude_m * 100.0))
        return mavlink2.MAVLink_distance_sensor_message(
            int((self._monotonic() - self._t0) * 1000) & 0xFFFFFFFF,
            int(round(self.cfg.min_distance_m * 100.0)),
            int(round(self.cfg.max_distance_m * 100.0)),
            cm,
            mavlink2.MAV_DISTANCE_SENSOR_ULTRASOUND,
            SENSOR_ID,
            mavlink2.MAV_SENSOR_ROTATION_PITCH_270,
            COVARIANCE_UNKNOWN,
        )

    def handle(self, msg: Any) -> bool:
        """One ``dvl/velocity`` message; True when a DISTANCE_SENSOR went out."""
        alt = float(getattr(msg, "altitude_m", float("nan")))
        if (
            not bool(msg.valid)
            or not math.isfinite(alt)
            or alt <= self.cfg.min_distance_m
            or alt > self.cfg.max_distance_m
        ):
            self.skipped += 1
            return False
        now = self._monotonic()
        if self._last_sent is not None and now - self._last_sent < 1.0 / self.cfg.rate_hz:
            self.thinned += 1
            return False
        try:
            ok = bool(self.sender.send(self.message(alt)))
        except OSError:
            ok = False
        if not ok:
            self.failed += 1
            return False
        self._last_sent = now
        self.sent += 1
        return True
