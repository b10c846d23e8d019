"""Tests of the gridding coupling (docs/method.md §5.2)."""

import itertools

import numpy as np
import pytest
from scipy.special import ndtr

from subsim.coupling import (
    GriddingCoupling,
    Relation,
    feasible_epsilon_range,
    gridding_coupling,
)
from subsim.errors import InfeasibleCouplingError, ModelError


def closed_form_case(n, seed):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.1, 0.9)
    b = rng.uniform(0.1, 1.0)
    res = rng.uniform(0.05, 0.3, n)
    return a, b, res


def stable(rng, n, radius=0.8):
    A = rng.normal(size=(n, n))
    return radius * A / np.max(np.abs(np.linalg.eigvals(A)))


def boundary_samples(c, rng, count=2000):
    """Points e with eᵀ D e = ε² (on the relation's boundary)."""
    u = rng.normal(size=(count, c.n))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    R = np.linalg.cholesky(c.D)  # D = R Rᵀ, e = ε R⁻ᵀ u
    return c.epsilon * np.linalg.solve(R.T, u.T).T


def all_vertices(b):
    return np.array(list(itertools.product(*[(-x, x) for x in b])))


# --------------------------------------------------------------------------- closed form


@pytest.mark.parametrize("n", [1, 2, 3])
def test_closed_form_feasible_range(n):
    a, b, res = closed_form_case(n, seed=n)
    lo, hi = feasible_epsilon_range(a * np.eye(n), np.zeros((n, 1)), res, b * np.eye(n))
    np.testing.assert_allclose(lo, np.linalg.norm(res), rtol=1e-3)
    assert hi == np.inf


@pytest.mark.parametrize("n", [1, 2, 3])
def test_closed_form_shift(n):
    a, b, res = closed_form_case(n, seed=10 + n)
    beta = np.linalg.norm(res)
    A, B, L = a * np.eye(n), np.zeros((n, 1)), b * np.eye(n)
    # the last factor is in the r = 0 regime, (1 - a) eps > |beta|
    for factor in (1.05, 1.5, 3.0, 1.2 / (1 - a)):
        eps = factor * beta
        c = gridding_coupling(A, B, res, L, eps)
        r_exact = max(0.0, (beta - (1 - a) * eps) / b)
        np.testing.assert_allclose(c.r[0], r_exact, rtol=1e-3, atol=1e-4)
        np.testing.assert_allclose(c.delta, 1 - 2 * ndtr(-c.r / 2), rtol=1e-12)
        np.testing.assert_allclose(c.delta[0], 1 - 2 * ndtr(-r_exact / 2), atol=1e-4)


def test_below_range_raises():
    a, b, res = closed_form_case(2, seed=0)
    eps_min = np.linalg.norm(res)
    with pytest.raises(InfeasibleCouplingError, match="increase epsilon") as info:
        gridding_coupling(a * np.eye(2), np.zeros((2, 1)), res, b * np.eye(2), 0.9 * eps_min)
    lo, hi = info.value.feasible_range
    np.testing.assert_allclose(lo, eps_min, rtol=1e-12)
    assert hi == np.inf
    assert info.value.epsilon == pytest.approx(0.9 * eps_min)


def test_range_is_tight_for_general_output():
    rng = np.random.default_rng(3)
    A, B, res = stable(rng, 3), rng.normal(size=(3, 1)), rng.uniform(0.05, 0.2, 3)
    C = np.array([[1.0, 0.5, 0.0]])
    L = np.linalg.cholesky(0.1 * np.eye(3))
    lo, _ = feasible_epsilon_range(A, B, res, L, C=C)
    np.testing.assert_allclose(lo, np.max(np.abs(all_vertices(res) @ C.T)))
    c = gridding_coupling(A, B, res, L, 1.02 * lo, C=C)
    assert np.all(np.isfinite(c.r))
    with pytest.raises(InfeasibleCouplingError):
        gridding_coupling(A, B, res, L, 0.98 * lo, C=C)


# --------------------------------------------------------------------------- certificate


def check_certificate(c, A, B, res, chol, C, rng, kmax=None):
    e = boundary_samples(c, rng)
    for i in range(c.n_pieces):
        Mt = A[i] + B[i] @ c.K - c.F[i]
        for beta in all_vertices(res[i]):
            nxt = e @ Mt.T + beta
            level = np.einsum("ij,jk,ik->i", nxt, c.D, nxt)
            assert level.max() <= c.epsilon**2 * (1 + 1e-6)
        for Lk in chol:
            shift = np.linalg.norm(np.linalg.solve(Lk, (e @ c.F[i].T).T), axis=0)
            assert shift.max() <= c.r[i] * (1 + 1e-9) + 1e-12
    assert np.linalg.norm(e @ C.T, axis=1).max() <= c.epsilon * (1 + 1e-9)
    if kmax is not None:
        assert np.all(np.abs(e @ c.K.T).max(axis=0) <= kmax * (1 + 1e-9))


