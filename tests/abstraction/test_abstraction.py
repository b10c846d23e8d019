"""Grid, inputs, memory refusal, robust labels and related cells."""

from itertools import product

import numpy as np
import pytest

from subsim import Box, GaussianMixture, LinearSystem, System
from subsim.abstraction import Grid, InputSet, abstract, estimate_memory
from subsim.abstraction.grid import residual_halfwidths
from subsim.abstraction.related import RelatedCells
from subsim.errors import DynamicsError, GridTooLargeError, ModelError

NOISE = GaussianMixture([1.0], [[0.0, 0.0]], 0.2 * np.eye(2))


def small_system(**kw):
    return LinearSystem(0.9 * np.eye(2), np.eye(2), NOISE, Box([-6, -6], [6, 6]), Box([-1, -1], [1, 1]),
                        regions={"a": Box([0, 0], [2, 2]), "b": [Box([-3, -3], [-1, -1]), Box([-1, -3], [1, -2])]},
                        **kw)


def test_grid_geometry():
    g = Grid(Box([0, -1], [2, 1]), (4, 2))
    c = g.centers()
    assert c.shape == (8, 2)
    assert np.allclose(c[0], [0.25, -0.5]) and np.allclose(c[1], [0.25, 0.5])
    assert g.locate(c).tolist() == list(range(8))
    assert g.locate([[2.0, 1.0], [2.1, 0], [-0.1, 0]]).tolist() == [7, -1, -1]


def test_input_levels():
    s = InputSet.from_levels(Box([-1, 0], [1, 2]), (3, 2))
    assert len(s) == 6
    assert {tuple(p) for p in s.points} == set(product([-1, 0, 1], [0, 2]))


def test_external_inputs_must_be_distinct_and_in_order():
    points = np.array([[0.0, 1.0], [0.5, 1.0]])
    assert InputSet(points, external=(0, 1)).external == (0, 1)
    # the simulation feeds the controller's inputs to the model's components in increasing order
    for external in ((1, 0), (0, 0), (2,)):
        with pytest.raises(ModelError) as err:
            InputSet(points, external=external)
        assert err.value.argument == "external"


def test_memory_estimate_refuses_before_allocating():
    system = small_system()
    need = estimate_memory(system, (20000, 20000), 9)
    assert need > 100 * 2**30
    with pytest.raises(GridTooLargeError, match="too large.*GiB"):
        abstract(system, (20000, 20000), 3)
    with pytest.raises(GridTooLargeError):
        abstract(system, (50, 50), 3, memory_limit=1000)


def test_estimate_covers_actual_arrays():
    system = small_system()
    ab = abstract(system, (60, 50), 3, subcells=2)
    assert estimate_memory(system, (60, 50), 9, subcells=2) >= ab.operator.memory_bytes()


def test_nan_dynamics_is_refused():
    bad = System(lambda x, u: np.where(x > 5, np.nan, x) + u, NOISE, Box([-6, -6], [6, 6]), Box([-1, -1], [1, 1]))
    with pytest.raises(DynamicsError, match="NaN"):
        abstract(bad, (10, 10), 2)


def test_wrong_shape_dynamics_is_refused():
    bad = System(lambda x, u: x[:, :1], NOISE, Box([-6, -6], [6, 6]), Box([-1, -1], [1, 1]))
    with pytest.raises(DynamicsError, match="shape"):
        abstract(bad, (10, 10), 2)


@pytest.mark.parametrize(
    "grid, inputs, match",
    [((10,), 3, "one cell count per state axis"), ((10, 0), 3, ">= 1"),
     ((10, 10), np.array([[2.0, 0.0]]), "outside the input space"),
     ((10, 10), np.array([[0.0]]), "dimension")],
)
def test_abstract_bad_input(grid, inputs, match):
    with pytest.raises(ModelError, match=match):
        abstract(small_system(), grid, inputs)


def test_robust_labels_against_sampling():
    ab = abstract(small_system(), (24, 24), 2)
    eps = 0.4
    lab = ab.labelling(eps)
    rng = np.random.default_rng(0)
    # sample outputs within eps of each centre; their letters must be in L_eps
    d = rng.normal(size=(200, 2))
    d = d / np.linalg.norm(d, axis=1, keepdims=True) * eps * rng.random((200, 1)) ** 0.5
    d = np.vstack([d, eps * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])])
    for cell in range(ab.n_cells):
        letters = set(lab.letter_sets[lab.signature_of_cell[cell]].tolist())
        sampled = set(ab.system.letters(ab.outputs[cell] + d).tolist())
        assert sampled <= letters
    exact = ab.labelling(0.0)
    assert all(len(s) == 1 for s in exact.letter_sets)
    assert np.array_equal(
        np.array([exact.letter_sets[k][0] for k in exact.signature_of_cell]), ab.system.letters(ab.outputs)
    )


