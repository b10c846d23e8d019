"""The joint coupling of docs/method.md §5.4 against closed forms and the transitive construction."""

import numpy as np
import pytest
from scipy.special import ndtr

from subsim import Box, ParameterBox, SymbolicDynamics, UncertainSystem
from subsim.abstraction import Grid
from subsim.coupling.joint import deviation_hull, joint_epsilon_min, joint_relation
from subsim.coupling.parametric import parametric_delta
from subsim.errors import InfeasibleCouplingError, ModelError
from subsim.models.uncertain import ParametricMixture
from subsim.synthesis.design import abstract_inputs

SIGMA = 0.3


def scalar(a=0.5, spread=0.05):
    """x⁺ = a x + θ u + w, θ ∈ [1 − spread, 1 + spread], w ~ N(0, σ²)."""
    dyn = SymbolicDynamics([f"{a}*x + th*u"], ["x"], ["u"], ["th"])
    noise = ParametricMixture([1.0], [[0.0]], [[SIGMA**2]])
    box = ParameterBox({"th": (1 - spread, 1 + spread)}, {"th": 1.0})
    return UncertainSystem(dyn, noise, Box([-2], [2]), Box([-1], [1]), box)


def test_scalar_delta_matches_the_closed_form():
    # K = 0, D = 1: e⁺ = a e + β with |β| ≤ b + Δ|û| carried, r = max(0, b + Δ|û| − (1 − a) ε)/σ
    a, spread, eps = 0.5, 0.05, 0.12
    model = scalar(a, spread)
    grid = Grid(model.state_space, (100,))
    inputs = np.linspace(-1, 1, 5)[:, None]
    rel, report = joint_relation(model, grid, inputs, 1, eps, carry=1.0)
    b = grid.widths[0]
    r = np.maximum(0.0, b + spread * np.abs(inputs[:, 0]) - (1 - a) * eps) / SIGMA
    expected = 1 - 2 * ndtr(-r / 2)
    got = np.broadcast_to(rel.delta, (1, 5))[0]
    assert np.all(got >= expected - 1e-6)  # never below the true optimum: the certificate is exact
    assert np.all(got <= expected + 2e-3)  # and close to it
    assert report.choices["carry"] >= 3


def test_never_above_transitivity_at_the_same_metric():
    dyn = SymbolicDynamics(["0.9*x1 + 0.1*sin(x2) + a*u1", "0.9*x2 + u2"], ["x1", "x2"], ["u1", "u2"], ["a"])
    noise = ParametricMixture([0.6, 0.4], [["m", 0.0], [0.0, 0.0]], 0.05 * np.eye(2))
    box = ParameterBox({"a": (0.9, 1.1), "m": (-0.02, 0.02)}, {"a": 1.0, "m": 0.0})
    model = UncertainSystem(dyn, noise, Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]), box)
    grid = Grid(model.state_space, (40, 40))
    for eps, k in ((0.2, 0.1), (0.35, 0.35)):
        share = (k, k)
        inputs = abstract_inputs(model.nominal, (3, 3), share)
        rel, report = joint_relation(model, grid, inputs, 1, eps, regions=(1, 2), feedback=share)
        K = np.zeros((2, 2)) if rel.K is None else rel.K
        delta1 = parametric_delta(model, grid.centers(), inputs, eps, rel.D, K=K)
        design = report.gridding
        pieces = np.repeat(np.arange(2), 20)[None, :].repeat(40, axis=0).ravel()  # region of each cell (x2 halves)
        transitive = np.minimum(delta1 + design.delta[pieces][:, None], 1.0)
        assert np.all(np.broadcast_to(rel.delta, transitive.shape) <= transitive + 1e-12)
        if k > 0.3:  # a deadbeat interface leaves slack to carry the deviation: strictly better
            assert rel.delta_max < 0.5 * transitive.max()


def test_deviation_hull_contains_sampled_deviations():
    model = scalar(0.5, 0.05)
    hulls = np.array([[[-1.0], [1.0]]])
    inputs = np.array([[-0.8], [0.3]])
    lo, hi = deviation_hull(model, hulls, inputs, np.array([0.1]), np.array([0.05]))
    rng = np.random.default_rng(0)
    for _ in range(200):
        th = rng.uniform(0.95, 1.05)
        eta = rng.uniform(-0.05, 0.05)
        d = (th - 1.0) * (inputs[:, 0] + eta)
        assert np.all(d >= lo[0, :, 0, 0] - 1e-12) and np.all(d <= hi[0, :, 0, 0] + 1e-12)
    assert np.all(lo <= 0) and np.all(hi >= 0)


def test_infeasible_epsilon_and_bad_carry_are_refused():
    model = scalar()
    grid = Grid(model.state_space, (100,))
    inputs = np.linspace(-1, 1, 3)[:, None]
    floor = joint_epsilon_min(model, grid, inputs, 1)
    assert floor == pytest.approx(grid.widths[0] + 0.05, rel=1e-6)
    with pytest.raises(InfeasibleCouplingError, match="radius above"):
        joint_relation(model, grid, inputs, 1, 0.9 * floor, carry=1.0)
    with pytest.raises(ModelError, match="carry"):
        joint_relation(model, grid, inputs, 1, 0.2, carry=1.5)
    # carry="auto" falls back to paying the deviation when only the grid residual fits
    rel, report = joint_relation(model, grid, inputs, 1, 0.9 * floor)
    assert report.details["carry"][0] < 1.0 and rel.delta_max < 1.0


