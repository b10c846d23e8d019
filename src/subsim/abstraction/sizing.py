"""Choosing a grid: the finest one whose abstractions and syntheses fit a memory and time budget.

A grid is fine enough when its cells are small against the two lengths the guarantee
depends on (docs/method.md §4.2): the narrowest labelled region, which the relation
shrinks by the gridding error, and the noise, whose kernel the grid must resolve. The
finest grid :func:`choose_grid` considers has :data:`CELLS_PER_SCALE` cells across that
length on every axis; where the budget does not allow it, every axis is coarsened by the
same factor, so the shape of the grid stays the shape of the problem.
"""

from __future__ import annotations

import time

from dataclasses import dataclass

import numpy as np

from ..errors import GridTooLargeError, ModelError
from ..models.system import System
from .memory import available_memory, correlation_points, estimate_memory

__all__ = ["Budget", "GridChoice", "resolution_scale", "synthesis_seconds", "coupling_seconds", "run_seconds",
           "choose_grid", "pair_seconds",
           "SECONDS_PER_SCORE", "SECONDS_PER_FFT_POINT", "SECONDS_PER_CELL_UPDATE", "CACHE_CELLS", "SECONDS_PER_PAIR", "SECONDS_PER_COUPLING_CELL", "SECONDS_PER_REGION",
           "CELLS_PER_SCALE",
           "MIN_CELLS_PER_SCALE"]

#: Seconds per (cell, input, step, varying DFA state) of the synthesis's Bellman step on the 2-core
#: CI machine, and per point of the correlation's FFT per (step, varying DFA state, sub-cell offset):
#: a fit to one synthesis each of package-delivery-lti (400²), integrator-chain-3d, room-temperature-3d,
#: autonomous-vehicle, bas-4d-variance (4-D) and van-der-pol (1500²), every one within 0.72–1.17 of
#: its measured time (docs/benchmarks.md). The FFT term is what a 3-D or 4-D grid pays for its kernel's
#: padding, which a per-cell rate alone misses.
SECONDS_PER_SCORE = 3.2e-9
SECONDS_PER_FFT_POINT = 1.9e-8
#: Each more dynamics level's score per (cell, input) (docs/method.md §5.9); measured on the cold
#: pendulum's 1.1 M cells × 5 inputs over 20 steps: synthesis 1.24 s with one level, 1.82 s with 6
#: and 1.74 s with 12 (its abstraction 1.1, 3.6 and 6.3 s: the means, per level).
SECONDS_PER_LEVEL_SCORE = 0.3e-9
#: Seconds per (cell, step, varying DFA state) that the Bellman step pays whatever the inputs (the
#: worst successor, storing the value and the choice, a growing relation's labels of the step):
#: measured 16–34 ns per cell for 3 inputs on 64 k to 6.4 M cells (benchmarks/user/, 2026-12-23),
#: where the per-score rate alone gave 10 ns.
SECONDS_PER_CELL_UPDATE = 1.5e-8
#: Cells beyond which a step's memory traffic no longer fits the caches: the per-cell and per-point
#: rates grow by half for each doubling past it (the user files on 4.7–8.6 M cells took 1.3–2.7 times
#: the flat rates).
CACHE_CELLS = 2**21
#: Seconds per (cell, input) of the abstraction on the same machine.
SECONDS_PER_PAIR = 5e-8
#: Seconds per cell of one stationary relation whose δ varies per cell (an uncertain or
#: nonlinear model: parametric and remainder terms per cell; pendulum.toml at 200x200 takes
#: 2 s per relation, the patrol robot and package delivery less).
SECONDS_PER_COUPLING_CELL = 5e-5
#: Seconds per coupling region of one piecewise-linear gridding coupling (a nonlinear model's
#: region LMI and its re-check; van-der-pol.toml's 40x40 regions).
SECONDS_PER_REGION = 0.1
#: Seconds per simulated step of one Monte Carlo run on one core (the controller's search of the related
#: cells and the model's step; package delivery's main job: 18.1 M steps in 36 s on the 2 cores).
SECONDS_PER_RUN_STEP = 4.0e-6
#: Resident memory of a ``subsim run`` before its first grid (the interpreter, numpy, scipy, cvxpy,
#: sympy, numba and matplotlib imported: 266 MiB measured on the CI machine).
RUN_BASE_MIB = 270.0
#: Seconds of a ``subsim run`` that no grid accounts for: the first LMI solve, forking the Monte
#: Carlo workers, the figures (bas-7d.toml and bas-4d-reduced.toml: 2.7 and 3.7 s in all, 1 s of it
#: abstraction and synthesis).
RUN_BASE_SECONDS = 2.0
#: The same for a network run, which has no design search to set up (cyclic-pair: 0.8–1.2 s in all).
RUN_BASE_SECONDS_NETWORK = 1.0
#: Cells across the resolution scale of an axis on the finest grid chosen (the tuned shipped
#: files have 25 to 90 across their narrowest region).
CELLS_PER_SCALE = 80
#: Below this many cells across the scale a grid is reported as too coarse for a useful bound.
MIN_CELLS_PER_SCALE = 8
#: The default time budget, in seconds, for the abstractions and syntheses of a whole run.
DEFAULT_SECONDS = 120.0


