"""Growing box relations (docs/method.md §5.5): the recursion contains every coupled error, and the bounds hold."""

import numpy as np
import pytest

from subsim import Box, ParameterBox, SymbolicDynamics, UncertainSystem, abstract, to_dfa
from subsim.abstraction import Grid
from subsim.abstraction.grid import InputSet
from subsim.controller import RefinedController
from subsim.controller.simulate import monte_carlo
from subsim.coupling.growing import growing_form, growing_relation
from subsim.errors import ModelError
from subsim.models.uncertain import ParametricMixture
from subsim.synthesis.design import abstract_inputs
from subsim.synthesis import synthesize


def integrator(spread=0.1):
    """s⁺ = s + 0.5 v, v⁺ = 0.9 v + m·0.125 u: s integrates v (no slack along s)."""
    dyn = SymbolicDynamics(["s + 0.5*v", "0.9*v + 0.125*m*u"], ["s", "v"], ["u"], ["m"])
    noise = ParametricMixture([0.3, 0.7], [["a", 0.0], [0.0, 0.0]], np.diag([0.05, 0.03]) ** 2)
    box = ParameterBox({"m": (1 - spread, 1 + spread), "a": (-0.01, 0.01)}, {"m": 1.0, "a": 0.0})
    return UncertainSystem(dyn, noise, Box([0, 0.8], [4, 1.2]), Box([0.2], [1.0]),
                           box, regions={"goal": Box([2.5, 0.8], [3.5, 1.2]), "safe": Box([0.5, 0.85], [3.5, 1.15])})


@pytest.fixture(scope="module")
def setting():
    model = integrator()
    grid = Grid(model.state_space, (200, 40))
    share = (0.1,)
    inputs = abstract_inputs(model.nominal, (6,), share)
    rel = growing_relation(model, grid, inputs, 1, 6, feedback=share)
    return model, grid, inputs, share, rel


def test_the_recursion_contains_every_coupled_error(setting):
    model, grid, inputs, _, rel = setting
    rng = np.random.default_rng(4)
    K = np.zeros((1, 2)) if rel.K is None else rel.K
    dyn, box = model.dynamics, model.parameters
    nominal = box.nominal
    centers = grid.centers()
    for t in range(rel.horizon):
        h, h_next = rel.halfwidths[t], rel.halfwidths[t + 1]
        worst = 0.0
        for _ in range(400):
            xh = centers[rng.integers(len(centers))]
            uh = inputs[rng.integers(len(inputs))]
            e = rng.uniform(-1, 1, size=2) * h
            theta = {n: rng.choice([box.lower[n], box.upper[n], rng.uniform(box.lower[n], box.upper[n])])
                     for n in box.names}
            k = rng.integers(2)
            x_next_mean = dyn((xh + e)[None], (uh + K @ e)[None], model.dynamics_theta(theta))[0]
            xh_next_mean = dyn(xh[None], uh[None], model.dynamics_theta(nominal))[0]
            # coupled noises: same standard part, the component means moved into the error
            shift = model.noise.means_at(theta)[k] - model.noise.means_at(nominal)[k]
            v = rng.normal(size=2) * np.array([0.05, 0.03])
            x_next = x_next_mean + shift + v
            # the abstraction snaps the mean to its cell centre (s = 1), then projects
            if not np.all((xh_next_mean >= grid.box.lower) & (xh_next_mean <= grid.box.upper)):
                continue
            raw = centers[grid.locate(xh_next_mean[None])[0]] + v
            inside = np.all((raw >= grid.box.lower) & (raw <= grid.box.upper))
            if not inside:
                continue
            xh_next = centers[grid.locate(raw[None])[0]]
            worst = max(worst, float(np.max(np.abs(x_next - xh_next) / h_next)))
        assert worst <= 1.0, (t, worst)
    assert np.all(np.diff(rel.halfwidths[:, 0]) > 0)  # s is carried: its box grows
    assert rel.delta_max == 0.0  # known weights: nothing is paid


