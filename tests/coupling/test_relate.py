"""relation_for: the one entry point over the relation constructions (DESIGN §5)."""

import numpy as np
import pytest

from subsim import Box, ParameterBox, SymbolicDynamics, UncertainSystem
from subsim.abstraction import Grid
from subsim.coupling.relate import relation_for
from subsim.errors import ModelError
from subsim.models.uncertain import ParametricMixture
from subsim.synthesis.design import abstract_inputs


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
