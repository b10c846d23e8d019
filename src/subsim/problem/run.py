"""End-to-end runs of a case: abstraction, coupling, synthesis, controller, Monte Carlo, figures."""

from __future__ import annotations

import resource
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..abstraction.abstraction import abstract
from ..abstraction.memory import check_memory
from ..abstraction.grid import Grid
from .case import Case
from ..controller.refined import RefinedController
from ..controller.simulate import monte_carlo, simulate
from ..coupling.relate import COUPLINGS, relation_for
from ..synthesis.design import abstract_inputs, choose_design, choose_growing
from ..errors import ModelError
from ..io import write_json
from ..models.system import System
from ..models.uncertain import UncertainSystem
from ..parallel import as_client, run_tasks
from .plotting import plot_bound_comparison, plot_trajectories, plot_value_maps
from ..spec.dfa import to_dfa
from ..synthesis.value_iteration import synthesize

__all__ = ["run_case", "peak_rss_mb", "holds_for"]


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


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


def _resolve_feedback(value, n_inputs: int):
    """A feedback setting as a per-input tuple, None (K = 0) or "auto"."""
    if value is None or (isinstance(value, str) and value == "auto"):
        return value
    if np.ndim(value) == 0:
        return None if float(value) == 0 else (float(value),) * n_inputs
    return tuple(float(v) for v in value)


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
    coupling: str = "joint",
    compare: bool | None = None,
    relation: str | None = None,
    seed: int = 0,
    progress: bool = True,
    n_trajectories: int = 8,
    client=None,
    artefacts: dict | None = None,
) -> dict:
    """Run a built-in case end to end and write its results to ``out``.

    For an uncertain case it synthesises once per uncertainty set of the case
    (e.g. Θ and Θ̄) and checks each controller by Monte Carlo on the true system
    (``case.true_theta`` updated by ``theta``) and at every vertex of its set. The
    guarantee is for the horizon H (``horizon``, default the case's): the refined
    controller is time-indexed, see docs/soundness.md.

    ``epsilon`` and ``feedback`` override the case's settings; where the case (or the
    argument) says ``"auto"`` they are chosen by :func:`~subsim.synthesis.design.choose_design`
    and the summary lists the candidates and the cost of the search. ``coupling`` is
    ``"joint"`` (DESIGN §5.4) or ``"transitive"`` (the paper's); ``compare`` (default:
    the case's ``compare_couplings``) also runs the other one at the same (ε, K) for the
    side-by-side figure. ``relation="growing"`` (default: the case's) uses box relations
    that grow over the horizon (DESIGN §5.5, affine models; the feedback share is then
    chosen by :func:`~subsim.synthesis.design.choose_growing` when "auto", and ε is not used).

    Writes ``summary.json`` (DESIGN §8 fields; uncertain cases add ``"set"`` and
    ``"coupling"`` to each point and a ``"sets"`` block with ε, the feedback, the δ
    ranges and the coupling used), the value function and policy
    (``synthesis[_SET].npz/.json``), the refined controller
    (``controller[_SET].npz/.json``) and PNG figures. Every argument is checked
    before the long computations start, and every file is written atomically.

    ``client`` (a ``dask.distributed.Client`` or a scheduler address) runs the design
    search's candidates and the Monte Carlo checks (true system and each vertex) as tasks
    on the cluster; the results are those of the serial run (each task has its own seed).
    ``artefacts``, if given, is filled with ``{set name: (SynthesisResult,
    RefinedController, relation)}`` of the chosen coupling (what :func:`subsim.solve`
    returns).
    """
    t_start = time.perf_counter()
    if coupling not in COUPLINGS:
        raise ModelError(f"--coupling must be one of {COUPLINGS}, got {coupling!r}", argument="coupling")
    relation_kind = case.relation if relation is None else relation
    if relation_kind not in ("stationary", "growing"):
        raise ModelError(f"--relation must be 'stationary' or 'growing', got {relation_kind!r}", argument="relation")
    model = case.build_system()
    uncertain = isinstance(model, UncertainSystem)
    base = model.nominal
    counts = tuple(case.grid if grid is None else grid)
    if len(counts) != base.n_states:
        raise ModelError(f"--grid needs {base.n_states} cell counts, got {len(counts)}", argument="grid")
    eps = case.epsilon if epsilon is None else epsilon
    if not (isinstance(eps, str) and eps == "auto"):
        eps = float(eps)
        if not (np.isfinite(eps) and eps > 0):
            raise ModelError(f"--epsilon must be a positive number, got {eps!r}", argument="epsilon")
    s = case.subcells if subcells is None else int(subcells)
    runs = case.mc_runs if mc_runs is None else int(mc_runs)
    if runs < 0:
        raise ModelError("--mc-runs must be >= 0", argument="mc_runs")
    n_vertex_runs = max(100, runs // 10) if vertex_runs is None else int(vertex_runs)
    T = case.horizon if horizon is None else horizon
    if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or T < 1:
        raise ModelError(f"--horizon must be a positive integer, got {T!r}", argument="horizon")
    T = int(T)
    share = _resolve_feedback(case.feedback if feedback is None else feedback, base.n_inputs)
    compare = case.compare_couplings if compare is None else bool(compare)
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
        compare = False
    growing = relation_kind == "growing"
    chosen = "growing" if growing else coupling
    if growing and compare and eps == "auto":
        compare = False  # the stationary comparison needs an epsilon
    couplings = [chosen] + ([c for c in COUPLINGS if c != chosen] if compare else [])
    out = Path(out)
    dfa = to_dfa(case.spec, base.atoms)
    grid_obj = Grid(base.state_space, counts)
    estimate = check_memory(base, counts, int(np.prod(case.input_levels)), subcells=s, n_dfa_states=dfa.n_states,
                            horizon=T)
    client = as_client(client)  # an unreachable scheduler is reported before any work

    def log(msg: str) -> None:
        if progress:
            print(f"[subsim {case.name}] {msg}", flush=True)

    timings = {"design_search": 0.0, "coupling": 0.0, "abstraction": 0.0, "synthesis": 0.0}
    designs = {}
    for name, m in sets.items():
        if growing:
            t = time.perf_counter()
            k_set, grel, rows = choose_growing(m, counts, case.input_levels, horizon=T, subcells=s,
                                               feedbacks=None if share == "auto" else [share])
            timings["coupling"] += time.perf_counter() - t
            log(f"{name}: growing relation, feedback {k_set}, h_0 {np.round(grel.halfwidths[0], 4).tolist()} -> "
                f"h_{T} {np.round(grel.halfwidths[-1], 4).tolist()}")
            designs[name] = (eps, k_set, None, (grel, {**grel.info, "candidates": rows,
                                                       "delta_range": [grel.delta_max, grel.delta_max]}))
        elif eps == "auto" or share == "auto":
            log(f"{name}: choosing the design (coupling {coupling})")
            search = choose_design(
                m, dfa, counts, case.input_levels, points, horizon=T, subcells=s, regions=case.coupling_regions,
                coupling=coupling, epsilons=None if eps == "auto" else [eps],
                feedbacks=None if share == "auto" else [share], log=log, client=client)
            timings["design_search"] += search.seconds["total"]
            designs[name] = (search.best.epsilon, search.best.feedback, search, None)
            log(f"{name}: chose epsilon={search.best.epsilon:.4g}, feedback={search.best.feedback} in "
                f"{search.seconds['total']:.1f} s")
        else:
            # an infeasible epsilon is reported here, before any long step
            nominal = m.nominal
            t = time.perf_counter()
            pre = relation_for(m, grid_obj, abstract_inputs(nominal, case.input_levels, share), s, eps,
                               regions=case.coupling_regions, feedback=share, coupling=coupling)
            timings["coupling"] += time.perf_counter() - t
            designs[name] = (eps, share, None, pre)

    rng = np.random.default_rng(seed)
    point_rows, set_rows, maps, checks = [], {}, {}, []
    # a problem learned from data may name another file's model as the true system
    true_system = case.true_system() if case.true_system is not None else (
        model.at(true_theta) if uncertain else model)
    for name, m in sets.items():
        nominal = m.nominal
        e_set, k_set, search, pre = designs[name]
        inputs = abstract_inputs(nominal, case.input_levels, k_set)
        vertices = m.parameters.vertices() if uncertain else []
        theta_inside = m.parameters.contains(true_theta) if uncertain else True
        if case.true_system is not None:
            theta_inside = None
        if theta_inside is False:
            log(f"{name}: WARNING the true parameters lie outside this set; its bound does not cover them")
        ab = None if search is None else search.abstraction  # one abstraction serves both couplings
        for cname in couplings:
            t = time.perf_counter()
            if search is not None and cname == chosen:
                relation, info = search.relation, search.info
            elif cname == chosen:
                relation, info = pre
            else:
                relation, info = relation_for(m, grid_obj, inputs, s, e_set, regions=case.coupling_regions,
                                              feedback=k_set, coupling=cname)
                timings["coupling"] += time.perf_counter() - t
            if ab is None:
                t = time.perf_counter()
                ab = abstract(nominal, counts, inputs, subcells=s, n_dfa_states=dfa.n_states, horizon=T)
                timings["abstraction"] += time.perf_counter() - t
            ranges = ", ".join(f"{k} {v[0]:.4g}..{v[1]:.4g}" for k, v in info.items() if k.endswith("range"))
            log(f"{name}/{cname}: {info.get('coupling', cname)} coupling, epsilon={relation.epsilon:g}, {ranges}")
            t = time.perf_counter()
            if search is not None and cname == chosen:
                result, search.result, search.abstraction = search.result, None, None
            else:
                result = synthesize(ab, dfa, relation, horizon=T, progress=progress, model=m)
                timings["synthesis"] += time.perf_counter() - t
            log(f"{name}/{cname}: synthesis over {T} steps in {time.perf_counter() - t:.2f} s")
            controller = RefinedController.from_result(result)
            suffix = (f"_{name}" if uncertain else "") + ("" if cname == chosen else f"_{cname}")
            result.save(out / f"synthesis{suffix}")
            controller.save(out / f"controller{suffix}")
            bounds = result.lower_bound(points)
            covered = holds_for(result.covers)
            rows = []
            for p, b in zip(points, bounds):
                row = {"x0": p.tolist(), "lower_bound": float(b), "holds_for": covered}
                rows.append({"set": name, "coupling": cname, **row} if uncertain else row)
            point_rows.extend(rows)
            checks.append((name, cname, controller, vertices, theta_inside, rows))
            key = name if cname == chosen else f"{name}/{cname}"
            set_rows[key] = {
                "covers": result.covers,
                "coupling": info.get("coupling", cname),
                "why": info.get("why", ""),
                "epsilon": relation.epsilon,
                "output_precision": None if relation.output_precision is None else relation.output_precision.tolist(),
                "feedback": None if k_set is None else list(k_set),
                "delta_max": relation.delta_max,
                **{k: v for k, v in info.items() if k.endswith("range")},
                **({"choices": info["choices"]} if "choices" in info else {}),
                "horizon": T,
                **({"halfwidths": relation.halfwidths.tolist(), "feedback_candidates": info.get("candidates")}
                   if cname == "growing" else {}),
                "converged": result.converged,
                "iterations": result.iterations,
            }
            if search is not None and cname == chosen:
                set_rows[key]["design_search"] = search.to_dict()
            # keep only what the figures need: the per-cell map, and the first controller for
            # the trajectories (each time-indexed result holds H + 1 value arrays)
            value_map = None
            if base.n_states == 2:  # only 2-D cases draw the maps
                value_map = result.value_map(ab.labelling(result.label_precision, result.dfa.atoms))
            maps[(name, cname)] = (ab.grid, value_map, bounds, controller if not maps else None)
            if artefacts is not None and cname == chosen:
                artefacts[name] = (result, controller, relation)
            del result

    timings["total"] = time.perf_counter() - t_start
    timings["validation"] = 0.0
    first = next(iter(set_rows.values()))
    chosen_rows = {k: v for k, v in set_rows.items() if "/" not in k}
    summary = {
        "case": case.name,
        "spec": case.spec,
        "guarantee": f"P(spec satisfied within {T} steps) >= lower_bound, for every parameter in the set",
        "horizon": T,
        "coupling": chosen,
        "grid": list(counts),
        "n_abstract_states": grid_obj.n_cells,
        "n_inputs": int(np.prod(case.input_levels)),
        "n_dfa_states": dfa.n_states,
        "epsilon": first["epsilon"],
        "delta_max": max(r["delta_max"] for r in chosen_rows.values()),
        "feedback": first["feedback"],
        "timings_s": timings,
        "peak_rss_mb": peak_rss_mb(),
        "memory_estimate_mb": estimate / 2**20,
        "converged": all(r["converged"] for r in set_rows.values()),
        "iterations": sum(r["iterations"] for r in set_rows.values()),
        "points": point_rows,
    }
    summary["sets"] = set_rows
    if case.theta_source:
        src = case.theta_source
        # name every part whose level is only approximate: then "at least" is not proven
        rough = [part for part in ("dynamics", "noise") if src.get(part, {}).get("approximate")]
        summary["theta_from_data"] = {**src, "statement": (
            f"with confidence {src['confidence']} over the data, Θ contains the true parameters, and then every "
            "bound holds" + (f"; the level of the {' and '.join(rough)} fit is approximate, so the confidence is "
                             "nominal, not a proven lower bound (confidence_parts lists what is exact and what "
                             "is not)" if rough else " (the confidence is a lower bound by Bonferroni)"))}
    if uncertain and case.true_system is None:
        summary["true_theta"] = true_theta
        outside = [n for n, m in sets.items() if not m.parameters.contains(true_theta)]
        if outside:
            summary["warnings"] = [f"the true parameters lie outside {outside}: the bounds of those sets do "
                                   "not cover the true system, so their Monte Carlo checks are not soundness checks"]
    # the synthesis results are on disk before validation starts: a failure there keeps them
    summary["validation"] = {"status": "running" if runs > 0 else "skipped"}
    write_json(out / "summary.json", summary)
    t = time.perf_counter()
    try:
        for name, cname, controller, vertices, theta_inside, rows in checks:
            if runs == 0:
                break
            # the vertices tried below are this set's: the controller must hold for exactly it
            controller.check_model(sets[name])
            for row, p in zip(rows, points):
                # one task per system, each with its own seed: the same numbers serially or on a cluster
                # a vertex of a learned weight box need not be a mixture (weights not summing to 1)
                valid = [vtx for vtx in vertices if _is_model(model, vtx)]
                systems = [(true_system, runs)] + [(model.at(vtx), n_vertex_runs) for vtx in valid]
                seeds = rng.integers(2**63, size=len(systems))
                ests = run_tasks(client, _monte_carlo_task, [(sy, p, r, int(sd)) for (sy, r), sd in
                                                             zip(systems, seeds)], shared=(controller, T))
                est = ests[0]
                row["mc"] = {"theta": true_theta, "theta_in_set": bool(theta_inside), **est.to_dict()}
                if case.true_system is not None:
                    # another file's model: whether Θ contains it is not known here
                    row["mc"] = {"system": true_system.name, "theta_in_set": None, **est.to_dict()}
                log(f"{name}/{cname}: x0={p.tolist()}: bound {row['lower_bound']:.4f}, MC {est.estimate:.4f} "
                    f"[{est.ci95[0]:.4f}, {est.ci95[1]:.4f}]")
                vertex_rows = [{"theta": vtx, **v.to_dict()} for vtx, v in zip(valid, ests[1:])]
                if len(valid) < len(vertices):
                    row["vertices_not_models"] = len(vertices) - len(valid)
                if vertex_rows:
                    row["mc_vertices"] = vertex_rows
                    worst = min(c["ci95"][1] for c in vertex_rows)
                    log(f"{name}/{cname}:   {len(vertex_rows)} vertices of the set: lowest upper CI end {worst:.4f}")
        checks.clear()
        figures(out, case, base, maps, points, point_rows, true_system, T, rng, n_trajectories, chosen)
    except Exception as exc:
        summary["validation"] = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
        write_json(out / "summary.json", summary)
        raise
    timings["validation"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_start
    summary["peak_rss_mb"] = peak_rss_mb()
    summary["validation"] = {"status": "done" if runs > 0 else "skipped"}
    write_json(out / "summary.json", summary)
    return summary


def holds_for(covers: dict | None) -> dict | None:
    """What a bound is certified for, from its result (not from the loop that produced it)."""
    if covers is None:
        return None
    params = covers.get("parameters")
    return {"parameters": None if params is None else params["bounds"], "noise": covers["noise"]}


def _is_model(model, theta) -> bool:
    try:
        model.at(theta)
        return True
    except ModelError:
        return False


def _monte_carlo_task(controller, horizon: int, system, x0, runs: int, seed: int):
    return monte_carlo(system, controller, x0, runs=runs, horizon=horizon, rng=np.random.default_rng(seed))


def figures(out: Path, case: Case, base: System, maps: dict, points, point_rows, true_system, T, rng,
            n_trajectories: int, coupling: str) -> None:
    """Bound maps per set and coupling, bound-versus-Monte-Carlo comparison, and sample trajectories."""
    if base.n_states != 2:
        return
    panels = []
    for (name, cname), (grid, value_map, bounds, _) in maps.items():
        title = f"{case.name}: lower bound over {T} steps" + (f" ({name}, {cname})" if name != "known" else "")
        estimates = [r["mc"]["estimate"] for r in point_rows
                     if r.get("set", "known") == name and r.get("coupling", cname) == cname and "mc" in r]
        panel = dict(values=value_map, point_values=bounds, point_estimates=estimates,
                     title=title + ("\nmarks: bound / Monte Carlo estimate" if estimates else ""))
        panels.append(panel)
        if cname == coupling:
            suffix = f"_{name}" if name != "known" else ""
            plot_value_maps(out / f"value{suffix}.png", grid, [panel], base.regions, points=points)
    n_couplings = len({c for _, c in maps})
    if n_couplings > 1:
        order = sorted(range(len(panels)), key=lambda i: list(maps)[i][0])
        plot_value_maps(out / "couplings.png", next(iter(maps.values()))[0], [panels[i] for i in order],
                        base.regions, points=points, ncols=n_couplings)
    if any("mc" in r for r in point_rows):
        plot_bound_comparison(out / "bounds.png", point_rows, title=f"{case.name}: guaranteed bound vs Monte Carlo")
    _, (_, _, _, controller) = next(iter(maps.items()))
    trajs = simulate(true_system, controller, points[0], T, runs=n_trajectories, rng=rng)
    plot_trajectories(out / "trajectories.png", trajs.states, trajs.satisfied, base.state_space,
                      base.regions, title=f"{case.name}: closed loop from {points[0].tolist()}")