def test_bounds_hold_at_the_vertices(setting):
    model, grid, inputs, _, rel = setting
    ab = abstract(model.nominal, grid.counts, InputSet(inputs), horizon=rel.horizon)
    dfa = to_dfa("safe U goal", model.atoms)
    res = synthesize(ab, dfa, rel, horizon=rel.horizon, progress=False)
    ctl = RefinedController.from_result(res)
    x0 = np.array([1.2, 1.0])
    bound = float(res.lower_bound(x0))
    assert bound > 0.5
    rng = np.random.default_rng(1)
    for theta in model.parameters.vertices():
        est = monte_carlo(model.at(theta), ctl, x0, runs=300, horizon=rel.horizon, rng=rng)
        assert bound <= est.ci95[1], theta


def test_horizon_mismatch_and_non_affine_models_are_refused(setting):
    model, grid, inputs, _, rel = setting
    ab = abstract(model.nominal, grid.counts, InputSet(inputs))
    with pytest.raises(ModelError, match="horizon"):
        synthesize(ab, to_dfa("F goal", model.atoms), rel, horizon=rel.horizon + 1, progress=False)
    dyn = SymbolicDynamics(["s + 0.5*sin(v)", "0.9*v + 0.125*m*u"], ["s", "v"], ["u"], ["m"])
    bad = UncertainSystem(dyn, model.noise, model.state_space, model.input_space, model.parameters)
    with pytest.raises(ModelError, match="affine"):
        growing_relation(bad, grid, inputs, 1, 4)


def test_box_search_matches_the_exhaustive_one():
    from subsim.abstraction.related import RelatedCells

    grid = Grid(Box([0, 0, -1], [3, 1, 1]), (30, 10, 8))
    rng = np.random.default_rng(2)
    values = rng.uniform(size=(2, grid.n_cells))
    finder = RelatedCells(grid, np.eye(3), 1.0, halfwidths=np.array([0.25, 0.1, 0.3]))
    pts = rng.uniform(grid.box.lower - 0.2, grid.box.upper + 0.2, size=(200, 3))
    rows = rng.integers(2, size=200)
    cells, best = finder.best(pts, values, rows)
    exhaustive = finder(pts)  # candidate offsets with the exact box test
    for i in range(200):
        related = exhaustive[i][exhaustive[i] >= 0]
        if related.size == 0:
            assert cells[i] == -1
        else:
            assert best[i] == pytest.approx(values[rows[i], related].max())
            assert cells[i] in related


def heater():
    """A bilinear room model (as room-temperature-3d, two rooms): ∂f/∂x depends on u, not on x."""
    from subsim import GaussianMixture, System

    dyn = SymbolicDynamics(["(0.778 - 0.05*u)*x1 + 0.2*x2 + 2.5*u - 0.022",
                            "0.778*x2 + 0.2*x1 + 0.4"], ["x1", "x2"], ["u"])
    return System(dyn, GaussianMixture([1.0], [[0.0, 0.0]], [np.diag([0.02, 0.02])]), Box([19, 19], [21, 21]),
                  Box([0], [1]), regions={"safe": Box([19, 19], [21, 21])})


def test_a_state_jacobian_that_depends_on_the_input_enters_as_a_spread():
    model = heater()
    grid = Grid(model.state_space, (60, 60))
    inputs = abstract_inputs(model, (6,), None)
    rel = growing_relation(model, grid, inputs, 1, 5)
    # e⁺ = A(û) e + (snapping residual): check the recursion against sampled errors and inputs
    rng = np.random.default_rng(3)
    centers = grid.centers()
    for t in range(rel.horizon):
        h, h_next = rel.halfwidths[t], rel.halfwidths[t + 1]
        for _ in range(300):
            xh, uh = centers[rng.integers(len(centers))], inputs[rng.integers(len(inputs))]
            e = rng.choice([-1.0, 1.0], size=2) * h
            mean, mean_hat = model.mean((xh + e)[None], uh[None])[0], model.mean(xh[None], uh[None])[0]
            snapped = centers[grid.locate(mean_hat[None])[0]] if np.all(
                (mean_hat >= grid.box.lower) & (mean_hat <= grid.box.upper)) else None
            if snapped is not None:
                assert np.all(np.abs(mean - snapped) <= h_next), (t, mean - snapped, h_next)
    bound, est = _bound_and_estimate(model, grid, inputs, rel, "G[0,5] safe", [20.0, 20.0], rng)
    assert 0.5 < bound <= est.ci95[1]


