"""The ArduSub parameters OASIS's output needs: the one list, reading, checking and setting them.

:func:`required_params` is the single definition (the README table, ``docs/ardusub/oasis.params``
and ``oasis autopilot params`` all come from it). It depends on the configuration: the horizontal
velocity source follows the message OASIS sends (``output.message``, ``output.send_velocity_delta``),
``EK3_VIS_VERR_MIN/MAX`` follow ``output.vis_verr_*`` and ``RNGFND1_TYPE`` is needed only when the
DVL altitude goes out as DISTANCE_SENSOR (``rangefinder.distance_sensor``).

Parameter protocol [mavlink/mavlink: common.xml; ArduPilot GCS_Param.cpp]: ``PARAM_REQUEST_READ``
(param_id, index -1) is answered by ``PARAM_VALUE``; ``PARAM_SET`` is answered by a ``PARAM_VALUE``
with the value now in effect. ArduPilot sends integer parameters as float values (not byte-wise).
A name the firmware does not have gets no answer (timeout: "missing").

Sources of the values: docs/protocols.md 3.2 (ArduPilot AP_VisualOdom, AP_NavEKF_Source, the Water
Linked DVL extension's presets).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from onboard.config import OasisConfig

# MAV_PARAM_TYPE of ArduPilot's AP_Int8 / AP_Int16 / AP_Float
INT8, INT16, REAL32 = 2, 4, 9


@dataclass(frozen=True)
class ParamRequirement:
    """One parameter: name, the value OASIS needs, why, whether it takes effect only after a reboot."""

    name: str
    value: float
    why: str
    param_type: int = INT8
    reboot: bool = False

    def matches(self, actual: float) -> bool:
        if self.param_type == REAL32:
            return math.isclose(actual, self.value, rel_tol=1e-4, abs_tol=1e-6)
        return int(round(actual)) == int(round(self.value))

    def text(self, value: float | None = None) -> str:
        v = self.value if value is None else value
        return f"{v:g}" if self.param_type == REAL32 else str(int(round(v)))


def required_params(config: OasisConfig) -> list[ParamRequirement]:
    """The parameters this configuration's output needs, in the order to set them."""
    out = config.output
    velocity = out.message in ("auto", "odometry") or out.send_velocity_delta
    params = [
        ParamRequirement("AHRS_EKF_TYPE", 3, "use EKF3", reboot=True),
        ParamRequirement("EK3_ENABLE", 1, "EKF3 on", reboot=True),
        ParamRequirement("VISO_TYPE", 1, "MAVLink external navigation (OASIS)", reboot=True),
        ParamRequirement("EK3_SRC1_POSXY", 6, "horizontal position from ExternalNav (OASIS)"),
        ParamRequirement(
            "EK3_SRC1_VELXY",
            6 if velocity else 0,
            "horizontal velocity from ExternalNav (ODOMETRY or VISION_POSITION_DELTA)"
            if velocity
            else "no velocity source: VISION_POSITION_ESTIMATE alone carries none",
        ),
        ParamRequirement("EK3_SRC1_POSZ", 1, "depth from the barometer (the Bar30)"),
        ParamRequirement("EK3_SRC1_YAW", 1, "heading from the compass"),
        ParamRequirement(
            "EK3_VIS_VERR_MIN",
            out.vis_verr_min_mps,
            "output.vis_verr_min_mps: maps VISION_POSITION_DELTA confidence",
            REAL32,
        ),
        ParamRequirement("EK3_VIS_VERR_MAX", out.vis_verr_max_mps, "output.vis_verr_max_mps", REAL32),
    ]
    if config.rangefinder.distance_sensor != "off":
        params.append(
            ParamRequirement(
                "RNGFND1_TYPE", 10, "MAVLink rangefinder: the DVL altitude as DISTANCE_SENSOR", reboot=True
            )
        )
    return params


