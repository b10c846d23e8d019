"""End-to-end runs of a case: abstraction, coupling, synthesis, controller, Monte Carlo, figures."""

from __future__ import annotations

import resource
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .abstraction.abstraction import GridAbstraction, abstract, check_memory
from .abstraction.grid import Grid
from .cases.base import Case
from .controller.refined import RefinedController
from .controller.simulate import monte_carlo, simulate
from .coupling.gridding import (
    GriddingCoupling,
    feasible_epsilon_range,
    gridding_coupling,
    residual_halfwidths,
)
from .coupling.certificate import Certification
from .coupling.parametric import parametric_delta
from .coupling.relation import Relation
from .errors import InfeasibleCouplingError, ModelError
from .geometry import Box
from .io import write_json
from .models.system import LinearSystem, System
from .models.uncertain import UncertainSystem
from .plotting import plot_bound_comparison, plot_trajectories, plot_value_map
from .spec.dfa import DFA, to_dfa
from .synthesis.value_iteration import RobustValueIteration, SynthesisResult, synthesize

__all__ = ["linear_gridding_coupling", "relation_for", "sweep_epsilon", "run_case", "peak_rss_mb"]


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _distinct_cholesky(system: System) -> np.ndarray:
    return np.unique(system.noise.cholesky, axis=0)


def linear_gridding_coupling(abstraction: GridAbstraction, epsilon: float, **kwargs) -> GriddingCoupling:
    """(ε2, δ2) of the gridding relation for a linear nominal system (DESIGN §5.2)."""
    system = abstraction.system
    if not isinstance(system, LinearSystem):
        raise ModelError(
            "the gridding coupling by LMI needs a LinearSystem (or a nonlinear system with a "
            "linearisation and remainder bound)",
            argument="system",
        )
    return gridding_coupling(
        system.A, system.B, abstraction.residual_halfwidths(), _distinct_cholesky(system), epsilon,
        C=system.output_matrix, **kwargs,
    )


def relation_for(
    model: System | UncertainSystem,
    grid: Grid,
    inputs: np.ndarray,
    subcells: int,
    epsilon: float,
    *,
    regions: Sequence[int] | None = None,
    feedback: Sequence[float] | None = None,
) -> tuple[Relation, dict]:
    """The relation between the grid abstraction of the nominal model and every model.

    For a known :class:`LinearSystem` this is the gridding relation (ε2, δ2) alone;
    for an :class:`UncertainSystem` it is composed by transitivity with the mixture
    coupling: ``ε = ε1 + ε2`` with ε1 = 0, ``δ(x̂, û) = δ1(x̂, û) + δ2(x̂)``
    (DESIGN §5.3). Only the grid geometry is needed, so this runs before the
    abstraction is built and an infeasible ε is reported at once.

    ``feedback`` (bounds on ``|K e|`` per input) lets the coupling use the
    interface ``u = û + K (x − x̂)``; the abstract inputs must then keep that share
    of the input range free (see :func:`abstract_inputs`).

    Returns
    -------
    relation : Relation
    info : dict
        ``delta1_range``, ``delta2_range`` and the gridding coupling.
    """
    from .coupling.nonlinear import nonlinear_gridding_coupling

    uncertain = model if isinstance(model, UncertainSystem) else None
    nominal = model.nominal if uncertain else model
    cert = Certification.of(nominal, grid, inputs, subcells, feedback=feedback)
    chol = _distinct_cholesky(nominal)
    residual = residual_halfwidths(grid.widths, subcells)
    if isinstance(nominal, LinearSystem):
        coupling = gridding_coupling(nominal.A, nominal.B, residual, chol, epsilon, C=nominal.output_matrix,
                                     feedback=feedback)
        delta2 = np.array(coupling.delta_max)
    elif uncertain is not None and hasattr(uncertain.dynamics, "jacobian_enclosure"):
        coupling, piece = nonlinear_gridding_coupling(
            uncertain.dynamics, uncertain.dynamics_theta(uncertain.parameters.nominal), grid, subcells,
            nominal.input_space.lower, nominal.input_space.upper, chol, epsilon,
            regions=tuple(regions or (1,) * grid.dim), C=nominal.output_matrix, feedback=feedback,
        )
        delta2 = np.asarray(coupling.delta)[piece][:, None]
    else:
        raise ModelError(
            "subsim bounds the gridding coupling for linear systems and for symbolic dynamics; "
            "give the dynamics as SymbolicDynamics",
            argument="dynamics",
        )
    delta = delta2
    info = {"coupling": coupling, "delta2_range": [float(delta2.min()), float(delta2.max())]}
    if uncertain is not None:
        delta1 = parametric_delta(uncertain, grid.centers(), inputs, epsilon, coupling.D, K=coupling.K)
        delta = np.minimum(delta1 + delta2, 1.0)
        info["delta1_range"] = [float(delta1.min()), float(delta1.max())]
    relation = Relation(coupling.epsilon, coupling.D, delta, K=coupling.K, certified_for=cert)
    return relation, info