def _bound_and_estimate(model, grid, inputs, rel, formula, x0, rng, runs=600):
    """The synthesis' bound at ``x0`` on ``rel`` and the Monte Carlo estimate of its refined controller."""
    ab = abstract(model, grid.counts, InputSet(inputs), horizon=rel.horizon)
    res = synthesize(ab, to_dfa(formula, model.atoms), rel, horizon=rel.horizon, progress=False)
    x0 = np.asarray(x0, dtype=float)
    est = monte_carlo(model, RefinedController.from_result(res), x0, runs=runs, horizon=rel.horizon, rng=rng)
    return float(res.lower_bound(x0)), est


def _check_boxes_against_sampled_errors(model, grid, inputs, rel, rng, samples=300):
    """``|f(x̂ + e, û + K e) − snap(f(x̂, û))| ≤ h_{t+1}`` for sampled cells, inputs and corners e of the box h_t.

    With a gain, ``|K e|`` must also stay within the relation's feedback bounds.
    """
    centers = grid.centers()
    n = model.n_states
    K = np.zeros((model.n_inputs, n)) if rel.K is None else rel.K
    bounds = rel.certified_for.feedback if rel.K is not None else None
    for t in range(rel.horizon):
        h, h_next = rel.halfwidths[t], rel.halfwidths[t + 1]
        for _ in range(samples):
            xh, uh = centers[rng.integers(len(centers))], inputs[rng.integers(len(inputs))]
            e = rng.choice([-1.0, 1.0], size=n) * h * rng.uniform(0.5, 1.0)
            if bounds is not None:
                assert np.all(np.abs(K @ e) <= np.asarray(bounds) * (1 + 1e-9))
            mean, mean_hat = model.mean((xh + e)[None], (uh + K @ e)[None])[0], model.mean(xh[None], uh[None])[0]
            if np.all((mean_hat >= grid.box.lower) & (mean_hat <= grid.box.upper)):
                snapped = centers[grid.locate(mean_hat[None])[0]]
                assert np.all(np.abs(mean - snapped) <= h_next), (t, mean - snapped, h_next)


def test_a_state_dependent_jacobian_is_enclosed_over_x_grown_by_the_boxes():
    from subsim import GaussianMixture, System

    noise = GaussianMixture([1.0], [[0.0, 0.0]], [np.eye(2) * 0.01])
    # the sine is in the row the input does not reach: no interface cancels it
    model = System(SymbolicDynamics(["x1 + 0.2*sin(x2)", "0.9*x2 + 0.3*u1"], ["x1", "x2"], ["u1"]), noise,
                   Box([-2, -2], [2, 2]), Box([-1], [1]), regions={"goal": Box([0.6, -2], [2, 2])})
    assert "state-dependent Jacobian" in growing_form(model)
    grid = Grid(model.state_space, (80, 80))
    inputs = abstract_inputs(model, (5,), None)
    rel = growing_relation(model, grid, inputs, 1, 8)
    _check_boxes_against_sampled_errors(model, grid, inputs, rel, np.random.default_rng(5))
    # the boxes grow by the residual and by ∂f1/∂x2 = 0.2 cos(x2) times the x2 box, at most 0.2
    steps = np.diff(rel.halfwidths, axis=0)
    assert np.all(steps[:, 0] <= grid.widths[0] + 0.2 * rel.halfwidths[:-1, 1] + 1e-9)
    bound, est = _bound_and_estimate(model, grid, inputs, rel, "F goal", [0.0, 1.5], np.random.default_rng(6))
    assert 0.5 < bound <= est.ci95[1]


