"""The relation between the grid abstraction of a nominal model and every model of the class.

One entry point, :func:`relation_for`, over the constructions of DESIGN §5: the gridding
coupling alone for a known system, the joint coupling for grid and parameters (§5.4), or
the paper's transitive composition (§5.3).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..abstraction.grid import Grid, residual_halfwidths
from ..errors import InfeasibleCouplingError, ModelError
from ..models.system import LinearSystem, System
from ..models.uncertain import UncertainSystem
from .certificate import Certification
from .gridding import gridding_coupling
from .parametric import parametric_delta
from .relation import Relation

__all__ = ["relation_for", "COUPLINGS"]


def _distinct_cholesky(system: System) -> np.ndarray:
    return np.unique(system.noise.cholesky, axis=0)


COUPLINGS = ("joint", "transitive")


def relation_for(
    model: System | UncertainSystem,
    grid: Grid,
    inputs: np.ndarray,
    subcells: int,
    epsilon,
    *,
    regions: Sequence[int] | None = None,
    feedback: Sequence[float] | None = None,
    coupling: str = "joint",
    carry="auto",
    tighten: bool = True,
) -> tuple[Relation, dict]:
    """The relation between the grid abstraction of the nominal model and every model.

    For a known :class:`LinearSystem` this is the gridding relation (ε2, δ2) alone.
    For an :class:`UncertainSystem`:

    - ``coupling="joint"`` (default): one coupling for grid and parameters
      (:func:`~subsim.coupling.joint.joint_relation`, DESIGN §5.4), never worse than
      transitivity at the same (D, ε, K); if the model is outside what it supports
      (not symbolic, y ≠ x) the transitive construction is used and ``info["why"]``
      says why;
    - ``coupling="transitive"``: the paper's construction, ε = ε1 + ε2 with ε1 = 0,
      ``δ(x̂, û) = δ1(x̂, û) + δ2(x̂)`` (DESIGN §5.3).

    Only the grid geometry is needed, so this runs before the abstraction is built and
    an infeasible ε is reported at once.

    ``feedback`` (bounds on ``|K e|`` per input) lets the coupling use the
    interface ``u = û + K (x − x̂)``; the abstract inputs must then keep that share
    of the input range free (see :func:`abstract_inputs`). ``epsilon`` may hold one
    precision per output axis (DESIGN §5.6) for the joint coupling; ``carry`` is its
    share of the deviation carried in the residual and ``tighten=False`` skips its
    per-piece search for smaller shifts (cheaper, still sound).

    Returns
    -------
    relation : Relation
        Certified for the abstraction of ``model`` on ``grid`` with ``inputs``.
    info : dict
        ``coupling`` (which construction was used), ``why``, the δ ranges, and the
        gridding coupling.
    """
    from .joint import joint_relation
    from .nonlinear import nonlinear_gridding_coupling

    if coupling not in COUPLINGS:
        raise ModelError(f"coupling must be one of {COUPLINGS}, got {coupling!r}", argument="coupling")
    uncertain = model if isinstance(model, UncertainSystem) else None
    nominal = model.nominal
    cert = Certification.of(model, grid, inputs, subcells, feedback=feedback)
    why = "the model has no uncertain parameters: the gridding coupling alone" if uncertain is None else \
        "requested: the paper's construction (DESIGN §5.3)"
    if uncertain is not None and coupling == "joint":
        try:
            relation, info = joint_relation(uncertain, grid, inputs, subcells, epsilon, regions=regions,
                                            feedback=feedback, carry=carry, tighten=tighten)
            return relation, info
        except ModelError as exc:
            if isinstance(exc, InfeasibleCouplingError):
                raise
            why = f"the joint coupling does not apply ({exc}); transitive construction used"
    if np.ndim(epsilon) > 0:
        raise ModelError("a per-axis epsilon needs the joint coupling of an uncertain system", argument="epsilon")
    chol = _distinct_cholesky(nominal)
    residual = residual_halfwidths(grid.widths, subcells)
    if isinstance(nominal, LinearSystem):
        grid_coupling = gridding_coupling(nominal.A, nominal.B, residual, chol, epsilon,
                                          C=nominal.output_matrix, feedback=feedback)
        delta2 = np.array(grid_coupling.delta_max)
    elif getattr(nominal, "symbolic", None) is not None:
        dynamics, theta = nominal.symbolic
        grid_coupling, piece = nonlinear_gridding_coupling(
            dynamics, theta, grid, subcells,
            nominal.input_space.lower, nominal.input_space.upper, chol, epsilon,
            regions=tuple(regions or (1,) * grid.dim), C=nominal.output_matrix, feedback=feedback,
        )
        delta2 = np.asarray(grid_coupling.delta)[piece][:, None]
    else:
        raise ModelError(
            "subsim bounds the gridding coupling for linear systems and for symbolic dynamics; "
            "give the dynamics as SymbolicDynamics",
            argument="dynamics",
        )
    delta = delta2
    info = {"coupling": "gridding" if uncertain is None else "transitive", "why": why,
            "gridding": grid_coupling, "delta2_range": [float(delta2.min()), float(delta2.max())]}
    if uncertain is not None:
        delta1 = parametric_delta(uncertain, grid.centers(), inputs, epsilon, grid_coupling.D,
                                  K=grid_coupling.K)
        delta = np.minimum(delta1 + delta2, 1.0)
        info["delta1_range"] = [float(delta1.min()), float(delta1.max())]
    info["delta_range"] = [float(np.min(delta)), float(np.max(delta))]
    relation = cert.with_gain(grid_coupling.K, nominal.n_states).seal(
        Relation(grid_coupling.epsilon, grid_coupling.D, delta, K=grid_coupling.K,
                 info={"coupling": info["coupling"], "why": why}))
    return relation, info


