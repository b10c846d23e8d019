"""The convolution-and-gather operator against dense box probabilities of the mixture."""

import mpmath
import numpy as np
import pytest

from subsim import Box, GaussianMixture, LinearSystem, System
from subsim.abstraction import Grid, TransitionOperator, abstract
from subsim.abstraction.operator import interval_probability
from subsim.errors import ModelError


def dense_expectation(ab, W):
    """E[W] from the mixture's box probabilities of every cell (independent of the FFT path)."""
    g = ab.grid
    lo = g.centers() - g.widths / 2
    hi = lo + g.widths
    out = np.zeros((ab.n_cells, ab.n_inputs))
    for i in range(ab.n_cells):
        for u in range(ab.n_inputs):
            m = ab.operator.snapped_means[i, u]
            out[i, u] = ab.system.noise.box_probability(lo - m, hi - m) @ W
    return out


MIXTURES = {
    "gauss-1d": (GaussianMixture([1.0], [[0.0]], [[0.05]]), 1),
    "homo-2d": (GaussianMixture([0.8, 0.2], [[0, 0.3], [-0.3, -0.3]], 0.04 * np.eye(2)), 2),
    "hetero-2d": (GaussianMixture([0.6, 0.4], [[0.1, 0], [-0.2, 0.1]],
                                  [np.diag([0.04, 0.09]), np.diag([0.02, 0.05])]), 2),
    "homo-3d": (GaussianMixture([0.3, 0.7], [[0.1, 0, 0], [0, 0, -0.1]], np.diag([0.05, 0.02, 0.08])), 3),
}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n.endswith("3d") else n
                                  for n in MIXTURES])
@pytest.mark.parametrize("subcells", [1, 2, 3])
def test_expectation_matches_dense(name, subcells):
    gm, n = MIXTURES[name]
    counts = {1: (15,), 2: (9, 7), 3: (5, 4, 6)}[n]
    rng = np.random.default_rng(1)
    A = np.diag(rng.uniform(0.5, 1.1, n))
    system = LinearSystem(A, np.eye(n), gm, Box(-np.ones(n), np.ones(n)), Box(-0.6 * np.ones(n), 0.6 * np.ones(n)))
    tol = 1e-9
    ab = abstract(system, counts, 3, subcells=subcells, tail_tolerance=tol)
    W = rng.random(ab.n_cells)
    E = ab.operator.expectation(W)
    ref = dense_expectation(ab, W)
    gap = ref - E
    # sound (never above the exact value) and tight up to the dropped tail mass
    assert gap.min() >= 0
    assert gap.max() <= tol + 1e-11


def test_sparse_matrix_agrees_and_rows_lose_boundary_mass():
    gm, _ = MIXTURES["homo-2d"]
    system = LinearSystem(np.eye(2), np.eye(2), gm, Box([-1, -1], [1, 1]), Box([-1, -1], [1, 1]))
    ab = abstract(system, (8, 8), 3)
    W = np.random.default_rng(2).random(ab.n_cells)
    ref = dense_expectation(ab, W)
    for u in range(ab.n_inputs):
        P = ab.operator.sparse_matrix(u)
        assert np.allclose(P @ W, ref[:, u], atol=1e-9)
        rows = np.asarray(P.sum(axis=1)).ravel()
        assert np.all(rows <= 1 + 1e-12)
    # input (-1, -1) pushes the corner cell's mean out of the grid: most mass is lost
    corner = 0
    assert ab.operator.sparse_matrix(0)[corner].sum() < 0.3


def test_snapping_error_within_subcell():
    gm, _ = MIXTURES["homo-2d"]
    system = System(lambda x, u: np.sin(3 * x) + u, gm, Box([-1, -1], [1, 1]), Box([-1, -1], [1, 1]))
    for s in (1, 2, 4):
        ab = abstract(system, (10, 13), 3, subcells=s)
        c = np.repeat(ab.centers, ab.n_inputs, axis=0)
        u = np.tile(ab.inputs.points, (ab.n_cells, 1))
        exact = system.mean(c, u).reshape(ab.operator.snapped_means.shape)
        err = np.abs(ab.operator.snapped_means - exact) / ab.grid.widths
        assert err.max() <= 0.5 / s + 1e-12


