"""Robust value iteration against a plain dense value iteration on small grids."""

import numpy as np
import pytest

from subsim import Box, GaussianMixture, System
from subsim.abstraction import abstract
from subsim.coupling import Relation
from subsim.errors import ModelError
from subsim.spec import to_dfa
from subsim.synthesis import RobustValueIteration, SynthesisProblem, SynthesisResult, solve, synthesize


def delivery_system():
    gm = GaussianMixture([0.8, 0.2], [[0, 0.4], [-0.4, -0.4]], 0.1 * np.eye(2))
    return System(
        lambda x, u: 0.9 * x + np.c_[0.3 * np.sin(0.2 * x[:, 1]), 0 * x[:, 1]] + u,
        gm, Box([-3, -3], [3, 3]), Box([-1, -1], [1, 1]),
        regions={"p1": Box([2, -0.5], [3, 0.5]), "p2": Box([0, -2.5], [0.5, 0.5]), "p3": Box([-2, -2], [-1, -1.5])},
    )


def dense_matrices(ab):
    g = ab.grid
    lo = g.centers() - g.widths / 2
    hi = lo + g.widths
    P = np.zeros((ab.n_inputs, ab.n_cells, ab.n_cells))
    for i in range(ab.n_cells):
        for u in range(ab.n_inputs):
            m = ab.operator.snapped_means[i, u]
            P[u, i] = ab.system.noise.box_probability(lo - m, hi - m)
    return P


def dense_robust_vi(ab, dfa, eps, delta, policy=None, iters=5000):
    """Plain Jacobi value iteration over the whole product (or evaluation of a fixed policy)."""
    P = dense_matrices(ab)
    lab = ab.labelling(eps)
    letters = [lab.letter_sets[s] for s in lab.signature_of_cell]
    V = np.zeros((dfa.n_states, ab.n_cells))
    V[dfa.accepting] = 1
    delta = np.broadcast_to(delta, (ab.n_cells, ab.n_inputs))
    for _ in range(iters):
        new = V.copy()
        for q in range(dfa.n_states):
            if q in (dfa.accepting, dfa.rejecting):
                continue
            W = np.array([min(V[dfa.transitions[q, s], j] for s in letters[j]) for j in range(ab.n_cells)])
            Q = np.einsum("uij,j->iu", P, W) - delta
            if policy is None:
                new[q] = np.clip(Q.max(axis=1), 0, 1)
            else:
                new[q] = np.clip(Q[np.arange(ab.n_cells), policy[q]], 0, 1)
        if np.abs(new - V).max() < 1e-13:
            return new
        V = new
    return V


@pytest.mark.slow
@pytest.mark.parametrize("spec", ["!p2 U p1", "F(p1 & (!p2 U p3))", "p3 | X(!p2 U (p1 & X p3))"])
def test_matches_dense_value_iteration(spec):
    system = delivery_system()
    ab = abstract(system, (14, 12), 3)
    dfa = to_dfa(spec, system.atoms)
    rng = np.random.default_rng(0)
    delta = rng.uniform(0, 0.02, size=(ab.n_cells, ab.n_inputs))
    eps = 0.2
    rel = Relation(eps, np.eye(2) / 1.0, delta)
    res = synthesize(ab, dfa, rel, tolerance=1e-12, progress=False, allow_uncertified=True)
    assert res.converged
    ref = dense_robust_vi(ab, dfa, eps, delta)
    assert np.abs(res.value - ref).max() < 1e-8
    # the returned policy attains the reported values (sound policy)
    achieved = dense_robust_vi(ab, dfa, eps, delta, policy=res.policy)
    assert np.all(achieved >= res.value - 1e-9)


def test_early_stop_is_still_a_lower_bound():
    system = delivery_system()
    ab = abstract(system, (14, 12), 3)
    dfa = to_dfa("F(p1 & (!p2 U p3))", system.atoms)
    rel = Relation(0.2, np.eye(2), 0.005)
    full = synthesize(ab, dfa, rel, tolerance=1e-12, progress=False, allow_uncertified=True)
    early = solve(SynthesisProblem(ab, dfa, rel, allow_uncertified=True), RobustValueIteration(max_iterations=3, progress=False))
    assert not early.converged
    assert np.all(early.value <= full.value + 1e-12)
    assert all(r.iterations <= 3 for r in early.reports)


