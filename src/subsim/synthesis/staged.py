"""Per-stage arrays over (DFA state, cell) that store only the rows that vary (docs/method.md §4.1).

A finite-horizon synthesis keeps ``V_k(q, x̂)`` and the policy for every stage k, because
the refined controller needs them. The accepting and rejecting DFA states have constant
rows (1 and 0, and any input), so only the other states are stored; values may be stored
in float32, rounded down, which keeps them a sub-solution of the robust Bellman operator
(see :func:`round_down` and docs/soundness.md, "Stored values in float32").
"""

from __future__ import annotations


import numba
import numpy as np

from ..errors import ModelError
from ..threads import parallel_threads

__all__ = ["StagedArray", "npz_fields", "round_down"]


def round_down(values: np.ndarray, dtype) -> np.ndarray:
    """``values`` in ``dtype``, each entry the largest representable number not above it.

    A plain cast rounds to nearest, up as often as down; stepping the entries that came
    out above their float64 original one ulp towards −∞ makes every stored value a lower
    bound of the one computed.

    Parameters
    ----------
    values : ndarray of float64
        Values to store.
    dtype : numpy dtype
        The storage type.
    """
    values = np.ascontiguousarray(values, dtype=np.float64)
    out = np.empty(values.shape, dtype=dtype)
    with parallel_threads(values.size):
        _round_down(values.ravel(), out.ravel())
    return out


@numba.njit(parallel=True, cache=True)
def _round_down(values, out):  # pragma: no cover - compiled
    low = out.dtype.type(-np.inf)
    for i in numba.prange(values.size):
        r = out.dtype.type(values[i])
        if r > values[i]:
            r = np.nextafter(r, low)
        out[i] = r