def test_the_enclosure_covers_a_larger_grid_and_refuses_inputs_outside_u():
    from subsim import GaussianMixture, System

    noise = GaussianMixture([1.0], [[0.0, 0.0]], [np.eye(2) * 0.01])
    # ∂f1/∂x2 = x2: small over X, up to 3 over the grid's box
    model = System(SymbolicDynamics(["x1 + 0.5*x2**2", "0.5*x2 + 0.3*u1"], ["x1", "x2"], ["u1"]), noise,
                   Box([-0.1, -0.1], [0.1, 0.1]), Box([-1], [1]))
    inputs = abstract_inputs(model, (5,), None)
    with pytest.raises(ModelError, match="input space"):
        growing_relation(model, Grid(model.state_space, (20, 20)), 8 * inputs, 1, 4)
    # a grid over a larger box than X: the cells there are enclosed too (the sampled check would fail otherwise)
    wide = Grid(Box([-3, -3], [3, 3]), (60, 60))
    rel = growing_relation(model, wide, inputs, 1, 3)
    _check_boxes_against_sampled_errors(model, wide, inputs, rel, np.random.default_rng(8), samples=600)


def test_an_enclosure_whose_boxes_do_not_settle_is_refused():
    from subsim import GaussianMixture, System

    noise = GaussianMixture([1.0], [[0.0, 0.0]], [np.eye(2) * 0.01])
    # |∂f/∂x| up to 3 over X: the boxes, and with them the enclosure's domain, explode
    model = System(SymbolicDynamics(["3*sin(x1) + x2", "x2 + 0.3*u1"], ["x1", "x2"], ["u1"]), noise,
                   Box([-2, -2], [2, 2]), Box([-1], [1]))
    grid = Grid(model.state_space, (40, 40))
    with pytest.raises(ModelError, match="grow without bound"):
        growing_relation(model, grid, abstract_inputs(model, (5,), None), 1, 30)


def test_an_input_nonlinear_model_without_a_cancelling_interface_is_enclosed_in_both_jacobians():
    from subsim import GaussianMixture, System

    noise = GaussianMixture([1.0], [[0.0, 0.0]], [np.eye(2) * 0.1])
    robot = System(SymbolicDynamics(["x1 + u1*cos(u2)", "x2 + u1*sin(u2)"], ["x1", "x2"], ["u1", "u2"]),
                   noise, Box([-5, -5], [5, 5]), Box([-1, -1], [1, 1]))
    grid = Grid(robot.state_space, (20, 20))
    inputs = abstract_inputs(robot, (3, 3), None)
    rel = growing_relation(robot, grid, inputs, 1, 3)
    assert np.allclose(np.diff(rel.halfwidths, axis=0), grid.widths)  # A = I: the boxes grow by one residual
    # with feedback, ∂f/∂u is enclosed too (u·cos u2 has no constant input matrix to cancel with)
    assert "∂f/∂u" in growing_form(robot, (0.1, 0.1))
    shrunk = abstract_inputs(robot, (3, 3), (0.1, 0.1))
    fed = growing_relation(robot, grid, shrunk, 1, 3, feedback=(0.1, 0.1))
    _check_boxes_against_sampled_errors(robot, grid, shrunk, fed, np.random.default_rng(3))
    # a state-dependent Jacobian without feedback: enclosed over X grown by the boxes
    pendulum = System(SymbolicDynamics(["x1 + 0.1*x2", "x2 - 0.1*sin(x1) + u1*cos(u2)"], ["x1", "x2"],
                                       ["u1", "u2"]), noise, robot.state_space, robot.input_space)
    rel = growing_relation(pendulum, grid, inputs, 1, 3)
    _check_boxes_against_sampled_errors(pendulum, grid, inputs, rel, np.random.default_rng(4))