def test_per_axis_precision_bounds_each_output():
    dyn = SymbolicDynamics(["x1 + 0.5*x2", "0.9*x2 + 0.125*u"], ["x1", "x2"], ["u"])
    noise = ParametricMixture([1.0], [[0.0, "m"]], np.diag([0.05, 0.025]) ** 2)
    box = ParameterBox({"m": (-0.002, 0.002)}, {"m": 0.0})
    model = UncertainSystem(dyn, noise, Box([0, 0.9], [5, 1.1]), Box([0.3], [1.0]), box)
    grid = Grid(model.state_space, (400, 40))
    share = (0.1,)
    inputs = abstract_inputs(model.nominal, (4,), share)
    eps = np.array([0.1, 0.012])
    rel, _ = joint_relation(model, grid, inputs, 1, eps, feedback=share)
    assert rel.epsilon == pytest.approx(0.1)
    np.testing.assert_allclose(rel.output_precision, eps)
    extent = rel.epsilon * np.sqrt(np.diag(np.linalg.inv(rel.D)))  # max |e_i| over R
    assert np.all(extent <= eps * (1 + 1e-9))


def _with_internal_input(expression):
    """x⁺ = f(x, u, v) + w with u set by the controller and v internal (a neighbour's output)."""
    dyn = SymbolicDynamics([expression], ["x"], ["u", "v"])
    noise = ParametricMixture([1.0], [["m"]], [[SIGMA**2]])
    box = ParameterBox({"m": (-0.01, 0.01)}, {"m": 0.0})  # Θ leaves f alone: δ1 needs no constant gain
    model = UncertainSystem(dyn, noise, Box([-2], [2]), Box([-1, -1], [1, 1]), box)
    grid = Grid(model.state_space, (80,))
    levels, half = np.linspace(-0.75, 0.75, 4), 0.25  # every v in [-1, 1] is within 0.25 of a level
    inputs = np.array([[u, v] for u in np.linspace(-1, 1, 3) for v in levels])
    return model, grid, inputs, half


STATE_GAIN = "0.5*x + 0.3*u + 0.2*(1 + 0.5*sin(x))*v"


@pytest.mark.parametrize("regions", [None, (4,)])
def test_an_internal_gain_that_depends_on_the_state_is_enclosed(regions):
    from subsim.coupling.joint import _setup

    model, grid, inputs, half = _with_internal_input(STATE_GAIN)
    eps = 0.25
    kw = dict(regions=regions, external=[0], input_halfwidths=[0.0, half])
    rel, report = joint_relation(model, grid, inputs, 1, eps, **kw)
    assert rel.delta_max < 0.2
    term = np.array(report.details["internal_residual"])[:, 0]
    st = _setup(model, grid, inputs, 1, eps, regions, None, [0], [0.0, half], "auto")
    A, base, piece = st["A"][:, 0, 0], st["base"][:, 0], st["piece"]
    f = model.nominal.mean
    rng = np.random.default_rng(7)
    cells = rng.integers(grid.n_cells, size=4000)
    xh = grid.centers()[cells]
    uh = inputs[rng.integers(len(inputs), size=4000)]
    v = np.clip(uh[:, 1] + rng.uniform(-half, half, 4000), -1, 1)
    e = rng.uniform(-eps, eps, (4000, 1))
    u = np.stack([uh[:, 0], v], axis=1)
    p = piece[cells]
    # the internal input's distance from its level, at the grid point
    moved = np.abs(f(xh, u) - f(xh, uh))[:, 0]
    assert np.all(moved <= term[p])
    # all of the nominal model's deviation from the linear piece, beyond the grid's own residual
    grid_residual = grid.widths[0]  # (g/2)(1 + 1/s) with s = 1
    deviation = np.abs(f(xh + e, u) - f(xh, uh) - A[p][:, None] * e)[:, 0]
    assert np.all(deviation <= base[p] - grid_residual + 1e-12)
    if regions is None:
        # the gain at the region's mean (x = 0, 0.2) is what the coupling used to assume: too small
        assert np.any(moved > 0.2 * half * (1 + 1e-6))
        assert term[0] == pytest.approx(0.3 * half, rel=1e-9)  # sup over the grid points: 0.2·1.5 at x = π/2


@pytest.mark.parametrize("expression", ["0.5*x + 0.1*sin(x) + 0.3*u + 0.2*v",  # nonlinear f, constant B
                                        "0.5*x + 0.3*(1 + 0.1*sin(x))*u + 0.2*v"])  # only B_ext varies
def test_a_constant_internal_gain_enters_as_before(expression):
    from subsim.coupling.joint import _setup
    from subsim.coupling import nonlinear as nl

    model, grid, inputs, half = _with_internal_input(expression)
    rel, report = joint_relation(model, grid, inputs, 1, 0.25, external=[0], input_halfwidths=[0.0, half])
    assert rel.delta_max < 0.2
    np.testing.assert_allclose(report.details["internal_residual"], [[0.2 * half]], rtol=1e-11)
    st = _setup(model, grid, inputs, 1, 0.25, None, None, [0], [0.0, half], "auto")
    u = model.input_space
    setup = nl.region_setup(model.dynamics, {}, grid, 1, u.lower, u.upper, None)
    np.testing.assert_allclose(st["base"], nl.region_pieces(setup, np.array([0.25]))["residual"] + 0.2 * half,
                               rtol=1e-11)


def test_no_other_path_takes_a_nonlinear_subsystem_with_internal_inputs():
    from subsim.coupling.growing import growing_relation
    from subsim.network.local import affine_parts

    model, grid, inputs, half = _with_internal_input(STATE_GAIN)
    with pytest.raises(ModelError, match="affine"):
        affine_parts(model)  # local_synthesis's first step
    with pytest.raises(ModelError, match="affine"):
        growing_relation(model, grid, inputs, 1, 3, external=[0], input_halfwidths=[0.0, half])
