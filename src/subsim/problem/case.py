"""What a built-in case study consists of."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from ..models.parameters import ParameterBox
from ..models.system import System

__all__ = ["Case", "NetworkCase"]


@dataclass(frozen=True)
class Case:
    """A built-in case: a system, a specification and the settings it is run with.

    Attributes
    ----------
    name : str
        Name used on the command line.
    description : str
        One line for ``subsim list``.
    build_system : callable
        Returns the :class:`~subsim.System`, or the
        :class:`~subsim.models.uncertain.UncertainSystem` for uncertain cases.
    spec : str
        scLTL formula over the system's region names.
    grid : tuple of int
        Default cells per axis.
    input_levels : tuple of int
        Input levels per axis.
    epsilon : float or "auto"
        Output precision ε of the relation; "auto" lets
        :func:`~subsim.synthesis.design.choose_design` pick it.
    subcells : int
        Sub-cell snapping factor s.
    x0 : list of tuple of float
        Default initial states for the bounds and Monte Carlo runs.
    horizon : int
        Horizon H of the guarantee and of the Monte Carlo runs: the bound is on
        P(spec satisfied within H steps), a lower bound on P(spec).
    mc_runs : int
        Default Monte Carlo runs per initial state.
    parameter_sets : dict of str to ParameterBox, optional
        For uncertain systems: the uncertainty sets to synthesise for, by name
        (e.g. ``"Theta"`` and ``"Theta_tight"``).
    true_theta : dict of str to float, optional
        Parameters of the true system used for the Monte Carlo check.
    coupling_regions : tuple of int, optional
        Regions per axis of the piecewise-linear gridding coupling (nonlinear f).
    feedback : tuple of float or "auto", optional
        Share of each input's range reserved for the interface feedback
        ``u = û + K (x − x̂)`` (bound on ``|K e|``); None means K = 0, "auto" a search.
    compare_couplings : bool, default False
        Also run the other coupling (joint or transitive) at the chosen (ε, K), for the
        side-by-side figure ``couplings.png``.
    relation : {"stationary", "growing"}, default "stationary"
        One relation for every step, or box relations growing over the horizon
        (DESIGN §5.5; affine models).
    true_system : callable, optional
        Returns the system the Monte Carlo check simulates as the truth, when it is not
        the model at ``true_theta`` (a problem learned from data names the file of the
        system that produced its data).
    theta_source : dict, optional
        Where Θ came from when it was learned from data (a problem file's ``[data]``):
        the CSV, the number of transitions and the confidence; copied to the summary.
    """

    name: str
    description: str
    build_system: Callable[[], System]
    spec: str
    grid: tuple[int, ...]
    input_levels: tuple[int, ...]
    epsilon: float | str
    subcells: int = 1
    x0: list[tuple[float, ...]] = field(default_factory=list)
    horizon: int = 100
    mc_runs: int = 2000
    parameter_sets: dict[str, ParameterBox] = field(default_factory=dict)
    true_theta: dict[str, float] = field(default_factory=dict)
    coupling_regions: tuple[int, ...] | None = None
    feedback: tuple[float, ...] | str | None = None
    compare_couplings: bool = False
    relation: str = "stationary"
    true_system: Callable[[], System] | None = None
    theta_source: dict = field(default_factory=dict)


@dataclass(frozen=True)
class NetworkCase:
    """A built-in network case: subsystems, wires, local designs and validation settings.

    Attributes
    ----------
    name, description : str
    build_network : callable
        ``build_network(set_name) -> Network`` for each uncertainty set.
    sets : tuple of str
        Names of the uncertainty sets to synthesise for.
    designs : dict of str to LocalDesign
        Abstraction and coupling settings per subsystem.
    horizon : int
        Finite horizon H of the guarantee and of the Monte Carlo runs.
    x0 : list of dict
        Initial network states (one state per subsystem).
    mc_runs : int
        Default Monte Carlo runs per initial state.
    true_theta : dict of str to dict
        True parameters per subsystem for the Monte Carlo check.
    figure_reference : dict of str to tuple of float
        States of the other subsystems in the global-bound panel of the figures.
    figure_slice : dict of str to dict of int to float
        Fixed coordinates (by state index) of a subsystem's panels beyond the two plotted.
    compare_couplings : bool, default False
        Also run every subsystem with the other coupling (joint or transitive).
    state_names : dict of str to list of str
        State names per subsystem, for the figures' axes.
    """

    name: str
    description: str
    build_network: Callable
    sets: tuple[str, ...]
    designs: dict
    horizon: int
    x0: list = field(default_factory=list)
    mc_runs: int = 2000
    true_theta: dict = field(default_factory=dict)
    figure_reference: dict = field(default_factory=dict)
    figure_slice: dict = field(default_factory=dict)
    compare_couplings: bool = False
    state_names: dict = field(default_factory=dict)