def sweep_epsilon(
    model: System | UncertainSystem,
    abstraction: GridAbstraction,
    dfa: DFA,
    epsilons: Sequence[float],
    x0: Sequence[Sequence[float]],
    *,
    regions: Sequence[int] | None = None,
    feedback: Sequence[float] | None = None,
    tolerance: float = 1e-6,
    progress: bool = False,
) -> tuple[float, list[dict]]:
    """Synthesise for several ε and pick the one with the largest mean bound at ``x0``.

    Parameters
    ----------
    model : System or UncertainSystem
        The model the abstraction was built from (its nominal, if uncertain).
    abstraction : GridAbstraction
    dfa : DFA
    epsilons : sequence of float
    x0 : sequence of points
        Initial states whose mean bound is maximised.
    regions, feedback
        As for :func:`relation_for`; the abstraction's inputs must leave the
        feedback share free (see :func:`abstract_inputs`).

    Returns
    -------
    best_epsilon : float
    rows : list of dict
        Per ε tried: ``{"epsilon", "delta_max", "mean_bound"}`` (``None`` when infeasible).

    Notes
    -----
    DESIGN §5.2: a larger ε lowers δ2 but coarsens the robust labels L_ε, so the
    best trade-off depends on the specification and the regions.
    """
    rows = []
    best_eps, best_val = None, -1.0
    points = np.asarray(x0, dtype=float)
    for eps in epsilons:
        try:
            relation, _ = relation_for(model, abstraction.grid, abstraction.inputs.points,
                                       abstraction.subcells, float(eps), regions=regions, feedback=feedback)
        except InfeasibleCouplingError:
            rows.append({"epsilon": float(eps), "delta_max": None, "mean_bound": None})
            continue
        result = synthesize(abstraction, dfa, relation, tolerance=tolerance, progress=progress)
        val = float(np.mean(result.lower_bound(points)))
        rows.append({"epsilon": float(eps), "delta_max": relation.delta_max, "mean_bound": val})
        if val > best_val:
            best_eps, best_val = float(eps), val
    if best_eps is None:
        raise ModelError("no epsilon of the sweep is feasible", argument="epsilons")
    return best_eps, rows


def _check_points(points, system: System, name: str) -> np.ndarray:
    for p in points:
        if len(p) != system.n_states:
            raise ModelError(f"{name} {list(p)} has {len(p)} coordinates, the state has {system.n_states}",
                             argument=name)
    pts = np.asarray(points, dtype=float).reshape(-1, system.n_states)
    inside = system.state_space.contains(pts)
    if not np.all(inside):
        bad = pts[int(np.argmin(inside))]
        raise ModelError(f"{name} {bad.tolist()} lies outside the state space {system.state_space!r}",
                         argument=name)
    return pts


