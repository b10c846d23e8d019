"""Tests of the nonlinear (piecewise-linearised) gridding coupling (docs/method.md §5.2)."""

import itertools
import json
import re

import numpy as np
import pytest

from subsim import Box, Grid
from subsim.coupling import (
    GriddingCoupling,
    gridding_coupling,
    nonlinear_epsilon_min,
    nonlinear_gridding_coupling,
)
from subsim.abstraction.grid import residual_halfwidths
from subsim.errors import InfeasibleCouplingError, ModelError
from subsim.models import SymbolicDynamics

PD = SymbolicDynamics(["0.9*x1 + 0.6*sin(0.1*x2) + 1.7*theta*u1", "0.9*x2 + 1.7*u2"],
                      ["x1", "x2"], ["u1", "u2"], ["theta"])
THETA = {"theta": 0.99}
PD_GRID = Grid(Box([-6, -6], [6, 6]), (400, 400))
PD_CHOL = np.sqrt(0.2) * np.eye(2)
U_LO, U_HI = [-1, -1], [1, 1]


def pd_coupling(epsilon, regions):
    return nonlinear_gridding_coupling(PD, THETA, PD_GRID, 1, U_LO, U_HI, PD_CHOL, epsilon,
                                       regions=regions)


@pytest.fixture(scope="module")
def pd_results():
    return {(eps, reg): pd_coupling(eps, reg) for eps in (0.075, 0.06) for reg in ((1, 1), (1, 4))}