def _valid_parts(setting):
    _, _, _, _, rel = setting
    return dict(halfwidths=np.array(rel.halfwidths), delta=np.array(rel.delta), K=rel.K,
                certified_for=rel.certified_for)


def test_the_constructor_keeps_a_valid_relation(setting):
    from subsim.coupling.growing import GrowingRelation

    parts = _valid_parts(setting)
    rel = GrowingRelation(**parts)
    np.testing.assert_array_equal(rel.halfwidths, parts["halfwidths"])
    assert rel.horizon == 6 and rel.n == 2 and not rel.halfwidths.flags.writeable
    flat = parts["halfwidths"].copy()
    flat[1:] = flat[0]  # a box that stops growing is allowed (equal consecutive boxes)
    GrowingRelation(flat, parts["delta"], parts["K"], parts["certified_for"])


def _shrunk(h):
    h = h.copy()
    h[3, 0] = 0.5 * h[2, 0]
    return h


@pytest.mark.parametrize("change, argument, match", [
    (lambda p: {"halfwidths": p["halfwidths"][0]}, "halfwidths", "dimension"),
    (lambda p: {"halfwidths": p["halfwidths"][:1], "delta": p["delta"][:0]}, "halfwidths", r"H >= 1"),
    (lambda p: {"halfwidths": np.where(np.arange(7)[:, None] == 2, np.nan, p["halfwidths"])}, "halfwidths", "finite"),
    (lambda p: {"halfwidths": np.where(np.arange(7)[:, None] == 0, 0.0, p["halfwidths"])}, "halfwidths",
     r"positive, but h\[0, 0\] = 0"),
    (lambda p: {"halfwidths": _shrunk(p["halfwidths"])}, "halfwidths", r"must not decrease .* h\[3, 0\]"),
    (lambda p: {"halfwidths": p["halfwidths"][::-1]}, "halfwidths", "reverse order"),
    (lambda p: {"delta": p["delta"][:-1]}, "delta", r"expected \(6\)"),
    (lambda p: {"delta": np.full(6, np.nan)}, "delta", "finite"),
    (lambda p: {"delta": np.full(6, 1.5)}, "delta", r"\[0, 1\].*delta\[0\] = 1.5"),
    (lambda p: {"delta": np.full(6, -0.1)}, "delta", r"\[0, 1\]"),
    (lambda p: {"K": np.zeros((1, 3))}, "K", r"expected \(1, 2\)"),
    (lambda p: {"K": np.zeros((2, 2))}, "K", r"expected \(1, 2\)"),  # one external input certified
    (lambda p: {"K": np.full((1, 2), np.inf)}, "K", "finite"),
    (lambda p: {"K": np.zeros((2, 3)), "certified_for": None}, "K", r"expected \(2, 2\)"),
    (lambda p: {"certified_for": "grid"}, "certified_for", "Certification"),
])
def test_the_constructor_refuses_invalid_attributes(setting, change, argument, match):
    from subsim.coupling.growing import GrowingRelation

    parts = _valid_parts(setting)
    parts.update(change(parts))
    with pytest.raises(ModelError, match=match) as info:
        GrowingRelation(**parts)
    assert info.value.argument == argument


def test_a_certification_for_another_dimension_is_refused(setting):
    from dataclasses import replace

    from subsim.coupling.growing import GrowingRelation

    parts = _valid_parts(setting)
    cert = parts["certified_for"]
    with pytest.raises(ModelError, match="dimension 3") as info:
        GrowingRelation(parts["halfwidths"], parts["delta"], None, replace(cert, lower=np.zeros(3), gain=None))
    assert info.value.argument == "certified_for"
    with pytest.raises(ModelError, match=r"gain has shape \(1, 3\)"):
        GrowingRelation(parts["halfwidths"], parts["delta"], None, replace(cert, gain=np.zeros((1, 3))))


