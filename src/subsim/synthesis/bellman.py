"""The robust Bellman step as one compiled pass over the cells (docs/method.md §4.1, §6).

``V⁺(x̂) = clip(max_û min_v̂ (E[W | x̂, û, v̂] − δ(x̂, û, v̂)), 0, 1)`` reads, per cell and
input, one entry of the correlation ``W ⋆ κ`` through the gather index. In numpy this is
a gather into a (cells × inputs) array, a subtraction, a reshaped min, an argmax and a
clip, each a full pass over cells × inputs; here it is one pass that stores nothing of
that size. The arithmetic is the same operation by operation (one subtraction, then
comparisons), so the values and the first-maximum choice are identical.

A NaN (or +inf) score is an error, not a value: the comparisons skip a NaN, so a cell
whose every score is NaN would keep the worst case at +inf and be clipped to 1, and a NaN
among the adversarial levels would drop that level from the min. Both are optimistic,
hence unsound. The compiled loops keep a running sum of each cell's scores, which is NaN
or +inf when a score is (one add per score), flag the cell when it is and count the
flagged cells; only when the count is nonzero is the first one located, in numpy, to name
it. A −inf score (δ = inf) is pessimistic and passes.
"""

from __future__ import annotations

import numba
import numpy as np

from ..errors import ModelError
from ..threads import parallel_threads

__all__ = ["robust_step", "successor_worst"]


@numba.njit(parallel=True, cache=True)
def _step(corr, gather, delta, adversarial, value, choice):  # pragma: no cover - compiled
    n_cells, n_inputs = gather.shape
    n_choices = n_inputs // adversarial
    n_bad = 0
    low = value.dtype.type(-np.inf)
    for i in numba.prange(n_cells):
        best = -np.inf
        arg = 0
        # the sum of the scores is NaN or +inf when one of them is (NaN and +inf propagate,
        # +inf with -inf gives NaN): one add per score, where a second comparison next to
        # ``v < worst`` made the loop up to 3x slower (the min stops being a select)
        total = 0.0
        if adversarial == 1:  # no adversary: one score per choice, a loop the compiler keeps tight
            for c in range(n_choices):
                v = corr[gather[i, c]] - delta[i, c]
                total += v
                if v > best:
                    best = v
                    arg = c
        else:
            for c in range(n_choices):
                worst = np.inf
                for a in range(adversarial):
                    j = c * adversarial + a
                    v = corr[gather[i, j]] - delta[i, j]
                    total += v
                    if v < worst:
                        worst = v
                if worst > best:
                    best = worst
                    arg = c
        if total < np.inf:
            v = min(max(best, 0.0), 1.0)
            # stored in the output's type rounded down (float32 storage: docs/soundness.md)
            r = value.dtype.type(v)
            if r > v:
                r = np.nextafter(r, low)
            value[i] = r
        else:
            value[i] = np.nan  # the mark robust_step looks for; it raises before returning
            n_bad += 1
        choice[i] = arg
    return n_bad


def robust_step(corr: np.ndarray, gather: np.ndarray, delta, adversarial: int,
                choice: np.ndarray | None = None, out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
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
    out : ndarray of float32 or float64 of shape (N,), optional
        Where to write the values (e.g. a row of the stored value function); a float32
        ``out`` receives each value rounded down, as
        :func:`~subsim.synthesis.staged.round_down` would store it. A new float64 array
        if omitted.

    Returns
    -------
    value : ndarray of shape (N,)
        The clipped robust value (``out`` if given).
    choice : ndarray of int of shape (N,)
        The controller choice attaining it (the first maximum, unclipped).

    Raises
    ------
    ModelError
        If some score ``corr[gather[i, j]] − delta[i, j]`` is NaN or +inf (a NaN or +inf
        expectation, or a NaN or −inf δ): the min and max would skip it or clip it to 1,
        which is optimistic. The message names the first such cell and input and which
        term was at fault; ``argument`` is ``"corr"`` or ``"delta"``. ``choice`` may have
        been partly written.
    """
    N = gather.shape[0]
    d = np.broadcast_to(np.asarray(delta, dtype=np.float64), gather.shape)
    value = np.empty(N) if out is None else out
    if choice is None:
        choice = np.empty(N, dtype=np.int64)
    with parallel_threads(gather.size):
        bad = _step(corr, gather, d, int(adversarial), value, choice)
    if bad:
        _raise_bad_score(corr, gather, d, int(adversarial), value)
    return value, choice


def _raise_bad_score(corr, gather, delta, adversarial: int, value) -> None:
    """Name the first (cell, input) whose score is NaN or +inf (the kernel marked its cell with NaN)."""
    i = int(np.flatnonzero(np.isnan(value))[0])
    expectation = corr[gather[i]]
    scores = expectation - delta[i]
    bad = np.flatnonzero(~(scores < np.inf))
    if not bad.size:  # every score finite, their sum not: magnitudes near the float limit
        raise ModelError(f"the scores E[W] - delta of cell {i} are far outside [-1, 1] (largest "
                         f"{float(np.max(np.abs(scores)))}); corr and delta must lie in [0, 1]", argument="corr")
    j = int(bad[0])
    e, dl = float(expectation[j]), float(delta[i, j])
    where = f"cell {i}, input {j}" + (f" (controller choice {j // adversarial}, adversarial level "
                                      f"{j % adversarial})" if adversarial > 1 else "")
    if not np.isfinite(e):
        raise ModelError(f"the expectation E[W] of {where} is {e} (corr[{int(gather[i, j])}]); the robust step "
                         "would skip a NaN or clip it to 1, which is unsound (NaN or inf in the value "
                         "function or the transition kernel?)", argument="corr")
    raise ModelError(f"delta of {where} is {dl}; the robust step would skip a NaN score or clip it to 1, "
                     "which is unsound", argument="delta")


@numba.njit(parallel=True, cache=True)
def _worst(rows, row_of, fill, group, table, out):  # pragma: no cover - compiled
    n_bad = 0
    for i in numba.prange(out.shape[0]):
        w = np.inf
        total = 0.0  # NaN or +inf when a value is, as in _step
        for j in range(table.shape[1]):
            q = table[group[i], j]
            if q < 0:
                break
            r = row_of[q]
            v = fill[q] if r < 0 else np.float64(rows[r, i])
            total += v
            if v < w:
                w = v
        if total < np.inf:
            out[i] = w
        else:
            out[i] = np.nan
            n_bad += 1
    return n_bad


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

    Raises
    ------
    ModelError
        If a successor's value is NaN or +inf (the min would skip it: optimistic); the
        message names the first such cell and DFA state (``argument="values"``).
    """
    if row_of is None:
        row_of = np.arange(values.shape[0], dtype=np.int64)
        fill = np.zeros(values.shape[0])
    fill = np.asarray(fill, dtype=np.float64)
    out = np.empty(values.shape[1])
    with parallel_threads(out.shape[0] * table.shape[1]):
        bad = _worst(values, row_of, fill, group, table, out)
    if bad:
        i = int(np.flatnonzero(np.isnan(out))[0])
        for q in table[group[i]]:
            if q < 0:
                break
            v = float(fill[q]) if row_of[q] < 0 else float(values[row_of[q], i])
            if not v < np.inf:
                raise ModelError(f"the value of DFA state {int(q)} at cell {i} is {v}; the worst-successor min "
                                 "would skip it, which is unsound", argument="values")
        raise ModelError(f"the successor values of cell {i} are far outside [0, 1]", argument="values")
    return out
