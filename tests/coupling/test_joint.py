"""The joint coupling of DESIGN §5.4 against closed forms and the transitive construction."""

import numpy as np
import pytest
from scipy.special import ndtr

from subsim import Box, ParameterBox, SymbolicDynamics, UncertainSystem
from subsim.abstraction import Grid
from subsim.coupling.joint import deviation_hull, joint_epsilon_min, joint_relation
from subsim.coupling.parametric import parametric_delta
from subsim.errors import InfeasibleCouplingError, ModelError
from subsim.models.uncertain import ParametricMixture
from subsim.problem.run import abstract_inputs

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
    rel, info = joint_relation(model, grid, inputs, 1, eps, carry=1.0)
    b = grid.widths[0]
    r = np.maximum(0.0, b + spread * np.abs(inputs[:, 0]) - (1 - a) * eps) / SIGMA
    expected = 1 - 2 * ndtr(-r / 2)
    got = np.broadcast_to(rel.delta, (1, 5))[0]
    assert np.all(got >= expected - 1e-6)  # never below the true optimum: the certificate is exact
    assert np.all(got <= expected + 2e-3)  # and close to it
    assert info["choices"]["carry"] >= 3


def test_never_above_transitivity_at_the_same_metric():
    dyn = SymbolicDynamics(["0.9*x1 + 0.1*sin(x2) + a*u1", "0.9*x2 + u2"], ["x1", "x2"], ["u1", "u2"], ["a"])
    noise = ParametricMixture([0.6, 0.4], [["m", 0.0], [0.0, 0.0]], 0.05 * np.eye(2))
    box = ParameterBox({"a": (0.9, 1.1), "m": (-0.02, 0.02)}, {"a": 1.0, "m": 0.0})
    model = UncertainSystem(dyn, noise, Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]), box)
    grid = Grid(model.state_space, (40, 40))
    for eps, k in ((0.2, 0.1), (0.35, 0.35)):
        share = (k, k)
        inputs = abstract_inputs(model.nominal, (3, 3), share)
        rel, info = joint_relation(model, grid, inputs, 1, eps, regions=(1, 2), feedback=share)
        K = np.zeros((2, 2)) if rel.K is None else rel.K
        delta1 = parametric_delta(model, grid.centers(), inputs, eps, rel.D, K=K)
        design = info["gridding"]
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
    rel, info = joint_relation(model, grid, inputs, 1, 0.9 * floor)
    assert info["carry"][0] < 1.0 and rel.delta_max < 1.0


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
