r"""Learning Θ from data: least-squares dynamics and a Gaussian mixture for the noise (docs/method.md §9).

From observed transitions :math:`(x_t, u_t, x_{t+1})` of the true system, two fits give
the parameter set Θ of an :class:`~subsim.models.uncertain.UncertainSystem`:

1. :func:`fit_linear_in_parameters` estimates dynamics that are linear in the
   parameters, :math:`x_{t+1} = \Phi(x_t, u_t)\,\theta + c + e_t`, by ordinary least
   squares with a constant c per output (the noise's mean, which need not be zero) and
   returns a box that holds θ with confidence :math:`1 - \alpha_1`;
2. :func:`fit_noise_mixture` fits a Gaussian mixture to the noise samples
   :math:`x_{t+1} - \Phi\hat\theta` (number of components by BIC; the means carry c) and
   bootstraps a box over its weights and means, at level :math:`1 - \alpha_2`, repeating
   the least squares on every resample;
3. :func:`merge_boxes` joins the two boxes into one Θ. By the union bound both boxes
   hold at once with confidence at least :math:`1 - \alpha_1 - \alpha_2`
   (:func:`joint_confidence`), and that is the confidence the final statement carries:
   "with confidence :math:`1 - \alpha` over the data, :math:`P(\psi) \ge p`".

Only :func:`fit_noise_mixture` draws random numbers (EM initialisation and the
bootstrap); it takes ``rng``. The least-squares fit is deterministic.

Examples
--------
Data from :math:`x^+ = 0.9\,x + 0.5\,u + w` with bimodal noise, each box at level 0.975
so that Θ holds with confidence 0.95:

>>> import numpy as np
>>> from subsim import Box, GaussianMixture
>>> from subsim.models.symbolic import SymbolicDynamics
>>> from subsim.models.uncertain import UncertainSystem
>>> rng = np.random.default_rng(0)
>>> noise = GaussianMixture([0.5, 0.5], [[-0.3], [0.3]], [[0.01]])
>>> x, u = rng.uniform(-1, 1, 400), rng.uniform(-1, 1, 400)
>>> x_next = 0.9 * x + 0.5 * u + noise.sample(400, rng)[:, 0]
>>> lin = fit_linear_in_parameters(np.column_stack([x, u]), x_next, names=["a", "b"],
...                                confidence=0.975)
>>> lin.approximate          # bimodal residuals: the Student-t box is only approximate
True
>>> mix = fit_noise_mixture(lin, rng=1, confidence=0.975, bootstrap=400)
>>> mix.K
2
>>> theta = merge_boxes(lin.box, mix.box)
>>> theta.names
('a', 'b', 'w0', 'mu0_0', 'mu1_0')
>>> round(joint_confidence(lin.confidence, mix.confidence), 12)
0.95
>>> dynamics = SymbolicDynamics(["a*x + b*u"], ["x"], ["u"], ["a", "b"])
>>> system = UncertainSystem(dynamics, mix.parametric, Box([-1], [1]), Box([-1], [1]), theta)
>>> system.parameters.contains({"a": 0.9, "b": 0.5})
True
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from scipy import stats
from scipy.optimize import linear_sum_assignment
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture as SkMixture
from threadpoolctl import threadpool_limits

from .._validation import as_float_array, as_rng, check_positive_int, check_probability
from ..errors import ModelError
from ..models.noise import GaussianMixture
from ..models.parameters import ParameterBox
from ..models.uncertain import ParametricMixture

__all__ = [
    "LinearFit",
    "fit_linear_in_parameters",
    "MixtureFit",
    "fit_noise_mixture",
    "merge_boxes",
    "joint_confidence",
]

#: Level at which the residual diagnostics of :func:`fit_linear_in_parameters` reject
#: the Gaussian, equal-variance assumptions (and set ``LinearFit.approximate``).
DIAGNOSTIC_LEVEL = 0.05

#: Covariance structures of :func:`fit_noise_mixture`, mapped to scikit-learn's names.
_COVARIANCE_TYPES = {"shared": "tied", "diag": "diag", "full": "full"}


# ---------------------------------------------------------------------------------------
# Least squares for linear-in-parameter dynamics
# ---------------------------------------------------------------------------------------


class LinearFit:
    """Result of :func:`fit_linear_in_parameters`.

    Parameters
    ----------
    regressors : ndarray of shape (T·d, p + c)
        The stacked regressors, the parameters' columns first, then the intercepts (kept for
        :meth:`refit_noise`).
    targets : ndarray of shape (T·d,)
        The stacked targets (kept for :meth:`refit_noise`).

    Attributes
    ----------
    names : tuple of str
        Parameter names, in the order of the regressor columns.
    estimate : dict of str to float
        Least-squares estimate θ̂.
    box : ParameterBox
        Simultaneous confidence box for θ, nominal θ̂.
    residuals : ndarray of shape (T, d)
        ``targets - features @ θ̂ - intercept``: the least-squares residuals (mean 0 in
        every output with an intercept).
    intercept : ndarray of shape (d,)
        The fitted constant of each output (0 where none was fitted): the mean of the
        noise, which the mixture's means then carry.
    intercept_fitted : ndarray of bool of shape (d,)
        Which outputs got a constant; False where a parameter already spans it (that
        parameter's estimate then includes the noise mean of that output).
    confidence : float
        Level 1 − α of the box.
    covariance : ndarray of shape (p, p)
        Estimated covariance of θ̂ (the parameters' block of ``s² (XᵀX)⁻¹``, X the
        regressors with the intercept columns).
    residual_variance : ndarray of shape (d,)
        The residual variance of each output: ``RSS_i / (T − k_i)`` with k_i the output's
        own unknowns when every parameter enters one output only; otherwise the pooled
        ``RSS / (T·d − p − c)`` (c intercepts) for every output.
    dof : int
        Degrees of freedom of the Student-t quantiles (the smallest over the parameters).
    diagnostics : dict of str to float
        p-values of the residual checks: ``"normality"`` (Shapiro–Wilk on the residuals,
        each output scaled by its spread, D'Agostino–Pearson above 5000 of them) and, when
        a parameter is shared by several outputs (pooled variance), ``"equal_variance"``
        (Levene across outputs); NaN where a check cannot run.
    approximate : bool
        True when a diagnostic rejects its assumption at level
        :data:`DIAGNOSTIC_LEVEL`: the box's coverage is then only approximate.
        False means the data did not contradict the assumptions, not that they hold.
    """

    def __init__(self, *, names, estimate, box, residuals, intercept, intercept_fitted, confidence,
                 covariance, residual_variance, dof, diagnostics, regressors, targets):
        self.names = tuple(names)
        self.estimate = dict(estimate)
        self.box = box
        self.residuals = residuals
        self.intercept = intercept
        self.intercept_fitted = intercept_fitted
        self._regressors = regressors  # (T·d, p + c): the parameters' columns first
        self._targets = targets  # (T·d,)
        self.confidence = float(confidence)
        self.covariance = covariance
        self.residual_variance = np.asarray(residual_variance, dtype=float)
        self.dof = int(dof)
        self.diagnostics = dict(diagnostics)
        self.approximate = any(p < DIAGNOSTIC_LEVEL for p in self.diagnostics.values()
                               if np.isfinite(p))

    @property
    def noise_samples(self) -> np.ndarray:
        """``targets - features @ θ̂``, shape (T, d): the residuals with the intercept added back.

        Samples of the noise ``w`` at the estimate, its mean included: what the noise
        mixture is fitted to (:func:`fit_noise_mixture` takes the fit itself).
        """
        return self.residuals + self.intercept

    def refit_noise(self, rows: np.ndarray) -> np.ndarray:
        """The noise samples of the same fit made on the transitions ``rows`` (a resample).

        Least squares with the same regressors and intercepts on ``rows`` only, then
        ``targets - features @ θ*`` of those transitions, shape (len(rows), d). A bootstrap
        that refits the mixture to these covers the estimation error of θ̂ as well as the
        mixture's own (a pairs bootstrap of the whole fit).

        Parameters
        ----------
        rows : ndarray of int
            Indices of the transitions to refit on (with repetitions, for a bootstrap).
        """
        t, d = self.residuals.shape
        p = len(self.names)
        obs = (np.asarray(rows)[:, None] * d + np.arange(d)).ravel()
        X, y = self._regressors[obs], self._targets[obs]
        coef, _, rank, _ = np.linalg.lstsq(X, y, rcond=None)
        if rank < X.shape[1]:
            # a minimum-norm split between collinear columns would not be a refit of the same model
            raise ModelError(f"a resample of {len(rows)} transitions leaves the regressors collinear; the data "
                             "are too few or too little excited for a bootstrap of this fit", argument="rows")
        return (y - X[:, :p] @ coef[:p]).reshape(len(rows), d)

    @property
    def standard_errors(self) -> dict[str, float]:
        """Standard error of each estimate, ``sqrt(diag(covariance))``."""
        return dict(zip(self.names, np.sqrt(np.diag(self.covariance)).tolist()))

    def __repr__(self) -> str:
        t, d = self.residuals.shape
        flag = ", approximate" if self.approximate else ""
        return (f"LinearFit(p={len(self.names)}, T={t}, d={d}, confidence={self.confidence:g}"
                f"{flag}, {self.box!r})")


def fit_linear_in_parameters(features, targets, *, names: Sequence[str],
                             confidence: float = 0.95, intercept: bool = True) -> LinearFit:
    r"""Least-squares fit of linear-in-parameter dynamics, with a simultaneous confidence box.

    .. math::

        y_t = \Phi_t\,\theta + c + e_t, \qquad
        (\hat\theta, \hat c) = \arg\min \sum_t \lVert y_t - \Phi_t\theta - c\rVert_2^2, \qquad
        \Theta = \prod_{j=1}^{p}\Big[\hat\theta_j \pm
            t_{1-\alpha/(2p),\,Td-p-q}\; s\sqrt{[(X^\top X)^{-1}]_{jj}}\Big]

    with :math:`\Phi_t \in \mathbb R^{d\times p}` the regressors of transition t (one row
    per output dimension), c one constant per output (q of them), X all regressors with
    the constants' columns stacked, :math:`s^2 = \mathrm{RSS}/(Td-p-q)` and
    :math:`\alpha = 1 - \text{confidence}`. Each interval is the Student-t interval at
    level :math:`1 - \alpha/p`, so by Bonferroni all p hold at once with probability at
    least :math:`1 - \alpha`. The constants are not boxed: they are the noise's mean,
    which the noise mixture carries (docs/method.md §9). When every parameter enters one output
    only (each state's equation has parameters of its own, the usual case), each output
    is fitted with its own variance :math:`s_i^2` and degrees of freedom :math:`T - k_i`
    (the same estimate, since the stacked least squares then decouples), so the states'
    noise variances may differ; a parameter shared by several outputs needs the pooled
    :math:`s^2` above.

    Parameters
    ----------
    features : array_like of shape (T, d, p) or (T, p)
        Regressors :math:`\Phi(x_t, u_t)` of each transition and output; (T, p) is one
        output (d = 1). For ``x⁺ = a x + b u + w``: ``np.column_stack([x, u])``.
    targets : array_like of shape (T, d), or (T,) when d = 1
        Observed next states :math:`x_{t+1}` (minus any known part of the dynamics).
    names : sequence of str, length p
        Parameter names (identifiers, distinct), in column order.
    confidence : float in (0, 1), default 0.95
        Simultaneous level 1 − α of the box.
    intercept : bool, default True
        Fit a constant per output. Without it a noise with non-zero mean biases θ̂
        whenever the regressors are not centred, and the box misses the truth however
        much data there is. An output whose regressors already span the constant (a
        parameter k that enters as a constant term) gets none: k's estimate and box are
        then for k plus that output's noise mean (only the sum is identifiable), which
        describes the same system but not the same k (``intercept_fitted`` says where).

    Returns
    -------
    LinearFit
        Estimate, box (nominal = estimate), residuals (T, d), intercept (d,), diagnostics.

    Raises
    ------
    ModelError
        If the shapes disagree, an entry is NaN or infinite, the names are not p
        distinct identifiers, ``confidence`` is not in (0, 1), there are too few
        observations (T·d ≤ p), or the regressors are collinear so that some
        parameter is not identifiable.

    Notes
    -----
    The coverage is exact when, conditionally on the regressors, the residuals
    :math:`e_t` are i.i.d. Gaussian over time with mean 0, each output with its own
    variance where each parameter enters one output only, and with **one variance shared
    by all outputs** where a parameter is shared, and the regressors do not depend on the
    noise. Departures, and what they cost:

    - Non-Gaussian residuals, in particular a Gaussian *mixture* (the noise model of
      docs/method.md §2): θ̂ is still unbiased and the intervals are asymptotically valid
      (central limit theorem), but for finite T the coverage is only approximate.
      ``LinearFit.approximate`` flags residuals that a normality test rejects.
    - Different noise variances per output with a shared parameter: the pooled
      :math:`s^2` is wrong for each output and the coverage can be off in either
      direction; flagged by a Levene test. (Without shared parameters each output has
      its own variance and nothing is lost.)
    - Regressors from one trajectory (:math:`\Phi_t` contains :math:`x_t`, which
      depends on earlier noise): the intervals are asymptotically valid for stable
      dynamics, not exact. Transitions from independent initial states are exact.
    - Noise with a non-zero mean: without a constant regressor θ̂ is biased; with one
      (``intercept=True``, the default), the constant absorbs the noise mean, θ̂ is
      consistent, and ``noise_samples`` (residuals plus the constant) carry the mean
      to the noise mixture.

    The residuals are not the noise itself, :math:`\hat e = (I - H) e`; for T·d ≫ p
    the difference is small. See docs/method.md §9.

    Examples
    --------
    >>> rng = np.random.default_rng(3)
    >>> x, u = rng.uniform(-1, 1, 200), rng.uniform(-1, 1, 200)
    >>> y = 0.8 * x - 0.3 * u + 0.05 * rng.standard_normal(200)
    >>> fit = fit_linear_in_parameters(np.column_stack([x, u]), y, names=["a", "b"])
    >>> fit.box.contains({"a": 0.8, "b": -0.3})
    True

    Noise with mean 0.4 and regressors that are not centred: the intercept takes the mean.

    >>> x = rng.uniform(0, 2, 400)
    >>> y = 0.9 * x + 0.4 + 0.05 * rng.standard_normal(400)
    >>> fit = fit_linear_in_parameters(x[:, None], y, names=["a"])
    >>> fit.box.contains({"a": 0.9}), round(float(fit.intercept[0]), 1)
    (True, 0.4)
    """
    conf = check_probability(confidence, "confidence", open_low=True, open_high=True)
    phi = as_float_array(features, "features")
    if phi.ndim == 2:
        phi = phi[:, None, :]
    elif phi.ndim != 3:
        raise ModelError(
            f"features must have shape (T, d, p) or (T, p), but found shape {phi.shape}",
            argument="features",
        )
    t, d, p = phi.shape
    y = as_float_array(targets, "targets")
    if y.ndim == 1 and d == 1:
        y = y[:, None]
    if y.shape != (t, d):
        raise ModelError(
            f"Incompatible dimensions of targets; expected ({t}, {d}) to match features "
            f"of shape {phi.shape}, but found {y.shape}",
            argument="targets",
        )
    names = _check_names(names, p)
    n_obs = t * d
    if n_obs <= p:
        raise ModelError(
            f"too few samples: T·d = {t}·{d} = {n_obs} observations for p = {p} parameters; "
            f"least squares needs T·d > p to estimate the residual variance",
            argument="features",
        )

    design = phi.reshape(n_obs, p)
    obs = y.reshape(n_obs)
    fitted = _intercept_outputs(design, t, d) if intercept else []
    constants = np.zeros((n_obs, len(fitted)))
    for j, i in enumerate(fitted):
        constants[i::d, j] = 1.0
    full = np.hstack([design, constants])
    labels = list(names) + [f"the intercept of output {i}" for i in fitted]
    if n_obs <= full.shape[1]:
        raise ModelError(
            f"too few samples: T·d = {n_obs} observations for p = {p} parameters and "
            f"{len(fitted)} intercepts; least squares needs more observations than unknowns",
            argument="features",
        )
    u_mat, sing, vt = np.linalg.svd(full, full_matrices=False)
    tol = sing.max(initial=0.0) * max(n_obs, full.shape[1]) * np.finfo(float).eps
    if sing.min() <= tol:
        direction = vt[-1]
        involved = [n for n, c in zip(labels, direction) if abs(c) > 1e-3]
        raise ModelError(
            f"the regressors are collinear: {involved} are not identifiable from "
            f"these data (smallest singular value {sing.min():.3g}); excite the system "
            f"with more varied states and inputs, or fix one of the parameters",
            argument="features",
        )
    coef = vt.T @ ((u_mat.T @ obs) / sing)
    resid = obs - full @ coef
    theta = coef[:p]
    offset = np.zeros(d)
    offset[fitted] = coef[p:]
    blocks = _output_blocks(full, d)
    if blocks is None:
        # a parameter shared by several outputs: one pooled variance (flagged if they differ)
        dofs = np.full(p, n_obs - full.shape[1])
        s2 = np.full(d, float(resid @ resid) / dofs[0])
        cov = (s2[0] * (vt.T / sing**2) @ vt)[:p, :p]
    else:
        # each output has its own parameters: its own variance and degrees of freedom, so the
        # Student-t intervals stay exact when the states' noise variances differ
        dofs, s2, cov = np.zeros(p, dtype=int), np.zeros(d), np.zeros((p, p))
        for i, cols in enumerate(blocks):
            dof_i = t - len(cols)
            if dof_i < 1:
                raise ModelError(
                    f"too few samples: {t} transitions for the {len(cols)} unknowns of output {i}; least "
                    "squares needs more transitions than unknowns per output", argument="features")
            X_i, r_i = full[i::d][:, cols], resid[i::d]
            s2[i] = float(r_i @ r_i) / dof_i
            mine = [j for j in cols if j < p]
            inv = np.linalg.inv(X_i.T @ X_i)
            pos = [cols.index(j) for j in mine]
            cov[np.ix_(mine, mine)] = s2[i] * inv[np.ix_(pos, pos)]
            dofs[mine] = dof_i
    se = np.sqrt(np.diag(cov))
    alpha = 1.0 - conf
    q = stats.t.ppf(1.0 - alpha / (2 * p), dofs)
    lo, hi = theta - q * se, theta + q * se
    dof = int(dofs.min())
    estimate = dict(zip(names, theta.tolist()))
    box = ParameterBox({n: (a, b) for n, a, b in zip(names, lo.tolist(), hi.tolist())},
                       nominal=estimate)
    residuals = resid.reshape(t, d)
    cov = np.ascontiguousarray(cov)
    for arr in (residuals, cov, offset, full, obs):
        arr.setflags(write=False)
    return LinearFit(
        names=names, estimate=estimate, box=box, residuals=residuals, intercept=offset,
        intercept_fitted=np.isin(np.arange(d), fitted), confidence=conf,
        covariance=cov, residual_variance=s2, dof=dof,
        diagnostics=_diagnostics(residuals, pooled=blocks is None), regressors=full, targets=obs,
    )


def _output_blocks(full: np.ndarray, d: int) -> list[list[int]] | None:
    """The columns of each output if every column enters one output only, else None."""
    if d == 1:
        return [list(range(full.shape[1]))]
    touched = np.stack([np.any(full[i::d] != 0, axis=0) for i in range(d)])  # (d, columns)
    if np.any(touched.sum(axis=0) != 1):
        return None
    return [np.flatnonzero(touched[i]).tolist() for i in range(d)]


def _intercept_outputs(design: np.ndarray, t: int, d: int) -> list[int]:
    """The outputs that get a constant: those whose constant the regressors (and the constants
    chosen so far) do not span yet.

    Rows of ``design`` are ordered transition-major (output i of transition k is row k·d + i).
    Greedy, so that a parameter that enters several outputs as the same constant takes the
    place of one constant, not of none.
    """
    out, span = [], design
    for i in range(d):
        ind = np.zeros(t * d)
        ind[i::d] = 1.0
        coef = np.linalg.lstsq(span, ind, rcond=None)[0]
        if np.linalg.norm(ind - span @ coef) > 1e-8 * np.sqrt(t):
            out.append(i)
            span = np.column_stack([span, ind])
    return out


def _check_names(names, p: int) -> tuple[str, ...]:
    if isinstance(names, str):
        names = [names]
    names = tuple(names)
    if len(names) != p:
        raise ModelError(f"names must give one name per parameter: expected {p} but got "
                         f"{len(names)} ({list(names)})", argument="names")
    for n in names:
        if not isinstance(n, str) or not n.isidentifier():
            raise ModelError(f"parameter names must be identifiers, got {n!r}", argument="names")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ModelError(f"parameter names must be distinct; repeated: {dup}", argument="names")
    return names


def _diagnostics(residuals: np.ndarray, pooled: bool) -> dict[str, float]:
    """p-values of the normality check and, for a pooled variance over d > 1 outputs, the
    equal-variance check on the residuals (each output scaled by its own spread for the first,
    so that unequal variances do not read as non-normality)."""
    scale = residuals.std(axis=0)
    standard = (residuals / np.where(scale > 0, scale, 1.0)).ravel()
    out = {"normality": float("nan")}
    if standard.size >= 3 and np.ptp(standard) > 0:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if standard.size <= 5000:
                out["normality"] = float(stats.shapiro(standard).pvalue)
            else:
                out["normality"] = float(stats.normaltest(standard).pvalue)
    if pooled and residuals.shape[1] > 1:
        out["equal_variance"] = float("nan")
        if residuals.shape[0] >= 2 and np.ptp(residuals) > 0:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out["equal_variance"] = float(stats.levene(*residuals.T).pvalue)
    return out


# ---------------------------------------------------------------------------------------
# Gaussian mixture for the residuals, with bootstrap boxes
# ---------------------------------------------------------------------------------------


class MixtureFit:
    """Result of :func:`fit_noise_mixture`.

    Attributes
    ----------
    mixture : GaussianMixture
        Point estimate, components sorted by their means (first coordinate first).
    parametric : ParametricMixture
        The same mixture with weights named ``w{k}`` and mean coordinates ``mu{k}_{i}``
        (with the ``prefix`` given), covariances fixed at the estimate.
    box : ParameterBox
        Simultaneous bootstrap box over those names; nominal = the estimate (weights
        normalised to sum 1).
    K : int
        Number of components chosen by BIC.
    bic : dict of int to float
        BIC of each candidate K (lower is better).
    confidence : float
        Level 1 − α of the box.
    covariance : str
        ``"shared"``, ``"diag"`` or ``"full"``.
    weight_samples : ndarray of shape (B, K)
        Bootstrap weights, components aligned to the estimate's.
    mean_samples : ndarray of shape (B, K, n)
        Bootstrap means, aligned likewise.
    n_unconverged : int
        Bootstrap refits whose EM stopped at ``max_iter`` (they are still used).
    """

    def __init__(self, *, mixture, parametric, box, K, bic, confidence, covariance,
                 weight_samples, mean_samples, n_unconverged):
        self.mixture = mixture
        self.parametric = parametric
        self.box = box
        self.K = int(K)
        self.bic = dict(bic)
        self.confidence = float(confidence)
        self.covariance = covariance
        self.weight_samples = weight_samples
        self.mean_samples = mean_samples
        self.n_unconverged = int(n_unconverged)

    def __repr__(self) -> str:
        return (f"MixtureFit(K={self.K}, n={self.mixture.dim}, covariance={self.covariance!r}, "
                f"confidence={self.confidence:g}, bootstrap={self.weight_samples.shape[0]})")


def fit_noise_mixture(residuals, *, max_components: int = 4, rng=None, bootstrap: int = 200,
                      confidence: float = 0.95, covariance: str = "shared", prefix: str = "",
                      n_init: int = 3) -> MixtureFit:
    r"""Fit a Gaussian mixture to residuals (K by BIC) and bootstrap a box over weights and means.

    .. math:: e_t \sim \sum_{k=0}^{K-1} \pi_k\,\mathcal N(\mu_k, \Sigma_k)

    K is the candidate in ``1..max_components`` with the smallest BIC
    (:class:`sklearn.mixture.GaussianMixture`, ``n_init`` EM starts each). Then, B times,
    the residuals are resampled with replacement and the K-component mixture refitted,
    started from the point estimate; the refitted components are matched to the
    estimate's by a minimum-cost assignment of the means (Hungarian algorithm,
    :func:`scipy.optimize.linear_sum_assignment`, Mahalanobis distance in the average
    component covariance). Each weight and mean coordinate gets the percentile interval
    of its B aligned values at level :math:`1 - \alpha/m`, with m the number of boxed
    quantities (K − 1 weights, plus K·n mean coordinates), so that by Bonferroni the box is
    simultaneous at level :math:`1 - \alpha`. The weights lie on the simplex: the first
    K − 1 are parameters ``w0, …``, the last is ``1 − w0 − …`` (docs/method.md §9).

    Parameters
    ----------
    residuals : array_like of shape (N, n), or (N,) for n = 1, or LinearFit
        Samples of the noise; or a least-squares fit of the dynamics, whose
        ``noise_samples`` are then fitted and whose least squares every bootstrap
        resample repeats (``LinearFit.refit_noise``), so that the box also covers the
        error of the dynamics' estimate.
    max_components : int, default 4
        Largest K tried; candidates with at least as many free parameters as samples
        are skipped.
    rng : numpy.random.Generator or int or None
        Source of the EM initialisations and of the bootstrap resamples; the result is
        reproducible from a seed.
    bootstrap : int, default 200
        Number B of bootstrap refits. A warning says when B is too small for the
        Bonferroni-adjusted percentiles (B·α/(2m) < 1).
    confidence : float in (0, 1), default 0.95
        Simultaneous level 1 − α of the box.
    covariance : {"shared", "diag", "full"}, default "shared"
        One covariance for all components (scikit-learn's ``"tied"``; the homoscedastic
        mixture of docs/method.md §2), diagonal per component, or full per component.
    prefix : str, default ""
        Prepended to the parameter names (``"x1_"`` gives ``x1_w0``, ``x1_mu0_0``), so
        that boxes of several subsystems can be merged.
    n_init : int, default 3
        EM starts per candidate K in the selection.

    Returns
    -------
    MixtureFit
        Point estimate, parametric mixture, box, chosen K, BIC per K, bootstrap samples.

    Raises
    ------
    ModelError
        If ``residuals`` has the wrong shape or contains NaN or inf, there are too few
        samples for even one component, ``covariance`` is unknown, ``confidence`` is not
        in (0, 1), or ``max_components``, ``bootstrap`` or ``n_init`` is not a positive
        integer.

    Notes
    -----
    The box is approximate in several ways, and its level should be read as nominal:

    - the bootstrap is an asymptotic method; its coverage approaches 1 − α as N grows,
      and can fall short for small N or poorly separated components (overlapping
      components make the weights and means weakly identifiable, and the matching of
      components then ambiguous). Each interval is centred on the estimate with the
      half-width of the farther percentile (the union of the percentile and the basic
      bootstrap intervals), wider than either where the bootstrap distribution is skewed.
      With the percentile interval alone, for two well-separated 1-D components
      (π = (0.3, 0.7), μ = (−1, 1.5), σ = 0.3) the 95 % box held the truth in 92 % of 150
      data sets of N = 150 and 94 % at N = 600 (B = 200; 93 % at N = 150 with B = 1000);
    - the box is conditional on the chosen K, which is itself estimated;
    - the covariances are not boxed: they are fixed at the estimate, because the
      mixture coupling of docs/method.md §5.1 pairs components with equal covariances;
    - residuals of a least-squares fit stand in for the noise (see
      :func:`fit_linear_in_parameters`). Given the fit itself, the bootstrap resamples
      transitions and repeats the least squares before the mixture (a pairs
      bootstrap), so that the means' box includes the error of θ̂ and of the intercept;
      given only its residuals, it treats them as the noise and the box is too narrow
      by that error.

    The weights sum to 1 by construction, but the last one can be negative at a corner of
    the box: those points are no mixtures, and Θ's weights are the box cut by the simplex
    (the coupling's vertices are that polytope's,
    :meth:`~subsim.models.uncertain.ParametricMixture.weight_vertices`).

    Examples
    --------
    >>> gm = GaussianMixture([0.3, 0.7], [[-1.0], [1.5]], [[0.09]])
    >>> fit = fit_noise_mixture(gm.sample(500, rng=0), rng=0)
    >>> fit.K, fit.box.names
    (2, ('w0', 'mu0_0', 'mu1_0'))
    >>> fit.box.contains({"w0": 0.3, "mu0_0": -1.0, "mu1_0": 1.5})
    True
    """
    conf = check_probability(confidence, "confidence", open_low=True, open_high=True)
    k_max = check_positive_int(max_components, "max_components")
    n_boot = check_positive_int(bootstrap, "bootstrap")
    n_init = check_positive_int(n_init, "n_init")
    if not isinstance(covariance, str) or covariance not in _COVARIANCE_TYPES:
        raise ModelError(f"covariance must be one of {sorted(_COVARIANCE_TYPES)}, got {covariance!r}",
                         argument="covariance")
    if not isinstance(prefix, str) or (prefix and not prefix.isidentifier()):
        raise ModelError(f"prefix must be an identifier or empty, got {prefix!r}", argument="prefix")
    cov_type = _COVARIANCE_TYPES[covariance]
    refit = None
    if isinstance(residuals, LinearFit):
        refit, residuals = residuals.refit_noise, residuals.noise_samples
    data = as_float_array(residuals, "residuals")
    if data.ndim == 1:
        data = data[:, None]
    if data.ndim != 2 or data.shape[1] == 0:
        raise ModelError(f"residuals must have shape (N, n) or (N,), but found shape {data.shape}",
                         argument="residuals")
    n_samples, dim = data.shape
    candidates = [k for k in range(1, k_max + 1)
                  if _n_free_parameters(k, dim, cov_type) < n_samples and k <= n_samples]
    if not candidates:
        need = _n_free_parameters(1, dim, cov_type) + 1
        raise ModelError(
            f"too few samples: {n_samples} residuals of dimension {dim}; one Gaussian "
            f"component needs at least {need}", argument="residuals",
        )
    if np.all(np.ptp(data, axis=0) == 0):
        raise ModelError("residuals are all equal: there is no noise to fit", argument="residuals")
    gen = as_rng(rng)
    # The EM steps work on n×n matrices: multithreaded BLAS only adds overhead there
    # (several times slower on a busy machine), so the fits run single-threaded.
    with threadpool_limits(limits=1):
        return _fit_mixture(data, candidates, cov_type, covariance, conf, n_boot, n_init,
                            prefix, gen, refit)


#: EM's stopping tolerance on the change of the mean log-likelihood per sample. scikit-learn's
#: default (1e-3) stops EM on overlapping components well before the maximum: on 20 000 draws
#: of package delivery's noise the mean of the 0.2-weight component came out 0.02–0.03 too
#: close to the other one (3–4 standard errors), every seed the same way, so the bootstrap
#: boxes, centred on it, missed the truth.
EM_TOL = 1e-9
#: EM iterations allowed (about 20 suffice at EM_TOL on the shipped data).
EM_MAX_ITER = 5000


def _fit_mixture(data, candidates, cov_type, covariance, conf, n_boot, n_init, prefix,
                 gen, refit) -> MixtureFit:
    """Body of :func:`fit_noise_mixture`, on checked arguments."""
    n_samples, dim = data.shape

    # Model selection by BIC.
    fits, bic = {}, {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for k in candidates:
            model = SkMixture(n_components=k, covariance_type=cov_type, n_init=n_init,
                              random_state=_seed(gen), tol=EM_TOL, max_iter=EM_MAX_ITER)
            model.fit(data)
            fits[k], bic[k] = model, float(model.bic(data))
    k_best = min(bic, key=bic.get)
    best = fits[k_best]
    if not best.converged_:
        warnings.warn(f"EM did not converge for the chosen K = {k_best}; the estimate may be poor",
                      RuntimeWarning, stacklevel=3)

    # Point estimate, components in a canonical order (sorted by mean).
    order = np.lexsort(best.means_.T[::-1])
    w_hat = best.weights_[order] / best.weights_[order].sum()
    mu_hat = best.means_[order]
    prec_hat = best.precisions_ if cov_type == "tied" else best.precisions_[order]
    cov_hat = _full_covariances(best.covariances_, cov_type, k_best, dim, order)
    metric = np.linalg.inv(cov_hat.mean(axis=0))

    # Bootstrap, components aligned to the estimate by matching means.
    # the weights lie on the simplex: K − 1 of them are boxed, the last is one minus their sum
    m_boxed = (k_best - 1) + k_best * dim
    alpha = 1.0 - conf
    if n_samples * alpha / (2 * m_boxed) < 1:
        # the percentile interval at level α/(2m) sits beyond every sample of a smaller data set: the box
        # would be the bootstrap's range, not an interval at the confidence asked for
        raise ModelError(f"{n_samples} samples are too few for {m_boxed} Bonferroni-adjusted intervals at confidence "
                         f"{conf:g} (K = {k_best} components): they need at least {int(np.ceil(2 * m_boxed / alpha))} "
                         "(n α / (2 m) >= 1); give more transitions or ask for a lower confidence",
                         argument="residuals")
    if n_boot * alpha / (2 * m_boxed) < 1:
        warnings.warn(
            f"bootstrap = {n_boot} is too small for {m_boxed} Bonferroni-adjusted percentile "
            f"intervals at level {conf:g}: the box is the range of the bootstrap sample; use "
            f"bootstrap >= {int(np.ceil(2 * m_boxed / alpha))}",
            UserWarning, stacklevel=3,
        )
    w_samples = np.empty((n_boot, k_best))
    mu_samples = np.empty((n_boot, k_best, dim))
    n_unconverged = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for b in range(n_boot):
            rows = gen.integers(0, n_samples, n_samples)
            resample = data[rows] if refit is None else refit(rows)
            model = SkMixture(n_components=k_best, covariance_type=cov_type,
                              weights_init=w_hat, means_init=mu_hat, precisions_init=prec_hat,
                              init_params="random_from_data",  # overridden by the *_init
                              random_state=_seed(gen), tol=EM_TOL, max_iter=EM_MAX_ITER)
            model.fit(resample)
            n_unconverged += not model.converged_
            perm = _match_components(mu_hat, model.means_, metric)
            w_samples[b] = model.weights_[perm]
            mu_samples[b] = model.means_[perm]

    level = alpha / m_boxed
    w_lo, w_hi = _symmetric_interval(w_samples, w_hat, level)
    mu_lo, mu_hi = _symmetric_interval(mu_samples, mu_hat, level)
    w_lo, w_hi = np.clip(w_lo, 0.0, 1.0), np.clip(w_hi, 0.0, 1.0)
    if k_best == 1:
        w_lo = w_hi = w_hat = np.ones(1)

    free = [f"{prefix}w{k}" for k in range(k_best - 1)]
    w_names = free + (["1 - " + " - ".join(free)] if free else [1.0])
    mu_names = [[f"{prefix}mu{k}_{i}" for i in range(dim)] for k in range(k_best)]
    bounds = {n: (lo, hi) for n, lo, hi in zip(free, w_lo.tolist(), w_hi.tolist())}
    nominal = dict(zip(free, w_hat.tolist()))
    for k in range(k_best):
        for i, name in enumerate(mu_names[k]):
            bounds[name] = (float(mu_lo[k, i]), float(mu_hi[k, i]))
            nominal[name] = float(mu_hat[k, i])
    box = ParameterBox(bounds, nominal)
    shared = cov_hat[0] if cov_type == "tied" else cov_hat
    mixture = GaussianMixture(w_hat, mu_hat, shared)
    parametric = ParametricMixture(w_names, mu_names, shared)
    for arr in (w_samples, mu_samples):
        arr.setflags(write=False)
    return MixtureFit(
        mixture=mixture, parametric=parametric, box=box, K=k_best, bic=bic, confidence=conf,
        covariance=covariance, weight_samples=w_samples, mean_samples=mu_samples,
        n_unconverged=n_unconverged,
    )


def _symmetric_interval(samples: np.ndarray, estimate: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """``estimate ± r``, r the farther of the two percentiles ``level/2`` and ``1 − level/2`` of ``samples``.

    The union of the percentile interval and the basic one (its mirror image about the
    estimate): each is first-order right, and they err on opposite sides when the bootstrap
    distribution is skewed or off-centre, so the union keeps the better of the two (the
    coverage study of docs/benchmarks.md, "Θ learned from data").
    """
    lo, hi = np.quantile(samples, [level / 2, 1 - level / 2], axis=0)
    r = np.maximum(np.maximum(estimate - lo, hi - estimate), 0.0)
    return estimate - r, estimate + r


def _seed(gen: np.random.Generator) -> int:
    return int(gen.integers(0, 2**31 - 1))


def _n_free_parameters(k: int, n: int, cov_type: str) -> int:
    """Free parameters of a K-component mixture in n dimensions (as in the BIC)."""
    per_cov = {"full": k * n * (n + 1) // 2, "tied": n * (n + 1) // 2, "diag": k * n}[cov_type]
    return (k - 1) + k * n + per_cov


def _full_covariances(cov, cov_type: str, k: int, n: int, order) -> np.ndarray:
    """scikit-learn's ``covariances_`` as (K, n, n) matrices, in ``order``."""
    if cov_type == "tied":
        full = np.broadcast_to(cov, (k, n, n))
    elif cov_type == "diag":
        full = np.stack([np.diag(c) for c in cov])[order]
    else:
        full = np.asarray(cov)[order]
    full = 0.5 * (full + np.swapaxes(full, 1, 2))
    return np.array(full)


def _match_components(reference: np.ndarray, means: np.ndarray, metric: np.ndarray) -> np.ndarray:
    """Permutation ``perm`` with ``means[perm[k]]`` matched to ``reference[k]`` (Hungarian)."""
    diff = reference[:, None, :] - means[None, :, :]
    cost = np.einsum("kji,il,kjl->kj", diff, metric, diff)
    rows, cols = linear_sum_assignment(cost)
    perm = np.empty(reference.shape[0], dtype=int)
    perm[rows] = cols
    return perm


# ---------------------------------------------------------------------------------------
# Combining the fits
# ---------------------------------------------------------------------------------------


def merge_boxes(*boxes: ParameterBox) -> ParameterBox:
    """One parameter box over the parameters of several boxes (their Cartesian product).

    Parameters
    ----------
    *boxes : ParameterBox
        Boxes over disjoint sets of names, e.g. ``LinearFit.box`` and ``MixtureFit.box``.

    Returns
    -------
    ParameterBox
        Bounds and nominal values of all boxes, names in the order given.

    Raises
    ------
    ModelError
        If an argument is not a ParameterBox or two boxes share a parameter name.

    Notes
    -----
    If box i holds with confidence :math:`1 - \\alpha_i`, the product holds with
    confidence at least :math:`1 - \\sum_i \\alpha_i` (union bound), whether or not the
    fits are independent; see :func:`joint_confidence`.

    Examples
    --------
    >>> a = ParameterBox({"a": (0.8, 1.0)}, {"a": 0.9})
    >>> b = ParameterBox({"w0": (0.2, 0.4), "w1": (0.6, 0.8)}, {"w0": 0.3, "w1": 0.7})
    >>> merge_boxes(a, b).names
    ('a', 'w0', 'w1')
    """
    bounds, nominal, owner = {}, {}, {}
    for i, box in enumerate(boxes):
        if not isinstance(box, ParameterBox):
            raise ModelError(f"merge_boxes takes ParameterBox arguments; argument {i} is "
                             f"{type(box).__name__}", argument="boxes")
        dup = [n for n in box.names if n in owner]
        if dup:
            raise ModelError(
                f"parameter names {dup} appear in more than one box (boxes "
                f"{sorted({owner[n] for n in dup})} and {i}); rename them, e.g. with the "
                f"prefix of fit_noise_mixture", argument="boxes",
            )
        for n in box.names:
            owner[n] = i
            bounds[n] = (box.lower[n], box.upper[n])
            nominal[n] = box.nominal[n]
    return ParameterBox(bounds, nominal)


def joint_confidence(*levels: float) -> float:
    """Confidence that several confidence sets hold at once: ``1 - Σ (1 - level_i)``.

    The union (Bonferroni) bound, valid for dependent fits too; 0 if the levels are
    too low for it to say anything.

    Parameters
    ----------
    *levels : float
        Confidence levels of the individual sets.

    Examples
    --------
    >>> round(joint_confidence(0.975, 0.975), 12)
    0.95
    """
    alphas = [1.0 - check_probability(c, "levels") for c in levels]
    return max(0.0, 1.0 - sum(alphas))