def boundary_and_inside(c, rng, count):
    """Points e with eᵀ D e = ε² (half of them) or inside R."""
    u = rng.normal(size=(count, c.n))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u[count // 2:] *= rng.random((count - count // 2, 1)) ** (1 / c.n)
    R = np.linalg.cholesky(c.D)  # D = R Rᵀ, e = ε R⁻ᵀ u
    return c.epsilon * np.linalg.solve(R.T, u.T).T


def check_certificate(dyn, theta, grid, subcells, c, pieces, rng, u_lo, u_hi, count=4000):
    """The actual nominal error e⁺ = f(x̂+e, û+Ke) − f(x̂, û) − F_i e + β stays in R."""
    centres = grid.centers()
    base = residual_halfwidths(grid.widths, subcells)
    betas = np.array(list(itertools.product(*[(-b, b) for b in base])))
    worst = 0.0
    for i in range(c.n_pieces):
        cells = np.flatnonzero(pieces == i)
        # the region's extreme cells plus random ones
        pick = np.concatenate([cells[[0, -1]], rng.choice(cells, count - 2)])
        xh = centres[pick]
        e = boundary_and_inside(c, rng, count)
        uh = u_lo + (u_hi - u_lo) * rng.random((count, len(u_lo)))
        step = dyn(xh + e, uh + e @ c.K.T, theta) - dyn(xh, uh, theta) - e @ c.F[i].T
        for beta in betas:
            ep = step + beta
            worst = max(worst, float(np.max(np.einsum("ni,ij,nj->n", ep, c.D, ep))))
    assert worst <= c.epsilon**2 * (1 + 1e-6), worst / c.epsilon**2
    return worst / c.epsilon**2


# ---------------------------------------------------------------------- linear f


@pytest.mark.parametrize("regions", [(1, 1), (2, 3)])
def test_linear_dynamics_reproduce_gridding_coupling(regions):
    A = np.array([[0.8, 0.1], [-0.05, 0.7]])
    B = np.array([[1.0], [0.5]])
    f = SymbolicDynamics(["0.8*x1 + 0.1*x2 + u1", "-0.05*x1 + 0.7*x2 + 0.5*u1"],
                         ["x1", "x2"], ["u1"])
    grid = Grid(Box([-1, -1], [1, 1]), (20, 30))
    chol = 0.3 * np.eye(2)
    c, pieces = nonlinear_gridding_coupling(f, {}, grid, 2, [-1], [1], chol, 0.2, regions=regions)
    base = residual_halfwidths(grid.widths, 2)
    ref = gridding_coupling(A, B, base, chol, 0.2)
    p = int(np.prod(regions))
    assert c.n_pieces == p and pieces.shape == (grid.n_cells,)
    np.testing.assert_array_equal(c.info["A"], np.broadcast_to(A, (p, 2, 2)))
    np.testing.assert_array_equal(c.info["remainder"], np.zeros((p, 2)))
    np.testing.assert_array_equal(c.info["residual"], np.broadcast_to(base, (p, 2)))
    np.testing.assert_allclose(c.r, ref.r[0], rtol=1e-6)
    assert c.info["eps_min"] == pytest.approx(np.linalg.norm(base), rel=1e-12)
    assert np.bincount(pieces).tolist() == [grid.n_cells // p] * p


# ---------------------------------------------------------------------- package delivery


def test_package_delivery_jacobian_enclosure(pd_results):
    for (eps, reg), (c, pieces) in pd_results.items():
        J_lo, J_hi = np.array(c.info["J_lower"]), np.array(c.info["J_upper"])
        assert J_lo.shape == (int(np.prod(reg)), 2, 2)
        np.testing.assert_array_equal(J_lo[:, [0, 1, 1], [0, 0, 1]], [[0.9, 0.0, 0.9]] * len(J_lo))
        # 0.06 cos(0.1 x2) over the whole box ⊕ ε is enclosed, region by region
        assert J_lo[:, 0, 1].min() <= 0.06 * np.cos(0.6) and J_hi[:, 0, 1].max() >= 0.06
        assert J_lo[:, 0, 1].min() >= 0.06 * np.cos(0.1 * (6 + eps)) - 1e-15
        A = np.array(c.info["A"])
        np.testing.assert_allclose(A[:, 0, 1], (J_lo[:, 0, 1] + J_hi[:, 0, 1]) / 2)
        rem = np.array(c.info["remainder"])
        np.testing.assert_allclose(rem[:, 0], eps * (J_hi[:, 0, 1] - J_lo[:, 0, 1]) / 2, rtol=1e-12)
        assert np.all(rem[:, 1] == 0)


def test_package_delivery_delta_and_regions(pd_results):
    base = residual_halfwidths(PD_GRID.widths, 1)
    for eps in (0.075, 0.06):
        single, _ = pd_results[(eps, (1, 1))]
        four, pieces = pd_results[(eps, (1, 4))]
        assert single.epsilon == eps and four.n_pieces == 4
        # more regions: smaller remainder, never a larger worst-case δ
        assert four.delta_max <= single.delta_max + 1e-7
        assert np.max(four.info["remainder"]) < np.max(single.info["remainder"])
        for c in (single, four):
            # the residual is larger than that of the linear part, and so is δ
            for i, A in enumerate(np.array(c.info["A"])):
                lin = gridding_coupling(A, np.diag([1.7 * 0.99, 1.7]), base, PD_CHOL, eps)
                assert c.delta[i] >= lin.delta[0] - 1e-6
            assert 0.03 < c.delta_max < 0.04
            assert c.info["eps_min"] < c.info["residual_norm"] < eps
        # regions split x2 into four strips of 100 cell rows
        assert np.bincount(pieces).tolist() == [40_000] * 4
        x2 = PD_GRID.centers()[:, 1]
        assert np.all(x2[pieces == 0] < -3) and np.all(x2[pieces == 3] > 3)


def test_package_delivery_epsilon_min():
    lo = nonlinear_epsilon_min(PD, THETA, PD_GRID, 1, U_LO, U_HI)
    assert np.hypot(0.03, 0.03) < lo < 0.0427
    assert nonlinear_epsilon_min(PD, THETA, PD_GRID, 1, U_LO, U_HI, regions=(1, 4)) <= lo
    with pytest.raises(InfeasibleCouplingError, match="linearisation remainder.*must exceed 0.042"):
        pd_coupling(0.0425, (1, 1))


@pytest.mark.parametrize("key", [(0.075, (1, 4)), (0.06, (1, 1))])
def test_package_delivery_certificate(pd_results, key):
    c, pieces = pd_results[key]
    check_certificate(PD, THETA, PD_GRID, 1, c, pieces, np.random.default_rng(7),
                      np.array(U_LO, float), np.array(U_HI, float))


@pytest.mark.slow
def test_certificate_strong_nonlinearity_and_feedback():
    f = SymbolicDynamics(["0.5*x1 + 0.4*sin(x2) + u1", "0.6*x2 + 0.1*x1**2 + u2"],
                         ["x1", "x2"], ["u1", "u2"])
    grid = Grid(Box([-2, -2], [2, 2]), (16, 16))
    rng = np.random.default_rng(11)
    u_lo, u_hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    for feedback in (None, [0.2, 0.2]):
        c, pieces = nonlinear_gridding_coupling(f, {}, grid, 2, u_lo, u_hi, 0.4 * np.eye(2), 0.5,
                                                regions=(2, 2), feedback=feedback)
        assert np.all(np.array(c.info["remainder"]) > 0)
        assert (np.any(c.K) if feedback else not np.any(c.K))
        check_certificate(f, {}, grid, 2, c, pieces, rng, u_lo, u_hi)
    # the remainder is needed: the same pieces without it are not invariant
    bare = gridding_coupling(np.array(c.info["A"]), np.tile(np.eye(2), (4, 1, 1)),
                             residual_halfwidths(grid.widths, 2), 0.4 * np.eye(2), 0.5)
    with pytest.raises(AssertionError):
        check_certificate(f, {}, grid, 2, bare, pieces, rng, u_lo, u_hi, count=20_000)


def test_non_affine_inputs():
    f = SymbolicDynamics(["0.5*x1 + 0.1*x1*u1", "0.5*x2 + u1"], ["x1", "x2"], ["u1"])
    grid = Grid(Box([-1, -1], [1, 1]), (10, 10))
    # without feedback the input never enters the error: allowed
    c, pieces = nonlinear_gridding_coupling(f, {}, grid, 1, [-1], [1], 0.5 * np.eye(2), 0.4)
    assert np.array(c.info["J_upper"])[0, 0, 0] == pytest.approx(0.6)
    check_certificate(f, {}, grid, 1, c, pieces, np.random.default_rng(2), np.array([-1.0]),
                      np.array([1.0]), count=2000)
    with pytest.raises(ModelError, match="inputs must enter affinely with a constant gain"):
        nonlinear_gridding_coupling(f, {}, grid, 1, [-1], [1], 0.5 * np.eye(2), 0.4, feedback=[0.1])


def test_relation_and_round_trip(pd_results):
    c, pieces = pd_results[(0.075, (1, 4))]
    rel = c.to_relation(pieces=pieces)
    assert rel.epsilon == 0.075
    data = json.loads(json.dumps(c.to_dict()))
    back = GriddingCoupling.from_dict(data)
    np.testing.assert_array_equal(back.delta, c.delta)
    assert back.info["regions"] == [1, 4]


# ---------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "change, error, match",
    [
        ({"C": np.array([[1.0, 0.0]])}, ModelError, "assumes y = x"),
        ({"C": 2 * np.eye(2)}, ModelError, "assumes y = x"),
        ({"regions": (1, 11)}, ModelError, "exceeds the 10 cells"),
        ({"regions": (1, 2, 3)}, ModelError, "one count per state axis"),
        ({"regions": (0, 1)}, ModelError, "regions must be >= 1"),
        ({"theta_nominal": {}}, ModelError, "lacks a value for the parameter 'theta'"),
        ({"grid": Grid(Box([0], [1]), (4,))}, ModelError, "grid has dimension 1"),
        ({"dynamics": lambda x, u: x}, ModelError, "SymbolicDynamics"),
        ({"input_lower": [2, -1]}, ModelError, "input_lower exceeds input_upper"),
        ({"input_upper": [1]}, ModelError, "input_upper"),
        ({"epsilon": -1.0}, ModelError, "epsilon"),
        ({"subcells": 0}, ModelError, "subcells"),
        ({"epsilon": 0.5}, InfeasibleCouplingError, "must exceed"),
    ],
)
def test_invalid(change, error, match):
    args = {"dynamics": PD, "theta_nominal": THETA, "grid": Grid(Box([-6, -6], [6, 6]), (10, 10)),
            "subcells": 1, "input_lower": U_LO, "input_upper": U_HI,
            "noise_cholesky": PD_CHOL, "epsilon": 2.0}
    kwargs = {k: change.pop(k) for k in ("C", "regions") if k in change}
    args.update(change)
    with pytest.raises(error, match=match):
        nonlinear_gridding_coupling(*args.values(), **kwargs)


def test_unbounded_jacobian():
    f = SymbolicDynamics(["0.5*x1 + 0.01/x2", "0.5*x2"], ["x1", "x2"], [])
    grid = Grid(Box([-1, -1], [1, 1]), (10, 10))
    with pytest.raises(ModelError, match="unbounded"):
        nonlinear_gridding_coupling(f, {}, grid, 1, [], [], np.eye(2), 0.5)


def test_no_feasible_epsilon_is_said_as_such():
    # x2 ↦ 3 x2³ over [-3, 3]: the Jacobian spread over one region outgrows every ε
    dyn = SymbolicDynamics(["x1", "3*x2**3 + u1"], ["x1", "x2"], ["u1"], [])
    grid = Grid(Box([-3, -3], [3, 3]), (30, 30))
    assert nonlinear_epsilon_min(dyn, {}, grid, 1, [-1], [1]) == np.inf
    with pytest.raises(InfeasibleCouplingError, match="no epsilon is feasible with these coupling regions") as err:
        nonlinear_gridding_coupling(dyn, {}, grid, 1, [-1], [1], 0.3 * np.eye(2), 0.5, regions=(1, 1))
    assert "inf" not in str(err.value).split("regions:")[0]


@pytest.mark.slow
def test_too_large_an_epsilon_gets_the_feasible_range():
    # Van der Pol: the remainder over a region grown by epsilon outgrows epsilon from some size on
    dyn = SymbolicDynamics(["x1 + 0.1*x2", "x2 + 0.1*(-x1 + (1 - x1**2)*x2) + u1"], ["x1", "x2"], ["u1"], [])
    grid = Grid(Box([-1.5, -1.5], [1.5, 1.5]), (60, 60))
    with pytest.raises(InfeasibleCouplingError, match=r"the feasible range is [0-9.]+ < epsilon <= ") as err:
        nonlinear_gridding_coupling(dyn, {}, grid, 1, [-1], [1], 0.2 * np.eye(2), 3.0, regions=(6, 6))
    lo, hi = (float(v) for v in re.findall(r"range is ([0-9.e-]+) < epsilon <= ([0-9.e-]+)", str(err.value))[0])
    assert lo == pytest.approx(nonlinear_epsilon_min(dyn, {}, grid, 1, [-1], [1], regions=(6, 6)), rel=1e-5)
    c, _ = nonlinear_gridding_coupling(dyn, {}, grid, 1, [-1], [1], 0.2 * np.eye(2), 0.999 * hi, regions=(6, 6))
    assert c.epsilon == pytest.approx(0.999 * hi)
    with pytest.raises(InfeasibleCouplingError):
        nonlinear_gridding_coupling(dyn, {}, grid, 1, [-1], [1], 0.2 * np.eye(2), 1.01 * hi, regions=(6, 6))
