r"""The convex program of the gridding coupling, its line search over λ, and the numpy re-check.

For a fixed S-procedure multiplier λ the conditions of docs/method.md §5.2 are linear matrix
inequalities in ``Z = D⁻¹`` and the gains; :func:`solve_and_certify` line-searches λ, solves
with cvxpy (Clarabel, then SCS) and re-checks every candidate in numpy
(:func:`check_certificate`), so only a certified answer leaves this module.
:class:`GriddingProblem` holds the validated, stacked data of every piece.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from scipy.linalg import LinAlgError, cholesky, eigh, solve_triangular
from scipy.optimize import minimize_scalar

from .._validation import as_float_array
from ..errors import ModelError

__all__ = ["GriddingProblem", "validated_problem", "solve_and_certify", "check_certificate", "sup_level", "psd", "sym",
           "solve_program", "golden_section", "MARGIN", "Z_FLOORS", "DEFAULT_LAMBDAS", "LAMBDA_XTOL", "SOLVERS"]

#: Safety margin (relative to ε²) kept in every LMI so that the solver's tolerance lands
#: inside the exact feasible set and the numpy re-check passes.
MARGIN = 1e-6
#: Lower bounds tried in turn on Z = D⁻¹, relative to the squared largest normalised
#: residual vertex. They only bind along axes without residual, where the optimum would
#: shrink the relation to a line (D → ∞); a larger floor is tried when the first result
#: fails the re-check for that reason.
Z_FLOORS = (1e-8, 1e-5, 1e-3)
#: Coarse λ grid of the line search (refined by golden section around the best point).
DEFAULT_LAMBDAS = (0.01, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)
LAMBDA_XTOL = 1e-3
SOLVERS = ("CLARABEL", "SCS")


# --------------------------------------------------------------------------- inputs


@dataclass(frozen=True, eq=False)
class GriddingProblem:
    """The validated, stacked data of a gridding coupling: one linear piece per coupling region.

    Built by :func:`validated_problem`, which checks every shape and value.

    Attributes
    ----------
    A : ndarray of shape (p, n, n)
    B : ndarray of shape (p, n, m)
    residual : ndarray of shape (p, n)
        Half-widths of each piece's residual box.
    chol : ndarray of shape (k, n, n)
        The noise's distinct Cholesky factors.
    C : ndarray of shape (q, n)
        The output map.
    kmax : ndarray of shape (m,) or None
        Bounds on ``|K e|`` per input.
    center : ndarray of shape (p, n)
        Centre of each residual box (zero: symmetric).
    weights : ndarray of shape (q,)
        Output precision per axis relative to ε (all ones: a scalar ε).
    share_offsets : ndarray of shape (v, m, n) or None
        With a cancelling interface (docs/method.md §5.7) the input it uses is ``(K − O) e``
        for some O in a box of which these are the vertices; the feedback bounds hold
        for ``(K − O_v) e`` at every vertex. None: the input used is ``K e``.
    """

    A: np.ndarray
    B: np.ndarray
    residual: np.ndarray
    chol: np.ndarray
    C: np.ndarray
    kmax: np.ndarray | None
    center: np.ndarray
    weights: np.ndarray
    share_offsets: np.ndarray | None = None

    @property
    def n(self):
        return self.A.shape[1]

    @property
    def m(self):
        return self.B.shape[2]

    @property
    def p(self):
        return self.A.shape[0]

    def vertices(self, i: int) -> np.ndarray:
        """Residual-box vertices of piece i; for a box centred at 0 one of each ±β pair
        (the LMI is even in β), otherwise all 2ⁿ.

        Parameters
        ----------
        i : int
            The piece.
        """
        b, c = self.residual[i], self.center[i]
        first = [(1.0,)] if not np.any(c) else [(1.0, -1.0)]
        signs = np.array(list(itertools.product(*(first + [(1.0, -1.0)] * (self.n - 1)))))
        return np.unique(c + signs * b, axis=0)

    def eps_min(self) -> float:
        """Largest weighted output norm ``‖diag(w)⁻¹ C β‖`` of a residual vertex."""
        return float(max(np.max(np.linalg.norm(self.vertices(i) @ self.C.T / self.weights, axis=1))
                         for i in range(self.p)))


def _stacked(value, name: str, base_ndim: int, shape_hint: str):
    arr = as_float_array(value, name)
    if arr.ndim == base_ndim:
        return arr[None], None
    if arr.ndim == base_ndim + 1:
        return arr, arr.shape[0]
    raise ModelError(f"{name} must have shape {shape_hint}, but found shape {arr.shape}",
                     argument=name)


def validated_problem(A, B, residual, noise_cholesky, C, feedback, center=None, weights=None,
                      share_offsets=None) -> GriddingProblem:
    """The arguments of the gridding coupling, checked and brought to one shape per piece.

    Parameters
    ----------
    A : array_like of shape (n, n) or (p, n, n)
    B : array_like of shape (n, m) or (p, n, m)
    residual : array_like of shape (n,) or (p, n)
        Non-negative half-widths of each piece's residual box.
    noise_cholesky : array_like of shape (n, n) or (k, n, n)
        Lower-triangular Cholesky factors of the noise components' covariances.
    C : array_like of shape (q, n) or None
        Output map (None: y = x).
    feedback : array_like of shape (m,) or None
        Bounds on ``|K e|`` per input.
    center : array_like, optional
        Centre of each piece's residual box (default 0), broadcast to (p, n).
    weights : array_like of shape (q,), optional
        Per-output precisions relative to ε (default 1).
    share_offsets : array_like of shape (v, m, n), optional
        The vertices O_v of the feedback's offsets (:class:`GriddingProblem`); needs feedback.

    Returns
    -------
    GriddingProblem

    Raises
    ------
    ModelError
        Naming the first argument with a wrong shape or value.
    """
    A, B, res, n, p = _checked_pieces(A, B, residual)
    L = _checked_cholesky(noise_cholesky, n)
    C = _checked_output_map(C, n)
    m = B.shape[2]
    kmax = None
    if feedback is not None and m > 0:
        kmax = as_float_array(feedback, "feedback", shape=(m,))
        if np.any(kmax < 0):
            raise ModelError("feedback bounds must be non-negative", argument="feedback")
    if center is None:
        center = np.zeros((p, n))
    else:
        center = np.array(np.broadcast_to(as_float_array(center, "center"), (p, n)))
    q = C.shape[0]
    w = np.ones(q) if weights is None else as_float_array(weights, "epsilon", shape=(q,))
    if np.any(w <= 0):
        raise ModelError("every output precision must be positive", argument="epsilon")
    offsets = None
    if share_offsets is not None:
        if kmax is None:
            raise ModelError("share_offsets bound the input an interface uses: they need feedback bounds",
                             argument="share_offsets")
        offsets = np.array(as_float_array(share_offsets, "share_offsets", shape=(None, m, n)))
        if offsets.shape[0] == 0:
            raise ModelError("share_offsets needs at least one vertex", argument="share_offsets")
    return GriddingProblem(A=np.array(A), B=np.array(B), residual=np.array(res), chol=L,
                           C=np.array(C), kmax=kmax, center=center, weights=np.array(w), share_offsets=offsets)


def _checked_pieces(A, B, residual):
    """``(A, B, residual, n, p)``: the pieces' matrices and residuals, each broadcast to p pieces."""
    A, pA = _stacked(A, "A", 2, "(n, n) or (p, n, n)")
    n = A.shape[-1]
    if A.shape[-2] != n or n == 0:
        raise ModelError(f"A must be square, (n, n) or (p, n, n), but found shape "
                         f"{A.shape if pA else A.shape[1:]}", argument="A")
    B, pB = _stacked(B, "B", 2, "(n, m) or (p, n, m)")
    if B.shape[1] != n:
        raise ModelError(f"Incompatible dimensions of B; expected ({n}, any) but found "
                         f"{B.shape if pB else B.shape[1:]}", argument="B")
    res, pR = _stacked(residual, "residual", 1, "(n,) or (p, n)")
    if res.shape[1] != n:
        raise ModelError(f"Incompatible dimensions of residual; expected ({n},) but found "
                         f"{res.shape if pR else res.shape[1:]}", argument="residual")
    if np.any(res < 0):
        raise ModelError("residual half-widths must be non-negative", argument="residual")
    counts = {name: c for name, c in (("A", pA), ("B", pB), ("residual", pR)) if c is not None}
    if len(set(counts.values())) > 1:
        raise ModelError(f"the numbers of pieces differ: {counts}", argument="A")
    p = next(iter(counts.values()), 1)
    if p == 0:
        raise ModelError("at least one piece is needed", argument="A")
    A, B, res = (np.broadcast_to(x, (p,) + x.shape[1:]) for x in (A, B, res))
    return A, B, res, n, p


