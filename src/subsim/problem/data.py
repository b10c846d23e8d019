"""Θ learned from a CSV of observed transitions, for a problem file's ``[data]`` table (docs/method.md §9)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..data.identification import fit_linear_in_parameters, fit_noise_mixture, merge_boxes
from ..models.symbolic import SymbolicDynamics

__all__ = ["read_transitions", "learn_theta"]


def read_transitions(path: Path, states, inputs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x, u, x_next)`` from a CSV with a header naming every state, input and ``next_<state>``.

    Parameters
    ----------
    path : str or Path
        The CSV file: a header row, then one transition per row; the columns may come in
        any order and further columns are ignored.
    states : sequence of str
        The state names: the columns of ``x``, and with ``next_`` prepended those of ``x_next``.
    inputs : sequence of str
        The input names: the columns of ``u``.

    Returns
    -------
    x : ndarray of shape (N, n)
        The states, in the order of ``states``.
    u : ndarray of shape (N, m)
        The inputs, in the order of ``inputs``.
    x_next : ndarray of shape (N, n)
        The successor states.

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
    if header and header[0].startswith("#"):  # numpy.savetxt's header comes commented unless comments=""
        header[0] = header[0].lstrip("#").strip()
    wanted = list(states) + list(inputs) + [f"next_{s}" for s in states]
    missing = [c for c in wanted if c not in header]
    if missing:
        raise ValueError(f"the CSV {str(path)!r} has no column {missing[0]!r} (header: {header})")
    cols = [header.index(c) for c in wanted]
    values = []
    for line, r in enumerate(rows[1:], start=2):
        if not r:
            continue
        try:
            values.append([float(r[i]) for i in cols])
        except IndexError:
            raise ValueError(f"the CSV {str(path)!r}, row {line}, has {len(r)} entries; the header has "
                             f"{len(header)}") from None
        except ValueError:
            k, i = next((k, i) for k, i in enumerate(cols) if not _is_number(r[i]))
            raise ValueError(f"the CSV {str(path)!r}, row {line}, column {wanted[k]!r}: {r[i]!r} is not a "
                             "number") from None
    data = np.array(values, dtype=float)
    if not np.all(np.isfinite(data)):
        raise ValueError(f"the CSV {str(path)!r} has a NaN or infinite entry")
    n, m = len(states), len(inputs)
    return data[:, :n], data[:, n:n + m], data[:, n + m:]


def learn_theta(dynamics: SymbolicDynamics, x, u, x_next, *, confidence: float, max_components: int = 4,
                rng=0) -> tuple:
    """Θ over the dynamics' parameters and a Gaussian-mixture noise, learned from transitions.

    The dynamics must be linear in their parameters, ``f(x, u; θ) = f(x, u; 0) + Σ_j θ_j
    g_j(x, u)``, decided symbolically (every ``∂²f/∂θ_i∂θ_j`` is zero, products of two
    parameters included). The parameters get the least-squares box of
    :func:`~subsim.data.fit_linear_in_parameters` with a constant per state (the noise's
    mean need not be zero; the mixture's means carry it), the noise a mixture with
    diagonal covariances (what the separable grid operator needs) and bootstrap boxes on
    its weights and means (:func:`~subsim.data.fit_noise_mixture` given the fit, so every
    resample repeats the least squares; names ``w0, …`` and ``mu0_0, …``), each at level
    ``1 − α/2`` so that both hold together with confidence at least ``1 − α`` (Bonferroni).
    Which parts of that confidence are exact and which approximate is listed in
    ``info["confidence_parts"]`` (docs/soundness.md, "Θ learned from data").

    Parameters
    ----------
    dynamics : SymbolicDynamics
        The dynamics ``f(x, u; θ)``, linear in their parameters; with no parameters only the
        noise is learned.
    x : ndarray of shape (N, n)
        The states of the transitions.
    u : ndarray of shape (N, m)
        Their inputs.
    x_next : ndarray of shape (N, n)
        Their successor states, ``f(x, u; θ)`` plus the noise.
    confidence : float in (0, 1)
        Joint level ``1 − α`` of the parameter box and the noise box together.
    max_components : int, default 4
        Largest number of mixture components tried (chosen by BIC).
    rng : numpy.random.Generator or int or None, default 0
        Source of the mixture's EM initialisations and of the bootstrap resamples; the
        result is reproducible from a seed.

    Returns
    -------
    box : ParameterBox
    noise : ParametricMixture
    info : dict
        ``transitions``, ``confidence``, the two fits (level, whether approximate, the
        estimate and the intercept) and ``confidence_parts``.

    Raises
    ------
    ValueError
        If the dynamics are not linear in their parameters, or a parameter enters a state's
        equation as a constant (it cannot be told apart from the noise's mean).
    """
    names = list(dynamics.parameter_names)
    nonlinear = dynamics.nonlinear_parameters()
    if nonlinear:
        i, j = nonlinear[0]
        what = f"parameter {i!r} enters non-linearly" if i == j else f"the product of {i!r} and {j!r} appears"
        raise ValueError(f"the dynamics are not linear in their parameters ({what}: d²f/d{i}d{j} is not zero); "
                         "only linear-in-parameter dynamics can be learned from data")
    alpha = 1.0 - confidence
    zero = {k: 0.0 for k in names}
    base = dynamics(x, u, zero)
    features = np.empty(x.shape + (len(names),))
    for j, name in enumerate(names):
        features[:, :, j] = dynamics(x, u, {**zero, name: 1.0}) - base
    info = {"transitions": int(len(x)), "confidence": confidence}
    parts = []
    if names:
        lin = fit_linear_in_parameters(features, x_next - base, names=names, confidence=1 - alpha / 2)
        if not np.all(lin.intercept_fitted):
            state = dynamics.state_names[int(np.argmin(lin.intercept_fitted))]
            raise ValueError(f"a parameter enters the equation of {state!r} as a constant term, like the noise's "
                             "mean: from data only their sum is identifiable, so a box for the parameter would "
                             "not hold its true value; remove the constant parameter (the learned noise mean "
                             "carries the offset)")
        info["dynamics"] = {"level": 1 - alpha / 2, "approximate": bool(lin.approximate),
                            "estimate": lin.estimate, "intercept": lin.intercept.tolist(),
                            "diagnostics": lin.diagnostics}
        parts.append(
            "dynamics: simultaneous Student-t box (Bonferroni over the parameters), exact only for i.i.d. Gaussian "
            "residuals (one variance per state, or one for all where a parameter is shared) and transitions "
            "from independent initial states; "
            + ("these data reject that (a normality or equal-variance test at 5 %), so its level is asymptotic "
               "(central limit theorem), not exact" if lin.approximate else
               "these data did not reject it (which does not prove it)"))
        noise_data = lin
    else:
        noise_data = x_next - base
    # diagonal covariances: the grid operator is separable along the state axes (docs/method.md §4)
    mix = fit_noise_mixture(noise_data, max_components=max_components, rng=rng, confidence=1 - alpha / 2,
                            covariance="diag", bootstrap=500)
    info["noise"] = {"level": 1 - alpha / 2, "approximate": True, "components": int(mix.K),
                     "bic": {str(k): v for k, v in mix.bic.items()}}
    parts += [
        "noise weights and means: bootstrap (percentile and basic intervals joined)" + (" of the whole fit (least squares repeated on every "
                                                           "resample)" if names else "")
        + ", Bonferroni over the boxed quantities: approximate (asymptotic; measured coverage in "
          "docs/benchmarks.md)",
        f"noise components: K = {mix.K} chosen by BIC, an estimate; the box is conditional on it",
        "noise covariances: fixed at their estimates (diagonal), not boxed: the statement covers the true "
        "system only insofar as its covariances equal these",
        "the two boxes combine by Bonferroni (exact given each box's level)",
    ]
    info["confidence_parts"] = parts
    box = mix.box if not names else merge_boxes(lin.box, mix.box)
    return box, mix.parametric, info


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