def test_far_means_give_zero():
    gm = GaussianMixture([1.0], [[0.0]], [[0.01]])
    grid = Grid(Box([0], [1]), (10,))
    means = np.array([[[5.0], [-5.0], [0.55]]]).repeat(10, axis=0)
    op = TransitionOperator(grid, means, gm)
    E = op.expectation(np.ones(10))
    assert np.all(E[:, :2] == 0)
    assert np.all(E[:, 2] > 0.99)


def test_interval_probability_tails_against_mpmath():
    mpmath.mp.dps = 50
    for lo, hi in [(8.0, 8.5), (-9.0, -8.7), (-0.3, 0.2), (5.0, 40.0)]:
        exact = mpmath.ncdf(hi) - mpmath.ncdf(lo)
        got = interval_probability(lo, hi)
        assert abs(got - float(exact)) <= 1e-12 * float(exact)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"noise": GaussianMixture([1.0], [[0, 0]], [[1, 0.5], [0.5, 1]])}, "diagonal"),
        ({"means": np.zeros((3, 2, 2))}, "means must have shape"),
        ({"tail_tolerance": 0.0}, "tail_tolerance"),
    ],
)
def test_operator_bad_input(kwargs, match):
    grid = Grid(Box([0, 0], [1, 1]), (2, 2))
    args = {"grid": grid, "means": np.zeros((4, 1, 2)), "noise": GaussianMixture([1.0], [[0, 0]], np.eye(2))}
    args.update(kwargs)
    with pytest.raises(ModelError, match=match):
        TransitionOperator(args.pop("grid"), args.pop("means"), args.pop("noise"), **args)


def test_chunked_means_give_the_same_int32_gather_index(monkeypatch):
    import subsim.abstraction.operator as op
    from subsim import Box, GaussianMixture, LinearSystem, abstract

    system = LinearSystem(0.9 * np.eye(2), np.eye(2), GaussianMixture([0.6, 0.4], [[0.1, 0], [-0.1, 0.2]],
                                                                     0.04 * np.eye(2)),
                          Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]))
    monkeypatch.setattr(op, "MEANS_CHUNK_BYTES", 2000)  # many small chunks
    ab = abstract(system, (30, 25), 3, subcells=2)
    centers = ab.grid.centers()
    x = np.repeat(centers, ab.n_inputs, axis=0)
    u = np.tile(ab.inputs.points, (len(centers), 1))
    means = system.mean(x, u).reshape(len(centers), ab.n_inputs, 2)
    whole = op.TransitionOperator(ab.grid, means, system.noise, subcells=2)
    assert ab.operator.gather_index.dtype == np.int32
    np.testing.assert_array_equal(ab.operator.gather_index, whole.gather_index)
    W = np.random.default_rng(0).uniform(size=ab.n_cells)
    np.testing.assert_array_equal(ab.operator.expectation(W), whole.expectation(W))


@pytest.mark.parametrize("subcells", [1, 2])
def test_a_correlation_cropped_to_the_occupied_cells_is_exact(subcells):
    """Means gathered near the centre (a strong contraction) with a kernel wider than the grid: the FFT
    runs on fewer than N + 2b points per axis, and every expectation is still the dense one."""
    gm = GaussianMixture([0.7, 0.3], [[0.0, 0.1], [0.2, -0.1]], [np.diag([0.3, 0.5]), np.diag([0.2, 0.4])])
    system = LinearSystem(np.diag([0.1, 0.3]), 0.1 * np.eye(2), gm, Box([-1, -1], [1, 1]), Box([-1, -1], [1, 1]))
    tol = 1e-9
    ab = abstract(system, (12, 9), 3, subcells=subcells, tail_tolerance=tol)
    op = ab.operator
    full = np.array(ab.grid.counts) + 2 * np.array(op.bandwidth)
    assert np.all(np.array(op.padded_shape) < ab.grid.counts)  # only the occupied cells are kept
    assert np.all(np.array(op.fft_shape) < full)
    W = np.random.default_rng(3).random(ab.n_cells)
    gap = dense_expectation(ab, W) - op.expectation(W)
    assert gap.min() >= 0 and gap.max() <= tol + 1e-11


