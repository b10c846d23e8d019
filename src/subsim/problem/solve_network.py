"""The pipeline of a network problem: local syntheses per set and construction, and the global bound."""

from __future__ import annotations

import dataclasses
import time

from ..network.local import synthesize_network
from .plan import NetworkPlan
from .solution import NetworkRun, Solution

__all__ = ["solve_network"]


def solve_network(plan: NetworkPlan) -> Solution:
    """Synthesise every subsystem for each set and coupling of ``plan``.

    Parameters
    ----------
    plan : NetworkPlan

    Returns
    -------
    Solution
        ``runs`` holds a :class:`NetworkRun` per ``"SET"`` and ``"SET/COUPLING"``.

    Notes
    -----
    The comparison with the paper's construction runs its stationary relations; the global
    bound is the product of the local ones (docs/soundness.md, networks).
    """
    start = time.perf_counter()
    problem = plan.problem
    runs = {}
    for set_name, net in problem.networks.items():
        for cname in plan.couplings:
            key = set_name if cname == plan.coupling else f"{set_name}/{cname}"
            t = time.perf_counter()
            # the paper's comparison: stationary relations, which do not carry levels of Θ (method §5.9)
            stationary = {"relation": "stationary", "mean_levels": None, "parameter_levels": None}
            designs = {n: dataclasses.replace(d, coupling=cname, **(stationary if cname == "transitive" else {}))
                       for n, d in problem.designs.items()}
            nr = synthesize_network(net, designs, horizon=problem.horizon, progress=plan.progress,
                                    client=plan.client, points=plan.points)
            for n, loc in nr.locals.items():
                if loc.feedback_search is not None:
                    plan.log(f"{key}/{n}: feedback auto chose {loc.feedback} (" + ", ".join(
                        f"{row['feedback']}: {row['mean_bound']:.4f}" if "mean_bound" in row else
                        f"{row['feedback']}: failed" for row in loc.feedback_search) + ")")
                plan.log(f"{key}/{n}: {loc.n_cells} cells x {loc.n_inputs} inputs, {loc.report.construction} "
                         f"coupling, epsilon {loc.output_precision or loc.relation.epsilon}, delta max "
                         f"{loc.relation.delta_max:.4g} (delta2 {loc.delta2:.4g}, delta1 {loc.report.delta1}), "
                         f"{sum(loc.seconds.values()):.1f} s")
            runs[key] = NetworkRun(set_name, cname, net, nr, time.perf_counter() - t)
    return Solution(plan, runs, {"total": time.perf_counter() - start})
