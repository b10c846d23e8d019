"""A relation is used only with the abstraction it was certified for (issue: API hole)."""

import copy

import numpy as np
import pytest

from subsim import Box, GaussianMixture, LinearSystem, abstract, synthesize, to_dfa
from subsim.abstraction.grid import Grid
from subsim.coupling import Relation
from subsim.coupling.certificate import Certification
from subsim.errors import ModelError
from subsim.coupling.relate import relation_for
from subsim.synthesis.design import abstract_inputs


def _system(a=0.8):
    return LinearSystem(
        a * np.eye(2), np.eye(2), GaussianMixture([1.0], [[0.0, 0.0]], 0.04 * np.eye(2)),
        Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]),
        regions={"goal": Box([1, -0.5], [2, 0.5])},
    )


@pytest.fixture(scope="module")
def certified():
    system = _system()
    inputs = abstract_inputs(system, (3, 3))
    relation, _ = relation_for(system, Grid(system.state_space, (40, 40)), inputs, 3, 0.1)
    return system, inputs, relation


def test_the_certified_abstraction_is_accepted(certified):
    system, inputs, relation = certified
    ab = abstract(system, (40, 40), inputs, subcells=3)
    res = synthesize(ab, to_dfa("F goal", system.atoms), relation, progress=False)
    assert res.lower_bound([1.5, 0.0]) > 0.9


@pytest.mark.parametrize("grid, subcells, levels, a, match", [
    ((20, 20), 1, (3, 3), 0.8, "grid of"),
    ((40, 40), 1, (3, 3), 0.8, "sub-cells"),
    ((40, 40), 3, (2, 3), 0.8, "abstract inputs"),
    ((40, 40), 3, (3, 3), 0.7, "nominal model"),
])
def test_a_mismatch_is_refused(certified, grid, subcells, levels, a, match):
    _, _, relation = certified
    system = _system(a)
    ab = abstract(system, grid, abstract_inputs(system, levels), subcells=subcells)
    with pytest.raises(ModelError, match=match):
        synthesize(ab, to_dfa("F goal", system.atoms), relation, progress=False)


def test_a_hand_built_relation_needs_consent(certified):
    system, inputs, relation = certified
    ab = abstract(system, (40, 40), inputs, subcells=3)
    bare = Relation(relation.epsilon, relation.D, relation.delta)
    dfa = to_dfa("F goal", system.atoms)
    with pytest.raises(ModelError, match="no certification"):
        synthesize(ab, dfa, bare, progress=False)
    assert synthesize(ab, dfa, bare, progress=False, allow_uncertified=True).converged


def test_feedback_gain_cannot_be_dropped_and_inputs_must_leave_room():
    system = _system()
    share = (0.1, 0.1)
    inputs = abstract_inputs(system, (3, 3), share)
    relation, _ = relation_for(system, Grid(system.state_space, (40, 40)), inputs, 1, 0.2, feedback=share)
    assert relation.K is not None and np.any(relation.K)
    ab = abstract(system, (40, 40), inputs)
    dfa = to_dfa("F goal", system.atoms)
    dropped = Relation(relation.epsilon, relation.D, relation.delta, certified_for=relation.certified_for)
    with pytest.raises(ModelError, match="numbers .* are not the ones its certification was issued for"):
        synthesize(ab, dfa, dropped, progress=False)
    changed = Relation(relation.epsilon, relation.D, relation.delta, K=0.5 * relation.K,
                       certified_for=relation.certified_for)
    with pytest.raises(ModelError, match="numbers .* are not the ones its certification was issued for"):
        synthesize(ab, dfa, changed, progress=False)
    assert synthesize(ab, dfa, relation, progress=False).K is not None
    with pytest.raises(ModelError, match="leave the input space"):
        relation_for(system, Grid(system.state_space, (40, 40)), abstract_inputs(system, (3, 3)), 1, 0.1,
                     feedback=share)


def test_coupling_to_relation_checks_the_residual():
    from subsim.coupling import gridding_coupling

    system = _system()
    fine = abstract(system, (40, 40), 3, subcells=3)
    coarse = abstract(system, (20, 20), 3)
    c = gridding_coupling(system.A, system.B, fine.residual_halfwidths(), system.noise.cholesky[:1], 0.1)
    assert c.to_relation(abstraction=fine).certified_for is not None
    with pytest.raises(ModelError, match="residual"):
        c.to_relation(abstraction=coarse)