def test_a_large_initial_box_is_kept_rather_than_shrunk():
    from subsim import GaussianMixture, LinearSystem

    # e⁺ = 0.5 e + b: from h_0 = 4 b the recursion alone would shrink the box towards 2 b
    model = LinearSystem([[0.5]], [[1.0]], GaussianMixture([1.0], [[0.0]], [[[0.01]]]), Box([-2], [2]),
                         Box([-1], [1]))
    grid = Grid(model.state_space, (40,))
    inputs = np.linspace(-1, 1, 3)[:, None]
    b = grid.widths[0]  # the residual with s = 1
    rel = growing_relation(model, grid, inputs, 1, 4, initial=[4 * b])
    np.testing.assert_array_equal(rel.halfwidths[:, 0], np.full(5, 4 * b))
    with pytest.raises(ModelError, match="positive") as info:
        growing_relation(model, grid, inputs, 1, 4, initial=[0.0])
    assert info.value.argument == "initial"
    with pytest.raises(ModelError, match=r"expected \(1\)"):
        growing_relation(model, grid, inputs, 1, 4, initial=[b, b])


def _two_rooms():
    """Two rooms exchanging heat through a wall of uncertain conductance k; only room 1 is heated."""
    dyn = SymbolicDynamics(["x1 + 0.1*k*(x2 - x1) + 0.05*(2 - x1) + 0.3*u", "x2 + 0.1*k*(x1 - x2) + 0.05*(2 - x2)"],
                           ["x1", "x2"], ["u"], ["k"])
    noise = ParametricMixture([1.0], [[0.0, 0.0]], np.diag([0.03, 0.03]) ** 2)
    box = ParameterBox({"k": (0.5, 1.5)}, {"k": 1.0})
    return UncertainSystem(dyn, noise, Box([0, 0], [4, 4]), Box([0.0], [1.0]), box,
                           regions={"safe": Box([1, 1], [3, 3]), "goal": Box([2.5, 2.5], [3, 3])})


def test_a_domain_bounds_the_deviation_where_undecided_runs_stay():
    from subsim.abstraction.labels import live_box

    model = _two_rooms()
    dfa = to_dfa("G[0,5] safe", model.atoms)
    domain = live_box(dfa, model.regions)
    assert domain == Box([1, 1], [3, 3])
    grid = Grid(model.state_space, (60, 60))
    share = (0.1,)
    inputs = abstract_inputs(model.nominal, (5,), share)
    wide = growing_relation(model, grid, inputs, 1, 5, feedback=share)
    tight = growing_relation(model, grid, inputs, 1, 5, feedback=share, domain=domain)
    assert tight.domain == domain and wide.domain is None
    # the deviation 0.1 |k − k̂| |x2 − x1| is 0.2 over X, 0.1 over the safe box
    assert np.all(tight.halfwidths[-1] < 0.8 * wide.halfwidths[-1])
    rng = np.random.default_rng(8)
    K = np.zeros((1, 2)) if tight.K is None else tight.K
    centers, dyn, box = grid.centers(), model.dynamics, model.parameters
    for t in range(tight.horizon):
        h, h_next, worst = tight.halfwidths[t], tight.halfwidths[t + 1], 0.0
        for _ in range(400):
            xh = centers[rng.integers(len(centers))]
            e = rng.uniform(-1, 1, size=2) * h
            if not domain.contains((xh + e)[None])[0]:
                continue  # the run has ended: the relation need not hold
            uh = inputs[rng.integers(len(inputs))]
            k = rng.choice([0.5, 1.5, rng.uniform(0.5, 1.5)])
            v = rng.normal(size=2) * 0.03
            x_next = dyn((xh + e)[None], (uh + K @ e)[None], model.dynamics_theta({"k": k}))[0] + v
            xh_mean = dyn(xh[None], uh[None], model.dynamics_theta(box.nominal))[0]
            raw = centers[grid.locate(xh_mean[None])[0]] + v
            if not np.all((raw >= grid.box.lower) & (raw <= grid.box.upper)):
                continue
            xh_next = centers[grid.locate(raw[None])[0]]
            worst = max(worst, float(np.max(np.abs(x_next - xh_next) / h_next)))
        assert worst <= 1.0, (t, worst)
    ab = abstract(model.nominal, grid.counts, InputSet(inputs), horizon=5)
    res = synthesize(ab, dfa, tight, horizon=5, progress=False, model=model)
    x0 = np.array([2.0, 2.0])
    bound = float(res.lower_bound(x0))
    assert bound > float(synthesize(ab, dfa, wide, horizon=5, progress=False, model=model).lower_bound(x0))
    ctl = RefinedController.from_result(res)
    for theta in model.parameters.vertices():
        est = monte_carlo(model.at(theta), ctl, x0, runs=300, horizon=5, rng=rng)
        assert bound <= est.ci95[1], theta
    # a specification whose runs go on outside the domain may not use it; nor a run that must hold
    with pytest.raises(ModelError, match="go on outside"):
        synthesize(ab, to_dfa("F[0,5] goal", model.atoms), tight, horizon=5, progress=False, model=model)
    with pytest.raises(ModelError, match="hold"):
        synthesize(ab, dfa, tight, horizon=5, hold=True, progress=False, model=model)


