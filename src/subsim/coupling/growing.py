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

A model that is not affine in (x, u) takes the cancelling interface of §5.7 where its input
matrix is constant, and otherwise the interval enclosures of its Jacobians: ``Â`` and ``B̂``
are then their midpoints and their radii join ``d̄`` (``_linear_part``).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import schur
from scipy.optimize import minimize

from .._validation import as_float_array, check_positive_int
from ..abstraction.grid import Grid, residual_halfwidths
from ..errors import ModelError
from ..geometry import Box
from ..models.uncertain import UncertainSystem
from .certificate import Certification
from .interface import CancellingInterface
from .joint import deviation_hull, split_inputs
from .levels import MeanLevels, ParameterLevels
from .levels import mean_levels as levels_of_means, parameter_levels as levels_of_parameters
from .mixture import robust_coupling_delta
from .parametric import vertex_model

__all__ = ["GrowingRelation", "growing_relation", "growing_candidates", "growing_form"]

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
    transform : ndarray of shape (n, n) or None
        T of the parallelotopes ``R_t = {|T e| ≤ z_t}`` (None: the boxes ``|e| ≤ h_t`` are the
        relation); ``halfwidths`` are then boxes around them, for the labels.
    zwidths : ndarray of shape (H + 1, n) or None
        ``z_t``, with ``transform``.
    interface : CancellingInterface or None
        The nonlinearity the controller cancels: ``u = û + G⁺(f₀(x̂) − f₀(x)) + K e``.
    domain : Box or None
        The box the concrete state must stay in for ``R_t`` to map into ``R_{t+1}`` (None:
        anywhere). Only a specification whose undecided runs end outside it
        (:func:`~subsim.abstraction.labels.live_box` inside it) may use the relation; the
        synthesis checks that.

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
    transform: np.ndarray | None = None
    zwidths: np.ndarray | None = None
    interface: CancellingInterface | None = None
    domain: Box | None = None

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
        if self.interface is not None and not isinstance(self.interface, CancellingInterface):
            raise ModelError(f"interface must be a CancellingInterface or None, got {type(self.interface).__name__}",
                             argument="interface")
        if self.domain is not None and (not isinstance(self.domain, Box) or self.domain.dim != n):
            raise ModelError(f"domain must be a Box of dimension {n} or None, got {self.domain!r}", argument="domain")
        self._check_parallelotopes(h)
        object.__setattr__(self, "halfwidths", h)
        object.__setattr__(self, "delta", delta)
        object.__setattr__(self, "K", K)

    def _check_parallelotopes(self, h: np.ndarray) -> None:
        """Refuse a transform without its widths, or boxes that do not contain the parallelotopes."""
        if (self.transform is None) != (self.zwidths is None):
            raise ModelError("transform and zwidths come together", argument="transform")
        if self.transform is None:
            return
        n = h.shape[1]
        T = as_float_array(self.transform, "transform", shape=(n, n))
        z = as_float_array(self.zwidths, "zwidths", shape=h.shape)
        if np.any(z <= 0) or np.any(np.diff(z, axis=0) < 0):
            raise ModelError("zwidths must be positive and non-decreasing over t", argument="zwidths")
        Ti, eta = _inverse_bound(T)
        if not np.isfinite(eta):
            raise ModelError("transform must be well conditioned (invertible)", argument="transform")
        # the labels read the boxes: each must contain its parallelotope
        if np.any(z @ _times_inverse(np.eye(n), Ti, eta).T > h):
            raise ModelError("halfwidths must contain the parallelotopes |T e| <= zwidths", argument="halfwidths")
        object.__setattr__(self, "transform", T)
        object.__setattr__(self, "zwidths", z)

    @property
    def horizon(self) -> int:
        return self.halfwidths.shape[0] - 1

    @property
    def mean_offsets(self) -> tuple | None:
        """The noise-mean levels the abstraction must be robust over (from the certification; docs/method.md §5.9)."""
        return None if self.certified_for is None else self.certified_for.mean_offsets

    def level_systems(self, model) -> list | None:
        """The models at the dynamics levels' centres the abstraction must gather from (None: the nominal alone).

        Parameters
        ----------
        model : UncertainSystem
            The model the relation was built for.
        """
        points = None if self.certified_for is None else self.certified_for.level_points
        return None if points is None else [model.at(p) for p in points]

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
                     input_halfwidths=None, region_widths=None, initial=None,
                     interface: str = "auto", domain: Box | None = None,
                     mean_levels: MeanLevels | None = None,
                     parameter_levels: ParameterLevels | None = None) -> GrowingRelation:
    r"""Growing box relations for an (uncertain) model over a horizon (docs/method.md §5.5, §5.7).

    The candidate of :func:`growing_candidates` whose boxes grow least; the parameters,
    returns and raises are that function's (it returns all of them, least growth first).

    Parameters
    ----------
    model : UncertainSystem or System
    grid : Grid
    inputs : InputSet, or array_like of shape (U, m)
    subcells : int
    horizon : int
    feedback : array_like of shape (m_ext,), optional
    external : sequence of int, optional
    input_halfwidths : array_like of shape (m,), optional
    region_widths : array_like of shape (n,), optional
    initial : array_like of shape (n,), optional
    interface : {"auto", "cancel", "none"}, default "auto"
    domain : Box, optional
    mean_levels : MeanLevels, optional
    parameter_levels : ParameterLevels, optional

    Returns
    -------
    GrowingRelation
    """
    return growing_candidates(model, grid, inputs, subcells, horizon, feedback=feedback, external=external,
                              input_halfwidths=input_halfwidths, region_widths=region_widths, initial=initial,
                              interface=interface, domain=domain, mean_levels=mean_levels,
                              parameter_levels=parameter_levels)[0]


