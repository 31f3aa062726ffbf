"""The ablation text is filled from the run's counted causes (onboard/harness/eval/ablation.py)."""

from __future__ import annotations

from onboard.harness.eval.ablation import explain


def _causes(never_ranged: int, split: int) -> dict:
    missed = {"never_ranged": never_ranged, "never_associated": 0, "not_confirmed": 1, "merged_into_other": 0}
    missed["misplaced"] = 0
    false = {"split": split, "misplaced": 0, "wrong_object": 0, "phantom": 1}
    return {"objects": 12, "mapped": 12 - never_ranged - 1, "missed": missed, "false_positives": false}


def test_the_front_end_recall_ceiling_and_the_causes_are_stated():
    run = {
        "title": "Run 1",
        "methods": {
            "odometry": {"ape_rmse_m": 0.45, "label": "Odometry"},
            "semantic-pa": {"ape_rmse_m": 0.24, "label": "+Semantics (PA)", "causes": _causes(5, 2)},
        },
    }
    text = explain({"runs": {"run1": run}})
    assert "never ranged 5 of 12 objects" in text and "recall above 0.58" in text
    assert "misses: never ranged 5, not confirmed 1; false landmarks: split 2, phantom 1" in text


def test_the_causes_table_has_a_row_per_run_and_method_and_seeds_add_up():
    from onboard.harness.eval.report import table_causes
    from onboard.harness.eval.seeds import combine

    c = _causes(5, 2)
    c["mapped_unobserved"] = 1
    c["measurements"] = {"matched": 85, "new": 12, "ambiguous": 0, "uncertain": 2, "dropped": 0}
    run = {"title": "Run 1", "methods": {"semantic-pa": {"label": "+Semantics (PA)", "causes": c}}}
    results = {"methods": [{"key": "semantic-pa", "label": "+Semantics (PA)"}], "runs": {"run1": run}}
    text = table_causes(results)
    assert "| Run 1 | +Semantics (PA) | 6/12 (1) | 5 | 0 | 1 | 0 | 0 | 2 | 0 | 0 | 1 | 85 / 12 / 0 / 2 |" in text
    two = combine([run, run])
    assert two["methods"]["semantic-pa"]["causes"]["missed"]["never_ranged"] == 10
    assert two["methods"]["semantic-pa"]["causes"]["seeds"] == 2
