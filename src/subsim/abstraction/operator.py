"""The one-step expectation operator of the grid abstraction (docs/method.md §4).

The abstract model is ``x̂⁺ = Π(m̃(x̂, û) + ŵ)``: the nominal mean snapped to a
lattice of ``s`` points per cell per axis, plus the nominal mixture noise,
projected to the cell that contains it. Because the snapped mean sits at a
cell index plus one of ``s**n`` sub-cell offsets, the expectation of a value
function ``W`` over the successor cell is a correlation of ``W`` with one kernel
per offset, followed by a gather at the cell index of each ``(x̂, û)``:

    E[W(x̂⁺) | x̂, û] = gather_{idx(x̂,û), sub(x̂,û)} ( W ⋆ κ_sub ),
    κ_sub = Σ_k π_k ⊗_d κ_{k,d,sub_d}

The correlation is computed by FFT on a zero-padded array, so mass that leaves
the grid contributes nothing (counts as failure), and rows are never
renormalised. Kernel tails below the tolerance are dropped, i.e. also counted
as lost. No N×N matrix is ever formed; :meth:`TransitionOperator.sparse_matrix`
builds one explicitly only for small grids (export and cross-checks).
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import product

import numba
import numpy as np
from scipy import fft, sparse, special

from ..errors import ModelError
from ..threads import parallel_threads
from ..models.noise import GaussianMixture
from .grid import Grid

__all__ = ["TransitionOperator", "check_mean_offsets", "interval_probability", "kernel_bandwidth", "robust_kernels"]

_UNIT_ROUNDOFF = np.finfo(float).eps / 2
#: Working-set bound for the successor means computed per chunk of cells.
MEANS_CHUNK_BYTES = 32 * 2**20
#: Bound, in units of the unit round-off, on the error of one 1-D kernel entry
#: ``Φ(hi) − Φ(lo)`` (two ndtr evaluations of a few ulps each, and the difference);
#: generous on purpose.
KERNEL_ENTRY_ULPS = 64


def interval_probability(lo, hi) -> np.ndarray:
    """``Φ(hi) − Φ(lo)`` for ``lo <= hi``, accurate in both tails.

    Parameters
    ----------
    lo, hi : array_like
        Standardised endpoints of the intervals, broadcast against each other.
    """
    lo, hi = np.broadcast_arrays(np.asarray(lo, float), np.asarray(hi, float))
    upper_tail = lo > 0
    return np.where(
        upper_tail,
        special.ndtr(-lo) - special.ndtr(-hi),
        special.ndtr(hi) - special.ndtr(lo),
    )


def kernel_bandwidth(noise: GaussianMixture, widths, tail_tolerance: float,
                     mean_offsets: Sequence[np.ndarray] | None = None) -> tuple[int, ...]:
    """Kernel half-width ``b_d`` (in cells) per axis so that at most ``tail_tolerance`` is cut.

    A successor offset ``o + μ_k + σ_k ξ`` (|o| ≤ g/2) leaves the kernel support
    ``[−(b+½)g, (b+½)g]`` on axis d only if ``σ_kd |ξ_d| > b g − |μ_kd|``; with
    ``b ≥ (|μ_kd| + z σ_kd)/g`` and ``2Φ(−z) = tol/n`` the union bound over the
    axes cuts at most ``tol`` of every component.

    Parameters
    ----------
    noise : GaussianMixture
        The nominal noise (in grid coordinates).
    widths : array_like of shape (n,)
        Cell widths g per axis.
    tail_tolerance : float
        Mass of every component the truncation may cut.
    mean_offsets : sequence of ndarray of shape (L_k, n), optional
        Levels of each component's mean (offsets from its nominal mean): the support then
        covers every level's component.
    """
    widths = np.asarray(widths, dtype=float)
    z = -special.ndtri(tail_tolerance / (2 * noise.dim))
    means, component = _level_means(noise, mean_offsets)
    reach = np.max(np.abs(means) + z * noise.stds[component], axis=0)
    return tuple(int(b) for b in np.ceil(reach / widths))


def _level_means(noise: GaussianMixture, mean_offsets) -> tuple[np.ndarray, np.ndarray]:
    """Every (component, level) mean, shape (Σ L_k, n), and the component of each (without levels: the means)."""
    if mean_offsets is None:
        return noise.means, np.arange(noise.n_components)
    means = np.concatenate([noise.means[k] + np.asarray(o, float) for k, o in enumerate(mean_offsets)])
    component = np.concatenate([np.full(len(o), k) for k, o in enumerate(mean_offsets)])
    return means, component


def robust_kernels(mean_offsets) -> int:
    """Kernels one correlation of an operator with these mean levels runs per sub-cell combination.

    One mixed kernel without levels, or with one level per component (a mixture with moved
    means); ``Σ_k L_k`` otherwise (:class:`TransitionOperator`).

    Parameters
    ----------
    mean_offsets : sequence of array_like of shape (L_k, n), or None
    """
    if mean_offsets is None or all(len(o) == 1 for o in mean_offsets):
        return 1
    return int(sum(len(o) for o in mean_offsets))


def check_mean_offsets(mean_offsets, noise: GaussianMixture) -> tuple[np.ndarray, ...] | None:
    """``mean_offsets`` as a tuple of finite float arrays, one (L_k, n) per component, L_k ≥ 1 (None kept).

    Parameters
    ----------
    mean_offsets : sequence of array_like, or None
    noise : GaussianMixture
        The nominal noise the offsets move.

    Returns
    -------
    tuple of ndarray of shape (L_k, n), or None

    Raises
    ------
    ModelError
        If there is not one array per component, or one is empty, not finite or of the
        wrong width.
    """
    if mean_offsets is None:
        return None
    if len(mean_offsets) != noise.n_components:
        raise ModelError(f"mean_offsets needs one array of levels per noise component ({noise.n_components}), "
                         f"got {len(mean_offsets)}", argument="mean_offsets")
    out = []
    for k, levels in enumerate(mean_offsets):
        levels = np.atleast_2d(np.asarray(levels, dtype=float))
        if levels.ndim != 2 or levels.shape[0] < 1 or levels.shape[1] != noise.dim or not np.all(np.isfinite(levels)):
            raise ModelError(f"mean_offsets[{k}] must be a finite array of shape (levels, {noise.dim}), found "
                             f"shape {levels.shape}", argument="mean_offsets")
        out.append(levels)
    return tuple(out)


#: Parts the snapping splits the means into, each recording the cells its means occupy.
_SNAP_PARTS = 64


@numba.njit(parallel=True, cache=True)
def _snap(means, lower, widths, counts, band, padded, s, block, sentinel, out, low, high):  # pragma: no cover
    # per mean: its cell idx = ⌊(m − lo)/g⌋, its sub-cell ⌊((m − lo)/g − idx)·s⌋ (at most s − 1), and
    # the flat position combo·block + ravel(idx + b) in the padded grid, or the sentinel when
    # the cell lies beyond the kernel's reach of the grid on some axis; each part of the means
    # keeps, per axis, the lowest and highest cell of its valid ones (in low[part], high[part])
    n, total = means.shape[1], means.shape[0]
    parts = low.shape[0]
    for part in numba.prange(parts):
        for p in range(part * total // parts, (part + 1) * total // parts):
            combo = 0
            pos = 0
            valid = True
            for d in range(n):
                rel = (means[p, d] - lower[d]) / widths[d]
                idx = np.floor(rel)
                sub = min(np.int64(np.floor((rel - idx) * s)), s - 1)
                i = np.int64(idx)
                if not (-band[d] <= i < counts[d] + band[d]):
                    valid = False
                combo = combo * s + sub
                pos = pos * padded[d] + (i + band[d])
            if valid:
                out[p] = combo * block + pos
                for d in range(n):
                    i = np.int64(np.floor((means[p, d] - lower[d]) / widths[d]))
                    low[part, d] = min(low[part, d], i)
                    high[part, d] = max(high[part, d], i)
            else:
                out[p] = sentinel


@numba.njit(parallel=True, cache=True)
def _recode(index, shape, block, sentinel, start, new_shape, new_block, new_sentinel):  # pragma: no cover - compiled
    # in place: a position in blocks of `shape` to the same cell in blocks of `new_shape` starting at `start`
    n = shape.size
    for i in numba.prange(index.size):
        v = np.int64(index[i])
        if v == sentinel:
            index[i] = new_sentinel
            continue
        combo, pos = v // block, v % block
        out, scale = 0, 1
        for d in range(n - 1, -1, -1):
            j = pos % shape[d]
            pos //= shape[d]
            out += (j - start[d]) * scale
            scale *= new_shape[d]
        index[i] = combo * new_block + out


@numba.njit(cache=True)
def _norms(W):  # pragma: no cover - compiled
    # Σ|W|, Σ W² and max |W| in one pass (a NaN propagates into the sums)
    l1 = squares = top = 0.0
    for w in W:
        a = abs(w)
        l1 += a
        squares += a * a
        top = max(top, a)
    return l1, squares, top


class TransitionOperator:
    """Expectation operator ``W ↦ E[W(x̂⁺) | x̂, û]`` of a grid abstraction.

    Parameters
    ----------
    grid : Grid
        The state grid.
    means : ndarray of shape (n_cells, n_inputs, n), or callable
        Nominal successor means ``f(x̂, û)`` for every cell centre and input, or a
        function mapping a slice of cells to theirs (shape (len, n_inputs, n)), which
        is evaluated chunk by chunk so that only the integer gather index is stored
        (docs/method.md §4.1).
    noise : GaussianMixture
        Nominal noise; covariances must be diagonal in grid coordinates.
    subcells : int
        Sub-cell lattice points per cell per axis (``s``).
    tail_tolerance : float
        Per-step probability mass that may be dropped from the kernel tails
        (it counts as failure).
    mean_offsets : sequence of ndarray of shape (L_k, n), optional
        Levels of each noise component's mean, as offsets from its nominal mean: the
        operator is then the robust one ``Σ_k π_k min_ℓ E_{k,ℓ}[W]`` of an abstraction whose
        component k may take any of its levels at every step (docs/method.md §5.9).

    Notes
    -----
    docs/method.md §4. Cost per application: one forward FFT of the padded grid and
    ``s**n`` inverse FFTs (``s**n Σ_k L_k`` with mean levels), plus one gather of
    ``n_cells * n_inputs`` values.
    """

    def __init__(
        self,
        grid: Grid,
        means: np.ndarray,
        noise: GaussianMixture,
        *,
        subcells: int = 1,
        tail_tolerance: float = 1e-9,
        mean_offsets: Sequence[np.ndarray] | None = None,
    ):
        if not noise.is_diagonal:
            raise ModelError(
                "the grid operator needs noise covariances that are diagonal in grid coordinates; "
                "transform the state so that the covariances are diagonal",
                argument="noise",
            )
        if noise.dim != grid.dim:
            raise ModelError("noise and grid dimensions differ", argument="noise")
        chunked = callable(means)
        if not chunked:
            means = np.asarray(means, dtype=float)
            if means.ndim != 3 or means.shape[0] != grid.n_cells or means.shape[2] != grid.dim:
                raise ModelError(
                    f"means must have shape ({grid.n_cells}, n_inputs, {grid.dim}), found {means.shape}",
                    argument="means",
                )
        if not 0 < tail_tolerance < 1:
            raise ModelError("tail_tolerance must lie in (0, 1)", argument="tail_tolerance")
        self.grid = grid
        self.noise = noise
        self.subcells = int(subcells)
        self.tail_tolerance = float(tail_tolerance)
        self.mean_offsets = check_mean_offsets(mean_offsets, noise)
        # one level per component is a mixture with moved means: one spectrum per combination
        self._mixed = robust_kernels(self.mean_offsets) == 1
        n = grid.dim
        g = grid.widths
        s = self.subcells

        self.bandwidth = kernel_bandwidth(noise, g, tail_tolerance, self.mean_offsets)
        # every cell a snapped mean can put mass on the grid from: −b .. N + b − 1 per axis
        full_shape = tuple(c + 2 * b for c, b in zip(grid.counts, self.bandwidth))
        self.offsets = ((np.arange(s) + 0.5) / s - 0.5)[None, :] * g[:, None]  # (n, s)
        self._n_combos = s**n
        full_block = int(np.prod(full_shape))
        full_sentinel = self._n_combos * full_block
        # the smallest index type that holds the sentinel (docs/method.md §4.1: stored arrays stay O(cells))
        dtype = np.int32 if full_sentinel < np.iinfo(np.int32).max else np.int64
        # the lowest and highest cell, per axis, a snapped mean within reach occupies
        self._occupied = (np.full(n, np.iinfo(np.int64).max, dtype=np.int64), np.full(n, np.iinfo(np.int64).min,
                                                                                      dtype=np.int64))
        if chunked:
            first = np.asarray(means(slice(0, 1)), dtype=float)
            self.n_inputs = first.shape[1]
            self.gather_index = np.empty((grid.n_cells, self.n_inputs), dtype=dtype)
            step = max(1, MEANS_CHUNK_BYTES // (8 * n * self.n_inputs))
            for start in range(0, grid.n_cells, step):
                cells = slice(start, min(start + step, grid.n_cells))
                chunk = np.asarray(means(cells), dtype=float)
                self.gather_index[cells] = self._successor_index(chunk, full_shape, full_block, full_sentinel)
        else:
            self.n_inputs = means.shape[1]
            self.gather_index = self._successor_index(means, full_shape, full_block, full_sentinel).astype(dtype)
        self._crop(full_shape, full_block, full_sentinel)
        self._spectra, self._kernel_norm = self._build_spectra()

    def _crop(self, full_shape: tuple, full_block: int, full_sentinel: int) -> None:
        """Keep only the cells the snapped means occupy: the correlation's block, FFT size and gather index.

        The block spans, per axis, the cells from the lowest to the highest snapped mean
        (``output_start`` .. ``output_start + padded_shape − 1``). A circular correlation of
        length L reads ``κ[(j − p) mod L]``; for j in 0..N−1 and p in that span every
        difference ``j − p`` lies in ``[−hi, N − 1 − lo]``, and no such difference shifted by
        ±L falls in the kernel's support ``[−b, b]`` when L ≥ N − lo + b and L ≥ hi + b + 1:
        with L ≥ N and L ≥ 2b + 1 too (W and the kernel fit), the entries read are those of
        the linear correlation, exactly (docs/method.md §4).
        """
        counts, band = np.array(self.grid.counts), np.array(self.bandwidth)
        lo, hi = self._occupied
        del self._occupied
        if np.any(lo > hi):  # no mean within reach of the grid: one cell, every entry the sentinel
            lo, hi = np.zeros_like(lo), np.zeros_like(hi)
        self.output_start = tuple(int(v) for v in lo)
        self.padded_shape = tuple(int(v) for v in hi - lo + 1)
        need = np.maximum.reduce([counts, 2 * band + 1, counts - lo + band, hi + band + 1])
        self.fft_shape = tuple(fft.next_fast_len(int(v), real=True) for v in need)
        self._block = int(np.prod(self.padded_shape))
        self._sentinel = self._n_combos * self._block
        with parallel_threads(self.gather_index.size):
            _recode(self.gather_index.reshape(-1), np.asarray(full_shape, dtype=np.int64), full_block, full_sentinel,
                    lo + band, np.asarray(self.padded_shape, dtype=np.int64), self._block, self._sentinel)

    def _successor_index(self, means: np.ndarray, shape: tuple, block: int, sentinel: int) -> np.ndarray:
        """Flat position of each snapped mean in a correlation whose blocks span the cells ``−b .. N + b − 1``.

        The sentinel where the mean lies beyond the kernel's reach of the grid; the cells the
        others occupy widen ``_occupied``.
        """
        grid = self.grid
        flat = np.ascontiguousarray(means, dtype=np.float64).reshape(-1, grid.dim)
        out = np.empty(flat.shape[0], dtype=np.int64)
        low = np.full((_SNAP_PARTS, grid.dim), np.iinfo(np.int64).max, dtype=np.int64)
        high = np.full((_SNAP_PARTS, grid.dim), np.iinfo(np.int64).min, dtype=np.int64)
        with parallel_threads(flat.size):
            _snap(flat, np.asarray(grid.box.lower, dtype=np.float64), np.asarray(grid.widths, dtype=np.float64),
                  np.asarray(grid.counts, dtype=np.int64), np.asarray(self.bandwidth, dtype=np.int64),
                  np.asarray(shape, dtype=np.int64), self.subcells, block, sentinel, out, low, high)
        self._occupied = (np.minimum(self._occupied[0], low.min(axis=0)), np.maximum(self._occupied[1], high.max(axis=0)))
        return out.reshape(means.shape[:-1])

    def _snapped_cells(self, input_index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decode the gather index of one input: cell index, sub-cell and validity of each snapped mean."""
        gi = self.gather_index[:, input_index].astype(np.int64)
        valid = gi != self._sentinel
        combo, pos = np.divmod(np.where(valid, gi, 0), self._block)
        idx = np.stack(np.unravel_index(pos, self.padded_shape), axis=-1) + np.array(self.output_start)
        sub = np.stack(np.unravel_index(combo, (self.subcells,) * self.grid.dim), axis=-1)
        return idx, sub, valid

    @property
    def snapped_means(self) -> np.ndarray:
        """The snapped successor means, shape (n_cells, n_inputs, n), decoded from the gather index.

        NaN where the mean lies beyond the kernel's reach of the grid (all its mass is
        lost). Built on demand, O(cells × inputs × n): for small grids and tests.
        """
        out = np.empty((self.grid.n_cells, self.n_inputs, self.grid.dim))
        for u in range(self.n_inputs):
            idx, sub, valid = self._snapped_cells(u)
            mean = self.grid.box.lower + (idx + (sub + 0.5) / self.subcells) * self.grid.widths
            out[:, u] = np.where(valid[:, None], mean, np.nan)
        return out

    def axis_kernels(self, d: int) -> np.ndarray:
        """1-D kernels along axis ``d``: array (K, s, 2b+1), entry [k, j, Δ+b].

        ``κ[Δ] = Φ(((Δ+½)g − o_j − μ_k)/σ_k) − Φ(((Δ−½)g − o_j − μ_k)/σ_k)``; with mean
        levels, one row per (component, level) in component order (``Σ_k L_k`` rows).

        Parameters
        ----------
        d : int
            Axis index.
        """
        g = self.grid.widths[d]
        b = self.bandwidth[d]
        delta = np.arange(-b, b + 1)
        means, component = _level_means(self.noise, self.mean_offsets)
        mu = means[:, d][:, None, None]
        sd = self.noise.stds[component, d][:, None, None]
        o = self.offsets[d][None, :, None]
        lo = ((delta - 0.5) * g - o - mu) / sd
        hi = ((delta + 0.5) * g - o - mu) / sd
        return interval_probability(lo, hi)

    def _build_spectra(self):
        """The kernel spectra and the kernel norms for the round-off guard.

        Without mean levels one mixed spectrum per sub-cell combination (shape (s**n, ...));
        with them one per combination and (component, level) (shape (s**n, Σ_k L_k, ...)),
        each of one component's kernel alone, and the guard's norms are the largest of these.
        """
        n = self.grid.dim
        s = self.subcells
        kernels = [self.axis_kernels(d) for d in range(n)]
        component = _level_means(self.noise, self.mean_offsets)[1]
        rows = len(component)
        spectral_shape = list(self.fft_shape)
        spectral_shape[-1] = self.fft_shape[-1] // 2 + 1
        mixed = self._mixed
        spectra = np.zeros((self._n_combos, *(() if mixed else (rows,)), *spectral_shape), dtype=complex)
        norms = np.zeros((self._n_combos, rows, 2))
        for c, subs in enumerate(product(range(s), repeat=n)):
            for r in range(rows):
                factors = []
                norm1 = norm2 = 1.0
                for d in range(n):
                    # correlation as convolution: reverse the kernel (index b − Δ)
                    kk = kernels[d][r, subs[d]][::-1]
                    if d == n - 1:
                        factors.append(fft.rfft(kk, self.fft_shape[d]))
                    else:
                        factors.append(fft.fft(kk, self.fft_shape[d]))
                    norm2 *= np.sqrt(np.sum(kk**2))
                    norm1 *= np.sum(kk)
                spec = factors[0]
                for f in factors[1:]:
                    spec = np.multiply.outer(spec, f)
                if mixed:
                    weight = self.noise.weights[component[r]]
                    spectra[c] += weight * spec
                    norms[c, r] = weight * np.array([norm1, norm2])
                else:
                    spectra[c, r] = spec
                    norms[c, r] = norm1, norm2
        norms = norms.sum(axis=1) if mixed else norms.max(axis=1)
        return spectra, norms.max(axis=0)

    @property
    def n_cells(self) -> int:
        return self.grid.n_cells

    @property
    def correlation_size(self) -> int:
        """Length of :meth:`correlate`'s output (every sub-cell block and the trailing 0)."""
        return self._sentinel + 1

    def correlate(self, W: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``W ⋆ κ_sub`` for every sub-cell offset, flattened, with a trailing 0.

        The result is shifted down by a bound on the FFT round-off, so every
        entry is at most the exact correlation. ``out`` (float64, ``len =
        sentinel + 1``) is filled instead of a new array: a synthesis reuses one.

        Parameters
        ----------
        W : ndarray of shape (N,)
            Values on the grid cells (flat cell order).
        out : ndarray of float64, optional
            Array of length ``sentinel + 1`` to fill instead of allocating a new one.
        """
        W = np.asarray(W, dtype=float).reshape(self.grid.counts)
        spec = self._forward(W)
        if out is None:
            out = np.empty(self._sentinel + 1)
        guard = self._roundoff_guard(W)
        last = self._n_combos - 1
        for c in range(self._n_combos):
            block = out[c * self._block : (c + 1) * self._block].reshape(self.padded_shape)
            if self._mixed:
                # the last product may overwrite the spectrum of W: one grid-sized array fewer
                prod = np.multiply(spec, self._spectra[c], out=spec if c == last else None)
                np.subtract(self._inverse(prod), guard, out=block)
            else:
                self._robust_block(spec, c, block)
                block -= guard
        out[self._sentinel] = 0.0
        return out

    def _robust_block(self, spec: np.ndarray, c: int, block: np.ndarray) -> None:
        """``Σ_k π_k min_ℓ (W ⋆ κ_{c,k,ℓ})`` into ``block`` (docs/method.md §5.9).

        Each term is off by at most the guard computed from the largest single kernel's
        norms, so subtracting that guard once from the weighted sum (Σ π_k ≤ 1) leaves every
        entry at most the exact robust value.
        """
        block[...] = 0.0
        row = 0
        for k, levels in enumerate(self.mean_offsets):
            worst = None
            for _ in range(len(levels)):
                corr = self._inverse(spec * self._spectra[c, row])
                worst = corr if worst is None else np.minimum(worst, corr, out=worst)
                row += 1
            block += self.noise.weights[k] * worst

    # The n-D transforms axis by axis: the forward pass pads an axis only when it is
    # transformed, and the inverse crops each axis to the padded grid right after its
    # transform, so no 1-D transform runs over rows that are all padding or all cropped
    # (about 30 % less work than rfftn/irfftn on the padded box for the 400x400 case).
    # One thread: on the 2-core machine workers=-1 measured slower (docs/benchmarks.md).
    def _forward(self, W: np.ndarray) -> np.ndarray:
        n = W.ndim
        X = fft.rfft(W, n=self.fft_shape[-1], axis=n - 1)
        for d in range(n - 2, -1, -1):
            X = fft.fft(X, n=self.fft_shape[d], axis=d, overwrite_x=True)
        return X

    def _inverse(self, X: np.ndarray) -> np.ndarray:
        n = X.ndim
        # the block's cells start at output_start, i.e. at row output_start + b of the convolution
        first = [a + b for a, b in zip(self.output_start, self.bandwidth)]
        crop = [slice(f, f + p) for f, p in zip(first, self.padded_shape)]
        for d in range(n - 1):
            X = fft.ifft(X, axis=d, overwrite_x=True)[(slice(None),) * d + (crop[d],)]
        return fft.irfft(X, n=self.fft_shape[-1], axis=n - 1)[..., crop[-1]]

    def _roundoff_guard(self, W: np.ndarray) -> float:
        # A normwise bound on the error of an FFT convolution (forward transforms,
        # product, inverse transform; Higham, Accuracy and Stability, §24.1) is of order
        # u·log2(M)·(‖W‖₂‖κ‖₁ + ‖W‖₁‖κ‖₂), and it bounds every entry; c = 16 is generous.
        # The kernel entries are differences of two Φ values, each off by a few ulps, so
        # each 1-D entry is off by at most KERNEL_ENTRY_ULPS·u; through the product
        # kernel a sum Σ κ W then moves by at most Σ_d (2b_d + 1)·KERNEL_ENTRY_ULPS·u·max|W|
        # (about 3e-14 for the package delivery, guarded here rather than neglected).
        size = int(np.prod(self.fft_shape))
        l1, l2 = self._kernel_norm
        w1, squares, top = _norms(W.reshape(-1))
        w2 = float(np.sqrt(squares))
        entries = float(sum(2 * b + 1 for b in self.bandwidth))
        kernel = KERNEL_ENTRY_ULPS * _UNIT_ROUNDOFF * entries * top
        # with mean levels the components are weighed and summed in space, not in the spectrum: each of the
        # K products and sums rounds by at most u·max|W| (the partial sums stay below max|W|), and the
        # guard's own subtraction once more
        summed = 0.0 if self._mixed else (2 * self.noise.n_components + 1) * _UNIT_ROUNDOFF * top
        return 16 * _UNIT_ROUNDOFF * np.log2(max(size, 2)) * (w2 * l1 + w1 * l2) + kernel + summed + 1e-300

    def expectation(self, W: np.ndarray) -> np.ndarray:
        """Lower bound on ``E[W(x̂⁺) | x̂, û]`` for all cells and inputs, shape (n_cells, n_inputs).

        Parameters
        ----------
        W : ndarray of shape (n_cells,)
            Values on the grid cells; everything outside the grid counts as 0.
        """
        return self.correlate(W)[self.gather_index]

    def sparse_matrix(self, input_index: int, *, max_cells: int = 20000) -> sparse.csr_matrix:
        """Explicit transition matrix for one input, from the same kernels (small grids only).

        Row ``i`` holds ``P(x̂⁺ = j | x̂ = i, û)`` for the cells ``j`` of the grid;
        the row sums are below 1 by the mass that leaves the grid or the kernel.

        Parameters
        ----------
        input_index : int
            Row of the input set whose transitions are wanted.
        max_cells : int, default 20000
            Largest grid accepted (the matrix is dense in its bandwidth).
        """
        N = self.n_cells
        if not self._mixed:
            raise ModelError("an operator with mean levels is robust (a minimum over the levels at every step), "
                             "not one transition matrix per input: export and matrix cross-checks need an "
                             "abstraction without mean levels", argument="mean_offsets")
        if N > max_cells:
            raise ModelError(
                f"sparse_matrix is for small grids: {N} cells > max_cells = {max_cells}",
                argument="max_cells",
            )
        n = self.grid.dim
        kernels = [self.axis_kernels(d) for d in range(n)]
        counts = np.array(self.grid.counts)
        band = np.array(self.bandwidth)
        idx, sub, valid = self._snapped_cells(input_index)
        rows, cols, vals = [], [], []
        local = np.array(list(product(*(range(-b, b + 1) for b in self.bandwidth))))
        for i in range(N):
            if not valid[i]:  # the mean is beyond the kernel's reach: all its mass leaves the grid
                continue
            target = idx[i] + local
            inside = np.all((target >= 0) & (target < counts), axis=1)
            if not np.any(inside):
                continue
            prob = np.zeros(local.shape[0])
            for k, weight in enumerate(self.noise.weights):
                term = np.full(local.shape[0], weight)
                for d in range(n):
                    term = term * kernels[d][k, sub[i, d]][local[:, d] + band[d]]
                prob += term
            cols.append(np.ravel_multi_index(tuple(target[inside].T), self.grid.counts))
            vals.append(prob[inside])
            rows.append(np.full(int(inside.sum()), i))
        if not rows:
            return sparse.csr_matrix((N, N))
        return sparse.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(N, N)
        )

    def memory_bytes(self) -> int:
        """Bytes held by the operator (spectra, gather index, workspace)."""
        return int(self._spectra.nbytes + self.gather_index.nbytes + 8 * (self._sentinel + 1) * 2)

    def __repr__(self) -> str:
        return (
            f"TransitionOperator({self.grid.n_cells} cells x {self.n_inputs} inputs, "
            f"s={self.subcells}, bandwidth={self.bandwidth}, K={self.noise.n_components}"
            + ("" if self.mean_offsets is None else f", mean levels={[len(o) for o in self.mean_offsets]}") + ")"
        )
