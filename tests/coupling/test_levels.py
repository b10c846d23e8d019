"""Levels of the noise means (docs/method.md §5.9): every mean lies near a level, the boxes carry only
that distance, the abstraction must be robust over the same levels, and the bounds hold at Θ's vertices."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from subsim import Box, ParameterBox, SymbolicDynamics, UncertainSystem, abstract, to_dfa
from subsim.abstraction import Grid
from subsim.abstraction.grid import InputSet
from subsim.controller import RefinedController
from subsim.controller.simulate import monte_carlo
from subsim.coupling.growing import growing_relation
from subsim.coupling.levels import mean_levels, parameter_levels
from subsim.coupling.relate import CouplingSetup, relate
from subsim.errors import ModelError
from subsim.models.uncertain import ParametricMixture
from subsim.synthesis import synthesize
from subsim.synthesis.design import abstract_inputs

STDS = np.array([0.05, 0.025])


def drifting_car(mean_range=0.01):
    """s⁺ = s + 0.5 v, v⁺ = 0.9 v + 0.125 m u: both noise components' velocity means uncertain."""
    dyn = SymbolicDynamics(["s + 0.5*v", "0.9*v + 0.125*m*u"], ["s", "v"], ["u"], ["m"])
    noise = ParametricMixture([0.3, 0.7], [["a1", "b1"], [0.0, "b2"]], np.diag(STDS) ** 2)
    r = mean_range
    box = ParameterBox({"m": (0.98, 1.02), "a1": (0.09, 0.11), "b1": (-r, r), "b2": (-r, r)},
                       {"m": 1.0, "a1": 0.1, "b1": 0.0, "b2": 0.0})
    return UncertainSystem(dyn, noise, Box([0, 0.9], [6, 1.1]), Box([0.2], [1.6]), box,
                           regions={"goal": Box([3.5, 0.9], [4.5, 1.1]), "safe": Box([0.5, 0.92], [4.5, 1.08])})


@pytest.fixture(scope="module")
def setting():
    model = drifting_car()
    grid = Grid(model.state_space, (240, 80))
    share = (0.1,)
    inputs = abstract_inputs(model.nominal, (8,), share)
    levels = mean_levels(model, (1, 3))
    rel = growing_relation(model, grid, inputs, 1, 6, feedback=share, mean_levels=levels)
    plain = growing_relation(model, grid, inputs, 1, 6, feedback=share)
    return model, grid, inputs, levels, rel, plain


def test_levels_split_each_uncertain_coordinate_and_say_what_is_left():
    levels = mean_levels(drifting_car(), (1, 3))
    # component 0: s known to ±0.01 around 0.1 (one level), v in ±0.01 (three); component 1: v only
    np.testing.assert_allclose(levels.offsets[0], [[0, -2 / 300], [0, 0], [0, 2 / 300]], atol=1e-15)
    np.testing.assert_allclose(levels.offsets[1], [[0, -2 / 300], [0, 0], [0, 2 / 300]], atol=1e-15)
    np.testing.assert_allclose(levels.residual, [[0.01, 1 / 300], [0, 1 / 300]], rtol=1e-9, atol=1e-14)
    assert levels.n_kernels == 6
    # numpy integers read as ints, a 0-d array for every axis
    assert mean_levels(drifting_car(), np.array([1, 3])).counts == (1, 3)
    assert mean_levels(drifting_car(), np.array(3)).counts == (3, 3)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.09, 0.11), st.floats(-0.01, 0.01), st.floats(-0.01, 0.01), st.integers(1, 6))
def test_every_mean_of_theta_lies_within_the_residual_of_its_nearest_level(a1, b1, b2, count):
    model = drifting_car()
    levels = mean_levels(model, count)
    theta = {**model.parameters.nominal, "a1": a1, "b1": b1, "b2": b2}
    deviation = model.noise.means_at(theta) - model.noise.means_at(model.parameters.nominal)
    for k, offsets in enumerate(levels.offsets):
        nearest = offsets[np.argmin(np.max(np.abs(deviation[k] - offsets) / np.maximum(levels.residual[k], 1e-300),
                                            axis=1))]
        assert np.all(np.abs(deviation[k] - nearest) <= levels.residual[k])