def _checked_cholesky(noise_cholesky, n: int) -> np.ndarray:
    """The distinct lower-triangular noise factors, (k, n, n); a covariance passed by mistake is refused."""
    L, _ = _stacked(noise_cholesky, "noise_cholesky", 2, "(n, n) or (k, n, n)")
    if L.shape[1:] != (n, n) or L.shape[0] == 0:
        raise ModelError(f"Incompatible dimensions of noise_cholesky; expected ({n}, {n}) or "
                         f"(k, {n}, {n}) but found {L.shape}", argument="noise_cholesky")
    scale = np.max(np.abs(L), axis=(1, 2), keepdims=True)
    if np.any(np.abs(np.triu(L, 1)) > 1e-12 * scale):
        raise ModelError("noise_cholesky must hold lower-triangular Cholesky factors "
                         "(pass numpy.linalg.cholesky(covariance), not the covariance)",
                         argument="noise_cholesky")
    if np.any(np.diagonal(L, axis1=1, axis2=2) <= 0):
        raise ModelError("noise_cholesky factors must have a positive diagonal",
                         argument="noise_cholesky")
    return np.unique(np.tril(L), axis=0)


def _checked_output_map(C, n: int) -> np.ndarray:
    """The output map, (q, n) with q ≥ 1; the identity for None."""
    if C is None:
        return np.eye(n)
    C = as_float_array(C, "C", ndim=2)
    C = as_float_array(C, "C", shape=(None, n))
    if C.shape[0] == 0:
        raise ModelError("C must have at least one row", argument="C")
    return C


