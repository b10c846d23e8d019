r"""Stationary gridding relations with a cancelling interface (docs/method.md §5.7).

For a known model ``x⁺ = f₀(x) + G u + w`` and the interface ``u = û + k_c(x, x̂) + K e`` of
:class:`~subsim.coupling.interface.CancellingInterface`, the error of the gridding relation
evolves as

.. math:: e^+ = (P M + G K - F)\, e + \beta, \qquad P = I - G G^+, \quad
          M = \int_0^1 \partial_x f_0(\hat x + s e)\, ds ,

and the interface spends ``(K − G⁺ M) e`` of the input. M lies in the interval enclosure
``J_mid ± J_rad`` of ``∂f₀/∂x`` over the states the relation reaches (the grid's box and X,
grown by the relation's extent per axis), so

- the linear piece is ``P J_mid``, and ``|P| J_rad |e|`` joins the residual box;
- the input spent lies, for each e, in ``(K − O) e`` with O in the box ``G⁺ J_mid ± |G⁺| J_rad``;
  it is linear in O, so the share holds for every O once it holds at the box's vertices.

Where the rows G does not reach have a constant Jacobian (Van der Pol: ``x₁⁺ = x₁ + τ x₂``)
the piece is exact: one LMI, no coupling regions, and δ2 is what the noise shift costs.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve

from .._validation import as_float_array
from ..abstraction.grid import Grid, residual_halfwidths
from ..errors import ModelError
from ..models.uncertain import UncertainSystem
from .gridding import GriddingCoupling, feasible_epsilon_range, gridding_coupling, split_precision
from .interface import CancellingInterface

__all__ = ["CancelledPiece", "cancelled_piece", "cancelled_gridding_coupling", "cancelled_epsilon_min",
           "exactly_cancelled", "exact_interface"]

#: Entries of the offset box that vary at most this many: one share LMI per vertex (2^k of them);
#: beyond, the box's radius is paid from the share instead (``|G⁺| J_rad`` times the extent).
MAX_VERTEX_ENTRIES = 6
#: Times the enclosure is widened to the relation's extent before giving up.
MARGIN_ROUNDS = 4
#: The extent found is widened by this much before it is used again (it must settle, not creep).
MARGIN_GROWTH = 1.25


@dataclass(frozen=True, eq=False)
class CancelledPiece:
    """The one linear piece of the cancelled error dynamics, for a given extent of the relation.

    Attributes
    ----------
    interface : CancellingInterface
    A : ndarray of shape (n, n)
        ``P J_mid``: the unmatched part of the error dynamics.
    B : ndarray of shape (n, m_ext)
        G's external columns.
    residual : ndarray of shape (n,)
        Grid residual, the unmatched spread times the extent, and the interface's rounding.
    offsets : ndarray of shape (v, m_ext, n)
        The vertices of the box the interface's own input use ``−O e`` comes from.
    kmax : ndarray of shape (m_ext,)
        The share left for ``(K − O) e`` at the vertices.
    unmatched_spread : ndarray of shape (n, n)
        ``|P| J_rad`` plus the projection's rounding: zero where the cancelled dynamics are exactly linear.
    """

    interface: CancellingInterface
    A: np.ndarray
    B: np.ndarray
    residual: np.ndarray
    offsets: np.ndarray
    kmax: np.ndarray
    unmatched_spread: np.ndarray


def _reached_box(state_space, grid: Grid, margin):
    """The states the segments from x̂ to x can reach: hull of X and the grid's box, grown by ``margin``."""
    lower = np.minimum(state_space.lower, grid.box.lower)
    upper = np.maximum(state_space.upper, grid.box.upper)
    return lower - margin, upper + margin