@dataclass(frozen=True)
class Budget:
    """What the abstractions and syntheses of a run may cost.

    Parameters
    ----------
    seconds : float, default :data:`DEFAULT_SECONDS`
        Estimated seconds for all syntheses of the run (design search included).
    memory : int, optional
        Bytes one abstraction and synthesis may hold at its peak (default half the memory
        available when the budget is made).
    """

    seconds: float = DEFAULT_SECONDS
    memory: int | None = None

    def __post_init__(self):
        if not np.isfinite(self.seconds) or self.seconds <= 0:
            raise ModelError(f"the time budget must be a positive number of seconds, got {self.seconds!r}",
                             argument="budget_seconds")
        if self.memory is None:
            object.__setattr__(self, "memory", int(0.5 * available_memory()))
        elif isinstance(self.memory, bool) or int(self.memory) <= 0:
            raise ModelError(f"the memory budget must be a positive number of bytes, got {self.memory!r}",
                             argument="budget_mib")


@dataclass(frozen=True)
class GridChoice:
    """The grid :func:`choose_grid` chose, and why.

    Attributes
    ----------
    counts : tuple of int
        Cells per axis.
    scale : ndarray of shape (n,)
        The resolution scale per axis (:func:`resolution_scale`).
    cells_per_scale : float
        Cells across the scale on the coarsest axis of the chosen grid.
    memory : int
        Estimated peak bytes of the abstractions and syntheses alive at once.
    seconds : float
        Estimated seconds of all ``syntheses`` and stationary relations.
    syntheses : int
        The syntheses the run is expected to perform (design search included).
    budget : Budget
    limited_by : {"resolution", "memory", "time"}
        What stopped the grid from being finer.
    """

    counts: tuple[int, ...]
    scale: np.ndarray
    cells_per_scale: float
    memory: int
    seconds: float
    syntheses: int
    budget: Budget
    limited_by: str

    @property
    def too_coarse(self) -> bool:
        """Whether fewer than :data:`MIN_CELLS_PER_SCALE` cells lie across the scale of an axis."""
        return self.cells_per_scale < MIN_CELLS_PER_SCALE

    def describe(self) -> str:
        """One line for the log: the grid, what limited it and its estimated cost."""
        text = (f"grid {list(self.counts)} chosen ({self.cells_per_scale:.1f} cells across the resolution scale "
                f"{np.round(self.scale, 4).tolist()}; limited by {self.limited_by}; sized for at most "
                f"{self.syntheses} syntheses: {self.memory / 2**20:.0f} MiB and {self.seconds:.0f} s)")
        if self.too_coarse:
            text += (f"; WARNING: fewer than {MIN_CELLS_PER_SCALE} cells across the scale, the bound may be "
                     "poor: if it is, raise the budget or narrow the state space")
        return text

    def to_dict(self) -> dict:
        return {"counts": list(self.counts), "scale": self.scale.tolist(), "cells_per_scale": self.cells_per_scale,
                "memory_mb": self.memory / 2**20, "seconds": self.seconds, "syntheses": self.syntheses,
                "budget_seconds": self.budget.seconds, "budget_mb": self.budget.memory / 2**20,
                "limited_by": self.limited_by, "too_coarse": self.too_coarse}


