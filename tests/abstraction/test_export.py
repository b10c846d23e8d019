"""Export of the abstraction × DFA product: round trip, semantics against the synthesis, errors."""

import numpy as np
import pytest

from subsim import Box, GaussianMixture, System
from subsim.abstraction import abstract, read_drn, write_drn, write_prism
from subsim.coupling import Relation
from subsim.errors import ModelError
from subsim.spec import to_dfa
from subsim.synthesis import synthesize

SPECS = ["!p2 U p1", "F(p1 & (!p2 U p3))"]


def small_system():
    """Delivery-like system with a downward drift: mass drains out of the grid, so the
    value iteration converges in a few hundred sweeps (a controller that can hover for
    free makes the F-spec converge very slowly)."""
    gm = GaussianMixture([0.8, 0.2], [[0, 0.4], [-0.4, -0.4]], 0.2 * np.eye(2))
    return System(
        lambda x, u: x + 0.6 * u + np.array([0.0, -0.3]),
        gm, Box([-3, -3], [3, 3]), Box([-1, -1], [1, 1]),
        regions={"p1": Box([2, -0.5], [3, 0.5]), "p2": Box([0, -2.5], [0.5, 0.5]),
                 "p3": Box([-2, -2], [-1, -1.5])},
    )


@pytest.fixture(scope="module")
def abstraction():
    return abstract(small_system(), (10, 8), 3)


def max_reach(model, target, iters=100_000, tol=1e-14):
    """Plain Jacobi value iteration for Pmax [F target] on the read-back MDP."""
    V = np.zeros(model.n_states)
    V[target] = 1.0
    starts = model.row_groups[:-1]
    for _ in range(iters):
        new = np.maximum.reduceat(model.transitions @ V, starts)
        new[target] = 1.0
        if np.abs(new - V).max() < tol:
            return new
        V = new
    raise AssertionError("value iteration did not converge")


@pytest.mark.parametrize("spec", SPECS)
def test_round_trip_matches_synthesis(abstraction, spec, tmp_path):
    ab = abstraction
    dfa = to_dfa(spec, ab.system.atoms)
    path = tmp_path / "product.drn"
    info = write_drn(path, ab, dfa)
    model = read_drn(path)

    assert model.model_type == "MDP"
    assert model.n_states == info["n_states"] and model.n_choices == info["n_choices"]
    assert model.transitions.nnz == info["n_transitions"]
    assert info["states"][0] == "accept" and info["states"][1] == "fail"
    assert model.states_with("accept").tolist() == [0] and model.states_with("fail").tolist() == [1]
    # one action per input in every product state, a single self-loop in accept and fail
    sizes = np.diff(model.row_groups)
    assert sizes[:2].tolist() == [1, 1] and np.all(sizes[2:] == ab.n_inputs)
    assert model.actions[2 : 2 + ab.n_inputs] == tuple(str(j) for j in range(ab.n_inputs))
    # the states are the (q, cell) pairs, and init marks (τ(q0, L(c)), c) for every cell
    letters = ab.system.letters(ab.outputs)
    q_first = dfa.transitions[dfa.initial, letters]
    for c in range(ab.n_cells):
        s = info["initial"][c]
        q = q_first[c]
        if q == dfa.accepting:
            assert s == 0
        elif q == dfa.rejecting:
            assert s == 1
        else:
            assert info["states"][s] == (q, c) and info["index"][q, c] == s
    assert set(model.initial.tolist()) == set(info["initial"].tolist())

    res = synthesize(ab, dfa, Relation(0.0, np.eye(2), 0.0), tolerance=1e-12, progress=False, allow_uncertified=True)
    assert res.converged
    V = max_reach(model, 0)
    expected = res.value[q_first, np.arange(ab.n_cells)]
    assert np.abs(V[info["initial"]] - expected).max() < 1e-8
    # and on every exported product state, not only the initial ones
    for s, st in enumerate(info["states"][2:], start=2):
        assert abs(V[s] - res.value[st]) < 1e-8


def test_rows_are_distributions(abstraction, tmp_path):
    dfa = to_dfa(SPECS[1], abstraction.system.atoms)
    write_drn(tmp_path / "m.drn", abstraction, dfa)
    model = read_drn(tmp_path / "m.drn")
    T = model.transitions
    assert np.all(T.data >= 0) and np.all(T.data <= 1)
    assert np.abs(np.asarray(T.sum(axis=1)).ravel() - 1).max() < 1e-12
    # targets ascending and unique within each choice (Storm's matrix builder needs it)
    for r in range(T.shape[0]):
        cols = T.indices[T.indptr[r] : T.indptr[r + 1]]
        assert np.all(np.diff(cols) > 0)
    # lost mass shows up as transitions to fail
    assert T[:, 1].nnz > 2


def test_probabilities_round_trip_exactly(abstraction, tmp_path):
    dfa = to_dfa(SPECS[0], abstraction.system.atoms)
    info = write_drn(tmp_path / "m.drn", abstraction, dfa)
    model = read_drn(tmp_path / "m.drn")
    P = abstraction.operator.sparse_matrix(2)
    s = next(i for i, st in enumerate(info["states"]) if isinstance(st, tuple))
    q, c = info["states"][s]
    row = model.choices(s)[2]
    # every grid successor that stays a product state keeps its probability bit for bit
    for cp, p in zip(P[c].indices, P[c].data):
        t = info["index"][dfa.transitions[q, abstraction.system.letters(abstraction.outputs[cp])], cp]
        if t >= 2 and p > 0:
            assert row[0, t] == p