def growing_candidates(model, grid: Grid, inputs, subcells: int, horizon: int, *,
                       feedback: Sequence[float] | None = None, external: Sequence[int] | None = None,
                       input_halfwidths=None, region_widths=None, initial=None,
                       interface: str = "auto", domain: Box | None = None,
                       mean_levels: MeanLevels | None = None,
                       parameter_levels: ParameterLevels | None = None) -> list[GrowingRelation]:
    r"""Growing box relations for an (uncertain) model over a horizon (docs/method.md §5.5, §5.7).

    Parameters
    ----------
    model : UncertainSystem or System
        Dynamics affine in (x, u) at θ̂ (symbolic for an UncertainSystem; a LinearSystem, or
        a System whose symbolic dynamics are affine with a constant term), or affine in the
        input with a constant input matrix, ``f = f₀(x) + G u`` (then with the cancelling
        interface), or known symbolic dynamics whose Jacobians have finite interval
        enclosures (∂f/∂x, and ∂f/∂u with feedback); output y = x.
    grid : Grid
    inputs : InputSet, or array_like of shape (U, m)
        Abstract input vectors (internal levels included).
    subcells : int
    horizon : int
        H ≥ 1.
    feedback : array_like of shape (m_ext,), optional
        Bounds on the interface's ``|u − û|`` per external input; K is chosen to keep the
        boxes small within them (K = 0 without).
    external : sequence of int, optional
    input_halfwidths : array_like of shape (m,), optional
        Half-spacing of the internal-input levels.
    region_widths : array_like of shape (n,), optional
        A length per axis against which the growth is weighed when choosing K (default:
        the state space's widths); typically the narrowest region along each axis.
    initial : array_like of shape (n,), optional
        ``h_0``, positive; default half a cell (so every state is related to the cell
        containing it). Where the recursion would shrink a larger box, the box is kept.
    interface : {"auto", "cancel", "none"}, default "auto"
        "cancel" applies the :class:`~subsim.coupling.interface.CancellingInterface`
        ``u = û + G⁺(f₀(x̂) − f₀(x)) + K e`` (it needs feedback); "auto" applies it where the
        dynamics are not affine in x and it applies; "none" never does.
    domain : Box, optional
        A box outside which every undecided run of the specification ends
        (:func:`~subsim.abstraction.labels.live_box`): the relation need only hold while the
        state is in it, so the parametric deviation is bounded over it at the state itself
        and the Jacobian enclosures over its intersection with X, grown by the boxes. The
        relation records it, and only a synthesis of such a specification may use it.
    mean_levels : MeanLevels, optional
        Levels of the uncertain noise means (:func:`~subsim.coupling.levels.mean_levels`):
        each true component is coupled with the abstract one at the level nearest its mean,
        so the boxes carry only :attr:`~subsim.coupling.levels.MeanLevels.residual`, and
        the relation is certified for an abstraction robust over the levels
        (:attr:`GrowingRelation.mean_offsets`; docs/method.md §5.9).
    parameter_levels : ParameterLevels, optional
        Sub-boxes of Θ over dynamics parameters (:func:`~subsim.coupling.levels.parameter_levels`):
        a true θ is coupled with the abstraction's mean at its sub-box's centre, so the boxes
        carry the deviation within a sub-box only, and the relation is certified for an
        abstraction over the models at the centres (:meth:`GrowingRelation.level_systems`).

    Returns
    -------
    list of GrowingRelation
        Every interface (gain and coordinates) that respects the feedback bounds, each
        sealed, the one whose boxes grow least (``Σ_t Σ_i h_{t,i} / w_i``) first; which one
        gives the best bound is the design search's question
        (:func:`~subsim.synthesis.design.search_growing`).

    Raises
    ------
    ModelError
        If the model is covered by neither form, y ≠ x, the Jacobian enclosure grows
        without bound with the boxes, or the arguments are invalid.

    Notes
    -----
    Soundness (docs/soundness.md, "Relations that grow"): for θ ∈ Θ, ``|e| ≤ h_t``
    and the coupled noises ``ŵ = w − μ_k(θ) + μ̂_k`` (component k with k), the error is
    ``e⁺ = (Â + B̂K)e + (A_θ − Â)e + (B_θ − B̂)(Ke + η) + γ(x̂, û) + μ_k(θ) − μ̂_k − β`` and
    each term is bounded per axis by the recursion (interval arithmetic, rounded
    outward): so ``e⁺ ∈ R_{t+1}`` whenever the components are matched, which the maximal
    coupling of the weights does with probability ``Σ_k min(π_k, π̂_k)``. K is a
    choice of the controller (it implements it), fixed before any bound is computed;
    the feedback bound is checked at every step. With the cancelling interface the linear
    part is ``(I − GG⁺)J̄ + GK`` and the unmatched spread of the Jacobian enters like a
    parametric deviation (docs/soundness.md, "Interfaces that cancel"). Where a change of
    coordinates ``z = T e`` keeps the boxes smaller, the relation is the parallelotope
    ``|T e| ≤ h_t`` and its ``halfwidths`` are the boxes around it.
    """
    start = time.perf_counter()
    H = check_positive_int(horizon, "horizon")
    if interface not in ("auto", "cancel", "none"):
        raise ModelError(f"interface must be 'auto', 'cancel' or 'none', got {interface!r}", argument="interface")
    uncertain = isinstance(model, UncertainSystem)
    nominal = model.nominal
    n = nominal.n_states
    _check_output_is_state(nominal, n)
    form = None if interface == "cancel" else _nominal_affine_form(model, uncertain, nominal)
    pts, m, ext, internal, h_int, kmax, adversarial = split_inputs(inputs, external, input_halfwidths, feedback)
    h0 = _initial_box(initial, grid, n)
    widths = np.asarray(nominal.state_space.widths if region_widths is None else region_widths, dtype=float)
    weight_min = model.noise.weight_vertices(model.parameters) if uncertain else nominal.noise.weights
    delta_step = float(robust_coupling_delta(np.zeros(nominal.noise.n_components), weight_min, nominal.noise.weights))
    cancel = _cancelling_interface(model, nominal, form, interface, kmax, ext, internal)
    cert = Certification.of(model, grid, pts, subcells, feedback=kmax, external=ext, adversarial=adversarial)
    cert, split, level_info = _levelled(cert, mean_levels, parameter_levels, model, uncertain)
    if domain is not None and (not isinstance(domain, Box) or domain.dim != n):
        raise ModelError(f"domain must be a Box of dimension {n}, got {domain!r}", argument="domain")
    if cancel is None:
        found, b, dev_const = _enclosed_boxes(model, uncertain, nominal, form, grid, subcells, pts, m, n, ext,
                                              internal, h_int, h0, H, kmax, widths, domain, split)
    else:
        found, b, dev_const = _cancelled_boxes(model, uncertain, nominal, cancel, grid, subcells, pts, m, n, ext,
                                               internal, h_int, h0, H, kmax, widths, domain, split)
    found = sorted((c for c in found if np.all(np.isfinite(c.outer))), key=lambda c: c.cost(widths))
    if not found:
        raise ModelError(f"the boxes grow without bound within the horizon of {H} steps (the error dynamics "
                         "are too unstable for it): use a shorter horizon or feedback", argument="horizon")
    why = ("docs/method.md §5.5: the residual is carried in boxes that grow over the horizon instead of being "
           "paid by the noise coupling"
           + ("; the interface cancels the nonlinearity the input reaches (docs/method.md §5.7)" if cancel else ""))
    out = []
    for boxes in found:
        h = boxes.outer
        info = {"coupling": "growing", "why": why, "residual": b.tolist(), "deviation": dev_const.tolist(),
                "h0": h[0].tolist(), "hH": h[-1].tolist(),
                "feedback_sup": boxes.sup.max(axis=0).tolist() if boxes.sup.size else [],
                **({} if boxes.transform is None else {"transform": boxes.transform.tolist()}),
                **({} if domain is None else {"domain": [domain.lower.tolist(), domain.upper.tolist()]}),
                **level_info,
                "seconds": time.perf_counter() - start}
        K_rel = boxes.K if np.any(boxes.K) else None
        out.append(cert.with_gain(K_rel, n).seal(GrowingRelation(
            h, np.full(H, delta_step), K_rel, None, info, transform=boxes.transform,
            zwidths=None if boxes.transform is None else boxes.inner, interface=cancel, domain=domain)))
    return out