def test_related_cells_against_brute_force():
    grid = Grid(Box([-1, -1], [1, 1]), (17, 13))
    D = np.array([[2.0, 0.3], [0.3, 1.0]])
    eps = 0.25
    finder = RelatedCells(grid, D, eps)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1.1, 1.1, size=(50, 2))
    got = finder(pts)
    c = grid.centers()
    for p, row in zip(pts, got):
        e = p - c
        brute = set(np.flatnonzero(np.einsum("ij,jk,ik->i", e, D, e) <= eps**2).tolist())
        assert set(row[row >= 0].tolist()) == brute
    values = rng.random(grid.n_cells)
    cells, best = finder.best(pts, values)
    for p, cell, b in zip(pts, cells, best):
        e = p - c
        rel = np.einsum("ij,jk,ik->i", e, D, e) <= eps**2
        if rel.any():
            assert b == values[rel].max() and values[cell] == b
        else:
            assert cell == -1 and b == 0


def test_residual_halfwidths():
    np.testing.assert_allclose(residual_halfwidths([0.2, 1.0], 1), [0.2, 1.0])
    np.testing.assert_allclose(residual_halfwidths([0.2, 1.0], 4), [0.125, 0.625])
    with pytest.raises(ModelError, match="cell_widths"):
        residual_halfwidths([0.2, 0.0], 1)
    with pytest.raises(ModelError, match="subcells"):
        residual_halfwidths([0.2], 0)


@pytest.mark.parametrize("box", [False, True])
def test_best_related_cell_reads_stored_rows_in_place(box):
    """A stage's stored rows with constants for the other states give the same cells as the full stage."""
    grid = Grid(Box([0, 0], [1, 2]), (12, 9))
    D = np.array([[2.0, 0.3], [0.3, 1.0]])
    finder = (RelatedCells(grid, D, 0.2, halfwidths=np.array([0.15, 0.3])) if box
              else RelatedCells(grid, D, 0.2))
    rng = np.random.default_rng(3)
    stored = rng.integers(0, 5, size=(2, grid.n_cells)).astype(np.float32) / 4  # ties
    full = np.vstack([stored[0], np.full(grid.n_cells, 0.5), stored[1]]).astype(float)
    pts = rng.uniform([-0.1, -0.1], [1.1, 2.1], size=(300, 2))
    states = rng.integers(3, size=300)
    expected = finder.best(pts, full, states)
    got = finder.best(pts, stored, states, row_of=np.array([0, -1, 1]), fill=np.array([0.0, 0.5, 0.0]))
    np.testing.assert_array_equal(got[0], expected[0])
    np.testing.assert_array_equal(got[1], expected[1])
    related = finder(pts)
    for i in range(300):  # the first related cell of the largest value, in flat order
        cells = related[i][related[i] >= 0]
        if cells.size == 0:
            assert expected[0][i] == -1
        else:
            values = full[states[i], cells]
            assert expected[0][i] == np.min(cells[values == values.max()])


@pytest.mark.parametrize("A", [[[0.3, 0.1], [0.0, 0.5]], [[1.2, -0.4], [0.3, 0.9]]])
def test_the_linear_span_estimate_holds_the_occupied_cells(A):
    """The memory estimate's span of a linear model's means contains the cells the operator keeps."""
    from subsim.abstraction.memory import _occupied_cells
    from subsim.abstraction.operator import kernel_bandwidth

    system = LinearSystem(np.array(A), np.array([[1.0], [0.5]]), GaussianMixture([1.0], [[0.0, 0.0]], [0.02 * np.eye(2)]),
                          Box([-1, -2], [1, 2]), Box([-0.5], [0.5]), c=[0.1, -0.2])
    counts = np.array([40, 30])
    ab = abstract(system, tuple(counts), 5)
    widths = system.state_space.widths / counts
    lo, hi = _occupied_cells(system, counts, widths, np.array(kernel_bandwidth(system.noise, widths, 1e-9)))
    start, shape = np.array(ab.operator.output_start), np.array(ab.operator.padded_shape)
    assert np.all(lo <= start) and np.all(start + shape - 1 <= hi)
    assert estimate_memory(system, tuple(counts), 5) >= ab.operator.memory_bytes()
