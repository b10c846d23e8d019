"""The design search: abstract inputs, the ε floor, choose_design and choose_growing."""

import numpy as np
import pytest

from subsim import Box, GaussianMixture, LinearSystem
from subsim.abstraction import Grid, abstract
from subsim.abstraction.grid import residual_halfwidths
from subsim.cases import CASES
from subsim.coupling import relation_for
from subsim.errors import InfeasibleCouplingError, ModelError
from subsim.spec.dfa import to_dfa
from subsim.synthesis.design import Design, DesignSearch, abstract_inputs, choose_design, choose_growing, \
    epsilon_floor
from subsim.synthesis.value_iteration import synthesize

POINTS = [[0.0, 0.0], [0.5, 0.0], [-1.0, 0.5]]


def linear(C=None):
    return LinearSystem(0.8 * np.eye(2), np.eye(2), GaussianMixture([1.0], [[0.0, 0.0]], 0.01 * np.eye(2)),
                        Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]), regions={"goal": Box([1, -0.5], [2, 0.5])},
                        output_matrix=C)


@pytest.fixture(scope="module")
def search():
    # every candidate a finalist, so that each has a full bound to compare the winner with
    system = linear()
    return system, choose_design(system, to_dfa("F goal", system.atoms), (30, 30), (3, 3), POINTS, horizon=10,
                                 feedbacks=[None, 0.1], finalists=4)


def test_abstract_inputs_shrunk_by_feedback():
    system = LinearSystem(0.5 * np.eye(2), np.eye(2), GaussianMixture([1.0], [[0.0, 0.0]], 0.01 * np.eye(2)),
                          Box([-2, -2], [2, 2]), Box([-1, 0], [1, 2]))
    k = np.array([0.1, 0.25])
    points = abstract_inputs(system, (3, 4), k)
    lo, hi = np.array([-1.0, 0.0]) + k, np.array([1.0, 2.0]) - k
    assert points.shape == (12, 2)
    assert np.all(points >= lo) and np.all(points <= hi)
    assert np.array_equal(points.min(axis=0), lo) and np.array_equal(points.max(axis=0), hi)
    for d, levels in enumerate((3, 4)):
        values = np.unique(points[:, d])
        assert values.size == levels
        np.testing.assert_allclose(np.diff(values), (hi[d] - lo[d]) / (levels - 1), rtol=1e-12)
    # every combination of levels once
    assert len({tuple(p) for p in points}) == 12


def test_abstract_inputs_span_the_box():
    system = linear()
    points = abstract_inputs(system, 5)
    assert points.shape == (25, 2)
    assert np.array_equal(points.min(axis=0), [-1.0, -1.0]) and np.array_equal(points.max(axis=0), [1.0, 1.0])


@pytest.mark.parametrize("share", [(-0.1, 0.1), (1.2, 0.1), (0.1, 1.0)])
def test_abstract_inputs_refuse_a_bad_share(share):
    with pytest.raises(ModelError) as info:
        abstract_inputs(linear(), 3, share)
    assert info.value.argument == "feedback"


@pytest.mark.parametrize("share", [None, (0.1, 0.1)])
def test_linear_floor_is_the_residual_norm(share):
    system = linear()
    grid = Grid(system.state_space, (30, 30))
    inputs = abstract_inputs(system, (3, 3), share)
    found, how = epsilon_floor(system, grid, inputs, 1, None, share)
    assert how == "gridding coupling"
    assert found == pytest.approx(np.linalg.norm(residual_halfwidths(grid.widths, 1)), rel=1e-12)
    with pytest.raises(InfeasibleCouplingError):
        relation_for(system, grid, inputs, 1, 0.99 * found, feedback=share)
    relation, report = relation_for(system, grid, inputs, 1, 1.01 * found, feedback=share)
    assert report.construction == "gridding" and relation.epsilon == pytest.approx(1.01 * found)


def test_linear_floor_with_an_output_map():
    C = np.array([[1.0, 0.0], [0.5, 2.0]])
    system = linear(C)
    grid = Grid(system.state_space, (30, 30))
    b = residual_halfwidths(grid.widths, 2)
    vertices = np.array([[sx * b[0], sy * b[1]] for sx in (-1, 1) for sy in (-1, 1)])
    found, _ = epsilon_floor(system, grid, abstract_inputs(system, 3), 2, None, None)
    assert found == pytest.approx(np.max(np.linalg.norm(vertices @ C.T, axis=1)), rel=1e-12)
    # the output map matters: with C = I the floor is the plain residual norm, smaller here
    assert found > np.linalg.norm(b) * 1.5