# --------------------------------------------------------------------------- the program


class _Program:
    """The LMI program of docs/method.md §5.2 for fixed ε, with λ a cvxpy parameter.

    Written in the error coordinates scaled by 1/ε (so that the constant corner of each
    LMI is O(1)); each block is a congruence transform of the one in docs/method.md §5.2.
    """

    def __init__(self, prob: GriddingProblem, epsilon: float, solver: str, floor: float):
        self.prob, self.epsilon, self.solver = prob, epsilon, solver
        n, m, p = prob.n, prob.m, prob.p
        self.W = [epsilon * solve_triangular(Lk, np.eye(n), lower=True) for Lk in prob.chol]
        self.betas = [prob.vertices(i) / epsilon for i in range(p)]
        top = max(float(np.max(np.sum(b**2, axis=1))) for b in self.betas)
        if top == 0:  # no residual at all: the output constraint sets the scale
            top = 1.0 / max(float(np.linalg.norm(prob.C, 2)) ** 2, 1e-300)
        self.floor = floor * top

        self.lam = cp.Parameter(nonneg=True, value=0.5)
        self.Z = cp.Variable((n, n), symmetric=True)
        self.Lf = [cp.Variable((n, n)) for _ in range(p)]
        self.Q = cp.Variable((m, n)) if prob.kmax is not None else None
        self.s = cp.Variable(p, nonneg=True)
        t = cp.Variable()
        Z = self.Z
        cons = [Z >> self.floor * np.eye(n), self.s <= t]
        cons.append(psd([[Z, Z @ prob.C.T], [prob.C @ Z, (1 - MARGIN) * np.diag(prob.weights**2)]]))
        if self.Q is not None:
            offsets = np.zeros((1, m, n)) if prob.share_offsets is None else prob.share_offsets
            for O, (j, k) in itertools.product(offsets, enumerate(prob.kmax)):
                # (K − O) e with Q = K Z: the row (Q − O Z)_j, linear in the variables
                row = self.Q[j : j + 1, :] - O[j : j + 1, :] @ Z
                if k == 0:
                    cons.append(row == 0)
                else:
                    cons.append(psd([[Z, epsilon * row.T],
                                      [epsilon * row, np.array([[(1 - MARGIN) * k**2]])]]))
        for i in range(p):
            cons += self._piece_constraints(i, Z, self.Lf[i], self.Q, self.s[i], self.lam)
        self.problem = cp.Problem(cp.Minimize(t), cons)

    def _piece_constraints(self, i, Z, Lf, Q, s, lam):
        prob, n = self.prob, self.prob.n
        cons = [psd([[Z, (W @ Lf).T], [W @ Lf, s * np.eye(n)]]) for W in self.W]
        M = prob.A[i] @ Z - Lf
        if Q is not None:
            M = M + prob.B[i] @ Q
        corner = cp.reshape(1 - lam - MARGIN, (1, 1), order="C")
        for beta in self.betas[i]:
            col = beta.reshape(n, 1)
            cons.append(psd([[lam * Z, np.zeros((n, 1)), M.T],
                              [np.zeros((1, n)), corner, col.T],
                              [M, col, Z]]))
        return cons

    def solve(self, lam: float):
        """Minimal max_i r_i² at this λ and the solution, or (inf, None) (a solver failure
        at one λ counts as infeasible there)."""
        self.lam.value = lam
        if not solve_program(self.problem, self.solver):
            return np.inf, None
        sol = {"Z": self.Z.value, "Lf": np.array([v.value for v in self.Lf]),
               "Q": None if self.Q is None else self.Q.value, "s": self.s.value}
        return float(self.problem.value), sol

    def tighten_pieces(self, lam: float, sol: dict) -> dict:
        """Second stage for p > 1: with Z and Q fixed, minimise every r_i (they decouple)."""
        prob = self.prob
        Z = sym(sol["Z"])
        Lf = [cp.Variable((prob.n, prob.n)) for _ in range(prob.p)]
        s = cp.Variable(prob.p, nonneg=True)
        cons = []
        for i in range(prob.p):
            cons += self._piece_constraints(i, Z, Lf[i], sol["Q"], s[i], lam)
        problem = cp.Problem(cp.Minimize(cp.sum(s)), cons)
        if not solve_program(problem, self.solver):
            return sol
        return {**sol, "Lf": np.array([v.value for v in Lf]), "s": s.value}


