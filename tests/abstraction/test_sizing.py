"""choose_grid: the finest grid in the problem's proportions whose estimated cost fits the budget."""

import numpy as np
import pytest

from subsim import Box, GaussianMixture, LinearSystem, Region, System
from subsim.abstraction.memory import correlation_points, estimate_memory
from subsim.abstraction.sizing import (CELLS_PER_SCALE, Budget, choose_grid, coupling_seconds, resolution_scale,
                                       run_seconds, synthesis_seconds)
from subsim.errors import ModelError


def system(noise_std=0.5, region_width=1.0, widths=(10.0, 4.0)):
    X = Box([0.0, 0.0], list(widths))
    noise = GaussianMixture([0.5, 0.5], [[0.0, 0.0], [0.1, 0.0]],
                            [np.diag([noise_std**2, noise_std**2]), np.diag([(2 * noise_std)**2] * 2)])
    goal = Region([Box([1.0, 1.0], [1.0 + region_width, 1.0 + 2 * region_width])])
    return LinearSystem(np.eye(2), np.eye(2), noise, X, Box([-1, -1], [1, 1]), regions={"goal": goal})


def choose(sys, **kw):
    return choose_grid(sys, 9, horizon=20, n_dfa_states=3, varying_dfa_states=1, **kw)


def test_the_scale_is_the_narrower_of_the_region_and_four_deviations_of_the_narrowest_component():
    # region 1 x 2; components 0.5 and 1.0: four deviations of the narrower are 2.0
    np.testing.assert_allclose(resolution_scale(system(0.5, 1.0)), [1.0, 2.0])
    np.testing.assert_allclose(resolution_scale(system(0.1, 1.0)), [0.4, 0.4])


def test_an_ample_budget_gives_the_finest_grid_in_the_problem_proportions():
    sys = system(0.5, 1.0)
    choice = choose(sys, budget=Budget(seconds=1e6, memory=2**40))
    assert choice.limited_by == "resolution"
    # CELLS_PER_SCALE cells across the scale on every axis
    np.testing.assert_array_equal(choice.counts, np.ceil(CELLS_PER_SCALE * np.array([10.0, 4.0]) / [1.0, 2.0]))
    assert choice.cells_per_scale == pytest.approx(CELLS_PER_SCALE) and not choice.too_coarse


@pytest.mark.parametrize("seconds, memory, limit", [(0.5, 2**40, "time"), (1e6, 20 * 2**20, "memory")])
def test_a_tight_budget_coarsens_every_axis_until_the_estimates_fit(seconds, memory, limit):
    sys = system(0.5, 1.0)
    budget = Budget(seconds=seconds, memory=memory)
    choice = choose(sys, budget=budget, syntheses=3)
    assert choice.limited_by == limit
    cells = int(np.prod(choice.counts))
    # the returned estimates are those of the chosen grid, and they fit
    assert choice.memory == estimate_memory(sys, choice.counts, 9, n_dfa_states=3, horizon=20) <= memory
    # the synthesis pays per score and per point of the correlation's FFT (sampled span of the means)
    points = correlation_points(sys, choice.counts, sampled=True)
    assert choice.seconds == pytest.approx(3 * synthesis_seconds(cells, 9, 20, 1, points)) and choice.seconds <= seconds
    # a tenth finer on every axis would not fit: the grid is (nearly) the finest that does
    finer = [int(np.ceil(1.1 * c)) for c in choice.counts]
    over = (estimate_memory(sys, finer, 9, n_dfa_states=3, horizon=20) > memory or
            3 * synthesis_seconds(int(np.prod(finer)), 9, 20, 1, correlation_points(sys, finer, sampled=True))
            > seconds)
    assert over
    # the proportions are kept: 10/1 against 4/2
    assert choice.counts[0] / choice.counts[1] == pytest.approx(5.0, rel=0.1)


def test_a_budget_too_small_for_a_useful_grid_says_so():
    choice = choose(system(0.05, 0.2), budget=Budget(seconds=1e-3, memory=2**40))
    assert choice.too_coarse and "WARNING" in choice.describe()


def test_region_lmis_are_a_fixed_cost_the_grid_does_not_pay_for():
    sys = system(0.5, 1.0)
    free = choose(sys, budget=Budget(seconds=10.0, memory=2**40), coupling_builds=2)
    taxed = choose(sys, budget=Budget(seconds=10.0, memory=2**40), coupling_builds=2, regions=40)
    # 2 builds x 40 regions x 0.1 s = 8 s of the 10: the grid gets the rest (or a quarter of the budget)
    assert np.prod(taxed.counts) < np.prod(free.counts)
    cells = int(np.prod(taxed.counts))
    assert taxed.seconds == pytest.approx(run_seconds(cells, 9, 20, 1, syntheses=1, coupling_builds=2, regions=40,
                                                      fft_points=correlation_points(sys, taxed.counts, sampled=True)))
    assert coupling_seconds(0, 2, 40) == pytest.approx(8.0)


