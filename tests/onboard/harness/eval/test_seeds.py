"""A run over several seeds: headline numbers become means, the spread is kept and shown."""

from __future__ import annotations

from onboard.harness.eval import seeds


def _summary(seed, ape, precision, recall):
    return {
        "seed": seed,
        "frontend_s": 10.0,
        "methods": {
            "semantic-pa": {
                "ape_rmse_m": ape,
                "rpe_per_m": 0.1,
                "map": {"precision": precision, "recall": recall, "f1": 0.5, "tp": 3, "duplicates": 1},
            }
        },
    }


def test_combine_means_and_spreads_over_seeds():
    out = seeds.combine([_summary(3, 0.2, 1.0, 0.5), _summary(4, 0.4, 0.5, 1.0), _summary(5, None, 0.75, 0.75)])
    m = out["methods"]["semantic-pa"]
    assert out["seeds"] == [3, 4, 5] and out["frontend_s"] == 30.0
    assert abs(m["ape_rmse_m"] - 0.3) < 1e-12 and m["over_seeds"]["ape_rmse_m"]["n"] == 2  # a missing APE is skipped
    assert m["map"]["precision"] == 0.75 and m["over_seeds"]["recall"]["min"] == 0.5
    assert m["map"]["tp"] == 3  # details stay the first seed's
    assert seeds.cell(m, "ape_rmse_m", m["ape_rmse_m"]) == "0.30 (0.20-0.40)"
    assert seeds.cell({}, "ape_rmse_m", 0.25) == "0.25" and seeds.cell(m, "ape_rmse_m", None) == "–"