def test_max_states_is_the_exact_limit(abstraction, tmp_path):
    dfa = to_dfa(SPECS[1], abstraction.system.atoms)
    n = write_drn(tmp_path / "a.drn", abstraction, dfa)["n_states"]
    assert write_drn(tmp_path / "b.drn", abstraction, dfa, max_states=n)["n_states"] == n
    with pytest.raises(ModelError, match=f"{n} states > max_states = {n - 1}"):
        write_drn(tmp_path / "c.drn", abstraction, dfa, max_states=n - 1)
    assert not (tmp_path / "c.drn").exists()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"epsilon": 0.1}, "game"),
        ({"epsilon": -1.0}, ">= 0"),
        ({"delta": 0.01}, "delta"),
        ({"delta": np.full((80, 9), 0.02)}, "delta"),
        ({"max_states": 10}, "max_states"),
        ({"max_states": 150}, "max_states"),
    ],
)
def test_refusals_write_nothing(abstraction, tmp_path, kwargs, match):
    dfa = to_dfa(SPECS[1], abstraction.system.atoms)
    path = tmp_path / "m.drn"
    with pytest.raises(ModelError, match=match):
        write_drn(path, abstraction, dfa, **kwargs)
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []


def test_unknown_atoms_and_zero_delta_array(abstraction, tmp_path):
    with pytest.raises(ModelError, match="atoms"):
        write_drn(tmp_path / "m.drn", abstraction, to_dfa("F q", ["q"]))
    info = write_drn(tmp_path / "m.drn", abstraction, to_dfa(SPECS[0], abstraction.system.atoms),
                     delta=np.zeros((80, 9)))
    assert info["n_states"] > 2


def test_read_drn_rejects_malformed(tmp_path):
    bad = tmp_path / "bad.drn"
    bad.write_text("@type: MDP\n@parameters\n\n@reward_models\n\n@nr_states\n2\n@nr_choices\n2\n@model\n"
                   "state 0 init\n\taction 0\n\t\t1 : 1.0\nstate 2\n\taction 0\n\t\t1 : 1.0\n")
    with pytest.raises(ModelError, match="consecutive"):
        read_drn(bad)
    bad.write_text("@type: MDP\n@nr_states\n1\n@model\nstate 0 [1] init\n\taction 0\n\t\t0 : 1\n")
    with pytest.raises(ModelError, match="rewards"):
        read_drn(bad)


def test_write_prism(abstraction, tmp_path):
    dfa = to_dfa(SPECS[1], abstraction.system.atoms)
    info = write_prism(tmp_path / "m", abstraction, dfa)
    drn = write_drn(tmp_path / "m.drn", abstraction, dfa)
    model = read_drn(tmp_path / "m.drn")
    lines = (tmp_path / "m.tra").read_text().splitlines()
    assert lines[0] == f"{info['n_states']} {info['n_choices']} {info['n_transitions']}"
    assert info["n_transitions"] == drn["n_transitions"] == len(lines) - 1
    entries = np.array([ln.split() for ln in lines[1:]], dtype=float)
    rows = model.row_groups[entries[:, 0].astype(int)] + entries[:, 1].astype(int)
    dense = model.transitions.toarray()
    assert np.array_equal(dense[rows, entries[:, 2].astype(int)], entries[:, 3])
    lab = (tmp_path / "m.lab").read_text().splitlines()
    assert lab[0] == '0="init" 1="accept" 2="fail"'
    init = {int(ln.split(":")[0]) for ln in lab[1:] if "0" in ln.split(":")[1].split()}
    assert init == set(model.initial.tolist())


@pytest.mark.storm
@pytest.mark.parametrize("spec", SPECS)
def test_storm_agrees(abstraction, spec, tmp_path):
    stormpy = pytest.importorskip("stormpy")
    dfa = to_dfa(spec, abstraction.system.atoms)
    path = tmp_path / "product.drn"
    info = write_drn(path, abstraction, dfa)
    model = stormpy.build_model_from_drn(str(path))
    assert model.nr_states == info["n_states"] and model.nr_choices == info["n_choices"]
    assert set(model.initial_states) == set(info["initial"].tolist())
    prop = stormpy.parse_properties('Pmax=? [F "accept"]')[0]
    result = stormpy.model_checking(model, prop)  # values for all states
    if hasattr(result, "get_value_vector"):  # stormpy >= 2
        values = np.array(result.get_value_vector())
    else:  # stormpy 1.x
        values = np.array(result.get_values())
    assert values.shape == (info["n_states"],)
    res = synthesize(abstraction, dfa, Relation(0.0, np.eye(2), 0.0), tolerance=1e-12, progress=False, allow_uncertified=True)
    letters = abstraction.system.letters(abstraction.outputs)
    q_first = dfa.transitions[dfa.initial, letters]
    expected = res.value[q_first, np.arange(abstraction.n_cells)]
    # Storm's default solver stops at a precision of 1e-6 (relative), hence the looser tolerance
    assert np.abs(values[info["initial"]] - expected).max() < 1e-5
