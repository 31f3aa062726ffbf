"""The evaluation harness end to end on a fake simulator and fake components (tests/onboard/harness/eval/fakes.py)."""

from __future__ import annotations

import json

import pytest

from onboard.harness.eval import dataset, pipeline, runner
from tests.onboard.harness.eval import fakes


@pytest.fixture
def fake_pipeline(monkeypatch):
    monkeypatch.setattr(dataset, "_sim", lambda: fakes.SIM)
    monkeypatch.setattr(pipeline, "COMPONENTS", dict(fakes.COMPONENTS))
    monkeypatch.setattr(runner, "QUICK_DURATION_S", 90.0)
    fakes.FakeEkf.runs = 0


def _opts(tmp_path, **kw):
    base = dict(
        out=tmp_path / "out",
        cache=tmp_path / "cache",
        runs=["3"],
        progress=False,
        methods=["odometry", "semantic-pa", "oracle"],
        jobs=1,
    )
    base.update(kw)
    return runner.EvalOptions(**base)


def test_eval_writes_tables_json_and_figures_and_reuses_the_front_end(fake_pipeline, tmp_path, capsys):
    code, res = runner.evaluate(_opts(tmp_path), log=lambda s: None)
    assert code == 0
    run = res["runs"]["run3"]
    assert run["title"] == "Run 3" and run["objects"] == 4
    odo, sem = run["methods"]["odometry"], run["methods"]["semantic-pa"]
    # the fake mapper halves the EKF's drift: APE must show it
    assert sem["ape_rmse_m"] < odo["ape_rmse_m"]
    # odometry maps every object twice: 4 of 8 landmarks matched, 4 duplicates; tentative landmarks excluded
    assert (odo["map"]["estimated"], odo["map"]["tp"], odo["map"]["duplicates"]) == (8, 4, 4)
    assert sem["map"]["precision"] == 1.0 and sem["map"]["recall"] == 1.0
    assert fakes.FakeEkf.runs == 1  # one front end for the three methods (all PA)
    out = tmp_path / "out"
    data = json.loads((out / "results.json").read_text())
    assert data["runs"]["run3"]["methods"]["semantic-pa"]["map"]["tp"] == 4
    md = (out / "results.md").read_text()
    assert "Table II" in md and "Table III" in md and "| Run 3 | 4 | 0.50 / 1.00 | 1.00 / 1.00 | 1.00 / 1.00 |" in md
    for name in ("run3_trajectory.png", "run3_map_semantic-pa.png", "run3_pr_radius.png", "ape_summary.png"):
        assert (out / "figures" / name).stat().st_size > 10_000
    # second run: recording and front end come from the cache, numbers are identical (deterministic)
    code2, res2 = runner.evaluate(_opts(tmp_path), log=lambda s: None)
    assert fakes.FakeEkf.runs == 1
    assert res2["runs"]["run3"]["frontend_cached"] is True
    for k in ("odometry", "semantic-pa", "oracle"):
        assert res2["runs"]["run3"]["methods"][k]["ape_rmse_m"] == res["runs"]["run3"]["methods"][k]["ape_rmse_m"]


def test_quick_gates_pass_and_fail(fake_pipeline, tmp_path, monkeypatch):
    code, res = runner.evaluate(
        _opts(tmp_path, quick=True, methods=None, runs=runner.EvalOptions().runs, figures=False), log=lambda s: None
    )
    assert list(res["runs"]) == ["run3"]
    assert res["runs"]["run3"]["duration_s"] == pytest.approx(89.9)
    assert code == 0 and all(g["ok"] for g in res["gates"])
    # a mapper that stops correcting must fail the APE gate
    monkeypatch.setattr(fakes.FakeMapper, "handle", _no_correction(fakes.FakeMapper.handle))
    code, res = runner.evaluate(_opts(tmp_path, quick=True, methods=None, figures=False), log=lambda s: None)
    assert code == 1
    assert not res["gates"][0]["ok"] and "APE" in res["gates"][0]["text"]


def _no_correction(handle):
    def wrapped(self, stream, msg):
        self.method = "odometry"
        return handle(self, stream, msg)

    return wrapped