def psd(blocks):
    """The constraint that the block matrix ``blocks`` (symmetrised) is positive semidefinite.

    Parameters
    ----------
    blocks : list of list of cvxpy expressions
    """
    S = cp.bmat(blocks)
    return (S + S.T) / 2 >> 0


def sym(X):
    """The symmetric part of ``X``.

    Parameters
    ----------
    X : array_like of shape (n, n)
    """
    X = np.asarray(X, dtype=float)
    return (X + X.T) / 2


def solve_program(problem: cp.Problem, solver: str) -> bool:
    """Solve with one conic solver; True if it returned a (possibly inaccurate) solution.

    Parameters
    ----------
    problem : cvxpy.Problem
    solver : str
    """
    opts = {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iters": 20_000} if solver == "SCS" else {}
    try:
        with warnings.catch_warnings():  # inaccurate answers are re-checked by check_certificate
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=solver, **opts)
    except (cp.SolverError, ArithmeticError, ValueError):
        return False
    return problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and problem.value is not None


def _line_search(program: _Program, lambdas):
    """Coarse grid over λ, then golden section on the bracket of the best grid point."""
    cache = {}

    def f(lam):
        if lam not in cache:
            cache[lam] = program.solve(lam)
        return cache[lam][0]

    grid = sorted(set(lambdas))
    values = [f(lam) for lam in grid]
    if len(grid) > 1:
        if not np.any(np.isfinite(values)):
            # near eps_min only very small λ (or, for slow dynamics, λ near 1) is feasible
            extra = [grid[0] * 10.0**-k for k in (1, 2, 3)] + [1 - (1 - grid[-1]) * 0.1]
            for lam in extra:
                f(lam)
            grid = sorted(cache)
            values = [cache[lam][0] for lam in grid]
        j = int(np.argmin(values))
        if np.isfinite(values[j]):
            lo = grid[j - 1] if j > 0 else 0.0
            hi = grid[j + 1] if j + 1 < len(grid) else 1.0
            golden_section(f, lo, hi)
    ranked = sorted((v, lam) for lam, (v, _) in cache.items() if np.isfinite(v))
    return [(lam, cache[lam][1]) for _, lam in ranked], len(cache)


