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

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtr

from .._validation import as_float_array, check_positive
from ..errors import InfeasibleCouplingError, ModelError
from ..models.system import LinearSystem
from .certificate import Certification
from .gridding_program import DEFAULT_LAMBDAS, SOLVERS, Z_FLOORS, solve_and_certify, validated_problem
from .relation import Relation, jsonable

__all__ = ["GriddingCoupling", "gridding_coupling", "feasible_epsilon_range"]

ADVICE = "increase epsilon, refine the grid, or increase the number of sub-cells"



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
            abstraction has, or with a cancelling interface (a relation without it would
            let the controller act without the correction its numbers assume).
        """
        if self.info.get("interface") == "cancelling":
            raise ModelError("this coupling was certified with a cancelling interface, which a relation built here "
                             "would not carry: build the relation with subsim.relation_for", argument="coupling")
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


def _solved_info(prob, solver: str, n_solves: int, seconds: float, cert: dict, sol: dict, precision) -> dict:
    """The diagnostics of a certified coupling, and what it was solved for (so that
    ``to_relation`` can refuse another system)."""
    info = {
        "solver": solver,
        "n_solves": n_solves,
        "solve_time_s": seconds,
        "solver_r": np.sqrt(np.maximum(np.asarray(sol["s"], dtype=float), 0.0)).tolist(),
        "invariance_level": cert["invariance_level"],
        "output_level": cert["output_level"],
        "feedback_level": cert["feedback_level"],
        "residual": prob.residual.tolist(),
        "center": prob.center.tolist(),
        "feedback": None if prob.kmax is None else prob.kmax.tolist(),
        "share_offsets": None if prob.share_offsets is None else prob.share_offsets.tolist(),
        "output_precision": precision,
        "noise_cholesky": prob.chol.tolist(),
        "C": prob.C.tolist(),
    }
    if prob.p == 1:
        info["A"], info["B"] = prob.A[0].tolist(), prob.B[0].tolist()
    return info


def gridding_coupling(A, B, residual, noise_cholesky, epsilon, *, C=None, feedback=None,
                      lambdas=None, solver="CLARABEL", center=None, share_offsets=None) -> GriddingCoupling:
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
    share_offsets : array_like of shape (v, m, n), optional
        With a cancelling interface (docs/method.md §5.7), the vertices O_v of the box that
        the interface's own use of the input, ``−O e``, comes from: the feedback bounds then
        hold for ``(K − O_v) e`` at every vertex (needs ``feedback``).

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
    prob = validated_problem(A, B, residual, noise_cholesky, C, feedback, center, weights, share_offsets)
    if not isinstance(solver, str) or solver.upper() not in SOLVERS:
        raise ModelError(f"solver must be one of {SOLVERS}, got {solver!r}", argument="solver")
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
    for name in [solver] + [other for other in SOLVERS if other != solver]:
        solved_any = False
        for floor in Z_FLOORS:
            cert, lam, sol, count, reason = solve_and_certify(prob, epsilon, name, floor, lams.tolist())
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

    info = _solved_info(prob, solver, n_solves, time.perf_counter() - start, cert, sol, precision)
    r = cert["r"]
    return GriddingCoupling(epsilon=epsilon, D=cert["D"], F=cert["F"], K=cert["K"], r=r,
                            delta=1.0 - 2.0 * ndtr(-r / 2.0), lam=lam, info=info)