def test_missing_component_is_named(monkeypatch, tmp_path):
    monkeypatch.setattr(dataset, "_sim", lambda: fakes.SIM)
    comps = dict(fakes.COMPONENTS)
    comps["mapper"] = ("onboard.mapping.not_there", "Mapper")
    monkeypatch.setattr(pipeline, "COMPONENTS", comps)
    lines = []
    code, res = runner.evaluate(_opts(tmp_path), log=lines.append)
    assert code == 2
    assert any("'mapper'" in s and "onboard.mapping.not_there" in s for s in lines)


def test_write_docs_copies_the_figures_and_links_them(fake_pipeline, tmp_path):
    docs = tmp_path / "docs"
    (docs / "eval").mkdir(parents=True)
    (docs / "eval" / "run9_map_gone.png").write_bytes(b"an earlier evaluation's figure")
    code, res = runner.evaluate(
        _opts(tmp_path, write_docs=True, docs_dir=docs, methods=["odometry", "semantic-pa"]), log=lambda s: None
    )
    md = (docs / "RESULTS.md").read_text()
    assert (
        "Regenerate with `oasis eval --runs 3 --methods odometry,semantic-pa --write-docs`" in md and "Table III" in md
    )
    assert "![run3_map_semantic-pa](eval/run3_map_semantic-pa.png)" in md
    assert (docs / "eval" / "run3_map_semantic-pa.png").is_file()
    assert not (docs / "eval" / "run9_map_gone.png").exists()
    assert "## Targets" in md and "Run 3: +Semantics (PA) precision" in md


def test_the_cost_of_a_run_adds_simulation_front_end_and_back_ends_and_extrapolates_to_all_runs():
    run = {
        "duration_s": 100.0,
        "sim_made": {"wall_s": 50.0, "cpu_s": 40.0},
        "frontend_s": 90.0,
        "frontend_cpu_s": 150.0,
        "methods": {"odometry": {"wall_s": 6.0, "cpu_s": 4.0}, "semantic-pa": {"wall_s": 8.0, "cpu_s": 6.0}},
    }
    cost = runner.run_cost(run)
    assert cost["cpu_s"] == pytest.approx(200.0) and cost["wall_s"] == pytest.approx(154.0)
    assert cost["cpu_per_recorded_s"] == pytest.approx(2.0)
    est = runner.cost_estimate({"runs": {"run3": run}}, {"run3": 100.0, "run4": 300.0})
    assert est["cpu_s"] == pytest.approx(800.0) and est["recorded_s"] == 400.0
    assert runner.cost_estimate({"runs": {}}, {"run3": 100.0}) is None


def test_a_run_whose_cached_parts_have_no_cpu_measurement_has_an_unknown_cost():
    run = {
        "duration_s": 100.0,
        "sim_made": {},
        "frontend_s": 90.0,
        "frontend_cpu_s": 150.0,
        "methods": {"semantic-pa": {"wall_s": 8.0, "cpu_s": 6.0}},
    }
    assert runner.run_cost(run)["cpu_s"] is None
    assert runner.cost_estimate({"runs": {"run3": run}}, {"run3": 100.0}) is None


def test_worker_processes_give_the_serial_results_and_seeds_give_mean_and_spread(fake_pipeline, tmp_path):
    serial_code, serial = runner.evaluate(_opts(tmp_path / "a", seeds=2, figures=False), log=lambda s: None)
    par_code, par = runner.evaluate(_opts(tmp_path / "b", seeds=2, jobs=2, figures=False), log=lambda s: None)
    assert serial_code == par_code == 0
    assert par["execution"] == {"executor": "process", "jobs": 2, "seeds": 2}
    a, b = serial["runs"]["run3"], par["runs"]["run3"]
    assert a["seeds"] == b["seeds"] == [1, 2]  # the fake scenario's seed 1, then 2
    for k in ("odometry", "semantic-pa", "oracle"):
        assert a["methods"][k]["over_seeds"] == b["methods"][k]["over_seeds"]
        assert a["methods"][k]["map"] == b["methods"][k]["map"]
    spread = a["methods"]["odometry"]["over_seeds"]["ape_rmse_m"]
    assert spread["n"] == 2 and spread["min"] <= a["methods"]["odometry"]["ape_rmse_m"] <= spread["max"]
    md = (tmp_path / "a" / "out" / "results.md").read_text()
    assert "seeds Run 3 1/2" in md and f"({spread['min']:.2f}-{spread['max']:.2f})" in md
