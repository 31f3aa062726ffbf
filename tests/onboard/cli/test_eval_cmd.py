"""``oasis eval --quick`` on the real pipeline: the CI gate (semantics beats odometry, precision floor).

The gates and why the floors sit where they do are in onboard/harness/eval/runner.py (QUICK_*). From scratch
this simulates and perceives the first 130 s of Run 3 at 2 Hz (about 140 CPU-seconds, ~2 minutes on
2 idle cores); the recording and the front end are cached in <project>/out/cache, so a rerun with
unchanged simulator, perception and navigation code takes well under a minute (back ends only).
"""

from __future__ import annotations

import json

import pytest

from onboard.cli.main import main
from onboard.harness.eval import pipeline


def test_eval_command_is_registered(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--quick" in out and "--methods" in out and "--write-docs" in out
    assert "--replay-correction" in out


def test_replay_correction_prints_the_table_for_the_runs_and_settings_given(monkeypatch, capsys):
    """The flag re-runs only the correction (correction_replay.replay_runs) with the runs, methods and --set given,
    and prints replay_table's Markdown; the full evaluation does not run."""
    from onboard.harness.eval import correction_replay, runner

    seen = {}

    def fake_replay_runs(opts, log=print):
        seen["opts"] = opts
        return [correction_replay.ReplayRow("Run 3", "+Semantics (PA)", _SCORES, 5.0)]

    monkeypatch.setattr(correction_replay, "replay_runs", fake_replay_runs)
    monkeypatch.setattr(runner, "evaluate", lambda *a, **k: pytest.fail("the full evaluation ran"))
    code = main(
        [
            "eval",
            "--replay-correction",
            "--runs",
            "3",
            "--methods",
            "semantic-pa",
            "--set",
            "correction.filter_map_noise_m=0.5",
        ]
    )
    assert code == 0
    opts = seen["opts"]
    assert opts.runs == ["3"] and opts.methods == ["semantic-pa"]
    assert "correction.filter_map_noise_m=0.5" in opts.config_overrides
    out = capsys.readouterr().out
    assert "| Run 3 | +Semantics (PA) | 0.330 | 0.270 | 0.300 | +11.1% | 1.50x |" in out


_SCORES = {
    "streams": {
        "odometry": {"poses": 3, "ape_rmse_m": 0.33, "rpe_per_m": 0.02},
        "map": {"poses": 3, "ape_rmse_m": 0.27, "rpe_per_m": 0.07},
        "sent": {"poses": 3, "ape_rmse_m": 0.30, "rpe_per_m": 0.03},
    },
    "correction": {"resets": 0, "resets_per_10min": 0.0, "gate_enters": 1, "gate_leaves": 0, "flip_flops": 0},
}


@pytest.mark.slow(seconds=140)
def test_quick_eval_passes_its_gates(project_root, tmp_path, capsys):
    problems = pipeline.check_components()
    assert not problems, "pipeline components missing: " + "; ".join(problems)
    out = tmp_path / "eval"
    code = main(["eval", "--quick", "--no-progress", "--out", str(out), "--cache", str(project_root / "out" / "cache")])
    text = capsys.readouterr()
    results = json.loads((out / "results.json").read_text())
    assert results["quick"] is True and results["gates"], text.err
    failed = [g["text"] for g in results["gates"] if not g["ok"]]
    assert code == 0 and not failed, f"quick evaluation gates failed: {failed}\n{text.err[-3000:]}"
    run = results["runs"]["run3"]
    assert run["methods"]["semantic-pa"]["ape_rmse_m"] < run["methods"]["odometry"]["ape_rmse_m"]
    md = (out / "results.md").read_text()
    assert "Table II: map accuracy" in md and "Table III: trajectory error" in md
