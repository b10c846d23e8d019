r"""Gridding coupling: the (ε2, δ2) relation between a grid abstraction and a model.

The coupling compensator of van Huijgevoort & Haesaert (2020), as fixed in docs/method.md §5.2,
generalised to a stack of linear pieces so that one code path serves linear systems and
piecewise-linearised nonlinear ones. The error ``e = x − x̂`` between the model and its
grid abstraction evolves as

.. math:: e^+ = (A + BK - F)\, e + \beta, \qquad \beta \in [-b, b],

with the interface ``u = û + K e`` and the noise coupling ``ŵ = w + F e``. A convex
program (for a fixed S-procedure multiplier λ, line-searched) finds the relation
``R = {eᵀ D e ≤ ε²}`` and the gains; the answer is then re-checked in numpy and only a
certified result is returned.
"""

from __future__ import annotations

import itertools
import time
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
from scipy.linalg import LinAlgError, cholesky, eigh, solve_triangular
from scipy.optimize import minimize_scalar
from scipy.special import ndtr

from .._validation import as_float_array, check_positive
from ..errors import InfeasibleCouplingError, ModelError
from ..models.system import LinearSystem
from .certificate import Certification
from .relation import Relation, jsonable

__all__ = ["GriddingCoupling", "gridding_coupling", "feasible_epsilon_range"]

ADVICE = "increase epsilon, refine the grid, or increase the number of sub-cells"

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
_SOLVERS = ("CLARABEL", "SCS")


# --------------------------------------------------------------------------- result


