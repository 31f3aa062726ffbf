"""``oasis bench mapper`` runs end to end on a small graph and prints its table (no timing is asserted)."""

from __future__ import annotations

from onboard.cli.main import main


def test_bench_mapper_prints_update_times(capsys):
    assert main(["bench", "mapper", "--keyframes", "150", "--window", "50", "--landmarks", "8"]) == 0
    out = capsys.readouterr().out
    assert "keyframe updates (150)" in out
    assert "   1-50  " in out and " 101-150 " in out
    assert "sanity: keyframe APE" in out