def test_known_model_floor_ignores_coupling():
    system = linear()
    grid = Grid(system.state_space, (30, 30))
    inputs = abstract_inputs(system, 3)
    assert epsilon_floor(system, grid, inputs, 1, None, None, coupling="transitive") == \
        epsilon_floor(system, grid, inputs, 1, None, None, coupling="joint")


def test_uncertain_joint_and_transitive_floors():
    model = CASES["package-delivery"].system
    grid = Grid(model.nominal.state_space, (30, 30))
    share = (0.1, 0.1)
    inputs = abstract_inputs(model.nominal, (3, 3), share)
    joint, how_joint = epsilon_floor(model, grid, inputs, 1, (1, 4), share)
    transitive, how_transitive = epsilon_floor(model, grid, inputs, 1, (1, 4), share, coupling="transitive")
    assert "joint" in how_joint and "piecewise-linear gridding" in how_transitive
    # the nominal model alone is known: the cancelling interface applies to it (G is invertible) and
    # removes the sine's remainder, so its floor is the residual's norm alone
    nominal, how_nominal = epsilon_floor(model.nominal, grid, inputs, 1, (1, 4), share)
    assert "cancelling interface" in how_nominal
    assert nominal == pytest.approx(np.linalg.norm(residual_halfwidths(grid.widths, 1)), rel=1e-9)
    # the nonlinear remainder lifts the floor above the plain residual's norm, and Θ lifts the joint one further
    assert np.linalg.norm(residual_halfwidths(grid.widths, 1)) < transitive < joint < np.inf
    with pytest.raises(InfeasibleCouplingError):
        relation_for(model, grid, inputs, 1, 0.99 * transitive, regions=(1, 4), feedback=share,
                     coupling="transitive")
    # carry=1 is the setting the joint floor is computed for ("auto" may pay the deviation in δ instead)
    with pytest.raises(InfeasibleCouplingError):
        relation_for(model, grid, inputs, 1, 0.99 * joint, regions=(1, 4), feedback=share, carry=1.0)


def test_choose_design_best_has_the_highest_bound(search):
    _, found = search
    assert isinstance(found, DesignSearch) and isinstance(found.best, Design)
    assert len(found.candidates) == 4
    assert {c.feedback for c in found.candidates} == {None, (0.1, 0.1)}
    assert all(c.error is None and c.bound is not None for c in found.candidates)
    assert found.best in found.candidates
    assert found.best.bound == max(c.bound for c in found.candidates)
    # the feedback pays: at 30x30 a zero gain leaves δ large
    assert found.best.feedback == (0.1, 0.1)


def test_choose_design_epsilons_are_factors_of_the_floor(search):
    system, found = search
    grid = Grid(system.state_space, (30, 30))
    for share in (None, (0.1, 0.1)):
        base, _ = epsilon_floor(system, grid, abstract_inputs(system, (3, 3), share), 1, None, share)
        eps = sorted(c.epsilon for c in found.candidates if c.feedback == share)
        assert eps == pytest.approx([1.1 * base, 1.4 * base], rel=1e-12)
        assert all(e > base for e in eps)


def test_choose_design_relation_is_certified(search):
    system, found = search
    assert found.report.construction == "gridding" and found.best.coupling == "gridding"
    assert found.relation.epsilon == pytest.approx(found.best.epsilon)
    assert found.relation.delta_max == found.best.delta_max
    assert found.best.bound == float(np.mean(found.result.lower_bound(POINTS)))
    # no allow_uncertified: the relation carries a certificate for this abstraction and model
    again = synthesize(found.abstraction, to_dfa("F goal", system.atoms), found.relation, horizon=10,
                       progress=False, model=system)
    np.testing.assert_array_equal(again.lower_bound(POINTS), found.result.lower_bound(POINTS))
    assert set(found.seconds) == {"surrogates", "finalists", "total"}
    assert found.seconds["total"] >= found.seconds["surrogates"]
    d = found.to_dict()
    assert d["best"]["epsilon"] == found.best.epsilon and len(d["candidates"]) == 4


def test_choose_design_certificate_refuses_another_abstraction(search):
    system, found = search
    other = abstract(system, (30, 30), abstract_inputs(system, (3, 3)), n_dfa_states=2, horizon=10)
    with pytest.raises(ModelError):
        synthesize(other, to_dfa("F goal", system.atoms), found.relation, horizon=10, progress=False)