@dataclass(frozen=True, eq=False)
class GriddingCoupling:
    r"""A certified gridding coupling (docs/method.md §5.2).

    Attributes
    ----------
    epsilon : float
        Precision ε of the relation.
    D : ndarray of shape (n, n)
        Relation metric, symmetric positive definite: ``R = {eᵀ D e ≤ ε²}``.
    F : ndarray of shape (p, n, n)
        Noise-coupling gain per piece, ``ŵ = w + F e`` (p = 1 for a linear system).
    K : ndarray of shape (m, n)
        Interface feedback, ``u = û + K e`` (zeros unless feedback was requested).
    r : ndarray of shape (p,)
        Certified bound, per piece, on the whitened noise shift ``‖L_k⁻¹ F e‖₂`` over R,
        worst noise component k.
    delta : ndarray of shape (p,)
        δ2 per piece, ``1 − 2Φ(−r/2)``.
    lam : float
        S-procedure multiplier λ ∈ (0, 1) of the solved program.
    info : dict
        Diagnostics: solver, number of solves, time, the solver's own r, and the
        certified levels of the invariance, output and feedback conditions (each ≤ 1).
    """

    epsilon: float
    D: np.ndarray
    F: np.ndarray
    K: np.ndarray
    r: np.ndarray
    delta: np.ndarray
    lam: float
    info: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        eps = check_positive(self.epsilon, "epsilon")
        D = as_float_array(self.D, "D", ndim=2)
        n = D.shape[0]
        D = as_float_array(D, "D", shape=(n, n))
        F = as_float_array(self.F, "F", ndim=3)
        p = F.shape[0]
        F = as_float_array(F, "F", shape=(p, n, n))
        K = as_float_array(self.K, "K", ndim=2)
        K = as_float_array(K, "K", shape=(K.shape[0], n))
        r = as_float_array(self.r, "r", shape=(p,))
        delta = as_float_array(self.delta, "delta", shape=(p,))
        if np.any(r < 0):
            raise ModelError("r must be non-negative", argument="r")
        if np.any((delta < 0) | (delta > 1)):
            raise ModelError("delta must lie in [0, 1]", argument="delta")
        lam = float(self.lam)
        if not 0 < lam < 1:
            raise ModelError(f"lam must lie in (0, 1), got {self.lam!r}", argument="lam")
        object.__setattr__(self, "epsilon", eps)
        object.__setattr__(self, "lam", lam)
        for name, value in (("D", D), ("F", F), ("K", K), ("r", r), ("delta", delta)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "info", dict(self.info))

    @property
    def n(self) -> int:
        """State dimension."""
        return self.D.shape[0]

    @property
    def n_pieces(self) -> int:
        """Number of linear pieces p."""
        return self.F.shape[0]

    @property
    def delta_max(self) -> float:
        """Largest δ2 over the pieces (sound for every state)."""
        return float(np.max(self.delta))

    def to_relation(self, pieces=None, *, abstraction=None):
        """The relation this coupling certifies, as a :class:`~subsim.coupling.Relation`.

        Parameters
        ----------
        pieces : array_like of int of shape (N,), optional
            Piece index of each grid state. Without it δ is the scalar
            :attr:`delta_max`; with it δ has shape (N, 1) (broadcast over inputs).
        abstraction : GridAbstraction, optional
            The abstraction the coupling was solved for. The relation then carries its
            :class:`~subsim.coupling.Certification` (which the synthesis requires), after
            a check that the coupling's residual box covers the abstraction's
            ``(g/2)(1 + 1/s)`` and, for a linear system, that A and B are the system's.

        Raises
        ------
        ModelError
            If the coupling was solved for a smaller residual or other dynamics than the
            abstraction has.
        """
        if pieces is None:
            delta = self.delta_max
        else:
            idx = np.asarray(pieces)
            if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
                raise ModelError("pieces must be a 1-D integer array", argument="pieces")
            if idx.size and (idx.min() < 0 or idx.max() >= self.n_pieces):
                raise ModelError(
                    f"pieces must lie in [0, {self.n_pieces}), got [{idx.min()}, {idx.max()}]",
                    argument="pieces",
                )
            delta = self.delta[idx][:, None]
        K = self.K if np.any(self.K) else None
        info = {"coupling": "gridding", "r": self.r.tolist(), "lam": self.lam}
        relation = Relation(self.epsilon, self.D, delta, K=K, info=info,
                            output_precision=self.info.get("output_precision"))
        if abstraction is None:
            return relation
        return self._certification(abstraction).with_gain(K, self.n).seal(relation)

    def _certification(self, abstraction) -> Certification:
        """The certification of a linear coupling for ``abstraction``, after checking that the
        coupling was solved for exactly its system: A, B, the noise and C as recorded at solve
        time, and a residual box that covers the abstraction's."""
        residual = self.info.get("residual")
        needed = abstraction.residual_halfwidths()
        if residual is None or np.any(np.min(np.atleast_2d(residual), axis=0) < needed * (1 - 1e-12)):
            raise ModelError(
                f"the coupling was solved for the residual half-widths {residual}, smaller than the "
                f"abstraction's {needed.tolist()} (other cells or sub-cells)", argument="abstraction")
        system = abstraction.system
        if not isinstance(system, LinearSystem) or self.info.get("A") is None or \
                self.info.get("coupling") == "nonlinear gridding":
            raise ModelError("to_relation certifies a linear coupling for the abstraction of a LinearSystem only; "
                             "for other models (nonlinear, uncertain) build the relation with subsim.relation_for, "
                             "which solves the coupling for the abstraction's own model", argument="abstraction")
        B_ext = system.B[:, list(abstraction.inputs.external)]
        chol = np.unique(system.noise.cholesky, axis=0)
        solved = {"dynamics (A, B)": (self.info["A"], system.A, self.info["B"], B_ext),
                  "noise": (None if self.info.get("noise_cholesky") is None else
                            np.unique(np.asarray(self.info["noise_cholesky"], dtype=float), axis=0), chol),
                  "output map C": (self.info.get("C"), system.output_matrix)}
        for what, pairs in solved.items():
            for recorded, actual in zip(pairs[::2], pairs[1::2]):
                if recorded is None or not np.array_equal(np.asarray(recorded, dtype=float), actual):
                    raise ModelError(f"the coupling was solved for another {what} than the abstraction's system",
                                     argument="abstraction")
        return Certification.of(system, abstraction.grid, abstraction.inputs.points, abstraction.subcells,
                                feedback=self.info.get("feedback"), external=abstraction.inputs.external)

    def to_dict(self) -> dict:
        """JSON-ready dictionary (lists of floats); inverse of :meth:`from_dict`."""
        return {
            "epsilon": self.epsilon,
            "D": self.D.tolist(),
            "F": self.F.tolist(),
            "K": self.K.tolist(),
            "r": self.r.tolist(),
            "delta": self.delta.tolist(),
            "lam": self.lam,
            "info": jsonable(self.info),
        }

    @classmethod
    def from_dict(cls, data) -> GriddingCoupling:
        """Rebuild a coupling from :meth:`to_dict` output (validated again).

        Parameters
        ----------
        data : mapping
            The output of :meth:`to_dict`.
        """
        try:
            K = np.array(data["K"], dtype=float)
            if K.size == 0:
                K = K.reshape(0, len(data["D"]))
            return cls(
                epsilon=data["epsilon"],
                D=data["D"],
                F=data["F"],
                K=K,
                r=data["r"],
                delta=data["delta"],
                lam=data["lam"],
                info=data.get("info", {}),
            )
        except KeyError as exc:
            raise ModelError(f"coupling dictionary lacks the key {exc}", argument="data") from exc

    def __repr__(self) -> str:
        r = np.array2string(self.r, precision=4, separator=", ")
        return (
            f"GriddingCoupling(n={self.n}, m={self.K.shape[0]}, pieces={self.n_pieces}, "
            f"epsilon={self.epsilon:.6g}, lam={self.lam:.4g}, r={r}, "
            f"delta_max={self.delta_max:.6g})"
        )


