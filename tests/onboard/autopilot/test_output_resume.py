"""The MAVLink output's reset_counter continues across a restart (its checkpoint, onboard/state.py)."""

from __future__ import annotations

from drivers.ardusub.link import ArduSubLink
from onboard.autopilot.output import AutopilotOutput
from onboard.clock import ManualClock
from onboard.config import OasisConfig


def NullSender() -> ArduSubLink:
    """A link that is never opened (the output's persistence is what is under test here)."""
    return ArduSubLink(OasisConfig().autopilot, ManualClock(0))


def test_reset_counter_and_the_declared_reset_base_survive_a_restart(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("OASIS_DIVE_ID", "dive-out")
    cfg = OasisConfig()
    cfg.run.state_dir = str(tmp_path)
    first = AutopilotOutput(cfg, NullSender())
    assert first.reset_counter == 0 and "no checkpoint" in first.resume_note
    first.reset_counter, first._declared_resets = 7, 3
    first.tick(1_000_000_000)  # the first tick checkpoints (due at once)
    second = AutopilotOutput(cfg, NullSender())
    assert second.reset_counter == 7 and second._declared_resets == 3 and second.resume_note.startswith("resumed")
    monkeypatch.setenv("OASIS_DIVE_ID", "another-dive")
    assert AutopilotOutput(cfg, NullSender()).reset_counter == 0  # a new dive starts again at 0
