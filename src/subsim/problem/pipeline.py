"""A problem end to end, as ``subsim run`` does it: plan, solve, report."""

from __future__ import annotations

from pathlib import Path

from .plan import make_plan
from .problem import NetworkProblem, Problem
from .reporter import report
from .solve import solve

__all__ = ["run"]


def run(problem: Problem | NetworkProblem, out: str | Path, **options) -> dict:
    """Plan, solve and report ``problem``: the bounds, the Monte Carlo checks and every file in ``out``.

    Parameters
    ----------
    problem : Problem or NetworkProblem
    out : str or Path
        The results folder; nothing is written there before the syntheses are done.
    **options
        As for :func:`~subsim.problem.plan.make_plan`; every option is checked before any
        long computation.

    Returns
    -------
    dict
        The summary written to ``out/summary.json``.
    """
    return report(solve(make_plan(problem, **options)), out)