# --------------------------------------------------------------------------- inputs


@dataclass(frozen=True, eq=False)
class _Problem:
    """Validated, stacked problem data (internal)."""

    A: np.ndarray  # (p, n, n)
    B: np.ndarray  # (p, n, m)
    residual: np.ndarray  # (p, n)
    chol: np.ndarray  # (k, n, n), distinct factors
    C: np.ndarray  # (q, n)
    kmax: np.ndarray | None  # (m,)
    center: np.ndarray  # (p, n) centre of each residual box (zero: symmetric)
    weights: np.ndarray  # (q,) output precision per axis relative to ε (all ones: scalar ε)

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
        (the LMI is even in β), otherwise all 2ⁿ."""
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


def validated_problem(A, B, residual, noise_cholesky, C, feedback, center=None, weights=None) -> _Problem:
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

    Returns
    -------
    _Problem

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
    return _Problem(A=np.array(A), B=np.array(B), residual=np.array(res), chol=L,
                    C=np.array(C), kmax=kmax, center=center, weights=np.array(w))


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

    def __init__(self, prob: _Problem, epsilon: float, solver: str, floor: float):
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
        cons.append(_psd([[Z, Z @ prob.C.T], [prob.C @ Z, (1 - MARGIN) * np.diag(prob.weights**2)]]))
        if self.Q is not None:
            for j, k in enumerate(prob.kmax):
                row = self.Q[j : j + 1, :]
                if k == 0:
                    cons.append(row == 0)
                else:
                    cons.append(_psd([[Z, epsilon * row.T],
                                      [epsilon * row, np.array([[(1 - MARGIN) * k**2]])]]))
        for i in range(p):
            cons += self._piece_constraints(i, Z, self.Lf[i], self.Q, self.s[i], self.lam)
        self.problem = cp.Problem(cp.Minimize(t), cons)

    def _piece_constraints(self, i, Z, Lf, Q, s, lam):
        prob, n = self.prob, self.prob.n
        cons = [_psd([[Z, (W @ Lf).T], [W @ Lf, s * np.eye(n)]]) for W in self.W]
        M = prob.A[i] @ Z - Lf
        if Q is not None:
            M = M + prob.B[i] @ Q
        corner = cp.reshape(1 - lam - MARGIN, (1, 1), order="C")
        for beta in self.betas[i]:
            col = beta.reshape(n, 1)
            cons.append(_psd([[lam * Z, np.zeros((n, 1)), M.T],
                              [np.zeros((1, n)), corner, col.T],
                              [M, col, Z]]))
        return cons

    def solve(self, lam: float):
        """Minimal max_i r_i² at this λ and the solution, or (inf, None) (a solver failure
        at one λ counts as infeasible there)."""
        self.lam.value = lam
        if not _solve(self.problem, self.solver):
            return np.inf, None
        sol = {"Z": self.Z.value, "Lf": np.array([v.value for v in self.Lf]),
               "Q": None if self.Q is None else self.Q.value, "s": self.s.value}
        return float(self.problem.value), sol

    def tighten_pieces(self, lam: float, sol: dict) -> dict:
        """Second stage for p > 1: with Z and Q fixed, minimise every r_i (they decouple)."""
        prob = self.prob
        Z = _sym(sol["Z"])
        Lf = [cp.Variable((prob.n, prob.n)) for _ in range(prob.p)]
        s = cp.Variable(prob.p, nonneg=True)
        cons = []
        for i in range(prob.p):
            cons += self._piece_constraints(i, Z, Lf[i], sol["Q"], s[i], lam)
        problem = cp.Problem(cp.Minimize(cp.sum(s)), cons)
        if not _solve(problem, self.solver):
            return sol
        return {**sol, "Lf": np.array([v.value for v in Lf]), "s": s.value}


def _psd(blocks):
    S = cp.bmat(blocks)
    return (S + S.T) / 2 >> 0


def _sym(X):
    X = np.asarray(X, dtype=float)
    return (X + X.T) / 2


def _solve(problem: cp.Problem, solver: str) -> bool:
    """Solve with one conic solver; True if it returned a (possibly inaccurate) solution."""
    opts = {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iters": 20_000} if solver == "SCS" else {}
    try:
        with warnings.catch_warnings():  # inaccurate answers are re-checked by _certify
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
            _golden(f, lo, hi)
    ranked = sorted((v, lam) for lam, (v, _) in cache.items() if np.isfinite(v))
    return [(lam, cache[lam][1]) for _, lam in ranked], len(cache)


def _golden(f, lo, hi, xtol=LAMBDA_XTOL, max_evals=30):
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


def _sup_level(P: np.ndarray, c: np.ndarray, mu0: float) -> float:
    """Upper bound (tight up to rounding) on max over ‖u‖ ≤ 1 of ‖P u + c‖².

    Lossless S-procedure: for every μ > λ_max(PᵀP) the bound is
    ``μ + ‖c‖² + cᵀP (μI − PᵀP)⁻¹ Pᵀc``; it is convex in μ with its minimum in
    ``(λ_max, λ_max + ‖Pᵀc‖]``. The solver's λ (μ0) is tried first.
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