def _check_coupled_errors(model, grid, inputs, rel, abstract_mean, rng, samples=300):
    """Sampled errors of the coupling with the level ``abstract_mean(x̂, û, θ, k)`` picks lie in the next box.

    The true successor is ``f(x̂ + e, û + K e; θ) + μ_k(θ) − μ̂_k + v``; the abstract one snaps the
    level's mean to its cell, adds the same v and projects (s = 1).
    """
    K = np.zeros((1, 2)) if rel.K is None else rel.K
    box = model.parameters
    nominal = model.noise.means_at(box.nominal)
    centers = grid.centers()
    for t in range(rel.horizon):
        h, h_next = rel.halfwidths[t], rel.halfwidths[t + 1]
        for _ in range(samples):
            xh, uh = centers[rng.integers(len(centers))], inputs[rng.integers(len(inputs))]
            e = rng.uniform(-1, 1, size=2) * h
            theta = {n: rng.choice([box.lower[n], box.upper[n], rng.uniform(box.lower[n], box.upper[n])])
                     for n in box.names}
            k = rng.integers(2)
            deviation = model.noise.means_at(theta)[k] - nominal[k]
            x_next_mean = model.dynamics((xh + e)[None], (uh + K @ e)[None], model.dynamics_theta(theta))[0] \
                + deviation
            xh_next_mean = abstract_mean(xh, uh, theta, k)
            if not np.all((xh_next_mean >= grid.box.lower) & (xh_next_mean <= grid.box.upper)):
                continue
            v = rng.normal(size=2) * STDS
            raw = centers[grid.locate(xh_next_mean[None])[0]] + v
            if not np.all((raw >= grid.box.lower) & (raw <= grid.box.upper)):
                continue
            xh_next = centers[grid.locate(raw[None])[0]]
            assert np.all(np.abs(x_next_mean + v - xh_next) <= h_next), (t, theta)


def test_the_boxes_carry_only_the_distance_to_the_nearest_level(setting):
    model, grid, inputs, levels, rel, plain = setting
    assert rel.halfwidths[-1, 1] < 0.7 * plain.halfwidths[-1, 1]
    assert rel.mean_offsets is not None and plain.mean_offsets is None
    box, dyn = model.parameters, model.dynamics
    nominal = model.noise.means_at(box.nominal)

    def nearest_level(xh, uh, theta, k):
        deviation = model.noise.means_at(theta)[k] - nominal[k]
        level = levels.offsets[k][np.argmin(np.abs(deviation[1] - levels.offsets[k][:, 1]))]
        return dyn(xh[None], uh[None], model.dynamics_theta(box.nominal))[0] + level

    _check_coupled_errors(model, grid, inputs, rel, nearest_level, np.random.default_rng(3))


def test_the_bound_with_levels_holds_at_the_vertices_and_beats_carrying_the_means(setting):
    model, grid, inputs, levels, rel, plain = setting
    dfa = to_dfa("safe U goal", model.atoms)
    x0 = np.array([1.2, 1.0])
    robust = abstract(model.nominal, grid.counts, InputSet(inputs), horizon=rel.horizon, mean_offsets=rel.mean_offsets)
    res = synthesize(robust, dfa, rel, horizon=rel.horizon, progress=False)
    ab = abstract(model.nominal, grid.counts, InputSet(inputs), horizon=rel.horizon)
    bound, carried = float(res.lower_bound(x0)), float(synthesize(ab, dfa, plain, horizon=rel.horizon,
                                                                   progress=False).lower_bound(x0))
    assert bound > carried + 0.02
    ctl = RefinedController.from_result(res)
    rng = np.random.default_rng(5)
    box = model.parameters
    for theta in box.vertices(["m", "b1", "b2"]):
        est = monte_carlo(model.at({**box.nominal, **theta}), ctl, x0, runs=300, horizon=rel.horizon, rng=rng)
        assert bound <= est.ci95[1], theta


