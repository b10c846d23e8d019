"""Grid cells related to a concrete state: ``{x̂ : (x − x̂)ᵀ D (x − x̂) ≤ ε²}`` (docs/method.md §6, §8)."""

from __future__ import annotations

from itertools import product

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

    def best(self, points, values: np.ndarray, rows=None) -> tuple[np.ndarray, np.ndarray]:
        """Related cell with the largest value for each point.

        Parameters
        ----------
        points : array_like of shape (k, n)
        values : ndarray of shape (n_cells,) or (n_rows, n_cells)
            Values to maximise.
        rows : ndarray of int, shape (k,), optional
            Row of ``values`` to use for each point (e.g. its DFA state); needed
            when ``values`` is 2-D.

        Returns
        -------
        cells : ndarray of int, shape (k,)
            Best related cell, -1 where no cell is related.
        best_values : ndarray, shape (k,)
            Its value (0 where no cell is related).
        """
        if self.halfwidths is not None:
            return self._best_in_boxes(np.atleast_2d(np.asarray(points, dtype=float)), values, rows)
        cells = self(points)
        k = cells.shape[0]
        safe = np.where(cells >= 0, cells, 0)
        if values.ndim == 1:
            vals = values[safe]
        else:
            vals = values[np.asarray(rows)[:, None], safe]
        vals = np.where(cells >= 0, vals, -np.inf)
        j = np.argmax(vals, axis=1)
        idx = np.arange(k)
        best_cell = cells[idx, j]
        best_val = np.where(best_cell >= 0, vals[idx, j], 0.0)
        return best_cell, best_val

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

    def _best_in_boxes(self, pts: np.ndarray, values: np.ndarray, rows) -> tuple[np.ndarray, np.ndarray]:
        """Box relations: the related cells of a point form an index box, searched as one slice."""
        first, last = self._index_ranges(pts)
        counts = tuple(self.grid.counts)
        table = values.reshape((1,) + counts) if values.ndim == 1 else values.reshape((values.shape[0],) + counts)
        rows = np.zeros(len(pts), dtype=np.int64) if values.ndim == 1 else np.asarray(rows)
        cells = np.full(len(pts), -1, dtype=np.int64)
        best = np.zeros(len(pts))
        for i in range(len(pts)):
            if np.any(first[i] > last[i]):
                continue
            block = table[(rows[i],) + tuple(slice(a, b + 1) for a, b in zip(first[i], last[i]))]
            if self.transform is not None:
                # the box holds the parallelotope: only its cells are related
                axes = [self.grid.box.lower[d] + (np.arange(a, b + 1) + 0.5) * self.grid.widths[d]
                        for d, (a, b) in enumerate(zip(first[i], last[i]))]
                centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
                inside = self._in_parallelotope(pts[i] - centres)
                if not np.any(inside):
                    continue
                block = np.where(inside, block, -np.inf)
            j = np.unravel_index(int(np.argmax(block)), block.shape)
            cells[i] = np.ravel_multi_index(tuple(first[i] + np.asarray(j)), counts)
            best[i] = block[j]
        return cells, best