def cancelled_piece(interface: CancellingInterface, state_space, input_space, grid: Grid, subcells: int, feedback,
                    margin, *, max_vertex_entries: int = MAX_VERTEX_ENTRIES) -> CancelledPiece:
    """The linear piece, residual and share vertices of the cancelled error dynamics.

    Parameters
    ----------
    interface : CancellingInterface
    state_space, input_space : Box
        X and U of the nominal model.
    grid : Grid
    subcells : int
    feedback : array_like of shape (m_ext,)
        The share of each external input reserved for the interface (all positive).
    margin : array_like of shape (n,)
        A bound on ``|e_i|`` over the relation.
    max_vertex_entries : int, default MAX_VERTEX_ENTRIES
        Varying entries of the offset box taken vertex by vertex at most.

    Returns
    -------
    CancelledPiece

    Raises
    ------
    ModelError
        If ∂f₀/∂x or f₀ cannot be bounded there, or the share does not cover the offset
        box's radius (when it is paid from the share).
    """
    ext = list(interface.external)
    kmax = as_float_array(feedback, "feedback", shape=(len(ext),))
    if np.any(kmax <= 0):
        raise ModelError("the cancelling interface spends every external input: each needs a positive share "
                         f"(feedback), got {kmax.tolist()}", argument="feedback")
    margin = np.asarray(margin, dtype=float)
    lower, upper = _reached_box(state_space, grid, margin)
    sym = interface.dynamics
    lo, hi = sym.jacobian_enclosure(lower, upper, input_space.lower, input_space.upper, interface.theta)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ModelError("∂f0/∂x cannot be bounded over the states the relation reaches (an unbounded "
                         "enclosure): the cancelling interface does not apply", argument="model")
    mid = 0.5 * (lo + hi)
    rad = np.maximum(hi - mid, mid - lo) * (1 + 1e-12)
    P, pinv = interface.projection, interface.pinv
    spread = np.abs(P) @ rad + interface.projection_rounding(lo, hi)
    rounding = interface.correction_rounding(lower, upper, input_space.lower, input_space.upper)
    residual = residual_halfwidths(grid.widths, subcells) + spread @ margin + rounding
    # the input spent is (K − O) e up to the interface's rounding, which the share pays for
    kmax = kmax - np.abs(pinv) @ rounding
    o_mid, o_rad = pinv @ mid, np.abs(pinv) @ rad
    varying = np.argwhere(o_rad > 0)
    if len(varying) <= max_vertex_entries:
        offsets = []
        for signs in itertools.product((-1.0, 1.0), repeat=len(varying)):
            O = o_mid.copy()
            for (i, j), s in zip(varying, signs):
                O[i, j] += s * o_rad[i, j]
            offsets.append(O)
        offsets = np.array(offsets)
    else:
        offsets = o_mid[None]
        kmax = kmax - o_rad @ margin
    if np.any(kmax <= 0):
        raise ModelError(f"the share {np.asarray(feedback, dtype=float).tolist()} does not cover what the cancelling "
                         "interface needs over the relation (the spread of G⁺ ∂f0/∂x times its extent): reserve "
                         "more (feedback) or lower epsilon", argument="feedback")
    return CancelledPiece(interface=interface, A=P @ mid, B=interface.gain[:, ext], residual=residual,
                          offsets=offsets, kmax=kmax, unmatched_spread=spread)


def exactly_cancelled(piece: CancelledPiece) -> bool:
    """Whether the cancelled error dynamics are linear up to rounding (the unmatched rows of ∂f₀/∂x are constant).

    Parameters
    ----------
    piece : CancelledPiece
    """
    return bool(np.all(piece.unmatched_spread <= 1e-9 * (1.0 + np.max(np.abs(piece.A)))))


def exact_interface(model, grid: Grid, subcells: int, feedback, external) -> CancellingInterface | None:
    """The cancelling interface a stationary relation of ``model`` takes, or None where it does not apply.

    It applies to a known symbolic model with a positive share on every input the
    controller sets, whose input enters as ``G u`` (G constant) and whose cancelled error
    dynamics are exactly linear (:func:`exactly_cancelled`); then no coupling regions are
    needed.

    Parameters
    ----------
    model : System or UncertainSystem
    grid : Grid
    subcells : int
    feedback : sequence of float or None
        The share per external input.
    external : sequence of int
        The inputs the controller sets.
    """
    nominal = model.nominal
    if isinstance(model, UncertainSystem) or feedback is None or not all(k > 0 for k in feedback) \
            or getattr(nominal, "symbolic", None) is None:
        return None
    try:
        interface = CancellingInterface(*nominal.symbolic, external)
        piece = cancelled_piece(interface, nominal.state_space, nominal.input_space, grid, subcells, feedback,
                                np.zeros(nominal.n_states))
    except ModelError:
        return None
    return interface if exactly_cancelled(piece) else None


