"""One health enum: onboard.runtime.HealthState agrees with the Health message definition and names every state."""

from __future__ import annotations

import re
from pathlib import Path

import onboard.bus
from onboard.runtime import (
    HEALTH_DEGRADED,
    HEALTH_ERROR,
    HEALTH_OK,
    HEALTH_STARTING,
    HEALTH_STOPPED,
    HealthState,
    health_name,
)

HEALTH_MSG = Path(onboard.bus.__file__).parent / "msg" / "Health.msg"


def test_the_enum_is_the_numbering_of_health_msg() -> None:
    line = next(ln for ln in HEALTH_MSG.read_text().splitlines() if ln.split()[:2] == ["uint8", "state"])
    documented = {name: int(num) for num, name in re.findall(r"(\d+) ([A-Z]+)", line.partition("#")[2])}
    assert documented == {s.name: s.value for s in HealthState}


def test_the_short_names_are_the_enum_members() -> None:
    assert [HEALTH_OK, HEALTH_DEGRADED, HEALTH_ERROR, HEALTH_STARTING, HEALTH_STOPPED] == list(HealthState)
    assert all(isinstance(s, HealthState) and isinstance(s, int) for s in (HEALTH_OK, HEALTH_STOPPED))


def test_health_name_names_known_states_and_flags_unknown_ones() -> None:
    assert health_name(2) == "ERROR" and health_name(HEALTH_STARTING) == "STARTING"
    assert health_name(17) == "state 17"
