"""The relation between the grid abstraction of a nominal model and every model of the class.

Every construction of docs/method.md §5 plugs into one registry, :data:`CONSTRUCTIONS`, through one
interface over one :class:`CouplingSetup` (the model, the grid, the abstract inputs, the
sub-cells, the coupling regions, the feedback share and the internal inputs' half-spacing):

- ``floor(setup) -> (ε_min, how)``: the smallest ε at which the construction can be
  feasible, found without solving it (closed forms, interval enclosures);
- ``relate(setup, ε, **options) -> (relation, report)``: the certified relation and its
  :class:`~subsim.coupling.report.CouplingReport`.

The shipped constructions are ``"gridding"`` (a known system: the gridding coupling alone),
``"transitive"`` (the paper's ε = ε1 + ε2, δ = δ1 + δ2), ``"joint"`` (one coupling for grid
and parameters, §5.4) and ``"growing"`` (box relations that grow over a horizon, §5.5; ε is
not used). :func:`relation_for`, the design search, the local syntheses of a network and
``subsim check`` all go through :func:`relate` and :func:`floor`; a new construction is a
class with these two methods, registered with :func:`register`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..abstraction.grid import Grid, InputSet, residual_halfwidths
from ..errors import InfeasibleCouplingError, ModelError
from ..models.system import LinearSystem, System
from ..models.uncertain import UncertainSystem
from .cancelled import cancelled_epsilon_min, cancelled_gridding_coupling, exact_interface
from .certificate import Certification
from .gridding import feasible_epsilon_range, gridding_coupling
from .growing import growing_relation
from .interface import CancellingInterface
from .joint import joint_epsilon_min, joint_relation
from .levels import MeanLevels, ParameterLevels
from .nonlinear import nonlinear_epsilon_min, nonlinear_gridding_coupling
from .parametric import parametric_delta
from .relation import Relation
from .report import CouplingReport

__all__ = ["CouplingSetup", "CouplingReport", "CONSTRUCTIONS", "register", "relate", "floor", "relation_for",
           "growing_report", "COUPLINGS", "LEVEL_DETAILS"]

#: The keys of a growing relation's report details that say which levels of Θ it carries (method §5.9).
LEVEL_DETAILS = ("parameter_levels", "mean_levels", "mean_residual")

#: The couplings :func:`relation_for` offers an uncertain system by default; every name in
#: :data:`CONSTRUCTIONS` is accepted.
COUPLINGS = ("joint", "transitive")


@dataclass(frozen=True, eq=False)
class CouplingSetup:
    """What every relation construction is built over.

    Parameters
    ----------
    model : System or UncertainSystem
    grid : Grid
        The abstraction's grid.
    inputs : InputSet
        The abstract inputs: the controller's components (``external``) and, for a network
        subsystem, the adversarial levels of the internal inputs.
    subcells : int
        Sub-cell snapping factor s.
    regions : sequence of int, optional
        Coupling regions per axis (piecewise linearisation of a nonlinear model).
    feedback : sequence of float, optional
        Bounds on ``|K e|`` per external input (the interface share).
    input_halfwidths : array_like of shape (m,), optional
        Half-spacing of each internal input's levels (0 for external inputs).
    horizon : int, optional
        The horizon of a growing relation.
    region_widths : array_like of shape (n,), optional
        The scale a growing relation's growth is weighed against.
    mean_levels : MeanLevels, optional
        Levels of the uncertain noise means the abstraction is robust over (docs/method.md
        §5.9); only a construction that carries them (``carries_levels``) accepts them.
    parameter_levels : ParameterLevels, optional
        Sub-boxes of Θ whose centres' models the abstraction is robust over (docs/method.md
        §5.9); likewise.
    """

    model: System | UncertainSystem
    grid: Grid
    inputs: InputSet
    subcells: int
    regions: tuple | None = None
    feedback: tuple | None = None
    input_halfwidths: np.ndarray | None = None
    horizon: int | None = None
    region_widths: np.ndarray | None = None
    mean_levels: MeanLevels | None = None
    parameter_levels: ParameterLevels | None = None

    def __post_init__(self):
        if not isinstance(self.inputs, InputSet):
            raise ModelError(f"inputs must be an InputSet, got {type(self.inputs).__name__}", argument="inputs")
        if len(self.inputs.external) < self.inputs.points.shape[1] and self.input_halfwidths is None:
            # an internal input is only known to lie near its level: without the half-spacing the
            # residual would leave out |B| h and the relation would claim too much
            raise ModelError("inputs with internal components need input_halfwidths (the half-spacing of their "
                             "levels); a network subsystem's setup comes from local_synthesis", argument="inputs")
        # what every construction's certificate will check (a recordable model, inputs that leave
        # room for the feedback), refused here before any coupling is solved
        object.__setattr__(self, "_certification", Certification.of(
            self.model, self.grid, self.inputs.points, self.subcells, feedback=self.feedback,
            external=self.inputs.external, adversarial=self.inputs.adversarial))

    @property
    def nominal(self) -> System:
        return self.model.nominal

    @property
    def uncertain(self) -> bool:
        return isinstance(self.model, UncertainSystem)

    @property
    def external(self) -> list[int]:
        return list(self.inputs.external)

    @property
    def half(self) -> np.ndarray:
        """The internal inputs' half-spacing per input component (zeros without)."""
        m = self.inputs.points.shape[1]
        return np.zeros(m) if self.input_halfwidths is None else np.asarray(self.input_halfwidths, dtype=float)

    def certification(self) -> Certification:
        """The abstraction and model class a relation built over this setup is certified for."""
        return self._certification

    def distinct_cholesky(self) -> np.ndarray:
        """The nominal noise's distinct Cholesky factors (one shift constraint each)."""
        return np.unique(self.nominal.noise.cholesky, axis=0)

    def affine_parts(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(A, B)`` of the nominal model if it is affine in (x, u), else None."""
        form = self.nominal.affine_form()
        return None if form is None else (np.asarray(form[0], dtype=float), np.asarray(form[1], dtype=float))

    def linear_residual(self, B: np.ndarray) -> np.ndarray:
        """The grid residual plus what the internal inputs' levels leave: ``|B| h``.

        Parameters
        ----------
        B : ndarray of shape (n, m)
            Input matrix of the (linearised) dynamics.
        """
        return residual_halfwidths(self.grid.widths, self.subcells) + np.abs(B) @ self.half


#: The registered constructions, by name.
CONSTRUCTIONS: dict = {}


def register(construction) -> None:
    """Add a construction (an object with ``name``, ``floor(setup)`` and ``relate(setup, ε, **options)``).

    A construction whose δ pays for the parameter set Θ says so with a true
    ``covers_uncertainty`` attribute; :func:`relate` refuses an uncertain model to any other,
    since the certification of a setup covers the whole class.

    Parameters
    ----------
    construction : object
        The construction to add.

    Raises
    ------
    ModelError
        If the object lacks one of them, or the name is taken.
    """
    missing = [a for a in ("name", "floor", "relate") if not hasattr(construction, a)]
    if missing:
        raise ModelError(f"a relation construction needs {missing}", argument="construction")
    if construction.name in CONSTRUCTIONS:
        raise ModelError(f"a construction named {construction.name!r} is registered already",
                         argument="construction")
    CONSTRUCTIONS[construction.name] = construction


def _construction(name: str):
    if name not in CONSTRUCTIONS:
        raise ModelError(f"coupling must be one of {sorted(CONSTRUCTIONS)}, got {name!r}", argument="coupling")
    return CONSTRUCTIONS[name]


def relate(setup: CouplingSetup, epsilon, coupling: str, **options) -> tuple[Relation | object, CouplingReport]:
    """The relation of the construction named ``coupling`` over ``setup`` (``options`` are its own).

    Parameters
    ----------
    setup : CouplingSetup
        The model, grid and inputs to relate.
    epsilon : float or array_like of shape (p,)
        Precision ε (one per output axis allowed).
    coupling : str
        Name of a registered construction.
    **options
        Keywords of that construction.

    Raises
    ------
    ModelError
        If no construction has that name, or the model is uncertain and the construction
        does not pay for Θ (``covers_uncertainty``).

    Notes
    -----
    The nominal model of a reduced one (:class:`~subsim.models.reduction.ReducedSystem`)
    has its relation composed with the reduction's (docs/method.md §5.8) here, for every
    construction.
    """
    construction = _construction(coupling)
    if setup.uncertain and not getattr(construction, "covers_uncertainty", False):
        # its certificate would say it covers Θ while its δ does not pay for it
        raise ModelError(f"the {coupling!r} construction relates a known system; an uncertain one needs a "
                         "construction that pays for Θ ('transitive', 'joint', 'growing')", argument="coupling")
    for name in ("mean_levels", "parameter_levels"):
        if getattr(setup, name) is not None and not getattr(construction, "carries_levels", False):
            raise ModelError(f"the {coupling!r} construction does not carry levels of Θ; only 'growing' relations "
                             f"do (docs/method.md §5.9): drop {name} or use a growing relation", argument=name)
    relation, report = construction.relate(setup, epsilon, **options)
    tube = getattr(setup.nominal, "reduction_relation", None)
    if tube is None:
        return relation, report
    # a reduced model's relation serves the full model only with the reduction's ε and δ added
    # (docs/method.md §5.8): every construction's relation passes here
    relation = tube.compose(relation)
    why = f"{report.why}; composed with the order-{tube.reduction.order} reduction (ε {np.round(tube.epsilon, 5)}, " \
          f"δ {tube.delta:g} over {tube.horizon} steps)"
    return relation, CouplingReport(**{**report.__dict__, "why": why, "delta": relation.delta,
                                       "details": {**report.details, "reduction": tube.summary()}})


def floor(setup: CouplingSetup, coupling: str) -> tuple[float, str]:
    """The smallest feasible ε of the construction named ``coupling``, and how it was found.

    Parameters
    ----------
    setup : CouplingSetup
        The model, grid and inputs to relate.
    coupling : str
        Name of a registered construction.
    """
    return _construction(coupling).floor(setup)


class Gridding:
    """The gridding coupling alone (docs/method.md §5.2), for a known system.

    Affine dynamics get the linear LMI (with the internal inputs' ``|B| h`` in the residual).
    Other symbolic dynamics with a feedback share whose input enters as ``G u`` and whose
    rows G does not reach have a constant Jacobian get the cancelling interface (§5.7): one
    exact linear piece, no coupling regions. The rest get the piecewise linearisation with
    its rigorous remainder (no internal inputs).
    """

    name = "gridding"
    covers_uncertainty = False

    def coupling(self, setup: CouplingSetup, epsilon, cancel: bool = True):
        """``(coupling, δ2 per cell or scalar, residual, interface or None)`` of the nominal model."""
        nominal, parts = setup.nominal, self._linear(setup)
        if parts is not None:
            A, B = parts
            residual = setup.linear_residual(B)
            C, epsilon = self._reach(nominal, epsilon)
            c = gridding_coupling(A, B[:, setup.external], residual, setup.distinct_cholesky(), epsilon,
                                  C=C, feedback=setup.feedback)
            return c, np.array(c.delta_max), residual, None
        interface, refused = (self._interface(setup) if cancel else None), None
        if interface is not None:
            try:
                c = cancelled_gridding_coupling(interface, nominal.state_space, nominal.input_space, setup.grid,
                                                setup.subcells, setup.distinct_cholesky(), epsilon,
                                                feedback=setup.feedback, C=nominal.output_matrix)
                return c, np.array(c.delta_max), c.info["residual"], interface
            except ModelError as exc:  # the share does not cover the relation's extent, or it does not settle
                refused = str(exc)
        if np.ndim(epsilon) > 0:
            raise ModelError("a per-axis epsilon needs the joint coupling, dynamics affine in (x, u), or the "
                             "cancelling interface", argument="epsilon")
        dynamics, theta = nominal.symbolic
        c, piece = nonlinear_gridding_coupling(
            dynamics, theta, setup.grid, setup.subcells, nominal.input_space.lower, nominal.input_space.upper,
            setup.distinct_cholesky(), epsilon, regions=tuple(setup.regions or (1,) * setup.grid.dim),
            C=nominal.output_matrix, feedback=setup.feedback)
        if refused is not None:
            c.info["cancelling_refused"] = refused
        return c, np.asarray(c.delta)[piece][:, None], c.info["residual"], None

    @staticmethod
    def _reach(nominal, epsilon):
        """The output map and precision the LMI bounds: for a reduced model every reduced state, the ones past
        the outputs by the reduction's margin (the interface needs them near X_r, docs/method.md §5.8)."""
        tube = getattr(nominal, "reduction_relation", None)
        if tube is None:
            return nominal.output_matrix, epsilon
        p = nominal.output_matrix.shape[0]
        return np.eye(nominal.n_states), np.concatenate([np.broadcast_to(np.asarray(epsilon, float), (p,)),
                                                          tube.margin[p:]])

    @staticmethod
    def _interface(setup: CouplingSetup) -> CancellingInterface | None:
        """The cancelling interface where it makes the error dynamics exactly linear, else None."""
        return exact_interface(setup.model, setup.grid, setup.subcells, setup.feedback, setup.external)

    @staticmethod
    def _linear(setup: CouplingSetup):
        """``(A, B)`` where the linear LMI applies, None where the piecewise one must be used."""
        # a network subsystem (internal inputs) is affine by requirement; elsewhere only a
        # LinearSystem takes the linear LMI, symbolic dynamics the piecewise linearisation
        if isinstance(setup.nominal, LinearSystem) or len(setup.external) < setup.inputs.points.shape[1] \
                or setup.input_halfwidths is not None:
            parts = setup.affine_parts()
            if parts is None:
                raise ModelError("a subsystem with internal inputs needs dynamics affine in (x, u) at the nominal "
                                 "parameters (the gridding coupling with internal inputs is linear)",
                                 argument="model")
            return parts
        if getattr(setup.nominal, "symbolic", None) is None:
            raise ModelError("subsim bounds the gridding coupling for linear systems and for symbolic dynamics; "
                             "give the dynamics as SymbolicDynamics", argument="dynamics")
        return None

    def floor(self, setup: CouplingSetup) -> tuple[float, str]:
        nominal, parts = setup.nominal, self._linear(setup)
        if parts is not None:
            A, B = parts
            # a reduced model's floor is its outputs' (the margins past them come from the reduction)
            return feasible_epsilon_range(A, B[:, setup.external], setup.linear_residual(B),
                                          setup.distinct_cholesky(), C=nominal.output_matrix)[0], \
                "gridding coupling" + (" with the internal inputs' residual" if np.any(setup.half) else "")
        interface = self._interface(setup)
        if interface is not None:
            return cancelled_epsilon_min(interface, nominal.state_space, nominal.input_space, setup.grid,
                                         setup.subcells, setup.feedback, C=nominal.output_matrix), \
                "gridding coupling with the cancelling interface of docs/method.md §5.7 (exactly linear error " \
                "dynamics: no coupling regions)"
        dynamics, theta = nominal.symbolic
        return nonlinear_epsilon_min(dynamics, theta, setup.grid, setup.subcells, nominal.input_space.lower,
                                     nominal.input_space.upper, regions=setup.regions), \
            "piecewise-linear gridding coupling over the coupling regions"

    def relate(self, setup: CouplingSetup, epsilon, why: str = "", **options) -> tuple[Relation, CouplingReport]:
        c, delta2, residual, interface = self.coupling(setup, epsilon)
        if "cancelling_refused" in c.info:
            why = (why + "; " if why else "") + "the cancelling interface does not fit this epsilon (" \
                + c.info["cancelling_refused"] + "): coupling regions used"
        if interface is not None:
            why = (why + "; " if why else "") + "the cancelling interface of docs/method.md §5.7 makes the error " \
                "dynamics exactly linear: no coupling regions"
        return self._relation(setup, c, delta2, delta2, residual, self.name, why, interface=interface)

    @staticmethod
    def _relation(setup, c, delta, delta2, residual, name: str, why: str,
                  delta1=None, interface=None) -> tuple[Relation, CouplingReport]:
        """The sealed relation of coupling ``c`` with δ ``delta`` (δ2 alone: ``delta2``), and its report."""
        relation = setup.certification().with_gain(c.K, setup.nominal.n_states).seal(
            Relation(c.epsilon, c.D, delta, K=c.K, output_precision=c.info.get("output_precision"),
                     info={"coupling": name, "why": why}, interface=interface))
        return relation, CouplingReport(name, why, delta=relation.delta, delta1=delta1, delta2=delta2,
                                        residual=residual, gridding=c)


class Transitive(Gridding):
    """The paper's construction (docs/method.md §5.3): the nominal model's gridding coupling, then δ1 over Θ."""

    name = "transitive"
    covers_uncertainty = True

    def relate(self, setup: CouplingSetup, epsilon, why: str = "", **options) -> tuple[Relation, CouplingReport]:
        if not setup.uncertain:
            raise ModelError("the transitive construction relates an uncertain model; a known one has the "
                             "'gridding' construction", argument="coupling")
        c, delta2, residual, _ = self.coupling(setup, epsilon, cancel=False)
        nominal = setup.nominal
        # δ1 sees the feedback on every input component (zero rows for the internal ones)
        K_full = np.zeros((nominal.n_inputs, nominal.n_states))
        K_full[setup.external] = c.K
        delta1 = parametric_delta(setup.model, setup.grid.centers(), setup.inputs.points, c.epsilon, c.D,
                                  K=K_full, input_halfwidths=setup.input_halfwidths)
        return self._relation(setup, c, np.minimum(delta1 + delta2, 1.0), delta2, residual, self.name,
                              why or "requested: the paper's construction (docs/method.md §5.3)", delta1=delta1)


class Joint:
    """One coupling for grid and parameters (docs/method.md §5.4), :func:`~subsim.coupling.joint.joint_relation`."""

    name = "joint"
    covers_uncertainty = True

    def floor(self, setup: CouplingSetup) -> tuple[float, str]:
        return joint_epsilon_min(setup.model, setup.grid, setup.inputs, setup.subcells, regions=setup.regions,
                                 feedback=setup.feedback, input_halfwidths=setup.input_halfwidths), \
            "joint coupling (docs/method.md §5.4)"

    def relate(self, setup: CouplingSetup, epsilon, carry="auto", tighten: bool = True,
               **options) -> tuple[Relation, CouplingReport]:
        return joint_relation(setup.model, setup.grid, setup.inputs, setup.subcells, epsilon, regions=setup.regions,
                              feedback=setup.feedback, input_halfwidths=setup.input_halfwidths, carry=carry,
                              tighten=tighten)


def growing_report(relation, candidates: list | None = None) -> CouplingReport:
    """The report of a growing relation (its δ is the same at every step).

    Parameters
    ----------
    relation : GrowingRelation
        The relation, as :func:`~subsim.coupling.growing.growing_relation` builds it; its
        ``info`` gives the report's ``why``, ``residual`` and ``details``.
    candidates : list of dict, optional
        The candidates a feedback search tried (the rows of
        :func:`~subsim.synthesis.design.search_growing`); None if there was no search.

    Returns
    -------
    CouplingReport
        Construction ``"growing"``, with δ the relation's ``delta_max``.
    """
    info = relation.info
    return CouplingReport("growing", info.get("why", ""), delta=[relation.delta_max], residual=info.get("residual"),
                          candidates=candidates,
                          details={k: info[k] for k in ("deviation", "h0", "hH", "feedback_sup", *LEVEL_DETAILS)
                                   if k in info})


class Growing:
    """Box relations that grow over a horizon (docs/method.md §5.5).

    Built by :func:`~subsim.coupling.growing.growing_relation`.
    """

    name = "growing"
    covers_uncertainty = True
    carries_levels = True

    def floor(self, setup: CouplingSetup) -> tuple[float, str]:
        return float("nan"), "boxes growing over the horizon (docs/method.md §5.5); epsilon is not used"

    def relate(self, setup: CouplingSetup, epsilon=None, **options):
        if setup.horizon is None:
            raise ModelError("a growing relation needs the setup's horizon", argument="horizon")
        relation = growing_relation(setup.model, setup.grid, setup.inputs, setup.subcells, setup.horizon,
                                    feedback=setup.feedback, input_halfwidths=setup.input_halfwidths,
                                    region_widths=setup.region_widths, mean_levels=setup.mean_levels,
                                    parameter_levels=setup.parameter_levels)
        return relation, growing_report(relation)


for _c in (Gridding(), Transitive(), Joint(), Growing()):
    register(_c)


def relation_for(
    model: System | UncertainSystem,
    grid: Grid,
    inputs,
    subcells: int,
    epsilon,
    *,
    regions: Sequence[int] | None = None,
    feedback: Sequence[float] | None = None,
    coupling: str = "joint",
    carry="auto",
    tighten: bool = True,
) -> tuple[Relation, CouplingReport]:
    """The relation between the grid abstraction of the nominal model and every model.

    For a known system this is the gridding relation (ε2, δ2) alone, whatever ``coupling``
    says of uncertain ones. For an :class:`UncertainSystem`:

    - ``coupling="joint"`` (default): one coupling for grid and parameters
      (:func:`~subsim.coupling.joint.joint_relation`, docs/method.md §5.4), never worse than
      transitivity at the same (D, ε, K); if the model is outside what it supports
      (not symbolic, y ≠ x) the transitive construction is used and ``report.why``
      says why;
    - ``coupling="transitive"``: the paper's construction, ε = ε1 + ε2 with ε1 = 0,
      ``δ(x̂, û) = δ1(x̂, û) + δ2(x̂)`` (docs/method.md §5.3);
    - any other name registered in :data:`CONSTRUCTIONS` but ``"growing"``, which needs a
      horizon (:func:`~subsim.coupling.growing.growing_relation`).

    Only the grid geometry is needed, so this runs before the abstraction is built and
    an infeasible ε is reported at once.

    Parameters
    ----------
    model : System or UncertainSystem
    grid : Grid
    inputs : InputSet or array_like of shape (U, m)
        The abstract inputs (an array: every component the controller's).
    subcells : int
    epsilon : float or array_like
        The precision; one per output axis for the joint coupling (docs/method.md §5.6).
    regions : sequence of int, optional
        Coupling regions per axis.
    feedback : sequence of float, optional
        Bounds on ``|K e|`` per input: the interface ``u = û + K (x − x̂)``; the abstract
        inputs must keep that share of the input range free (see :func:`abstract_inputs`).
    coupling : str, default "joint"
    carry : "auto" or float
        The joint coupling's share of the deviation carried in the residual.
    tighten : bool, default True
        False skips the joint coupling's per-piece search for smaller shifts (cheaper,
        still sound).

    Returns
    -------
    relation : Relation
        Certified for the abstraction of ``model`` on ``grid`` with ``inputs``.
    report : CouplingReport
        Which construction was used and why, the δ ranges, and the gridding coupling.
    """
    if coupling not in CONSTRUCTIONS or coupling == "growing":
        raise ModelError(f"coupling must be one of {sorted(set(CONSTRUCTIONS) - {'growing'})}, got {coupling!r} "
                         "(a growing relation comes from growing_relation, which takes the horizon)",
                         argument="coupling")
    inputs = inputs if isinstance(inputs, InputSet) else InputSet(np.atleast_2d(np.asarray(inputs, dtype=float)))
    setup = CouplingSetup(model, grid, inputs, subcells, regions=None if regions is None else tuple(regions),
                          feedback=None if feedback is None else tuple(feedback))
    if not setup.uncertain and coupling in COUPLINGS:
        return relate(setup, epsilon, "gridding", why="the model has no uncertain parameters: the gridding "
                      "coupling alone")
    if coupling == "joint":
        try:
            return relate(setup, epsilon, "joint", carry=carry, tighten=tighten)
        except ModelError as exc:
            if isinstance(exc, InfeasibleCouplingError):
                raise
            return relate(setup, epsilon, "transitive",
                          why=f"the joint coupling does not apply ({exc}); transitive construction used")
    return relate(setup, epsilon, coupling, carry=carry, tighten=tighten)