def _extent(D: np.ndarray, epsilon: float) -> np.ndarray:
    """``max |e_i|`` over ``eᵀ D e ≤ ε²``: ``ε sqrt((D⁻¹)_ii)``, widened for rounding."""
    try:
        Zi = cho_solve(cho_factor(D, lower=True), np.eye(D.shape[0]))
    except LinAlgError as exc:  # the certificate checked D; this would be a bug
        raise ModelError("the relation metric is not positive definite", argument="D") from exc
    return epsilon * np.sqrt(np.maximum(np.diag(Zi), 0.0)) * (1 + 1e-9)


def cancelled_gridding_coupling(interface: CancellingInterface, state_space, input_space, grid: Grid, subcells: int,
                                noise_cholesky, epsilon, *, feedback, C=None) -> GriddingCoupling:
    """The certified gridding coupling of a known model under the cancelling interface.

    Parameters
    ----------
    interface : CancellingInterface
        The interface, at the model's parameters.
    state_space, input_space : Box
        X and U.
    grid : Grid
    subcells : int
    noise_cholesky : array_like of shape (k, n, n)
        The noise components' Cholesky factors.
    epsilon : float or array_like
        Precision (one per output axis allowed).
    feedback : array_like of shape (m_ext,)
        The share of each external input reserved for the interface.
    C : array_like of shape (q, n), optional
        Output map.

    Returns
    -------
    GriddingCoupling
        With ``info["interface"] = "cancelling"`` and ``info["margin"]``, the extent the
        enclosure was taken over (at least the relation's own).

    Raises
    ------
    ModelError
        If the share does not cover the interface, or the relation's extent does not settle
        within :data:`MARGIN_ROUNDS` widenings.
    InfeasibleCouplingError
        From :func:`~subsim.coupling.gridding.gridding_coupling`.

    Notes
    -----
    docs/method.md §5.7 and docs/soundness.md ("Stationary relations with a cancelling
    interface"). The enclosure holds over the relation's extent, which is known only once
    D is: start from ε per axis (exact for ``C = I`` and a scalar ε, since the output
    condition bounds ``‖e‖₂ ≤ ε``), and widen and solve again until the certified D's
    extent fits.
    """
    radius, weights, _ = split_precision(epsilon)
    n = interface.n
    margin = radius * (np.ones(n) if weights is None else np.full(n, float(np.max(weights))))
    for _ in range(MARGIN_ROUNDS):
        piece = cancelled_piece(interface, state_space, input_space, grid, subcells, feedback, margin)
        c = gridding_coupling(piece.A, piece.B, piece.residual, noise_cholesky, epsilon, C=C, feedback=piece.kmax,
                              share_offsets=piece.offsets)
        reach = _extent(c.D, c.epsilon)
        if np.all(reach <= margin):
            c.info.update(interface="cancelling", margin=margin.tolist(), exact=exactly_cancelled(piece))
            return c
        margin = MARGIN_GROWTH * reach
    raise ModelError(f"the relation's extent does not settle within {MARGIN_ROUNDS} widenings of the enclosure of "
                     "∂f0/∂x: lower epsilon or give the output map y = x", argument="epsilon")


def cancelled_epsilon_min(interface: CancellingInterface, state_space, input_space, grid: Grid, subcells: int,
                          feedback, C=None) -> float:
    """A lower bound on the feasible ε of :func:`cancelled_gridding_coupling` (its residual with no extent).

    Parameters
    ----------
    interface : CancellingInterface
    state_space, input_space : Box
    grid : Grid
    subcells : int
    feedback : array_like of shape (m_ext,)
    C : array_like of shape (q, n), optional
    """
    piece = cancelled_piece(interface, state_space, input_space, grid, subcells, feedback, np.zeros(interface.n))
    return feasible_epsilon_range(piece.A, piece.B, piece.residual, np.eye(interface.n), C=C)[0]
