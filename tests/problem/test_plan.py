"""make_plan: the problem's settings and the caller's options merged, each option checked and named."""

import dataclasses

import numpy as np
import pytest

from subsim.cases import CASES
from subsim.errors import GridTooLargeError, ModelError
from subsim.problem import NetworkPlan, Plan, make_plan


def lti():
    return dataclasses.replace(CASES["package-delivery-lti"], x0=[(-4.0, 4.0)])


def test_the_problem_settings_fill_what_the_options_leave():
    problem = lti()
    plan = make_plan(problem, grid=(30, 40), epsilon=0.3, feedback=0.1, x0=[(1.0, 1.0)], progress=False)
    assert isinstance(plan, Plan) and plan.problem is problem
    assert plan.grid == (30, 40) and plan.epsilon == 0.3 and plan.feedback == (0.1,) * problem.system.n_inputs
    assert plan.subcells == problem.subcells and plan.horizon == problem.horizon
    assert plan.mc_runs == problem.mc_runs and plan.vertex_runs == max(100, problem.mc_runs // 10)
    np.testing.assert_array_equal(plan.points, [(-4.0, 4.0), (1.0, 1.0)])
    # a known system: one set, no comparison, the truth is the model itself
    assert list(plan.sets) == ["known"] and plan.couplings == ("joint",) and plan.true_system is problem.system
    assert plan.dfa.n_states >= 2 and plan.memory_estimate > 0


def test_an_uncertain_problem_gets_its_sets_its_truth_and_the_comparison():
    problem = CASES["package-delivery"]
    plan = make_plan(problem, grid=(40, 40), coupling="transitive", compare=True, relation="stationary",
                     theta={"theta": 1.01}, progress=False)
    assert plan.couplings == ("transitive", "joint") and plan.coupling == "transitive"
    assert list(plan.sets) == list(problem.parameter_sets)
    assert plan.true_theta["theta"] == 1.01
    # the truth the Monte Carlo checks simulate is the model at those parameters
    x, u = np.array([[5.5, 0.0], [1.0, -2.0]]), np.array([[0.5, -0.5], [0.0, 1.0]])
    np.testing.assert_array_equal(plan.true_system.mean(x, u), problem.system.at(plan.true_theta).mean(x, u))
    grown = make_plan(problem, grid=(40, 40), relation="growing", epsilon=0.3, compare=True, progress=False)
    # the growing relation first, then both stationary constructions at the same ε
    assert grown.couplings == ("growing", "joint", "transitive") and grown.growing
    assert make_plan(problem, grid=(40, 40), relation="growing", epsilon="auto", compare=True,
                     progress=False).couplings == ("growing",)


@pytest.mark.parametrize("options, argument", [
    ({"grid": (10,)}, "grid"),
    ({"grid": (10, 0)}, "grid"),
    ({"epsilon": -1.0}, "epsilon"),
    ({"epsilon": "tight"}, "epsilon"),
    ({"epsilon": (0.1, -0.1)}, "epsilon"),
    ({"subcells": 0}, "subcells"),
    ({"horizon": 0}, "horizon"),
    ({"horizon": 2.5}, "horizon"),
    ({"relation": "shrinking"}, "relation"),
    ({"coupling": "direct"}, "coupling"),
    ({"mc_runs": -1}, "mc_runs"),
    ({"vertex_runs": -5}, "vertex_runs"),
    ({"x0": [(1.0, 2.0, 3.0)]}, "x0"),
    ({"x0": [(99.0, 0.0)]}, "x0"),
    ({"theta": {"mass": 1.0}}, "theta"),
])
def test_a_bad_option_is_refused_and_named(options, argument):
    with pytest.raises(ModelError) as err:
        make_plan(lti(), **options)
    assert err.value.argument == argument
    # the library speaks of its arguments; flags are the command line's (cli.py adds them)
    assert "--" not in str(err.value)


def test_an_uncertain_problem_refuses_unknown_true_parameters():
    with pytest.raises(ModelError, match="unknown parameters"):
        make_plan(CASES["package-delivery"], theta={"mass": 1.0})


def test_a_grid_too_large_is_refused_before_anything_is_allocated():
    with pytest.raises(GridTooLargeError):
        make_plan(lti(), grid=(100000, 100000))


def test_a_network_plan_splits_its_states_and_refuses_monolithic_options():
    problem = CASES["cyclic-pair"]
    plan = make_plan(problem, x0=[(0.1, -0.2)], mc_runs=10, progress=False)
    assert isinstance(plan, NetworkPlan) and plan.couplings == ("joint",)
    last = plan.points[-1]
    assert set(last) == {"a", "b"} and last["a"].tolist() == [0.1] and last["b"].tolist() == [-0.2]
    with pytest.raises(ModelError) as err:
        make_plan(problem, grid=(10,), epsilon=0.2)
    assert err.value.argument == "grid" and "epsilon" in str(err.value)
    with pytest.raises(ModelError) as err:
        make_plan(problem, theta={"a": {"m": 1.0}})
    assert err.value.argument == "theta"
    with pytest.raises(ModelError) as err:
        make_plan(problem, x0=[(0.1,)])
    assert err.value.argument == "x0"


def test_only_problems_are_planned():
    with pytest.raises(ModelError) as err:
        make_plan("package-delivery")
    assert err.value.argument == "problem"


def test_the_seed_the_trajectories_and_a_theta_that_cannot_be_used_are_checked():
    for options, argument in [({"seed": -1}, "seed"), ({"n_trajectories": 0}, "n_trajectories")]:
        with pytest.raises(ModelError) as err:
            make_plan(lti(), **options)
        assert err.value.argument == argument
    with pytest.raises(ModelError, match="finite") as err:
        make_plan(CASES["package-delivery"], theta={"theta": float("nan")})
    assert err.value.argument == "theta"
    # a problem that simulates another file's model as the truth has no θ to set
    with pytest.raises(ModelError, match="truth") as err:
        make_plan(CASES["package-delivery-from-data"], theta={"theta": 0.5})
    assert err.value.argument == "theta"
    # no vertex checks is a choice, not an error
    assert make_plan(lti(), vertex_runs=0).vertex_runs == 0


def test_a_set_name_that_reads_as_a_comparison_is_refused():
    problem = CASES["package-delivery"]
    with pytest.raises(ModelError, match="'/'") as err:
        dataclasses.replace(problem, parameter_sets={"T/x": problem.parameter_sets["Theta"]})
    assert err.value.argument == "parameter_sets"


def test_relation_and_grid_auto_are_accepted_and_anything_else_is_named():
    from subsim.abstraction.sizing import Budget

    plan = make_plan(lti(), grid="auto", relation="auto", budget=Budget(seconds=5.0), progress=False)
    assert plan.relation == "auto" and plan.grid == plan.grid_choice.counts and plan.budget.seconds == 5.0
    # the time budget bounds the estimate of everything the run will synthesise
    assert plan.grid_choice.seconds <= 5.0
    for options, argument in ((dict(relation="fancy"), "relation"), (dict(grid="fine"), "grid"),
                              (dict(budget=5.0), "budget")):
        with pytest.raises(ModelError) as err:
            make_plan(lti(), progress=False, **options)
        assert err.value.argument == argument


def test_an_automatic_grid_is_sized_for_the_syntheses_the_growing_search_makes(monkeypatch):
    import importlib

    from subsim.abstraction.grid import Grid
    from subsim.abstraction.sizing import Budget
    from subsim.problem.plan import growing_search_size, run_cost

    budget = Budget(seconds=5.0)
    plan = make_plan(lti(), grid="auto", relation="growing", feedback="auto", budget=budget, progress=False)
    choice = plan.grid_choice
    model = plan.problem.system
    search = growing_search_size(model, Grid(model.nominal.state_space, choice.counts), plan.problem.input_levels,
                                 plan.problem.subcells, plan.horizon, "auto")
    # fewer syntheses than the default count (four shares with five gains each): the grid gets their time
    default = run_cost("growing", plan.epsilon, "auto", model, 1, 0, None)[0]
    assert 0 < search[0] < default and choice.syntheses == search[0]
    assert choice.seconds <= budget.seconds
    # sized for the default count instead (the search's own count unknown), the grid is coarser
    monkeypatch.setattr(importlib.import_module("subsim.problem.plan"), "growing_search_size", lambda *a: (0, 0))
    coarse = make_plan(lti(), grid="auto", relation="growing", feedback="auto", budget=budget,
                       progress=False).grid_choice
    assert coarse.syntheses == default and np.prod(choice.counts) > np.prod(coarse.counts)