def _certify(prob: _Problem, epsilon: float, lam: float, sol: dict):
    """Recover (D, F, K) from the solver's (Z, Lf, Q) and check every property in numpy.

    Returns ``(certificate, None)`` or ``(None, reason)``.
    """
    n = prob.n
    Z = _sym(sol["Z"])
    try:
        Lz = cholesky(Z, lower=True)
        Zi = solve_triangular(Lz, np.eye(n), lower=True)
        D = _sym(Zi.T @ Zi)
    except (LinAlgError, ValueError):
        return None, "the relation metric D = Z⁻¹ is not numerically positive definite"
    F = np.einsum("pij,jk->pik", np.asarray(sol["Lf"], dtype=float), D)
    K = np.zeros((prob.m, n)) if sol["Q"] is None else np.asarray(sol["Q"]) @ D
    if prob.kmax is not None:
        K[prob.kmax == 0] = 0.0
    return check_certificate(prob, epsilon, lam, D, F, K)


def check_certificate(prob: _Problem, epsilon: float, lam: float, D, F, K):
    """Check in numpy that (D, F, K) is a gridding coupling for every piece of ``prob``.

    Returns ``(certificate, None)`` or ``(None, reason)``; the certificate holds the
    exact r per piece and the levels of every condition (each ≤ 1), with the
    invariance level per piece in ``"invariance_levels"``.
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
        sup = epsilon * np.linalg.norm(K @ Rit, axis=1)
        pos = prob.kmax > 0
        feedback = float(np.max(sup[pos] / prob.kmax[pos], initial=0.0))
    Linv = [solve_triangular(Lk, np.eye(n), lower=True) for Lk in prob.chol]
    r = np.array([max(epsilon * np.linalg.norm(Li @ F[i] @ Rit, 2) for Li in Linv)
                  for i in range(prob.p)])
    levels_per_piece = np.zeros(prob.p)
    for i in range(prob.p):
        Mt = prob.A[i] + prob.B[i] @ K - F[i]
        P = R.T @ Mt @ Rit
        for beta in prob.vertices(i):
            levels_per_piece[i] = max(levels_per_piece[i], _sup_level(P, R.T @ beta / epsilon, lam))
    invariance = float(np.max(levels_per_piece, initial=0.0))
    levels = {"invariance_level": invariance, "output_level": output, "feedback_level": feedback}
    failed = [name for name, v in levels.items() if not v <= 1.0]
    if failed:
        return None, ", ".join(f"{k} = {levels[k]:.12g} > 1" for k in failed)
    return {"D": D, "F": F, "K": K, "r": r, "invariance_levels": levels_per_piece, **levels}, None


def _attempt(prob: _Problem, epsilon: float, solver: str, floor: float, lambdas):
    """One line search and re-check: (certificate, λ, solution, number of solves, reason).

    The solution is None only when the solver solved nothing; the certificate is None
    when no candidate passed the re-check.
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