def test_means_all_beyond_reach_give_zero_everywhere():
    gm = GaussianMixture([1.0], [[0.0]], [[0.01]])
    op = TransitionOperator(Grid(Box([0], [1]), (10,)), np.full((10, 2, 1), 7.0), gm)
    assert np.all(op.expectation(np.ones(10)) == 0)
    assert op.correlation_size == 2  # one cell and the sentinel


def _mixture_operator(noise, offsets=None, subcells=2):
    rng = np.random.default_rng(0)
    grid = Grid(Box([0, 0], [1, 1]), [30, 20])
    means = grid.centers()[:, None, :] * 0.9 + rng.uniform(-0.05, 0.1, (grid.n_cells, 3, 2))
    return grid, means, TransitionOperator(grid, means, noise, subcells=subcells, mean_offsets=offsets)


_TWO = GaussianMixture([0.3, 0.7], [[0.02, 0.0], [0.0, -0.01]], [np.diag([0.04**2, 0.05**2])] * 2)


def test_mean_levels_give_the_worst_level_of_each_component_against_dense_matrices():
    offsets = [np.array([[0, -0.03], [0, 0], [0, 0.03]]), np.array([[-0.02, 0.0], [0.02, 0.01]])]
    grid, means, op = _mixture_operator(_TWO, offsets)
    W = np.random.default_rng(1).uniform(0, 1, grid.n_cells)
    # reference: each (component, level) alone as a one-component mixture, its dense matrix, the minimum
    reference = np.zeros((grid.n_cells, 3))
    for k in range(2):
        worst = np.full((grid.n_cells, 3), np.inf)
        for o in offsets[k]:
            single = GaussianMixture([1.0], [_TWO.means[k] + o], [_TWO.covariances[k]])
            alone = TransitionOperator(grid, means, single, subcells=2)
            worst = np.minimum(worst, np.stack([alone.sparse_matrix(u) @ W for u in range(3)], axis=1))
        reference += _TWO.weights[k] * worst
    got = op.expectation(W)
    assert np.all(got <= reference + 1e-12)  # a lower bound, up to the other kernels' truncation
    np.testing.assert_allclose(got, reference, atol=1e-9)


def test_one_level_per_component_is_the_mixture_with_moved_means():
    offsets = [np.array([[0.01, -0.02]]), np.array([[0.0, 0.03]])]
    grid, means, op = _mixture_operator(_TWO, offsets)
    moved = _TWO.with_means(_TWO.means + np.concatenate(offsets))
    _, _, plain = _mixture_operator(moved)
    W = np.random.default_rng(2).uniform(0, 1, grid.n_cells)
    np.testing.assert_allclose(op.expectation(W), plain.expectation(W), atol=1e-12)
    assert op.sparse_matrix(0).nnz == plain.sparse_matrix(0).nnz


def test_an_operator_with_several_levels_has_no_matrix_and_bad_levels_are_refused():
    grid, means, op = _mixture_operator(_TWO, [np.zeros((2, 2)), np.zeros((1, 2))])
    with pytest.raises(ModelError, match="robust"):
        op.sparse_matrix(0)
    with pytest.raises(ModelError, match="one array of levels per noise component"):
        TransitionOperator(grid, means, _TWO, mean_offsets=[np.zeros((1, 2))])
    with pytest.raises(ModelError, match="mean_offsets\\[1\\]"):
        TransitionOperator(grid, means, _TWO, mean_offsets=[np.zeros((1, 2)), np.full((1, 2), np.nan)])


def test_the_memory_estimate_counts_one_spectrum_per_level():
    from subsim.abstraction.memory import estimate_memory
    system = LinearSystem(0.9 * np.eye(2), np.eye(2), noise=_TWO, state_space=Box([0, 0], [1, 1]),
                          input_space=Box([-0.1, -0.1], [0.1, 0.1]))
    offsets = [np.zeros((3, 2)), np.zeros((2, 2))]
    plain = estimate_memory(system, [30, 20], 3)
    robust = estimate_memory(system, [30, 20], 3, mean_offsets=offsets)
    ab = abstract(system, [30, 20], 3, mean_offsets=offsets)
    assert robust > plain
    assert ab.operator.memory_bytes() <= robust
