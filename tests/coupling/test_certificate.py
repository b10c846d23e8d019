"""A relation is used only with the abstraction it was certified for (issue: API hole)."""

import numpy as np
import pytest

from subsim import Box, GaussianMixture, LinearSystem, abstract, synthesize, to_dfa
from subsim.abstraction.grid import Grid
from subsim.coupling import Relation
from subsim.coupling.certificate import Certification
from subsim.errors import ModelError
from subsim.problem.run import abstract_inputs, relation_for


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
    with pytest.raises(ModelError, match="gain K differs"):
        synthesize(ab, dfa, dropped, progress=False)
    changed = Relation(relation.epsilon, relation.D, relation.delta, K=0.5 * relation.K,
                       certified_for=relation.certified_for)
    with pytest.raises(ModelError, match="gain K differs"):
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
    np.testing.assert_array_equal(back.certified_for.fingerprint, relation.certified_for.fingerprint)
