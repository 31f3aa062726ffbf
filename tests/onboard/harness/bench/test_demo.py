"""``oasis bench demo``: the per-run row from a demo's results.json, the spread and the 10 % verdict."""

from __future__ import annotations

from onboard.harness.bench.demo import run_row, table


def _results(odo: float, sent: float, resets: int = 0) -> dict:
    return {
        "wall_s": 250.0,
        "methods": {
            "odometry": {"map": {}},
            "semantic-pa": {"map": {"estimated": 11, "precision": 1.0, "recall": 0.9}},
        },
        "integrity": {
            "streams": {
                "odometry": {"ape_rmse_m": odo, "rpe_per_m": 0.02},
                "map": {"ape_rmse_m": sent * 0.95, "rpe_per_m": 0.1},
                "sent": {"ape_rmse_m": sent, "rpe_per_m": 0.03},
            },
            "correction": {"resets": resets, "gate_enters": 1, "gate_leaves": 0, "flip_flops": 0},
        },
    }


def test_a_row_carries_the_three_streams_the_correction_and_the_map():
    r = run_row(_results(0.5, 0.25, resets=1))
    assert (r["odometry_ape"], r["sent_ape"], r["map_ape"]) == (0.5, 0.25, 0.25 * 0.95)
    assert (r["sent_rpe"], r["resets"], r["gate_in"], r["landmarks"], r["precision"]) == (0.03, 1, 1, 11, 1.0)


def test_the_verdict_holds_only_when_every_run_stays_within_the_margin():
    text, ok = table([run_row(_results(0.5, 0.25)), run_row(_results(0.4, 0.43))], margin=0.10)
    assert ok and "-50 % ok" in text and "+7 % ok" in text
    assert "| median | 0.450 |" in text and "| min | 0.400 |" in text and "| max | 0.500 |" in text
    text, ok = table([run_row(_results(0.5, 0.25)), run_row(_results(0.4, 0.5))], margin=0.10)
    assert not ok and "+25 % WORSE" in text
    text, ok = table([run_row(_results(0.5, 0.25)), {"failed": "exit 2"}], margin=0.10)
    assert not ok and "demo failed (exit 2)" in text
