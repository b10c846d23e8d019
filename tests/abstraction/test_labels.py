"""Robust labels on a tensor grid, axis by axis, against the labels of the grid's outputs; the live box."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from subsim.abstraction.grid import Grid
from subsim.abstraction.labels import RobustLabelling, live_box
from subsim.geometry import Box, Region
from subsim.spec.dfa import to_dfa


def _letters_of_cells(labelling):
    return [tuple(labelling.letter_sets[s].tolist()) for s in labelling.signature_of_cell]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(["scalar", "axes", "zero"]), st.integers(1, 3))
def test_axis_by_axis_labels_match_the_labels_of_the_outputs(seed, kind, dim):
    rng = np.random.default_rng(seed)
    grid = Grid(Box([-1.0] * dim, [1.0] * dim), tuple(rng.integers(2, 9, size=dim)))
    regions = {}
    for name in ("a", "b"):
        boxes = []
        for _ in range(rng.integers(1, 3)):
            lo = rng.uniform(-1.2, 0.8, size=dim)
            boxes.append(Box(lo, lo + rng.uniform(0.05, 1.0, size=dim)))
        regions[name] = Region(boxes)
    eps = {"scalar": rng.uniform(0, 0.4), "axes": rng.uniform(0, 0.4, size=dim), "zero": 0.0}[kind]
    generic = RobustLabelling(regions, grid.centers(), eps)
    fast = RobustLabelling.on_axes(regions, [(d, grid.axis_centers(d)) for d in range(dim)], tuple(grid.counts), eps)
    slow_letters, fast_letters = _letters_of_cells(generic), _letters_of_cells(fast)
    for s_, f_ in zip(slow_letters, fast_letters):
        # the same letters, or (Euclidean "meets" within round-off) more of them: never fewer
        assert set(s_) <= set(f_)
    assert np.mean([s_ == f_ for s_, f_ in zip(slow_letters, fast_letters)]) == 1.0 or kind == "scalar"


def test_outputs_that_select_axes_are_labelled_on_those_axes():
    from subsim import GaussianMixture, LinearSystem, abstract

    C = np.array([[0.0, 1.0]])  # the output is the second state
    system = LinearSystem(0.9 * np.eye(2), np.eye(2), GaussianMixture([1.0], [[0, 0]], 0.01 * np.eye(2)),
                          Box([-1, -2], [1, 2]), Box([-1, -1], [1, 1]), output_matrix=C,
                          regions={"top": Box([1.0], [2.0])})
    ab = abstract(system, (6, 10), 2)
    fast = ab.labelling(np.array([0.15]))
    slow = RobustLabelling({"top": system.regions["top"]}, ab.outputs, np.array([0.15]))
    assert _letters_of_cells(fast) == _letters_of_cells(slow)


@pytest.mark.parametrize("formula, expected", [
    ("G[0,4] s", Box([0, 0], [2, 2])),
    ("s U g", Box([0, 0], [2, 2])),  # a run in g is accepted: only s goes on
    ("!o U g", None),  # the empty letter goes on: no box
    ("F g", None),
])
def test_the_live_box_bounds_the_outputs_where_undecided_runs_go_on(formula, expected):
    regions = {"s": Box([0, 0], [2, 2]), "g": Box([1.5, 1.5], [3, 3]), "o": Box([0.5, 0.5], [1, 1])}
    dfa = to_dfa(formula, [a for a in regions if a in formula])
    box = live_box(dfa, {a: regions[a] for a in dfa.atoms})
    assert box == expected
    if box is not None:  # every other letter decides every varying state
        inner = [q for q in range(dfa.n_states) if q not in (dfa.accepting, dfa.rejecting)]
        for letter in set(range(dfa.n_letters)) - set(dfa.continuing_letters()):
            assert all(dfa.transitions[q, letter] in (dfa.rejecting, dfa.accepting) for q in inner)


def test_a_precision_per_axis_must_have_one_entry_per_output_axis():
    from subsim.errors import ModelError

    grid = Grid(Box([0, 0], [1, 1]), (4, 4))
    axes = [(d, grid.axis_centers(d)) for d in range(2)]
    with pytest.raises(ModelError, match="one per output axis") as info:
        RobustLabelling.on_axes({"a": Box([0, 0], [0.5, 0.5])}, axes, (4, 4), [0.1, 0.1, 0.1])
    assert info.value.argument == "epsilon"