@dataclass(frozen=True)
class _Split:
    """How the parametric deviation's constant part is split: the mean residual of the mean levels (None:
    the means' deviations themselves), and the sub-boxes of Θ of the dynamics levels (None: Θ itself)."""

    mean_residual: np.ndarray | None = None
    boxes: tuple | None = None

    def parts(self, model) -> list:
        """The models whose deviation about their own nominal point is bounded: Θ's, or each sub-box's."""
        return [model] if self.boxes is None else [model.with_parameters(b) for b in self.boxes]


def _levelled(cert: Certification, means, parameters, model, uncertain: bool):
    """``(certification, split, info)`` for the mean and dynamics levels (each may be None)."""
    cert, residual = _with_mean_levels(cert, means, model, uncertain)
    cert, own = _with_parameter_levels(cert, parameters, model, uncertain)
    info = {**({} if means is None else {"mean_levels": list(means.counts), "mean_residual": residual.tolist()}),
            **({} if parameters is None else {"parameter_levels": dict(parameters.counts)})}
    return cert, _Split(residual, None if own is None else own.boxes), info


def _with_parameter_levels(cert: Certification, levels, model, uncertain: bool):
    """``(certification, levels)``: certified for the abstraction over the models at the levels' centres, and the
    levels rebuilt from this model's Θ (unchanged, None, without levels)."""
    if levels is None:
        return cert, None
    # rebuilt from this model's Θ, and only those sub-boxes used: another set's (a narrower one, or boxes
    # written by hand around the same centres) would leave θ uncovered
    own = levels_of_parameters(model, levels.counts) if isinstance(levels, ParameterLevels) and uncertain else None
    if own is None or not _same_levels(levels, own):
        raise ModelError("parameter_levels must be the ParameterLevels of this uncertain model and its Θ "
                         "(subsim.coupling.levels.parameter_levels(model, counts))", argument="parameter_levels")
    # the spreads of e (dJ, dB) are read at Θ's vertices: its structure is checked on the whole of Θ
    vertex_model(model, need_gain=True)
    return cert.with_dynamics_levels(own.points, [model.at(p) for p in own.points]), own


def _same_levels(given: ParameterLevels, own: ParameterLevels) -> bool:
    """The same centres and the same sub-boxes (bounds and nominal points), compared exactly."""
    def record(box):
        return box.lower, box.upper, box.nominal
    return len(given.points) == len(own.points) and len(given.boxes) == len(own.boxes) and all(
        dict(a) == dict(b) for a, b in zip(given.points, own.points)) and all(
        record(a) == record(b) for a, b in zip(given.boxes, own.boxes))


def _with_mean_levels(cert: Certification, levels, model, uncertain: bool):
    """``(certification, residual)``: certified for the abstraction over the levels, and what the boxes carry
    of the mean deviations (None without levels: the deviations themselves)."""
    if levels is None:
        return cert, None
    # rebuilt from this model's noise and Θ: levels of another set (a narrower one) would leave means uncovered
    own = levels_of_means(model, levels.counts) if isinstance(levels, MeanLevels) and uncertain else None
    if own is None or not (np.array_equal(own.residual, levels.residual) and len(own.offsets) == len(levels.offsets)
                           and all(np.array_equal(a, b) for a, b in zip(own.offsets, levels.offsets))):
        raise ModelError("mean_levels must be the MeanLevels of this uncertain model and its Θ (subsim.coupling."
                         "levels.mean_levels(model, counts))", argument="mean_levels")
    return cert.with_mean_offsets(levels.offsets), levels.residual


