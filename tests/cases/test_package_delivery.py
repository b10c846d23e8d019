"""The package delivery on a reduced grid, with both couplings: Monte Carlo at the true θ and at every
vertex of Θ never falls below the guaranteed bound beyond its confidence interval."""

import dataclasses
import json

import pytest

from subsim.cases import CASES
from subsim.problem import run

#: the whole module runs the pipeline end to end: the slow step of CI
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reduced_run(tmp_path_factory):
    # the stationary couplings on the inputs the paper used
    case = dataclasses.replace(CASES["package-delivery"], x0=[(-4.0, 4.0), (5.5, 0.0), (3.0, -1.0)],
                               input_levels=(3, 3))
    out = tmp_path_factory.mktemp("pd")
    summary = run(case, out, grid=(200, 200), epsilon=0.2, feedback=0.1, mc_runs=400, vertex_runs=100,
                  horizon=40, relation="stationary", progress=False)
    return summary, out


def test_monte_carlo_never_below_the_bound(reduced_run):
    summary, _ = reduced_run
    assert {p["set"] for p in summary["points"]} == {"Theta", "Theta_tight"}
    assert {p["coupling"] for p in summary["points"]} == {"joint", "transitive"}
    informative = 0
    for p in summary["points"]:
        assert p["lower_bound"] <= p["mc"]["ci95"][1]
        assert p["mc"]["theta"]["theta"] == 1.0
        assert len(p["mc_vertices"]) == 32
        for v in p["mc_vertices"]:
            assert p["lower_bound"] <= v["ci95"][1], (p["set"], p["x0"], v["theta"])
        informative += p["lower_bound"] > 0.05
    assert informative >= 2


def test_joint_coupling_beats_transitivity_and_tight_set_helps(reduced_run):
    summary, out = reduced_run
    by = {(p["set"], p["coupling"], tuple(p["x0"])): p["lower_bound"] for p in summary["points"]}
    for x0 in [(-4.0, 4.0), (5.5, 0.0), (3.0, -1.0)]:
        for c in ("joint", "transitive"):
            assert by[("Theta_tight", c, x0)] >= by[("Theta", c, x0)] - 1e-9
        assert by[("Theta", "joint", x0)] >= by[("Theta", "transitive", x0)]
    # far from P1 the transitive bound for Θ is void, the joint one is not
    assert by[("Theta", "transitive", (-4.0, 4.0))] < 0.05
    assert by[("Theta", "joint", (-4.0, 4.0))] > 0.5
    sets = summary["sets"]
    assert sets["Theta"]["coupling"] == "joint" and sets["Theta/transitive"]["coupling"] == "transitive"
    assert sets["Theta/transitive"]["delta1_range"][1] > sets["Theta_tight/transitive"]["delta1_range"][1]
    assert sets["Theta"]["delta_max"] < sets["Theta/transitive"]["delta_max"]
    assert json.loads((out / "summary.json").read_text())["case"] == "package-delivery"
    for f in ("bounds.png", "value_Theta.png", "value_Theta_tight.png", "couplings.png", "trajectories.png"):
        assert (out / f).stat().st_size > 0


def test_theta_override_and_unknown_name(tmp_path):
    from subsim.errors import ModelError

    case = dataclasses.replace(CASES["package-delivery"], x0=[(5.5, 0.0)])
    with pytest.raises(ModelError, match="unknown parameters"):
        run(case, tmp_path / "x", grid=(60, 60), epsilon=0.4, mc_runs=10, theta={"mass": 1.0}, progress=False)
    assert not (tmp_path / "x").exists()
    s = run(case, tmp_path / "y", grid=(60, 60), epsilon=0.4, feedback=0.1, mc_runs=20, vertex_runs=10,
            relation="stationary", theta={"theta": 1.04}, horizon=20, compare=False, progress=False)
    assert all(p["mc"]["theta"]["theta"] == 1.04 for p in s["points"])
    # θ̄ = 1.04 lies in Θ but outside the tight Θ̄: the summary says so
    assert {p["set"]: p["mc"]["theta_in_set"] for p in s["points"]} == {"Theta": True, "Theta_tight": False}
    assert "Theta_tight" in s["warnings"][0]


@pytest.mark.parametrize("kwargs, exc, match", [
    ({"epsilon": 0.01}, "InfeasibleCouplingError", "radius above"),
    ({"epsilon": 0.01, "coupling": "transitive"}, "InfeasibleCouplingError", "must exceed 0.28"),
    ({"feedback": 1.0}, "ModelError", "feedback share"),
    ({"horizon": 0}, "ModelError", "horizon must be a positive integer"),
    ({"epsilon": -1.0}, "ModelError", "epsilon must be a positive number"),
    ({"coupling": "direct"}, "ModelError", "coupling must be one of"),
])
def test_bad_settings_fail_before_any_long_step(tmp_path, kwargs, exc, match):
    import subsim.errors as errors

    case = dataclasses.replace(CASES["package-delivery"], x0=[(5.5, 0.0)])
    settings = {"grid": (60, 60), "epsilon": 0.4, "feedback": 0.1, "mc_runs": 10, "relation": "stationary", **kwargs}
    with pytest.raises(getattr(errors, exc), match=match):
        run(case, tmp_path / "bad", progress=False, **settings)
    assert not (tmp_path / "bad").exists()


def test_the_growing_relation_with_the_cancelling_interface_holds_at_the_vertices(tmp_path):
    # the case's own construction (docs/method.md §5.7) on a reduced grid and horizon
    case = dataclasses.replace(CASES["package-delivery"], x0=[(-4.0, 4.0)], input_levels=(3, 3))
    s = run(case, tmp_path / "g", grid=(160, 160), horizon=20, feedback=0.2, compare=False, mc_runs=300,
            vertex_runs=60, progress=False)
    assert s["coupling"] == "growing" and s["delta_max"] == 0.0
    for p in s["points"]:
        assert p["lower_bound"] > 0.3
        assert p["lower_bound"] <= p["mc"]["ci95"][1]
        assert len(p["mc_vertices"]) == 32
        for v in p["mc_vertices"]:
            assert p["lower_bound"] <= v["ci95"][1], (p["set"], p["x0"], v["theta"])