def test_delta_lowers_the_bound_and_zero_inputs_cases():
    system = delivery_system()
    ab = abstract(system, (14, 12), 3)
    dfa = to_dfa("!p2 U p1", system.atoms)
    lo = synthesize(ab, dfa, Relation(0.2, np.eye(2), 0.05), progress=False, allow_uncertified=True)
    hi = synthesize(ab, dfa, Relation(0.2, np.eye(2), 0.0), progress=False, allow_uncertified=True)
    assert np.all(lo.value <= hi.value + 1e-12) and lo.value.sum() < hi.value.sum()


def test_lower_bound_and_round_trip(tmp_path):
    system = delivery_system()
    ab = abstract(system, (14, 12), 3)
    dfa = to_dfa("!p2 U p1", system.atoms)
    res = synthesize(ab, dfa, Relation(0.3, np.eye(2), 0.01), progress=False, allow_uncertified=True)
    x0 = np.array([[2.5, 0.0], [-2.0, 2.0], [0.2, -1.0]])
    lb = res.lower_bound(x0)
    assert lb[0] == 1.0  # starts in p1: accepted at once
    assert lb[2] == 0.0  # starts in p2: rejected at once
    q = res.initial_states(x0[1:2])[0]
    c = ab.centers
    related = np.einsum("ij,ij->i", x0[1] - c, x0[1] - c) <= 0.3**2
    assert lb[1] == res.value[q, related].max()
    res.save(tmp_path / "res")
    back = SynthesisResult.load(tmp_path / "res")
    assert np.array_equal(back.value, res.value) and np.array_equal(back.policy, res.policy)
    assert np.allclose(back.lower_bound(x0), lb)


def test_problem_validation():
    system = delivery_system()
    ab = abstract(system, (6, 6), 2)
    dfa = to_dfa("F q", ["q"])
    with pytest.raises(ModelError, match="atoms"):
        SynthesisProblem(ab, dfa, Relation(0.1, np.eye(2), 0.0), allow_uncertified=True)
    dfa = to_dfa("F p1", system.atoms)
    with pytest.raises(ModelError, match="broadcast"):
        SynthesisProblem(ab, dfa, Relation(0.1, np.eye(2), np.zeros((5, 4))), allow_uncertified=True)


@pytest.mark.parametrize("atoms", [("p1",), ("p2", "p1"), ("p3", "p1", "p2")])
def test_dfa_atom_order_and_subset(atoms):
    """The DFA's letters are bitmasks over its own atoms, whatever the system's region order."""
    system = delivery_system()
    ab = abstract(system, (14, 12), 3)
    spec = "!p2 U p1" if "p2" in atoms else "F p1"
    rel = Relation(0.2, np.eye(2), 0.004)
    res = synthesize(ab, to_dfa(spec, atoms), rel, tolerance=1e-12, progress=False, allow_uncertified=True)
    ref = synthesize(ab, to_dfa(spec, [a for a in system.atoms if a in atoms]), rel, tolerance=1e-12, progress=False, allow_uncertified=True)
    x0 = np.array([[-2.0, 2.0], [2.5, 0.0], [0.2, -1.0], [1.0, 1.0]])
    assert np.allclose(res.lower_bound(x0), ref.lower_bound(x0), atol=1e-12)


def dense_bounded_vi(ab, dfa, eps, delta, H, hold, adversarial=1):
    """Plain finite-horizon robust DP over the product, from dense matrices."""
    P = dense_matrices(ab)
    lab = ab.labelling(eps)
    letters = [lab.letter_sets[s] for s in lab.signature_of_cell]
    delta = np.broadcast_to(delta, (ab.n_cells, ab.n_inputs))
    V = np.zeros((dfa.n_states, ab.n_cells))
    V[dfa.accepting] = 1
    for _ in range(H):
        new = V.copy()
        for q in range(dfa.n_states):
            if q == dfa.rejecting or (q == dfa.accepting and not hold):
                continue
            if q == dfa.accepting:
                W = V[q]
            else:
                W = np.array([min(V[dfa.transitions[q, s], j] for s in letters[j]) for j in range(ab.n_cells)])
            Q = np.einsum("uij,j->iu", P, W) - delta
            Q = Q.reshape(ab.n_cells, -1, adversarial).min(axis=2)
            new[q] = np.clip(Q.max(axis=1), 0, 1)
        V = new
    return V