def resolution_scale(system: System) -> np.ndarray:
    """Per axis, the length a grid must resolve: the narrowest region or four noise deviations.

    Parameters
    ----------
    system : System
        The nominal model.

    Returns
    -------
    ndarray of shape (n,)
        The smaller of the narrowest labelled box (:meth:`~subsim.models.system.System.narrowest_region_widths`)
        and four times the smallest per-component standard deviation of the noise.
    """
    return np.minimum(system.narrowest_region_widths(), 4.0 * system.noise.stds.min(axis=0))


def synthesis_seconds(n_cells: int, n_inputs: int, horizon: int, varying_dfa_states: float,
                      fft_points: int | None = None, pair_seconds: float = SECONDS_PER_PAIR, levels: int = 1) -> float:
    """Estimated seconds of one abstraction and synthesis on the CI machine.

    Per update (step and live varying DFA state): :data:`SECONDS_PER_SCORE` per (cell, input),
    :data:`SECONDS_PER_CELL_UPDATE` per cell and :data:`SECONDS_PER_FFT_POINT` per FFT point,
    the last two growing by half per doubling of the cells past :data:`CACHE_CELLS`.

    Parameters
    ----------
    n_cells, n_inputs : int
        Cells of the grid and abstract inputs.
    horizon : int
        Steps of the synthesis.
    varying_dfa_states : float
        DFA states whose values change over the steps (neither accepting nor rejecting),
        per step: those live at each time (:meth:`~subsim.spec.dfa.DFA.varying_per_step`).
    fft_points : int, optional
        Points of one correlation's FFTs, every sub-cell offset's
        (:func:`~subsim.abstraction.memory.correlation_points`); ``n_cells`` if omitted.
    pair_seconds : float, default SECONDS_PER_PAIR
        Seconds of abstraction per (cell, input) (:func:`pair_seconds`).
    levels : int, default 1
        Dynamics levels of Θ (docs/method.md §5.9): every (cell, input)'s mean is computed once
        per level, and each more level's scores cost :data:`SECONDS_PER_LEVEL_SCORE` (they sit
        next to the first's in the correlation, so they mostly hit the cache).
    """
    points = n_cells if fft_points is None else int(fft_points)
    updates = horizon * max(varying_dfa_states, 1.0)
    slower = 1.0 + 0.5 * max(0.0, float(np.log2(max(n_cells, 1) / CACHE_CELLS)))
    scores = SECONDS_PER_SCORE + (max(int(levels), 1) - 1) * SECONDS_PER_LEVEL_SCORE
    per_update = n_cells * n_inputs * scores + slower * (n_cells * SECONDS_PER_CELL_UPDATE
                                                         + points * SECONDS_PER_FFT_POINT)
    return _means_seconds(n_cells, n_inputs, pair_seconds, levels) + updates * per_update


def _means_seconds(n_cells: int, n_inputs: int, pair_seconds: float, levels: int = 1) -> float:
    """Seconds of an abstraction's successor means: every (cell, input), once per dynamics level.

    Parameters
    ----------
    n_cells, n_inputs : int
    pair_seconds : float
        Seconds per (cell, input) (:func:`pair_seconds`).
    levels : int, default 1
    """
    return n_cells * n_inputs * max(int(levels), 1) * pair_seconds