def _bilinear_rooms():
    """Two rooms, a heater in the first whose effect depends on its temperature (room-temperature-3d's form)."""
    from subsim import GaussianMixture, System

    noise = GaussianMixture([1.0], [[0.0, 0.0]], [np.eye(2) * 0.02])
    return System(SymbolicDynamics(["(0.578 - 0.05*u1)*x1 + 0.4*x2 + 2.5*u1 - 0.022", "0.4*x1 + 0.578*x2 - 0.022"],
                                   ["x1", "x2"], ["u1"]), noise, Box([19, 19], [21, 21]), Box([0], [1]),
                  regions={"safe": Box([19, 19], [21, 21])})


def test_a_bilinear_heater_with_feedback_keeps_the_boxes_small_and_the_bound_sound():

    model = _bilinear_rooms()
    grid = Grid(model.state_space, (60, 60))
    free = growing_relation(model, grid, abstract_inputs(model, (6,), None), 1, 6)
    share = (0.05,)
    inputs = abstract_inputs(model, (6,), share)
    rel = growing_relation(model, grid, inputs, 1, 6, feedback=share)
    assert "∂f/∂u" in growing_form(model, share)
    # the heated room's box stays below a fifth of the one without feedback; the other follows it down
    assert rel.K is not None and rel.halfwidths[-1, 0] < 0.2 * free.halfwidths[-1, 0]
    assert rel.halfwidths[-1, 1] < 0.6 * free.halfwidths[-1, 1]
    _check_boxes_against_sampled_errors(model, grid, inputs, rel, np.random.default_rng(11), samples=400)
    bound, est = _bound_and_estimate(model, grid, inputs, rel, "G[0,6] safe", [20.3, 20.6], np.random.default_rng(12))
    assert 0.3 < bound <= est.ci95[1]


def test_feedback_on_an_input_jacobian_that_cannot_be_bounded_is_refused():
    from subsim import GaussianMixture, System

    noise = GaussianMixture([1.0], [[0.0]], [np.eye(1) * 0.01])
    # ∂f/∂u = 1/x has a pole in X: no enclosure, so no relation with feedback
    model = System(SymbolicDynamics(["0.5*x1 + u1/x1"], ["x1"], ["u1"]), noise, Box([-1], [1]), Box([0], [1]))
    grid = Grid(model.state_space, (20,))
    with pytest.raises(ModelError, match="interval enclosures"):
        growing_relation(model, grid, abstract_inputs(model, (3,), (0.1,)), 1, 3, feedback=(0.1,))