def test_certification_round_trips(certified, tmp_path):
    _, _, relation = certified
    relation.save(tmp_path / "rel")
    back = Relation.load(tmp_path / "rel")
    assert isinstance(back.certified_for, Certification)
    assert back.certified_for.counts == relation.certified_for.counts
    assert back.certified_for.model == relation.certified_for.model
    assert back.certified_for.covers == relation.certified_for.covers


# --------------------------------------------------------------------------- issue 14: exact binding

def _known(expr: str, name: str = "f"):
    from subsim import System
    from subsim.models.symbolic import SymbolicDynamics

    return System(SymbolicDynamics([expr], ["x"], ["u"]), GaussianMixture([1.0], [[0.0]], [[0.05**2]]),
                  Box([-2], [2]), Box([-1], [1]), regions={"goal": Box([1], [1.5])}, name=name)


GRID = 20  # cells on [-2, 2]: width 0.2, centres -1.9, -1.7, ..., 1.9
CERTIFIED = "0.5*x + 0.1*sin(x) + 0.5*u"


@pytest.fixture(scope="module")
def nonlinear_relation():
    system = _known(CERTIFIED)
    inputs = abstract_inputs(system, (3,))
    relation, _ = relation_for(system, Grid(system.state_space, (GRID,)), inputs, 1, 0.3)
    return system, inputs, relation


def test_the_certified_nonlinear_model_is_accepted(nonlinear_relation):
    system, inputs, relation = nonlinear_relation
    # sympy's canonical form is what is recorded: the same expression written otherwise is the same model
    same = _known("0.1*sin(x) + 0.5*x + 0.25*u + 0.25*u", name="rebuilt")
    ab = abstract(same, (GRID,), inputs)
    assert synthesize(ab, to_dfa("F goal", same.atoms), relation, horizon=3, progress=False).horizon == 3


@pytest.mark.parametrize("expr", [
    # a cubic through the three probe cells the old fingerprint compared (-1.9, 0.1, 1.9)
    CERTIFIED + " + 0.3*(x + 1.9)*(x - 0.1)*(x - 1.9)",
    # zero at every cell centre: the abstraction (an MDP) is the same, the model is not
    CERTIFIED + " + 0.05*cos(pi*(x + 1.9)/0.2 - pi/2)",
    # the same expression with a coefficient that differs in the 13th digit
    "0.5*x + 0.1000000000001*sin(x) + 0.5*u",
])
def test_look_alike_models_are_refused(nonlinear_relation, expr):
    _, inputs, relation = nonlinear_relation
    other = _known(expr)
    ab = abstract(other, (GRID,), inputs)
    centres = ab.grid.centers()
    u = np.repeat(inputs, len(centres), axis=0)
    x = np.tile(centres, (len(inputs), 1))
    if "cos" in expr:  # the look-alike agrees with the certified model at every cell centre
        np.testing.assert_allclose(other.mean(x, u), _known(CERTIFIED).mean(x, u), atol=1e-12)
    with pytest.raises(ModelError, match="another nominal model: its dynamics differ"):
        synthesize(ab, to_dfa("F goal", other.atoms), relation, horizon=3, progress=False)


def test_a_callable_model_cannot_use_a_certified_relation(nonlinear_relation):
    from subsim import System

    system, inputs, relation = nonlinear_relation
    same_function = System(lambda x, u: 0.5 * x + 0.1 * np.sin(x) + 0.5 * u, system.noise, system.state_space,
                           system.input_space, regions=system.regions)
    ab = abstract(same_function, (GRID,), inputs)
    with pytest.raises(ModelError, match="Python callable"):
        synthesize(ab, to_dfa("F goal", system.atoms), relation, horizon=3, progress=False)
    with pytest.raises(ModelError, match="Python callable"):
        relation_for(same_function, Grid(system.state_space, (GRID,)), inputs, 1, 0.3)


def test_other_noise_output_or_spaces_are_refused(certified):
    from subsim import LinearSystem

    _, inputs, relation = certified
    base = _system()
    dfa = to_dfa("F goal", base.atoms)
    variants = {
        "noise": LinearSystem(base.A, base.B, GaussianMixture([1.0], [[0.0, 0.0]], 0.0401 * np.eye(2)),
                              base.state_space, base.input_space, regions=base.regions),
        "input space": LinearSystem(base.A, base.B, base.noise, base.state_space, Box([-1, -1], [1, 1.5]),
                                    regions=base.regions),
    }
    for what, other in variants.items():
        ab = abstract(other, (40, 40), inputs, subcells=3)
        with pytest.raises(ModelError, match=f"its {what} differ"):
            synthesize(ab, dfa, relation, progress=False)