def test_an_abstraction_over_other_levels_is_refused(setting):
    model, grid, inputs, levels, rel, plain = setting
    dfa = to_dfa("safe U goal", model.atoms)
    ab = abstract(model.nominal, grid.counts, InputSet(inputs), horizon=rel.horizon)
    with pytest.raises(ModelError, match="3, 3\\] mean levels"):
        synthesize(ab, dfa, rel, horizon=rel.horizon, progress=False)
    robust = abstract(model.nominal, grid.counts, InputSet(inputs), horizon=rel.horizon, mean_offsets=rel.mean_offsets)
    with pytest.raises(ModelError, match="nominal means alone"):
        synthesize(robust, dfa, plain, horizon=rel.horizon, progress=False)


def test_levels_are_refused_where_they_do_not_apply(setting):
    model, grid, inputs, levels, rel, plain = setting
    with pytest.raises(ModelError, match="uncertain model"):
        mean_levels(model.nominal, 3)
    known = UncertainSystem(model.dynamics, ParametricMixture([1.0], [[0.0, 0.0]], np.diag(STDS) ** 2),
                            model.state_space, model.input_space, ParameterBox({"m": (0.98, 1.02)}, {"m": 1.0}))
    with pytest.raises(ModelError, match="every mean of this model's noise is known"):
        mean_levels(known, 3)
    with pytest.raises(ModelError, match="one per state axis"):
        mean_levels(model, (1, 2, 3))
    with pytest.raises(ModelError, match="positive integer"):
        mean_levels(model, 0)
    setup = CouplingSetup(model, grid, InputSet(inputs), 1, feedback=(0.1,), mean_levels=levels)
    with pytest.raises(ModelError, match="only 'growing' relations"):
        relate(setup, 0.05, "joint")


def test_levels_of_another_set_are_refused(setting):
    model, grid, inputs, levels, rel, plain = setting
    narrow = model.with_parameters(ParameterBox({"m": (0.98, 1.02), "a1": (0.09, 0.11), "b1": (-0.001, 0.001),
                                                 "b2": (-0.001, 0.001)}, model.parameters.nominal))
    with pytest.raises(ModelError, match="MeanLevels of this uncertain model and its Θ"):
        growing_relation(model, grid, inputs, 1, 6, feedback=(0.1,), mean_levels=mean_levels(narrow, (1, 3)))
    wide = drifting_car()
    wide = wide.with_parameters(ParameterBox({**{n: (wide.parameters.lower[n], wide.parameters.upper[n])
                                                 for n in wide.parameters.names}, "m": (0.8, 1.2)},
                                             wide.parameters.nominal))
    with pytest.raises(ModelError, match="ParameterLevels of this uncertain model and its Θ"):
        growing_relation(wide, grid, inputs, 1, 6, feedback=(0.1,), parameter_levels=parameter_levels(model, {"m": 2}))


def heavy_car():
    """The drifting car with a mass known only to ±15 %: the input gain's deviation dominates the boxes."""
    model = drifting_car()
    box = model.parameters
    return model.with_parameters(ParameterBox({**{n: (box.lower[n], box.upper[n]) for n in box.names},
                                               "m": (0.85, 1.15)}, box.nominal))


def test_parameter_levels_split_theta_into_boxes_that_cover_it():
    model = heavy_car()
    levels = parameter_levels(model, {"m": 3})
    assert levels.n_levels == 3
    np.testing.assert_allclose([p["m"] for p in levels.points], [0.9, 1.0, 1.1])
    np.testing.assert_allclose([(b.lower["m"], b.upper["m"]) for b in levels.boxes],
                               [(0.85, 0.95), (0.95, 1.05), (1.05, 1.15)])
    assert all(b.lower["b1"] == -0.01 and b.nominal["m"] == p["m"] for b, p in zip(levels.boxes, levels.points))
    with pytest.raises(ModelError, match="not an uncertain parameter of the dynamics alone"):
        parameter_levels(model, {"b1": 2})  # a noise mean: mean_levels
    with pytest.raises(ModelError, match="positive integer"):
        parameter_levels(model, {"m": 0})
    with pytest.raises(ModelError, match="more than 64"):
        parameter_levels(model, {"m": 65})