def run_case(
    case: Case,
    out: str | Path,
    *,
    grid: Sequence[int] | None = None,
    mc_runs: int | None = None,
    x0: Sequence[Sequence[float]] = (),
    epsilon: float | None = None,
    subcells: int | None = None,
    horizon: int | None = None,
    theta: dict[str, float] | None = None,
    vertex_runs: int | None = None,
    feedback: float | None = None,
    seed: int = 0,
    progress: bool = True,
    n_trajectories: int = 8,
) -> dict:
    """Run a built-in case end to end and write its results to ``out``.

    For an uncertain case it synthesises once per uncertainty set of the case
    (e.g. Θ and Θ̄) and checks each controller by Monte Carlo on the true system
    (``case.true_theta`` updated by ``theta``) and at every vertex of its set.

    Writes ``summary.json`` (DESIGN §8 fields; uncertain cases add ``"set"`` to each
    point and a ``"sets"`` block with ε and the δ ranges), the value function and
    policy (``synthesis[_SET].npz/.json``), the refined controller
    (``controller[_SET].npz/.json``) and PNG figures. Every argument is checked
    before the long computations start, and every file is written atomically.
    """
    t_start = time.perf_counter()
    model = case.build_system()
    uncertain = isinstance(model, UncertainSystem)
    base = model.nominal if uncertain else model
    counts = tuple(case.grid if grid is None else grid)
    if len(counts) != base.n_states:
        raise ModelError(f"--grid needs {base.n_states} cell counts, got {len(counts)}", argument="grid")
    eps = case.epsilon if epsilon is None else float(epsilon)
    s = case.subcells if subcells is None else int(subcells)
    runs = case.mc_runs if mc_runs is None else int(mc_runs)
    if runs < 0:
        raise ModelError("--mc-runs must be >= 0", argument="mc_runs")
    n_vertex_runs = max(100, runs // 10) if vertex_runs is None else int(vertex_runs)
    T = case.horizon if horizon is None else int(horizon)
    if feedback is None:
        share = case.feedback
    else:
        share = None if feedback == 0 else (float(feedback),) * base.n_inputs
    points = _check_points(list(case.x0) + [tuple(p) for p in x0], base, "x0")
    if uncertain:
        sets = {name: model.with_parameters(box) for name, box in case.parameter_sets.items()}
        true_theta = model.parameters.complete({**case.true_theta, **(theta or {})})
    else:
        if theta:
            raise ModelError(f"case {case.name!r} has no uncertain parameters; --theta is not used",
                             argument="theta")
        sets = {"known": model}
        true_theta = {}
    out = Path(out)
    dfa = to_dfa(case.spec, base.atoms)
    grid_obj = Grid(base.state_space, counts)
    check_memory(base, counts, int(np.prod(case.input_levels)), subcells=s, n_dfa_states=dfa.n_states)

    def log(msg: str) -> None:
        if progress:
            print(f"[subsim {case.name}] {msg}", flush=True)

    timings = {"abstraction": 0.0, "coupling": 0.0, "synthesis": 0.0}
    relations = {}
    for name, m in sets.items():
        t = time.perf_counter()
        nominal = m.nominal if uncertain else m
        inputs = abstract_inputs(nominal, case.input_levels, share)
        relations[name] = relation_for(m, grid_obj, inputs, s, eps, regions=case.coupling_regions,
                                       feedback=share)
        timings["coupling"] += time.perf_counter() - t
        rel, info = relations[name]
        ranges = ", ".join(f"{k} {v[0]:.4g}..{v[1]:.4g}" for k, v in info.items() if k.endswith("range"))
        log(f"{name}: coupling epsilon={eps:g}, {ranges}")

    rng = np.random.default_rng(seed)
    point_rows, set_rows, maps = [], {}, {}
    true_system = model.at(true_theta) if uncertain else model
    for name, m in sets.items():
        nominal = m.nominal if uncertain else m
        relation, info = relations[name]
        t = time.perf_counter()
        ab = abstract(nominal, counts, abstract_inputs(nominal, case.input_levels, share),
                      subcells=s, n_dfa_states=dfa.n_states)
        timings["abstraction"] += time.perf_counter() - t
        log(f"{name}: abstraction {ab.grid.n_cells} cells x {ab.n_inputs} inputs in {time.perf_counter() - t:.2f} s")
        t = time.perf_counter()
        result = synthesize(ab, dfa, relation, progress=progress)
        timings["synthesis"] += time.perf_counter() - t
        log(f"{name}: synthesis {result.iterations} sweeps, converged={result.converged} "
            f"in {time.perf_counter() - t:.2f} s")
        controller = RefinedController.from_result(result)
        suffix = f"_{name}" if uncertain else ""
        result.save(out / f"synthesis{suffix}")
        controller.save(out / f"controller{suffix}")
        bounds = result.lower_bound(points)
        vertices = m.parameters.vertices() if uncertain else []
        for p, b in zip(points, bounds):
            row = {"set": name, "x0": p.tolist(), "lower_bound": float(b)} if uncertain else \
                {"x0": p.tolist(), "lower_bound": float(b)}
            if runs > 0:
                est = monte_carlo(true_system, controller, p, runs=runs, horizon=T, rng=rng)
                row["mc"] = {"theta": true_theta, **est.to_dict()}
                log(f"{name}: x0={p.tolist()}: bound {b:.4f}, MC {est.estimate:.4f} "
                    f"[{est.ci95[0]:.4f}, {est.ci95[1]:.4f}]")
                checks = []
                for vtx in vertices:
                    v = monte_carlo(model.at(vtx), controller, p, runs=n_vertex_runs, horizon=T, rng=rng)
                    checks.append({"theta": vtx, **v.to_dict()})
                if checks:
                    row["mc_vertices"] = checks
                    worst = min(c["ci95"][1] for c in checks)
                    log(f"{name}:   {len(checks)} vertices of the set: lowest upper CI end {worst:.4f}")
            point_rows.append(row)
        set_rows[name] = {
            "epsilon": relation.epsilon,
            "delta_max": relation.delta_max,
            **{k: v for k, v in info.items() if k.endswith("range")},
            "converged": result.converged,
            "iterations": result.iterations,
        }
        maps[name] = (ab, result, bounds, controller)

    figures(out, case, base, maps, points, point_rows, true_system, T, rng, n_trajectories)
    timings["total"] = time.perf_counter() - t_start
    first = next(iter(set_rows.values()))
    summary = {
        "case": case.name,
        "spec": case.spec,
        "grid": list(counts),
        "n_abstract_states": grid_obj.n_cells,
        "n_inputs": int(np.prod(case.input_levels)),
        "n_dfa_states": dfa.n_states,
        "epsilon": first["epsilon"],
        "delta_max": max(r["delta_max"] for r in set_rows.values()),
        "feedback": None if share is None else list(share),
        "timings_s": timings,
        "peak_rss_mb": peak_rss_mb(),
        "converged": all(r["converged"] for r in set_rows.values()),
        "iterations": sum(r["iterations"] for r in set_rows.values()),
        "points": point_rows,
    }
    if uncertain:
        summary["sets"] = {name: {**row, "parameters": sets[name].parameters.to_dict()}
                           for name, row in set_rows.items()}
        summary["true_theta"] = true_theta
    write_json(out / "summary.json", summary)
    return summary


def abstract_inputs(system: System, levels, feedback: Sequence[float] | None = None) -> np.ndarray:
    """The abstract input set: levels per axis of U, shrunk by the feedback share if any.

    With the interface ``u = û + K e`` and ``|(K e)_j| ≤ k_j`` on the relation, the
    abstract inputs lie in ``[lo_j + k_j, hi_j − k_j]`` so that every applied input
    stays in U.
    """
    from .abstraction.grid import InputSet

    box = system.input_space
    if feedback is not None:
        k = np.asarray(feedback, dtype=float)
        if np.any(k < 0) or np.any(2 * k >= box.widths):
            raise ModelError(f"feedback share {k.tolist()} must be >= 0 and leave part of {box!r}",
                             argument="feedback")
        box = Box(box.lower + k, box.upper - k)
    return InputSet.from_levels(box, levels).points


def figures(out: Path, case: Case, base: System, maps: dict, points, point_rows, true_system, T, rng,
            n_trajectories: int) -> None:
    """Bound maps per set, bound-versus-Monte-Carlo comparison, and sample trajectories."""
    if base.n_states != 2:
        return
    for name, (ab, result, bounds, _) in maps.items():
        labelling = ab.labelling(result.label_precision, result.dfa.atoms)
        title = f"{case.name}: lower bound" + (f" ({name})" if name != "known" else "")
        suffix = f"_{name}" if name != "known" else ""
        estimates = [r["mc"]["estimate"] for r in point_rows
                     if r.get("set", "known") == name and "mc" in r]
        plot_value_map(out / f"value{suffix}.png", ab.grid, result.value_map(labelling), base.regions,
                       title=title + ("\nmarks: bound / Monte Carlo estimate" if estimates else ""),
                       points=points, point_values=bounds, point_estimates=estimates)
    if any("mc" in r for r in point_rows):
        plot_bound_comparison(out / "bounds.png", point_rows, title=f"{case.name}: guaranteed bound vs Monte Carlo")
    name, (_, _, _, controller) = next(iter(maps.items()))
    trajs = simulate(true_system, controller, points[0], T, runs=n_trajectories, rng=rng)
    plot_trajectories(out / "trajectories.png", trajs.states, trajs.satisfied, base.state_space,
                      base.regions, title=f"{case.name}: closed loop from {points[0].tolist()}")
