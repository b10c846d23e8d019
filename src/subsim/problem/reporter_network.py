"""The reporter of a network solution: global bounds, Monte Carlo over Θ, ``summary.json`` and figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..coupling.relate import LEVEL_DETAILS
from ..models.uncertain import UncertainSystem
from ..network.closed_loop import monte_carlo_network
from ..network.network import Network
from .solution import Solution
from .summary import holds_for, peak_rss_mb, validated_summary

__all__ = ["report_network", "summary_of_network", "validation_thetas"]


def validation_thetas(network: Network, rng: np.random.Generator, *, n_vertices: int = 6,
                      n_interior: int = 2) -> list[dict[str, dict[str, float]]]:
    """Parameter points of the whole network for the Monte Carlo check: corners of Θ and interior points.

    The corners include the two extreme corners (all lower, all upper); the rest
    are drawn at random, since Θ of a network has too many vertices to try all.

    Parameters
    ----------
    network : Network
    rng : numpy.random.Generator
    n_vertices : int, default 6
        Corners of Θ, the two extreme ones first.
    n_interior : int, default 2
        Points drawn uniformly inside Θ.

    Returns
    -------
    list of dict
        ``{subsystem: {parameter: value}}`` per point (empty for a network without Θ).
    """
    boxes = {n: s.model.parameters for n, s in network.subsystems.items() if isinstance(s.model, UncertainSystem)}
    if not boxes:
        return []
    points = []
    for k in range(n_vertices + n_interior):
        theta = {}
        for n, box in boxes.items():
            if k == 0:
                theta[n] = dict(box.lower)
            elif k == 1:
                theta[n] = dict(box.upper)
            elif k < n_vertices:
                theta[n] = {p: (box.lower[p] if rng.random() < 0.5 else box.upper[p]) for p in box.names}
            else:
                theta[n] = {p: float(rng.uniform(box.lower[p], box.upper[p])) for p in box.names}
        points.append(theta)
    return points


def summary_of_network(solution: Solution) -> dict:
    """The summary of a network solution before its validation.

    Parameters
    ----------
    solution : Solution
        Of a network problem.

    Returns
    -------
    dict
        Points carry the full network state as ``x0`` (subsystems in network order), the
        global bound as ``lower_bound`` and the local bounds as ``local_bounds``.
    """
    plan, problem = solution.plan, solution.plan.problem
    rows, set_rows = [], {}
    for key, run in solution.runs.items():
        nr = run.result
        set_rows[key] = {
            "coupling": run.coupling,
            "cyclic": run.network.is_cyclic,
            "epsilon": nr.epsilon,
            "delta": nr.delta,
            "subsystems": {n: _local_row(loc, problem.designs[n]) for n, loc in nr.locals.items()},
            "seconds": run.seconds,
        }
        for p in plan.points:
            rows.append({"set": run.set, "coupling": run.coupling,
                         "relations": {n: loc.report.construction for n, loc in nr.locals.items()},
                         "x0": [float(v) for n in run.network.subsystems for v in p[n]],
                         "x0_by_subsystem": {n: v.tolist() for n, v in p.items()},
                         "lower_bound": nr.lower_bound(p), "local_bounds": nr.local_bounds(p),
                         "holds_for": {n: holds_for(loc.result.covers) for n, loc in nr.locals.items()}})
    first = next(iter(problem.networks.values()))
    return {
        "case": problem.name,
        "guarantee": f"P(every local spec satisfied within {problem.horizon} steps) >= lower_bound, for every "
                     "parameter in the set",
        "coupling": plan.coupling,
        "horizon": problem.horizon,
        "subsystems": list(first.subsystems),
        "cyclic": first.is_cyclic,
        "epsilon": max(set_rows[k]["epsilon"] for k in solution.sets),
        "delta_max": max(set_rows[k]["delta"] for k in solution.sets),
        "timings_s": {"total": solution.timings["total"], **{s: r["seconds"] for s, r in set_rows.items()}},
        "peak_rss_mb": peak_rss_mb(),
        "sets": set_rows,
        "true_theta": plan.true_theta,
        "points": rows,
        "validation": {"status": "running" if plan.mc_runs > 0 else "skipped"},
    }


def _local_row(loc, design) -> dict:
    report = loc.report
    return {"covers": loc.result.covers, "coupling": report.construction, "epsilon": loc.relation.epsilon,
            "output_precision": loc.output_precision, "delta_max": loc.relation.delta_max,
            "delta2": loc.delta2, "delta1_range": None if report.delta1 is None else list(report.delta1),
            "delta_joint_range": None if report.delta_joint is None else list(report.delta_joint),
            "choices": report.choices, "grid": list(design.grid), "n_cells": loc.n_cells, "n_inputs": loc.n_inputs,
            "hold": loc.hold, "timings_s": dict(loc.seconds),
            "feedback": None if loc.feedback is None else list(loc.feedback),
            **({"feedback_search": loc.feedback_search} if loc.feedback_search is not None else {}),
            **{k: report.details[k] for k in LEVEL_DETAILS if k in (report.details or {})}}


def report_network(solution: Solution, out: str | Path, arrays: str = "chosen") -> dict:
    """Monte Carlo of a network solution at the true parameters and over Θ; ``summary.json`` and figures.

    Parameters
    ----------
    solution : Solution
        Of a network problem.
    out : str or Path
    arrays : {"chosen", "all"}, default "chosen"
        Save the controllers of each set's own runs, or also of the comparison runs.

    Returns
    -------
    dict
        The summary; each point gains ``mc`` (the estimate of the global spec within the
        horizon at the true parameters) and ``mc_vertices`` (at corners and interior points
        of Θ).

    Notes
    -----
    Before the Monte Carlo checks, each run's controllers are saved to the folder
    ``controllers`` (``controllers_SET`` when there are several runs) with
    :meth:`~subsim.network.NetworkController.save`; ``subsim simulate`` runs them again.
    """
    out, plan = Path(out), solution.plan
    summary = summary_of_network(solution)
    for key, run in solution.runs.items():
        if "/" in key and arrays == "chosen":
            continue
        run.result.controllers.save(out / ("controllers" + (f"_{key.replace('/', '_')}" if len(solution.runs) > 1
                                                            else "")))
    rng = np.random.default_rng(plan.seed)
    # drawn in the order of the runs, before any simulation: the points do not depend on the runs' count
    thetas = [validation_thetas(run.network, rng) if plan.mc_runs > 0 and plan.vertex_runs > 0 else []
              for run in solution.runs.values()]

    def validate():
        if plan.mc_runs > 0:
            _validate(solution, summary["points"], thetas, rng)
        from .plotting_network import network_figures

        network_figures(out, plan.problem, {k: solution.runs[k].result for k in solution.sets})

    return validated_summary(out, summary, solution, validate)


def _validate(solution: Solution, point_rows: list, thetas: list, rng: np.random.Generator) -> None:
    plan = solution.plan
    horizon, n_points = plan.problem.horizon, len(plan.points)
    for i, (key, run) in enumerate(solution.runs.items()):
        net, nr = run.network, run.result
        for n, controller in nr.controllers.items():  # each holds for its subsystem's class, θ tried from it
            controller.check_model(net.subsystems[n].model)
        for p, row in zip(plan.points, point_rows[i * n_points:(i + 1) * n_points]):
            est = monte_carlo_network(net, nr.controllers, p, runs=plan.mc_runs, horizon=horizon,
                                      theta=plan.true_theta, rng=rng)
            row["mc"] = {"theta": plan.true_theta, **est.to_dict()}
            vs = [{"theta": th, **monte_carlo_network(net, nr.controllers, p, runs=plan.vertex_runs,
                                                      horizon=horizon, theta=th, rng=rng).to_dict()}
                  for th in thetas[i]]
            row["mc_vertices"] = vs
            local = row["local_bounds"]
            plan.log(f"{key}: x0={row['x0']}: global bound {row['lower_bound']:.4f} (local "
                     f"{', '.join(f'{k} {v:.3f}' for k, v in local.items())}), MC {est.estimate:.4f} "
                     f"[{est.ci95[0]:.4f}, {est.ci95[1]:.4f}]"
                     + (f"; lowest upper CI over {len(vs)} θ: {min(v['ci95'][1] for v in vs):.4f}" if vs else ""))
