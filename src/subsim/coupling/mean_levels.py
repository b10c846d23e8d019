r"""Levels of the noise means over Θ: the uncertain means taken one-sidedly (docs/method.md §5.9).

A relation that moves a noise mean's deviation ``μ_k(θ) − μ̂_k`` into the error box pays it on
both sides of every region: the box grows by its bound at every step, whichever way the mean
lies. With levels, the abstraction's component k may take any of L mean levels
``μ̂_k + ℓ`` at every step and the synthesis takes the worst (:class:`~subsim.abstraction.operator.TransitionOperator`
with ``mean_offsets``); the relation couples the true component with the level nearest to its
mean, so the box carries only the distance to that level, at most half the level spacing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import product

import numpy as np

from ..errors import ModelError
from ..models.uncertain import UncertainSystem

__all__ = ["MeanLevels", "mean_levels"]

#: Relative and absolute outward rounding of the residual (the levels are computed in floats).
_OUTWARD = 1e-12
_ABSOLUTE = 1e-15


@dataclass(frozen=True, eq=False)
class MeanLevels:
    """The mean levels of each noise component and what the relation still carries.

    Attributes
    ----------
    counts : tuple of int
        Levels per state axis (1: the nominal mean alone on that axis).
    offsets : tuple of ndarray of shape (L_k, n)
        Component k's levels, as offsets from its nominal mean (every combination of its
        axes' levels; one row where none of its coordinates is uncertain).
    residual : ndarray of shape (K, n)
        ``|μ_k(θ) − μ̂_k − ℓ_k(θ)|`` for every θ ∈ Θ, with ``ℓ_k(θ)`` the level nearest to
        the mean, bounded per axis (half the level spacing on an axis with levels, the
        deviation's bound on one without).
    """

    counts: tuple
    offsets: tuple
    residual: np.ndarray

    @property
    def n_kernels(self) -> int:
        """Kernels the robust operator correlates with per sub-cell combination (``Σ_k L_k``)."""
        return int(sum(len(o) for o in self.offsets))


def mean_levels(model: UncertainSystem, counts: int | Sequence[int]) -> MeanLevels:
    """Levels that split each uncertain noise-mean coordinate's range over Θ into equal parts.

    Parameters
    ----------
    model : UncertainSystem
        Its noise means are numbers or parameter names; a name's range is its interval in Θ.
    counts : int or sequence of int
        Levels per state axis (one int: the same on every axis). Axis d of component k gets
        ``counts[d]`` levels at the centres of equal parts of its range where the
        coordinate is uncertain, and the nominal mean alone where it is not.

    Returns
    -------
    MeanLevels

    Raises
    ------
    ModelError
        If the model is not uncertain, no noise mean is uncertain, or a count is not a
        positive integer (or there is not one per axis).

    Notes
    -----
    docs/method.md §5.9. For θ ∈ Θ the mean coordinate lies in its range ``[lo, hi]``; the
    level centres ``lo + (j + ½)Δ``, ``Δ = (hi − lo)/L``, leave every point of it within
    ``Δ/2`` of one of them. The components' levels are independent, as their means are.
    """
    if not isinstance(model, UncertainSystem):
        raise ModelError("mean levels are for an uncertain model (its noise means ranging over Θ)",
                         argument="model")
    n = model.nominal.n_states
    raw = [counts] * n if np.isscalar(counts) else list(counts)
    if len(raw) != n or not all(isinstance(c, (int, np.integer)) and not isinstance(c, bool) and c >= 1
                                for c in raw):
        raise ModelError(f"mean_levels must be a positive integer or one per state axis ({n}), got {counts!r}",
                         argument="mean_levels")
    box, noise = model.parameters, model.noise
    nominal = noise.means_at(box.nominal)
    lower = np.array([[box.lower[e] if isinstance(e, str) else e for e in row] for row in noise.means], float)
    upper = np.array([[box.upper[e] if isinstance(e, str) else e for e in row] for row in noise.means], float)
    if not np.any(upper > lower):
        raise ModelError("mean levels need an uncertain noise mean: every mean of this model's noise is known",
                         argument="mean_levels")
    lo, hi = lower - nominal, upper - nominal
    offsets, residual = [], np.zeros(lo.shape)
    for k in range(lo.shape[0]):
        axes = []
        for d in range(n):
            L = int(raw[d]) if hi[k, d] > lo[k, d] else 1
            if L == 1:
                axes.append(np.zeros(1))
                residual[k, d] = max(-lo[k, d], hi[k, d])
            else:
                step = (hi[k, d] - lo[k, d]) / L
                axes.append(lo[k, d] + (np.arange(L) + 0.5) * step)
                residual[k, d] = step / 2
        offsets.append(np.array(list(product(*axes)), dtype=float))
    residual = residual * (1 + _OUTWARD) + _ABSOLUTE
    return MeanLevels(tuple(int(c) for c in raw), tuple(offsets), residual)
