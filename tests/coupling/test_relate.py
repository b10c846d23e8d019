"""relation_for: the one entry point over the relation constructions (docs/method.md §5)."""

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
    rel, report = relation_for(m, grid, inputs, 1, 0.2, feedback=(0.05, 0.05), coupling="transitive")
    d1, d2 = report.delta1, report.delta2
    assert report.construction == "transitive" and report.ranges()["delta_range"][1] == rel.delta_max
    assert rel.delta.shape in {(1, 9), (grid.n_cells, 9)}
    assert rel.delta_max == pytest.approx(min(1.0, d1[1] + d2[1]), rel=1e-9)
    assert np.all(np.abs(inputs) <= 0.95 + 1e-12)


def test_nonlinear_coupling_refuses_a_non_identity_output_map():
    m = uncertain(C=3 * np.eye(2))
    grid = Grid(m.state_space, (40, 40))
    with pytest.raises(ModelError, match="C"):
        relation_for(m, grid, abstract_inputs(m.nominal, (3, 3)), 1, 0.5)


def test_a_new_construction_plugs_in_by_registering_it():
    # a trivial construction (the gridding relation with δ raised to 1: sound, and useless), added
    # without touching any module: relation_for, relate and floor find it by name
    from subsim import Box, GaussianMixture, LinearSystem, abstract, synthesize, to_dfa
    from subsim.coupling import relate as registry
    from subsim.coupling.relation import Relation

    class Pessimist:
        name = "pessimist"

        def floor(self, setup):
            return registry.floor(setup, "gridding")

        def relate(self, setup, epsilon, **options):
            base, _ = registry.relate(setup, epsilon, "gridding")
            relation = setup.certification().with_gain(base.K, setup.nominal.n_states).seal(
                Relation(base.epsilon, base.D, 1.0, K=base.K))
            return relation, registry.CouplingReport(self.name, "δ raised to 1", delta=relation.delta)

    system = LinearSystem(0.8 * np.eye(2), np.eye(2), GaussianMixture([1.0], [[0.0, 0.0]], 0.04 * np.eye(2)),
                          Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]), regions={"goal": Box([1, -0.5], [2, 0.5])})
    registry.register(Pessimist())
    try:
        grid = Grid(system.state_space, (20, 20))
        inputs = abstract_inputs(system, (3, 3))
        relation, report = relation_for(system, grid, inputs, 1, 0.4, coupling="pessimist")
        assert report.construction == "pessimist" and report.delta == (1.0, 1.0) and relation.delta_max == 1.0
        setup = registry.CouplingSetup(system, grid, registry.InputSet(inputs), 1)
        assert registry.floor(setup, "pessimist") == registry.floor(setup, "gridding")
        result = synthesize(abstract(system, (20, 20), inputs), to_dfa("F goal", system.atoms), relation,
                            horizon=3, progress=False)
        assert result.lower_bound([1.5, 0.0]) == 1.0  # the goal itself; nowhere else
        assert result.lower_bound([0.0, 0.0]) == 0.0
        with pytest.raises(ModelError, match="registered already"):
            registry.register(Pessimist())
    finally:
        registry.CONSTRUCTIONS.pop("pessimist", None)
    with pytest.raises(ModelError, match="coupling must be one of"):
        relation_for(system, Grid(system.state_space, (20, 20)), abstract_inputs(system, (3, 3)), 1, 0.4,
                     coupling="pessimist")


def test_the_gridding_construction_alone_is_refused_for_an_uncertain_model():
    m = uncertain()
    with pytest.raises(ModelError, match="known system"):
        relation_for(m, Grid(m.state_space, (40, 40)), abstract_inputs(m.nominal, (3, 3)), 1, 0.3,
                     coupling="gridding")


def test_only_a_construction_that_pays_for_theta_relates_an_uncertain_model():
    from subsim.abstraction.grid import InputSet
    from subsim.coupling import relate as registry

    m = uncertain()
    grid = Grid(m.state_space, (40, 40))
    setup = registry.CouplingSetup(m, grid, InputSet(abstract_inputs(m.nominal, (3, 3))), 1)
    with pytest.raises(ModelError, match="pays for Θ"):
        registry.relate(setup, 0.3, "gridding")
    known = registry.CouplingSetup(m.nominal, grid, InputSet(abstract_inputs(m.nominal, (3, 3))), 1)
    with pytest.raises(ModelError, match="relates an uncertain model"):
        registry.relate(known, 0.3, "transitive")
    # internal inputs are only known near their levels: their half-spacing must be given
    with pytest.raises(ModelError, match="input_halfwidths"):
        registry.CouplingSetup(m, grid, InputSet(abstract_inputs(m.nominal, (3, 3)), adversarial=3, external=[0]), 1)


def test_a_per_axis_epsilon_for_a_transitive_network_subsystem():
    # the linear coupling of an affine subsystem takes one precision per output axis, as before
    from subsim.models.uncertain import ParametricMixture
    from subsim.network import Network, Subsystem
    from subsim.network.local import LocalDesign, local_synthesis

    dyn = SymbolicDynamics(["0.8*x + g*u"], ["x"], ["u"], ["g"])
    box = ParameterBox({"g": (0.99, 1.01), "m": (-0.002, 0.002)}, {"g": 1.0, "m": 0.0})
    model = UncertainSystem(dyn, ParametricMixture([1.0], [["m"]], [[0.05**2]]), Box([-1.0], [1.0]),
                            Box([-0.4], [0.4]), box, regions={"goal": Box([0.4], [0.8])})
    net = Network([Subsystem("a", model, "F goal")], [], {})
    bounds = {}
    for eps in (0.1, (0.1,)):
        design = LocalDesign(grid=(200,), input_levels=(9,), epsilon=eps, feedback=(0.05,), coupling="transitive")
        result = local_synthesis(net, "a", design, horizon=5)
        assert result.report.construction == "transitive"
        bounds[np.ndim(eps)] = result.relation.delta_max
    assert bounds[0] == pytest.approx(bounds[1], rel=1e-6)
