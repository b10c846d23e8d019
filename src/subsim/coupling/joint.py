r"""One coupling for grid and parameters (docs/method.md §5.4, beyond the paper).

Transitivity (docs/method.md §5.3) relates the grid abstraction of the nominal model to every
model in Θ in two steps and pays the whole parametric deviation in δ1, with ε1 = 0.
Here the abstraction is related to each model in Θ directly. With the interface
``u = û + K e`` and component k of the true noise paired with component k of the
nominal one, the error ``e = x − x̂`` between the true state and the grid point obeys

.. math:: e^+ = (\hat A + \hat B K - F)\, e + \beta + d_k - s_k,
          \qquad \hat w = w + F e + s_k,

with β the abstraction's residual (plus the nominal linearisation remainder) and
``d_k = γ(x, u; θ) + μ_k(θ) − μ̂_k`` the parametric deviation. The relation
``R = {eᵀDe ≤ ε²}`` and K are those of one solve (the controller implements them), while
F and the shift ``s_k`` may depend on θ, x̂ and û: they appear in the proof only. Per
axis, the part ``c ⊙ d_k`` of the deviation is *carried* (added to the residual box, so
the ε-slack of the relation absorbs it) and the rest ``(1 − c) ⊙ d_k`` is *paid* by the
noise shift. δ is one overlap of the summed shift (docs/method.md §5.1 formula),

.. math:: \delta(\hat x, \hat u) = 1 - \sum_k O_k\bigl(\pi_k^{\min}, \hat\pi_k,\;
          r_F + \max \lVert L_k^{-1} (1 - c) \odot d_k \rVert\bigr).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence

import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import ndtr

from ..abstraction.grid import Grid, InputSet, residual_halfwidths
from ..errors import InfeasibleCouplingError, ModelError
from ..models.uncertain import UncertainSystem
from .nonlinear import region_pieces, region_setup
from .certificate import Certification
from .gridding import ADVICE, gridding_coupling, split_precision
from .gridding_pieces import certify_pieces
from .gridding_program import validated_problem
from .mixture import robust_coupling_delta
from .parametric import parametric_delta, vertex_model
from .relation import Relation
from .report import CouplingReport

__all__ = ["joint_relation", "joint_epsilon_min", "deviation_hull"]


def _box_vertices(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """All 2ⁿ vertices of the box [lo, hi] (..., n) -> (..., 2ⁿ, n)."""
    n = lo.shape[-1]
    signs = np.array(list(itertools.product((0.0, 1.0), repeat=n)))
    return lo[..., None, :] + signs * (hi - lo)[..., None, :]


def deviation_hull(model: UncertainSystem, hulls: np.ndarray, inputs: np.ndarray, error_box: np.ndarray,
                   input_spread: np.ndarray, mean_residual: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""Box hull of the parametric deviation ``d_k`` per region, input and noise component.

    Parameters
    ----------
    model : UncertainSystem
        Symbolic dynamics for which vertex enumeration is exact (checked by
        :func:`~subsim.coupling.parametric.vertex_model`).
    hulls : ndarray of shape (p, 2, n)
        Per region, the box of its grid points x̂.
    inputs : ndarray of shape (U, m)
        The abstract inputs û.
    error_box : ndarray of shape (n,)
        Bounds ``|e_d| ≤ ε_d`` on the error over the relation set.
    input_spread : ndarray of shape (m,)
        Bounds on how far the applied input may differ from û per component (the
        feedback share ``|K e|``, plus the half-spacing of internal-input levels).
    mean_residual : ndarray of shape (K, n), optional
        With mean levels (:func:`~subsim.coupling.levels.mean_levels`): the bound on
        each component's mean deviation from its nearest level, which then replaces
        ``μ_k(θ) − μ̂_k`` (the box of a sum lies in the sum of the boxes).

    Returns
    -------
    lower, upper : ndarray of shape (p, U, K, n)

    Notes
    -----
    ``d_k = γ(x̂, û; θ) + J_θ e + B_θ η + μ_k(θ) − μ̂_k`` with ``J_θ`` the change of the
    state Jacobian and ``B_θ`` of the input gain (both constant under the structure
    :func:`vertex_model` checks) and ``η`` the input's deviation from û. The constant
    part is affine in the transformed parameters and in x̂, so its extremes are at the
    vertices of Θ times the corners of the region; the e- and η-parts are bounded per
    axis by ``Σ_j |J_θ|_dj ε_j + Σ_j |B_θ|_dj η_j``, convex in the parameters, so its
    maximum is at a vertex too. The nominal θ̂ gives d = 0, which the hull therefore
    contains.
    """
    spread = np.asarray(input_spread, dtype=float)
    vm = vertex_model(model, need_gain=bool(np.any(spread > 0)))
    dyn, box = vm.dynamics, vm.box
    nominal = box.nominal
    nominal_noise = model.noise.at(nominal)
    p, n = hulls.shape[0], hulls.shape[2]
    U = inputs.shape[0]
    if vm.state_free:
        corners = hulls.mean(axis=1)[:, None, :]  # (p, 1, n)
    else:
        corners = _box_vertices(hulls[:, 0], hulls[:, 1])  # (p, 2ⁿ, n)
    c = corners.shape[1]
    x = np.repeat(corners.reshape(-1, n), U, axis=0)
    u = np.tile(inputs, (p * c, 1))
    th_nom = model.dynamics_theta(nominal)
    f_nom = dyn(x, u, th_nom).reshape(p, c, U, n)
    J_nom = None if vm.state_free else dyn.jacobian(x, u, th_nom).reshape(p, c, U, n, n)[:, 0]
    B_nom = dyn.input_gain(th_nom) if np.any(spread > 0) and vm.dynamics_parameters else None
    K = nominal_noise.n_components
    lower = np.full((p, U, K, n), np.inf)
    upper = np.full((p, U, K, n), -np.inf)
    for theta in vm.vertices or [nominal]:
        th = model.dynamics_theta(theta)
        gamma = dyn(x, u, th).reshape(p, c, U, n) - f_nom
        shift = model.noise.means_at(theta) - nominal_noise.means if mean_residual is None else np.zeros((K, n))
        centre = gamma[:, :, :, None, :] + shift[None, None, None]  # (p, c, U, K, n)
        rho = np.zeros((p, U, n))
        if J_nom is not None:
            dJ = dyn.jacobian(x, u, th).reshape(p, c, U, n, n)[:, 0] - J_nom
            rho = rho + np.abs(dJ) @ np.asarray(error_box, dtype=float)
        if B_nom is not None:
            rho = rho + (np.abs(dyn.input_gain(th) - B_nom) @ spread)[None, None, :]
        rho = rho[:, None, :, None, :]
        lower = np.minimum(lower, np.min(centre - rho, axis=1))
        upper = np.maximum(upper, np.max(centre + rho, axis=1))
    if mean_residual is not None:
        lower, upper = lower - mean_residual, upper + mean_residual
    return lower, upper


