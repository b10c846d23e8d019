"""What a problem is: a system, a specification and the settings it is solved with (monolithic or network)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..abstraction.sizing import Budget
from ..coupling.levels import mean_levels, parameter_levels
from ..errors import ModelError
from ..models.parameters import ParameterBox
from ..models.system import System
from ..models.uncertain import UncertainSystem
from ..network.network import Network

__all__ = ["Problem", "NetworkProblem", "RELATIONS"]

#: The relation kinds a monolithic problem may ask for.
RELATIONS = ("stationary", "growing", "auto")


@dataclass(frozen=True)
class Problem:
    """A monolithic problem: a system, a specification and the settings it is solved with.

    What :func:`~subsim.load_problem` returns for a problem file, and what every built-in
    case is (``subsim.cases.CASES``).

    Attributes
    ----------
    name : str
        Name used on the command line.
    description : str
        One line for ``subsim list``.
    system : System or UncertainSystem
        The model: a :class:`~subsim.System`, or an
        :class:`~subsim.models.uncertain.UncertainSystem` with the parameter set Θ.
    spec : str
        scLTL formula over the system's region names.
    grid : tuple of int or "auto"
        Default cells per axis; "auto" lets :func:`~subsim.abstraction.sizing.choose_grid`
        pick the finest grid that fits ``budget``.
    input_levels : tuple of int
        Input levels per axis.
    epsilon : float, tuple of float or "auto"
        Output precision ε of the relation, or one per output (docs/method.md §5.6: the
        labels shrink each axis by its own); "auto" lets
        :func:`~subsim.synthesis.design.choose_design` pick one ε.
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
    relation : {"stationary", "growing", "auto"}, default "stationary"
        One relation for every step, box relations growing over the horizon
        (docs/method.md §5.5 and §5.7), or "auto": both where both apply, the one with the
        better mean bound at ``x0`` kept.
    budget : Budget, optional
        What the abstractions and syntheses of a run may cost (estimated), for the grid
        "auto" chooses and for the constructions "auto" tries (default
        :class:`~subsim.abstraction.sizing.Budget`).
    true_system : System, optional
        The system the Monte Carlo check simulates as the truth, when it is not the model
        at ``true_theta`` (a problem learned from data names the file of the
        system that produced its data).
    theta_source : dict, optional
        Where Θ came from when it was learned from data (a problem file's ``[data]``):
        the CSV, the number of transitions and the confidence; copied to the summary.
    parameter_levels : dict of str to int, "auto" or None, default "auto"
        Parts per uncertain dynamics parameter that a growing relation's abstraction is robust
        over (docs/method.md §5.9); "auto": :func:`~subsim.coupling.levels.auto_parameter_levels`;
        None: the deviations are carried in the boxes.
    mean_levels : int or tuple of int, optional
        Levels per state axis of the uncertain noise means, for a growing relation (§5.9).
    """

    name: str
    description: str
    system: System | UncertainSystem
    spec: str
    grid: tuple[int, ...] | str
    input_levels: tuple[int, ...]
    epsilon: float | tuple | str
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
    true_system: System | None = None
    theta_source: dict = field(default_factory=dict)
    budget: Budget | None = None
    parameter_levels: dict | str | None = "auto"
    mean_levels: int | tuple | None = None

    def __post_init__(self):
        if not isinstance(self.system, (System, UncertainSystem)):
            raise ModelError(f"system must be a System or an UncertainSystem, got {type(self.system).__name__}",
                             argument="system")
        nominal = self.system.nominal
        for arg, value, size, what in (("grid", self.grid, nominal.n_states, "cell count per state axis"),
                                       ("input_levels", self.input_levels, nominal.n_inputs, "level count per input")):
            if arg == "grid" and value == "auto":
                continue
            if isinstance(value, str) or len(value) != size or any(int(v) < 1 for v in value):
                raise ModelError(f"{arg} needs one positive {what} ({size}), got {list(value)}", argument=arg)
        if isinstance(self.system, UncertainSystem) and not self.parameter_sets:
            raise ModelError("an uncertain system needs at least one parameter set to synthesise for",
                             argument="parameter_sets")
        _check_set_names(self.parameter_sets, "parameter_sets")
        if self.relation not in RELATIONS:
            raise ModelError(f"relation must be one of {RELATIONS}, got {self.relation!r}", argument="relation")
        if self.budget is not None and not isinstance(self.budget, Budget):
            raise ModelError(f"budget must be a Budget, got {type(self.budget).__name__}", argument="budget")
        if self.true_system is not None and not isinstance(self.true_system, System):
            raise ModelError(f"true_system must be a System, got {type(self.true_system).__name__}",
                             argument="true_system")
        _check_horizon(self.horizon)
        _check_levels(self.system, self.relation, self.parameter_levels, self.mean_levels)


@dataclass(frozen=True)
class NetworkProblem:
    """A network problem: subsystems, wires, local designs and validation settings.

    Attributes
    ----------
    name, description : str
    networks : dict of str to Network
        The network for each uncertainty set, by set name (``"known"`` without Θ); the
        sets are synthesised in this order.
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
    networks: dict
    designs: dict
    horizon: int
    x0: list = field(default_factory=list)
    mc_runs: int = 2000
    true_theta: dict = field(default_factory=dict)
    figure_reference: dict = field(default_factory=dict)
    figure_slice: dict = field(default_factory=dict)
    compare_couplings: bool = False
    state_names: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.networks, dict) or not self.networks:
            raise ModelError("networks must be a non-empty dict {set name: Network}", argument="networks")
        bad = [k for k, net in self.networks.items() if not isinstance(net, Network)]
        if bad:
            raise ModelError(f"networks[{bad[0]!r}] is not a Network", argument="networks")
        _check_set_names(self.networks, "networks")
        names = list(next(iter(self.networks.values())).subsystems)
        if set(self.designs) != set(names):
            raise ModelError(f"designs must give one LocalDesign per subsystem {names}, got {list(self.designs)}",
                             argument="designs")
        _check_horizon(self.horizon)

    @property
    def sets(self) -> tuple[str, ...]:
        """The uncertainty sets' names, in the order they are synthesised."""
        return tuple(self.networks)


def _check_set_names(sets, argument: str) -> None:
    # "SET/COUPLING" names a comparison run: a set name must not look like one
    bad = [k for k in sets if not isinstance(k, str) or "/" in k or not k]
    if bad:
        raise ModelError(f"set names must be non-empty strings without '/', got {bad[0]!r}", argument=argument)


def _check_horizon(horizon) -> None:
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ModelError(f"horizon must be a positive integer, got {horizon!r}", argument="horizon")


def _check_levels(system, relation: str, parameters, means) -> None:
    """Refuse levels of Θ that do not apply to ``system`` or its relation (named, before any long step)."""
    explicit = parameters is not None and parameters != "auto"
    if relation == "stationary" and (explicit or means is not None):
        raise ModelError("levels of Θ (parameter_levels, mean_levels) are for growing relations, and this "
                         "problem's relation is 'stationary' (docs/method.md §5.9)", argument="relation")
    if explicit:
        parameter_levels(system, parameters)
    if means is not None:
        mean_levels(system, means)