def golden_section(f, lo, hi, xtol=LAMBDA_XTOL, max_evals=30):
    """Golden-section search for the minimum of ``f`` on ``[lo, hi]``.

    Parameters
    ----------
    f : callable
    lo, hi : float
    xtol : float
        Width of the bracket at which to stop.
    max_evals : int
    """
    g = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    fc, fd = f(c), f(d)
    for _ in range(max_evals):
        if hi - lo < xtol:
            break
        if fc <= fd:
            hi, d, fd = d, c, fc
            c = hi - g * (hi - lo)
            fc = f(c)
        else:
            lo, c, fc = c, d, fd
            d = lo + g * (hi - lo)
            fd = f(d)


# --------------------------------------------------------------------------- certificate


def sup_level(P: np.ndarray, c: np.ndarray, mu0: float) -> float:
    """Upper bound (tight up to rounding) on max over ‖u‖ ≤ 1 of ‖P u + c‖².

    Lossless S-procedure: for every μ > λ_max(PᵀP) the bound is
    ``μ + ‖c‖² + cᵀP (μI − PᵀP)⁻¹ Pᵀc``; it is convex in μ with its minimum in
    ``(λ_max, λ_max + ‖Pᵀc‖]``. The solver's λ (μ0) is tried first.

    Parameters
    ----------
    P : ndarray of shape (n, n)
    c : ndarray of shape (n,)
    mu0 : float
        A first guess of the minimising μ.
    """
    w, V = eigh(P.T @ P)
    g2 = (V.T @ (P.T @ c)) ** 2
    top, cc = float(w[-1]), float(c @ c)
    if not np.any(g2 > 0):
        return top + cc

    def bound(mu):
        return mu + cc + float(np.sum(g2 / (mu - w)))

    best = bound(mu0) if mu0 > top else np.inf
    width = float(np.sqrt(np.sum(g2)))
    res = minimize_scalar(bound, bounds=(top + 1e-14 * max(top, 1.0), top + width * (1 + 1e-9)),
                          method="bounded", options={"xatol": 1e-12 * max(width, 1e-300)})
    if res.x > top:
        best = min(best, bound(float(res.x)))
    return best


def _certify(prob: GriddingProblem, epsilon: float, lam: float, sol: dict):
    """Recover (D, F, K) from the solver's (Z, Lf, Q) and check every property in numpy.

    Returns ``(certificate, None)`` or ``(None, reason)``.
    """
    n = prob.n
    Z = sym(sol["Z"])
    try:
        Lz = cholesky(Z, lower=True)
        Zi = solve_triangular(Lz, np.eye(n), lower=True)
        D = sym(Zi.T @ Zi)
    except (LinAlgError, ValueError):
        return None, "the relation metric D = Z⁻¹ is not numerically positive definite"
    F = np.einsum("pij,jk->pik", np.asarray(sol["Lf"], dtype=float), D)
    K = np.zeros((prob.m, n)) if sol["Q"] is None else np.asarray(sol["Q"]) @ D
    if prob.kmax is not None:
        K[prob.kmax == 0] = 0.0
    return check_certificate(prob, epsilon, lam, D, F, K)