def pair_seconds(system: System, samples: int = 4096) -> float:
    """Seconds of abstraction per (cell, input) for this model: :data:`SECONDS_PER_PAIR`, plus, where the
    dynamics are not affine, their own cost per evaluation, timed on ``samples`` random pairs of X × U.

    An affine model's means are one matrix product per chunk; a symbolic one's are evaluated pair by pair,
    and their cost varies tenfold (a unicycle's ``tan``/``atan`` against a polynomial).

    Parameters
    ----------
    system : System
        The nominal model.
    samples : int, default 4096
        Pairs timed (best of two; a few milliseconds).
    """
    if system.affine_form() is not None:
        return SECONDS_PER_PAIR
    rng = np.random.default_rng(0)
    X, U = system.state_space, system.input_space
    x = X.lower + rng.random((samples, X.dim)) * X.widths
    u = U.lower + rng.random((samples, U.dim)) * U.widths
    best = np.inf
    for _ in range(2):
        start = time.perf_counter()
        system.mean(x, u)
        best = min(best, time.perf_counter() - start)
    return SECONDS_PER_PAIR + best / samples


def coupling_seconds(n_cells: int, builds: int, regions: int = 0) -> float:
    """Estimated seconds of ``builds`` stationary relations whose δ varies per cell.

    Parameters
    ----------
    n_cells : int
    builds : int
        Relations built (each ε candidate of a design search is one; a known linear model's
        relation is a closed form and counts as none).
    regions : int, default 0
        Coupling regions of a nonlinear model's piecewise-linear coupling (one LMI each).
    """
    return builds * (n_cells * SECONDS_PER_COUPLING_CELL + regions * SECONDS_PER_REGION)


def run_seconds(n_cells: int, n_inputs: int, horizon: int, varying_dfa_states: float, *, syntheses: int,
                coupling_builds: int, regions: int = 0, fft_points: int | None = None,
                pair_seconds: float = SECONDS_PER_PAIR, abstractions: int | None = None, levels: int = 1) -> float:
    """Estimated seconds of a run's syntheses and stationary relations on one grid.

    Parameters
    ----------
    n_cells, n_inputs, horizon, varying_dfa_states, fft_points, pair_seconds, levels
        As for :func:`synthesis_seconds`.
    syntheses, coupling_builds, regions, abstractions : int
        As for :func:`choose_grid`.
    """
    one = synthesis_seconds(n_cells, n_inputs, horizon, varying_dfa_states, fft_points, pair_seconds, levels)
    build = _means_seconds(n_cells, n_inputs, pair_seconds, levels)  # once per abstraction
    built = syntheses if abstractions is None else min(int(abstractions), syntheses)
    return syntheses * one - (syntheses - built) * build + coupling_seconds(n_cells, coupling_builds, regions)


def run_peak_mib(abstraction_bytes: int, copies: int = 1) -> float:
    """Estimated peak resident memory of a whole run, in MiB.

    Parameters
    ----------
    abstraction_bytes : int
        :func:`~subsim.abstraction.estimate_memory` of one abstraction and synthesis.
    copies : int, default 1
        How many are alive at once (2 where ``relation = "auto"`` compares two kinds).
    """
    return RUN_BASE_MIB + max(1, int(copies)) * abstraction_bytes / 2**20


def monte_carlo_seconds(run_steps: int, cores: int) -> float:
    """Estimated seconds of Monte Carlo checks that simulate ``run_steps`` steps in all, on ``cores`` cores.

    Parameters
    ----------
    run_steps : int
        Runs times steps per run, over every initial state, system and controller checked.
    cores : int
        The cores the checks spread over (docs/architecture.md, "Threads and processes").
    """
    return run_steps * SECONDS_PER_RUN_STEP / max(1, int(cores))