class StagedArray:
    """``A[k, q, x̂]`` for stages k = 0..H, stored only for the DFA states that need a row at k.

    Parameters
    ----------
    n_stages, n_states, n_cells : int
        Logical shape ``(n_stages, n_states, n_cells)``.
    rows : sequence of int, or sequence of ``n_stages`` sequences of int
        DFA states whose rows are stored: the same at every stage, or one set per
        stage (a bounded operator's counter states are reached at one time each,
        docs/method.md §6.1). The others are the constant ``fill``.
    fill : sequence of float or int, length ``n_states``
        The constant of every row that is not stored (ignored for stored rows).
    dtype : numpy dtype
        Storage type of the stored rows.
    data : ndarray of shape (n_slots, n_cells), optional
        Initial storage (from a saved file), the stored rows stage after stage in
        state order; zeros if omitted.

    Notes
    -----
    ``row_of[k, q]`` is the row of ``data`` holding state q at stage k, -1 where the
    row is the constant ``fill[q]``. Indexing with one integer gives that stage as a
    full ``(n_states, n_cells)`` array (float64 for floating storage); any other index,
    and ``np.asarray``, materialise the whole logical array, which is what small
    grids and tests want.
    """

    def __init__(self, n_stages: int, n_states: int, n_cells: int, rows, fill, dtype,
                 data: np.ndarray | None = None):
        self.fill = np.asarray(fill)
        if self.fill.shape != (n_states,):
            raise ModelError(f"fill must have one entry per DFA state ({n_states}), got shape {self.fill.shape}",
                             argument="fill")
        self.shape = (int(n_stages), int(n_states), int(n_cells))
        per_stage = [rows] * self.shape[0] if all(np.ndim(r) == 0 for r in rows) else list(rows)
        if len(per_stage) != self.shape[0]:
            raise ModelError(f"rows must be one set of DFA states or one per stage ({n_stages}), got "
                             f"{len(per_stage)} sets", argument="rows")
        self.row_of = np.full((self.shape[0], n_states), -1, dtype=np.int64)
        slot = 0
        for k, stage_rows in enumerate(per_stage):
            stage_rows = sorted({int(r) for r in stage_rows})
            if stage_rows and (stage_rows[0] < 0 or stage_rows[-1] >= n_states):
                raise ModelError(f"rows must be DFA states in [0, {n_states}), got {stage_rows}", argument="rows")
            self.row_of[k, stage_rows] = np.arange(slot, slot + len(stage_rows))
            slot += len(stage_rows)
        storage = (slot, self.shape[2])
        if data is None:
            data = np.zeros(storage, dtype=dtype)
        elif data.shape != storage:
            raise ModelError(f"data must have shape {storage}, got {data.shape}", argument="data")
        self.data = data

    ndim = 3

    @property
    def dtype(self) -> np.dtype:
        """The type stages come out in (float64 for floating storage)."""
        return np.dtype(np.float64) if np.issubdtype(self.data.dtype, np.floating) else self.data.dtype

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes)

    def __len__(self) -> int:
        return self.shape[0]

    def stored(self, k: int) -> np.ndarray:
        """The DFA states with a stored row at stage k.

        Parameters
        ----------
        k : int
            Stage (steps to go).
        """
        return np.flatnonzero(self.row_of[k] >= 0)

    def stage(self, k: int) -> np.ndarray:
        """Stage k as a full ``(n_states, n_cells)`` array.

        Parameters
        ----------
        k : int
            Stage (steps to go).
        """
        out = np.empty(self.shape[1:], dtype=self.dtype)
        out[:] = self.fill[:, None]
        states = self.stored(k)
        out[states] = self.data[self.row_of[k, states]]
        return out

    def take(self, k: int, states, cells) -> np.ndarray:
        """Entries ``(states[i], cells[i])`` of stage k, without building the stage.

        Parameters
        ----------
        k : int
            Stage (steps to go).
        states : ndarray of int, shape (p,)
            DFA states.
        cells : ndarray of int, shape (p,)
            Cells.
        """
        states, cells = np.asarray(states, dtype=np.int64), np.asarray(cells, dtype=np.int64)
        j = self.row_of[k, states]
        stored = j >= 0
        out = self.fill[states].astype(self.dtype)
        out[stored] = self.data[j[stored], cells[stored]]
        return out

    def row(self, k: int, q: int) -> np.ndarray:
        """The stored row of state q at stage k (a view into the storage).

        Parameters
        ----------
        k : int
            Stage (steps to go).
        q : int
            DFA state.
        """
        j = self.row_of[k, q]
        if j < 0:
            raise ModelError(f"DFA state {q} has a constant row at stage {k} and is not stored", argument="q")
        return self.data[j]

    def set_row(self, k: int, q: int, row: np.ndarray) -> None:
        """Store state q's row of stage k, rounded down to the storage type.

        Parameters
        ----------
        k : int
            Stage (steps to go).
        q : int
            DFA state.
        row : ndarray of shape (n_cells,)
            The values to store.
        """
        target = self.row(k, q)
        row = np.asarray(row)
        lossy = np.issubdtype(self.data.dtype, np.floating) and self.data.dtype != row.dtype
        target[:] = round_down(row, self.data.dtype.type) if lossy else row

    def __getitem__(self, key):
        if isinstance(key, (int, np.integer)):
            return self.stage(int(key) % self.shape[0])
        return np.asarray(self)[key]

    def __array__(self, dtype=None, copy=None):
        full = np.stack([self.stage(k) for k in range(self.shape[0])])
        return full if dtype is None else full.astype(dtype)

    def to_arrays(self, name: str) -> dict[str, np.ndarray]:
        """The arrays that :meth:`from_arrays` reads back, under keys prefixed by ``name``.

        Parameters
        ----------
        name : str
            Prefix of the keys.
        """
        return {f"{name}_data": self.data, f"{name}_row_of": self.row_of, f"{name}_fill": self.fill,
                f"{name}_shape": np.asarray(self.shape)}

    @classmethod
    def from_arrays(cls, arrays: dict, name: str) -> "StagedArray | np.ndarray | None":
        """Rebuild from :meth:`to_arrays` output; a plain array stored under ``name`` is returned as is.

        Parameters
        ----------
        arrays : dict of str to ndarray
            Fields read from an npz file.
        name : str
            The prefix the array was stored under.
        """
        if name in arrays:
            return arrays[name]
        if f"{name}_data" not in arrays:
            return None
        data = arrays[f"{name}_data"]
        n_stages, n_states, n_cells = (int(v) for v in arrays[f"{name}_shape"])
        if f"{name}_rows" in arrays:  # the same rows at every stage, stored (stages, rows, cells)
            rows = arrays[f"{name}_rows"].tolist()
            data = data.reshape(-1, n_cells)
        else:
            row_of = arrays[f"{name}_row_of"]
            rows = [np.flatnonzero(r >= 0).tolist() for r in row_of]
        out = cls(n_stages, n_states, n_cells, rows, arrays[f"{name}_fill"], data.dtype, data=data)
        if f"{name}_row_of" in arrays and not np.array_equal(out.row_of, arrays[f"{name}_row_of"]):
            raise ModelError(f"the stored rows of {name!r} are not in stage and state order", argument="arrays")
        return out

    def __repr__(self) -> str:
        return (f"StagedArray(shape={self.shape}, {self.data.shape[0]} stored rows, "
                f"storage={self.data.dtype}, {self.nbytes / 2**20:.1f} MiB)")


def npz_fields(name: str, array) -> dict[str, np.ndarray]:
    """The npz fields of a value or policy array: itself, or a StagedArray in its compact form.

    Parameters
    ----------
    name : str
        Field name.
    array : ndarray or StagedArray
        The values or the policy.
    """
    return array.to_arrays(name) if isinstance(array, StagedArray) else {name: np.asarray(array)}