def split_inputs(inputs, external, input_halfwidths, feedback):
    """``(points, m, external, internal, internal half-spacings, feedback bounds, adversarial)``.

    ``inputs`` is an :class:`~subsim.abstraction.grid.InputSet` (its external components and
    adversarial levels then win over ``external``) or the input vectors (adversarial None:
    :meth:`Certification.of` derives it from their order).
    """
    adversarial = None
    if isinstance(inputs, InputSet):
        inputs, external, adversarial = inputs.points, inputs.external, inputs.adversarial
    pts = np.atleast_2d(np.asarray(inputs, dtype=float))
    m = pts.shape[1]
    ext = list(range(m)) if external is None else [int(i) for i in external]
    internal = [i for i in range(m) if i not in ext]
    h = np.zeros(m) if input_halfwidths is None else np.asarray(input_halfwidths, dtype=float)
    kmax = None if feedback is None else np.asarray(feedback, dtype=float).reshape(-1)
    return pts, m, ext, internal, h, kmax, adversarial


def _base_pieces(model: UncertainSystem, grid: Grid, subcells: int, error_box: np.ndarray, regions, pts: np.ndarray,
                 internal: list, half_internal: np.ndarray, feedback: bool):
    """Nominal linear pieces: A, B (full input), base residual, region hulls, piece of each cell, internal term.

    The base residual includes the internal inputs' term: per region and axis, a bound on
    ``|f(x̂, û, v) − f(x̂, û, v̂)|`` for every grid point x̂ of the region, level v̂ and
    internal input v within the half-spacing of it (:func:`_internal_term`).
    """
    dyn = model.dynamics
    theta = model.dynamics_theta(model.parameters.nominal)
    form = dyn.affine_form(theta)
    regions_given = regions is not None and any(int(k) > 1 for k in np.atleast_1d(regions))
    gain = None
    u_lower, u_upper = _input_box(model.input_space, pts, internal, half_internal)
    if form is not None and not regions_given:
        A, B, _ = form
        gain = B
        base = residual_halfwidths(grid.widths, subcells)[None]
        hulls = np.array([[grid.axis_centers(d)[[0, -1]] for d in range(grid.dim)]]).transpose(0, 2, 1)
        A, B, piece = A[None], B[None], np.zeros(grid.n_cells, dtype=np.int64)
    else:
        # the state Jacobian is enclosed over every input the model may see, internal ones
        # anywhere within the half-spacing of a level included
        setup = region_setup(dyn, theta, grid, subcells, u_lower, u_upper, regions)
        pieces = region_pieces(setup, error_box)
        A, base, hulls, piece = pieces["A"], pieces["residual"], setup.hull, setup.piece_of_cell
        gain = dyn.input_gain(theta)
        if gain is None and feedback:
            raise ModelError("inputs must enter with a constant gain for the coupling with feedback "
                             "(df/du must not depend on x or u)", argument="feedback")
        if gain is not None:
            B = np.broadcast_to(gain, (len(hulls),) + gain.shape)
        else:
            # without feedback the external inputs cancel (the same û on both sides), so B's
            # external columns are never used; the internal ones are enclosed below
            mid = np.broadcast_to(0.5 * (model.input_space.lower + model.input_space.upper), (len(hulls), dyn.m))
            B = dyn.input_jacobian(hulls.mean(axis=1), mid, theta)
    term = np.zeros((len(hulls), grid.dim))
    if internal and gain is not None:
        # a constant gain: f(x̂, û, v) − f(x̂, û, v̂) = B_int (v − v̂) exactly
        term = np.abs(B[:, :, internal]) @ half_internal[internal]
        base = base + term
    elif internal:
        term = _internal_term(dyn, theta, hulls, u_lower, u_upper, internal, half_internal)
        base = np.nextafter(base + term, np.inf)
    return np.asarray(A), np.asarray(B), np.asarray(base), np.asarray(hulls), piece, term