def test_choose_design_all_infeasible():
    system = linear()
    grid = Grid(system.state_space, (20, 20))
    base, _ = epsilon_floor(system, grid, abstract_inputs(system, (3, 3)), 1, None, None)
    with pytest.raises(ModelError) as info:
        choose_design(system, to_dfa("F goal", system.atoms), (20, 20), (3, 3), POINTS, horizon=4,
                      epsilons=[0.5 * base, 0.9 * base], feedbacks=[None])
    assert info.value.argument == "epsilon"
    assert "no design candidate is feasible" in str(info.value)
    assert str(info.value).count("feedback=None") == 2


def test_choose_growing_picks_the_smallest_growth():
    system = CASES["package-delivery-lti"].system
    shares = [None, 0.05, (0.1, 0.2)]
    share, relation, rows = choose_growing(system, (30, 30), (3, 3), horizon=10, feedbacks=shares)
    assert [r["feedback"] for r in rows] == [None, [0.05, 0.05], [0.1, 0.2]]
    growth = [r["growth"] for r in rows]
    best = int(np.argmin(growth))
    assert share == (None if rows[best]["feedback"] is None else tuple(rows[best]["feedback"]))
    widths = system.narrowest_region_widths()
    assert float(np.sum(relation.halfwidths[1:] / widths)) == growth[best]
    assert relation.halfwidths[-1].tolist() == rows[best]["hH"]
    assert len(relation.halfwidths) == 11


def test_choose_growing_region_widths():
    system = CASES["package-delivery-lti"].system
    _, relation, rows = choose_growing(system, (30, 30), (3, 3), horizon=5, feedbacks=[None],
                                       region_widths=[1.0, 1.0])
    assert rows[0]["growth"] == pytest.approx(float(np.sum(relation.halfwidths[1:])), rel=1e-12)


def test_choose_design_with_an_output_map():
    # C scales the residual vertex by ~1.9 > 1.4, the largest default factor: every default candidate
    # falls below the floor epsilon_floor reports, and the search finds nothing feasible
    system = linear(np.array([[1.0, 0.0], [0.5, 2.0]]))
    grid = Grid(system.state_space, (20, 20))
    base, _ = epsilon_floor(system, grid, abstract_inputs(system, (3, 3)), 1, None, None)
    found = choose_design(system, to_dfa("F goal", system.atoms), (20, 20), (3, 3), POINTS, horizon=4,
                          feedbacks=[None])
    assert all(c.epsilon > base for c in found.candidates)
    assert found.best.error is None


def test_the_growing_search_falls_back_to_no_feedback_when_no_share_fits():
    from subsim import SymbolicDynamics, System
    from subsim.synthesis.design import GROWING_SHARES, growing_shares, search_growing

    # ∂f/∂u = 1/(4√u) has no finite enclosure over U = [0, 1]: no share of GROWING_SHARES fits
    noise = GaussianMixture([1.0], [[0.0, 0.0]], [np.eye(2) * 0.1])
    pump = System(SymbolicDynamics(["x1 + 0.5*sqrt(u1)", "x2 + 0.5*sqrt(u2)"], ["x1", "x2"], ["u1", "u2"]),
                  noise, Box([-5, -5], [5, 5]), Box([0, 0], [1, 1]), regions={"goal": Box([2, 2], [4, 4])})
    dfa = to_dfa("F goal", pump.atoms)
    found = search_growing(pump, dfa, (40, 40), (3, 3), [[0.0, 0.0]], horizon=4)
    assert found.share is None
    errors = [r for r in found.rows if "error" in r]
    assert len(errors) == len(GROWING_SHARES)
    assert all(r["feedback"] is None for r in found.rows if "bound" in r)
    # an input that enters through cos and sin: ∂f/∂u is bounded, so every share is tried
    robot = System(SymbolicDynamics(["x1 + u1*cos(u2)", "x2 + u1*sin(u2)"], ["x1", "x2"], ["u1", "u2"]),
                   noise, Box([-5, -5], [5, 5]), Box([-1, -1], [1, 1]), regions={"goal": Box([2, 2], [4, 4])})
    found = search_growing(robot, to_dfa("F goal", robot.atoms), (40, 40), (3, 3), [[0.0, 0.0]], horizon=4)
    assert not any("error" in r for r in found.rows)
    tried = {None if r["feedback"] is None else tuple(r["feedback"]) for r in found.rows}
    assert tried == {tuple(s) for s in growing_shares(robot)} | {None}
    # an explicit share list gets no fallback
    with pytest.raises(ModelError):
        search_growing(pump, dfa, (40, 40), (3, 3), [[0.0, 0.0]], horizon=4, feedbacks=[(0.1, 0.1), (0.2, 0.2)])