@pytest.fixture(scope="module")
def heavy():
    model = heavy_car()
    grid = Grid(model.state_space, (240, 80))
    inputs = abstract_inputs(model.nominal, (8,), (0.2,))
    levels = parameter_levels(model, {"m": 4})
    rel = growing_relation(model, grid, inputs, 1, 6, feedback=(0.2,), parameter_levels=levels)
    plain = growing_relation(model, grid, inputs, 1, 6, feedback=(0.2,))
    return model, grid, inputs, levels, rel, plain


def test_parameter_levels_carry_the_deviation_within_a_sub_box_only(heavy):
    model, grid, inputs, levels, rel, plain = heavy
    assert rel.halfwidths[-1, 1] < 0.8 * plain.halfwidths[-1, 1]

    def own_centre(xh, uh, theta, k):
        level = next(p for p, b in zip(levels.points, levels.boxes) if b.contains(theta))
        return model.dynamics(xh[None], uh[None], model.dynamics_theta(level))[0]

    _check_coupled_errors(model, grid, inputs, rel, own_centre, np.random.default_rng(7))


def test_the_bound_with_parameter_levels_holds_at_the_vertices(heavy):
    model, grid, inputs, levels, rel, plain = heavy
    dfa = to_dfa("safe U goal", model.atoms)
    x0 = np.array([1.2, 1.0])
    ab = abstract(model.nominal, grid.counts, InputSet(inputs), horizon=rel.horizon,
                  level_systems=rel.level_systems(model))
    assert ab.operator.n_inputs == len(inputs) * 4
    res = synthesize(ab, dfa, rel, horizon=rel.horizon, progress=False)
    flat = abstract(model.nominal, grid.counts, InputSet(inputs), horizon=rel.horizon)
    bound = float(res.lower_bound(x0))
    assert bound > float(synthesize(flat, dfa, plain, horizon=rel.horizon, progress=False).lower_bound(x0)) + 0.5
    with pytest.raises(ModelError, match="4 dynamics levels"):
        synthesize(flat, dfa, rel, horizon=rel.horizon, progress=False)
    ctl = RefinedController.from_result(res)
    rng = np.random.default_rng(8)
    for theta in model.parameters.vertices(["m", "b1", "b2"]):
        est = monte_carlo(model.at(theta), ctl, x0, runs=300, horizon=rel.horizon, rng=rng)
        assert bound <= est.ci95[1], theta


def test_sub_boxes_narrower_than_theta_around_the_same_centres_are_refused(heavy):
    model, grid, inputs, levels, rel, plain = heavy
    box = model.parameters
    # the same centres of m, but b1 and b2 known better: the boxes would miss most of Θ
    narrow = model.with_parameters(ParameterBox({**{n: (box.lower[n], box.upper[n]) for n in box.names},
                                                 "b1": (-0.001, 0.001), "b2": (-0.001, 0.001)}, box.nominal))
    with pytest.raises(ModelError, match="ParameterLevels of this uncertain model and its Θ"):
        growing_relation(model, grid, inputs, 1, 6, feedback=(0.2,), parameter_levels=parameter_levels(narrow, {"m": 4}))
    from subsim.abstraction.export import write_drn
    ab = abstract(model.nominal, grid.counts, InputSet(inputs), horizon=rel.horizon,
                  level_systems=rel.level_systems(model))
    with pytest.raises(ModelError, match="not one MDP"):
        write_drn("/dev/null", ab, to_dfa("safe U goal", model.atoms))
