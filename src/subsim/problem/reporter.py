"""The reporter: Monte Carlo checks of a solution, ``summary.json``, the arrays and the figures.

:func:`report` is the only step that writes. It writes the synthesis results and the
controllers first, then ``summary.json`` with the validation "running", runs the Monte Carlo
checks of the true system and of every vertex of each set, draws the figures, and writes
``summary.json`` again with the validation "done" (or "failed" and the error, keeping
everything written before it). Every file is written atomically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..abstraction.grid import Grid
from ..controller.simulate import MonteCarloEstimate, clopper_pearson, monte_carlo, simulate
from ..coupling.relate import LEVEL_DETAILS
from ..errors import ModelError
from ..parallel import run_tasks
from ..threads import processes_for
from .diagnosis import diagnose
from .plan import NetworkPlan, Plan
from .plotting import plot_bound_comparison, plot_outputs, plot_trajectories, plot_value_maps
from .reporter_network import report_network, summary_of_network
from .solution import Solution
from .summary import holds_for, peak_rss_mb, validated_summary

__all__ = ["report", "summary_of"]


#: What :func:`report` writes arrays for: each set's guarantee, or every construction run.
ARRAYS = ("chosen", "all")


def report(solution: Solution, out: str | Path, arrays: str = "chosen") -> dict:
    """Validate ``solution`` by Monte Carlo and write its results to the folder ``out``.

    Parameters
    ----------
    solution : Solution
        From :func:`~subsim.solve`; its plan holds the Monte Carlo settings (``mc_runs``,
        ``vertex_runs``, ``theta``, ``seed``, ``client``).
    out : str or Path
        The folder (created if needed).
    arrays : {"chosen", "all"}, default "chosen"
        Whose controller and value function to write: the construction each set's guarantee
        comes from, or also those run only for comparison (their numbers are in the
        summary either way).

    Returns
    -------
    dict
        The summary, as written to ``summary.json``.

    Notes
    -----
    A monolithic problem writes ``summary.json`` (fields in docs/architecture.md; points carry
    ``"set"`` and ``"coupling"`` for an uncertain system, and ``"sets"`` holds ε, the
    feedback, the δ ranges and the construction per set), the refined controller with the
    value function and policy (``controller[_SET].npz/.json``), the synthesis metadata
    (``synthesis[_SET].json``, which loads back with :meth:`SynthesisResult.load` from the
    controller's arrays: they are stored once) and PNG figures. A network writes ``summary.json`` and its figures
    (:func:`~subsim.problem.reporter_network.report_network`).
    """
    if not isinstance(solution, Solution):
        raise ModelError(f"solution must be a Solution (from subsim.solve), got {type(solution).__name__}",
                         argument="solution")
    if arrays not in ARRAYS:
        raise ModelError(f"arrays must be one of {ARRAYS}, got {arrays!r}", argument="arrays")
    if isinstance(solution.plan, NetworkPlan):
        return report_network(solution, out, arrays=arrays)
    out, plan = Path(out), solution.plan
    summary = summary_of(solution)
    for row in summary["points"]:
        if "diagnosis" in row:
            why = row["diagnosis"]
            plan.log(f"{row.get('set', 'known')}/{row.get('coupling', plan.coupling)}: x0={row['x0']}: bound "
                     f"{row['lower_bound']:.4f} is low" + (" (0: the controller is arbitrary there)"
                                                           if why["arbitrary"] else "") + f": {why['advice']}")
    for key, run in solution.runs.items():
        if "/" in key and arrays == "chosen":
            continue
        suffix = (f"_{run.set}" if plan.uncertain else "") + ("" if "/" not in key else f"_{run.coupling}")
        run.controller.save(out / f"controller{suffix}")
        run.result.save(out / f"synthesis{suffix}", arrays_in=out / f"controller{suffix}")
    rng = np.random.default_rng(plan.seed)

    def validate():
        _validate(solution, summary["points"], rng)
        _figures(out, solution, summary["points"], rng)

    return validated_summary(out, summary, solution, validate)


def summary_of(solution: Solution) -> dict:
    """The summary of a solution before its validation: bounds, relations, timings.

    Parameters
    ----------
    solution : Solution

    Returns
    -------
    dict
        What ``summary.json`` holds, with ``"validation"`` "running" (or "skipped" without
        Monte Carlo runs); for a network, :func:`~subsim.problem.reporter_network.summary_of_network`.
    """
    if isinstance(solution.plan, NetworkPlan):
        return summary_of_network(solution)
    plan, problem = solution.plan, solution.plan.problem
    point_rows, set_rows = [], {}
    for key, run in solution.runs.items():
        covered = holds_for(run.result.covers)
        for p, b, why in zip(plan.points, run.bounds, diagnose(run, plan.points, plan.horizon)):
            row = {"x0": p.tolist(), "lower_bound": float(b), "holds_for": covered,
                   **({} if why is None else {"diagnosis": {k: v for k, v in why.items() if k not in ("x0", "bound")}})}
            point_rows.append({"set": run.set, "coupling": run.coupling, **row} if plan.uncertain else row)
        set_rows[key] = _set_row(run, plan.horizon)
    first = next(iter(set_rows.values()))
    summary = {
        "case": problem.name,
        "spec": problem.spec,
        "guarantee": f"P(spec satisfied within {plan.horizon} steps) >= lower_bound, for every parameter in the set",
        "horizon": plan.horizon,
        "coupling": solution.runs[solution.sets[0]].coupling,
        "grid": list(plan.grid),
        **({"grid_choice": plan.grid_choice.to_dict()} if plan.grid_choice is not None else {}),
        "n_abstract_states": int(np.prod(plan.grid)),
        "n_inputs": int(np.prod(problem.input_levels)),
        "n_dfa_states": plan.dfa.n_states,
        "epsilon": first["epsilon"],
        "delta_max": max(set_rows[k]["delta_max"] for k in solution.sets),
        "feedback": first["feedback"],
        "timings_s": {**solution.timings, "validation": 0.0},
        "peak_rss_mb": peak_rss_mb(),
        "memory_estimate_mb": plan.memory_estimate / 2**20,
        "converged": all(r["converged"] for r in set_rows.values()),
        "iterations": sum(r["iterations"] for r in set_rows.values()),
        "points": point_rows,
        "sets": set_rows,
    }
    if problem.theta_source:
        summary["theta_from_data"] = _theta_statement(problem.theta_source)
    if plan.uncertain and problem.true_system is None:
        summary["true_theta"] = plan.true_theta
        outside = [n for n, m in plan.sets.items() if not m.parameters.contains(plan.true_theta)]
        if outside:
            summary["warnings"] = [f"the true parameters lie outside {outside}: the bounds of those sets do "
                                   "not cover the true system, so their Monte Carlo checks are not soundness checks"]
    summary["validation"] = {"status": "running" if plan.mc_runs > 0 else "skipped"}
    return summary


def _set_row(run, horizon: int) -> dict:
    relation, report, result = run.relation, run.report, run.result
    row = {
        "covers": result.covers,
        "coupling": report.construction,
        "why": report.why,
        "epsilon": relation.epsilon,
        "output_precision": None if relation.output_precision is None else relation.output_precision.tolist(),
        "feedback": None if run.feedback is None else list(run.feedback),
        "delta_max": relation.delta_max,
        **report.ranges(),
        **({"choices": report.choices} if report.choices is not None else {}),
        "horizon": horizon,
        **({"halfwidths": relation.halfwidths.tolist(), "feedback_candidates": report.candidates}
           if run.coupling == "growing" else {}),
        # the levels of Θ a growing relation's abstraction is robust over (method §5.9)
        **{k: report.details[k] for k in LEVEL_DETAILS if k in (report.details or {})},
        "converged": result.converged,
        "iterations": result.iterations,
    }
    tube = getattr(relation, "reduction", None)
    if tube is not None:
        # epsilon and delta_max above are the reduced abstraction's relation; the reduction adds these
        row["reduction"] = {**tube.summary(), "bound_pays_delta": tube.delta,
                            "label_precision": np.asarray(relation.label_precision).tolist()}
    if run.search is not None:
        row["design_search"] = run.search.to_dict()
    if run.relation_choice is not None:
        row["relation_choice"] = run.relation_choice
    return row


def _theta_statement(source: dict) -> dict:
    # name every part whose level is only approximate: then "at least" is not proven
    rough = [part for part in ("dynamics", "noise") if source.get(part, {}).get("approximate")]
    return {**source, "statement": (
        f"with confidence {source['confidence']} over the data, Θ contains the true parameters, and then every "
        "bound holds" + (f"; the level of the {' and '.join(rough)} fit is approximate, so the confidence is "
                         "nominal, not a proven lower bound (confidence_parts lists what is exact and what "
                         "is not)" if rough else " (the confidence is a lower bound by Bonferroni)"))}


def _validate(solution: Solution, point_rows: list, rng: np.random.Generator) -> None:
    """Monte Carlo of each set's controller on the true system and at each vertex of the set, into the rows."""
    plan = solution.plan
    if plan.mc_runs == 0:
        return
    model, n_points = plan.problem.system, len(plan.points)
    for i, run in enumerate(solution.runs.values()):
        rows = point_rows[i * n_points:(i + 1) * n_points]
        set_model = plan.sets[run.set]
        # the vertices tried below are this set's: the controller must hold for exactly it
        run.controller.check_model(set_model)
        vertices = set_model.parameters.vertices() if plan.uncertain else []
        # a vertex of a learned weight box need not be a mixture (weights not summing to 1)
        valid = [vtx for vtx in vertices if _is_model(model, vtx)] if plan.vertex_runs > 0 else []
        if plan.uncertain and plan.problem.true_system is None and not set_model.parameters.contains(plan.true_theta):
            plan.log(f"{run.set}: WARNING the true parameters lie outside this set; its bound does not cover them")
        for row, p in zip(rows, plan.points):
            # each system with its own seed: the same numbers serially, on every core or on a cluster
            systems = [(plan.true_system, plan.mc_runs)] + [(model.at(vtx), plan.vertex_runs) for vtx in valid]
            ests = _monte_carlo(plan, run.controller, systems, rng.integers(2**63, size=len(systems)), p)
            row["mc"] = _mc_row(plan, set_model, ests[0])
            plan.log(f"{run.set}/{run.coupling}: x0={p.tolist()}: bound {row['lower_bound']:.4f}, MC "
                     f"{ests[0].estimate:.4f} [{ests[0].ci95[0]:.4f}, {ests[0].ci95[1]:.4f}]")
            if plan.vertex_runs > 0 and len(valid) < len(vertices):
                row["vertices_not_models"] = len(vertices) - len(valid)
            if valid:
                row["mc_vertices"] = [{"theta": vtx, **v.to_dict()} for vtx, v in zip(valid, ests[1:])]
                worst = min(c["ci95"][1] for c in row["mc_vertices"])
                plan.log(f"{run.set}/{run.coupling}:   {len(valid)} vertices of the set: lowest upper CI end "
                         f"{worst:.4f}")


#: Runs per Monte Carlo task: a system's runs are split into tasks of at most this many, with seeds
#: spawned from its own, so that one system's check spreads over the cores and its numbers do not
#: depend on how many there are.
MC_CHUNK = 500


def _monte_carlo(plan: Plan, controller, systems: list, seeds, x0) -> list[MonteCarloEstimate]:
    """One estimate per ``(system, runs)``: its runs in chunks of :data:`MC_CHUNK`, run as independent tasks."""
    tasks, owner = [], []
    for k, ((system, runs), seed) in enumerate(zip(systems, seeds)):
        n = -(-runs // MC_CHUNK)
        for j, child in enumerate(np.random.SeedSequence(int(seed)).spawn(n)):
            tasks.append((system, x0, runs // n + (j < runs % n), child))
            owner.append(k)
    work = sum(r for _, r in systems) * plan.horizon
    parts = run_tasks(plan.client, _monte_carlo_task, tasks, shared=(controller, plan.horizon),
                      processes=processes_for(work))
    merged = []
    for k in range(len(systems)):
        mine = [e for e, o in zip(parts, owner) if o == k]
        successes, runs = sum(e.successes for e in mine), sum(e.runs for e in mine)
        merged.append(MonteCarloEstimate(successes, runs, mine[0].horizon, successes / runs,
                                         clopper_pearson(successes, runs), sum(e.stopped for e in mine)))
    return merged


def _mc_row(plan: Plan, set_model, estimate) -> dict:
    if plan.problem.true_system is not None:
        # another file's model: whether Θ contains it is not known here
        return {"system": plan.true_system.name, "theta_in_set": None, **estimate.to_dict()}
    inside = set_model.parameters.contains(plan.true_theta) if plan.uncertain else True
    return {"theta": plan.true_theta, "theta_in_set": bool(inside), **estimate.to_dict()}


def _is_model(model, theta) -> bool:
    try:
        model.at(theta)
        return True
    except ModelError:
        return False


def _monte_carlo_task(controller, horizon: int, system, x0, runs: int, seed: int):
    return monte_carlo(system, controller, x0, runs=runs, horizon=horizon, rng=np.random.default_rng(seed))


def _figures(out: Path, solution: Solution, point_rows: list, rng: np.random.Generator) -> None:
    """Bound maps per set and construction, bound-versus-Monte-Carlo comparison, and sample trajectories."""
    plan = solution.plan
    base = plan.problem.system.nominal
    if base.n_states != 2:
        return
    name, T = plan.problem.name, plan.horizon
    grid = Grid(base.state_space, plan.grid)
    tube = getattr(base, "reduction_relation", None)
    # a reduced model's maps are over its own states: the initial points are marked where they start there
    points = plan.points if tube is None else tube.initial_reduced(plan.points)[0]
    panels = []
    for key, run in solution.runs.items():
        title = f"{name}: lower bound over {T} steps" + (f" ({run.set}, {run.coupling})" if plan.uncertain else "")
        estimates = [r["mc"]["estimate"] for r in point_rows
                     if r.get("set", "known") == run.set and r.get("coupling", run.coupling) == run.coupling
                     and "mc" in r]
        panel = dict(values=run.value_map, point_values=run.bounds, point_estimates=estimates,
                     title=title + ("\nmarks: bound / Monte Carlo estimate" if estimates else ""))
        panels.append((run.set, panel))
        if "/" not in key:
            suffix = f"_{run.set}" if plan.uncertain else ""
            plot_value_maps(out / f"value{suffix}.png", grid, [panel], base.regions, points=points)
    if len(plan.couplings) > 1:
        # sorted by set, stably: each set's constructions side by side
        ordered = [panel for _, panel in sorted(panels, key=lambda item: item[0])]
        plot_value_maps(out / "couplings.png", grid, ordered, base.regions, points=points,
                        ncols=len(plan.couplings))
    if any("mc" in r for r in point_rows):
        plot_bound_comparison(out / "bounds.png", point_rows, title=f"{name}: guaranteed bound vs Monte Carlo")
    controller = next(iter(solution.runs.values())).controller
    trajs = simulate(plan.true_system, controller, plan.points[0], T, runs=plan.n_trajectories, rng=rng)
    start = plan.points[0].tolist() if plan.points.shape[1] <= 4 else "the first initial state"
    title = f"{name}: closed loop from {start}"
    if tube is not None:
        plot_outputs(out / "trajectories.png", trajs.states @ tube.reduction.C.T, trajs.satisfied, base.regions,
                     title=title)
        return
    plot_trajectories(out / "trajectories.png", trajs.states, trajs.satisfied, base.state_space, base.regions,
                      title=title)
