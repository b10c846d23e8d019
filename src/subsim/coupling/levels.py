r"""Levels of Θ: uncertain noise means and dynamics parameters taken one-sidedly (docs/method.md §5.9).

A relation that moves a noise mean's deviation ``μ_k(θ) − μ̂_k`` into the error box pays it on
both sides of every region: the box grows by its bound at every step, whichever way the mean
lies. With levels, the abstraction's component k may take any of L mean levels
``μ̂_k + ℓ`` at every step and the synthesis takes the worst (:class:`~subsim.abstraction.operator.TransitionOperator`
with ``mean_offsets``); the relation couples the true component with the level nearest to its
mean, so the box carries only the distance to that level, at most half the level spacing.

Dynamics parameters the same way (:func:`parameter_levels`): Θ is split into sub-boxes, the
abstraction's successor mean may be ``f(x̂, û; θ_ℓ)`` at the centre of any of them (the worst
at every step), and the relation couples a true θ with the centre of its own sub-box, so the
boxes carry ``f(x̂, û; θ) − f(x̂, û; θ_ℓ)`` over that sub-box only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import product

import numpy as np

from ..errors import ModelError
from ..models.parameters import ParameterBox
from ..models.uncertain import UncertainSystem

__all__ = ["MeanLevels", "mean_levels", "ParameterLevels", "parameter_levels", "auto_parameter_levels",
           "set_mean_levels", "set_parameter_levels"]

#: The most dynamics levels (sub-boxes of Θ) one abstraction may be robust over: each is one
#: more gather index of cells × inputs.
MAX_PARAMETER_LEVELS = 64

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
    raw = np.ravel(np.asarray(counts, dtype=object)).tolist()  # numpy integers as ints, one int for every axis
    raw = raw * n if np.ndim(counts) == 0 else raw
    if len(raw) != n or not all(isinstance(c, (int, np.integer)) and not isinstance(c, bool) and c >= 1
                                for c in raw):
        raise ModelError(f"mean_levels must be a positive integer or one per state axis ({n}), got {counts!r}",
                         argument="mean_levels")
    box, noise = model.parameters, model.noise
    nominal = noise.means_at(box.nominal)

    def bound(side: dict) -> np.ndarray:
        return np.array([[side[e] if isinstance(e, str) else e for e in row] for row in noise.means], float)
    lower, upper = bound(box.lower), bound(box.upper)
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


@dataclass(frozen=True, eq=False)
class ParameterLevels:
    """Sub-boxes of Θ over some dynamics parameters, and their centres, for an abstraction robust over them.

    Attributes
    ----------
    counts : dict of str to int
        Parts per split parameter.
    points : tuple of dict of str to float
        θ_ℓ, the centre of each sub-box (the parameters not split at their nominal values).
    boxes : tuple of ParameterBox
        Θ_ℓ, each with nominal θ_ℓ (the parameters not split keep their intervals in Θ).
    """

    counts: dict
    points: tuple
    boxes: tuple

    @property
    def n_levels(self) -> int:
        """Sub-boxes of Θ (successor means per input)."""
        return len(self.points)


def parameter_levels(model: UncertainSystem, counts: Mapping[str, int]) -> ParameterLevels:
    """Split Θ into equal sub-boxes along the named dynamics parameters.

    Parameters
    ----------
    model : UncertainSystem
    counts : mapping of str to int
        Parts per parameter: an uncertain parameter of Θ that the dynamics use and the noise
        does not (levels of noise means are :func:`mean_levels`).

    Returns
    -------
    ParameterLevels
        ``Π counts`` sub-boxes, at most :data:`MAX_PARAMETER_LEVELS`.

    Raises
    ------
    ModelError
        If the model is not uncertain, a name is not such a parameter, a count is not a
        positive integer, or there are too many sub-boxes.

    Notes
    -----
    docs/method.md §5.9. Every θ ∈ Θ lies in one of the sub-boxes (they cover Θ), so the
    relation of the sub-box containing θ applies to it.
    """
    if not isinstance(model, UncertainSystem):
        raise ModelError("parameter levels are for an uncertain model (its parameters ranging over Θ)",
                         argument="model")
    box = model.parameters
    if not isinstance(counts, Mapping) or not counts:
        raise ModelError("parameter_levels must map parameter names to counts, e.g. {'c': 3}",
                         argument="parameter_levels")
    noise = model.noise.parameter_names
    for name, count in counts.items():
        if name not in box.uncertain or name not in model.dynamics.parameter_names or name in noise:
            raise ModelError(f"parameter_levels names {name!r}, which is not an uncertain parameter of the dynamics "
                             f"alone (the dynamics' uncertain ones: "
                             f"{sorted(set(box.uncertain) & set(model.dynamics.parameter_names) - noise)})",
                             argument="parameter_levels")
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
            raise ModelError(f"parameter_levels[{name!r}] must be a positive integer, got {count!r}",
                             argument="parameter_levels")
    total = int(np.prod([int(c) for c in counts.values()]))
    if total > MAX_PARAMETER_LEVELS:
        raise ModelError(f"parameter_levels make {total} sub-boxes of Θ, more than {MAX_PARAMETER_LEVELS}: each "
                         "is one more gather index of cells x inputs", argument="parameter_levels")
    names = list(counts)
    parts = []
    for name in names:
        lo, hi, L = box.lower[name], box.upper[name], int(counts[name])
        edges = lo + (hi - lo) * np.arange(L + 1) / L
        edges[-1] = hi
        parts.append([(float(edges[j]), float(edges[j + 1])) for j in range(L)])
    points, boxes = [], []
    for combo in product(*parts):
        bounds = {n: (box.lower[n], box.upper[n]) for n in box.names}
        centre = dict(box.nominal)
        for name, (lo, hi) in zip(names, combo):
            bounds[name] = (lo, hi)
            centre[name] = 0.5 * (lo + hi)
        points.append(centre)
        boxes.append(ParameterBox(bounds, centre))
    return ParameterLevels({n: int(c) for n, c in counts.items()}, tuple(points), tuple(boxes))


#: Sub-boxes of Θ that ``parameter_levels = "auto"`` splits one uncertain dynamics parameter into
#: (each is one more gather of cells × inputs per step); with several parameters, two each for
#: up to three of them.
AUTO_PARAMETER_LEVELS = 6


def auto_parameter_levels(model) -> dict | None:
    """The counts of ``parameter_levels = "auto"``: :data:`AUTO_PARAMETER_LEVELS` parts of a single uncertain
    dynamics parameter, or two parts of each of the first three; None for a model without one.

    Parameters
    ----------
    model : System or UncertainSystem
    """
    if not isinstance(model, UncertainSystem):
        return None
    noise = model.noise.parameter_names
    names = [n for n in model.parameters.uncertain if n in model.dynamics.parameter_names and n not in noise]
    if not names:
        return None
    return {names[0]: AUTO_PARAMETER_LEVELS} if len(names) == 1 else {n: 2 for n in names[:3]}


def set_mean_levels(model, counts) -> MeanLevels | None:
    """:func:`mean_levels` of one uncertainty set (None where its noise means are all known, or without counts).

    Parameters
    ----------
    model : System or UncertainSystem
        The model over one set (a tight set may fix a mean another set leaves open).
    counts : int, sequence of int, or None

    Returns
    -------
    MeanLevels or None
    """
    if counts is None or not isinstance(model, UncertainSystem):
        return None
    box = model.parameters
    uncertain = {e for row in model.noise.means for e in row if isinstance(e, str) and e in box.uncertain}
    return mean_levels(model, counts) if uncertain else None


def set_parameter_levels(model, counts: Mapping[str, int] | None) -> ParameterLevels | None:
    """:func:`parameter_levels` of one uncertainty set, over the named parameters it leaves uncertain (None
    where it leaves none, or without counts).

    Parameters
    ----------
    model : System or UncertainSystem
        The model over one set (a tight set may fix a parameter another set leaves open).
    counts : mapping of str to int, or None

    Returns
    -------
    ParameterLevels or None
    """
    if not counts or not isinstance(model, UncertainSystem):
        return None
    kept = {n: c for n, c in counts.items() if n in model.parameters.uncertain}
    return parameter_levels(model, kept) if kept else None
