"""``subsim check``: what a problem will cost and which ε it admits, before any long step."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..abstraction.memory import available_memory, correlation_points, estimate_memory
from ..abstraction.grid import Grid
from ..abstraction.sizing import (RUN_BASE_SECONDS, RUN_BASE_SECONDS_NETWORK, monte_carlo_seconds, pair_seconds,
                                 run_peak_mib, synthesis_seconds)
from ..threads import processes_for
from .plan import (LEVELS_GAIN, design_seconds, feedback_share, growing_applies, growing_form_for,
                   growing_search_size, level_count, make_plan, stationary_over_budget)
from .problem import Problem, NetworkProblem
from ..models.system import LinearSystem
from ..models.uncertain import UncertainSystem
from ..coupling.relate import COUPLINGS, floor
from ..abstraction.operator import robust_kernels
from ..coupling.levels import MeanLevels, auto_parameter_levels, set_mean_levels, set_parameter_levels
from ..errors import InfeasibleCouplingError, ModelError, SubsimError
from ..network.local import local_setup, local_shares
from ..spec.dfa import to_dfa
from ..synthesis.design import abstract_inputs, epsilon_floor

__all__ = ["check_problem", "check_network"]


def _epsilon_floor(model, grid: Grid, case: Problem, coupling: str) -> tuple[float, str]:
    """The smallest feasible ε of the relation the run will build, and how it was found."""
    share = _share(case.feedback, model.nominal.n_inputs)
    inputs = abstract_inputs(model.nominal, case.input_levels, share)
    try:
        return epsilon_floor(model, grid, inputs, case.subcells, case.coupling_regions, share, coupling=coupling)
    except ModelError as exc:
        if coupling != "joint" or isinstance(exc, InfeasibleCouplingError):
            raise
        # as relation_for does: where the joint coupling does not apply, the run uses the transitive one
        found, how = epsilon_floor(model, grid, inputs, case.subcells, case.coupling_regions, share,
                                   coupling="transitive")
        return found, f"{how}; the joint coupling does not apply ({exc}), the run uses the transitive one"


def _truth_outside(case: Problem) -> list[str]:
    """A warning line when the true parameters the Monte Carlo checks simulate lie outside a set."""
    model = case.system
    if not isinstance(model, UncertainSystem) or case.true_system is not None:
        return []
    truth = model.parameters.complete(case.true_theta)
    outside = [k for k, box in case.parameter_sets.items() if not box.contains(truth)]
    if not outside:
        return []
    return [f"  WARNING: the true parameters {truth} lie outside {', '.join(outside)}: those bounds do not cover "
            "the true system, and their Monte Carlo checks are no soundness checks"]


#: Cells wider than this many noise standard deviations along an axis draw a warning from ``subsim check``.
COARSE_CELLS = 4.0


def _coarse_cells(nominal, grid: Grid) -> list[str]:
    """A warning when cells are much wider than the noise along some axis: the grid cannot resolve what the noise does."""
    std = np.sqrt(np.min(np.diagonal(nominal.noise.covariances, axis1=1, axis2=2), axis=0))
    ratio = grid.widths / std
    coarse = np.flatnonzero(ratio > COARSE_CELLS)
    if coarse.size == 0:
        return []
    axes = ", ".join(f"{i + 1} ({grid.widths[i]:.3g} wide, {ratio[i]:.0f}x the std {std[i]:.3g})" for i in coarse)
    return [f"  WARNING: cells are much wider than the noise along state(s) {axes}: each cell's successor mass falls on "
            "few cells and the rounding to cell centres dominates the relation, so expect a low bound (docs/benchmarks.md, "
            "\"Where subsim is not the right tool\"); refine the grid, narrow the state space, or reduce the model "
            "([reduction])"]


def _reduction_lines(nominal) -> list[str]:
    """What a reduced model is (docs/method.md §5.8): the order, the Hankel values, X_r, U_r, and ε and δ of the reduction."""
    tube = getattr(nominal, "reduction_relation", None)
    if tube is None:
        return []
    red, info = tube.reduction, tube.summary()
    kept, dropped = red.hankel[:red.order], red.hankel[red.order:]
    fmt = ", ".join
    return [f"  reduced from {info['states']} states to order {red.order} by balanced truncation"
            + (" of the LQR closed loop" if red.prestabilised else "")
            + f" (Hankel singular values kept {fmt(f'{v:.3g}' for v in kept)}; dropped "
            f"{fmt(f'{v:.3g}' for v in dropped)})",
            f"  reduced states X_r = {nominal.state_space!r} (the first {red.C.shape[0]} are the outputs), reduced "
            f"inputs U_r = {nominal.input_space!r} (u = u_r + Q x_r + q_c stays in U)",
            f"  reduction over {tube.horizon} steps: output error <= {fmt(f'{v:.4g}' for v in tube.epsilon)} "
            f"(initial {fmt(f'{v:.3g}' for v in info['initial_budget'])} + input mismatch "
            f"{fmt(f'{v:.3g}' for v in info['mismatch'])} + noise tube {fmt(f'{v:.3g}' for v in info['tube'])}) "
            f"except with probability delta = {tube.delta:g}; the grid's epsilon adds to it"]


def _live_note(dfa, horizon) -> str:
    """How many varying DFA states the synthesis updates per step, where fewer than all (docs/method.md §6.1)."""
    live = dfa.varying_per_step(horizon)
    return "" if live >= dfa.n_varying_states else f" ({live:.3g} varying state(s) live per step of {dfa.n_varying_states})"


def _window_note(dfa, horizon) -> list[str]:
    """A warning where the formula's bounded windows run past the horizon (the bound is then for the horizon)."""
    decided = dfa.decided_by()
    if horizon is None or decided is None or decided <= horizon:
        return []
    return [f"  WARNING: the formula's windows run to step {decided}, beyond the horizon of {horizon} steps: the "
            f"bound is the probability of satisfying it within {horizon} steps (a lower bound of the formula's); "
            f"set horizon = {decided} to cover it"]


