r"""Relations that grow with time, for finite-horizon guarantees (docs/method.md §5.5).

Along a direction the interface cannot steer (an integrator), a stationary relation has
no slack, and every residual must be paid by the noise coupling at every step, δ ≈ |β|/σ.
Over a finite horizon the residual can be *carried* instead: the relation at step t is
the box

.. math:: R_t = \{(\hat x, x) : |x_i - \hat x_i| \le h_{t,i}\},

and with the interface ``u = û + K e`` and the noise coupled with no shift (component k
with component k, the mean difference moved into the error), the error obeys
``e⁺ = (Â + B̂K) e + β + d_k`` exactly, so ``e ∈ R_t`` implies ``e⁺ ∈ R_{t+1}`` for

.. math:: h_{t+1} = |\hat A + \hat B K|\, h_t + b + \bar d(h_t),

with b the abstraction's residual (plus the internal-input levels) and ``d̄(h)`` the
box bound of the parametric deviation over Θ and ``R_t``. The coupling loses only the
component weights' mismatch, ``δ = 1 − Σ_k min(π_k^min, π̂_k)`` (0 when the weights are
known). The labels at step t use ``h_t`` (exact for boxes).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from .._validation import as_float_array, check_positive_int
from ..abstraction.grid import Grid, residual_halfwidths
from ..errors import ModelError
from ..models.uncertain import UncertainSystem
from .certificate import Certification
from .joint import deviation_hull, split_inputs
from .mixture import robust_coupling_delta

__all__ = ["GrowingRelation", "growing_relation"]

#: Relative outward rounding of every step of the recursion.
_OUTWARD = 1e-12


@dataclass(frozen=True, eq=False)
class GrowingRelation:
    """Box relations ``R_t = {|e_i| ≤ h_{t,i}}``, t = 0..H, with δ per step (docs/method.md §5.5).

    Attributes
    ----------
    halfwidths : ndarray of shape (H + 1, n)
        ``h_t``, H ≥ 1, finite, positive and non-decreasing in t; ``R_t`` maps into
        ``R_{t+1}`` on the coupled event.
    delta : ndarray of shape (H,)
        δ of the step from t to t + 1, in [0, 1].
    K : ndarray of shape (m_ext, n) or None
        Interface feedback ``u = û + K e`` (m_ext the certification's external inputs).
    certified_for : Certification or None
    info : dict

    Raises
    ------
    ModelError
        If an attribute has the wrong shape, is not finite, a half-width is not positive,
        a box shrinks from one step to the next, or a δ lies outside [0, 1]; the error
        names the attribute.

    Notes
    -----
    Why a shrinking box is refused: the guarantee needs ``R_t`` to map into ``R_{t+1}``
    (the recursion of :func:`growing_relation`), which cannot be checked here without the
    model. Every relation that recursion builds grows, ``h_{t+1} ≥ h_t``: ``h_1 ≥ b ≥ h_0``
    (the residual b is at least half a cell) and the recursion is monotone in h, so the
    step from ``h_0`` to ``h_1`` repeats (from a larger given ``h_0`` it keeps the box
    instead of shrinking it). A shrinking sequence was therefore not built by it; the
    likely mistake, boxes in reverse order, would label step t with a box smaller than
    the error there, which is optimistic.
    """

    halfwidths: np.ndarray
    delta: np.ndarray
    K: np.ndarray | None
    certified_for: Certification | None
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        h = as_float_array(self.halfwidths, "halfwidths", ndim=2)
        if h.shape[0] < 2 or h.shape[1] < 1:
            raise ModelError(f"halfwidths must have shape (H + 1, n) with a horizon H >= 1 and n >= 1 axes, "
                             f"but found {h.shape}", argument="halfwidths")
        H, n = h.shape[0] - 1, h.shape[1]
        if np.any(h <= 0):
            t, d = np.argwhere(h <= 0)[0]
            raise ModelError(f"halfwidths must be positive, but h[{t}, {d}] = {h[t, d]}", argument="halfwidths")
        shrink = np.diff(h, axis=0) < 0
        if np.any(shrink):
            t, d = np.argwhere(shrink)[0]
            raise ModelError(f"halfwidths must not decrease over t (R_t must map into R_{{t+1}}, and the growing "
                             f"recursion only builds growing boxes), but h[{t + 1}, {d}] = {h[t + 1, d]:.6g} < "
                             f"h[{t}, {d}] = {h[t, d]:.6g}; are the steps in reverse order?", argument="halfwidths")
        delta = as_float_array(self.delta, "delta", shape=(H,))
        if np.any((delta < 0) | (delta > 1)):
            t = int(np.argmax((delta < 0) | (delta > 1)))
            raise ModelError(f"delta must lie in [0, 1] at every step, but delta[{t}] = {delta[t]}", argument="delta")
        cert = self.certified_for
        if cert is not None:
            if not isinstance(cert, Certification):
                raise ModelError(f"certified_for must be a Certification or None, got {type(cert).__name__}",
                                 argument="certified_for")
            if np.shape(cert.lower) != (n,):
                raise ModelError(f"certified_for is for a grid of dimension {np.size(cert.lower)}, the halfwidths "
                                 f"have {n} axes", argument="certified_for")
            if cert.gain is not None and np.shape(cert.gain) != (len(cert.external), n):
                raise ModelError(f"certified_for.gain has shape {np.shape(cert.gain)}, expected "
                                 f"({len(cert.external)}, {n}) (external inputs, axes)", argument="certified_for")
        K = self.K
        if K is not None:
            K = as_float_array(K, "K", ndim=2)
            rows = K.shape[0] if cert is None else len(cert.external)
            K = as_float_array(K, "K", shape=(rows, n))
        if not isinstance(self.info, dict):
            raise ModelError(f"info must be a dict, got {type(self.info).__name__}", argument="info")
        object.__setattr__(self, "halfwidths", h)
        object.__setattr__(self, "delta", delta)
        object.__setattr__(self, "K", K)

    @property
    def horizon(self) -> int:
        return self.halfwidths.shape[0] - 1

    @property
    def n(self) -> int:
        return self.halfwidths.shape[1]

    @property
    def epsilon(self) -> float:
        """The largest precision of ``R_0`` (for reports; the sets are boxes)."""
        return float(np.max(self.halfwidths[0]))

    @property
    def delta_max(self) -> float:
        return float(np.max(self.delta, initial=0.0))

    @property
    def output_precision(self) -> np.ndarray:
        return self.halfwidths[0]

    @property
    def label_precision(self) -> np.ndarray:
        return self.halfwidths[0]

    def __repr__(self) -> str:
        return (f"GrowingRelation(n={self.n}, horizon={self.horizon}, h_0={np.round(self.halfwidths[0], 5).tolist()}, "
                f"h_H={np.round(self.halfwidths[-1], 5).tolist()}, delta_max={self.delta_max:.3g})")


def _recursion(M, b, dev_const, dJ, dB, K_abs_rows, h0, H):
    """``h_{t+1} = max(h_t, |M| h_t + b + d̄(h_t))``, rounded outward.

    The max changes nothing from the default ``h_0`` (half a cell, below the residual b,
    so ``h_1 ≥ h_0`` and by monotonicity ``h_{t+1} ≥ h_t``); from a larger given ``h_0``
    it keeps the boxes growing, as :class:`GrowingRelation` requires, and a box that
    contains the image of ``R_t`` is still a valid ``R_{t+1}``.
    """
    h = np.empty((H + 1, len(h0)))
    h[0] = h0
    absM = np.abs(M)
    for t in range(H):
        dev = dev_const + dJ @ h[t] + dB @ (K_abs_rows @ h[t])
        h[t + 1] = np.maximum(h[t], (absM @ h[t] + b + dev) * (1 + _OUTWARD))
    return h


def growing_relation(model, grid: Grid, inputs, subcells: int, horizon: int, *,
                     feedback: Sequence[float] | None = None, external: Sequence[int] | None = None,
                     input_halfwidths=None, region_widths=None, initial=None) -> GrowingRelation:
    r"""Growing box relations for an affine (uncertain) model over a horizon (docs/method.md §5.5).

    Parameters
    ----------
    model : UncertainSystem or System
        Dynamics affine in (x, u) at θ̂ (symbolic for an UncertainSystem; a LinearSystem, or
        a System whose symbolic dynamics are affine with a constant term), output y = x.
    grid : Grid
    inputs : InputSet, or array_like of shape (U, m)
        Abstract input vectors (internal levels included).
    subcells : int
    horizon : int
        H ≥ 1.
    feedback : array_like of shape (m_ext,), optional
        Bounds on ``|K e|`` per external input; K is chosen to keep the boxes small
        within them (K = 0 without).
    external : sequence of int, optional
    input_halfwidths : array_like of shape (m,), optional
        Half-spacing of the internal-input levels.
    region_widths : array_like of shape (n,), optional
        A length per axis against which the growth is weighed when choosing K (default:
        the state space's widths); typically the narrowest region along each axis.
    initial : array_like of shape (n,), optional
        ``h_0``, positive; default half a cell (so every state is related to the cell
        containing it). Where the recursion would shrink a larger box, the box is kept.

    Returns
    -------
    GrowingRelation

    Raises
    ------
    ModelError
        If the model is not affine, y ≠ x, or the arguments are invalid.

    Notes
    -----
    Soundness (docs/soundness.md, "Relations that grow"): for θ ∈ Θ, ``|e| ≤ h_t``
    and the coupled noises ``ŵ = w − μ_k(θ) + μ̂_k`` (component k with k), the error is
    ``e⁺ = (Â + B̂K)e + (A_θ − Â)e + (B_θ − B̂)(Ke + η) + γ(x̂, û) + μ_k(θ) − μ̂_k − β`` and
    each term is bounded per axis by the recursion (interval arithmetic, rounded
    outward): so ``e⁺ ∈ R_{t+1}`` whenever the components are matched, which the maximal
    coupling of the weights does with probability ``Σ_k min(π_k, π̂_k)``. K is a
    choice of the controller (it implements it), fixed before any bound is computed;
    the feedback bound ``Σ_j |K_ij| h_{t,j} ≤ k_i`` is checked at every step.
    """
    start = time.perf_counter()
    H = check_positive_int(horizon, "horizon")
    uncertain = isinstance(model, UncertainSystem)
    nominal = model.nominal
    n = nominal.n_states
    _check_output_is_state(nominal, n)
    form = _nominal_affine_form(model, uncertain, nominal)
    pts, m, ext, internal, h_int, kmax, adversarial = split_inputs(inputs, external, input_halfwidths, feedback)
    A, B, input_spread = _linear_part(form, nominal, uncertain, kmax, internal, n, m)
    cert = Certification.of(model, grid, pts, subcells, feedback=kmax, external=ext, adversarial=adversarial)
    b = residual_halfwidths(grid.widths, subcells) + np.abs(B[:, internal]) @ h_int[internal]
    h0 = _initial_box(initial, grid, n)
    widths = np.asarray(nominal.state_space.widths if region_widths is None else region_widths, dtype=float)
    dev_const, dJ, dB = _parametric_deviation(model, uncertain, grid, pts, m, n, ext, internal, h_int, A, B,
                                              input_spread)
    weight_min = model.noise.weight_minimum(model.parameters) if uncertain else nominal.noise.weights
    delta_step = float(robust_coupling_delta(np.zeros(len(weight_min)), weight_min, nominal.noise.weights))
    K, h, sup = _choose_gain(A, B[:, ext], b, dev_const, dJ, dB, h0, H, kmax, widths, len(ext), n)
    if not np.all(np.isfinite(h)):
        raise ModelError(f"the boxes grow without bound within the horizon of {H} steps (the error dynamics "
                         "are too unstable for it): use a shorter horizon or feedback", argument="horizon")
    info = {"coupling": "growing", "why": "docs/method.md §5.5: the residual is carried in boxes that grow over "
            "the horizon instead of being paid by the noise coupling", "residual": b.tolist(),
            "deviation": dev_const.tolist(), "h0": h[0].tolist(), "hH": h[-1].tolist(),
            "feedback_sup": sup.max(axis=0).tolist() if sup.size else [], "seconds": time.perf_counter() - start}
    K_rel = K if np.any(K) else None
    return cert.with_gain(K_rel, n).seal(GrowingRelation(h, np.full(H, delta_step), K_rel, None, info))


def _check_output_is_state(nominal, n: int) -> None:
    """Refuse an output map other than y = x: the boxes bound the state error, and the labels read it."""
    C = nominal.output_matrix
    if C is not None and not np.array_equal(np.asarray(C, dtype=float), np.eye(n)):
        raise ModelError("growing relations assume y = x", argument="model")


def _nominal_affine_form(model, uncertain: bool, nominal):
    """``(A, B, c)`` of the dynamics at θ̂, or None where they are not affine in (x, u)."""
    if uncertain:
        return model.dynamics.affine_form(model.dynamics_theta(model.parameters.nominal)) \
            if hasattr(model.dynamics, "affine_form") else None
    # a constant term c of f = A x + B u + c is the same for x and x̂: it leaves the error
    return nominal.affine_form()


def _linear_part(form, nominal, uncertain: bool, kmax, internal: list, n: int, m: int):
    """``(A, B, input spread)``: the linear part of the error dynamics and the spread of ``∂f/∂x`` over U.

    The spread is zero except for known dynamics ``f = A(u) x + g(u)`` without feedback or
    internal inputs: with u = û, e⁺ = A(û) e exactly, and A(û) lies in the interval
    enclosure of ∂f/∂x over X × U; its midpoint is the linear part, the half-width enters
    the recursion like a parametric deviation.
    """
    input_spread = np.zeros((n, n))
    if form is None and not uncertain and nominal.symbolic is not None and not np.any(kmax) and not len(internal):
        sym, theta = nominal.symbolic
        if sym.free_of_state_in_jacobian(theta):
            X, U = nominal.state_space, nominal.input_space
            lo, hi = sym.jacobian_enclosure(X.lower, X.upper, U.lower, U.upper, theta)
            mid = 0.5 * (lo + hi)
            input_spread = np.maximum(hi - mid, mid - lo) * (1 + _OUTWARD)
            form = (mid, np.zeros((n, m)), None)
    if form is None:
        raise ModelError("growing relations need dynamics affine in (x, u) at the nominal parameters, or, "
                         "without feedback, dynamics f = A(u) x + g(u) whose state Jacobian is free of x",
                         argument="model")
    return np.asarray(form[0], dtype=float), np.asarray(form[1], dtype=float), input_spread


def _initial_box(initial, grid: Grid, n: int) -> np.ndarray:
    """``h_0``: the given one, or half a cell widened a little (every state is then related to its own cell)."""
    h0 = 0.5 * grid.widths * (1 + 1e-9) if initial is None else np.array(as_float_array(initial, "initial",
                                                                                          shape=(n,)))
    if np.any(h0 <= 0):
        raise ModelError(f"initial must be positive on every axis, got {h0.tolist()}", argument="initial")
    return h0


def _parametric_deviation(model, uncertain: bool, grid: Grid, pts, m: int, n: int, ext: list, internal: list,
                          h_int, A, B, input_spread):
    """``(dev_const, dJ, dB)``: the parametric deviation's constant part over Θ and the inputs, and its
    parts linear in |e| and in |Ke| (the input spread alone for a known model)."""
    dev_const, dJ, dB = np.zeros(n), input_spread, np.zeros((n, len(ext)))
    if not uncertain:
        return dev_const, dJ, dB
    hull = np.array([[grid.axis_centers(d)[[0, -1]] for d in range(n)]]).transpose(0, 2, 1)
    spread_int = np.where(np.isin(np.arange(m), internal), h_int, 0.0)
    lo, hi = deviation_hull(model, hull, pts, np.zeros(n), spread_int)
    dev_const = np.maximum(np.abs(lo), np.abs(hi)).max(axis=(0, 1, 2))
    dyn, box = model.dynamics, model.parameters
    A0, B0 = A, B
    for theta in box.vertices([p for p in dyn.parameter_names if p in box.uncertain]) or [box.nominal]:
        f = dyn.affine_form(model.dynamics_theta(theta))
        if f is None:
            raise ModelError("growing relations need dynamics affine in (x, u) at every vertex of Θ",
                             argument="model")
        dJ = np.maximum(dJ, np.abs(f[0] - A0))
        dB = np.maximum(dB, np.abs(f[1] - B0)[:, ext])
    return dev_const, dJ, dB


def _choose_gain(A, Bext, b, dev_const, dJ, dB, h0, H: int, kmax, widths, m_ext: int, n: int):
    """``(K, h, sup)``: the interface gain that keeps the boxes small within the feedback bounds.

    The growth ``Σ_t Σ_i h_{t,i} / w_i`` is minimised (Nelder–Mead from K = 0, with a
    penalty on breaking a bound); a K that still breaks a bound somewhere is scaled down
    until it holds. ``sup`` is the largest ``|K e|`` on each ``R_t``, shape (H + 1, m_ext).
    """

    def evaluate(kvec):
        K = kvec.reshape(m_ext, n)
        h = _recursion(A + Bext @ K, b, dev_const, dJ, dB, np.abs(K), h0, H)
        sup = h @ np.abs(K).T  # (H + 1, m_ext): the largest |K e| on each R_t
        return K, h, sup

    def cost(kvec):
        K, h, sup = evaluate(kvec)
        over = 0.0 if kmax is None else float(np.sum(np.maximum(sup / np.maximum(kmax, 1e-300) - 1, 0)))
        return float(np.sum(h[1:] / widths)) + 1e3 * over

    k0 = np.zeros(m_ext * n)
    best = k0
    if kmax is not None and np.any(kmax > 0) and m_ext:
        res = minimize(cost, k0, method="Nelder-Mead",
                       options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000, "maxfev": 8000})
        if cost(res.x) < cost(k0):
            best = res.x
    K, h, sup = evaluate(best)
    if kmax is not None and np.any(sup > kmax * (1 + 1e-12)):
        # the optimiser's K breaks the feedback bound somewhere: shrink it until it holds
        for scale in (0.9, 0.75, 0.5, 0.25, 0.0):
            K, h, sup = evaluate(best * scale)
            if np.all(sup <= kmax * (1 + 1e-12)):
                break
    if kmax is None:
        K = np.zeros((m_ext, n))
    return K, h, sup
