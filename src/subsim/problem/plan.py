"""A plan: a problem with the caller's options merged in, checked and frozen.

:func:`make_plan` is the one place where the options of :func:`~subsim.solve` and of
``subsim run`` meet the problem's own settings. Every option is checked here, before any
long computation, and an error names the argument (``grid``, ``epsilon``, ...) as the
Python API spells it; the command line translates those names into its flags.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..abstraction.grid import Grid
from ..abstraction.memory import check_memory, correlation_points
from ..abstraction.sizing import Budget, GridChoice, choose_grid, pair_seconds, run_seconds
from ..coupling.cancelled import exact_interface
from ..coupling.growing import growing_form
from ..abstraction.operator import robust_kernels
from ..coupling.levels import auto_parameter_levels, set_mean_levels, set_parameter_levels
from ..coupling.relate import COUPLINGS
from ..errors import ModelError
from ..models.system import LinearSystem, System
from ..models.uncertain import UncertainSystem
from ..network.network import Network
from ..parallel import as_client
from ..spec.dfa import DFA, to_dfa
from ..synthesis.design import (EPSILON_FACTORS, FEEDBACK_SHARES, GROWING_FINALISTS, GROWING_SHARES, growing_finalists,
                                growing_shares)
from .problem import RELATIONS, NetworkProblem, Problem

__all__ = ["Plan", "NetworkPlan", "make_plan", "feedback_share", "run_cost", "MONOLITHIC_OPTIONS", "split_state"]

#: Options that only a monolithic problem takes (a network's local designs are in the problem).
MONOLITHIC_OPTIONS = ("grid", "epsilon", "subcells", "horizon", "feedback", "relation", "budget")


class _Progress:
    """Progress lines of a plan, when it asks for them."""

    def log(self, message: str) -> None:
        """Print a progress line, when the plan asks for them.

        Parameters
        ----------
        message : str
        """
        if self.progress:
            print(f"[subsim {self.problem.name}] {message}", flush=True)


@dataclass(frozen=True, eq=False)
class Plan(_Progress):
    """Everything :func:`~subsim.solve` and :func:`~subsim.problem.reporter.report` do for a monolithic problem.

    Attributes
    ----------
    problem : Problem
    grid : tuple of int
        Cells per state axis.
    epsilon : float, tuple of float or "auto"
        The relation's precision, or one per output ("auto": chosen by the design search).
    subcells : int
        Sub-cell snapping factor s.
    horizon : int
        Horizon H of the guarantee and of the Monte Carlo runs.
    feedback : tuple of float, "auto" or None
        Input share per input reserved for the interface feedback (None: K = 0).
    relation : {"stationary", "growing", "auto"}
        The relation kind asked for ("auto": :func:`~subsim.solve` tries each that applies).
    grid_choice : GridChoice or None
        How the grid was chosen, when the problem or the options said ``grid="auto"``.
    budget : Budget
        What the abstractions and syntheses may cost: it sizes an automatic grid and decides
        whether ``relation="auto"`` also tries a stationary relation after a growing one.
    couplings : tuple of str
        The constructions to run: the chosen one first, then the ones it is compared with.
    points : ndarray of shape (P, n)
        Initial states of the bounds and of the Monte Carlo checks.
    sets : dict of str to System or UncertainSystem
        The model restricted to each uncertainty set (``{"known": system}`` without Θ).
    true_theta : dict of str to float
        Parameters of the true system (empty without Θ).
    true_system : System
        The system the Monte Carlo checks simulate as the truth.
    dfa : DFA
        The specification's automaton.
    memory_estimate : int
        Bytes one abstraction and synthesis are estimated to need (checked against the budget).
    mc_runs, vertex_runs : int
        Monte Carlo runs per initial state at the true system and at each vertex of a set.
    seed : int
        Seed of the Monte Carlo runs and trajectories.
    n_trajectories : int
        Sample trajectories drawn in the figure.
    progress : bool
        Print progress lines and bars.
    client : dask.distributed.Client or None
        Where the design search and the Monte Carlo checks run (None: in this process).
    parameter_levels : dict of str to int or None
        Parts per uncertain dynamics parameter a growing relation's abstraction is robust over
        (the problem's, "auto" resolved; docs/method.md §5.9).
    mean_levels : tuple of int or None
        Levels per axis of the uncertain noise means, for a growing relation.
    """

    problem: Problem
    grid: tuple[int, ...]
    epsilon: float | tuple | str
    subcells: int
    horizon: int
    feedback: tuple[float, ...] | str | None
    relation: str
    grid_choice: GridChoice | None
    budget: Budget
    couplings: tuple[str, ...]
    points: np.ndarray
    sets: dict
    true_theta: dict
    true_system: System
    dfa: DFA
    memory_estimate: int
    mc_runs: int
    vertex_runs: int
    seed: int
    n_trajectories: int
    progress: bool
    client: object
    parameter_levels: dict | None = None
    mean_levels: tuple | None = None

    @property
    def coupling(self) -> str:
        """The chosen construction (``"joint"``, ``"transitive"``, ``"growing"``, ...)."""
        return self.couplings[0]

    @property
    def uncertain(self) -> bool:
        return isinstance(self.problem.system, UncertainSystem)

    @property
    def growing(self) -> bool:
        return self.coupling == "growing"


@dataclass(frozen=True, eq=False)
class NetworkPlan(_Progress):
    """Everything :func:`~subsim.solve` and the reporter do for a network problem.

    Attributes
    ----------
    problem : NetworkProblem
    couplings : tuple of str
        The coupling every subsystem uses first, then the one it is compared with.
    points : list of dict of str to ndarray
        Initial network states, one state per subsystem.
    true_theta : dict of str to dict of str to float
        True parameters per subsystem.
    mc_runs, vertex_runs, seed, progress, client
        As for :class:`Plan`.
    """

    problem: NetworkProblem
    couplings: tuple[str, ...]
    points: list
    true_theta: dict
    mc_runs: int
    vertex_runs: int
    seed: int
    progress: bool
    client: object

    @property
    def coupling(self) -> str:
        return self.couplings[0]


def make_plan(problem: Problem | NetworkProblem, **options) -> Plan | NetworkPlan:
    """Merge ``options`` into ``problem``'s settings and check everything a run will use.

    Parameters
    ----------
    problem : Problem or NetworkProblem
    **options
        For a monolithic problem: ``grid``, ``epsilon`` (a number, one per output, or "auto"), ``subcells``,
        ``horizon``, ``feedback`` (a share, one per input, 0, or "auto"), ``coupling``
        ("joint" or "transitive"), ``compare`` (also run the other coupling), ``relation``
        ("stationary", "growing" or "auto"), ``budget`` (a :class:`~subsim.abstraction.sizing.Budget`
        for ``grid="auto"``), ``x0`` (extra initial states), ``theta`` (true
        parameters), ``mc_runs``, ``vertex_runs``, ``seed``, ``n_trajectories``, ``progress``
        and ``client`` (a ``dask.distributed.Client`` or a scheduler address). A network
        takes ``coupling`` (it replaces every subsystem's design's), ``compare``, ``x0`` (flat network states),
        ``theta``
        (``{subsystem: {name: value}}``), ``mc_runs``, ``vertex_runs``, ``seed``,
        ``progress`` and ``client``.

    Returns
    -------
    Plan or NetworkPlan

    Raises
    ------
    ModelError
        On an invalid option; the error's ``argument`` names it.
    TypeError
        On an option this kind of problem does not take.
    GridTooLargeError
        If one abstraction and synthesis would not fit the memory budget.
    """
    if isinstance(problem, NetworkProblem):
        return _network_plan(problem, **options)
    if isinstance(problem, Problem):
        return _plan(problem, **options)
    raise ModelError(f"problem must be a Problem or a NetworkProblem (see subsim.load_problem), got "
                     f"{type(problem).__name__}", argument="problem")


def _non_negative_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ModelError(f"{name} must be an integer >= 0, got {value!r}", argument=name)
    return int(value)


def _runs(problem, mc_runs, vertex_runs) -> tuple[int, int]:
    """Monte Carlo runs at the truth and per vertex (0: no check, no vertex checks)."""
    runs = _non_negative_int(problem.mc_runs if mc_runs is None else mc_runs, "mc_runs")
    return runs, max(100, runs // 10) if vertex_runs is None else _non_negative_int(vertex_runs, "vertex_runs")


def _couplings(coupling: str, compare: bool) -> tuple[str, ...]:
    if coupling not in COUPLINGS:
        raise ModelError(f"coupling must be one of {COUPLINGS}, got {coupling!r}", argument="coupling")
    return (coupling,) + (tuple(c for c in COUPLINGS if c != coupling) if compare else ())


def _epsilon(value) -> float | tuple | str:
    """A positive ε, a tuple of them (one per output), or "auto"."""
    if isinstance(value, str) and value == "auto":
        return value
    try:
        eps = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        eps = np.array(np.nan)
    if eps.ndim > 1 or eps.size == 0 or not (np.all(np.isfinite(eps)) and np.all(eps > 0)):
        raise ModelError(f"epsilon must be a positive number, a list of them (one per output) or 'auto', got "
                         f"{value!r}", argument="epsilon")
    return float(eps) if eps.ndim == 0 else tuple(eps.tolist())


def feedback_share(value, n_inputs: int):
    """A feedback setting as a per-input tuple, None (K = 0) or "auto".

    Parameters
    ----------
    value : float, sequence of float, "auto" or None
        A share for every input, one per input, 0 or None for no feedback, or "auto".
    n_inputs : int

    Returns
    -------
    tuple of float, "auto" or None
    """
    if value is None or (isinstance(value, str) and value == "auto"):
        return value
    if np.ndim(value) == 0:
        return None if float(value) == 0 else (float(value),) * n_inputs
    return tuple(float(v) for v in value)


def _points(points, system: System) -> np.ndarray:
    for p in points:
        if len(p) != system.n_states:
            raise ModelError(f"x0 {list(p)} has {len(p)} coordinates, the state has {system.n_states}",
                             argument="x0")
    pts = np.asarray(points, dtype=float).reshape(-1, system.n_states)
    inside = system.state_space.contains(pts)
    if not np.all(inside):
        bad = pts[int(np.argmin(inside))]
        raise ModelError(f"x0 {bad.tolist()} lies outside the state space {system.state_space!r}", argument="x0")
    return pts


def _initial_model(base: System, truth: System, horizon: int) -> System:
    """The model whose states the initial points are: the full model's, for a reduced one (docs/method.md §5.8)."""
    tube = getattr(base, "reduction_relation", None)
    if tube is None:
        return base
    if horizon > tube.horizon:
        raise ModelError(f"the reduction bounds the output error for {tube.horizon} steps, the plan's horizon is "
                         f"{horizon}: set the reduction's horizon (specification.horizon) to it", argument="horizon")
    return truth


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ModelError(f"{name} must be a positive integer, got {value!r}", argument=name)
    return int(value)


def _grid(counts, n_states: int) -> tuple[int, ...]:
    if isinstance(counts, str):
        raise ModelError(f"grid must be {n_states} cell counts or 'auto', got {counts!r}", argument="grid")
    counts = tuple(counts)
    if len(counts) != n_states or any(int(c) < 1 for c in counts):
        raise ModelError(f"grid needs {n_states} cell counts (positive integers), got {list(counts)}",
                         argument="grid")
    return tuple(int(c) for c in counts)


def _sets(problem: Problem, theta) -> tuple[dict, dict]:
    """The model restricted to each uncertainty set, and the true parameters (none without Θ)."""
    model = problem.system
    if isinstance(model, UncertainSystem):
        if theta and problem.true_system is not None:
            raise ModelError(f"problem {problem.name!r} simulates {problem.true_system.name!r} as the truth; theta "
                             "is not used", argument="theta")
        sets = {name: model.with_parameters(box) for name, box in problem.parameter_sets.items()}
        true_theta = model.parameters.complete({**problem.true_theta, **(theta or {})})
        bad = [k for k, v in true_theta.items() if not np.isfinite(v)]
        if bad:
            raise ModelError(f"theta must be finite, got {bad[0]} = {true_theta[bad[0]]}", argument="theta")
        return sets, true_theta
    if theta:
        raise ModelError(f"problem {problem.name!r} has no uncertain parameters; theta is not used",
                         argument="theta")
    return {"known": model}, {}


def growing_applies(model, share) -> bool:
    """Whether a growing relation applies to ``model`` with the feedback ``share`` (:func:`growing_form_for` says).

    Parameters
    ----------
    model : System or UncertainSystem
    share : tuple of float, "auto" or None
        The plan's feedback setting.
    """
    try:
        growing_form_for(model, share)
    except ModelError:
        return False
    return True


def growing_form_for(model, share) -> str:
    """The form of the growing relation for a feedback setting, in words (:func:`growing_form`).

    "auto" is judged as the search does: with the largest share it tries (the cancelling
    interface needs one; a model without it gets ``u = û + K e``), and else without feedback.

    Parameters
    ----------
    model : System or UncertainSystem
    share : tuple of float, "auto" or None
        The plan's feedback setting.

    Raises
    ------
    ModelError
        Naming why no form applies (without feedback, for "auto").
    """
    if share != "auto":
        return growing_form(model, share)
    try:
        return growing_form(model, growing_shares(model.nominal)[-1]) + " (with a feedback share)"
    except ModelError:
        return growing_form(model, None)


def stationary_over_budget(plan: Plan, model) -> str | None:
    """Why ``relation = "auto"`` skips the stationary design after the growing one: its estimated cost
    exceeds the time budget (None where it fits).

    Parameters
    ----------
    plan : Plan
    model : System or UncertainSystem
        The set's model.
    """
    seconds = design_seconds(plan, model, "stationary")[0]
    if seconds <= plan.budget.seconds:
        return None
    return (f"its design search is estimated at {seconds:.0f} s, over the time budget of {plan.budget.seconds:.0f} s "
            "(raise budget_seconds to try it)")


def level_count(plan: Plan, model) -> int:
    """Dynamics levels a growing design of ``plan`` gathers every input over (1 without; docs/method.md §5.9).

    Parameters
    ----------
    plan : Plan
    model : System or UncertainSystem
        The set's model.
    """
    split = set_parameter_levels(model, plan.parameter_levels)
    return 1 if split is None else split.n_levels


def _mean_kernels(plan: Plan, model) -> int:
    """Kernels per correlation of a growing design over the plan's noise-mean levels (1 without; method §5.9)."""
    means = set_mean_levels(model, plan.mean_levels)
    return robust_kernels(None if means is None else means.offsets)


def design_seconds(plan: Plan, model, kind: str, n_sets: int = 1, n_compared: int = 0,
                   growing_search: tuple[int, int] | None = None) -> tuple[float, tuple[int, int, int, int]]:
    """Estimated seconds of the designs and syntheses a run of ``plan`` makes on its grid, and what they count.

    Parameters
    ----------
    plan : Plan
    model : System or UncertainSystem
        The set's model.
    kind : {"stationary", "growing", "auto"}
    n_sets, n_compared : int
        As for :func:`run_cost`.
    growing_search : tuple of int, optional
        As for :func:`run_cost`.

    Returns
    -------
    (float, tuple of int)
        The seconds, and :func:`run_cost`'s ``(syntheses, abstractions, coupling_builds, regions)``.
    """
    cost = run_cost(kind, plan.epsilon, plan.feedback, model, n_sets, n_compared, plan.problem.coupling_regions,
                    growing_search=growing_search)
    syntheses, abstractions, builds, regions = cost
    seconds = run_seconds(int(np.prod(plan.grid)), int(np.prod(plan.problem.input_levels)), plan.horizon,
                          plan.dfa.varying_per_step(plan.horizon), syntheses=syntheses, coupling_builds=builds,
                          regions=regions, pair_seconds=pair_seconds(model.nominal),
                          fft_points=correlation_points(model.nominal, plan.grid, plan.problem.subcells, sampled=True)
                          * _mean_kernels(plan, model),
                          abstractions=abstractions, levels=level_count(plan, model))
    return seconds, cost


def run_cost(kind: str, epsilon, share, model, n_sets: int, n_compared: int, coupling_regions,
             growing_search: tuple[int, int] | None = None) -> tuple[int, int, int, int]:
    """Syntheses, abstractions and stationary relations (with a per-cell δ) a run performs, design searches included.

    Parameters
    ----------
    kind : {"stationary", "growing", "auto"}
    epsilon, share
        The plan's ε and feedback settings ("auto" means a search).
    model : System or UncertainSystem
        A stationary relation's δ is computed per cell for an uncertain or nonlinear model;
        a known linear model's is a closed form and costs nothing here.
    n_sets : int
        Uncertainty sets solved.
    n_compared : int
        Stationary constructions run for comparison per set.
    coupling_regions : sequence of int or None
        The problem's coupling regions (counted for a nonlinear model's stationary relation).
    growing_search : tuple of int, optional
        The syntheses and abstractions of one set's growing search where they are known
        (:func:`growing_search_size`); otherwise :data:`GROWING_FINALISTS` syntheses on one
        abstraction per share tried.

    Notes
    -----
    With ``kind="auto"`` (for a model a growing relation applies to; otherwise the caller
    passes "stationary") only the growing search and the stationary syntheses are counted:
    the stationary relations are built only where their whole cost fits the budget
    (:func:`~subsim.solve` decides, and says so), so the grid is not sized down for them.

    Returns
    -------
    tuple of int
        ``(syntheses, abstractions, coupling_builds, regions)`` for
        :func:`~subsim.abstraction.sizing.choose_grid`.
    """
    shares = len(GROWING_SHARES) + 1 if share == "auto" else 1  # "auto" tries no feedback too
    growing, growing_built = (shares * GROWING_FINALISTS, shares) if growing_search is None \
        else (int(growing_search[0]), int(growing_search[1]))
    searched = epsilon == "auto" or share == "auto"
    candidates = (len(FEEDBACK_SHARES) if share == "auto" else 1) * (len(EPSILON_FACTORS) if epsilon == "auto"
                                                                      else 1)
    # a surrogate runs over a fifth of the horizon; the winner gets one full synthesis and one more relation
    stationary = 1 + (int(np.ceil(0.2 * candidates)) if searched else 0)
    # with "auto" the growing search always runs; the stationary one only where its cost fits (solve says)
    builds = (candidates + 1 if searched else 1) if kind == "stationary" else 0
    one = {"growing": growing, "stationary": stationary, "auto": growing + stationary}[kind]
    # every stationary synthesis counts its own abstraction; a growing search one per share
    built = {"growing": growing_built, "stationary": stationary, "auto": growing_built + stationary}[kind]
    # a known model the cancelling interface makes linear has one LMI and a scalar δ, like a linear one
    linear = isinstance(model.nominal, LinearSystem) or _cancels(model, share)
    per_cell = isinstance(model, UncertainSystem) or not linear
    regions = 0 if linear or kind != "stationary" else int(np.prod(coupling_regions or (1,)))
    return (n_sets * (one + n_compared), n_sets * (built + n_compared), n_sets * (builds + n_compared) * per_cell,
            regions)


def searched_shares(model, share) -> list:
    """The shares a growing search of the plan's feedback setting tries: "auto" its shares and no feedback
    (:func:`~subsim.synthesis.design.search_growing`), else the one given.

    Parameters
    ----------
    model : System or UncertainSystem
    share : tuple, None or "auto"
    """
    return growing_shares(model.nominal) + [None] if share == "auto" else [share]


def growing_search_size(model, grid: Grid, input_levels, subcells: int, horizon: int, share,
                        parameter_levels=None) -> tuple[int, int]:
    """``(syntheses, abstractions)`` of one set's growing search on ``grid``: one synthesis per distinct
    gain, at most :data:`GROWING_FINALISTS`, on one abstraction for every share it tries
    (:func:`~subsim.synthesis.design.search_growing`).

    Computing the candidates' boxes takes a fraction of a second to a few seconds; a share the
    interface does not fit counts none (the search skips it). "auto" tries no feedback too.

    Parameters
    ----------
    model : System or UncertainSystem
    grid : Grid
    input_levels : int or sequence of int
    subcells, horizon : int
    share : tuple, None or "auto"
        The plan's feedback setting.
    parameter_levels : ParameterLevels, optional
        The dynamics levels the search's relations carry (they change which shares fit).
    """
    total = shares = 0
    for sh in searched_shares(model, share):
        try:
            total += len(growing_finalists(model, grid, input_levels, subcells, horizon, sh,
                                           parameter_levels=parameter_levels)[2])
            shares += 1
        except ModelError:
            continue
    return total, shares


def _cancels(model, share) -> bool:
    """Whether a stationary relation of ``model`` with the feedback ``share`` takes the cancelling interface."""
    if not isinstance(share, tuple):  # none, or searched (the search tries no feedback too)
        return False
    nominal = model.nominal
    grid = Grid(nominal.state_space, (2,) * nominal.n_states)  # exactness does not depend on the cells
    return exact_interface(model, grid, 1, share, list(range(nominal.n_inputs))) is not None


#: Times the grid is sized again for the syntheses the growing search makes on the last grid chosen.
SIZING_ROUNDS = 3


def _auto_grid(problem: Problem, kind: str, eps, share, runs: int, dfa: DFA, subcells: int, horizon: int,
               budget: Budget, levels: dict | None = None) -> GridChoice:
    """The grid of ``grid="auto"``: what ``runs`` (sets times constructions) cost, fitted to the budget.

    With dynamics levels every input is gathered once per level (docs/method.md §5.9): the grid
    choice counts the levels' means and scores (for the stationary candidate of "auto" too, an upper
    estimate)."""
    model = problem.system
    split = set_parameter_levels(model, levels)
    n_sets = len(problem.parameter_sets) or 1
    if kind == "auto" and not growing_applies(model, share):
        # the stationary relation is then the only candidate, and all of its cost is the run's
        kind = "stationary"
    # "auto" holds the growing design's abstraction while it designs the stationary one
    copies = 2 if kind == "auto" else 1

    def fitted(search) -> GridChoice:
        syntheses, abstractions, builds, regions = run_cost(kind, eps, share, model, n_sets, runs // n_sets - 1,
                                                            problem.coupling_regions, growing_search=search)
        return choose_grid(model.nominal, int(np.prod(problem.input_levels)), horizon=horizon,
                           n_dfa_states=dfa.n_states, varying_dfa_states=dfa.varying_per_step(horizon),
                           subcells=subcells, syntheses=syntheses, coupling_builds=builds, regions=regions,
                           copies=copies, budget=budget, abstractions=abstractions,
                           levels=1 if split is None else split.n_levels)

    choice = fitted(None)
    if kind not in ("growing", "auto"):
        return choice
    # the default count assumes every share and five gains each; the search often makes far fewer syntheses
    # (distinct gains, shares that fit): size the grid for those, and keep the finer grid where the search
    # makes no more of them there than were counted; where it makes more (a share fits only there), size
    # again for that count
    def searched(counts):
        return growing_search_size(model, Grid(model.nominal.state_space, counts), problem.input_levels, subcells,
                                   horizon, share, split)

    search = searched(choice.counts)
    if not search[0]:
        return choice
    for _ in range(SIZING_ROUNDS):
        finer = fitted(search)
        there = searched(finer.counts)
        if there[0] <= search[0]:
            return finer
        search = there  # more shares fit on the finer grid: size again for what the search makes there
    return choice


#: Cells of the grid on which ``parameter_levels = "auto"`` weighs the boxes with and without the levels.
LEVELS_PROBE_CELLS = 160_000
#: The levels are kept where they leave at most this share of the boxes' growth (every input is gathered
#: once per level, which the grid pays for).
LEVELS_GAIN = 0.8


def _levels(problem: Problem, kind: str, share) -> tuple:
    """The levels of Θ a growing design carries: the dynamics parameters' counts ("auto" resolved) and the
    noise means'; none for a stationary design (docs/method.md §5.9)."""
    if kind not in ("growing", "auto"):
        return None, None
    levels = problem.parameter_levels
    return (_auto_levels(problem, share) if levels == "auto" else levels), problem.mean_levels


def _auto_levels(problem: Problem, share) -> dict | None:
    """:func:`~subsim.coupling.levels.auto_parameter_levels` where they shrink the least growth of the boxes
    (over the shares the search tries, on a probe grid) to at most :data:`LEVELS_GAIN` of it, or where
    no share fits without them; else None."""
    counts = auto_parameter_levels(problem.system)
    if counts is None:
        return None
    model = problem.system
    n = model.nominal.n_states
    grid = Grid(model.nominal.state_space, [max(20, round(LEVELS_PROBE_CELLS ** (1 / n)))] * n)
    widths = model.nominal.narrowest_region_widths()
    def least_growth(levels):
        growth = []
        for sh in searched_shares(model, share):
            try:
                found = growing_finalists(model, grid, problem.input_levels, problem.subcells, problem.horizon, sh,
                                          finalists=1, parameter_levels=levels)[2]
            except ModelError:
                continue
            growth.append(float(np.sum(found[0].halfwidths[1:] / widths)))
        return min(growth, default=None)

    try:
        plain = least_growth(None)
        split = least_growth(set_parameter_levels(model, counts))
    except ModelError:  # no growing relation applies: nothing to split
        return None
    if split is None:
        return None
    return counts if plain is None or split <= LEVELS_GAIN * plain else None


def _checked_memory(model, counts, n_inputs: int, subcells: int, dfa: DFA, horizon: int, levels, means) -> int:
    """One abstraction and synthesis's estimated bytes on ``counts``, with the levels of Θ (refused over budget)."""
    split, mean_split = set_parameter_levels(model, levels), set_mean_levels(model, means)
    return check_memory(model.nominal, counts, n_inputs, n_levels=1 if split is None else split.n_levels,
                        subcells=subcells, mean_offsets=None if mean_split is None else mean_split.offsets,
                        n_dfa_states=dfa.n_states, horizon=horizon, varying_dfa_states=dfa.varying_per_step(horizon))


def _budget(budget, problem: Problem) -> Budget:
    if budget is not None and not isinstance(budget, Budget):
        raise ModelError(f"budget must be a subsim.Budget, got {type(budget).__name__}", argument="budget")
    return budget or problem.budget or Budget()


def _plan(problem: Problem, *, grid: Sequence[int] | str | None = None, epsilon=None, subcells: int | None = None,
          horizon: int | None = None, feedback=None, coupling: str = "joint", compare: bool | None = None,
          relation: str | None = None, budget: Budget | None = None, x0: Sequence[Sequence[float]] = (),
          theta: Mapping[str, float] | None = None, mc_runs: int | None = None, vertex_runs: int | None = None,
          seed: int = 0, n_trajectories: int = 8, progress: bool = True, client=None) -> Plan:
    model = problem.system
    base = model.nominal
    eps = _epsilon(problem.epsilon if epsilon is None else epsilon)
    s = _positive_int(problem.subcells if subcells is None else subcells, "subcells")
    T = _positive_int(problem.horizon if horizon is None else horizon, "horizon")
    kind = problem.relation if relation is None else relation
    if kind not in RELATIONS:
        raise ModelError(f"relation must be one of {RELATIONS}, got {kind!r}", argument="relation")
    share = feedback_share(problem.feedback if feedback is None else feedback, base.n_inputs)
    runs, n_vertex_runs = _runs(problem, mc_runs, vertex_runs)
    sets, true_theta = _sets(problem, theta)
    # a known system has one relation: there is no other coupling to compare it with
    compare = isinstance(model, UncertainSystem) and (problem.compare_couplings if compare is None else bool(compare))
    couplings = _couplings(coupling, compare)
    if kind == "growing":
        # the stationary comparison needs an epsilon
        couplings = ("growing",) + (COUPLINGS if compare and eps != "auto" else ())
    truth = problem.true_system if problem.true_system is not None else (
        model.at(true_theta) if isinstance(model, UncertainSystem) else model)
    dfa = to_dfa(problem.spec, base.atoms)
    n_inputs = int(np.prod(problem.input_levels))
    budget = _budget(budget, problem)
    grid = problem.grid if grid is None else grid
    levels, means = _levels(problem, kind, share)
    choice = _auto_grid(problem, kind, eps, share, len(sets) * len(couplings), dfa, s, T, budget, levels) \
        if isinstance(grid, str) and grid == "auto" else None
    counts = _grid(grid if choice is None else choice.counts, base.n_states)
    estimate = _checked_memory(model, counts, n_inputs, s, dfa, T, levels, means)
    return Plan(problem=problem, grid=counts, epsilon=eps, subcells=s, horizon=T, feedback=share,
                relation=kind, grid_choice=choice, budget=budget, couplings=couplings,
                points=_points(list(problem.x0) + [tuple(p) for p in x0], _initial_model(base, truth, T)),
                sets=sets, true_theta=true_theta, true_system=truth, dfa=dfa, memory_estimate=estimate,
                mc_runs=runs, vertex_runs=n_vertex_runs, seed=_non_negative_int(seed, "seed"),
                n_trajectories=_positive_int(n_trajectories, "n_trajectories"), progress=bool(progress),
                client=as_client(client), parameter_levels=levels, mean_levels=means)


def split_state(network: Network, flat: Sequence[float]) -> dict[str, np.ndarray]:
    """Split a flat network state (subsystems in network order) into per-subsystem states.

    Parameters
    ----------
    network : Network
    flat : sequence of float
        The subsystems' states one after the other.

    Returns
    -------
    dict of str to ndarray
    """
    sizes = {n: s.nominal.n_states for n, s in network.subsystems.items()}
    flat = np.asarray(flat, dtype=float)
    if flat.size != sum(sizes.values()):
        raise ModelError(f"a network state has {sum(sizes.values())} coordinates "
                         f"({', '.join(f'{n}: {k}' for n, k in sizes.items())}), got {flat.size}", argument="x0")
    out, i = {}, 0
    for n, k in sizes.items():
        out[n] = flat[i:i + k]
        i += k
    return out


def _network_theta(network: Network, problem: NetworkProblem, theta) -> dict:
    merged = {n: dict(v) for n, v in problem.true_theta.items()}
    for n, values in (theta or {}).items():
        merged.setdefault(n, {}).update(values)
    out = {}
    for n, values in merged.items():
        if n not in network.subsystems:
            raise ModelError(f"theta names unknown subsystem {n!r}; subsystems: {list(network.subsystems)}",
                             argument="theta")
        model = network.subsystems[n].model
        if not isinstance(model, UncertainSystem):
            raise ModelError(f"subsystem {n!r} has no uncertain parameters", argument="theta")
        out[n] = model.parameters.complete(values)
    return out


def _network_plan(problem: NetworkProblem, *, coupling: str = "joint", compare: bool | None = None,
                  x0: Sequence[Sequence[float]] = (), theta: Mapping[str, Mapping[str, float]] | None = None,
                  mc_runs: int | None = None, vertex_runs: int | None = None, seed: int = 0, progress: bool = True,
                  client=None, **monolithic) -> NetworkPlan:
    given = [k for k in MONOLITHIC_OPTIONS if monolithic.get(k) is not None]
    unknown = sorted(set(monolithic) - set(MONOLITHIC_OPTIONS))
    if unknown:
        raise TypeError(f"make_plan() got unexpected options {unknown} for a network problem")
    if given:
        raise ModelError(f"{', '.join(given)} do not apply to the network problem {problem.name!r}; its local "
                         "designs are fixed in the problem", argument=given[0])
    couplings = _couplings(coupling, problem.compare_couplings if compare is None else bool(compare))
    runs, n_vertex_runs = _runs(problem, mc_runs, vertex_runs)
    first = next(iter(problem.networks.values()))
    points = [split_state(first, [c for n in first.subsystems for c in p[n]]) for p in problem.x0]
    points += [split_state(first, p) for p in x0]
    for p in points:
        for n, xi in p.items():
            space = first.subsystems[n].nominal.state_space
            if not space.contains(xi):
                raise ModelError(f"x0 of {n!r} = {xi.tolist()} lies outside its state space {space!r}",
                                 argument="x0")
    return NetworkPlan(problem=problem, couplings=couplings, points=points,
                       true_theta=_network_theta(first, problem, theta), mc_runs=runs, vertex_runs=n_vertex_runs,
                       seed=_non_negative_int(seed, "seed"), progress=bool(progress), client=as_client(client))