def _learned_noise(case: Problem) -> list[str]:
    """The mixture learned from ``[data]``: its components at the box's nominal point (the boxes are in Θ above)."""
    if not case.theta_source:
        return []
    noise = case.system.noise
    nominal = case.system.parameters.nominal
    weights, means = noise.weights_at(nominal), noise.means_at(nominal)
    parts = [f"weight {w:.3g}, mean {np.round(mu, 4).tolist()}, std {np.round(np.sqrt(np.diag(cov)), 4).tolist()}"
             for w, mu, cov in zip(weights, means, noise.covariances)]
    return [f"  noise learned from {case.theta_source['transitions']} transitions of {case.theta_source['csv']}: "
            f"{len(parts)} component(s): " + "; ".join(parts)]


def _growing_note(model, case: Problem) -> str:
    """Whether a growing relation applies to the file's model and share, and in which form (docs/method.md §5.5, §5.7)."""
    try:
        return f"applies: {growing_form_for(model, feedback_share(case.feedback, model.nominal.n_inputs))}"
    except ModelError as exc:
        return f"does not apply ({exc})"


def _share(feedback, n_inputs: int):
    """The feedback share the run starts from: the plan's reading of the setting ("auto" starts without one)."""
    share = feedback_share(feedback, n_inputs)
    return None if share == "auto" else share


def _cost(nominal, grid: Grid, n_inputs: int, subcells: int, dfa, horizon: int, *, pair_delta: bool,
          mean_levels: MeanLevels | None = None, dynamics_levels: int = 1):
    """Estimated peak bytes and seconds of one abstraction and synthesis (with mean levels: one correlation
    per component and level; with dynamics levels: every input gathered once per level)."""
    offsets = None if mean_levels is None else mean_levels.offsets
    need = estimate_memory(nominal, grid.counts, n_inputs, subcells=subcells, n_dfa_states=dfa.n_states,
                           horizon=horizon, pair_delta=pair_delta, varying_dfa_states=dfa.varying_per_step(horizon),
                           mean_offsets=offsets, n_levels=dynamics_levels)
    kernels = robust_kernels(offsets)
    return need, synthesis_seconds(grid.n_cells, n_inputs, horizon, dfa.varying_per_step(horizon),
                                   kernels * correlation_points(nominal, grid.counts, subcells, sampled=True),
                                   pair_seconds(nominal), dynamics_levels)