#: Rounds of growing the enclosure's margin to the boxes it gives before a state-dependent
#: Jacobian is refused as growing without bound.
_MARGIN_ROUNDS = 8


def _enclosed_boxes(model, uncertain: bool, nominal, form, grid: Grid, subcells: int, pts, m: int, n: int,
                    ext: list, internal: list, h_int, h0, H: int, kmax, widths, domain: Box | None, split: _Split):
    """Candidate boxes without the cancelling interface: ``(found, residual, deviation)``.

    For a state-dependent Jacobian (:func:`_linear_part`) the enclosure must cover X grown by
    every box it leads to: start from the initial box, and grow the margin to the largest box
    until the boxes fit inside it; refuse when they do not within :data:`_MARGIN_ROUNDS`.
    """
    # with feedback ∂f/∂u enters too, and it may depend on x (u·x terms): the margin then matters
    state_dependent = _enclosed_form(form, nominal, uncertain, internal) and (
        bool(np.any(kmax)) or not nominal.symbolic[0].free_of_state_in_jacobian(nominal.symbolic[1]))
    margin = np.asarray(h0, dtype=float) if state_dependent else None
    for _ in range(_MARGIN_ROUNDS):
        A, B, spread, input_spread = _linear_part(form, nominal, uncertain, kmax, internal, n, m, margin, grid, pts,
                                                  domain)
        b = residual_halfwidths(grid.widths, subcells) + np.abs(B[:, internal]) @ h_int[internal]
        dev_const, dJ, dB = _parametric_deviation(model, uncertain, grid, pts, m, n, ext, internal, h_int, A, B,
                                                  spread, domain, split)
        dB = np.maximum(dB, input_spread[:, ext])
        K, h, sup = _choose_gain(A, B[:, ext], b, dev_const, dJ, dB, h0, H, kmax, widths, len(ext), n)
        found = [_Boxes(K, None, h, h, sup),
                 *_transformed_candidates(A, B[:, ext], b, dev_const, dJ, dB, None, h0, H, kmax, widths)]
        if margin is None:
            return found, b, dev_const
        # every candidate's boxes must lie within the margin the enclosure was taken over
        found = [c for c in found if np.all(np.isfinite(c.outer))]
        reach = np.max([c.outer.max(axis=0) for c in found], axis=0) if found else None
        if reach is None or not np.all(reach <= nominal.state_space.widths * 10):
            break
        if np.all(reach <= margin):
            return [c for c in found if np.all(c.outer.max(axis=0) <= margin)], b, dev_const
        margin = np.maximum(margin, 1.25 * reach)
    raise ModelError(f"the boxes of the Jacobian enclosure grow without bound within the horizon of {H} steps: "
                     "over X grown by the boxes, ∂f/∂x (and ∂f/∂u with feedback) spreads too far for them to "
                     "settle; use a shorter horizon, a finer grid, another feedback share or a stationary relation",
                     argument="horizon")


@dataclass(frozen=True, eq=False)
class _Boxes:
    """One candidate interface: its gain, the coordinates of its boxes, the boxes, and the input it uses.

    ``inner`` are the half-widths ``h_t`` of ``|T e| ≤ h_t`` (T = I: the boxes themselves),
    ``outer`` the boxes in x around them, ``sup`` the largest ``|u − û|`` per input on each.
    """

    K: np.ndarray
    transform: np.ndarray | None
    inner: np.ndarray
    outer: np.ndarray
    sup: np.ndarray

    def cost(self, widths) -> float:
        """The growth weighed against the region widths (the design search's measure too)."""
        return float(np.sum(self.outer[1:] / widths)) if np.all(np.isfinite(self.outer)) else np.inf


def _inverse_bound(T: np.ndarray) -> tuple[np.ndarray, float]:
    """``(Ti, η)``: a computed inverse of T and a bound η with ``|T⁻¹ − Ti| ≤ η |Ti| 1 1ᵀ``.

    ``T⁻¹ = Ti (I + E)⁻¹`` with ``E = T Ti − I``; for ``‖E‖∞ < 1`` every entry of
    ``(I + E)⁻¹ − I`` is at most ``‖E‖∞ / (1 − ‖E‖∞)``. E is computed in floating point, so
    its norm is raised by the rounding of the product, ``n u ‖|T| |Ti|‖∞`` (u the unit roundoff).
    """
    try:
        Ti = np.linalg.inv(T)
    except np.linalg.LinAlgError:
        return np.full_like(T, np.nan), np.inf
    n = T.shape[0]
    err = float(np.max(np.sum(np.abs(T @ Ti - np.eye(n)), axis=1)))
    err += 4 * n * np.finfo(float).eps * float(np.max(np.sum(np.abs(T) @ np.abs(Ti), axis=1)))
    if not err < 0.5:
        return Ti, np.inf
    return Ti, err / (1 - err)


def _times_inverse(X: np.ndarray, Ti: np.ndarray, eta: float) -> np.ndarray:
    """An elementwise bound on ``|X T⁻¹|`` from ``|X Ti|`` and η (:func:`_inverse_bound`)."""
    Y = np.abs(X @ Ti)
    return Y + eta * Y.sum(axis=1, keepdims=True)


