"""The compiled Bellman step against the numpy formula it replaces (values and choices identical)."""

import numpy as np
import pytest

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