def check_problem(case: Problem | NetworkProblem, coupling: str = "joint") -> str:
    """A report on a problem: model, specification, feasible ε, memory and time estimates.

    Nothing long runs: the feasible ε comes from closed forms or interval enclosures,
    the memory from :func:`~subsim.abstraction.estimate_memory`, the time from the
    per-update costs measured on the CI machine (:func:`~subsim.abstraction.sizing.synthesis_seconds`).

    Parameters
    ----------
    case : Problem or NetworkProblem
        The problem, as :func:`~subsim.problem.load_problem` reads it or the Python API
        builds it; a network problem is handed to :func:`check_network`.
    coupling : {"joint", "transitive"}, default "joint"
        The construction the run will use for an uncertain model (for a network: every
        uncertain subsystem's, as the run gives it): the feasible ε is that construction's floor.

    Returns
    -------
    str
        The report, one line per item (what ``subsim check`` prints).
    """
    if isinstance(case, NetworkProblem):
        return check_network(case, coupling=coupling)
    if coupling not in COUPLINGS:
        raise ModelError(f"coupling must be one of {COUPLINGS}, got {coupling!r}", argument="coupling")
    model = case.system
    uncertain = isinstance(model, UncertainSystem)
    nominal = model.nominal
    dfa = to_dfa(case.spec, nominal.atoms)
    choice = make_plan(case, progress=False).grid_choice if case.grid == "auto" else None
    grid = Grid(nominal.state_space, case.grid if choice is None else choice.counts)
    n_inputs = int(np.prod(case.input_levels))
    kind = ("uncertain, Θ = " + ", ".join(f"{k}: {v!r}" for k, v in case.parameter_sets.items())) if uncertain \
        else ("linear" if isinstance(nominal, LinearSystem) else "known nonlinear (symbolic)")
    lines = [f"{case.name}: {nominal.n_states} states, {nominal.n_inputs} inputs, {kind}",
             f"  specification {case.spec!r}: {dfa.n_states} DFA states{_live_note(dfa, case.horizon)}, guarantee "
             f"over {case.horizon} steps",
             f"  grid {tuple(grid.counts)} = {grid.n_cells} cells x {n_inputs} inputs, s = {case.subcells}"]
    lines[2:2] = _window_note(dfa, case.horizon) + _learned_noise(case)
    if choice is not None:
        lines.append(f"  {choice.describe()}")
    lines += _reduction_lines(nominal) + _coarse_cells(nominal, grid) + _truth_outside(case)
    if case.relation == "auto":
        lines.append("  relation auto: the growing relation where it applies, then the stationary one where its "
                     "estimated cost fits the budget; the better mean bound at the initial states is kept")
    floor, how = (np.nan, "") if case.relation == "growing" else _epsilon_floor(model, grid, case, coupling)
    chosen = case.epsilon
    if case.relation == "growing":
        lines.append("  relation: boxes growing over the horizon (docs/method.md §5.5); epsilon is not used, "
                     "the run reports the boxes' half-widths")
    elif np.isfinite(floor):
        if chosen == "auto":
            verdict = ""
        elif np.ndim(chosen) > 0:  # the floor is the one-number precision's: it says nothing of a per-output one
            verdict = " (the file gives one epsilon per output: the run's coupling checks it)"
        else:
            verdict = (" (the file's epsilon is feasible)" if chosen > floor else
                       f" (the file's epsilon = {chosen} is NOT feasible)")
        lines.append(f"  feasible epsilon: > {floor:.4g} ({how}){verdict}")
    else:
        lines.append(f"  feasible epsilon: none with these coupling regions ({how}); use more regions or a finer grid")
    lines.append(f"  growing relation (relation = \"growing\"): {_growing_note(model, case)}")
    plan, kind = _run_plan(case, model, grid)
    if not isinstance(plan, SubsimError) and kind != "stationary":
        lines.append(f"  levels of Θ for the growing relation (docs/method.md §5.9): {_levels_note(plan, model)}")
    lines.append(_memory_line(case, model, grid, dfa, plan, kind))
    lines.append(_time_line(plan, kind, case, model, grid))
    return "\n".join(lines)


