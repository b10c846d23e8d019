"""Θ learned from a CSV of observed transitions, for a problem file's ``[data]`` table (DESIGN §9)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..data.identification import fit_linear_in_parameters, fit_noise_mixture, merge_boxes
from ..models.symbolic import SymbolicDynamics

__all__ = ["read_transitions", "learn_theta"]


def read_transitions(path: Path, states, inputs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x, u, x_next)`` from a CSV with a header naming every state, input and ``next_<state>``.

    Raises
    ------
    ValueError
        If the file cannot be read, a column is missing, or an entry is not a finite number.
    """
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise ValueError(f"cannot read the CSV {str(path)!r}: {exc.strerror or exc}") from None
    if len(rows) < 2:
        raise ValueError(f"the CSV {str(path)!r} needs a header row and at least one transition")
    header = [h.strip() for h in rows[0]]
    wanted = list(states) + list(inputs) + [f"next_{s}" for s in states]
    missing = [c for c in wanted if c not in header]
    if missing:
        raise ValueError(f"the CSV {str(path)!r} has no column {missing[0]!r} (header: {header})")
    cols = [header.index(c) for c in wanted]
    try:
        data = np.array([[float(r[i]) for i in cols] for r in rows[1:] if r], dtype=float)
    except (ValueError, IndexError):
        raise ValueError(f"the CSV {str(path)!r} has an entry that is not a number") from None
    if not np.all(np.isfinite(data)):
        raise ValueError(f"the CSV {str(path)!r} has a NaN or infinite entry")
    n, m = len(states), len(inputs)
    return data[:, :n], data[:, n:n + m], data[:, n + m:]


def learn_theta(dynamics: SymbolicDynamics, x, u, x_next, *, confidence: float, max_components: int = 4,
                rng=0) -> tuple:
    """Θ over the dynamics' parameters and a Gaussian-mixture noise, learned from transitions.

    The dynamics must be linear in their parameters: ``f(x, u; θ) = f(x, u; 0) + Σ_j θ_j
    g_j(x, u)``, checked on the data (``f(2e_j) − 2f(e_j) + f(0) = 0``). The parameters get
    the least-squares box of :func:`~subsim.data.fit_linear_in_parameters`, the residuals a
    mixture with diagonal covariances (what the separable grid operator needs) and bootstrap boxes on weights and means (:func:`~subsim.data.fit_noise_mixture`,
    names ``w1, …`` and ``m1_0, …``), each at level ``1 − α/2`` so that both hold together
    with confidence at least ``1 − α`` (Bonferroni); the mixture's level is bootstrap-
    approximate (docs/soundness.md, "Θ learned from data").

    Returns
    -------
    box : ParameterBox
    noise : ParametricMixture
    info : dict
        ``transitions``, ``confidence``, the two fits' levels and whether each is approximate.
    """
    names = list(dynamics.parameter_names)
    alpha = 1.0 - confidence
    zero = {k: 0.0 for k in names}
    base = dynamics(x, u, zero)
    features = np.empty(x.shape + (len(names),))
    for j, name in enumerate(names):
        one = dynamics(x, u, {**zero, name: 1.0})
        two = dynamics(x, u, {**zero, name: 2.0})
        if not np.allclose(two - 2 * one + base, 0.0, atol=1e-9 * (1 + np.abs(base).max())):
            raise ValueError(f"the dynamics are not linear in parameter {name!r}; only linear-in-parameter "
                             "dynamics can be learned from data")
        features[:, :, j] = one - base
    info = {"transitions": int(len(x)), "confidence": confidence}
    if names:
        lin = fit_linear_in_parameters(features, x_next - base, names=names, confidence=1 - alpha / 2)
        residuals = lin.residuals
        info["dynamics"] = {"level": 1 - alpha / 2, "approximate": bool(lin.approximate),
                            "estimate": lin.estimate}
    else:
        lin, residuals = None, x_next - base
    # diagonal covariances: the grid operator is separable along the state axes (DESIGN §4)
    mix = fit_noise_mixture(residuals, max_components=max_components, rng=rng, confidence=1 - alpha / 2,
                            covariance="diag", bootstrap=500)
    info["noise"] = {"level": 1 - alpha / 2, "approximate": True, "components": int(mix.K)}
    box = mix.box if lin is None else merge_boxes(lin.box, mix.box)
    return box, mix.parametric, info
