"""solve computes and writes nothing; report validates and writes; run is the two after make_plan."""

import dataclasses
import json

import numpy as np
import pytest

from subsim.cases import CASES
from subsim.errors import ModelError
from subsim.problem import make_plan, report, run, solve
from subsim.problem.reporter import summary_of
from subsim.synthesis.value_iteration import SynthesisResult

SETTINGS = dict(grid=(60, 60), epsilon=0.3, feedback=0.1, horizon=10, mc_runs=30, vertex_runs=10, progress=False)


def lti():
    return dataclasses.replace(CASES["package-delivery-lti"], x0=[(-4.0, 4.0), (3.0, -1.0)])


def test_solve_writes_nothing_and_answers_by_set(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    solution = solve(lti(), **SETTINGS)
    assert not list(tmp_path.iterdir())
    assert solution.sets == ["known"] and isinstance(solution.results["known"], SynthesisResult)
    run_ = solution.runs["known"]
    np.testing.assert_array_equal(solution.lower_bound(solution.plan.points), run_.bounds)
    np.testing.assert_array_equal(run_.bounds, run_.result.lower_bound(solution.plan.points))
    assert solution.controller() is run_.controller and solution.relation() is run_.relation
    assert run_.report.construction == "gridding" and run_.report.delta[1] == run_.relation.delta_max
    with pytest.raises(ModelError) as err:
        solution.lower_bound([0.0, 0.0], set="Theta")
    assert err.value.argument == "set"


def test_a_plan_is_solved_as_it_is():
    plan = make_plan(lti(), **SETTINGS)
    with pytest.raises(ModelError) as err:
        solve(plan, grid=(20, 20))
    assert err.value.argument == "options"


def test_report_writes_what_solve_computed_and_run_is_plan_solve_report(tmp_path):
    solution = solve(lti(), **SETTINGS)
    before = summary_of(solution)
    assert before["validation"] == {"status": "running"} and all("mc" not in p for p in before["points"])
    summary = report(solution, tmp_path / "r")
    written = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert written["validation"] == {"status": "done"} == summary["validation"]
    for p, b in zip(written["points"], solution.runs["known"].bounds):
        # the bound written is the one computed, and the estimate's interval is above it up to chance
        assert p["lower_bound"] == float(b) and 0 <= p["mc"]["estimate"] <= 1
    for name in ("synthesis.json", "controller.npz", "value.png", "bounds.png", "trajectories.png"):
        assert (tmp_path / "r" / name).stat().st_size > 0
    # the same numbers from one call (timings and memory aside)
    again = run(lti(), tmp_path / "again", **SETTINGS)
    for s in (summary, again):
        s.pop("timings_s"), s.pop("peak_rss_mb"), s.pop("memory_estimate_mb")
    assert json.loads(json.dumps(again)) == json.loads(json.dumps(summary))


def test_report_refuses_what_is_not_a_solution(tmp_path):
    with pytest.raises(ModelError) as err:
        report({"points": []}, tmp_path)
    assert err.value.argument == "solution" and not list(tmp_path.iterdir())


def test_relation_auto_keeps_the_better_of_the_constructions_it_tried():
    settings = {**SETTINGS, "relation": "auto", "epsilon": "auto", "feedback": None}
    solution = solve(lti(), **settings)
    run_ = solution.runs["known"]
    rows = {row["relation"]: row for row in run_.relation_choice}
    assert set(rows) == {"growing", "stationary"} and all(r["applies"] for r in rows.values())
    chosen = [r for r in rows.values() if r["chosen"]]
    assert len(chosen) == 1 and chosen[0]["mean_bound"] == max(r["mean_bound"] for r in rows.values())
    # the kept run is exactly what that construction alone gives
    alone = solve(lti(), **{**settings, "relation": chosen[0]["relation"]}).runs["known"]
    assert run_.coupling == alone.coupling
    np.testing.assert_array_equal(run_.bounds, alone.bounds)
    assert np.mean(run_.bounds) == pytest.approx(chosen[0]["mean_bound"])
    # with no comparison asked for, the other candidate is not run again as one
    assert list(solution.runs) == ["known"]


def test_relation_auto_skips_a_stationary_search_over_the_budget_and_says_so():
    from subsim.abstraction.sizing import Budget

    problem = dataclasses.replace(CASES["package-delivery"], x0=[(-4.0, 4.0)])
    solution = solve(problem, **{**SETTINGS, "relation": "auto", "epsilon": "auto", "feedback": (0.1, 0.1),
                                 "budget": Budget(seconds=1e-3)})
    for name in solution.sets:
        rows = {row["relation"]: row for row in solution.runs[name].relation_choice}
        assert rows["growing"]["chosen"] and "over the time budget" in rows["stationary"]["skipped"]
        assert solution.runs[name].coupling == "growing"


def test_relation_auto_designs_a_stationary_relation_over_the_budget_when_no_growing_one_applies(capsys,
                                                                                                  monkeypatch):
    import importlib

    from subsim.abstraction.sizing import Budget

    solve_module = importlib.import_module("subsim.problem.solve")

    def refused(*args, **kwargs):
        raise ModelError("no share fits", argument="feedback")

    monkeypatch.setattr(solve_module, "_growing_design", refused)
    solution = solve(lti(), **{**SETTINGS, "relation": "auto", "progress": True, "budget": Budget(seconds=1e-3)})
    out = capsys.readouterr().out
    assert "WARNING: the growing relation does not apply, so the stationary one is designed" in out
    assert "over the time budget" in out
    assert solution.runs["known"].coupling != "growing"


def test_an_automatic_grid_is_the_plan_grid_and_in_the_summary(tmp_path):
    from subsim.abstraction.sizing import Budget

    solution = solve(lti(), **{**SETTINGS, "grid": "auto", "budget": Budget(seconds=0.5)})
    choice = solution.plan.grid_choice
    assert choice.counts == solution.plan.grid and choice.limited_by == "time" and choice.seconds <= 0.5
    summary = report(solution, tmp_path / "out")
    assert summary["grid_choice"]["counts"] == list(solution.plan.grid)
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["grid"] == list(choice.counts)


def test_report_writes_the_arrays_of_each_sets_guarantee_once_and_the_comparisons_on_request(tmp_path):
    case = dataclasses.replace(CASES["package-delivery"], x0=[(-4.0, 4.0)])
    solution = solve(case, grid=(30, 30), epsilon=1.0, feedback=0.1, horizon=3, relation="stationary",
                     compare=True, mc_runs=0, progress=False)
    compared = [k for k in solution.runs if "/" in k]
    assert compared
    report(solution, tmp_path / "chosen")
    names = {p.name for p in (tmp_path / "chosen").iterdir()}
    assert {f"controller_{s}.npz" for s in solution.sets} | {f"synthesis_{s}.json" for s in solution.sets} <= names
    assert not any(n.startswith("synthesis") and n.endswith(".npz") for n in names)
    assert not any(n.endswith("_transitive.npz") or n.endswith("_joint.npz") for n in names)
    for s in solution.sets:
        back = SynthesisResult.load(tmp_path / "chosen" / f"synthesis_{s}")
        assert np.array_equal(back.lower_bound(solution.plan.points), solution.runs[s].bounds)
    report(solution, tmp_path / "all", arrays="all")
    everything = {p.name for p in (tmp_path / "all").iterdir()}
    for key in compared:
        s, coupling = key.split("/")
        assert f"controller_{s}_{coupling}.npz" in everything
    with pytest.raises(ModelError) as err:
        report(solution, tmp_path / "bad", arrays="some")
    assert err.value.argument == "arrays" and not (tmp_path / "bad").exists()


def test_a_growing_run_says_which_levels_of_theta_it_carried():
    from subsim.problem.reporter import summary_of

    problem = dataclasses.replace(CASES["package-delivery"], x0=[(-4.0, 4.0)])
    solution = solve(problem, **{**SETTINGS, "relation": "growing", "feedback": (0.1, 0.1)})
    rows = summary_of(solution)["sets"]
    # parameter_levels = "auto": the input gain's deviation fills the boxes, so θ is split (method §5.9)
    assert all(rows[name]["parameter_levels"] == {"theta": 6} for name in solution.sets)