def _memory_line(case: Problem, model, grid: Grid, dfa, plan, kind: str) -> str:
    """One abstraction and synthesis's memory, and the whole run's likely peak."""
    nominal = model.nominal
    n_inputs = int(np.prod(case.input_levels))
    levelled = not isinstance(plan, SubsimError) and kind != "stationary"
    n_levels = level_count(plan, model) if levelled else 1
    means = set_mean_levels(model, plan.mean_levels) if levelled else None
    # the run's refusal counts a δ per (cell, input) whatever the relation, as this figure does, and the
    # levels of Θ a growing design gathers over
    need, _ = _cost(nominal, grid, n_inputs, case.subcells, dfa, case.horizon, pair_delta=True, mean_levels=means,
                    dynamics_levels=n_levels)
    available = available_memory()
    copies = 2 if kind == "auto" else 1  # "auto" keeps the growing design's abstraction while it designs the other
    # the likely peak: the cells the means occupy, sampled, and a growing relation's δ one number per step
    likely = estimate_memory(nominal, grid.counts, n_inputs, subcells=case.subcells, n_dfa_states=dfa.n_states,
                             horizon=case.horizon, pair_delta=case.relation != "growing", sampled=True,
                             varying_dfa_states=dfa.varying_per_step(case.horizon), n_levels=n_levels,
                             mean_offsets=None if means is None else means.offsets)
    return (f"  memory estimate: {need / 2**20:.0f} MiB for one abstraction and synthesis, peak about "
            f"{run_peak_mib(likely, copies):.0f} MiB for the whole run (available now: {available / 2**20:.0f} MiB)"
            + ("; over 80 % of it, so `subsim run` refuses this grid before any step" if need > 0.8 * available
               else ""))


def _run_plan(case: Problem, model, grid: Grid):
    """The run's plan on this grid (or why there is none), and the relations it designs: "auto" (both kinds),
    "growing" (a stationary design over the budget is skipped, :func:`stationary_over_budget`) or "stationary"."""
    try:
        plan = make_plan(case, grid=tuple(grid.counts), progress=False)
    except SubsimError as exc:
        return exc, case.relation
    if plan.relation != "auto":
        return plan, plan.relation
    if not growing_applies(model, plan.feedback):
        return plan, "stationary"
    return plan, "growing" if stationary_over_budget(plan, model) else "auto"


def _levels_note(plan, model) -> str:
    """What the growing relation's abstraction is robust over: the dynamics levels and the noise-mean levels."""
    split = set_parameter_levels(model, plan.parameter_levels)
    parts = [] if split is None else [
        f"Θ split into {dict(split.counts)} sub-boxes ({split.n_levels} successor means per input, the worst per step"
        + (", chosen by parameter_levels = \"auto\")" if plan.problem.parameter_levels == "auto" else ")")]
    if plan.mean_levels is not None:
        parts.append(f"noise means at {list(plan.mean_levels)} levels per axis")
    auto = auto_parameter_levels(model) if plan.problem.parameter_levels == "auto" else None
    if not parts and auto is not None:
        return (f"none: splitting Θ as {auto} would leave more than {LEVELS_GAIN:.0%} of "
                "the boxes' growth on a probe grid (parameter_levels = \"auto\"), so every deviation over Θ is "
                "carried in the boxes")
    return "; ".join(parts) or "none (every deviation over Θ is carried in the boxes)"