# --------------------------------------------------------------------------- public API


def split_precision(epsilon):
    """``(radius, weights, per-axis list or None)`` from a scalar or per-axis ε (docs/method.md §5.6)."""
    eps = np.asarray(epsilon, dtype=float) if not isinstance(epsilon, (int, float)) else None
    if eps is None or eps.ndim == 0:
        return check_positive(epsilon, "epsilon"), None, None
    eps = as_float_array(eps, "epsilon", ndim=1)
    if eps.size == 0 or np.any(eps <= 0):
        raise ModelError(f"every output precision must be positive, got {eps.tolist()}", argument="epsilon")
    radius = float(np.max(eps))
    return radius, eps / radius, eps.tolist()



def feasible_epsilon_range(A, B, residual, noise_cholesky, *, C=None, feedback=None):
    r"""The precisions ε for which the gridding-coupling LMIs are feasible.

    Parameters
    ----------
    A, B, residual, noise_cholesky, C, feedback
        As for :func:`gridding_coupling`.

    Returns
    -------
    (eps_min, eps_max) : tuple of float
        The LMIs are feasible exactly for ``eps_min < ε < eps_max`` (``ε = eps_min``
        is the limit of feasible ε; it is reached only when the residual is zero).
        ``eps_max`` is always ``inf``.

    Notes
    -----
    The range is computed in closed form, not by bisection: with r free,

    .. math:: \varepsilon_{\min} = \max_{i,\,l} \lVert C \beta_{i,l} \rVert_2 ,

    the largest output-norm of a residual-box vertex over the pieces. Necessity: at
    e = 0 invariance forces ``β_lᵀ D β_l ≤ (1−λ) ε² < ε²`` and the output LMI is
    ``D ⪰ CᵀC``. Sufficiency: take ``F_i = A_i + B_i K`` (so ``A + BK − F = 0``),
    ``D = CᵀC + ηI`` with η small and λ small. The gain F is a full n×n matrix acting on
    full-rank noise, so the dynamics never limit feasibility; they only change r.
    Feasibility is monotone in ε (the LMIs in D only contain ε² in the constant
    corner), hence ``eps_max = inf``; a large ε costs a large r, not infeasibility.
    See docs/method.md §5.2 and van Huijgevoort & Haesaert (2020).

    Examples
    --------
    >>> lo, hi = feasible_epsilon_range(0.5 * np.eye(2), np.zeros((2, 1)), [0.3, 0.4], np.eye(2))
    >>> round(lo, 12), hi
    (0.5, inf)
    """
    prob = validated_problem(A, B, residual, noise_cholesky, C, feedback)
    return prob.eps_min(), float("inf")


