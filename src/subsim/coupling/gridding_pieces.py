"""Per-piece certificates under a fixed metric: many coupling regions for the price of a few solves.

With the relation metric D, ε and the gain K of a :class:`~subsim.coupling.gridding.GriddingCoupling`
fixed, each piece of a piecewise-linear model needs only its own noise shift F_i and the
numpy re-check (docs/method.md §5.2): :func:`certify_pieces`.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
from scipy.linalg import solve_triangular

from .gridding import GriddingCoupling
from .gridding_program import (MARGIN, GriddingProblem, check_certificate, golden_section, psd, solve_program, sym,
                               validated_problem)

__all__ = ["certify_pieces"]

# --------------------------------------------------------------------------- fixed metric


class FixedMetric:
    """With D and K fixed, the smallest shift r of one piece (docs/method.md §5.4).

    The piece's dynamics and residual vertices are cvxpy parameters, so one compiled
    program serves every (region, input) piece.
    """

    def __init__(self, D: np.ndarray, K: np.ndarray, epsilon: float, chol: np.ndarray, solver: str):
        n, m = D.shape[0], K.shape[0]
        Z = sym(np.linalg.inv(D))
        self.n, self.solver = n, solver
        self.A = cp.Parameter((n, n))
        self.BQ = cp.Parameter((n, n))
        self.V = cp.Parameter((n, 2**n))
        self.lam = cp.Parameter(nonneg=True)
        self.Lf = cp.Variable((n, n))
        self.s = cp.Variable(nonneg=True)
        self.Z, self.Q = Z, K @ Z if m else np.zeros((0, n))
        W = [epsilon * solve_triangular(Lk, np.eye(n), lower=True) for Lk in chol]
        cons = [psd([[Z, (Wk @ self.Lf).T], [Wk @ self.Lf, self.s * np.eye(n)]]) for Wk in W]
        M = self.A @ Z + self.BQ - self.Lf
        corner = cp.reshape(1 - self.lam - MARGIN, (1, 1), order="C")
        for j in range(2**n):
            col = self.V[:, j : j + 1]
            cons.append(psd([[self.lam * Z, np.zeros((n, 1)), M.T], [np.zeros((1, n)), corner, col.T],
                              [M, col, Z]]))
        self.problem = cp.Problem(cp.Minimize(self.s), cons)

    def solve(self, A, B, vertices, epsilon, lam) -> np.ndarray | None:
        """The gain F of the piece, or None if the solver found none."""
        v = np.asarray(vertices, dtype=float) / epsilon
        full = np.zeros((2**self.n, self.n))
        full[: len(v)] = v
        full[len(v):] = v[-1]  # repeat a vertex: the constraint set is unchanged
        self.A.value = np.asarray(A, dtype=float)
        self.BQ.value = np.asarray(B, dtype=float) @ self.Q if self.Q.shape[0] else np.zeros((self.n, self.n))
        self.V.value = full.T
        self.lam.value = lam
        if not solve_program(self.problem, self.solver) or self.Lf.value is None:
            return None
        return np.asarray(self.Lf.value) @ np.linalg.inv(self.Z)


def certify_pieces(coupling: GriddingCoupling, A, B, residual, center, noise_cholesky, *, C=None,
                   fallback=None, tighten: bool = True, solver: str = "CLARABEL") -> tuple[np.ndarray, np.ndarray]:
    r"""Certified shifts for new pieces with the metric D and the feedback K of ``coupling`` fixed.

    Parameters
    ----------
    coupling : GriddingCoupling
        Supplies ε (and the per-axis precisions), D, K and λ.
    A, B : array_like of shape (p, n, n) and (p, n, m)
        Error dynamics and input matrix per piece.
    residual, center : array_like of shape (p, n)
        The residual box ``center ± residual`` of each piece.
    noise_cholesky : array_like of shape (k, n, n)
        Cholesky factors of the noise components.
    C : array_like of shape (q, n), optional
        Output matrix (default identity).
    fallback : array_like of shape (p, n, n), optional
        A gain F per piece to check first (e.g. the design gain of the piece's region,
        certified for a box that contains this one).
    tighten : bool, default True
        Search a smaller r per piece; False only re-checks ``fallback`` (a cheap,
        still certified, upper bound on r).
    solver : str

    Returns
    -------
    r : ndarray of shape (p,)
        The certified bound on the whitened shift ``max_k ‖L_k⁻¹ F e‖`` over R per piece;
        ``inf`` where neither gain passes the numpy re-check.
    F : ndarray of shape (p, n, n)

    Notes
    -----
    docs/method.md §5.4: D, ε and K stay those of one solve (the controller implements them);
    only F, which appears in the proof alone, is chosen per piece, by minimising r over
    the S-procedure multiplier λ (a few values and a short golden section; the fallback
    gain is kept when its δ is already below 1e-5). Pieces that are equal up to the sign
    of the residual box are solved once. Every returned r is re-checked in numpy exactly as in
    :func:`gridding_coupling` (invariance at every vertex of the piece's box, output and
    feedback levels).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    p, n = A.shape[0], A.shape[1]
    precision = coupling.info.get("output_precision")
    weights = None if precision is None else np.asarray(precision) / coupling.epsilon
    prob = validated_problem(A, B, residual, noise_cholesky, C, coupling.info.get("feedback"), center, weights)
    program = FixedMetric(coupling.D, coupling.K, coupling.epsilon, prob.chol, solver) if tighten else None
    r = np.full(p, np.inf)
    F = np.zeros((p, n, n))
    done = {}
    for i in range(p):
        piece = one_piece(prob, i)
        vertices = piece.vertices(0)
        # the conditions are even in β, so a box and its mirror image are the same piece
        canon = min(np.ascontiguousarray(v[np.lexsort(v.T[::-1])]).tobytes() for v in (vertices, -vertices))
        key = (A[i].tobytes(), B[i].tobytes(), None if fallback is None else np.asarray(fallback[i]).tobytes(),
               canon)
        if key in done:
            r[i], F[i] = r[done[key]], F[done[key]]
            continue
        done[key] = i

        def attempt(Fi):
            if Fi is None:
                return np.inf
            cert, _ = check_certificate(piece, coupling.epsilon, coupling.lam, coupling.D, Fi[None], coupling.K)
            if cert is not None and cert["r"][0] < r[i]:
                r[i], F[i] = cert["r"][0], Fi
            return np.inf if cert is None else cert["r"][0]

        if fallback is not None:
            attempt(np.asarray(fallback[i], dtype=float))
        if program is None or r[i] <= NEGLIGIBLE_R:
            continue
        cache = {}

        def f(lam):
            if lam not in cache:
                cache[lam] = attempt(program.solve(A[i], B[i], vertices, coupling.epsilon, lam))
            return cache[lam]

        grid = sorted({coupling.lam, *PIECE_LAMBDAS})
        values = [f(lam) for lam in grid]
        j = int(np.argmin(values))
        if np.isfinite(values[j]) and values[j] > NEGLIGIBLE_R:
            golden_section(f, grid[j - 1] if j > 0 else 0.0, grid[j + 1] if j + 1 < len(grid) else 1.0,
                    xtol=0.03, max_evals=4)
    return r, F


#: Below this whitened shift δ is under 1e-5 per step: no piece needs a smaller one.
NEGLIGIBLE_R = 2.5e-5
#: λ values tried per piece with the metric fixed (refined by a short golden section).
PIECE_LAMBDAS = (0.2, 0.5, 0.8)


def one_piece(prob: GriddingProblem, i: int) -> GriddingProblem:
    """The one-piece problem of piece i."""
    return GriddingProblem(A=prob.A[i : i + 1], B=prob.B[i : i + 1], residual=prob.residual[i : i + 1],
                    chol=prob.chol, C=prob.C, kmax=prob.kmax, center=prob.center[i : i + 1],
                    weights=prob.weights)