def _time_line(plan, kind: str, case: Problem, model, grid: Grid) -> str:
    """The whole run's estimated time: its design searches, syntheses and relations (as the plan counts them)
    and its Monte Carlo checks (every initial state, set, construction and vertex of Θ)."""
    if isinstance(plan, SubsimError):
        return f"  time estimate: none ({plan})"
    n_sets, n_compared = len(plan.sets), len(plan.couplings) - 1
    # the growing search synthesises one candidate per distinct gain: count them on this grid
    searched = growing_search_size(model, grid, case.input_levels, case.subcells, plan.horizon, plan.feedback,
                                   set_parameter_levels(model, plan.parameter_levels)) \
        if kind in ("growing", "auto") else None
    if searched is not None and searched[0] == 0 and plan.relation == "auto":
        # no share fits: the growing search synthesises nothing, and the run designs the stationary relation
        kind, searched = "stationary", None
    design, (syntheses, abstractions, builds, _) = design_seconds(plan, model, kind, n_sets, n_compared, searched)
    vertices = sum(len(m.parameters.vertices()) for m in plan.sets.values()) if plan.uncertain else 0
    per_point = (n_sets * plan.mc_runs + vertices * plan.vertex_runs) * (1 + n_compared) * plan.horizon
    cores = processes_for(per_point)
    checks = monte_carlo_seconds(len(plan.points) * per_point, cores)
    return (f"  time estimate: about {RUN_BASE_SECONDS + design + checks:.0f} s for the whole run: {design:.0f} s for "
            f"{syntheses} synthesis(es) on {abstractions} abstraction(s) and {builds} relation(s) with a per-cell "
            f"delta, {checks:.0f} s for the Monte "
            f"Carlo checks ({len(plan.points)} initial state(s) x {plan.mc_runs} runs at the truth"
            + (f" and {plan.vertex_runs} at each of {vertices} vertices" if vertices else "")
            + f", on {cores} core(s)), {RUN_BASE_SECONDS:.0f} s of set-up and figures; writing the results comes "
            "on top")


def _network_checks_seconds(case: NetworkProblem) -> float:
    """The network's Monte Carlo checks: every run kept, initial state and θ tried, each step of every subsystem."""
    try:
        plan = make_plan(case, progress=False)
    except SubsimError:
        return 0.0
    net = case.networks[case.sets[0]]
    uncertain = any(isinstance(s.model, UncertainSystem) for s in net.subsystems.values())
    # validation_thetas: 6 corners and 2 interior points of Θ
    runs = plan.mc_runs + (8 * plan.vertex_runs if uncertain and plan.mc_runs > 0 else 0)
    kept = len(case.sets) * (2 if case.compare_couplings else 1)
    steps = kept * len(plan.points) * runs * case.horizon * len(net.subsystems)
    return monte_carlo_seconds(steps, 1)