def _general_recursion(M, T, Ti, eta, b, dev_const, dJ, dB, Kshare, share_rad, h0, H):
    """The boxes ``|T e| ≤ h_t`` of ``e⁺ = M e + ρ + β + d``, and the input they use.

    With ``z = T e``: ``|z⁺| ≤ |T M T⁻¹| |z| + |T| (b + d̄ + R |T⁻¹| |z| + dB |k|)``, where R bounds
    the spread of the linear part (the unmatched Jacobian, the parametric change of ∂f/∂x)
    and ``|k| ≤ (|Kshare T⁻¹| + share_rad |T⁻¹|) |z|`` the interface's input. Each step is
    rounded outward and kept non-decreasing (as in :func:`_recursion`).
    """
    n = len(h0)
    absT = np.abs(T)
    Tinv_abs = _times_inverse(np.eye(n), Ti, eta)
    Mz = _times_inverse(T @ M, Ti, eta)
    Rz = absT @ dJ @ Tinv_abs
    Kz = _times_inverse(Kshare, Ti, eta) + share_rad @ Tinv_abs
    cz = absT @ (b + dev_const)
    Dz = absT @ dB @ Kz
    z = np.empty((H + 1, n))
    z[0] = (absT @ h0) * (1 + _OUTWARD)
    for t in range(H):
        z[t + 1] = np.maximum(z[t], (Mz @ z[t] + cz + Rz @ z[t] + Dz @ z[t]) * (1 + _OUTWARD))
    outer = (z @ Tinv_abs.T) * (1 + _OUTWARD)
    return z, outer, z @ Kz.T


def _transforms(M: np.ndarray) -> list[np.ndarray]:
    """Coordinates in which ``|T M T⁻¹|`` keeps M's stability: its real Schur basis, and its eigenbasis.

    With real eigenvalues the Schur form ``Qᵀ M Q`` is triangular, so the spectral radius of
    its absolute value is M's own, and Q is orthogonal (no loss in ``|T| b``). The eigenbasis
    makes it diagonal, but only a well-conditioned one is worth its ``|T|``.
    """
    w = np.linalg.eigvals(M)
    if np.any(np.abs(w.imag) > 1e-12):
        return []
    U, Q = schur(M, output="real")
    out = [Q.T]
    w, V = np.linalg.eig(M)
    if len(np.unique(np.round(w.real, 9))) == len(w):
        V = V.real / np.max(np.abs(V.real), axis=0)  # columns of unit max-norm
        if np.linalg.cond(V) < 10:
            out.append(np.linalg.inv(V))
    return out


#: Spectral radii of the closed-loop error dynamics the transformed candidates place.
POLE_RADII = (0.05, 0.2, 0.4, 0.6, 0.8, 0.9, 0.95)


def _transformed_candidates(A, Bext, b, dev_const, dJ, dB, shares, h0, H, kmax, widths) -> list[_Boxes]:
    """Interfaces whose error dynamics have real, distinct poles, with the boxes in their eigen-coordinates.

    A box recursion in x loses what a rotation or a shear of the error keeps: the boxes of
    ``|M| h`` grow along an integrator even when M itself is nilpotent. In M's
    eigen-coordinates ``|T M T⁻¹|`` is the diagonal of the poles. K places the poles at
    :data:`POLE_RADII` (scipy's ``place_poles``; K = 0 without feedback, the open loop's own
    eigen-coordinates then); a candidate that breaks a feedback bound is dropped.
    """
    from scipy.signal import place_poles

    n, m_ext = A.shape[0], Bext.shape[1]
    share_mid, share_rad = shares if shares is not None else (np.zeros((m_ext, n)), np.zeros((m_ext, n)))
    gains = [np.zeros((m_ext, n))]
    if kmax is not None and np.any(kmax > 0) and m_ext:
        for rho in POLE_RADII:
            poles = rho * np.linspace(1.0, 0.5, n) if n > 1 else np.array([rho])
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    gains.append(-place_poles(A, Bext, poles).gain_matrix)
            except (ValueError, np.linalg.LinAlgError):
                continue
    out = []
    for K, T in ((K, T) for K in gains for T in _transforms(A + Bext @ K)):
        Ti, eta = _inverse_bound(T)
        if not np.isfinite(eta):
            continue
        z, outer, sup = _general_recursion(A + Bext @ K, T, Ti, eta, b, dev_const, dJ, dB, K + share_mid, share_rad,
                                           h0, H)
        if np.any(sup > (0.0 if kmax is None else kmax) * (1 + 1e-12)):
            continue
        out.append(_Boxes(K, T, z, outer, sup))
    return out


def growing_form(model, feedback=None) -> str:
    """Which form of the growing relation applies to ``model``, in words; why none does, as the error.

    Decided from the model alone, before any relation is built (``subsim check``): dynamics
    affine in (x, u); with a feedback share, the cancelling interface for ``f = f₀(x) + G u``;
    without one, a state Jacobian free of x (``f = A(u) x + g(u)``).

    Parameters
    ----------
    model : System or UncertainSystem
    feedback : sequence of float, optional
        The share of each input kept for the interface (None: no feedback).

    Returns
    -------
    str

    Raises
    ------
    ModelError
        Naming why no form applies.
    """
    uncertain = isinstance(model, UncertainSystem)
    nominal = model.nominal
    _check_output_is_state(nominal, nominal.n_states)
    if _nominal_affine_form(model, uncertain, nominal) is not None:
        return "dynamics affine in (x, u)"
    kmax = None if feedback is None else np.asarray(feedback, dtype=float).reshape(-1)
    cancel = _cancelling_interface(model, nominal, None, "auto", kmax, list(range(nominal.n_inputs)), [])
    if cancel is not None:
        if uncertain:
            vertex_model(model, need_gain=True)
        return "the cancelling interface of docs/method.md §5.7 (f = f0(x) + G u)"
    if _enclosed_form(None, nominal, uncertain, []):
        feedback = kmax is not None and bool(np.any(kmax > 0))
        if not feedback and nominal.symbolic[0].free_of_state_in_jacobian(nominal.symbolic[1]):
            return "a state Jacobian free of x, without feedback (f = A(u) x + g(u))"
        X, U = nominal.state_space, nominal.input_space
        bounds = [nominal.symbolic[0].jacobian_enclosure(X.lower, X.upper, U.lower, U.upper, nominal.symbolic[1])]
        if feedback:
            bounds.append(nominal.symbolic[0].input_jacobian_enclosure(X.lower, X.upper, U.lower, U.upper,
                                                                       nominal.symbolic[1]))
        if all(np.all(np.isfinite(a)) for pair in bounds for a in pair):
            if feedback:
                return ("interval enclosures of ∂f/∂x and ∂f/∂u over X grown by the boxes, with the interface "
                        "u = û + K e (the boxes must settle within the horizon)")
            return ("an interval enclosure of a state-dependent Jacobian over X grown by the boxes, without "
                    "feedback (the boxes must settle within the horizon)")
    _linear_part(None, nominal, uncertain, kmax, [], nominal.n_states, nominal.n_inputs)  # raises with the reason
    raise AssertionError("unreachable")