@pytest.mark.parametrize("n, seed, output", [(2, 0, False), (2, 1, True), (3, 2, False)])
def test_certificate_by_sampling(n, seed, output):
    rng = np.random.default_rng(seed)
    A, B, res = stable(rng, n), rng.normal(size=(n, 1)), rng.uniform(0.05, 0.2, n)
    S = rng.normal(size=(n, n))
    chol = np.stack([np.linalg.cholesky(0.1 * S @ S.T + 0.05 * np.eye(n)),
                     np.linalg.cholesky(0.2 * np.eye(n))])
    C = np.eye(n)[:1] if output else np.eye(n)
    lo, _ = feasible_epsilon_range(A, B, res, chol, C=C)
    c = gridding_coupling(A, B, res, chol, 1.5 * lo, C=C)
    assert isinstance(c, GriddingCoupling)
    check_certificate(c, A[None], B[None], res[None], chol, C, rng)
    assert c.info["invariance_level"] <= 1 and c.info["output_level"] <= 1


# --------------------------------------------------------------------------- pieces, feedback


def test_pieces():
    rng = np.random.default_rng(5)
    A, B, res = stable(rng, 2), rng.normal(size=(2, 1)), np.array([0.1, 0.15])
    L = np.linalg.cholesky(np.array([[0.1, 0.02], [0.02, 0.05]]))
    eps = 1.5 * np.linalg.norm(res)
    stack = np.stack([A, 0.5 * A])
    two = gridding_coupling(stack, B, res, L, eps)
    assert two.r.shape == (2,) and two.delta.shape == (2,) and two.F.shape == (2, 2, 2)
    assert two.r[0] != pytest.approx(two.r[1], rel=1e-2)
    check_certificate(two, stack, np.stack([B, B]), np.stack([res, res]), L[None], np.eye(2), rng)
    # one common D is a restriction: no piece beats its own single-piece optimum
    for i in range(2):
        alone = gridding_coupling(stack[i], B, res, L, eps)
        assert two.r[i] >= alone.r[0] * (1 - 1e-3) - 1e-5
    single = gridding_coupling(A, B, res, L, eps)
    same = gridding_coupling(np.stack([A, A]), B, np.stack([res, res]), L, eps)
    np.testing.assert_allclose(same.r, [single.r[0]] * 2, rtol=1e-4)
    np.testing.assert_allclose(same.delta, [single.delta[0]] * 2, rtol=1e-4)


def test_pieces_with_own_residual_and_input_matrix():
    rng = np.random.default_rng(6)
    A = np.stack([stable(rng, 2), stable(rng, 2)])
    B = rng.normal(size=(2, 2, 1))
    res = np.array([[0.1, 0.1], [0.2, 0.05]])
    L = 0.3 * np.eye(2)
    c = gridding_coupling(A, B, res, L, 1.5 * np.linalg.norm(res, axis=1).max())
    check_certificate(c, A, B, res, L[None], np.eye(2), rng)


def test_feedback():
    rng = np.random.default_rng(7)
    A, B, res = stable(rng, 2, radius=0.95), rng.normal(size=(2, 2)), np.array([0.1, 0.1])
    L = 0.2 * np.eye(2)
    eps = 2.0 * np.linalg.norm(res)
    kmax = np.array([0.05, 0.0])
    plain = gridding_coupling(A, B, res, L, eps)
    fb = gridding_coupling(A, B, res, L, eps, feedback=kmax)
    assert np.all(plain.K == 0)
    assert np.all(fb.K[1] == 0) and np.any(fb.K[0] != 0)
    assert fb.r[0] <= plain.r[0] * (1 + 1e-4) + 1e-6
    check_certificate(fb, A[None], B[None], res[None], L[None], np.eye(2), rng, kmax=kmax)


def test_fixed_lambda_and_scs():
    A, B, res, L = 0.5 * np.eye(1), np.ones((1, 1)), [0.1], 0.2 * np.eye(1)
    c = gridding_coupling(A, B, res, L, 0.12, lambdas=0.3)
    assert c.lam == 0.3 and c.info["n_solves"] == 1
    s = gridding_coupling(A, B, res, L, 0.12, solver="scs")
    assert s.info["solver"] == "SCS"
    np.testing.assert_allclose(s.r, (0.1 - 0.5 * 0.12) / 0.2, rtol=1e-3)


@pytest.mark.parametrize("res", [[0.1, 0.0], [0.0, 0.0]])
def test_zero_residual_axis(res):
    A = np.diag([0.5, 1.2])  # unstable axis without residual: F must cancel it
    L = 0.3 * np.eye(2)
    c = gridding_coupling(A, np.zeros((2, 1)), res, L, 0.15)
    check_certificate(c, A[None], np.zeros((1, 2, 1)), np.array([res]), L[None], np.eye(2),
                      np.random.default_rng(0))
    # the axis with residual alone sets r (1-D closed form); the other one costs ~nothing
    np.testing.assert_allclose(c.r[0], max(0.0, (res[0] - 0.5 * 0.15) / 0.3), atol=5e-3)


