"""One call from a problem to a guarantee: :func:`solve` (DESIGN §11)."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .case import Case, NetworkCase
from ..errors import ModelError

__all__ = ["Solution", "solve"]


@dataclass
class Solution:
    """What :func:`solve` returns: the bounds, the controllers, the relations and the summary.

    Attributes
    ----------
    problem : Problem
    summary : dict
        The run's ``summary.json``.
    results, controllers, relations : dict
        By parameter set (``"known"`` for a system without Θ): the synthesis result, the
        refined controller and the relation it holds for. For a network: the
        :class:`~subsim.network.local.NetworkResult`, and dicts by subsystem of the
        controllers and relations.
    out : Path
        Where the run wrote its files.
    """

    problem: Case
    summary: dict
    results: dict = field(default_factory=dict)
    controllers: dict = field(default_factory=dict)
    relations: dict = field(default_factory=dict)
    out: Path | None = None

    @property
    def sets(self) -> list[str]:
        return list(self.results)

    def _set(self, name: str | None) -> str:
        if name is None:
            return self.sets[0]
        if name not in self.results:
            raise ModelError(f"unknown set {name!r}; this solution has {self.sets}", argument="set")
        return name

    def lower_bound(self, x0, set: str | None = None) -> float | np.ndarray:
        """Guaranteed lower bound on P(spec within the horizon) from ``x0`` (for ``set``, default the first).

        For a network ``x0`` maps each subsystem to its state, and the bound is the global one.
        """
        return self.results[self._set(set)].lower_bound(x0)

    def controller(self, set: str | None = None):
        """The refined controller of ``set`` (default the first)."""
        return self.controllers[self._set(set)]

    def relation(self, set: str | None = None):
        """The relation of ``set`` (default the first) that the bound holds for."""
        return self.relations[self._set(set)]

    def __repr__(self) -> str:
        bounds = [round(p["lower_bound"], 4) for p in self.summary.get("points", [])]
        return f"Solution({self.problem.name!r}, sets={self.sets}, bounds at the initial states {bounds})"


def solve(problem: Case, out: str | Path | None = None, **options) -> Solution:
    """Abstract, couple, synthesise and validate a problem in one call.

    Parameters
    ----------
    problem : Problem
        From :func:`~subsim.load_problem`, a built-in case (``subsim.cases.CASES``), or
        built in Python; a network problem runs its local syntheses and the global bound.
    out : str or Path, optional
        Folder for the result files (summary.json, arrays, figures); a temporary folder
        if omitted (the returned objects hold everything in memory).
    **options
        Overrides of the problem's settings, as for :func:`~subsim.problem.run.run_case`
        (``grid``, ``epsilon``, ``mc_runs``, ``horizon``, ``progress``, ``client``, ...), or
        :func:`~subsim.problem.run_network.run_network_case` for a network.

    Returns
    -------
    Solution

    Examples
    --------
    >>> import subsim
    >>> problem = subsim.load_problem("benchmarks/arch/van-der-pol.toml")  # doctest: +SKIP
    >>> solution = subsim.solve(problem, grid=(200, 200), mc_runs=200)    # doctest: +SKIP
    >>> solution.lower_bound([-1.0, 1.0])                                  # doctest: +SKIP
    """
    from .run import run_case
    from .run_network import run_network_case

    if not isinstance(problem, (Case, NetworkCase)):
        raise ModelError(f"problem must be a Problem (see subsim.load_problem), got {type(problem).__name__}",
                         argument="problem")
    network = isinstance(problem, NetworkCase)
    runner = run_network_case if network else run_case
    artefacts: dict = {}
    if out is None:
        with tempfile.TemporaryDirectory(prefix="subsim-") as tmp:
            summary = runner(problem, tmp, artefacts=artefacts, **options)
    else:
        summary = runner(problem, out, artefacts=artefacts, **options)
    if network:
        return Solution(problem, summary, results=artefacts,
                        controllers={k: nr.controllers for k, nr in artefacts.items()},
                        relations={k: {n: loc.relation for n, loc in nr.locals.items()} for k, nr in artefacts.items()},
                        out=None if out is None else Path(out))
    return Solution(problem, summary, results={k: v[0] for k, v in artefacts.items()},
                    controllers={k: v[1] for k, v in artefacts.items()},
                    relations={k: v[2] for k, v in artefacts.items()}, out=None if out is None else Path(out))