def _uncertain(low: float, high: float, noise_mean="m"):
    from subsim import ParameterBox, UncertainSystem
    from subsim.models.symbolic import SymbolicDynamics
    from subsim.models.uncertain import ParametricMixture

    dyn = SymbolicDynamics(["a*x + 0.5*u"], ["x"], ["u"], ["a"])
    box = ParameterBox({"a": (low, high), "m": (-0.01, 0.01)}, {"a": 0.5, "m": 0.0})
    return UncertainSystem(dyn, ParametricMixture([1.0], [[noise_mean]], [[0.05**2]]), Box([-2], [2]),
                           Box([-1], [1]), box, regions={"goal": Box([1], [1.5])})


def test_a_relation_for_one_theta_is_refused_for_another(tmp_path):
    from subsim.controller.refined import RefinedController

    narrow, wide = _uncertain(0.49, 0.51), _uncertain(0.45, 0.55)
    inputs = abstract_inputs(narrow.nominal, (3,))
    relation, _ = relation_for(narrow, Grid(narrow.state_space, (GRID,)), inputs, 1, 0.3)
    ab = abstract(narrow.nominal, (GRID,), inputs)  # the same nominal model: only Θ tells them apart
    dfa = to_dfa("F goal", narrow.atoms)
    with pytest.raises(ModelError, match=r"parameter set Θ = \{a ∈ \[0.49, 0.51\].*not for the model's Θ = "
                                         r"\{a ∈ \[0.45, 0.55\]"):
        synthesize(ab, dfa, relation, horizon=3, progress=False, model=wide)
    result = synthesize(ab, dfa, relation, horizon=3, progress=False, model=narrow)
    assert result.covers["parameters"]["bounds"]["a"] == [0.49, 0.51]
    # the record travels with the result and the controller, through files too
    result.save(tmp_path / "syn")
    controller = RefinedController.from_result(type(result).load(tmp_path / "syn"))
    controller.save(tmp_path / "ctl")
    controller = RefinedController.load(tmp_path / "ctl")
    controller.check_model(narrow)
    with pytest.raises(ModelError, match="parameter set"):
        controller.check_model(wide)
    assert controller.covers_parameters({"a": 0.5, "m": 0.0})
    assert not controller.covers_parameters({"a": 0.53, "m": 0.0})
    # the noise is part of the class: a mixture whose mean is fixed is another class
    fixed_noise = _uncertain(0.49, 0.51, noise_mean=0.0)
    with pytest.raises(ModelError, match="noise"):
        synthesize(ab, dfa, relation, horizon=3, progress=False, model=fixed_noise)


# --------------------------------------------------------------------------- review of issue 14


def test_to_relation_refuses_a_system_the_coupling_was_not_solved_for():
    from subsim.coupling import gridding_coupling

    system = _system()
    ab = abstract(system, (40, 40), 3, subcells=3)
    quiet = LinearSystem(system.A, system.B, GaussianMixture([1.0], [[0.0, 0.0]], 4e-4 * np.eye(2)),
                         system.state_space, system.input_space, regions=system.regions)
    c = gridding_coupling(system.A, system.B, ab.residual_halfwidths(), system.noise.cholesky[:1], 0.1)
    with pytest.raises(ModelError, match="another noise"):
        c.to_relation(abstraction=abstract(quiet, (40, 40), 3, subcells=3))
    other = LinearSystem(0.7 * np.eye(2), system.B, system.noise, system.state_space, system.input_space,
                         regions=system.regions)
    with pytest.raises(ModelError, match=r"another dynamics \(A, B\)"):
        c.to_relation(abstraction=abstract(other, (40, 40), 3, subcells=3))


def test_to_relation_refuses_nonlinear_models(nonlinear_relation):
    from subsim.coupling.nonlinear import nonlinear_gridding_coupling

    system, inputs, _ = nonlinear_relation
    dynamics, theta = system.symbolic
    grid = Grid(system.state_space, (GRID,))
    c, _ = nonlinear_gridding_coupling(dynamics, theta, grid, 1, system.input_space.lower, system.input_space.upper,
                                       system.noise.cholesky[:1], 0.3)
    with pytest.raises(ModelError, match="LinearSystem only"):
        c.to_relation(abstraction=abstract(system, (GRID,), inputs))