def gridding_coupling(A, B, residual, noise_cholesky, epsilon, *, C=None, feedback=None,
                      lambdas=None, solver="CLARABEL", center=None) -> GriddingCoupling:
    r"""Synthesise and certify the gridding coupling of docs/method.md §5.2.

    For the error ``e = x − x̂``, interface ``u = û + K e`` and noise coupling
    ``ŵ = w + F_i e`` on piece i,

    .. math:: e^+ = (A_i + B_i K - F_i)\, e + \beta, \qquad |\beta| \le b_i ,

    find ``R = {eᵀ D e ≤ ε²}`` (one D for all pieces) that is invariant, whose outputs
    are ε-close (``‖C e‖ ≤ ε`` on R), and that minimises the largest whitened shift
    ``r_i = sup_R max_k ‖L_k⁻¹ F_i e‖₂``; then ``δ2_i = 1 − 2Φ(−r_i/2)``.

    Parameters
    ----------
    A : array_like of shape (n, n) or (p, n, n)
        Error dynamics per piece (for a nonlinear model, the Jacobian on each region).
    B : array_like of shape (n, m) or (p, n, m)
        Input matrix per piece.
    residual : array_like of shape (n,) or (p, n)
        Non-negative half-widths b of the residual box per piece (e.g. from
        :func:`residual_halfwidths`, plus linearisation remainders).
    noise_cholesky : array_like of shape (n, n) or (k, n, n)
        Lower-triangular Cholesky factors L_k of the noise components' covariances
        (identical factors are used once).
    epsilon : float or array_like of shape (q,)
        Precision ε > 0, or one precision ε_i > 0 per output axis (docs/method.md §5.6): the
        output condition is then ``‖diag(ε)⁻¹ C e‖₂ ≤ 1`` on R. The relation's radius
        is ``max ε_i`` and ``info["output_precision"]`` holds the ε_i.
    C : array_like of shape (q, n), optional
        Output matrix; default identity.
    feedback : array_like of shape (m,), optional
        Per-input bounds k_max: optimise K subject to ``|(K e)_j| ≤ k_max_j`` on R.
        Default: K = 0.
    lambdas : array_like of float in (0, 1), optional
        Coarse grid of the λ line search (refined by golden section around its best
        point to width 1e-3); one value fixes λ. Default: 13 points in [0.01, 0.99].
    solver : {"CLARABEL", "SCS"}
        Conic solver of the line search; if it solves the program at no λ at all,
        the whole search is repeated with the other one.
    center : array_like of shape (n,) or (p, n), optional
        Centre of each piece's residual box (default 0): the box is
        ``center ± residual`` and all 2ⁿ vertices enter the invariance condition
        (a parametric deviation carried in the residual, docs/method.md §5.4, is not symmetric).

    Returns
    -------
    GriddingCoupling

    Raises
    ------
    ModelError
        If an argument has the wrong shape or value (the error names it).
    InfeasibleCouplingError
        If ε is outside :func:`feasible_epsilon_range`, the solver finds no solution,
        or its solution fails the numpy re-check; it carries ``feasible_range``.

    Notes
    -----
    For fixed λ the program is (with ``Z = D⁻¹``, ``L_f,i = F_i Z``, ``Q = K Z``,
    ``M_i = A_i Z + B_i Q − L_f,i``, β over the vertices of the residual box)

    .. math::

        \min\ \max_i r_i^2 \quad\text{s.t.}\quad
        \begin{bmatrix} Z & ZC^\top \\ CZ & I \end{bmatrix} \succeq 0,\quad
        \begin{bmatrix} Z/\varepsilon^2 & (L_k^{-1}L_{f,i})^\top \\
                        L_k^{-1}L_{f,i} & r_i^2 I\end{bmatrix} \succeq 0,\quad
        \begin{bmatrix} \lambda Z & 0 & M_i^\top \\ 0 & (1-\lambda)\varepsilon^2 & \beta^\top\\
                        M_i & \beta & Z \end{bmatrix} \succeq 0,

    and, with feedback, ``[[Z/ε², Qᵀe_j], [e_jᵀQ, k_max_j²]] ⪰ 0``. It is solved in
    coordinates scaled by 1/ε, with a margin of 1e-6·ε² in every constant corner, a
    floor on Z for axes without residual, and only one vertex of each ±β pair (the
    LMI is even in β).

    *Pieces.* The objective is the worst piece, ``max_i r_i²``: one relation must serve
    every region, and δ of the worst region bounds the whole guarantee. For p > 1 a
    second program then fixes Z (and K) and minimises every ``r_i`` on its own, so
    that regions that are not the worst also get their smallest δ.

    *Certificate.* The returned (D, F, K) are re-checked in numpy, not taken from the
    solver: ``r_i = ε max_k ‖L_k⁻¹ F_i D^{-1/2}‖₂`` (the exact supremum over R), the
    output level ``λ_max(C D⁻¹ Cᵀ) ≤ 1``, the feedback levels, and for every vertex the
    exact supremum of ``(M̃e + β)ᵀD(M̃e + β)/ε²`` over R (lossless S-procedure, minimised
    over the multiplier) ``≤ 1``. A solution that fails is never returned: the next best
    λ values are tried, then larger floors on Z (:data:`Z_FLOORS`), and if none passes
    an :class:`InfeasibleCouplingError` is raised. The checks are exact up to
    floating-point rounding of small dense linear algebra (no tolerance is added).
    See docs/method.md §5.2 and van Huijgevoort & Haesaert (2020).

    Examples
    --------
    >>> c = gridding_coupling(0.5 * np.eye(2), np.zeros((2, 1)), [0.1, 0.1], 0.2 * np.eye(2), 0.3)
    >>> bool(np.isclose(c.r[0], max(0.0, (np.hypot(0.1, 0.1) - 0.5 * 0.3) / 0.2), atol=1e-4))
    True
    """
    epsilon, weights, precision = split_precision(epsilon)
    prob = validated_problem(A, B, residual, noise_cholesky, C, feedback, center, weights)
    if not isinstance(solver, str) or solver.upper() not in _SOLVERS:
        raise ModelError(f"solver must be one of {_SOLVERS}, got {solver!r}", argument="solver")
    solver = solver.upper()
    if lambdas is None:
        lambdas = DEFAULT_LAMBDAS
    lams = as_float_array(np.atleast_1d(lambdas), "lambdas", ndim=1)
    if lams.size == 0 or np.any((lams <= 0) | (lams >= 1)):
        raise ModelError("lambdas must be a non-empty list of values in (0, 1)", argument="lambdas")

    frange = (prob.eps_min(), float("inf"))
    if not epsilon > frange[0] and frange[0] > 0:
        raise InfeasibleCouplingError(
            f"no gridding coupling exists for epsilon = {epsilon:.6g}: the residual box has "
            f"a vertex with output norm {frange[0]:.6g} >= epsilon; {ADVICE}",
            epsilon=epsilon, feasible_range=frange)

    start = time.perf_counter()
    reasons, n_solves = [], 0
    for name in [solver] + [other for other in _SOLVERS if other != solver]:
        solved_any = False
        for floor in Z_FLOORS:
            cert, lam, sol, count, reason = _attempt(prob, epsilon, name, floor, lams.tolist())
            n_solves += count
            solved_any = solved_any or sol is not None
            if cert is not None:
                break
            reasons.append(f"{name} with Z floor {floor:g}: {reason}")
            if sol is None:  # a larger floor only shrinks the feasible set
                break
        if cert is not None or solved_any:  # fall back only if the solver solved nothing
            break
    if cert is None:
        raise InfeasibleCouplingError(
            f"no certified gridding coupling for epsilon = {epsilon:.6g} ("
            + "; ".join(reasons) + "; epsilon may be too close to its minimum for the "
            f"solver's accuracy); {ADVICE}", epsilon=epsilon, feasible_range=frange)
    solver = name

    r = cert["r"]
    info = {
        "solver": solver,
        "n_solves": n_solves,
        "solve_time_s": time.perf_counter() - start,
        "solver_r": np.sqrt(np.maximum(np.asarray(sol["s"], dtype=float), 0.0)).tolist(),
        "invariance_level": cert["invariance_level"],
        "output_level": cert["output_level"],
        "feedback_level": cert["feedback_level"],
        "residual": prob.residual.tolist(),
        "center": prob.center.tolist(),
        "feedback": None if prob.kmax is None else prob.kmax.tolist(),
        "output_precision": precision,
        # what the coupling was solved for, so that to_relation can refuse another system
        "noise_cholesky": prob.chol.tolist(),
        "C": prob.C.tolist(),
    }
    if prob.p == 1:
        info["A"], info["B"] = prob.A[0].tolist(), prob.B[0].tolist()
    return GriddingCoupling(epsilon=epsilon, D=cert["D"], F=cert["F"], K=cert["K"], r=r,
                            delta=1.0 - 2.0 * ndtr(-r / 2.0), lam=lam, info=info)