def _input_box(space, pts: np.ndarray, internal: list, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The input space U, widened on the internal axes to every value within the half-spacing of a level."""
    lo, hi = np.array(space.lower, dtype=float), np.array(space.upper, dtype=float)
    if internal:
        lv = pts[:, internal]
        lo[internal] = np.minimum(lo[internal], np.nextafter(lv.min(axis=0) - half[internal], -np.inf))
        hi[internal] = np.maximum(hi[internal], np.nextafter(lv.max(axis=0) + half[internal], np.inf))
    return lo, hi


def _internal_term(dyn, theta, hulls: np.ndarray, u_lower: np.ndarray, u_upper: np.ndarray, internal: list,
                   half: np.ndarray) -> np.ndarray:
    r"""Per region, ``Σ_j sup |∂f_d/∂v_j| h_j``: how far an internal input's distance from its level moves f.

    For an input gain that depends on the state or the input (:meth:`SymbolicDynamics.input_gain`
    is None). ``f(x̂, û, v) − f(x̂, û, v̂) = ∫₀¹ ∂f/∂v(x̂, û, v̂ + t (v − v̂)) dt · (v − v̂)``
    with ``|v − v̂| ≤ h``; x̂ is a grid point of the region (in its hull of cell centres)
    and the segment from v̂ to v lies in the widened input box, so the sup of ``|∂f/∂v|``
    over hull × box, from the interval enclosure of ``∂f/∂u`` (mpmath intervals, rounded
    outward), bounds the integral per entry.
    """
    h = np.asarray(half, dtype=float)[internal]
    out = np.empty((len(hulls), hulls.shape[2]))
    for r, (lo_x, hi_x) in enumerate(hulls):
        lo, hi = dyn.input_jacobian_enclosure(lo_x, hi_x, u_lower, u_upper, theta)
        sup = np.maximum(np.abs(lo), np.abs(hi))[:, internal]
        if not np.all(np.isfinite(sup)):
            raise ModelError(f"the gain of the internal inputs, df/du, is unbounded on the region "
                             f"[{lo_x.tolist()}, {hi_x.tolist()}] × the internal inputs' range; restrict the "
                             "state space or use more regions", argument="model")
        # a dot of k non-negative terms is off by at most k units in the last place: 1e-12
        # covers it (then base + term is rounded up by the caller)
        out[r] = (sup @ h) * (1 + 1e-12)
    return out


def _setup(model, grid, inputs, subcells, epsilon, regions, feedback, external, input_halfwidths, carry):
    """Validated arguments, nominal pieces, deviation hulls and the design box (internal)."""
    if not isinstance(model, UncertainSystem):
        raise ModelError("the joint coupling relates an UncertainSystem to its nominal abstraction",
                         argument="model")
    n = model.n_states
    C = model.output_matrix
    if C is not None and not np.array_equal(np.asarray(C, dtype=float), np.eye(n)):
        raise ModelError("the joint coupling assumes y = x (the relation then lies in the box |e_d| <= "
                         "epsilon_d, which bounds the deviation independently of D)", argument="model")
    if not hasattr(model.dynamics, "affine_form"):
        raise ModelError("the joint coupling needs SymbolicDynamics", argument="model")
    radius, _, precision = split_precision(epsilon)
    error_box = np.full(n, radius) if precision is None else np.asarray(precision, dtype=float)
    if error_box.shape != (n,):
        raise ModelError(f"epsilon needs one precision per output axis ({n}), got {error_box.size}",
                         argument="epsilon")
    pts, m, ext, internal, h, kmax, adversarial = split_inputs(inputs, external, input_halfwidths, feedback)
    spread = h.copy()
    if kmax is not None:
        spread[ext] += kmax
    cert = Certification.of(model, grid, pts, subcells, feedback=kmax, external=ext, adversarial=adversarial)
    A, B, base, hulls, piece, internal_term = _base_pieces(model, grid, subcells, error_box, regions, pts,
                                                           internal, h, kmax is not None)
    p, U = A.shape[0], pts.shape[0]
    dlo, dhi = deviation_hull(model, hulls, pts, error_box, spread)  # (p, U, K, n)
    rlo, rhi = dlo.min(axis=2), dhi.max(axis=2)  # residual hull over components, (p, U, n)
    chol = np.unique(model.nominal.noise.cholesky, axis=0)
    weights = None if precision is None else error_box / radius
    st = dict(radius=radius, precision=precision, error_box=error_box, pts=pts, m=m, ext=ext, h=h,
              kmax=kmax, cert=cert, A=A, B=B, base=base, piece=piece, p=p, U=U, dlo=dlo, dhi=dhi,
              rlo=rlo, rhi=rhi, chol=chol, weights=weights, internal_term=internal_term)
    if isinstance(carry, str) and carry == "auto":
        c_design = _largest_carry(st, n)
    else:
        c_design = np.broadcast_to(np.asarray(carry, dtype=float), (n,)).copy()
        if np.any((c_design < 0) | (c_design > 1)):
            raise ModelError(f"carry must lie in [0, 1] per axis, got {c_design.tolist()}", argument="carry")
    st["c_design"] = c_design
    st["center"], st["half"], st["eps_min"] = _design_box(st, c_design)
    return st


#: With ``carry="auto"`` the design box may use at most this share of the radius, so that
#: the relation keeps room to contract (at the limit the LMI has no slack left).
CARRY_ROOM = 0.9


def _design_box(st: dict, c: np.ndarray):
    """Residual box of the design solve carrying ``c`` of the worst deviation per region, and its ε limit."""
    Hlo, Hhi = st["rlo"].min(axis=1), st["rhi"].max(axis=1)
    center = c * (Hlo + Hhi) / 2
    half = st["base"] + c * (Hhi - Hlo) / 2
    eps_min = validated_problem(st["A"], st["B"][:, :, st["ext"]], half, st["chol"], None, st["kmax"], center,
                        st["weights"]).eps_min()
    return center, half, eps_min


def _largest_carry(st: dict, n: int) -> np.ndarray:
    """The largest uniform carry whose design box fits in :data:`CARRY_ROOM` of the radius (bisection)."""
    room = CARRY_ROOM * st["radius"]
    if _design_box(st, np.ones(n))[2] <= room:
        return np.ones(n)
    lo, hi = 0.0, 1.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if _design_box(st, np.full(n, mid))[2] <= room:
            lo = mid
        else:
            hi = mid
    return np.full(n, lo)


def joint_epsilon_min(model: UncertainSystem, grid: Grid, inputs, subcells: int, *, regions=None,
                      feedback=None, external=None, input_halfwidths=None, carry=1.0, direction=None,
                      iterations: int = 60) -> float:
    """Smallest radius ε for which :func:`joint_relation` can be feasible.

    The residual box grows with ε (the nominal remainder and the parametric deviation
    over the relation set), so the limit is the smallest fixed point of
    ``ε = ε_min(ε)``, found by iterating from below as for
    :func:`~subsim.coupling.nonlinear.nonlinear_epsilon_min`. ``direction`` gives the
    per-axis proportions of a vector ε (default: scalar ε). Returns ``inf`` if the
    iteration diverges.

    Parameters
    ----------
    model : UncertainSystem
        As for :func:`joint_relation`.
    grid : Grid
        The abstraction's grid.
    inputs : InputSet, or array_like of shape (U, m)
        Abstract input vectors.
    subcells : int
        Sub-cell snapping factor s.
    regions, feedback, external, input_halfwidths
        As for :func:`joint_relation`.
    carry : float or array_like of shape (n,), default 1.0
        Fraction per axis of the parametric deviation carried in the residual box.
    direction : array_like of shape (n,), optional
        Per-axis proportions of a vector ε (default: scalar ε).
    iterations : int, default 60
        Cap on the fixed-point iterations.
    """
    w = None if direction is None else np.asarray(direction, dtype=float) / np.max(direction)

    def limit(radius):
        eps = radius if w is None else radius * w
        return _setup(model, grid, inputs, subcells, eps, regions, feedback, external, input_halfwidths,
                      carry)["eps_min"]

    eps = limit(1e-9)
    for _ in range(iterations):
        nxt = limit(eps)
        if nxt <= eps * (1 + 1e-9):
            return float(max(eps, nxt))
        if not np.isfinite(nxt) or nxt > 1e6 * max(eps, 1e-12):
            return float("inf")
        eps = nxt
    return float(eps)


def joint_relation(model: UncertainSystem, grid: Grid, inputs, subcells: int, epsilon, *,
                   regions: Sequence[int] | None = None, feedback: Sequence[float] | None = None,
                   external: Sequence[int] | None = None, input_halfwidths=None, carry="auto",
                   tighten: bool = True, solver: str = "CLARABEL") -> tuple[Relation, CouplingReport]:
    r"""The relation of docs/method.md §5.4 between the grid abstraction of θ̂ and every model in Θ.

    Parameters
    ----------
    model : UncertainSystem
        Symbolic dynamics with output ``y = x``.
    grid : Grid
        The abstraction's grid.
    inputs : InputSet, or array_like of shape (U, m)
        Abstract input vectors (internal levels included for a network subsystem).
    subcells : int
        Sub-cell snapping factor s.
    epsilon : float or array_like of shape (n,)
        Precision ε, or one per output axis (docs/method.md §5.6).
    regions : sequence of int, optional
        Regions per axis of the piecewise linearisation (nonlinear f).
    feedback : array_like of shape (m_ext,), optional
        Bounds on ``|K e|`` per external input (the abstract inputs must leave that share
        of U free).
    external : sequence of int, optional
        Input components the controller sets (default all); the others are internal.
    input_halfwidths : array_like of shape (m,), optional
        Half-spacing of the internal-input levels (docs/method.md §7): every internal input the
        subsystem receives lies within it of a level. Its effect enters the residual as
        ``|B_int| h`` for a constant internal gain, and for a gain that depends on the
        state or the input as the sup of ``|∂f/∂v|`` over each region's grid points and
        the inputs (an interval enclosure), never as the gain at one point.
    carry : float, array_like of shape (n,), or "auto" (default)
        Fraction per axis of the parametric deviation carried in the residual box of the
        solve that fixes D and K (the rest is paid by the noise shift). "auto" takes the
        largest uniform fraction whose box fits in :data:`CARRY_ROOM` of ε (0 when only
        the abstraction's own residual fits). Per (region, input) the coupling then also
        tries paying all of it, and the transitive δ1 + δ2 at the same D and K, and keeps
        the smallest δ.
    tighten : bool, default True
        Search the smallest certified shift per (region, input); False keeps the design
        gain of each region (cheaper, still sound; the design search uses it for its
        surrogate).
    solver : str
        Conic solver.

    Returns
    -------
    relation : Relation
        Certified for the abstraction; δ of shape (1, U) or (N, U).
    report : CouplingReport
        The δ ranges (``delta``, ``delta_joint``, ``delta_transitive``, ``delta1``,
        ``delta2``), ``choices`` (how many (region, input) pairs each construction won), the
        design ``gridding`` coupling, and in ``details``: ``carry``, ``deviation`` (hull
        half-widths), ``epsilon_axes``, ``seconds``; with internal inputs also
        ``internal_residual`` (per region, the part of the residual half-widths that bounds
        ``|f(x̂, û, v) − f(x̂, û, v̂)|`` for v within the half-spacing of v̂).

    Raises
    ------
    ModelError
        If the model is not supported (not symbolic, y ≠ x, vertex enumeration not exact).
    InfeasibleCouplingError
        If ε is too small for the residual with the carried deviation; the message gives
        the smallest feasible ε.

    Notes
    -----
    Soundness (docs/soundness.md, "One coupling"): for every θ ∈ Θ, (x̂, x) ∈ R and β in
    the residual box, the error after one step lies in R on the coupled event, whose
    probability is at least ``1 − δ(x̂, û)``; F and s_k may depend on θ because the
    refined controller takes the best related cell and never samples the coupling.
    Every piece's invariance is re-checked in numpy (:func:`certify_pieces`). Because
    the transitive δ1 + δ2 at the same (D, ε, K) is one of the candidates, the returned δ
    is never above it.
    """
    start = time.perf_counter()
    st = _setup(model, grid, inputs, subcells, epsilon, regions, feedback, external, input_halfwidths, carry)
    n = model.n_states
    _check_feasible(st)
    design = gridding_coupling(st["A"], st["B"][:, :, st["ext"]], st["half"], st["chol"], epsilon,
                               feedback=st["kmax"], center=st["center"], solver=solver)
    # per (region, input): carry c_design, or pay everything (which is also the transitive δ2)
    options = [st["c_design"], np.zeros(n)]
    r_F = _certified_shifts(st, design, options, n, tighten, solver)
    best, joint = _joint_deltas(model, st, options, r_F, n)
    delta1, delta2, transitive, joint_cells = _transitive_candidate(model, grid, st, design, r_F, joint, n)
    delta = np.minimum(joint_cells, transitive)
    choices = _choices(best, len(options), np.broadcast_to(transitive < joint_cells, delta.shape))
    info = _joint_info(st, delta, joint, transitive, delta1, delta2, choices, start)
    K_rel = design.K if np.any(design.K) else None
    relation = st["cert"].with_gain(K_rel, n).seal(
        Relation(st["radius"], design.D, delta, K=K_rel, output_precision=st["precision"], info=info))
    details = {k: info[k] for k in ("carry", "epsilon_axes", "deviation", "internal_residual", "seconds") if k in info}
    return relation, CouplingReport("joint", info["why"], delta=delta, delta1=delta1, delta2=delta2, delta_joint=joint,
                                    delta_transitive=transitive, choices=choices, residual=design.info.get("residual"),
                                    gridding=design, details=details)


def _whitened_norms(Linv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``L_k⁻¹ z`` for z of shape (p, U, K, v, n), component k's factor on axis 2."""
    return np.einsum("kab,pukvb->pukva", Linv, z)


def _check_feasible(st: dict) -> None:
    """Refuse a radius the design box (the residual with the carried deviation) does not fit in."""
    if not st["radius"] > st["eps_min"]:
        raise InfeasibleCouplingError(
            f"no joint coupling exists for epsilon = {np.round(st['error_box'], 6).tolist()}: the residual box "
            f"with the carried parametric deviation (carry = {st['c_design'].tolist()}) needs a radius above "
            f"{st['eps_min']:.6g}; carry less of the deviation or {ADVICE}",
            epsilon=st["radius"], feasible_range=(st["eps_min"], float("inf")))


def _certified_shifts(st: dict, design, options: list, n: int, tighten: bool, solver: str) -> np.ndarray:
    """``r_F`` of shape (options, p, U): the certified shift of each (region, input) per carried share.

    One call certifies every (option, region, input) piece at the design's D and K, each
    with the residual box that carries that option's share of the deviation.
    """
    A, B, base, rlo, rhi, ext, p, U = (st[k] for k in ("A", "B", "base", "rlo", "rhi", "ext", "p", "U"))
    n_opt = len(options)
    blocks = []
    for c in options:
        blocks.append((np.repeat(A, U, axis=0), np.repeat(B[:, :, ext], U, axis=0),
                       (base[:, None, :] + c * (rhi - rlo) / 2).reshape(-1, n),
                       (c * (rlo + rhi) / 2).reshape(-1, n)))
    r_F, _ = certify_pieces(design, np.concatenate([b[0] for b in blocks]), np.concatenate([b[1] for b in blocks]),
                            np.concatenate([b[2] for b in blocks]), np.concatenate([b[3] for b in blocks]),
                            st["chol"], fallback=np.concatenate([np.repeat(design.F, U, axis=0)] * n_opt),
                            tighten=tighten, solver=solver)
    return r_F.reshape(n_opt, p, U)


def _joint_deltas(model: UncertainSystem, st: dict, options: list, r_F: np.ndarray, n: int):
    """``(best, joint)``: per (region, input), the option with the smallest δ and that δ, shapes (p, U)."""
    dlo, dhi = st["dlo"], st["dhi"]
    noise = model.nominal.noise
    Linv = np.array([solve_triangular(L, np.eye(n), lower=True) for L in noise.cholesky])  # (K, n, n)
    weight_min = model.noise.weight_vertices(model.parameters)
    deltas = []
    for o, c in enumerate(options):
        pay = _box_vertices((1 - c) * dlo, (1 - c) * dhi)  # (p, U, K, 2ⁿ, n)
        pay_r = np.linalg.norm(_whitened_norms(Linv, pay), axis=-1).max(axis=-1)  # (p, U, K)
        # an uncertified piece has r = inf, whose overlap is 0: δ = 1
        deltas.append(robust_coupling_delta(r_F[o][:, :, None] + pay_r, weight_min, noise.weights))
    deltas = np.array(deltas)  # (options, p, U)
    return np.argmin(deltas, axis=0), np.min(deltas, axis=0)


def _transitive_candidate(model: UncertainSystem, grid: Grid, st: dict, design, r_F: np.ndarray,
                          joint: np.ndarray, n: int):
    """``(delta1, delta2, transitive, joint_cells)``: the transitive construction at the same (D, ε, K).

    δ1 of docs/method.md §5.1 plus δ2 of the base box (the last option, which pays the
    whole deviation); the joint δ is spread to the cells where δ1 depends on the state.
    """
    K_full = np.zeros((st["m"], n))
    K_full[st["ext"]] = design.K
    delta1 = parametric_delta(model, grid.centers(), st["pts"], st["radius"], design.D, K=K_full,
                              input_halfwidths=st["h"])
    delta2 = np.where(np.isfinite(r_F[-1]), 1.0 - 2.0 * ndtr(-r_F[-1] / 2.0), 1.0)  # (p, U)
    if st["p"] == 1 and delta1.shape[0] == 1:
        joint_cells, delta2_cells = joint, delta2
    else:
        joint_cells, delta2_cells = joint[st["piece"]], delta2[st["piece"]]
    transitive = np.minimum(delta1 + delta2_cells, 1.0)
    return delta1, delta2, transitive, joint_cells


def _choices(best: np.ndarray, n_opt: int, won: np.ndarray) -> dict:
    """How many (region, input) pairs each option won, and how many (cell, input) pairs transitivity won."""
    names = ["carry", "pay"]
    choices = {names[o]: int(np.sum(best == o)) for o in range(n_opt)}
    choices["transitive_cells_inputs"] = int(np.sum(won))
    return choices


def _joint_info(st: dict, delta, joint, transitive, delta1, delta2, choices: dict, start: float) -> dict:
    """The relation's ``info``: the construction, the δ ranges, the carry, the deviation and the timing."""
    rlo, rhi, m, ext = st["rlo"], st["rhi"], st["m"], st["ext"]
    return {
        "coupling": "joint",
        "why": "docs/method.md §5.4: the parametric deviation enters the gridding coupling; per (region, input) "
               "the smallest δ of carrying it, paying it, and the transitive δ1 + δ2 at the same (D, K)",
        "delta_range": [float(delta.min()), float(delta.max())],
        "delta_joint_range": [float(joint.min()), float(joint.max())],
        "delta_transitive_range": [float(transitive.min()), float(transitive.max())],
        "delta1_range": [float(delta1.min()), float(delta1.max())],
        "delta2_range": [float(delta2.min()), float(delta2.max())],
        "choices": choices,
        "carry": st["c_design"].tolist(),
        "epsilon_axes": st["error_box"].tolist(),
        "deviation": {"lower": rlo.min(axis=(0, 1)).tolist(), "upper": rhi.max(axis=(0, 1)).tolist()},
        **({"internal_residual": st["internal_term"].tolist()} if any(i not in ext for i in range(m)) else {}),
        "seconds": time.perf_counter() - start,
    }
