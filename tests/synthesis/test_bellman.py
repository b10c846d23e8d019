"""The compiled Bellman step against the numpy formula it replaces (values and choices identical)."""

import numpy as np
import pytest

from subsim.errors import ModelError
from subsim.synthesis.bellman import robust_step


def reference(corr, gather, delta, adversarial):
    E = corr[gather] - np.broadcast_to(delta, gather.shape)
    if adversarial > 1:
        E = E.reshape(gather.shape[0], -1, adversarial).min(axis=2)
    best = np.argmax(E, axis=1)
    return np.clip(E[np.arange(len(E)), best], 0.0, 1.0), best


@pytest.mark.parametrize("adversarial", [1, 5])
@pytest.mark.parametrize("delta_shape", ["scalar", "inputs", "full"])
@pytest.mark.parametrize("dtype", [np.int32, np.int64])
def test_identical_to_the_numpy_step(adversarial, delta_shape, dtype):
    rng = np.random.default_rng(3)
    N, U, M = 500, 5 * adversarial, 900
    corr = np.append(rng.uniform(-0.1, 1.1, M), 0.0)
    corr[rng.integers(M, size=50)] = 0.5  # ties: the first maximum must win
    gather = rng.integers(0, M + 1, size=(N, U)).astype(dtype)
    delta = {"scalar": np.array(0.01), "inputs": rng.uniform(0, 0.05, (1, U)),
             "full": rng.uniform(0, 0.05, (N, U))}[delta_shape]
    value, choice = robust_step(corr, gather, delta, adversarial)
    ref_value, ref_choice = reference(corr, gather, delta, adversarial)
    np.testing.assert_array_equal(value, ref_value)
    np.testing.assert_array_equal(choice, ref_choice)


def test_successor_worst_matches_the_grouped_minimum():
    from subsim.synthesis.bellman import successor_worst

    rng = np.random.default_rng(5)
    values = rng.uniform(0, 1, (4, 300))
    groups = [(0,), (1, 3), (0, 2, 3)]
    group = rng.integers(0, 3, 300).astype(np.int32)
    table = np.full((3, 3), -1, dtype=np.int64)
    for g, succ in enumerate(groups):
        table[g, :len(succ)] = succ
    expected = np.array([values[list(groups[group[i]]), i].min() for i in range(300)])
    np.testing.assert_array_equal(successor_worst(values, group, table), expected)


def _cells(adversarial=5, N=60, M=200, seed=11):
    rng = np.random.default_rng(seed)
    U = 3 * adversarial
    corr = np.append(rng.uniform(-0.1, 1.1, M), 0.0)
    gather = rng.integers(0, M, size=(N, U)).astype(np.int64)  # never the trailing 0
    delta = rng.uniform(0, 0.05, (N, U))
    return corr, gather, delta


def test_a_nan_expectation_for_every_input_of_a_cell_is_an_error():
    # before: every comparison with NaN fails, the worst case stays +inf and clips to 1
    corr, gather, delta = _cells(adversarial=1)
    U = gather.shape[1]
    corr = np.append(corr, np.full(U, np.nan))
    gather = gather.copy()
    gather[7] = len(corr) - U + np.arange(U)  # cell 7 reads only NaN expectations
    with pytest.raises(ModelError, match=r"expectation E\[W\] of cell 7, input 0 is nan") as info:
        robust_step(corr, gather, delta, 1)
    assert info.value.argument == "corr"


def test_a_nan_at_one_adversarial_level_is_an_error():
    # before: the NaN level dropped out of the min over the adversary, an optimistic value
    corr, gather, delta = _cells(adversarial=5)
    corr = np.append(corr, np.nan)
    gather = gather.copy()
    gather[12, 7] = len(corr) - 1  # controller choice 1, adversarial level 2
    with pytest.raises(ModelError, match=r"cell 12, input 7 \(controller choice 1, adversarial level 2\)"):
        robust_step(corr, gather, delta, 5)


def test_a_nan_or_minus_inf_delta_is_an_error_naming_delta():
    corr, gather, delta = _cells(adversarial=5)
    for bad in (np.nan, -np.inf):
        d = delta.copy()
        d[30, 4] = bad
        with pytest.raises(ModelError, match=rf"delta of cell 30, input 4 .* is {bad}") as info:
            robust_step(corr, gather, d, 5)
        assert info.value.argument == "delta"
    with pytest.raises(ModelError, match=r"delta of cell 0, input 0 \(.*\) is nan"):
        robust_step(corr, gather, np.nan, 5)  # a scalar δ broadcast to every (cell, input)


def test_an_infinite_expectation_is_an_error_and_an_infinite_delta_is_not():
    corr, gather, delta = _cells(adversarial=1)
    c = np.append(corr, np.inf)
    g = gather.copy()
    g[3, 2] = len(c) - 1
    with pytest.raises(ModelError, match="cell 3, input 2 is inf"):
        robust_step(c, g, delta, 1)
    d = delta.copy()
    d[3, :] = np.inf  # every score -inf: the cell's bound is 0, pessimistic and sound
    value, _ = robust_step(corr, gather, d, 1)
    assert value[3] == 0.0


@pytest.mark.parametrize("adversarial", [1, 5])
def test_finite_inputs_give_the_reference_values(adversarial):
    corr, gather, delta = _cells(adversarial=adversarial)
    value, choice = robust_step(corr, gather, delta, adversarial)
    ref_value, ref_choice = reference(corr, gather, delta, adversarial)
    np.testing.assert_array_equal(value, ref_value)
    np.testing.assert_array_equal(choice, ref_choice)


def test_successor_worst_refuses_a_nan_successor_value():
    from subsim.synthesis.bellman import successor_worst

    values = np.full((3, 10), 0.5)
    values[2, 6] = np.nan  # DFA state 2 is the second successor of group 1
    group = np.array([0] * 6 + [1] * 4, dtype=np.int32)
    table = np.array([[0, -1], [1, 2]], dtype=np.int64)
    with pytest.raises(ModelError, match="DFA state 2 at cell 6 is nan") as info:
        successor_worst(values, group, table)
    assert info.value.argument == "values"
    # a constant-valued state read in place (row_of = -1) is checked the same way
    row_of, fill = np.array([0, 1, -1]), np.array([0.0, 0.0, np.nan])
    with pytest.raises(ModelError, match="DFA state 2 at cell 6 is nan"):
        successor_worst(values[:2], group, table, row_of, fill)
    values[2, 6] = 0.25
    np.testing.assert_array_equal(successor_worst(values, group, table), np.where(np.arange(10) == 6, 0.25, 0.5))


def test_a_float32_output_holds_the_values_rounded_down():
    from subsim.synthesis.staged import round_down

    rng = np.random.default_rng(8)
    N, U, M = 400, 6, 700
    corr = np.append(rng.uniform(-0.1, 1.1, M), 0.0)
    gather = rng.integers(0, M + 1, size=(N, U))
    delta = rng.uniform(0, 0.05, (N, U))
    value, choice = robust_step(corr, gather, delta, 2)
    out = np.empty(N, dtype=np.float32)
    stored, stored_choice = robust_step(corr, gather, delta, 2, out=out)
    assert stored is out
    np.testing.assert_array_equal(stored, round_down(value, np.float32))
    assert np.all(stored.astype(np.float64) <= value)
    np.testing.assert_array_equal(stored_choice, choice)