# --------------------------------------------------------------------------- fixed metric


class _FixedMetric:
    """With D and K fixed, the smallest shift r of one piece (docs/method.md §5.4).

    The piece's dynamics and residual vertices are cvxpy parameters, so one compiled
    program serves every (region, input) piece.
    """

    def __init__(self, D: np.ndarray, K: np.ndarray, epsilon: float, chol: np.ndarray, solver: str):
        n, m = D.shape[0], K.shape[0]
        Z = _sym(np.linalg.inv(D))
        self.n, self.solver = n, solver
        self.A = cp.Parameter((n, n))
        self.BQ = cp.Parameter((n, n))
        self.V = cp.Parameter((n, 2**n))
        self.lam = cp.Parameter(nonneg=True)
        self.Lf = cp.Variable((n, n))
        self.s = cp.Variable(nonneg=True)
        self.Z, self.Q = Z, K @ Z if m else np.zeros((0, n))
        W = [epsilon * solve_triangular(Lk, np.eye(n), lower=True) for Lk in chol]
        cons = [_psd([[Z, (Wk @ self.Lf).T], [Wk @ self.Lf, self.s * np.eye(n)]]) for Wk in W]
        M = self.A @ Z + self.BQ - self.Lf
        corner = cp.reshape(1 - self.lam - MARGIN, (1, 1), order="C")
        for j in range(2**n):
            col = self.V[:, j : j + 1]
            cons.append(_psd([[self.lam * Z, np.zeros((n, 1)), M.T], [np.zeros((1, n)), corner, col.T],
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
        if not _solve(self.problem, self.solver) or self.Lf.value is None:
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
    program = _FixedMetric(coupling.D, coupling.K, coupling.epsilon, prob.chol, solver) if tighten else None
    r = np.full(p, np.inf)
    F = np.zeros((p, n, n))
    done = {}
    for i in range(p):
        piece = _one_piece(prob, i)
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
            _golden(f, grid[j - 1] if j > 0 else 0.0, grid[j + 1] if j + 1 < len(grid) else 1.0,
                    xtol=0.03, max_evals=4)
    return r, F


#: Below this whitened shift δ is under 1e-5 per step: no piece needs a smaller one.
NEGLIGIBLE_R = 2.5e-5
#: λ values tried per piece with the metric fixed (refined by a short golden section).
PIECE_LAMBDAS = (0.2, 0.5, 0.8)


def _one_piece(prob: _Problem, i: int) -> _Problem:
    """The one-piece problem of piece i."""
    return _Problem(A=prob.A[i : i + 1], B=prob.B[i : i + 1], residual=prob.residual[i : i + 1],
                    chol=prob.chol, C=prob.C, kmax=prob.kmax, center=prob.center[i : i + 1],
                    weights=prob.weights)