def check_network(case: NetworkProblem, coupling: str = "joint") -> str:
    """:func:`check_problem` for a network: the wiring, and per subsystem its model, grid, memory and time.

    The feasible ε of a subsystem with a stationary relation is the floor of ``coupling``
    (the gridding coupling for a known subsystem), over the
    setup :func:`~subsim.network.local.local_synthesis` relates over
    (:func:`~subsim.network.local.local_setup`): the residual is the grid's plus ``|B_int|``
    times the half-spacing of the internal levels, placed in the bounds widened by the
    predecessors' ε. A predecessor with a growing relation has its precision only once
    synthesised, so its successors' floor is not printed.

    Parameters
    ----------
    case : NetworkProblem
        The network problem; its first uncertainty set's network gives the wiring.
    coupling : {"joint", "transitive"}, default "joint"
        The construction of every uncertain subsystem's stationary relation.

    Returns
    -------
    str
        The report: the network, one line per wire, and per subsystem its model, relation,
        feasible ε, memory and time; the total time last.
    """
    net = case.networks[case.sets[0]]
    kind = "cyclic" if net.is_cyclic else "cascaded"
    lines = [f"{case.name}: {kind} network of {len(net.subsystems)} subsystems ({', '.join(net.order())}), "
             f"{len(net.wires)} wire(s), guarantee over {case.horizon} steps, sets {', '.join(case.sets)}"]
    for w in net.wires:
        lo, hi = net.bounds[(w.source, w.output)]
        lines.append(f"  wire {w}, C = [{lo:g}, {hi:g}]")
    total, peak = 0.0, 0.0
    for name, sub in net.subsystems.items():
        design = case.designs[name]
        nominal = sub.nominal
        dfa = to_dfa(sub.spec, nominal.atoms)
        grid = Grid(nominal.state_space, design.grid)
        levels = np.broadcast_to(np.atleast_1d(design.internal_levels), (len(sub.internal),))
        n_inputs = int(np.prod(design.input_levels) * np.prod(levels))
        model = "uncertain" if isinstance(sub.model, UncertainSystem) else (
            "linear" if isinstance(nominal, LinearSystem) else "known nonlinear")
        relation = ("growing relation" if design.relation == "growing"
                    else f"stationary relation, epsilon {design.epsilon}")
        means = set_mean_levels(sub.model, design.mean_levels)
        if means is not None:
            relation += (f", noise means at {list(means.counts)} levels per axis (worst level per step; the boxes "
                         f"carry {np.round(means.residual.max(axis=0), 6).tolist()}, docs/method.md §5.9)")
        split = set_parameter_levels(sub.model, design.parameter_levels)
        n_levels = 1 if split is None else split.n_levels  # each input gathered once per dynamics level
        if split is not None:
            relation += f", Θ split into {design.parameter_levels} parts (the worst centre per step, §5.9)"
        lines.append(f"  {name}: {nominal.n_states} states, {model}, spec {sub.spec!r} ({dfa.n_states} DFA states), "
                     f"grid {tuple(grid.counts)} = {grid.n_cells} cells x {n_inputs} inputs, {relation}")
        need, seconds = _cost(nominal, grid, n_inputs, design.subcells, dfa, case.horizon,
                              pair_delta=design.relation != "growing", mean_levels=means, dynamics_levels=n_levels)
        total += seconds * len(case.sets) * (2 if case.compare_couplings else 1)
        peak += need  # every subsystem's controller (its staged values and policy) is kept to the end
        lines.append(f"    {_local_epsilon_floor(net, name, case.designs, coupling)}")
        lines.append(f"    memory estimate: {need / 2**20:.0f} MiB; time estimate: about {seconds:.0f} s per set")
    checks = _network_checks_seconds(case)
    lines.append(f"  time estimate: about {RUN_BASE_SECONDS_NETWORK + total + checks:.0f} s for the whole run: {total:.0f} s "
                 "for abstractions and "
                 f"syntheses of {len(case.sets)} set(s)" + (" and the comparison run" if case.compare_couplings else "")
                 + f", {checks:.0f} s for the Monte Carlo checks (on one core); the couplings come on top")
    lines.append(f"  memory estimate: peak about {run_peak_mib(peak):.0f} MiB for the whole run (available now: "
                 f"{available_memory() / 2**20:.0f} MiB)")
    return "\n".join(lines)


def _local_epsilon_floor(net, name: str, designs, coupling: str) -> str:
    """One line on the feasible ε of a subsystem's stationary relation (see :func:`check_network`)."""
    design = designs[name]
    if design.relation == "growing":
        return "relation: boxes growing over the horizon (docs/method.md §5.5); epsilon is not used"
    if any(designs[w.source].relation == "growing" for w in net.incoming(name).values()):
        return "feasible epsilon: known once its predecessors with growing relations are synthesised"
    if design.feedback == "auto":
        # the floor of each share the run will try
        return "; ".join(_local_epsilon_floor(net, name, {**designs, name: dataclasses.replace(design, feedback=k)},
                                              coupling) + f" at feedback {list(k)}" for k in local_shares(net, name))
    # the setup the local synthesis relates over, with the predecessors' ε widening the internal inputs
    setup = local_setup(net, name, design, source_epsilon={n: d.epsilon for n, d in designs.items()})
    # the run gives every subsystem the plan's coupling (make_plan), as this report does
    construction = coupling if setup.uncertain else "gridding"
    found, how = floor(setup, construction)
    eps = design.epsilon
    verdict = " (the file's epsilon is feasible)" if np.min(eps) > found else \
        f" (the file's epsilon = {eps} is NOT feasible)"
    return f"feasible epsilon: > {found:.4g} ({how}){verdict}"