# --------------------------------------------------------------------------- the result object


def test_result_roundtrip_and_relation():
    c = gridding_coupling(0.5 * np.eye(2), np.zeros((2, 1)), [0.1, 0.1], 0.2 * np.eye(2), 0.3)
    back = GriddingCoupling.from_dict(c.to_dict())
    for name in ("D", "F", "K", "r", "delta"):
        np.testing.assert_array_equal(getattr(back, name), getattr(c, name))
    assert back.epsilon == c.epsilon and back.lam == c.lam
    assert "GriddingCoupling(n=2, m=1, pieces=1" in repr(c)
    assert c.delta_max == pytest.approx(c.delta[0])
    assert not c.D.flags.writeable
    rel = c.to_relation()
    assert isinstance(rel, Relation) and rel.epsilon == c.epsilon and rel.delta.ndim == 0
    assert rel.K is None
    np.testing.assert_array_equal(rel.D, c.D)


def test_to_relation_per_piece():
    A = np.stack([0.5 * np.eye(1), 0.9 * np.eye(1)])
    c = gridding_coupling(A, np.zeros((1, 1)), [0.1], np.eye(1), 0.12)
    rel = c.to_relation(np.array([0, 1, 1]))
    np.testing.assert_array_equal(rel.delta, c.delta[[0, 1, 1]][:, None])
    with pytest.raises(ModelError, match="pieces"):
        c.to_relation(np.array([0, 2]))


# --------------------------------------------------------------------------- bad input

I2, Z21 = np.eye(2), np.zeros((2, 1))
GOOD = dict(A=0.5 * I2, B=Z21, residual=[0.1, 0.1], noise_cholesky=0.2 * I2, epsilon=0.3)


@pytest.mark.parametrize(
    "changes, exc, match, argument",
    [
        (dict(A=np.ones((2, 3))), ModelError, "A must be square", "A"),
        (dict(A=np.ones(2)), ModelError, "A must have shape", "A"),
        (dict(A=[[np.nan, 0], [0, 1]]), ModelError, "A must be finite", "A"),
        (dict(B=np.ones((3, 1))), ModelError, "dimensions of B", "B"),
        (dict(residual=[0.1, -0.1]), ModelError, "non-negative", "residual"),
        (dict(residual=[0.1, 0.1, 0.1]), ModelError, "dimensions of residual", "residual"),
        (dict(A=np.stack([I2, I2]), residual=np.ones((3, 2))), ModelError, "numbers of pieces", "A"),
        (dict(noise_cholesky=[[0.2, 0.1], [0.1, 0.2]]), ModelError, "lower-triangular",
         "noise_cholesky"),
        (dict(noise_cholesky=[[0.2, 0.0], [0.1, -0.2]]), ModelError, "positive diagonal",
         "noise_cholesky"),
        (dict(noise_cholesky=np.eye(3)), ModelError, "dimensions of noise_cholesky",
         "noise_cholesky"),
        (dict(epsilon=0.0), ModelError, "epsilon", "epsilon"),
        (dict(epsilon=-1.0), ModelError, "epsilon", "epsilon"),
        (dict(C=np.ones((1, 3))), ModelError, "dimensions of C", "C"),
        (dict(feedback=[0.1, 0.1]), ModelError, "dimensions of feedback", "feedback"),
        (dict(B=np.ones((2, 1)), feedback=[-0.1]), ModelError, "feedback bounds", "feedback"),
        (dict(lambdas=[0.5, 1.0]), ModelError, "lambdas", "lambdas"),
        (dict(solver="MOSEK"), ModelError, "solver", "solver"),
        (dict(epsilon=0.1), InfeasibleCouplingError, "feasible range", None),
    ],
)
def test_bad_input(changes, exc, match, argument):
    with pytest.raises(exc, match=match) as info:
        gridding_coupling(**{**GOOD, **changes})
    if argument is not None:
        assert info.value.argument == argument


@pytest.mark.parametrize("seed", range(4))
def test_sup_level_is_tight_upper_bound(seed):
    from subsim.coupling.gridding_program import sup_level

    rng = np.random.default_rng(seed)
    P, c = rng.normal(size=(3, 3)) * 0.5, rng.normal(size=3) * 0.3
    if seed == 3:  # hard case: Pᵀc orthogonal to the top singular direction of P
        P, c = np.diag([0.6, 0.2, 0.1]), np.array([0.0, 0.0, 0.3])
    u = rng.normal(size=(200_000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    sampled = np.max(np.sum((u @ P.T + c) ** 2, axis=1))
    bound = sup_level(P, c, mu0=0.0)
    assert sampled <= bound <= sampled * (1 + 1e-3)