def _cancelling_interface(model, nominal, form, interface: str, kmax, ext: list, internal: list):
    """The cancelling interface the relation uses, or None (docs/method.md §5.7).

    "auto" uses it only where the dynamics are not affine in (x, u) and it applies; "cancel"
    refuses, naming why, where it does not.
    """
    if interface == "none" or (interface == "auto" and form is not None):
        return None
    why = None
    if internal:
        why = "a cancelling interface for a subsystem with internal inputs is not supported"
    elif kmax is None or not np.any(kmax > 0):
        why = "the cancelling interface needs a share of the input range (feedback) to act in"
    elif nominal.symbolic is None:
        why = "the cancelling interface needs symbolic dynamics"
    if why is None:
        try:
            return CancellingInterface(*nominal.symbolic, ext)
        except ModelError as exc:
            why = str(exc)
    if interface == "cancel":
        raise ModelError(why, argument="interface")
    return None


def _nonaffine_deviation(model, uncertain: bool, grid: Grid, pts, m: int, n: int, ext: list, split: _Split):
    """``(dev_const, dJ, dB)`` of an uncertain model whose offset γ = f(θ) − f(θ̂) is affine in x.

    The structure :func:`~subsim.coupling.parametric.vertex_model` checks makes ``∂γ/∂x`` and
    ``∂γ/∂u`` constant in (x, u) and extreme at the vertices of Θ: they are read at one
    point, at every vertex. With dynamics levels the constant part is each sub-box's, about
    its centre (the abstraction's mean there), and the parts in e stay about θ̂.
    """
    if not uncertain:
        return np.zeros(n), np.zeros((n, n)), np.zeros((n, len(ext)))
    vm = vertex_model(model, need_gain=True)
    hull = np.array([[grid.axis_centers(d)[[0, -1]] for d in range(n)]]).transpose(0, 2, 1)
    dev_const = np.zeros(n)
    for part in split.parts(model):
        lo, hi = deviation_hull(part, hull, pts, np.zeros(n), np.zeros(m), split.mean_residual)
        dev_const = np.maximum(dev_const, np.maximum(np.abs(lo), np.abs(hi)).max(axis=(0, 1, 2)))
    dyn = model.dynamics
    x0, u0 = model.nominal.state_space.center[None], np.zeros((1, m))
    theta0 = model.dynamics_theta(model.parameters.nominal)
    J0, G0 = dyn.jacobian(x0, u0, theta0)[0], dyn.input_gain(theta0)
    dJ, dB = np.zeros((n, n)), np.zeros((n, len(ext)))
    for theta in vm.vertices:
        th = model.dynamics_theta({**model.parameters.nominal, **theta})
        dJ = np.maximum(dJ, np.abs(dyn.jacobian(x0, u0, th)[0] - J0))
        dB = np.maximum(dB, np.abs(dyn.input_gain(th) - G0)[:, ext])
    return dev_const, dJ * (1 + _OUTWARD), dB * (1 + _OUTWARD)


#: Times the enclosure of ∂f₀/∂x is widened to the states the boxes reach before giving up.
MARGIN_STEPS = 8