def test_syntheses_on_one_abstraction_pay_for_its_means_once():
    from subsim.abstraction.sizing import SECONDS_PER_PAIR

    cells, inputs, pair = 10**5, 9, 4 * SECONDS_PER_PAIR
    one = synthesis_seconds(cells, inputs, 6, 1, pair_seconds=pair)
    each = run_seconds(cells, inputs, 6, 1, syntheses=5, coupling_builds=0, pair_seconds=pair)
    shared = run_seconds(cells, inputs, 6, 1, syntheses=5, coupling_builds=0, pair_seconds=pair, abstractions=1)
    assert each == pytest.approx(5 * one)
    assert shared == pytest.approx(5 * one - 4 * cells * inputs * pair)
    # a budget fits a finer grid when the candidates share their abstraction
    sys = system(0.05, 0.2)
    budget = Budget(seconds=5.0, memory=2**40)
    assert np.prod(choose(sys, budget=budget, syntheses=5, abstractions=1).counts) > \
        np.prod(choose(sys, budget=budget, syntheses=5).counts)


@pytest.mark.parametrize("kw, argument", [(dict(seconds=0.0), "budget_seconds"), (dict(seconds=float("nan")),
                                           "budget_seconds"), (dict(memory=-5), "budget_mib")])
def test_a_bad_budget_names_its_argument(kw, argument):
    with pytest.raises(ModelError) as info:
        Budget(**kw)
    assert info.value.argument == argument


def test_the_synthesis_estimate_pays_for_the_fft_points():
    """SECONDS_PER_SCORE per (cell, input, step, row), SECONDS_PER_CELL_UPDATE per cell and SECONDS_PER_FFT_POINT
    per FFT point, step and row; the last two by half again per doubling of the cells past CACHE_CELLS."""
    from subsim.abstraction.sizing import (CACHE_CELLS, SECONDS_PER_CELL_UPDATE, SECONDS_PER_FFT_POINT,
                                           SECONDS_PER_PAIR, SECONDS_PER_SCORE)

    got = synthesis_seconds(1000, 4, 10, 2, fft_points=5000)
    assert got == pytest.approx(1000 * 4 * SECONDS_PER_PAIR + 20 * (4000 * SECONDS_PER_SCORE + 1000 * SECONDS_PER_CELL_UPDATE
                                                                   + 5000 * SECONDS_PER_FFT_POINT))
    assert synthesis_seconds(1000, 4, 10, 2) == pytest.approx(synthesis_seconds(1000, 4, 10, 2, fft_points=1000))
    N = 4 * CACHE_CELLS  # two doublings past the caches: twice the per-cell and per-point rates
    big = synthesis_seconds(N, 3, 1, 1, fft_points=N)
    assert big == pytest.approx(N * 3 * (SECONDS_PER_PAIR + SECONDS_PER_SCORE)
                                + 2.0 * N * (SECONDS_PER_CELL_UPDATE + SECONDS_PER_FFT_POINT))


def test_the_sampled_span_is_within_the_bound_and_tight_for_a_contraction():
    """The sampled span of the means (for time) lies inside the bound (for memory), and for x⁺ = 0.2 x it
    is a small part of the grid: a fifth of each axis around the centre, plus the kernel."""
    lin = LinearSystem(0.2 * np.eye(2), np.eye(2), GaussianMixture([1.0], [[0.0, 0.0]], [0.01 * np.eye(2)]),
                       Box([-1, -1], [1, 1]), Box([-0.01, -0.01], [0.01, 0.01]))
    bound, sampled = correlation_points(lin, (200, 200)), correlation_points(lin, (200, 200), sampled=True)
    assert sampled <= bound < 200**2 * 4
    generic = System(lambda x, u: 0.2 * x + u, lin.noise, lin.state_space, lin.input_space)
    assert correlation_points(generic, (200, 200), sampled=True) == sampled  # the same means, found by sampling
    assert correlation_points(generic, (200, 200)) >= bound  # no span known in advance: every cell in reach


def test_dynamics_levels_pay_their_means_and_a_share_of_a_score_each():
    from subsim.abstraction.sizing import SECONDS_PER_LEVEL_SCORE, synthesis_seconds

    cells, inputs, steps, pair = 10**6, 5, 20, 1e-7
    base = synthesis_seconds(cells, inputs, steps, 1.0, pair_seconds=pair)
    six = synthesis_seconds(cells, inputs, steps, 1.0, pair_seconds=pair, levels=6)
    # five more means per (cell, input), and five more scores per (cell, input) and step at the level rate
    assert six - base == pytest.approx(5 * cells * inputs * pair + steps * 5 * cells * inputs * SECONDS_PER_LEVEL_SCORE)