def test_symbolic_dynamics_decide_their_affine_form_themselves():
    from subsim import System
    from subsim.models.symbolic import SymbolicDynamics

    with pytest.raises(ModelError, match="affine is decided from symbolic dynamics"):
        System(SymbolicDynamics(["0.5*x + 0.5*u"], ["x"], ["u"]), GaussianMixture([1.0], [[0.0]], [[0.01]]),
               Box([-2], [2]), Box([-1], [1]), affine=(np.eye(1), np.eye(1), np.array([1.2])))


def test_an_input_set_with_other_adversarial_levels_is_refused(certified):
    from subsim.abstraction import InputSet

    system, inputs, relation = certified
    # the same nine input vectors, but the second component now an adversary's
    adversarial = InputSet(inputs, adversarial=3, external=[0])
    ab = abstract(system, (40, 40), adversarial, subcells=3)
    with pytest.raises(ModelError, match="adversarial level"):
        synthesize(ab, to_dfa("F goal", system.atoms), relation, progress=False)


def test_a_certificate_reused_with_other_numbers_is_refused(certified):
    import dataclasses

    from subsim.coupling import growing_relation

    system, inputs, relation = certified
    ab = abstract(system, (40, 40), inputs, subcells=3)
    dfa = to_dfa("F goal", system.atoms)
    for forged in (Relation(relation.epsilon, relation.D, 0.0, K=relation.K, certified_for=relation.certified_for),
                   Relation(0.5 * relation.epsilon, relation.D, relation.delta, K=relation.K,
                            certified_for=relation.certified_for)):
        with pytest.raises(ModelError, match="numbers .* are not the ones"):
            synthesize(ab, dfa, forged, progress=False)
    # composing with an identity relation only adds δ: the result stays certified
    wider = relation.compose(Relation(0.0, relation.D, 0.01))
    assert synthesize(ab, dfa, wider, progress=False).lower_bound([1.5, 0.0]) > 0.5
    grown = growing_relation(system, Grid(system.state_space, (40, 40)), inputs, 3, 4)
    ab_g = abstract(system, (40, 40), inputs, subcells=3)
    assert synthesize(ab_g, dfa, grown, horizon=4, progress=False).horizon == 4
    smaller = dataclasses.replace(grown, halfwidths=0.5 * grown.halfwidths)
    with pytest.raises(ModelError, match="numbers .* are not the ones"):
        synthesize(ab_g, dfa, smaller, horizon=4, progress=False)


def test_the_model_class_includes_the_output_map_and_the_spaces(tmp_path):
    from subsim.controller.refined import RefinedController

    model = _uncertain(0.49, 0.51)
    inputs = abstract_inputs(model.nominal, (3,))
    relation, _ = relation_for(model, Grid(model.state_space, (GRID,)), inputs, 1, 0.3)
    ab = abstract(model.nominal, (GRID,), inputs)
    result = synthesize(ab, to_dfa("F goal", model.atoms), relation, horizon=3, progress=False, model=model)
    controller = RefinedController.from_result(result)
    from subsim import UncertainSystem

    def variant(**changes):
        args = dict(regions=model.regions, output_matrix=model.output_matrix)
        spaces = {"state_space": model.state_space, "input_space": model.input_space}
        spaces.update({k: v for k, v in changes.items() if k in spaces})
        args.update({k: v for k, v in changes.items() if k == "output_matrix"})
        return UncertainSystem(model.dynamics, model.noise, spaces["state_space"], spaces["input_space"],
                               model.parameters, **args)

    for what, other in (("output map", variant(output_matrix=[[-1.0]])),
                        ("input space", variant(input_space=Box([-0.1], [0.1]))),
                        ("state space", variant(state_space=Box([-3], [3])))):
        with pytest.raises(ModelError, match=what):
            controller.check_model(other)
    controller.check_model(variant())


def test_compose_does_not_launder_a_forged_relation(certified):
    _, _, relation = certified
    forged = Relation(0.01, relation.D, 0.0, K=relation.K, certified_for=relation.certified_for)
    with pytest.raises(ModelError, match="numbers .* are not the ones"):
        forged.compose(Relation.identity(2, 0.0))


def test_a_number_changed_after_the_check_is_refused_by_solve(certified):
    from subsim.synthesis.value_iteration import RobustValueIteration, SynthesisProblem, solve

    system, inputs, relation = certified
    ab = abstract(system, (40, 40), inputs, subcells=3)
    mine = copy.copy(relation)  # the fixture's relation stays intact
    problem = SynthesisProblem(ab, to_dfa("F goal", system.atoms), mine)
    mine.epsilon = 0.5 * relation.epsilon
    with pytest.raises(ModelError, match="changed after it was checked"):
        solve(problem, RobustValueIteration(horizon=3, progress=False))