def _cancelled_boxes(model, uncertain: bool, nominal, cancel: CancellingInterface, grid: Grid, subcells: int, pts,
                     m: int, n: int, ext: list, internal: list, h_int, h0, H: int, kmax, widths, domain: Box | None,
                     split: _Split):
    """The boxes of the cancelled error dynamics ``e⁺ = ((I − GG⁺) J(ξ) + G K) e + β + d``.

    J(ξ) is enclosed over the state space (cut to the domain) widened by the last box (ξ lies
    between x̂ ∈ X and x); the enclosure and the boxes are recomputed until the boxes fit the
    widening.
    """
    sym, theta = nominal.symbolic
    Bext = cancel.gain[:, ext]
    P, pinv = cancel.projection, cancel.pinv
    b = residual_halfwidths(grid.widths, subcells)
    dev_const, dJ_par, dB = _nonaffine_deviation(model, uncertain, grid, pts, m, n, ext, split)
    X, U = _within(nominal.state_space, domain), nominal.input_space
    margin = np.zeros(n)
    for _ in range(MARGIN_STEPS):
        lo, hi = sym.jacobian_enclosure(X.lower - margin, X.upper + margin, U.lower, U.upper, theta)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ModelError("∂f0/∂x cannot be bounded over the states the relation reaches (an unbounded "
                             "enclosure): the cancelling interface does not apply", argument="model")
        mid = 0.5 * (lo + hi)
        rad = np.maximum(hi - mid, mid - lo) * (1 + _OUTWARD)
        A = P @ mid
        spread = np.abs(P) @ rad + dJ_par + cancel.projection_rounding(lo, hi)
        b_round = b + cancel.correction_rounding(X.lower - margin, X.upper + margin, U.lower, U.upper)
        shares = (-pinv @ mid, np.abs(pinv) @ rad)
        found = [c for c in [_searched_candidate(A, Bext, b_round, dev_const, spread, dB, shares, h0, H, kmax, widths),
                             *_transformed_candidates(A, Bext, b_round, dev_const, spread, dB, shares, h0, H, kmax,
                                                      widths)] if c is not None]
        if not found:
            raise ModelError(f"the cancelling interface needs more of the input than the share {kmax.tolist()} "
                             "reserves for it: reserve more (feedback), refine the grid or shorten the horizon",
                             argument="feedback")
        best = min(found, key=lambda c: c.cost(widths))
        reach = best.outer[-1]
        if not np.all(np.isfinite(reach)):
            break
        if np.all(reach <= margin):
            # every candidate whose boxes stay within the widening the enclosure was taken over
            return [c for c in found if np.all(c.outer[-1] <= margin)], b_round, dev_const
        margin = 1.25 * reach
    raise ModelError(f"the enclosure of ∂f0/∂x over the states the boxes reach grows with the boxes within the "
                     f"horizon of {H} steps (they blow up): shorten the horizon, refine the grid or use a "
                     "stationary relation", argument="horizon")


def _searched_candidate(A, Bext, b, dev_const, dJ, dB, shares, h0, H: int, kmax, widths) -> _Boxes | None:
    """The gain found by Nelder–Mead for boxes in x itself (T = I), or None where it breaks the share."""
    n, m_ext = A.shape[0], Bext.shape[1]
    share_mid, share_rad = shares
    eye = np.eye(n)

    def evaluate(kvec):
        K = kvec.reshape(m_ext, n)
        z, outer, sup = _general_recursion(A + Bext @ K, eye, eye, 0.0, b, dev_const, dJ, dB, K + share_mid,
                                           share_rad, h0, H)
        return _Boxes(K, None, z, outer, sup)

    def cost(kvec):
        boxes = evaluate(kvec)
        over = float(np.sum(np.maximum(boxes.sup / np.maximum(kmax, 1e-300) - 1, 0)))
        return boxes.cost(widths) + 1e3 * over

    k0 = -share_mid.reshape(-1)  # K = G⁺J̄ leaves the interface's linear part zero: a start that fits
    res = minimize(cost, k0, method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000,
                                                            "maxfev": 8000})
    for kvec in (res.x, k0, np.zeros_like(k0)):
        boxes = evaluate(kvec)
        if np.all(boxes.sup <= kmax * (1 + 1e-12)) and np.all(np.isfinite(boxes.outer)):
            return boxes
    return None


def _check_output_is_state(nominal, n: int) -> None:
    """Refuse an output map other than y = x: the boxes bound the state error, and the labels read it.

    A reduced model (docs/method.md §5.8) is refused too: its relations must carry the
    reduction's ε per step, which the growing boxes do not yet.
    """
    if getattr(nominal, "reduction_relation", None) is not None:
        raise ModelError("a growing relation is not composed with a model-order reduction yet: use relation = "
                         "\"stationary\"", argument="model")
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


def _enclosed_form(form, nominal, uncertain: bool, internal: list) -> bool:
    """Whether the error dynamics are ``J e`` with J in interval enclosures of the Jacobians.

    For known symbolic dynamics without internal inputs that are not affine in (x, u): with
    ``u = û + K e`` the error is ``e⁺ = f(x, û + K e) − f(x̂, û)``, row by row
    ``∇ₓf_i(ξ_i, ζ_i)·e + ∇ᵤf_i(ξ_i, ζ_i)·K e`` with (ξ_i, ζ_i) on the segment from (x̂, û)
    to (x, û + K e) (the mean value theorem; K = 0 without feedback).
    """
    return form is None and not uncertain and nominal.symbolic is not None and not len(internal)