def check_certificate(prob: GriddingProblem, epsilon: float, lam: float, D, F, K):
    """Check in numpy that (D, F, K) is a gridding coupling for every piece of ``prob``.

    Returns ``(certificate, None)`` or ``(None, reason)``; the certificate holds the
    exact r per piece and the levels of every condition (each ≤ 1), with the
    invariance level per piece in ``"invariance_levels"``.

    Parameters
    ----------
    prob : GriddingProblem
    epsilon : float
    lam : float
        The S-procedure multiplier.
    D : ndarray of shape (n, n)
        The relation metric.
    F : ndarray of shape (p, n, n)
        The noise shift per piece.
    K : ndarray of shape (m, n)
        The interface gain.
    """
    n = prob.n
    try:
        R = cholesky(D, lower=True)  # D = R Rᵀ, u = Rᵀ e / ε
    except (LinAlgError, ValueError):
        return None, "the relation metric D is not numerically positive definite"
    Rit = solve_triangular(R, np.eye(n), lower=True).T  # R⁻ᵀ: e = ε R⁻ᵀ u
    output = float(np.linalg.norm((prob.C / prob.weights[:, None]) @ Rit, 2) ** 2)
    feedback = 0.0
    if prob.kmax is not None:
        offsets = np.zeros((1,) + K.shape) if prob.share_offsets is None else prob.share_offsets
        sup = np.max([epsilon * np.linalg.norm((K - O) @ Rit, axis=1) for O in offsets], axis=0)
        pos = prob.kmax > 0
        feedback = float(np.max(sup[pos] / prob.kmax[pos], initial=0.0))
        if np.any(sup[~pos] > 0):
            feedback = np.inf
    Linv = [solve_triangular(Lk, np.eye(n), lower=True) for Lk in prob.chol]
    r = np.array([max(epsilon * np.linalg.norm(Li @ F[i] @ Rit, 2) for Li in Linv)
                  for i in range(prob.p)])
    levels_per_piece = np.zeros(prob.p)
    for i in range(prob.p):
        Mt = prob.A[i] + prob.B[i] @ K - F[i]
        P = R.T @ Mt @ Rit
        for beta in prob.vertices(i):
            levels_per_piece[i] = max(levels_per_piece[i], sup_level(P, R.T @ beta / epsilon, lam))
    invariance = float(np.max(levels_per_piece, initial=0.0))
    levels = {"invariance_level": invariance, "output_level": output, "feedback_level": feedback}
    failed = [name for name, v in levels.items() if not v <= 1.0]
    if failed:
        return None, ", ".join(f"{k} = {levels[k]:.12g} > 1" for k in failed)
    return {"D": D, "F": F, "K": K, "r": r, "invariance_levels": levels_per_piece, **levels}, None


def solve_and_certify(prob: GriddingProblem, epsilon: float, solver: str, floor: float, lambdas):
    """One line search and re-check: (certificate, λ, solution, number of solves, reason).

    The solution is None only when the solver solved nothing; the certificate is None
    when no candidate passed the re-check.

    Parameters
    ----------
    prob : GriddingProblem
    epsilon : float
    solver : str
        The conic solver.
    floor : float
        Lower bound on Z = D⁻¹ relative to the squared largest residual vertex (one of
        :data:`Z_FLOORS`).
    lambdas : sequence of float
        The coarse grid of the S-procedure multiplier λ.
    """
    program = _Program(prob, epsilon, solver, floor)
    candidates, count = _line_search(program, lambdas)
    if not candidates:
        return None, None, None, count, f"no solution at any of {count} values of lambda"
    first, best = None, candidates[0]
    for lam, sol in candidates[:3]:
        if prob.p > 1:
            sol = program.tighten_pieces(lam, sol)
            count += 1
        cert, reason = _certify(prob, epsilon, lam, sol)
        if cert is not None:
            return cert, lam, sol, count, None
        first = first or f"lambda = {lam:.4g} failed the numerical re-check ({reason})"
    return None, best[0], best[1], count, first