@pytest.mark.parametrize("hold", [False, True])
def test_finite_horizon_with_adversary_matches_dense(hold):
    from subsim.abstraction import InputSet

    gm = GaussianMixture([1.0], [[0.0, 0.0]], 0.05 * np.eye(2))
    system = System(lambda x, u: 0.9 * x + 0.5 * u[:, :2] + np.c_[0.3 * u[:, 2], 0 * u[:, 2]], gm,
                    Box([-2, -2], [2, 2]), Box([-1, -1, -1], [1, 1, 1]),
                    regions={"a": Box([1, -0.5], [2, 0.5]), "b": Box([-0.5, -2], [0, 0])})
    inputs = InputSet.product([[-1, 0], [1, 0], [0, 1], [0, -1]], [[-0.5], [0.5]], external=[0, 1], internal=[2])
    ab = abstract(system, (10, 9), inputs)
    dfa = to_dfa("!b U a", system.atoms)
    delta = np.random.default_rng(3).uniform(0, 0.01, size=(ab.n_cells, ab.n_inputs))
    H = 6
    res = synthesize(ab, dfa, Relation(0.1, np.eye(2), delta), horizon=H, hold=hold, progress=False, allow_uncertified=True)
    assert res.value.shape == (H + 1, dfa.n_states, ab.n_cells)
    ref = dense_bounded_vi(ab, dfa, 0.1, delta, H, hold, adversarial=2)
    assert np.abs(res.final_value - ref).max() < 1e-9
    assert res.inputs.shape == (4, 2)
    if hold:
        assert res.final_value[dfa.accepting].max() < 1
    else:
        assert np.all(res.final_value[dfa.accepting] == 1)
    # more steps can only help without hold
    if not hold:
        assert np.all(np.diff(res.value[:, 0], axis=0) >= -1e-12)


@pytest.mark.parametrize("hold", [False, True])
def test_bounded_operators_compute_only_live_states_and_match_dense(hold):
    gm = GaussianMixture([1.0], [[0.0, 0.0]], 0.05 * np.eye(2))
    system = System(lambda x, u: 0.9 * x + 0.5 * u, gm, Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]),
                    regions={"a": Box([1, -0.5], [2, 0.5]), "s": Box([-1.8, -1.8], [1.8, 1.8])})
    ab = abstract(system, (10, 9), 3)
    dfa = to_dfa("G[0,3] s & F[0,5] a", system.atoms)
    H = 6
    delta = np.random.default_rng(5).uniform(0, 0.01, size=(ab.n_cells, ab.n_inputs))
    res = synthesize(ab, dfa, Relation(0.1, np.eye(2), delta), horizon=H, hold=hold, progress=False,
                     allow_uncertified=True)
    live = dfa.live_states(H)
    fixed = {dfa.rejecting} | (set() if hold else {dfa.accepting})
    assert res.value.data.shape[0] == sum(len(states - fixed) for states in live)
    assert res.value.data.shape[0] < (H + 1) * dfa.n_varying_states  # the counters are not all stored
    ref = [dense_bounded_vi(ab, dfa, 0.1, delta, k, hold) for k in range(H + 1)]  # every state at every stage
    for k in range(H + 1):
        for q in live[H - k]:
            np.testing.assert_allclose(res.value[k][q], ref[k][q], atol=1e-9)
    x0 = np.array([[0.5, 0.0], [-1.0, 1.0]])
    q0 = res.initial_states(x0)
    assert all(q in live[0] for q in q0)


def test_float32_values_stay_below_float64_within_the_rounding_budget(tmp_path):
    system = delivery_system()
    ab = abstract(system, (12, 12), 3)
    dfa = to_dfa("F(p1 & (!p2 U p3))", system.atoms)
    H = 15
    rel = Relation(0.1, np.eye(2), 0.002)
    runs = {dtype: synthesize(ab, dfa, rel, horizon=H, progress=False, allow_uncertified=True,
                              value_storage=dtype) for dtype in ("float64", "float32")}
    v64, v32 = np.asarray(runs["float64"].value), np.asarray(runs["float32"].value)
    assert runs["float32"].value.data.dtype == np.float32
    # only the states whose rows vary are stored, at the times a run can be in them
    fixed = {dfa.accepting, dfa.rejecting}
    assert runs["float32"].value.data.shape[0] == sum(len(live - fixed) for live in dfa.live_states(H))
    assert np.all(v32 <= v64 + 1e-12)
    assert np.max(v64 - v32) <= H * 2.0**-24
    assert np.max(v64 - v32) > 0
    runs["float32"].save(tmp_path / "r")
    back = SynthesisResult.load(tmp_path / "r")
    np.testing.assert_array_equal(np.asarray(back.value), v32)
    np.testing.assert_array_equal(np.asarray(back.policy), np.asarray(runs["float32"].policy))
    with pytest.raises(ModelError, match="value_storage"):
        RobustValueIteration(value_storage="float16")
