"""The robust Bellman step as one compiled pass over the cells (DESIGN §4.1, §6).

``V⁺(x̂) = clip(max_û min_v̂ (E[W | x̂, û, v̂] − δ(x̂, û, v̂)), 0, 1)`` reads, per cell and
input, one entry of the correlation ``W ⋆ κ`` through the gather index. In numpy this is
a gather into a (cells × inputs) array, a subtraction, a reshaped min, an argmax and a
clip, each a full pass over cells × inputs; here it is one pass that stores nothing of
that size. The arithmetic is the same operation by operation (one subtraction, then
comparisons), so the values and the first-maximum choice are identical.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["robust_step", "successor_worst"]


@numba.njit(parallel=True, cache=True)
def _step(corr, gather, delta, adversarial, value, choice):  # pragma: no cover - compiled
    n_cells, n_inputs = gather.shape
    n_choices = n_inputs // adversarial
    for i in numba.prange(n_cells):
        best = -np.inf
        arg = 0
        for c in range(n_choices):
            worst = np.inf
            for a in range(adversarial):
                j = c * adversarial + a
                v = corr[gather[i, j]] - delta[i, j]
                if v < worst:
                    worst = v
            if worst > best:
                best = worst
                arg = c
        value[i] = min(max(best, 0.0), 1.0)
        choice[i] = arg


def robust_step(corr: np.ndarray, gather: np.ndarray, delta, adversarial: int,
                choice: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One robust Bellman step from the correlation output.

    Parameters
    ----------
    corr : ndarray of shape (M,)
        ``W ⋆ κ`` flattened, with the trailing 0 the gather index points to for means
        beyond the kernel's reach (:meth:`TransitionOperator.correlate`).
    gather : ndarray of int of shape (N, U)
        The operator's gather index.
    delta : float or array_like broadcastable to (N, U)
        δ of each (cell, input).
    adversarial : int
        Adversary levels per controller choice (inputs ordered controller-major).
    choice : ndarray of int of shape (N,), optional
        Where to write the choices (e.g. a row of the stored policy, in its small
        integer type); a new int64 array if omitted.

    Returns
    -------
    value : ndarray of shape (N,)
        The clipped robust value.
    choice : ndarray of int of shape (N,)
        The controller choice attaining it (the first maximum, unclipped).
    """
    N = gather.shape[0]
    d = np.broadcast_to(np.asarray(delta, dtype=np.float64), gather.shape)
    value = np.empty(N)
    if choice is None:
        choice = np.empty(N, dtype=np.int64)
    _step(corr, gather, d, int(adversarial), value, choice)
    return value, choice


@numba.njit(parallel=True, cache=True)
def _worst(rows, row_of, fill, group, table, out):  # pragma: no cover - compiled
    for i in numba.prange(out.shape[0]):
        w = np.inf
        for j in range(table.shape[1]):
            q = table[group[i], j]
            if q < 0:
                break
            r = row_of[q]
            v = fill[q] if r < 0 else np.float64(rows[r, i])
            if v < w:
                w = v
        out[i] = w


def successor_worst(values: np.ndarray, group: np.ndarray, table: np.ndarray, row_of: np.ndarray | None = None,
                    fill: np.ndarray | None = None) -> np.ndarray:
    """``W(x̂) = min_{q' ∈ table[group[x̂]]} V(q', x̂)``: the worst DFA successor of each cell.

    Parameters
    ----------
    values : ndarray of shape (n_rows, N)
        ``V`` of the stored DFA states (float64 or float32); with ``row_of`` omitted,
        one row per DFA state.
    group : ndarray of int of shape (N,)
        Each cell's successor set (a row of ``table``).
    table : ndarray of int64 of shape (n_groups, max_successors)
        The DFA successor states of each group, padded with -1.
    row_of : ndarray of int64 of shape (n_dfa_states,), optional
        Row of ``values`` holding each DFA state, -1 for a state whose value is the
        constant ``fill[q]`` (a :class:`~subsim.synthesis.staged.StagedArray` stage read
        in place, without building the full stage).
    fill : ndarray of float64 of shape (n_dfa_states,), optional

    Returns
    -------
    ndarray of float64 of shape (N,)
    """
    if row_of is None:
        row_of = np.arange(values.shape[0], dtype=np.int64)
        fill = np.zeros(values.shape[0])
    out = np.empty(values.shape[1])
    _worst(values, row_of, np.asarray(fill, dtype=np.float64), group, table, out)
    return out
