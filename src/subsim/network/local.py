"""Local synthesis for the subsystems of a network, and the global guarantee (docs/method.md §7).

Each subsystem is abstracted on its own grid. Its internal inputs (outputs of
other subsystems, bounded by C^j) become adversarial levels: the Bellman step
takes the min over them, and the distance from any value in C^j to its nearest
level enters the residual box of the gridding coupling ("augmenting the
discretisation error", paper §V-B). Guarantees are for a finite horizon H, and a
subsystem with successors must keep its state in X, hence its wired outputs in
their bounds, until the horizon ends (``hold``): with unbounded noise a bound
kept forever has probability 0, and the successors' guarantees need it for as
long as they run.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..abstraction.abstraction import abstract
from ..abstraction.grid import Grid, InputSet, level_grid
from ..abstraction.memory import check_memory
from ..controller.refined import RefinedController
from ..coupling.growing import GrowingRelation
from ..coupling.levels import set_mean_levels, set_parameter_levels
from ..coupling.relate import CouplingSetup, relate
from ..coupling.report import CouplingReport
from ..coupling.relation import Relation
from ..errors import InfeasibleCouplingError, ModelError
from ..parallel import run_as_ready
from ..geometry import Box
from ..models.system import System
from ..models.uncertain import UncertainSystem
from ..spec.dfa import to_dfa
from ..synthesis.value_iteration import SynthesisResult, synthesize
from .controller import NetworkController
from .network import Network, compose_delta, compose_epsilon, global_lower_bound

__all__ = ["LocalDesign", "LocalResult", "NetworkResult", "affine_parts", "internal_levels",
           "internal_input_levels", "local_setup", "local_shares", "local_synthesis", "LOCAL_SHARES",
           "synthesize_network"]


@dataclass(frozen=True)
class LocalDesign:
    """Abstraction and coupling settings of one subsystem.

    Attributes
    ----------
    grid : tuple of int
        Cells per state axis.
    input_levels : tuple of int
        Levels per external input.
    epsilon : float or tuple of float
        Precision ε of the relation, or one per output axis (docs/method.md §5.6).
    internal_levels : int or tuple of int, default 3
        Levels per internal input inside its bound C^j.
    subcells : int, default 1
    feedback : tuple of float or "auto", optional
        Share of each external input reserved for the interface feedback ``K e``; "auto"
        synthesises the subsystem with each share of :data:`LOCAL_SHARES` of its inputs'
        half-ranges, then with the midpoints beside the best, and keeps the best mean local
        bound at the network's initial states.
    coupling : {"joint", "transitive"}, default "joint"
        The relation between the abstraction and the uncertain subsystem: one coupling
        for grid and parameters (docs/method.md §5.4), or the paper's transitive one (§5.3).
    relation : {"stationary", "growing"}, default "stationary"
        One relation for every step, or box relations that grow over the horizon and
        carry the residual instead of paying it (docs/method.md §5.5; ``epsilon`` is then unused,
        and the coupling is the one of :func:`~subsim.coupling.growing.growing_relation`).
    mean_levels : int or tuple of int, optional
        Levels per state axis of the uncertain noise means, which the abstraction is then
        robust over (:func:`~subsim.coupling.levels.mean_levels`, docs/method.md §5.9;
        growing relations only). None: the means' deviations are carried in the boxes.
    parameter_levels : dict of str to int, optional
        Parts per uncertain dynamics parameter: the abstraction is robust over the models at
        the centres of Θ's sub-boxes (:func:`~subsim.coupling.levels.parameter_levels`,
        docs/method.md §5.9; growing relations only).
    """

    grid: tuple[int, ...]
    input_levels: tuple[int, ...]
    epsilon: float | tuple[float, ...]
    internal_levels: int | tuple[int, ...] = 3
    subcells: int = 1
    feedback: tuple[float, ...] | str | None = None
    coupling: str = "joint"
    relation: str = "stationary"
    mean_levels: int | tuple[int, ...] | None = None
    parameter_levels: dict | None = None

    def __post_init__(self):
        if self.relation != "growing" and (self.mean_levels is not None or self.parameter_levels is not None):
            raise ModelError(f"levels of Θ (mean_levels, parameter_levels) are for growing relations only, this "
                             f"design's relation is {self.relation!r} (docs/method.md §5.9)", argument="designs")

    def output_precision(self, output: int) -> float:
        """The precision ε_i of one output axis (ε itself when scalar).

        Parameters
        ----------
        output : int
            Index of the output axis.
        """
        return _axis_precision(self.epsilon, output)


def _axis_precision(epsilon, output: int) -> float:
    eps = np.atleast_1d(np.asarray(epsilon, dtype=float))
    return float(eps[0] if eps.size == 1 else eps[output])


@dataclass
class LocalResult:
    """Synthesis of one subsystem: its result, refined controller, relation and the account of its coupling.

    Parameters
    ----------
    name : str
        The subsystem.
    result : SynthesisResult
        Its robust synthesis.
    controller : RefinedController
        Its refined controller.
    relation : Relation or GrowingRelation
        The relation the bound holds for.
    report : CouplingReport
        Which construction built the relation, why, and its δ ranges.
    hold : bool
        Whether the controller holds its output once the local spec is met (a subsystem
        with successors).
    n_cells, n_inputs, n_dfa_states : int
        Size of the abstraction and of the automaton.
    seconds : dict of str to float
        Wall time of the coupling, the abstraction and the synthesis.
    feedback : tuple of float or None
        The feedback share the relation was built with.
    feedback_search : list of dict or None
        With ``feedback="auto"``: per share tried, its mean local bound at the initial states
        (or why it failed) and its seconds.
    """

    name: str
    result: SynthesisResult
    controller: RefinedController
    relation: Relation | GrowingRelation
    report: CouplingReport
    hold: bool = False
    n_cells: int = 0
    n_inputs: int = 0
    n_dfa_states: int = 0
    seconds: dict = field(default_factory=dict)
    feedback: tuple | None = None
    feedback_search: list | None = None

    @property
    def output_precision(self) -> list[float] | None:
        """The precision per output axis that widens the successors' internal inputs (None: the scalar ε).

        A growing relation's largest box over the horizon; a joint relation's per-axis ε.
        """
        if isinstance(self.relation, GrowingRelation):
            return self.relation.halfwidths.max(axis=0).tolist()
        if self.report.construction == "joint" and self.relation.output_precision is not None:
            return self.relation.output_precision.tolist()
        return None

    @property
    def delta2(self) -> float:
        """The largest δ the gridding part pays (a growing relation's δ per step)."""
        return self.relation.delta_max if isinstance(self.relation, GrowingRelation) else self.report.delta2[1]

    def lower_bound(self, x0):
        """Local bound ``p_i(x0)``, robust to every internal input inside its bounds.

        Parameters
        ----------
        x0 : array_like of shape (n,) or (k, n)
            Initial states of the subsystem.
        """
        return self.result.lower_bound(x0)


def internal_levels(lower: float, upper: float, n: int) -> tuple[np.ndarray, float]:
    """``n`` levels at the centres of equal sub-intervals of [lower, upper], and the half-spacing.

    Every value of the interval is within the half-spacing of its nearest level.

    Parameters
    ----------
    lower, upper : float
        The bound C of the internal input.
    n : int
        Number of levels.
    """
    if not upper > lower or n < 1:
        raise ModelError(f"internal levels need upper > lower and n >= 1, got [{lower}, {upper}], n={n}",
                         argument="internal_levels")
    width = (upper - lower) / n
    return lower + (np.arange(n) + 0.5) * width, width / 2


def affine_parts(model: System | UncertainSystem) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of a network subsystem's nominal dynamics, which must be affine in (x, u).

    Parameters
    ----------
    model : System or UncertainSystem
        The subsystem's model.

    Raises
    ------
    ModelError
        If the nominal dynamics are not affine (the gridding coupling with internal inputs
        is linear).
    """
    form = model.nominal.affine_form()
    if form is None:
        raise ModelError("network subsystems need dynamics that are affine in (x, u) at the nominal parameters "
                         "(the gridding coupling with internal inputs is linear): a LinearSystem, or symbolic "
                         "dynamics", argument="model")
    return form[0], form[1]


def internal_input_levels(network: Network, name: str, design: LocalDesign,
                          source_epsilon: Mapping[str, float] | None = None):
    """The internal inputs' bounds (widened by the sources' ε), their levels and half-spacings.

    Returns ``(bounds, level_sets, half)``: ``bounds[i] = (lo, hi)`` per internal input
    index, one array of levels per internal input (in the subsystem's order), and the
    half-spacing per input index (0 for external inputs), which enters the residual box
    as ``|B| half`` (docs/method.md §7).

    Parameters
    ----------
    network : Network
        The network.
    name : str
        The subsystem.
    design : LocalDesign
        Its design (the number of internal levels).
    source_epsilon : mapping of str to float, optional
        ε of each predecessor's relation (as for :func:`local_synthesis`).
    """
    sub = network.subsystems[name]
    incoming = network.incoming(name)
    widen = {i: _axis_precision((source_epsilon or {}).get(w.source, 0.0), w.output) for i, w in incoming.items()}
    bounds = {i: (lo - widen[i], hi + widen[i]) for i, lo, hi in network.internal_bounds(name)}
    n_int = np.broadcast_to(np.atleast_1d(design.internal_levels), (len(sub.internal),))
    level_sets, half = [], np.zeros(sub.nominal.n_inputs)
    for j, idx in enumerate(sub.internal):
        lv, h = internal_levels(*bounds[idx], int(n_int[j]))
        level_sets.append(lv)
        half[idx] = h
    return bounds, level_sets, half


def local_setup(network: Network, name: str, design: LocalDesign, *, horizon: int | None = None,
                source_epsilon: Mapping[str, float] | None = None) -> CouplingSetup:
    """The coupling setup of one subsystem: its grid, the controller's levels and the internal inputs' levels.

    Parameters
    ----------
    network : Network
    name : str
        The subsystem.
    design : LocalDesign
        Its grid, input levels, sub-cells, feedback share and internal levels.
    horizon : int, optional
        The horizon (a growing relation needs it).
    source_epsilon : mapping of str to float, optional
        ε of each predecessor's relation: it widens the bounds of the internal inputs.

    Returns
    -------
    CouplingSetup
        What :func:`local_synthesis` and ``subsim check`` relate the subsystem over.

    Raises
    ------
    ModelError
        If the nominal dynamics are not affine, or an internal input's widened bound leaves
        the input space.
    """
    sub = network.subsystems[name]
    model, nominal = sub.model, sub.nominal
    affine_parts(model)  # refused here if not affine: the gridding coupling with internal inputs is linear
    ext, internal = list(sub.external), list(sub.internal)
    bounds, level_sets, half = internal_input_levels(network, name, design, source_epsilon)
    space = nominal.input_space
    for i, (lo, hi) in bounds.items():
        if lo < space.lower[i] or hi > space.upper[i]:
            raise ModelError(
                f"internal input {i} of {name!r} ranges over [{lo:.6g}, {hi:.6g}] (its bound widened by the "
                f"source's epsilon), outside the input space [{space.lower[i]:g}, {space.upper[i]:g}]",
                argument="network",
            )
    adversary = np.array(np.meshgrid(*level_sets, indexing="ij")).reshape(len(internal), -1).T \
        if internal else np.zeros((1, 0))
    lo, hi = space.lower[ext], space.upper[ext]
    if design.feedback is not None:
        k = np.asarray(design.feedback, dtype=float)
        lo, hi = lo + k, hi - k
    controller_points = level_grid(Box(lo, hi), design.input_levels)
    inputs = InputSet.product(controller_points, adversary, ext, internal) if internal else \
        InputSet(np.asarray(controller_points))
    levels = set_mean_levels(model, design.mean_levels)  # a set that fixes the means drops them
    split = set_parameter_levels(model, design.parameter_levels)  # a set that fixes a named parameter drops it
    return CouplingSetup(model, Grid(nominal.state_space, design.grid), inputs, design.subcells,
                         feedback=design.feedback, input_halfwidths=half, horizon=horizon,
                         region_widths=nominal.narrowest_region_widths(), mean_levels=levels,
                         parameter_levels=split)


def local_synthesis(network: Network, name: str, design: LocalDesign, *, horizon: int,
                    source_epsilon: Mapping[str, float] | None = None, progress: bool = False,
                    points=None) -> LocalResult:
    """Abstract, couple and synthesise one subsystem, robust to its internal inputs.

    Parameters
    ----------
    network : Network
    name : str
    design : LocalDesign
    horizon : int
        Finite horizon H of the network guarantee.
    source_epsilon : mapping of str to (float or tuple of float), optional
        ε of each predecessor's relation (scalar or per output axis). A predecessor's
        output is only known to lie within ε of an abstract output inside its grid, so
        each internal bound C is widened by its source's ε on the wired output before
        the levels are placed.
    progress : bool, default False
        Show progress bars.
    points : array_like of shape (P, n), optional
        The subsystem's initial states: with ``design.feedback == "auto"`` the share with
        the best mean bound there is kept (required then).

    Notes
    -----
    docs/method.md §7 and paper §III, §V-B. The residual box is the gridding residual
    ``(g/2)(1 + 1/s)`` plus ``|B_int| h`` (h the half-spacing of the internal
    levels). For an uncertain subsystem δ1 also covers the internal inputs'
    deviation from their levels and the feedback ``K e``.
    """
    if isinstance(design.feedback, str):
        return _feedback_search(network, name, design, horizon=horizon, source_epsilon=source_epsilon,
                                progress=progress, points=points)
    sub = network.subsystems[name]
    model, nominal = sub.model, sub.nominal
    if design.relation not in ("stationary", "growing"):
        raise ModelError(f"relation must be 'stationary' or 'growing', got {design.relation!r}", argument="designs")
    if design.relation == "stationary" and design.coupling not in ("joint", "transitive"):
        raise ModelError(f"coupling must be 'joint' or 'transitive', got {design.coupling!r}", argument="designs")
    setup = local_setup(network, name, design, horizon=horizon, source_epsilon=source_epsilon)
    grid, inputs = setup.grid, setup.inputs
    dfa = to_dfa(sub.spec, nominal.atoms)
    pair_delta = design.relation != "growing"
    offsets = None if setup.mean_levels is None else setup.mean_levels.offsets
    n_levels = 1 if setup.parameter_levels is None else setup.parameter_levels.n_levels
    check_memory(nominal, grid.counts, len(inputs), n_levels=n_levels, subcells=design.subcells, horizon=horizon,
                 n_dfa_states=dfa.n_states, pair_delta=pair_delta, varying_dfa_states=dfa.varying_per_step(horizon),
                 mean_offsets=offsets)
    t0 = time.perf_counter()
    # the joint coupling for an uncertain subsystem; a known one has the gridding coupling alone
    construction = "growing" if design.relation == "growing" else (
        design.coupling if isinstance(model, UncertainSystem) else "gridding")
    relation, report = relate(setup, design.epsilon, construction)
    seconds = {"coupling": time.perf_counter() - t0}
    t0 = time.perf_counter()
    ab = abstract(nominal, design.grid, inputs, subcells=design.subcells, n_dfa_states=dfa.n_states,
                  horizon=horizon, pair_delta=pair_delta, varying_dfa_states=dfa.varying_per_step(horizon),
                  mean_offsets=getattr(relation, "mean_offsets", None),
                  level_systems=relation.level_systems(model) if isinstance(relation, GrowingRelation) else None)
    seconds["abstraction"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    hold = bool(network.successors(name))
    result = synthesize(ab, dfa, relation, horizon=horizon, hold=hold, progress=progress, model=model)
    seconds["synthesis"] = time.perf_counter() - t0
    return LocalResult(name, result, RefinedController.from_result(result), relation, report, hold=hold,
                       n_cells=ab.n_cells, n_inputs=ab.n_inputs, n_dfa_states=dfa.n_states, seconds=seconds,
                       feedback=design.feedback)


#: Fractions of each external input's half-range that ``feedback="auto"`` tries first; the
#: search then tries the midpoints on either side of the best one.
LOCAL_SHARES = (0.1, 0.2, 0.35, 0.5)


def local_shares(network: Network, name: str, fractions=LOCAL_SHARES) -> list[tuple[float, ...]]:
    """Feedback shares of a subsystem: ``fractions`` of its external inputs' half-ranges.

    Parameters
    ----------
    network : Network
    name : str
        The subsystem (its external inputs' ranges set the shares).
    fractions : sequence of float, default :data:`LOCAL_SHARES`
    """
    sub = network.subsystems[name]
    half = 0.5 * sub.nominal.input_space.widths[list(sub.external)]
    # rounded so that the shares read as they are meant (0.035, not 0.034999999999999996)
    return [tuple(np.round(f * half, 12).tolist()) for f in fractions]


def _feedback_search(network: Network, name: str, design: LocalDesign, *, horizon: int, source_epsilon, progress,
                     points) -> LocalResult:
    """The subsystem synthesised at each share of :func:`local_shares`; the best mean bound at ``points`` kept.

    Each share's bound is proven for its own relation and controller, so keeping the best is a
    choice of which proven statement to make (docs/soundness.md, "Choices").
    """
    if design.feedback != "auto":
        raise ModelError(f"feedback of {name!r} must be shares, 'none' or 'auto', got {design.feedback!r}",
                         argument="designs")
    if points is None or len(points) == 0:
        raise ModelError(f"feedback 'auto' for {name!r} needs the initial states to compare its shares at",
                         argument="points")
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    rows, best, failure = [], None, None

    def attempt(fraction: float):
        nonlocal best, failure
        share = local_shares(network, name, [fraction])[0]
        t = time.perf_counter()
        try:
            result = local_synthesis(network, name, replace(design, feedback=share), horizon=horizon,
                                     source_epsilon=source_epsilon, progress=progress)
        except (ModelError, InfeasibleCouplingError) as exc:  # a share the interface or ε does not fit: others may
            failure = exc
            rows.append({"fraction": fraction, "feedback": list(share), "error": str(exc),
                         "seconds": time.perf_counter() - t})
            return
        bound = float(np.mean(result.lower_bound(pts)))
        rows.append({"fraction": fraction, "feedback": list(share), "mean_bound": bound,
                     "seconds": time.perf_counter() - t})
        if best is None or bound > best[0] + 1e-12:
            best = (bound, result, fraction)

    for fraction in LOCAL_SHARES:
        attempt(fraction)
    if best is None:
        raise failure
    # one refinement: the midpoints towards the neighbours of the best fraction
    ladder = (0.0,) + LOCAL_SHARES + (1.0,)
    i = ladder.index(best[2])
    for fraction in (0.5 * (ladder[i - 1] + best[2]), 0.5 * (best[2] + ladder[i + 1])):
        if 0.0 < fraction < 1.0:
            attempt(fraction)
    for row in rows:
        row["chosen"] = row["fraction"] == best[2]
    return replace(best[1], feedback_search=rows)


def _local_task(network, name, design, horizon, source_epsilon, progress, points):
    return local_synthesis(network, name, design, horizon=horizon, source_epsilon=source_epsilon, progress=progress,
                           points=points)


@dataclass
class NetworkResult:
    """Local results of every subsystem and the global guarantee (Thms 1–3).

    Parameters
    ----------
    network : Network
        The network synthesised.
    locals : dict of str to LocalResult
        The local synthesis of each subsystem.
    horizon : int
        Finite horizon H of the guarantee.
    """

    network: Network
    locals: dict[str, LocalResult]
    horizon: int

    @property
    def epsilon(self) -> float:
        """ε = Σ εᵢ of the induced network relation (Thm 1)."""
        return compose_epsilon([r.relation.epsilon for r in self.locals.values()])

    @property
    def delta(self) -> float:
        """δ = 1 − Π (1 − δᵢ) of the induced network relation (Thm 1), with δᵢ its maximum."""
        return compose_delta([r.relation.delta_max for r in self.locals.values()])

    @property
    def controllers(self) -> NetworkController:
        """The local controllers, by subsystem, as one :class:`~subsim.network.NetworkController`."""
        return NetworkController({n: r.controller for n, r in self.locals.items()}, horizon=self.horizon,
                                 cyclic=self.network.is_cyclic)

    def local_bounds(self, x0: Mapping[str, Sequence[float]]) -> dict[str, float]:
        """Local bound ``p_i(x0_i)`` of each subsystem from its initial state.

        Parameters
        ----------
        x0 : mapping of str to sequence of float
            The initial state of each subsystem.
        """
        return {n: float(self.locals[n].lower_bound(np.asarray(x0[n], dtype=float))) for n in self.locals}

    def lower_bound(self, x0: Mapping[str, Sequence[float]]) -> float:
        """Guaranteed bound on the global spec within the horizon from the network state ``x0``.

        Parameters
        ----------
        x0 : mapping of str to sequence of float
            The initial state of each subsystem.
        """
        p = self.local_bounds(x0)
        return float(global_lower_bound([p[n] for n in self.locals], cyclic=self.network.is_cyclic))


def synthesize_network(network: Network, designs: Mapping[str, LocalDesign], *, horizon: int,
                       progress: bool = False, client=None, points=None) -> NetworkResult:
    """Synthesise every subsystem's local controller (cost grows with the number of subsystems).

    Parameters
    ----------
    network : Network
    designs : mapping of str to LocalDesign
    horizon : int
    progress : bool, default False
    client : dask.distributed.Client or str, optional
        A Dask client or scheduler address: each local synthesis runs as a task as soon as
        every predecessor with a growing relation is done (its precision widens the
        successor's bounds). Without one they run in this process, with identical results
        (``pip install 'subsim[distributed]'``).
    points : sequence of dict of str to array_like, optional
        Initial network states (a state per subsystem), where a design with
        ``feedback="auto"`` compares its shares.
    """
    missing = [n for n in network.subsystems if n not in designs]
    if missing:
        raise ModelError(f"no LocalDesign for subsystems {missing}", argument="designs")
    growing = [n for n in network.subsystems if designs[n].relation == "growing"]
    if growing and network.is_cyclic:
        raise ModelError(f"growing relations ({growing}) need a cascaded network: a predecessor's precision is "
                         "known only after its synthesis", argument="designs")
    eps = {n: designs[n].epsilon for n in network.subsystems}
    results: dict[str, LocalResult] = {}

    def finish(name: str, result: LocalResult) -> None:
        results[name] = result
        if designs[name].relation == "growing":  # successors see the largest precision over the horizon
            eps[name] = tuple(result.output_precision)

    def arguments(name: str) -> tuple:
        return name, designs[name], horizon, dict(eps), progress, None if points is None else [p[name] for p in points]

    waits_for = {n: [p for p in network.predecessors(n) if designs[p].relation == "growing"]
                 for n in network.subsystems}
    run_as_ready(client, _local_task, network.order(), waits_for, arguments, finish, shared=(network,))
    results = {n: results[n] for n in network.order()}
    return NetworkResult(network, results, horizon)