def markdown_table(params: Iterable[ParamRequirement]) -> str:
    """The README table of ``params``."""
    rows = ["| parameter | value | why |", "|---|---|---|"]
    for p in params:
        rows.append(f"| `{p.name}` | {p.text()} | {p.why}{' (reboot)' if p.reboot else ''} |")
    return "\n".join(rows) + "\n"


def qgc_params_file(params: Iterable[ParamRequirement], system: int = 1, component: int = 1) -> str:
    """A parameter file QGroundControl loads (*Parameters* -> *Tools* -> *Load from file*).

    QGroundControl's format: ``#`` comment lines, then tab-separated
    ``vehicle-id component-id name value type`` (type = MAV_PARAM_TYPE).
    """
    lines = [
        "# OASIS: ArduSub parameters for the external-navigation output (oasis autopilot params --write)",
        "# Load in QGroundControl: Vehicle Setup -> Parameters -> Tools -> Load from file; then reboot the vehicle.",
        "#",
        "# Vehicle-Id\tComponent-Id\tName\tValue\tType",
    ]
    for p in params:
        lines.append(f"{system}\t{component}\t{p.name}\t{p.text()}\t{p.param_type}")
    return "\n".join(lines) + "\n"


def parse_qgc_params_file(text: str) -> dict[str, float]:
    """{name: value} of a QGroundControl parameter file (the inverse of :func:`qgc_params_file`)."""
    out: dict[str, float] = {}
    for line in text.splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split("\t")
        if len(fields) != 5:
            raise ValueError(f"not a QGroundControl parameter line: {line!r}")
        out[fields[2]] = float(fields[3])
    return out


# --- talking to the autopilot ----------------------------------------------------------------


class ParamClient:
    """Reads and sets parameters over a pymavlink connection (``mav`` encoder and ``recv_match``)."""

    def __init__(self, conn: Any, target_system: int, target_component: int = 1) -> None:
        self.conn = conn
        self.target_system = target_system
        self.target_component = target_component

    def _await_value(self, name: str, timeout_s: float) -> float | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(
                type="PARAM_VALUE", blocking=True, timeout=max(0.05, deadline - time.monotonic())
            )
            if msg is None:
                continue
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            if pid.rstrip("\x00") == name:
                return float(msg.param_value)
        return None

    def read(self, name: str, *, timeout_s: float = 1.5, attempts: int = 3) -> float | None:
        """The parameter's value, or None when the autopilot does not answer (it has no such name)."""
        for _ in range(attempts):
            self.conn.mav.param_request_read_send(self.target_system, self.target_component, name.encode("ascii"), -1)
            value = self._await_value(name, timeout_s)
            if value is not None:
                return value
        return None

    def set(self, p: ParamRequirement, *, timeout_s: float = 1.5, attempts: int = 3) -> float | None:
        """PARAM_SET and wait for the echo; the value now in effect (None: no answer)."""
        for _ in range(attempts):
            self.conn.mav.param_set_send(
                self.target_system, self.target_component, p.name.encode("ascii"), float(p.value), p.param_type
            )
            value = self._await_value(p.name, timeout_s)
            if value is not None and p.matches(value):
                return value
        return self.read(p.name, timeout_s=timeout_s, attempts=1)


@dataclass
class ParamCheck:
    """The result of comparing one requirement with the vehicle."""

    param: ParamRequirement
    actual: float | None  # None: the firmware has no such parameter (or did not answer)

    @property
    def status(self) -> str:
        if self.actual is None:
            return "missing"
        return "ok" if self.param.matches(self.actual) else "differs"


def check(client: ParamClient, params: Iterable[ParamRequirement]) -> list[ParamCheck]:
    return [ParamCheck(p, client.read(p.name)) for p in params]


def apply(
    client: ParamClient, checks: Iterable[ParamCheck], confirm: Callable[[ParamCheck], bool]
) -> list[tuple[ParamCheck, float | None]]:
    """PARAM_SET every differing parameter ``confirm`` agrees to; [(check, value now in effect)]."""
    done = []
    for c in checks:
        if c.status != "differs" or not confirm(c):
            continue
        done.append((c, client.set(c.param)))
    return done
