r"""Gridding coupling for nonlinear dynamics by rigorous piecewise linearisation (docs/method.md §5.2).

The grid box is split into regions; on each region the error dynamics between the
nominal model ``x⁺ = f(x, u; θ̂) + w`` and its grid abstraction are written as a linear
piece plus a bounded remainder,

.. math:: f(x, \hat u) - f(\hat x, \hat u) = A_i e + (\bar J - A_i)\, e,
          \qquad \bar J = \int_0^1 \partial_x f(\hat x + t e, \hat u)\,dt,

the remainder is enclosed with the interval Jacobian of
:class:`~subsim.models.SymbolicDynamics` and added to the residual box, and the stacked
pieces go to :func:`~subsim.coupling.gridding_coupling` (one common relation metric D,
δ2 per region).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from fractions import Fraction

import numpy as np

from .._validation import as_float_array, check_positive, check_positive_int
from ..abstraction.grid import Grid, residual_halfwidths
from ..errors import InfeasibleCouplingError, ModelError
from ..models.symbolic import SymbolicDynamics
from .gridding import ADVICE, GriddingCoupling, gridding_coupling

__all__ = ["nonlinear_gridding_coupling", "nonlinear_epsilon_min"]

#: Iterations of the fixed-point search for the smallest feasible ε.
EPS_MIN_ITERATIONS = 100


@dataclasses.dataclass(frozen=True)
class _Setup:
    """Validated arguments (internal)."""

    dynamics: SymbolicDynamics
    theta: dict
    grid: Grid
    base: np.ndarray  # (n,) residual half-widths of the abstraction
    u_lower: np.ndarray
    u_upper: np.ndarray
    regions: tuple
    piece_of_cell: np.ndarray  # (n_cells,)
    hull: np.ndarray  # (p, 2, n) hull of the cell centres of each region


def region_setup(dynamics, theta_nominal, grid, subcells, input_lower, input_upper, regions) -> _Setup:
    if not isinstance(dynamics, SymbolicDynamics):
        raise ModelError("dynamics must be a SymbolicDynamics (the remainder bound needs its "
                         "interval Jacobian)", argument="dynamics")
    if not isinstance(grid, Grid):
        raise ModelError("grid must be a Grid", argument="grid")
    n, m = dynamics.n, dynamics.m
    if grid.dim != n:
        raise ModelError(f"the grid has dimension {grid.dim} but the dynamics have {n} states",
                         argument="grid")
    theta = dynamics.parameter_values(theta_nominal)
    base = residual_halfwidths(grid.widths, check_positive_int(subcells, "subcells"))
    ul = as_float_array(input_lower, "input_lower", shape=(m,))
    uu = as_float_array(input_upper, "input_upper", shape=(m,))
    if np.any(ul > uu):
        d = int(np.argmax(ul > uu))
        raise ModelError(f"input_lower exceeds input_upper on axis {d}: {ul[d]} > {uu[d]}",
                         argument="input_lower")

    if regions is None:
        regions = (1,) * n
    regions = tuple(check_positive_int(k, "regions") for k in np.atleast_1d(regions).tolist())
    if len(regions) != n:
        raise ModelError(f"regions needs one count per state axis ({n}), got {len(regions)}",
                         argument="regions")
    over = [d for d in range(n) if regions[d] > grid.counts[d]]
    if over:
        d = over[0]
        raise ModelError(f"regions[{d}] = {regions[d]} exceeds the {grid.counts[d]} cells of the "
                         f"grid along axis {d}", argument="regions")

    # region index of every cell centre, per axis, then the flat (C-order) region index
    axis_idx, axis_hull = [], []
    for d in range(n):
        c = grid.axis_centers(d)
        width = grid.box.widths[d] / regions[d]
        idx = np.clip(np.floor((c - grid.box.lower[d]) / width).astype(np.int64), 0, regions[d] - 1)
        hull = []
        for j in range(regions[d]):
            members = c[idx == j]
            if members.size == 0:
                raise ModelError(f"region {j} along axis {d} contains no cell centre; use fewer "
                                 "regions", argument="regions")
            hull.append((members.min(), members.max()))
        axis_idx.append(idx)
        axis_hull.append(hull)
    mesh = np.meshgrid(*axis_idx, indexing="ij")
    piece_of_cell = np.ravel_multi_index(tuple(mi.ravel() for mi in mesh), regions).astype(np.int64)
    hulls = []
    for multi in np.ndindex(*regions):
        lo = [axis_hull[d][multi[d]][0] for d in range(n)]
        hi = [axis_hull[d][multi[d]][1] for d in range(n)]
        hulls.append((lo, hi))
    return _Setup(dynamics=dynamics, theta=theta, grid=grid, base=base, u_lower=ul, u_upper=uu,
                  regions=regions, piece_of_cell=piece_of_cell, hull=np.array(hulls, dtype=float))


def _round_up(q: Fraction) -> float:
    f = float(q)  # correctly rounded to nearest
    return float(np.nextafter(f, np.inf)) if Fraction(f) < q else f


def region_pieces(setup: _Setup, epsilon) -> dict:
    """Linear pieces and enlarged residuals for a given ε (Notes of the public function).

    ``epsilon`` may be one bound per axis on ``|e_d|`` (docs/method.md §5.6); the remainder of
    axis d is then ``Σ_j ε_j · spread_dj``.
    """
    dyn, n = setup.dynamics, setup.dynamics.n
    eps_axes = np.broadcast_to(np.asarray(epsilon, dtype=float), (n,))
    eps = [Fraction(float(e)) for e in eps_axes]
    out = {"A": [], "J_lower": [], "J_upper": [], "remainder": [], "residual": [], "box": []}
    for lo_c, hi_c in setup.hull:
        # region ⊕ ∏[−ε_d, ε_d], rounded outward so that it contains every x̂ + t e
        lo = np.nextafter(lo_c - eps_axes, -np.inf)
        hi = np.nextafter(hi_c + eps_axes, np.inf)
        J_lo, J_hi = dyn.jacobian_enclosure(lo, hi, setup.u_lower, setup.u_upper, setup.theta)
        if not (np.all(np.isfinite(J_lo)) and np.all(np.isfinite(J_hi))):
            raise ModelError(f"the Jacobian of the dynamics is unbounded on the region box "
                             f"[{lo.tolist()}, {hi.tolist()}]; restrict the state space or use "
                             "more regions", argument="dynamics")
        A = 0.5 * J_lo + 0.5 * J_hi
        rem, res = np.empty(n), np.empty(n)
        for d in range(n):
            extra = sum(eps[j] * max(abs(Fraction(J_lo[d, j]) - Fraction(A[d, j])),
                                     abs(Fraction(J_hi[d, j]) - Fraction(A[d, j]))) for j in range(n))
            rem[d] = _round_up(extra)
            res[d] = _round_up(Fraction(setup.base[d]) + extra)
        out["A"].append(A)
        out["J_lower"].append(J_lo)
        out["J_upper"].append(J_hi)
        out["remainder"].append(rem)
        out["residual"].append(res)
        out["box"].append((lo, hi))
    for key in ("A", "J_lower", "J_upper", "remainder", "residual"):
        out[key] = np.array(out[key])
    return out


def _residual_norm(residual: np.ndarray) -> float:
    """Largest residual-box vertex norm over the pieces (C = I)."""
    return float(np.max(np.linalg.norm(residual, axis=1)))


def _eps_min(setup: _Setup) -> float:
    """Smallest ε with ε = ‖β(ε)‖ (monotone fixed-point iteration from below).

    ``‖β(ε)‖`` is non-decreasing in ε (the enclosure of a larger box contains that of a
    smaller one), so the iterates increase towards the smallest fixed point; if they grow
    without bound, or the Jacobian becomes unbounded, every ε is infeasible (inf).
    """
    start = eps = _residual_norm(region_pieces(setup, 0.0)["residual"])
    for _ in range(EPS_MIN_ITERATIONS):
        try:
            nxt = _residual_norm(region_pieces(setup, eps)["residual"])
        except ModelError:  # unbounded Jacobian on the enlarged regions
            return float("inf")
        if nxt <= eps * (1 + 1e-12):
            return max(eps, nxt)
        if not np.isfinite(nxt) or nxt > 1e6 * max(start, 1e-300):
            return float("inf")
        eps = nxt
    return eps  # still a lower bound: the iterates increase towards the fixed point


def _eps_max(setup: _Setup, eps_min: float, infeasible: float) -> float | None:
    """Upper end of the feasible ε above ``eps_min``, given an infeasible ``infeasible > eps_min``.

    Feasibility is ``ε > ‖β(ε)‖``; the remainder grows faster than ε for large ε, so the
    feasible ε form an interval. A feasible point is looked for on a geometric scan, then
    the upper end is bisected (to 1e-3 relative). None if no feasible point is found.
    """
    def feasible(e):
        try:
            return e > _residual_norm(region_pieces(setup, e)["residual"])
        except ModelError:
            return False
    inside = None
    for e in np.geomspace(eps_min * (1 + 1e-9), infeasible, 12)[:-1]:
        if feasible(e):
            inside = e
        elif inside is not None:
            infeasible = e
            break
    if inside is None:
        return None
    lo, hi = inside, infeasible
    while hi - lo > 1e-3 * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if feasible(mid) else (lo, mid)
    return lo


def _feasible_range_text(setup: _Setup, eps_min: float, epsilon: float) -> str:
    if epsilon <= eps_min:
        return f"epsilon must exceed {eps_min:.6g} (more regions lower the remainder); {ADVICE}"
    top = _eps_max(setup, eps_min, epsilon)
    if top is None:
        return (f"epsilon must exceed {eps_min:.6g}, and no epsilon between that and {epsilon:.6g} was found "
                f"feasible (more regions lower the remainder); {ADVICE}")
    return (f"the feasible range is {eps_min:.6g} < epsilon <= {top:.6g} (the linearisation remainder grows "
            f"faster than epsilon above it; more regions widen the range)")


def nonlinear_epsilon_min(dynamics: SymbolicDynamics, theta_nominal: Mapping[str, float],
                          grid: Grid, subcells: int, input_lower, input_upper, *,
                          regions=None) -> float:
    r"""Lower limit of the precisions ε for :func:`nonlinear_gridding_coupling`.

    The enlarged residual depends on ε (the remainder is ``ε·ρ(ε)``, ρ from the Jacobian
    spread over region ⊕ ``[−ε, ε]ⁿ``), and the LMIs are feasible exactly when
    ``ε > ‖β(ε)‖₂`` (β the residual box's far vertex, worst region; see
    :func:`~subsim.coupling.feasible_epsilon_range`). The returned value is the
    smallest fixed point of ``ε = ‖β(ε)‖`` (``‖β(ε)‖`` is non-decreasing in ε), found
    by iterating from ``‖β(0)‖``: every ε at or below it is infeasible. Above it
    feasibility is checked at the requested ε by :func:`nonlinear_gridding_coupling`.

    Parameters
    ----------
    dynamics, theta_nominal, grid, subcells, input_lower, input_upper, regions
        As for :func:`nonlinear_gridding_coupling`.

    Returns
    -------
    float
        ``inf`` if the iteration diverges (the Jacobian varies too much per region).
    """
    setup = region_setup(dynamics, theta_nominal, grid, subcells, input_lower, input_upper, regions)
    return _eps_min(setup)


def nonlinear_gridding_coupling(dynamics: SymbolicDynamics, theta_nominal: Mapping[str, float],
                                grid: Grid, subcells: int, input_lower, input_upper, noise_cholesky,
                                epsilon: float, *, regions=None, C=None, feedback=None,
                                lambdas=None, solver: str = "CLARABEL",
                                ) -> tuple[GriddingCoupling, np.ndarray]:
    r"""Gridding coupling (ε2, δ2 per region) for nonlinear symbolic dynamics, docs/method.md §5.2.

    Parameters
    ----------
    dynamics : SymbolicDynamics
        ``f(x, u; θ)``; the coupling is for the nominal model ``f(·, ·; θ̂)``.
    theta_nominal : mapping of str to float
        Nominal parameters θ̂ (every declared parameter).
    grid : Grid
        The abstraction's grid; abstract states are its cell centres.
    subcells : int
        Sub-cell lattice points per cell per axis, s ≥ 1 (docs/method.md §4).
    input_lower, input_upper : array_like of shape (m,)
        Input box U (the abstract inputs lie in it).
    noise_cholesky : array_like of shape (n, n) or (k, n, n)
        Cholesky factors of the noise covariances, as for
        :func:`~subsim.coupling.gridding_coupling`.
    epsilon : float
        Precision ε > 0.
    regions : sequence of int of shape (n,), optional
        Number of equal regions per axis of the grid box (default one region). Each
        region is one linear piece; at most ``grid.counts[d]`` along axis d.
    C : array_like of shape (n, n), optional
        Output matrix; only the identity (``y = x``) is accepted, see Notes.
    feedback : array_like of shape (m,), optional
        Interface feedback bounds, as for :func:`~subsim.coupling.gridding_coupling`;
        requires ``f = g(x) + B u`` with constant B.
    lambdas, solver
        Passed to :func:`~subsim.coupling.gridding_coupling`.

    Returns
    -------
    coupling : GriddingCoupling
        One piece per region (regions in C order of their per-axis indices); δ2 per
        piece. ``coupling.info`` also holds ``regions``, the linearisations ``A``, the
        Jacobian bounds ``J_lower``/``J_upper`` per region, the ``remainder`` and the
        enlarged ``residual`` half-widths, ``residual_norm`` (``‖β(ε)‖₂``, worst region)
        and ``eps_min`` (:func:`nonlinear_epsilon_min`).
    piece_of_cell : ndarray of int of shape (grid.n_cells,)
        Region (piece) of each grid cell, from its centre; pass it to
        ``coupling.to_relation(pieces=piece_of_cell)``.

    Raises
    ------
    ModelError
        On invalid arguments (named), ``C`` not the identity, a Jacobian that cannot be
        enclosed on a region, or feedback with inputs that do not enter with a constant
        gain.
    InfeasibleCouplingError
        If ``ε ≤ ‖β(ε)‖₂`` for the enlarged residual, or the LMIs fail; the message gives
        the smallest feasible ε.

    Notes
    -----
    *Linearisation.* Let ``e = x − x̂`` with x̂ a cell centre of region i and x the
    nominal model's state, both driven by the same input û (plus ``K e`` with feedback).
    By the mean-value theorem in integral form,
    ``f(x, û) − f(x̂, û) = J̄ e`` with ``J̄ = ∫₀¹ ∂f/∂x(x̂ + t e, û) dt``, so every entry
    of J̄ lies in the interval enclosure ``[J_lo, J_hi]`` of ``∂f/∂x`` over
    ``(hull of the region's centres ⊕ [−ε, ε]ⁿ) × U`` (rounded outward). With
    ``A_i = (J_lo + J_hi)/2``,

    .. math:: \bigl|(f(x, \hat u) - f(\hat x, \hat u) - A_i e)_d\bigr|
              \le \varepsilon \sum_j \max(|J_{lo} - A_i|, |J_{hi} - A_i|)_{dj},

    which is added (rounded up, in exact rational arithmetic) to the abstraction's
    half-widths ``(g_d/2)(1 + 1/s)`` (:func:`~subsim.abstraction.grid.residual_halfwidths`).

    *Why the box [−ε, ε]ⁿ.* The remainder must hold for every e in the relation set
    ``R = {eᵀ D e ≤ ε²}``, and D is what the LMIs are solving for. With ``C = I`` the
    output condition ``D ⪰ CᵀC = I`` (certified by :func:`gridding_coupling` as
    ``λ_max(D⁻¹) ≤ 1``) gives ``‖e‖₂² ≤ eᵀ D e ≤ ε²``, hence ``|e_d| ≤ ε``: R lies in
    the box for *every* feasible D. The residual can therefore be fixed before solving, with
    no circularity. For a general C, ``D ⪰ CᵀC`` bounds only ``C e``, which is why this
    function assumes ``y = x``.

    *Inputs.* Without feedback the input never enters the error (same û on both
    sides), so any input dependence is allowed; the Jacobian enclosure covers U.
    With feedback, ``f(x, û + K e) − f(x̂, û) = J̄ e + B K e`` needs ``∂f/∂u`` to be a
    constant B, which is checked symbolically (:meth:`SymbolicDynamics.input_gain`); the
    ``B`` passed on is the input Jacobian at the region's centre and the centre of U.

    See docs/method.md §5.2 ("Nonlinear f") and van Huijgevoort & Haesaert (2020).

    Examples
    --------
    >>> from subsim import Box, Grid
    >>> from subsim.models import SymbolicDynamics
    >>> f = SymbolicDynamics(["0.9*x1 + 0.6*sin(0.1*x2) + 1.7*th*u1", "0.9*x2 + 1.7*u2"],
    ...                      ["x1", "x2"], ["u1", "u2"], ["th"])
    >>> grid = Grid(Box([-6, -6], [6, 6]), (40, 40))
    >>> c, pieces = nonlinear_gridding_coupling(f, {"th": 0.99}, grid, 1, [-1, -1], [1, 1],
    ...                                         np.sqrt(0.2) * np.eye(2), 0.6, regions=(1, 2))
    >>> c.n_pieces, pieces.shape
    (2, (1600,))
    """
    setup = region_setup(dynamics, theta_nominal, grid, subcells, input_lower, input_upper, regions)
    epsilon = check_positive(epsilon, "epsilon")
    n = dynamics.n
    if C is not None:
        Cm = as_float_array(C, "C", ndim=2)
        if Cm.shape != (n, n) or not np.array_equal(Cm, np.eye(n)):
            raise ModelError("nonlinear_gridding_coupling assumes y = x (C = I): the linearisation "
                             "remainder is bounded on |e_d| <= epsilon, which only C = I implies",
                             argument="C")

    gain = dynamics.input_gain(setup.theta) if dynamics.m else np.zeros((n, 0))
    if feedback is not None and gain is None:
        raise ModelError("inputs must enter affinely with a constant gain for the PWA coupling "
                         "with feedback (df/du must not depend on x or u)", argument="feedback")
    pieces = region_pieces(setup, epsilon)
    if gain is not None:
        B = np.broadcast_to(gain, (len(setup.hull), n, dynamics.m))
    else:
        u_mid = 0.5 * (setup.u_lower + setup.u_upper)
        centres = setup.hull.mean(axis=1)
        B = dynamics.input_jacobian(centres, np.broadcast_to(u_mid, (len(centres), dynamics.m)),
                                    setup.theta)

    eps_min = _eps_min(setup)
    norm = _residual_norm(pieces["residual"])
    if not epsilon > norm:
        raise InfeasibleCouplingError(
            f"no gridding coupling exists for epsilon = {epsilon:.6g}: the residual box enlarged "
            f"by the linearisation remainder has a vertex of norm {norm:.6g} >= epsilon; "
            + (_feasible_range_text(setup, eps_min, epsilon) if np.isfinite(eps_min) else
               "no epsilon is feasible with these coupling regions: the linearisation remainder over a region "
               f"grown by epsilon grows faster than epsilon (at epsilon -> 0 the residual norm is already "
               f"{_residual_norm(region_pieces(setup, 0.0)['residual']):.6g}); use more coupling regions per axis or "
               "a finer grid"),
            epsilon=epsilon)

    coupling = gridding_coupling(pieces["A"], B, pieces["residual"], noise_cholesky, epsilon,
                                 feedback=feedback, lambdas=lambdas, solver=solver)
    info = dict(coupling.info)
    info.update({
        "coupling": "nonlinear gridding",
        "regions": list(setup.regions),
        "A": pieces["A"].tolist(),
        "J_lower": pieces["J_lower"].tolist(),
        "J_upper": pieces["J_upper"].tolist(),
        "remainder": pieces["remainder"].tolist(),
        "residual": pieces["residual"].tolist(),
        "residual_norm": norm,
        "eps_min": eps_min,
    })
    return dataclasses.replace(coupling, info=info), setup.piece_of_cell