def choose_grid(system: System, n_inputs: int, *, horizon: int, n_dfa_states: int, varying_dfa_states: float,
                subcells: int = 1, syntheses: int = 1, coupling_builds: int = 0, regions: int = 0,
                copies: int = 1, budget: Budget | None = None, abstractions: int | None = None,
                levels: int = 1) -> GridChoice:
    """The finest grid, in the problem's proportions, whose estimated cost fits the budget.

    Parameters
    ----------
    system : System
        The nominal model.
    n_inputs : int
        Abstract inputs (the product of the input levels).
    horizon : int
        Steps of the synthesis.
    n_dfa_states : int
        DFA states.
    varying_dfa_states : float
        Those whose values change, live per step (:meth:`~subsim.spec.dfa.DFA.varying_per_step`).
    subcells : int, default 1
    syntheses : int, default 1
        How many syntheses the run performs on this grid (each share and candidate of a
        design search is one); the time budget is shared among them.
    coupling_builds : int, default 0
        How many stationary relations with a per-cell δ the run builds (:func:`coupling_seconds`).
    regions : int, default 0
        Coupling regions of each of those relations (a nonlinear model's).
    copies : int, default 1
        Abstractions alive at once (two when ``relation="auto"`` designs both kinds).
    budget : Budget, optional
    abstractions : int, optional
        How many abstractions those syntheses are made on (default one each): a growing
        search builds one per feedback share and synthesises every candidate gain on it.
    levels : int, default 1
        Dynamics levels of Θ a growing relation's abstraction gathers every input over
        (docs/method.md §5.9): its gather index and means are that many times larger.

    Returns
    -------
    GridChoice

    Raises
    ------
    GridTooLargeError
        If even a grid of two cells per axis exceeds the memory budget.

    Notes
    -----
    docs/method.md §4.2. Cells per axis are ``ceil(λ · CELLS_PER_SCALE · width / scale)`` (at least 2), with λ ≤ 1
    the largest factor, found by bisection, whose memory estimate
    (:func:`~subsim.abstraction.memory.estimate_memory`) and time estimate
    (:func:`run_seconds`) fit the budget. The choice changes only how fine the abstraction
    is, never what is proven about it.
    """
    budget = Budget() if budget is None else budget
    syntheses = max(int(syntheses), 1)
    # the region LMIs cost the same on every grid: the grid gets what they leave (at least a quarter)
    fixed = coupling_seconds(0, coupling_builds, regions)
    seconds_left = max(budget.seconds - fixed, 0.25 * budget.seconds)
    scale = resolution_scale(system)
    ratio = system.state_space.widths / scale
    per_pair = pair_seconds(system)

    def counts_at(lam: float) -> tuple[int, ...]:
        return tuple(int(c) for c in np.maximum(np.ceil(lam * CELLS_PER_SCALE * ratio), 2))

    def cost(counts) -> tuple[int, float]:
        # a δ per (cell, input) (a stationary relation's; a growing one needs less), the levels' gathers
        memory = copies * estimate_memory(system, counts, n_inputs, subcells=subcells, n_dfa_states=n_dfa_states,
                                          horizon=horizon, varying_dfa_states=varying_dfa_states, n_levels=levels)
        return memory, run_seconds(int(np.prod(counts)), n_inputs, horizon, varying_dfa_states,
                                   syntheses=syntheses, coupling_builds=coupling_builds, pair_seconds=per_pair,
                                   fft_points=correlation_points(system, counts, subcells, sampled=True),
                                   abstractions=abstractions, levels=levels)

    memory, seconds = cost(counts_at(1.0))
    limited_by = "resolution"
    lam = 1.0
    if memory > budget.memory or seconds > seconds_left:
        lo, hi = 0.0, 1.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            m, s = cost(counts_at(mid))
            if m <= budget.memory and s <= seconds_left:
                lo = mid
            else:
                hi = mid
        lam = lo
        memory, seconds = cost(counts_at(lam))
        over_memory, _ = cost(counts_at(hi))
        limited_by = "memory" if over_memory > budget.memory else "time"
    counts = counts_at(lam)
    if memory > budget.memory:
        raise GridTooLargeError(f"even the coarsest grid {counts} with {n_inputs} inputs is too large for the memory "
                                "budget", required_bytes=memory, limit_bytes=budget.memory)
    across = float(np.min(np.array(counts) * scale / system.state_space.widths))
    return GridChoice(counts, scale, across, memory, seconds + fixed, syntheses, budget, limited_by)