def _linear_part(form, nominal, uncertain: bool, kmax, internal: list, n: int, m: int, margin=None, grid=None,
                 pts=None, domain: Box | None = None):
    """``(A, B, spread, input_spread)``: the linear part of the error dynamics and the spreads around it.

    The spreads are zero except for the enclosed form (:func:`_enclosed_form`): ``∂f/∂x`` and
    ``∂f/∂u`` lie in their interval enclosures over the points the segments can reach; the
    midpoints are the linear part, the half-widths enter the recursion like a parametric
    deviation (``spread`` times |e|, ``input_spread`` times |K e|). Where ∂f/∂x is free of x
    and there is no feedback (``f = A(u) x + g(u)``) the enclosure is over X × U whatever the
    boxes; otherwise it is over X grown by ``margin`` (at least the largest box of the
    horizon: x̂ lies in X and |x − x̂| ≤ h_t), which the caller iterates. The inputs are U,
    grown to the abstract inputs ± the feedback bounds (the inputs the interface applies).
    The enclosure holds only for abstract inputs inside U and cell centres inside X: a grid
    over a larger box widens the domain to it, and inputs outside U are refused. With a
    ``domain`` (x stays in it) ξ lies in X cut to the domain, grown by the margin.
    """
    spread, input_spread = np.zeros((n, n)), np.zeros((n, m))
    if _enclosed_form(form, nominal, uncertain, internal):
        sym, theta = nominal.symbolic
        X, U = nominal.state_space, nominal.input_space
        if pts is not None and not np.all(U.contains(np.asarray(pts, dtype=float))):
            raise ModelError("the abstract inputs must lie in the input space: the Jacobian is enclosed over U",
                             argument="inputs")
        pad = 0.0 if margin is None else np.asarray(margin, dtype=float)
        lower, upper = X.lower, X.upper
        if grid is not None:  # the cell centres lie in the grid's box
            lower, upper = np.minimum(lower, grid.box.lower), np.maximum(upper, grid.box.upper)
        if domain is not None:
            cut = _within(Box(lower, upper), domain)
            lower, upper = cut.lower, cut.upper
        u_lower, u_upper = U.lower, U.upper
        if pts is not None and kmax is not None:  # no internal inputs: kmax has one bound per input
            # the gain is accepted with |K e| up to k (1 + 1e-12): the box covers that slack too
            reach = np.asarray(kmax, dtype=float) * (1 + 1e-9)
            u_lower = np.minimum(u_lower, np.asarray(pts).min(axis=0) - reach)
            u_upper = np.maximum(u_upper, np.asarray(pts).max(axis=0) + reach)
        lo, hi = sym.jacobian_enclosure(lower - pad, upper + pad, u_lower, u_upper, theta)
        feedback = kmax is not None and bool(np.any(kmax > 0)) and m > 0
        if feedback:
            ulo, uhi = sym.input_jacobian_enclosure(lower - pad, upper + pad, u_lower, u_upper, theta)
        else:
            ulo = uhi = np.zeros((n, m))
        if all(np.all(np.isfinite(a)) for a in (lo, hi, ulo, uhi)):
            mid, umid = 0.5 * (lo + hi), 0.5 * (ulo + uhi)
            spread = np.maximum(hi - mid, mid - lo) * (1 + _OUTWARD)
            input_spread = np.maximum(uhi - umid, umid - ulo) * (1 + _OUTWARD)
            form = (mid, umid, None)
    if form is None:
        raise ModelError("growing relations need dynamics affine in (x, u) at the nominal parameters; or, with "
                         "feedback, dynamics affine in the input with a constant input matrix, f = f0(x) + G u (the "
                         "cancelling interface); or known symbolic dynamics whose Jacobians (in x, and in u with "
                         "feedback) have finite interval enclosures over X and U", argument="model")
    return np.asarray(form[0], dtype=float), np.asarray(form[1], dtype=float), spread, input_spread


def _initial_box(initial, grid: Grid, n: int) -> np.ndarray:
    """``h_0``: the given one, or half a cell widened a little (every state is then related to its own cell)."""
    h0 = 0.5 * grid.widths * (1 + 1e-9) if initial is None else np.array(as_float_array(initial, "initial",
                                                                                          shape=(n,)))
    if np.any(h0 <= 0):
        raise ModelError(f"initial must be positive on every axis, got {h0.tolist()}", argument="initial")
    return h0


def _parametric_deviation(model, uncertain: bool, grid: Grid, pts, m: int, n: int, ext: list, internal: list,
                          h_int, A, B, state_spread, domain: Box | None, split: _Split):
    """``(dev_const, dJ, dB)``: the parametric deviation's constant part over Θ (each sub-box's about its
    centre, with dynamics levels) and the inputs, and its parts linear in |e| and in |Ke| (for a known
    model: the spread of ∂f/∂x around A, and none).

    Without a domain the deviation is taken at x̂ (every cell centre) and its change to x,
    ``(A_θ − Â) e``, enters as ``dJ |e|``. With one it is taken at x itself, over the domain
    (x stays in it while the relation matters), and ``dJ`` keeps only the input spread.
    """
    dev_const, dJ, dB = np.zeros(n), state_spread, np.zeros((n, len(ext)))
    if not uncertain:
        return dev_const, dJ, dB
    hull = np.array([[grid.axis_centers(d)[[0, -1]] for d in range(n)]]).transpose(0, 2, 1) if domain is None \
        else np.array([[domain.lower, domain.upper]])
    spread_int = np.where(np.isin(np.arange(m), internal), h_int, 0.0)
    dyn, box = model.dynamics, model.parameters
    A0, B0 = A, B
    for part in split.parts(model):
        lo, hi = deviation_hull(part, hull, pts, np.zeros(n), spread_int, split.mean_residual)
        dev = np.maximum(np.abs(lo), np.abs(hi)).max(axis=(0, 1, 2))
        if part is not model:
            # a sub-box's hull spreads the internal inputs' part about its centre θ_ℓ, and the step from x̂
            # to x at θ_ℓ (with a domain) is A_ℓ e: both about θ̂ as the recursion needs them
            f = dyn.affine_form(part.dynamics_theta(part.parameters.nominal))
            if f is None:
                raise ModelError("growing relations need dynamics affine in (x, u) at every level of Θ",
                                 argument="model")
            dev = dev + np.abs(f[1] - B0) @ spread_int
            if domain is not None:
                dJ = np.maximum(dJ, np.abs(f[0] - A0))
        dev_const = np.maximum(dev_const, dev)
    for theta in box.vertices([p for p in dyn.parameter_names if p in box.uncertain]) or [box.nominal]:
        f = dyn.affine_form(model.dynamics_theta(theta))
        if f is None:
            raise ModelError("growing relations need dynamics affine in (x, u) at every vertex of Θ",
                             argument="model")
        if domain is None:
            dJ = np.maximum(dJ, np.abs(f[0] - A0))
        dB = np.maximum(dB, np.abs(f[1] - B0)[:, ext])
    return dev_const, dJ, dB


def _within(box: Box, domain: Box | None) -> Box:
    """``box`` cut to ``domain`` (where they meet on every axis; else ``box``: the cut would be empty)."""
    if domain is None:
        return box
    lower, upper = np.maximum(box.lower, domain.lower), np.minimum(box.upper, domain.upper)
    return Box(lower, upper) if np.all(lower <= upper) else box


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
