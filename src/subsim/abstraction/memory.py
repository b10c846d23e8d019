"""Memory before allocation: the peak of an abstraction plus its synthesis, estimated (docs/method.md §4.1).

The abstraction refuses a grid whose estimate exceeds the budget before anything is
allocated; the synthesis decides from :data:`AUTO_FLOAT32_BYTES` whether it stores its
per-stage values in float32. Both read this module, so that the estimate and the storage
policy cannot drift apart.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from itertools import product

import numpy as np
from scipy import fft

from ..errors import GridTooLargeError
from ..models.system import LinearSystem, System
from .operator import MEANS_CHUNK_BYTES, kernel_bandwidth, robust_kernels

__all__ = ["AUTO_FLOAT32_BYTES", "available_memory", "estimate_memory", "check_memory", "correlation_points"]

#: Above this many bytes of float64 per-stage values, the synthesis's ``value_storage="auto"``
#: stores them in float32.
AUTO_FLOAT32_BYTES = 128 * 2**20


def available_memory() -> int:
    """Bytes of memory currently available (MemAvailable), or 4 GiB if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 4 * 2**30


def estimate_memory(
    system: System,
    counts: Sequence[int],
    n_inputs: int,
    *,
    subcells: int = 1,
    tail_tolerance: float = 1e-9,
    n_dfa_states: int = 4,
    horizon: int | None = None,
    pair_delta: bool = True,
    sampled: bool = False,
    varying_dfa_states: float | None = None,
    mean_offsets: Sequence[np.ndarray] | None = None,
    n_levels: int = 1,
) -> int:
    """Estimated peak bytes of abstraction plus synthesis, computed without allocating.

    Counts one chunk of successor means and their snapping temporaries, the int32
    gather index, the kernel spectra, the FFT work arrays, and the synthesis arrays:
    δ per (cell, input), one stage of working rows, and the stored values and int8
    policy of the varying DFA rows per step for a finite horizon (float32 where the
    synthesis's ``value_storage="auto"`` would choose it).

    Parameters
    ----------
    system : System
        The (nominal) model to abstract.
    counts : sequence of int
        Cells per axis of the grid.
    n_inputs : int
        Number of abstract inputs (internal levels included).
    subcells : int, default 1
        Sub-cell snapping factor s.
    tail_tolerance : float, default 1e-9
        Kernel mass that may be truncated (see :func:`~subsim.abstraction.operator.kernel_bandwidth`).
    n_dfa_states : int, default 4
        Number of DFA states of the specification.
    horizon : int, optional
        Finite horizon H (None: infinite horizon, one stage of values).
    pair_delta : bool, default True
        Whether δ is stored per (cell, input) rather than in factored form.
    sampled : bool, default False
        Size the correlation's work arrays by the cells the means at a lattice of states
        occupy (:func:`correlation_points`): a closer estimate, not a bound. The refusal
        (:func:`check_memory`) uses the bound.
    varying_dfa_states : float, optional
        Mean number of varying DFA states live per stage of a finite horizon
        (:meth:`~subsim.spec.dfa.DFA.varying_per_step`); the rows stored per stage are these
        and one more. Default: every state but the accepting one.
    mean_offsets : sequence of ndarray of shape (L_k, n), optional
        The noise means' levels (:class:`~subsim.abstraction.operator.TransitionOperator`):
        one spectrum per (component, level) and two more work arrays per correlation block.
    n_levels : int, default 1
        Dynamics levels of Θ (docs/method.md §5.9): every input is gathered, and its means
        computed, once per level (the δ per (cell, input) is not repeated).
    """
    counts = np.asarray(counts, dtype=np.int64)
    n_levels = max(int(n_levels), 1)
    N = int(np.prod(counts))
    n = counts.size
    widths = system.state_space.widths / counts
    band = np.array(kernel_bandwidth(system.noise, widths, tail_tolerance, mean_offsets))
    kernels = robust_kernels(mean_offsets)
    padded = counts + 2 * band
    lo, hi, fft_shape = _correlation_shape(system, counts, widths, band, sampled)
    fft_cells = int(np.prod(fft_shape))
    combos = subcells**n
    pairs = N * n_inputs
    # one chunk of x, u and f(x, u) per gathered column with its snapping temporaries (rel, idx, sub, positions)
    chunk_pairs = min(pairs * n_levels, max(n_inputs * n_levels, MEANS_CHUNK_BYTES // (8 * n)))
    means = 9 * chunk_pairs * n * 8 + chunk_pairs * system.n_inputs * 8
    gather = pairs * n_levels * (4 if combos * int(np.prod(padded)) < 2**31 - 1 else 8)
    spectra = combos * kernels * fft_cells * 8
    block = int(np.prod(hi - lo + 1)) * 8
    fft_work = combos * block + 4 * fft_cells * 8 + (0 if kernels == 1 else 2 * block)
    # δ per (cell, input), the previous stage, W, the new row
    synthesis = pairs * 8 * bool(pair_delta) + (n_dfa_states + 4) * N * 8
    if horizon is None:
        synthesis += n_dfa_states * N * 9
    else:
        # stored stages (docs/method.md §4.1): the varying rows only (at least the accepting one is constant)
        rows = max(n_dfa_states - 1 if varying_dfa_states is None else varying_dfa_states + 1, 1)
        value_bytes = 4 if (horizon + 1) * rows * N * 8 > AUTO_FLOAT32_BYTES else 8
        synthesis += (horizon + 1) * rows * N * (value_bytes + 1)
    return int(means + gather + spectra + fft_work + synthesis)


def correlation_points(system: System, counts: Sequence[int], subcells: int = 1, tail_tolerance: float = 1e-9, *,
                       sampled: bool = False) -> int:
    """Points of one correlation's FFTs on this grid, every sub-cell offset's (method §4).

    Parameters
    ----------
    system : System
        The (nominal) model to abstract.
    counts : sequence of int
        Cells per axis of the grid.
    subcells : int, default 1
        Sub-cell snapping factor s (``s**n`` inverse transforms).
    tail_tolerance : float, default 1e-9
        Kernel mass that may be truncated.
    sampled : bool, default False
        Take the cells the means occupy from the means at a lattice of states (5 per axis)
        and the corners and centre of U: an estimate, for the time a synthesis takes. Without
        it the count is an upper bound (every cell within the kernel's reach, or a linear
        model's exact span), as the memory estimate needs.
    """
    counts = np.asarray(counts, dtype=np.int64)
    widths = system.state_space.widths / counts
    band = np.array(kernel_bandwidth(system.noise, widths, tail_tolerance))
    return int(np.prod(_correlation_shape(system, counts, widths, band, sampled)[2])) * int(subcells) ** counts.size


def _correlation_shape(system: System, counts: np.ndarray, widths: np.ndarray, band: np.ndarray, sampled: bool):
    """The cells the snapped means may occupy (lowest, highest per axis) and the FFT shape that covers them."""
    lo, hi = _sampled_cells(system, widths, band, counts) if sampled else _occupied_cells(system, counts, widths, band)
    need = np.maximum.reduce([counts, 2 * band + 1, counts - lo + band, hi + band + 1])
    return lo, hi, np.array([fft.next_fast_len(int(v), real=True) for v in need])


def _sampled_cells(system: System, widths: np.ndarray, band: np.ndarray, counts: np.ndarray):
    """The cells the means at a lattice of X (5 per axis) and the corners and centre of U occupy, a cell wider."""
    X, U = system.state_space, system.input_space
    axes = [np.linspace(a, b, 5) for a, b in zip(X.lower, X.upper)]
    states = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, X.dim)
    corners = np.array(list(product(*zip(U.lower, U.upper))) + [(U.lower + U.upper) / 2], dtype=float)
    x = np.repeat(states, len(corners), axis=0)
    u = np.tile(corners, (len(states), 1))
    with np.errstate(all="ignore"):
        means = np.asarray(system.mean(x, u, finite=False), dtype=float)
    cells = np.floor((means - X.lower) / widths)
    finite = np.all(np.isfinite(cells), axis=1)
    if not finite.any():
        return -band, counts + band - 1
    lo = np.clip(cells[finite].min(axis=0) - 1, -band, counts + band - 1).astype(np.int64)
    hi = np.clip(cells[finite].max(axis=0) + 1, lo, counts + band - 1).astype(np.int64)
    return lo, hi


def _occupied_cells(system: System, counts: np.ndarray, widths: np.ndarray, band: np.ndarray):
    """Per axis, the lowest and highest cell a snapped mean can occupy (the correlation's span, method §4).

    Any cell within the kernel's reach of the grid in general; for a linear model, the cells
    its means ``A x + B u + c`` reach over X × U (with a cell of margin), which for a
    contraction is much less.
    """
    lo, hi = -band, counts + band - 1
    if isinstance(system, LinearSystem):
        X, U = system.state_space, system.input_space
        centre = system.A @ ((X.lower + X.upper) / 2) + system.B @ ((U.lower + U.upper) / 2) + system.c
        radius = np.abs(system.A) @ (X.widths / 2) + np.abs(system.B) @ (U.widths / 2)
        reach_lo = np.floor((centre - radius - X.lower) / widths) - 1
        reach_hi = np.floor((centre + radius - X.lower) / widths) + 1
        lo = np.clip(reach_lo, lo, hi).astype(np.int64)
        hi = np.clip(reach_hi, lo, hi).astype(np.int64)
    return lo, hi


def check_memory(
    system: System,
    counts: Sequence[int],
    n_inputs: int,
    *,
    subcells: int = 1,
    tail_tolerance: float = 1e-9,
    n_dfa_states: int = 4,
    horizon: int | None = None,
    memory_limit: int | None = None,
    pair_delta: bool = True,
    varying_dfa_states: float | None = None,
    mean_offsets: Sequence[np.ndarray] | None = None,
    n_levels: int = 1,
) -> int:
    """Refuse, before anything is allocated, a grid whose estimated memory exceeds the budget.

    Returns the estimate in bytes. The default budget is 80 % of the memory available now.

    Parameters
    ----------
    system : System
        The (nominal) model to abstract.
    counts : sequence of int
        Cells per axis of the grid.
    n_inputs : int
        Number of abstract inputs (internal levels included).
    subcells : int, default 1
        Sub-cell snapping factor s.
    tail_tolerance : float, default 1e-9
        Kernel mass that may be truncated.
    n_dfa_states : int, default 4
        Number of DFA states of the specification.
    horizon : int, optional
        Finite horizon H (None: infinite horizon).
    memory_limit : int, optional
        Budget in bytes (default 80 % of the memory available now).
    pair_delta : bool, default True
        Whether δ is stored per (cell, input) rather than in factored form.
    varying_dfa_states : float, optional
        As for :func:`estimate_memory`.
    mean_offsets : sequence of ndarray, optional
    n_levels : int, default 1
        As for :func:`estimate_memory`.

    Raises
    ------
    GridTooLargeError
    """
    limit = int(0.8 * available_memory()) if memory_limit is None else int(memory_limit)
    need = estimate_memory(system, counts, n_inputs, subcells=subcells, tail_tolerance=tail_tolerance,
                           n_dfa_states=n_dfa_states, horizon=horizon, pair_delta=pair_delta,
                           varying_dfa_states=varying_dfa_states, mean_offsets=mean_offsets, n_levels=n_levels)
    if need > limit:
        raise GridTooLargeError(
            f"grid {tuple(counts)} with {n_inputs} inputs and s={subcells} is too large",
            required_bytes=need,
            limit_bytes=limit,
        )
    return need
