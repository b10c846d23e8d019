"""Grid cells related to a concrete state: ``{x̂ : (x − x̂)ᵀ D (x − x̂) ≤ ε²}`` (docs/method.md §6, §8)."""

from __future__ import annotations

from itertools import product

import numba
import numpy as np

from .grid import Grid

__all__ = ["RelatedCells"]


class RelatedCells:
    """Finds the grid cells whose centres are related to given points.

    Parameters
    ----------
    grid : Grid
    D : ndarray of shape (n, n)
        Relation metric.
    epsilon : float
        Relation radius.
    halfwidths : ndarray of shape (n,), optional
        A box relation ``|x_i − x̂_i| ≤ h_i`` instead of the ellipsoid (docs/method.md §5.5);
        ``D`` and ``epsilon`` are then ignored.
    transform : ndarray of shape (n, n), optional
        With ``zwidths``: the relation is the parallelotope ``|T (x − x̂)| ≤ z`` inside the
        box ``halfwidths`` (docs/method.md §5.7).
    zwidths : ndarray of shape (n,), optional

    Notes
    -----
    The ellipsoid ``eᵀDe ≤ ε²`` extends ``ε sqrt((D⁻¹)_dd)`` along axis d, so only
    a fixed pattern of cell offsets around the point's own cell can be related;
    the exact test is then applied to each candidate.
    """

    def __init__(self, grid: Grid, D: np.ndarray, epsilon: float, *, halfwidths=None, transform=None, zwidths=None):
        self.grid = grid
        self.D = np.asarray(D, dtype=float)
        self.epsilon = float(epsilon)
        self.halfwidths = None if halfwidths is None else np.asarray(halfwidths, dtype=float)
        self.transform = None if transform is None else np.asarray(transform, dtype=float)
        self.zwidths = None if zwidths is None else np.asarray(zwidths, dtype=float)
        if self.halfwidths is None:
            extent = self.epsilon * np.sqrt(np.diag(np.linalg.inv(self.D)))
        else:
            extent = self.halfwidths
        reach = np.ceil(extent / grid.widths).astype(int) + 1
        self.offsets = np.array(list(product(*(range(-r, r + 1) for r in reach))), dtype=np.int64)

    def __call__(self, points) -> np.ndarray:
        """Flat indices of related cells, shape (k, n_offsets), -1 where none.

        Parameters
        ----------
        points : array_like of shape (k, n) or (n,)
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        base = self.grid.multi_index(pts)
        cand = base[:, None, :] + self.offsets[None, :, :]
        flat = self.grid.flat_index(cand)
        centers = self.grid.box.lower + (cand + 0.5) * self.grid.widths
        e = pts[:, None, :] - centers
        if self.halfwidths is None:
            inside = np.einsum("kij,jl,kil->ki", e, self.D, e) <= self.epsilon**2
        else:
            inside = np.all(np.abs(e) <= self.halfwidths, axis=-1) & self._in_parallelotope(e)
        ok = (flat >= 0) & inside
        return np.where(ok, flat, -1)

    def best(self, points, values: np.ndarray, rows=None, *, row_of=None, fill=None) -> tuple[np.ndarray, np.ndarray]:
        """Related cell with the largest value for each point.

        Parameters
        ----------
        points : array_like of shape (k, n)
        values : ndarray of shape (n_cells,) or (n_rows, n_cells)
            Values to maximise.
        rows : ndarray of int, shape (k,), optional
            Row of ``values`` to use for each point (e.g. its DFA state); needed
            when ``values`` is 2-D.
        row_of : ndarray of int, shape (n_states,), optional
            With 2-D ``values`` holding only some states' rows (a stored stage of a
            :class:`~subsim.synthesis.staged.StagedArray`): the row of each state, -1 for
            a state whose value is the constant ``fill[state]``; ``rows`` are then states.
        fill : ndarray of float, shape (n_states,), optional
            The constants of the states without a row (with ``row_of``).

        Returns
        -------
        cells : ndarray of int, shape (k,)
            Best related cell, -1 where no cell is related.
        best_values : ndarray, shape (k,)
            Its value (0 where no cell is related).

        Notes
        -----
        Ties go to the first cell in flat (C) order. The search is compiled: one pass
        over each point's candidate cells, without building arrays of points × candidates.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        table = np.ascontiguousarray(values.reshape(1, -1) if values.ndim == 1 else values)
        if values.ndim == 1:
            states = np.zeros(len(pts), dtype=np.int64)
        else:
            states = np.broadcast_to(np.asarray(rows, dtype=np.int64), (len(pts),))
        if row_of is None:
            row_of, fill = np.arange(table.shape[0], dtype=np.int64), np.zeros(table.shape[0])
        lookup = (table, np.asarray(row_of, dtype=np.int64), np.asarray(fill, dtype=np.float64), states)
        counts = np.asarray(self.grid.counts, dtype=np.int64)
        lower, widths = self.grid.box.lower, self.grid.widths
        if self.halfwidths is None:
            return _best_in_ellipsoid(pts, self.grid.multi_index(pts), self.offsets, *lookup, counts, lower, widths,
                                      self.D, self.epsilon**2)
        first, last = self._index_ranges(pts)
        n = self.grid.dim
        # placeholders of the compiled signature where there is no parallelotope
        transform = np.eye(n) if self.transform is None else self.transform
        zwidths = np.full(n, np.inf) if self.transform is None else self.zwidths
        return _best_in_index_boxes(pts, first, last, *lookup, counts, lower, widths, transform, zwidths,
                                    self.transform is not None)

    def _index_ranges(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per point and axis, the first and last cell whose centre is within h (exact test)."""
        g, lo, h = self.grid.widths, self.grid.box.lower, self.halfwidths
        counts = np.asarray(self.grid.counts)

        def centre(j):
            return lo + (j + 0.5) * g

        first = np.floor((pts - h - lo) / g - 0.5).astype(np.int64)
        last = np.ceil((pts + h - lo) / g - 0.5).astype(np.int64)
        for _ in range(3):  # the floor/ceil guesses are within two cells of the exact ends
            first = np.where(pts - centre(first) > h, first + 1, first)
            last = np.where(centre(last) - pts > h, last - 1, last)
        return np.maximum(first, 0), np.minimum(last, counts - 1)

    def _in_parallelotope(self, e: np.ndarray) -> np.ndarray:
        """``|T e| ≤ z`` along the last axis (all True without a transform)."""
        if self.transform is None:
            return np.ones(e.shape[:-1], dtype=bool)
        return np.all(np.abs(e @ self.transform.T) <= self.zwidths, axis=-1)


@numba.njit(cache=True)
def _best_in_index_boxes(pts, first, last, table, row_of, fill, states, counts, lower, widths, transform, zwidths,
                         use_transform):  # pragma: no cover - compiled
    # per point: the cells of its index box in C order, those inside the parallelotope
    # |T (x − centre)| ≤ z only; the first cell of the largest value wins
    k, n = pts.shape
    cells = np.full(k, -1, dtype=np.int64)
    best = np.zeros(k)
    strides = _strides(counts)
    idx = np.empty(n, dtype=np.int64)
    e = np.empty(n)
    for i in range(k):
        empty = False
        for d in range(n):
            idx[d] = first[i, d]
            empty = empty or first[i, d] > last[i, d]
        if empty:
            continue
        best_cell, best_value = -1, -np.inf
        while True:
            inside = True
            if use_transform:
                for d in range(n):
                    e[d] = pts[i, d] - (lower[d] + (idx[d] + 0.5) * widths[d])
                for r in range(n):
                    z = 0.0
                    for d in range(n):
                        z += e[d] * transform[r, d]
                    if abs(z) > zwidths[r]:
                        inside = False
                        break
            if inside:
                flat = 0
                for d in range(n):
                    flat += idx[d] * strides[d]
                v = _value(table, row_of, fill, states[i], flat)
                if best_cell < 0 or v > best_value:
                    best_cell, best_value = flat, v
            d = n - 1
            while d >= 0:
                idx[d] += 1
                if idx[d] <= last[i, d]:
                    break
                idx[d] = first[i, d]
                d -= 1
            if d < 0:
                break
        if best_cell >= 0:
            cells[i], best[i] = best_cell, best_value
    return cells, best


@numba.njit(cache=True)
def _best_in_ellipsoid(pts, base, offsets, table, row_of, fill, states, counts, lower, widths, D,
                       eps2):  # pragma: no cover - compiled
    # per point: the candidate offsets around its own cell in order, those in the grid with
    # (x − centre)ᵀ D (x − centre) ≤ ε² only; the first of the largest value wins
    k, n = pts.shape
    cells = np.full(k, -1, dtype=np.int64)
    best = np.zeros(k)
    strides = _strides(counts)
    e = np.empty(n)
    for i in range(k):
        best_cell, best_value = -1, -np.inf
        for o in range(offsets.shape[0]):
            flat = 0
            in_grid = True
            for d in range(n):
                j = base[i, d] + offsets[o, d]
                in_grid = in_grid and 0 <= j < counts[d]
                flat += j * strides[d]
                e[d] = pts[i, d] - (lower[d] + (j + 0.5) * widths[d])
            if not in_grid:
                continue
            q = 0.0
            for a in range(n):
                row = 0.0
                for b in range(n):
                    row += D[a, b] * e[b]
                q += e[a] * row
            if q <= eps2:
                v = _value(table, row_of, fill, states[i], flat)
                if best_cell < 0 or v > best_value:
                    best_cell, best_value = flat, v
        if best_cell >= 0:
            cells[i], best[i] = best_cell, best_value
    return cells, best


@numba.njit(cache=True)
def _strides(counts):  # pragma: no cover - compiled
    strides = np.ones(counts.size, dtype=np.int64)
    for d in range(counts.size - 2, -1, -1):
        strides[d] = strides[d + 1] * counts[d + 1]
    return strides


@numba.njit(cache=True)
def _value(table, row_of, fill, state, flat):  # pragma: no cover - compiled
    r = row_of[state]
    return fill[state] if r < 0 else np.float64(table[r, flat])
