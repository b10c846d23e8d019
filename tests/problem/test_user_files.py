"""The files of benchmarks/user/: problems written as a user writes them, every choice left to subsim."""

from pathlib import Path

import pytest

from subsim.problem.check import check_problem
from subsim.problem.file import load_problem

USER = Path(__file__).parents[2] / "benchmarks" / "user"


@pytest.mark.parametrize("name, growing", [
    ("thermal", "dynamics affine in (x, u)"),
    ("pendulum-friction", "the cancelling interface"),
    ("drift-learned", "dynamics affine in (x, u)"),
    ("cold/thermal", "dynamics affine in (x, u)"),
    ("cold/pendulum", "the cancelling interface"),
    ("cold/plant-learned", "dynamics affine in (x, u)"),
])
def test_a_user_file_is_designed_by_subsim(name, growing):
    problem = load_problem(USER / f"{name}.toml")
    assert problem.grid == "auto" and problem.relation == "auto" and problem.feedback == "auto"
    report = check_problem(problem)
    assert "chosen (" in report and f"applies: {growing}" in report, report


def test_a_bounded_operator_updates_one_state_per_step():
    report = check_problem(load_problem(USER / "thermal.toml"))
    assert "13 DFA states (1 varying state(s) live per step of 11)" in report


@pytest.mark.slow
def test_the_thermal_file_gets_a_useful_bound_on_a_small_budget(tmp_path):
    from subsim.abstraction.sizing import Budget
    from subsim.problem import make_plan, report, solve

    problem = load_problem(USER / "thermal.toml")
    plan = make_plan(problem, budget=Budget(15), mc_runs=300, vertex_runs=100, progress=False)
    summary = report(solve(plan), tmp_path)
    for point in summary["points"]:
        assert point["lower_bound"] <= point["mc"]["ci95"][1]
        assert all(point["lower_bound"] <= v["ci95"][1] for v in point["mc_vertices"])
    assert summary["sets"]["Theta"]["coupling"] == "growing"
    assert min(p["lower_bound"] for p in summary["points"]) > 0.5


def test_check_shows_the_learned_noise_and_warns_of_a_window_past_the_horizon():
    import dataclasses

    learned = check_problem(load_problem(USER / "drift-learned.toml"))
    assert "noise learned from 500 transitions of drift-transitions.csv: 1 component(s): weight 1" in learned
    pendulum = load_problem(USER / "pendulum-friction.toml")
    assert "WARNING: the formula's windows" not in check_problem(pendulum)
    short = check_problem(dataclasses.replace(pendulum, horizon=10))
    assert "WARNING: the formula's windows run to step 20, beyond the horizon of 10 steps" in short


def test_auto_levels_split_theta_where_the_deviation_fills_the_boxes():
    from subsim.problem import make_plan

    # the cold pendulum's friction fills the boxes (no share fits without the levels); the thermal file's
    # conductance leaves most of their growth to the noise and the grid: not worth six gathers per input
    assert make_plan(load_problem(USER / "cold/pendulum.toml"), progress=False).parameter_levels == {"c": 6}
    assert make_plan(load_problem(USER / "thermal.toml"), progress=False).parameter_levels is None
    report = check_problem(load_problem(USER / "thermal.toml"))
    assert "none: splitting Θ as {'k': 6} would leave more than 80%" in report
