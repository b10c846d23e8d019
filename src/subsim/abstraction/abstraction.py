"""Finite grid abstraction of a nominal model (docs/method.md §4)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._validation import check_positive_int
from ..errors import ModelError
from ..models.system import System
from .grid import Grid, InputSet, residual_halfwidths
from .labels import RobustLabelling
from .memory import check_memory
from .operator import TransitionOperator, check_mean_offsets

__all__ = ["GridAbstraction", "abstract"]


class GridAbstraction:
    """Grid abstraction ``x̂⁺ = Π(m̃(x̂, û) + ŵ)`` of a (nominal) system.

    Build it with :func:`abstract`.

    Attributes
    ----------
    system : System
        The nominal model that was gridded.
    grid : Grid
    inputs : InputSet
    operator : TransitionOperator
    subcells : int
    level_systems : tuple of System or None
        The models at the centres of Θ's sub-boxes the operator's successor means come from
        (docs/method.md §5.9); the operator then has ``len(inputs) × len(level_systems)``
        columns, the levels innermost, which the synthesis takes at their worst.
    """

    def __init__(self, system: System, grid: Grid, inputs: InputSet, operator: TransitionOperator,
                 level_systems=None):
        self.system = system
        self.grid = grid
        self.inputs = inputs
        self.operator = operator
        self.subcells = operator.subcells
        self.level_systems = None if level_systems is None else tuple(level_systems)
        self.centers = grid.centers()
        self.outputs = system.output(self.centers)

    @property
    def n_cells(self) -> int:
        return self.grid.n_cells

    @property
    def n_inputs(self) -> int:
        return len(self.inputs)

    @property
    def n_levels(self) -> int:
        """Dynamics levels per input (1 without :attr:`level_systems`)."""
        return 1 if self.level_systems is None else len(self.level_systems)

    def residual_halfwidths(self) -> np.ndarray:
        """Half-widths ``(g/2)(1 + 1/s)`` of the projection-plus-snapping residual box (docs/method.md §4)."""
        return residual_halfwidths(self.grid.widths, self.subcells)

    def labelling(self, epsilon: float, atoms=None) -> RobustLabelling:
        """Robust labels L_ε of the cells, with letters as bitmasks over ``atoms``.

        ``atoms`` defaults to the system's region names; pass a DFA's atoms so
        that the letters index its transition table.

        Parameters
        ----------
        epsilon : float or array_like of shape (p,)
            Precision ε of the relation: the regions are shrunk or grown by it (one value per output axis
            allowed).
        atoms : sequence of str, optional
            Region names the letters are bitmasks over (default: the system's regions).
        """
        names = self.system.atoms if atoms is None else tuple(atoms)
        missing = [a for a in names if a not in self.system.regions]
        if missing:
            raise ModelError(f"atoms {missing} are not regions of the system", argument="atoms")
        regions = {a: self.system.regions[a] for a in names}
        axes = self._output_axes()
        if axes is None:
            return RobustLabelling(regions, self.outputs, epsilon)
        return RobustLabelling.on_axes(regions, axes, tuple(self.grid.counts), epsilon)

    def _output_axes(self):
        """For outputs that select state axes (C a 0/1 matrix, one 1 per row): each output's axis and its centres."""
        C = np.asarray(self.system.output_matrix, dtype=float)
        if not (np.all((C == 0) | (C == 1)) and np.all(C.sum(axis=1) == 1)):
            return None
        return [(int(d), self.grid.axis_centers(int(d))) for d in np.argmax(C, axis=1)]

    def __repr__(self) -> str:
        return (
            f"GridAbstraction({self.grid!r}, {self.n_inputs} inputs, s={self.subcells}, "
            f"bandwidth={self.operator.bandwidth})"
        )


def abstract(
    system: System,
    grid: Sequence[int],
    inputs: int | Sequence[int] | InputSet | np.ndarray,
    *,
    subcells: int = 1,
    tail_tolerance: float = 1e-9,
    memory_limit: int | None = None,
    n_dfa_states: int = 4,
    horizon: int | None = None,
    pair_delta: bool = True,
    varying_dfa_states: float | None = None,
    mean_offsets=None,
    level_systems: Sequence[System] | None = None,
) -> GridAbstraction:
    """Grid a system's state space and build the transition operator.

    Parameters
    ----------
    system : System
        The nominal model.
    grid : sequence of int
        Cells per state axis over the bounding box of the state space.
    inputs : int, sequence of int, InputSet or array_like of shape (k, m)
        Input levels per axis (endpoints included), or an explicit input set.
    subcells : int, default 1
        Sub-cell lattice points per cell per axis for snapping the mean.
    tail_tolerance : float, default 1e-9
        Kernel tail mass dropped per step (counts as failure).
    memory_limit : int, optional
        Byte budget; default 80 % of the memory available now.
    n_dfa_states : int, default 4
        DFA size used for the memory estimate.
    horizon : int, optional
        Finite horizon of the synthesis to come, for the memory estimate.
    pair_delta : bool, default True
        Whether the relation to come has a δ per (cell, input), for the memory estimate
        (False for a growing relation's scalar δ per step).
    varying_dfa_states : float, optional
        Varying DFA states live per step of the synthesis to come
        (:meth:`~subsim.spec.dfa.DFA.varying_per_step`), for the memory estimate.
    mean_offsets : sequence of ndarray of shape (L_k, n), optional
        Levels of each noise component's mean (a relation's ``mean_offsets``, docs/method.md
        §5.9): the operator is then robust over them.
    level_systems : sequence of System, optional
        The model at the centre of each sub-box of Θ (``relation.level_systems(model)``, docs/method.md
        §5.9): each input gets one successor mean per level, the worst of which the synthesis
        takes. ``system`` stays the nominal model (its noise is the operator's).

    Returns
    -------
    GridAbstraction

    Raises
    ------
    GridTooLargeError
        If the estimated memory exceeds the budget (checked before allocating).
    DynamicsError
        If the dynamics return NaN or the wrong shape.

    Notes
    -----
    docs/method.md §4. Mass that leaves the grid is lost (counts as failure).
    """
    if not isinstance(system, System):
        raise ModelError("system must be a System", argument="system")
    subcells = check_positive_int(subcells, "subcells")
    if isinstance(inputs, InputSet):
        input_set = inputs
    elif isinstance(inputs, np.ndarray) and inputs.ndim == 2:
        input_set = InputSet(inputs)
    else:
        input_set = InputSet.from_levels(system.input_space, inputs)
    if input_set.dim != system.n_inputs:
        raise ModelError(
            f"inputs have dimension {input_set.dim}, the system has {system.n_inputs}",
            argument="inputs",
        )
    if not np.all(system.input_space.contains(input_set.points)):
        raise ModelError("some abstract inputs lie outside the input space", argument="inputs")
    mean_offsets = check_mean_offsets(mean_offsets, system.noise)
    levels = _check_level_systems(level_systems, system)
    the_grid = Grid(system.state_space, grid)
    check_memory(system, the_grid.counts, len(input_set), n_levels=len(levels), subcells=subcells,
                 tail_tolerance=tail_tolerance,
                 n_dfa_states=n_dfa_states, horizon=horizon, memory_limit=memory_limit, pair_delta=pair_delta,
                 varying_dfa_states=varying_dfa_states, mean_offsets=mean_offsets)
    centers = the_grid.centers()
    level_means = [_means_of(s, centers, input_set.points) for s in levels]
    if len(level_means) == 1:
        means = level_means[0]
    else:
        def means(cells: slice) -> np.ndarray:
            # input j's levels side by side, as columns j·L + ℓ (the synthesis' adversarial order)
            per_level = np.stack([m(cells) for m in level_means], axis=2)  # (cells, U, L, n)
            return per_level.reshape(per_level.shape[0], -1, per_level.shape[-1])

    operator = TransitionOperator(
        the_grid, means, system.noise, subcells=subcells, tail_tolerance=tail_tolerance, mean_offsets=mean_offsets
    )
    return GridAbstraction(system, the_grid, input_set, operator, level_systems=None if level_systems is None else levels)


def _check_level_systems(level_systems, system: System) -> list[System]:
    """The systems whose means the operator gathers: ``level_systems`` (checked), or the nominal alone."""
    if level_systems is None:
        return [system]
    levels = list(level_systems)
    if not levels or not all(isinstance(s, System) and s.n_states == system.n_states
                             and s.n_inputs == system.n_inputs for s in levels):
        raise ModelError("level_systems must be Systems with the nominal model's states and inputs (the model at "
                         "each level's parameters)", argument="level_systems")
    return levels


def _means_of(system: System, centers: np.ndarray, points: np.ndarray):
    """The successor means of ``system`` at a slice of the cell centres for every input: a function of the slice."""
    U = points.shape[0]
    form = system.affine_form()
    if form is not None:
        A, B, c = form
        shift = points @ np.asarray(B).T + np.asarray(c)  # (U, n): B û + c for every input

        def means(cells: slice) -> np.ndarray:
            # affine f: one matrix product per chunk, the inputs' part broadcast (docs/method.md §4.1)
            return (centers[cells] @ np.asarray(A).T)[:, None, :] + shift[None, :, :]
    else:
        def means(cells: slice) -> np.ndarray:
            x = np.repeat(centers[cells], U, axis=0)
            u = np.tile(points, (x.shape[0] // U, 1))
            return system.mean(x, u).reshape(-1, U, system.n_states)
    return means
