"""A controller's policy table: the values and inputs the controller uses, and the metadata to apply them."""

import csv
import json

import numpy as np
import pytest

from subsim import Box, GaussianMixture, LinearSystem, abstract, synthesize, to_dfa
from subsim.abstraction.grid import Grid
from subsim.controller.export import export_policy
from subsim.controller.refined import RefinedController
from subsim.coupling.relate import relation_for
from subsim.errors import ModelError
from subsim.synthesis.design import abstract_inputs


@pytest.fixture(scope="module")
def controller():
    system = LinearSystem(0.8 * np.eye(2), np.eye(2), GaussianMixture([1.0], [[0.0, 0.0]], 0.04 * np.eye(2)),
                          Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]), regions={"goal": Box([1, -0.5], [2, 0.5])})
    inputs = abstract_inputs(system, (3, 3))
    relation, _ = relation_for(system, Grid(system.state_space, (20, 20)), inputs, 1, 0.4)
    result = synthesize(abstract(system, (20, 20), inputs), to_dfa("F goal", system.atoms), relation, horizon=4,
                        progress=False)
    return RefinedController.from_result(result)


def test_the_table_holds_the_controllers_values_and_inputs(controller, tmp_path):
    meta = export_policy(controller, tmp_path / "p")
    with open(tmp_path / "p.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == meta["columns"] == json.loads((tmp_path / "p.json").read_text())["columns"]
    body = rows[1:]
    states = meta["dfa_states"]
    assert controller.accepting not in states
    assert len(body) == 5 * len(states) * controller.grid.n_cells
    centers = controller.grid.centers()
    rng = np.random.default_rng(0)
    for r in (body[i] for i in rng.integers(len(body), size=40)):
        k, q, cell = int(r[0]), int(r[1]), int(r[2])
        np.testing.assert_array_equal([float(v) for v in r[3:5]], centers[cell])
        policy = np.asarray(controller.policy[k])[q, cell]
        np.testing.assert_array_equal([float(v) for v in r[5:7]], controller.inputs[policy])
        assert float(r[7]) == float(np.asarray(controller.value[k])[q, cell])
    assert meta["horizon"] == 4 and meta["dfa"]["initial"] == controller.initial
    assert meta["relation"]["epsilon"] == controller.epsilon and "steps_to_go" in meta["usage"]


def test_a_table_too_long_or_a_stage_outside_the_horizon_is_refused_before_writing(controller, tmp_path):
    with pytest.raises(ModelError) as err:
        export_policy(controller, tmp_path / "p", stages=[5])
    assert err.value.argument == "stages"
    with pytest.raises(ModelError, match="rows"):
        export_policy(controller, tmp_path / "p", max_rows=10)
    assert not list(tmp_path.iterdir())
    one = export_policy(controller, tmp_path / "first", stages=[4])
    assert one["stages"] == [4]
    with open(tmp_path / "first.csv") as fh:
        assert sum(1 for _ in fh) == 1 + len(one["dfa_states"]) * controller.grid.n_cells


def test_a_bounded_operator_exports_the_states_live_at_each_stage(tmp_path):
    system = LinearSystem(0.8 * np.eye(2), np.eye(2), GaussianMixture([1.0], [[0.0, 0.0]], 0.04 * np.eye(2)),
                          Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]), regions={"safe": Box([-1.5, -1.5], [1.5, 1.5])})
    inputs = abstract_inputs(system, (3, 3))
    relation, _ = relation_for(system, Grid(system.state_space, (12, 12)), inputs, 1, 0.6)
    dfa = to_dfa("G[0,3] safe", system.atoms)
    result = synthesize(abstract(system, (12, 12), inputs), dfa, relation, horizon=3, progress=False)
    export_policy(RefinedController.from_result(result), tmp_path / "p")
    with open(tmp_path / "p.csv") as fh:
        body = list(csv.reader(fh))[1:]
    live = dfa.live_states(3)
    seen = {(int(r[0]), int(r[1])) for r in body}
    # one varying state per stage (the counter's) of the DFA's four, and none at time 3: every run is decided
    assert seen == {(k, q) for k in range(4) for q in live[3 - k] if q not in (dfa.accepting, dfa.rejecting)}
    assert dfa.n_varying_states == 4 and len(seen) == 3 and len(body) == 3 * 144
