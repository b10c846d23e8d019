"""relation_for: the composed relation of the pipeline."""

import numpy as np
import pytest

from subsim import Box, ParameterBox, SymbolicDynamics, UncertainSystem
from subsim.abstraction import Grid
from subsim.errors import ModelError
from subsim.models.uncertain import ParametricMixture
from subsim.problem.run import abstract_inputs, relation_for


def uncertain(C=None):
    dyn = SymbolicDynamics(["0.9*x1 + 0.1*sin(x2) + a*u1", "0.9*x2 + u2"], ["x1", "x2"], ["u1", "u2"], ["a"])
    noise = ParametricMixture([1.0], [[0.0, 0.0]], 0.05 * np.eye(2))
    box = ParameterBox({"a": (0.95, 1.05)}, {"a": 1.0})
    return UncertainSystem(dyn, noise, Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]), box, output_matrix=C)


def test_composed_relation_adds_delta1_and_delta2():
    m = uncertain()
    grid = Grid(m.state_space, (40, 40))
    inputs = abstract_inputs(m.nominal, (3, 3), (0.05, 0.05))
    rel, info = relation_for(m, grid, inputs, 1, 0.2, feedback=(0.05, 0.05), coupling="transitive")
    d1, d2 = info["delta1_range"], info["delta2_range"]
    assert rel.delta.shape in {(1, 9), (grid.n_cells, 9)}
    assert rel.delta_max == pytest.approx(min(1.0, d1[1] + d2[1]), rel=1e-9)
    assert np.all(np.abs(inputs) <= 0.95 + 1e-12)


def test_nonlinear_coupling_refuses_a_non_identity_output_map():
    m = uncertain(C=3 * np.eye(2))
    grid = Grid(m.state_space, (40, 40))
    with pytest.raises(ModelError, match="C"):
        relation_for(m, grid, abstract_inputs(m.nominal, (3, 3)), 1, 0.5)


def test_growing_relation_for_a_monolithic_case(tmp_path):
    import dataclasses

    from subsim.cases import CASES
    from subsim.problem.run import run_case

    case = dataclasses.replace(CASES["package-delivery-lti"], x0=[(-4.0, 4.0), (3.0, -1.0)])
    settings = dict(grid=(120, 120), mc_runs=400, horizon=30, progress=False)
    grown = run_case(case, tmp_path / "g", relation="growing", feedback="auto", **settings)
    fixed = run_case(case, tmp_path / "s", epsilon=0.3, feedback=0.1, **settings)
    assert grown["coupling"] == "growing" and grown["delta_max"] == 0.0
    assert len(grown["sets"]["known"]["feedback_candidates"]) == 2
    for g, f in zip(grown["points"], fixed["points"]):
        assert g["lower_bound"] <= g["mc"]["ci95"][1]
        assert g["lower_bound"] >= f["lower_bound"]
    assert min(p["lower_bound"] for p in grown["points"]) > 0.8


def test_a_failing_validation_keeps_the_synthesis_summary(tmp_path, monkeypatch):
    import dataclasses
    import json

    from subsim.problem import run as pipeline
    from subsim.cases import CASES
    from subsim.errors import DynamicsError

    def broken(*args, **kwargs):
        raise DynamicsError("simulated failure", argument="dynamics")

    monkeypatch.setattr(pipeline, "monte_carlo", broken)
    case = dataclasses.replace(CASES["package-delivery-lti"], x0=[(-4.0, 4.0)])
    with pytest.raises(DynamicsError, match="simulated failure"):
        pipeline.run_case(case, tmp_path / "r", grid=(60, 60), mc_runs=20, horizon=10, epsilon=0.3, feedback=0.1,
                          progress=False)
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["validation"]["status"] == "failed" and "simulated failure" in summary["validation"]["error"]
    assert summary["points"][0]["lower_bound"] >= 0 and "mc" not in summary["points"][0]
    assert (tmp_path / "r" / "synthesis.npz").exists()
    assert not list((tmp_path / "r").glob(".*.tmp"))
