"""The pipeline from a problem to a guarantee: :func:`solve` returns a :class:`Solution` and writes nothing.

For each uncertainty set of a plan (docs/architecture.md, "The pipeline"): the design (ε and
the feedback share, searched where the problem says "auto"), the relation from the
registry of constructions, the abstraction of the nominal model, robust value iteration,
and the refined controller; then the same for each construction the plan compares with.
Monte Carlo checks, ``summary.json``, arrays and figures are the reporter's
(:func:`~subsim.problem.reporter.report`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..abstraction.abstraction import abstract
from ..abstraction.grid import Grid
from ..controller.refined import RefinedController
from ..coupling.relate import growing_report, relation_for
from ..coupling.levels import set_mean_levels, set_parameter_levels
from ..coupling.report import CouplingReport
from ..errors import InfeasibleCouplingError, ModelError
from ..synthesis.design import DesignSearch, abstract_inputs, choose_design, epsilon_text, search_growing
from ..synthesis.value_iteration import synthesize
from .plan import NetworkPlan, Plan, make_plan, stationary_over_budget
from .problem import NetworkProblem, Problem
from .solution import SetSolution, Solution
from .solve_network import solve_network

__all__ = ["solve"]


def solve(problem: Problem | NetworkProblem | Plan | NetworkPlan, **options) -> Solution:
    """Design, couple, abstract and synthesise a problem: the bounds and controllers, in memory.

    Parameters
    ----------
    problem : Problem, NetworkProblem, Plan or NetworkPlan
        From :func:`~subsim.load_problem`, a built-in case (``subsim.cases.CASES``), or
        built in Python; a network problem runs its local syntheses and the global bound.
        A plan is solved as it is.
    **options
        Overrides of the problem's settings, checked by
        :func:`~subsim.problem.plan.make_plan` (``grid``, ``epsilon``, ``feedback``,
        ``horizon``, ``coupling``, ``progress``, ``client``, ...); the Monte Carlo options
        (``mc_runs``, ``theta``, ``seed``, ...) are kept in the plan for
        :func:`~subsim.problem.reporter.report`.

    Returns
    -------
    Solution

    Notes
    -----
    Nothing is written: :func:`~subsim.problem.reporter.report` runs the Monte Carlo checks
    and writes ``summary.json``, the arrays and the figures (``subsim run`` is
    ``report(solve(make_plan(problem, ...)), out)``).

    Examples
    --------
    >>> import subsim
    >>> problem = subsim.load_problem("benchmarks/arch/van-der-pol.toml")  # doctest: +SKIP
    >>> solution = subsim.solve(problem, grid=(200, 200))                  # doctest: +SKIP
    >>> solution.lower_bound([-1.0, 1.0])                                  # doctest: +SKIP
    """
    if isinstance(problem, (Plan, NetworkPlan)):
        if options:
            raise ModelError(f"a plan is solved as it is; options {sorted(options)} belong in make_plan",
                             argument="options")
        plan = problem
    else:
        plan = make_plan(problem, **options)
    if isinstance(plan, NetworkPlan):
        return solve_network(plan)
    start = time.perf_counter()
    timings = {"design_search": 0.0, "coupling": 0.0, "abstraction": 0.0, "synthesis": 0.0}
    grid = Grid(plan.problem.system.nominal.state_space, plan.grid)
    if plan.grid_choice is not None:
        plan.log(plan.grid_choice.describe())
    # every set's design first: an infeasible ε is reported before any abstraction is built
    designs = {name: _design(plan, grid, name, model, timings) for name, model in plan.sets.items()}
    runs = {}
    for name, model in plan.sets.items():
        runs.update(_solve_set(plan, grid, name, model, designs[name], timings))
    timings["total"] = time.perf_counter() - start
    return Solution(plan, runs, timings)


@dataclass
class _Design:
    """A set's ε, feedback share and the chosen construction's relation (or the search that found them)."""

    epsilon: float | None
    feedback: tuple | None
    relation: object
    report: CouplingReport
    search: DesignSearch | None = None
    abstraction: object | None = None
    result: object | None = None
    construction: str = ""
    relation_choice: list | None = None


def _design(plan: Plan, grid: Grid, name: str, model, timings: dict) -> _Design:
    if plan.relation == "auto":
        return _auto_design(plan, grid, name, model, timings)
    if plan.growing:
        return _growing_design(plan, name, model, timings)
    return _stationary_design(plan, grid, name, model, timings)


def _growing_design(plan: Plan, name: str, model, timings: dict) -> _Design:
    share = plan.feedback
    levels = set_parameter_levels(model, plan.parameter_levels)
    means = set_mean_levels(model, plan.mean_levels)
    if levels is not None or means is not None:
        plan.log(f"{name}: growing relations over levels of Θ (docs/method.md §5.9): "
                 + ", ".join(([f"parameters {dict(levels.counts)}"] if levels else [])
                             + ([f"noise means {list(means.counts)} per axis"] if means else [])))
    found = search_growing(model, plan.dfa, plan.grid, plan.problem.input_levels, plan.points, horizon=plan.horizon,
                           subcells=plan.subcells, feedbacks=None if share == "auto" else [share], log=plan.log,
                           mean_levels=means, parameter_levels=levels)
    timings["design_search"] += found.seconds
    relation = found.relation
    plan.log(f"{name}: growing relation, feedback {found.share}, h_0 "
             f"{np.round(relation.halfwidths[0], 4).tolist()} -> h_{plan.horizon} "
             f"{np.round(relation.halfwidths[-1], 4).tolist()}")
    eps = None if plan.epsilon == "auto" else plan.epsilon
    return _Design(eps, found.share, relation, growing_report(relation, found.rows),
                   abstraction=found.abstraction, result=found.result, construction="growing")


def _auto_design(plan: Plan, grid: Grid, name: str, model, timings: dict) -> _Design:
    """Each relation kind that applies, designed and synthesised; the better mean bound at the plan's points kept.

    Every candidate's bound is sound for its own relation and controller, so keeping the best
    after looking at the bounds is (as for ε in the design search) a choice of which proven
    statement to make, not a weakening of one.
    """
    tried, designs = [], []
    for kind, build in (("growing", _growing_design), ("stationary", _stationary_design)):
        t = time.perf_counter()
        over = stationary_over_budget(plan, model) if kind == "stationary" else None
        if over and designs:
            tried.append({"relation": kind, "applies": True, "skipped": over, "seconds": 0.0})
            plan.log(f"{name}: stationary relation not tried: {over}")
            continue
        if over:
            # the only kind left: it runs, but the user is told it will take longer than the budget
            plan.log(f"{name}: WARNING: the growing relation does not apply, so the stationary one is designed "
                     f"although {over}")
        try:
            design = build(plan, name, model, timings) if kind == "growing" else build(plan, grid, name, model,
                                                                                        timings, searched=True)
        except (ModelError, InfeasibleCouplingError) as exc:
            # a kind that does not apply (or admits no feasible design) is said, and the other decides
            tried.append({"relation": kind, "applies": False, "why": str(exc), "seconds": time.perf_counter() - t})
            plan.log(f"{name}: {kind} relation does not apply: {exc}")
            continue
        bound = float(np.mean(design.result.lower_bound(plan.points)))
        tried.append({"relation": kind, "applies": True, "coupling": design.report.construction,
                      "mean_bound": bound, "seconds": time.perf_counter() - t})
        designs.append((bound, design))
    if not designs:
        raise ModelError(f"no relation applies to {plan.problem.name!r}: " + "; ".join(
            f"{row['relation']}: {row['why']}" for row in tried), argument="relation")
    bound, best = max(designs, key=lambda item: item[0])
    plan.log(f"{name}: relation auto chose {best.construction} (mean bound {bound:.4f}; " + ", ".join(
        f"{row['relation']} {row['mean_bound']:.4f} in {row['seconds']:.1f} s" if "mean_bound" in row else
        f"{row['relation']} {'skipped' if row['applies'] else 'not applicable'}" for row in tried) + ")")
    for row in tried:
        row["chosen"] = row["relation"] == ("growing" if best.construction == "growing" else "stationary")
    best.relation_choice = tried
    stationary = [d for _, d in designs if d.construction != "growing"]
    if best.construction == "growing" and stationary:
        # the comparisons of the plan run at the stationary design's ε
        best.epsilon = stationary[0].epsilon
    return best


def _stationary_design(plan: Plan, grid: Grid, name: str, model, timings: dict, *, searched: bool = False) -> _Design:
    """The stationary relation's design: searched where ε or the share is "auto" (or ``searched``, so that the
    synthesis is there to compare), else built directly."""
    problem, share = plan.problem, plan.feedback
    t = time.perf_counter()
    if searched or plan.epsilon == "auto" or share == "auto":
        plan.log(f"{name}: choosing the design (coupling {plan.coupling})")
        search = choose_design(
            model, plan.dfa, plan.grid, problem.input_levels, plan.points, horizon=plan.horizon,
            subcells=plan.subcells, regions=problem.coupling_regions, coupling=plan.coupling,
            epsilons=None if plan.epsilon == "auto" else [plan.epsilon],
            feedbacks=None if share == "auto" else [share], log=plan.log, client=plan.client)
        timings["design_search"] += search.seconds["total"]
        plan.log(f"{name}: chose epsilon={epsilon_text(search.best.epsilon)}, feedback={search.best.feedback} in "
                 f"{search.seconds['total']:.1f} s")
        return _Design(search.best.epsilon, search.best.feedback, search.relation, search.report, search,
                       abstraction=search.abstraction, result=search.result, construction=plan.coupling)
    relation, report = relation_for(model, grid, abstract_inputs(model.nominal, problem.input_levels, share),
                                    plan.subcells, plan.epsilon, regions=problem.coupling_regions,
                                    feedback=share, coupling=plan.coupling)
    timings["coupling"] += time.perf_counter() - t
    return _Design(plan.epsilon, share, relation, report, construction=plan.coupling)


def _solve_set(plan: Plan, grid: Grid, name: str, model, design: _Design, timings: dict) -> dict:
    """The set's solution for each construction of the plan, keyed ``name`` and ``name/coupling``."""
    problem, nominal = plan.problem, model.nominal
    inputs = abstract_inputs(nominal, problem.input_levels, design.feedback)
    search = design.search
    ab = design.abstraction  # one abstraction serves every construction
    runs = {}
    # the design's construction first, then the plan's comparisons (which need an ε); with relation "auto"
    # and no comparison asked for, the plan's one stationary construction was a candidate, not a comparison
    compared = tuple(c for c in plan.couplings if c != design.construction)
    if design.epsilon is None or (plan.relation == "auto" and len(plan.couplings) == 1):
        compared = ()
    for cname in (design.construction,) + compared:
        chosen = cname == design.construction
        if chosen:
            relation, report = design.relation, design.report
        else:
            if ab is not None and (ab.level_systems is not None or ab.operator.mean_offsets is not None):
                ab = None  # the stationary comparisons do not carry levels of Θ: their own abstraction
            t = time.perf_counter()
            relation, report = relation_for(model, grid, inputs, plan.subcells, design.epsilon,
                                            regions=problem.coupling_regions, feedback=design.feedback,
                                            coupling=cname)
            timings["coupling"] += time.perf_counter() - t
        if ab is None:
            t = time.perf_counter()
            ab = abstract(nominal, plan.grid, inputs, subcells=plan.subcells, n_dfa_states=plan.dfa.n_states,
                          horizon=plan.horizon, varying_dfa_states=plan.dfa.varying_per_step(plan.horizon))
            timings["abstraction"] += time.perf_counter() - t
        ranges = ", ".join(f"{k} {lo:.4g}..{hi:.4g}" for k, (lo, hi) in report.ranges().items())
        plan.log(f"{name}/{cname}: {report.construction} coupling, epsilon={relation.epsilon:g}, {ranges}")
        t = time.perf_counter()
        if chosen and design.result is not None:
            # the search's synthesis of the chosen design: kept once, not twice
            result, design.result = design.result, None
            if search is not None:
                search.result, search.abstraction = None, None
        else:
            result = synthesize(ab, plan.dfa, relation, horizon=plan.horizon, progress=plan.progress, model=model)
            timings["synthesis"] += time.perf_counter() - t
        plan.log(f"{name}/{cname}: synthesis over {plan.horizon} steps in {time.perf_counter() - t:.2f} s")
        # only 2-D problems draw the value maps
        value_map = result.value_map(ab.labelling(result.label_precision, result.dfa.atoms)) \
            if nominal.n_states == 2 else None
        runs[name if chosen else f"{name}/{cname}"] = SetSolution(
            name, cname, result, RefinedController.from_result(result), relation, report, design.feedback,
            np.asarray(result.lower_bound(plan.points), dtype=float), value_map, search if chosen else None,
            design.relation_choice if chosen else None)
    design.abstraction = None  # the set is done: its abstraction need not outlive it
    return runs
