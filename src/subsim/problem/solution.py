"""What solving a problem gives: a :class:`Solution`, with one :class:`SetSolution` (or :class:`NetworkRun`) per set."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..controller.refined import RefinedController
from ..coupling.report import CouplingReport
from ..errors import ModelError
from ..network.local import NetworkResult
from ..network.network import Network
from ..synthesis.design import DesignSearch
from ..synthesis.value_iteration import SynthesisResult
from .plan import NetworkPlan, Plan
from .problem import NetworkProblem, Problem

__all__ = ["Solution", "SetSolution", "NetworkRun"]


@dataclass(eq=False)
class SetSolution:
    """One uncertainty set solved with one relation construction.

    Attributes
    ----------
    set : str
        The uncertainty set (``"known"`` for a system without Θ).
    coupling : str
        The construction asked for (the report says which one ran).
    result : SynthesisResult
    controller : RefinedController
    relation : Relation or GrowingRelation
        The relation the bound holds for.
    report : CouplingReport
    feedback : tuple of float or None
        The input share reserved for the interface feedback.
    bounds : ndarray of shape (P,)
        The lower bound at each of the plan's initial states.
    value_map : ndarray or None
        The bound per grid cell (2-D state spaces, for the figures).
    search : DesignSearch or None
        The design search that chose ε and the feedback, when one ran.
    relation_choice : list of dict or None
        With ``relation="auto"``: per relation kind tried, whether it applies (and why not),
        its mean bound at the plan's points, its seconds and whether it was chosen.
    """

    set: str
    coupling: str
    result: SynthesisResult
    controller: RefinedController
    relation: object
    report: CouplingReport
    feedback: tuple | None
    bounds: np.ndarray
    value_map: np.ndarray | None = None
    search: DesignSearch | None = None
    relation_choice: list | None = None


@dataclass(eq=False)
class Solution:
    """What :func:`solve` returns: the bounds, the controllers and the relations, by set and construction.

    Attributes
    ----------
    plan : Plan or NetworkPlan
        The checked options the problem was solved with.
    runs : dict
        By ``"SET"`` (the plan's construction) and ``"SET/COUPLING"`` (a comparison): a
        :class:`SetSolution`, or for a network a
        :class:`NetworkRun`.
    timings : dict of str to float
        Seconds per step (design search, coupling, abstraction, synthesis, total); a
        network's holds the total only (each run has its own seconds).
    """

    plan: Plan | NetworkPlan
    runs: dict
    timings: dict

    @property
    def problem(self) -> Problem | NetworkProblem:
        return self.plan.problem

    @property
    def sets(self) -> list[str]:
        """The uncertainty sets, in the order they were solved."""
        return [k for k in self.runs if "/" not in k]

    @property
    def results(self) -> dict:
        """By set: the :class:`SynthesisResult` (a network: its ``NetworkResult``)."""
        return {k: self.runs[k].result for k in self.sets}

    @property
    def controllers(self) -> dict:
        """By set: the refined controller (a network: a dict by subsystem)."""
        return {k: self.runs[k].controller for k in self.sets}

    @property
    def relations(self) -> dict:
        """By set: the relation the bound holds for (a network: a dict by subsystem)."""
        return {k: self.runs[k].relation for k in self.sets}

    def _set(self, name: str | None) -> str:
        if name is None:
            return self.sets[0]
        if name not in self.sets:
            raise ModelError(f"unknown set {name!r}; this solution has {self.sets}", argument="set")
        return name

    def lower_bound(self, x0, set: str | None = None) -> float | np.ndarray:
        """Guaranteed lower bound on P(spec within the horizon) from ``x0``.

        Parameters
        ----------
        x0 : array_like
            A state or states; for a network a dict with each subsystem's state, and the
            bound is the global one.
        set : str, optional
            The uncertainty set (default the first).

        Returns
        -------
        float or ndarray
        """
        return self.runs[self._set(set)].result.lower_bound(x0)

    def controller(self, set: str | None = None):
        """The refined controller of ``set`` (default the first).

        Parameters
        ----------
        set : str, optional
        """
        return self.runs[self._set(set)].controller

    def relation(self, set: str | None = None):
        """The relation of ``set`` (default the first) that the bound holds for.

        Parameters
        ----------
        set : str, optional
        """
        return self.runs[self._set(set)].relation

    def __repr__(self) -> str:
        if isinstance(self.plan, NetworkPlan):
            bounds = [round(self.lower_bound(p), 4) for p in self.plan.points]
        else:
            bounds = [round(float(b), 4) for b in self.runs[self.sets[0]].bounds]
        return f"Solution({self.problem.name!r}, sets={self.sets}, bounds at the initial states {bounds})"


@dataclass(eq=False)
class NetworkRun:
    """One uncertainty set of a network solved with one coupling in every subsystem.

    Attributes
    ----------
    set : str
    coupling : str
    network : Network
        The network restricted to the set.
    result : NetworkResult
        The local results and the global bound.
    seconds : float
        Wall time of the local syntheses.
    """

    set: str
    coupling: str
    network: Network
    result: NetworkResult
    seconds: float

    @property
    def controller(self):
        """The local controllers, by subsystem (a :class:`~subsim.network.NetworkController`)."""
        return self.result.controllers

    @property
    def relation(self) -> dict:
        """The local relations, by subsystem."""
        return {n: loc.relation for n, loc in self.result.locals.items()}
