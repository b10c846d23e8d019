"""Gaussian-mixture noise ``w ~ Σ_k π_k N(μ_k, Σ_k)`` (paper Def. 1, docs/method.md §2)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import special, stats

from .._validation import as_float_array, as_rng
from ..errors import ModelError

__all__ = ["GaussianMixture"]

WEIGHT_TOLERANCE = 1e-9


class GaussianMixture:
    r"""Finite Gaussian mixture.

    .. math:: p(w) = \sum_{k=1}^K \pi_k \, \mathcal N(w \mid \mu_k, \Sigma_k)

    Parameters
    ----------
    weights : array_like of shape (K,)
        Mixing weights, non-negative, summing to 1 (tolerance 1e-9).
    means : array_like of shape (K, n)
        Component means.
    covariances : array_like of shape (K, n, n) or (n, n)
        Component covariances, symmetric positive definite; one (n, n) matrix
        is shared by all components (homoscedastic mixture).

    Raises
    ------
    ModelError
        If the weights do not sum to 1, a covariance is not symmetric positive
        definite, or the shapes disagree.

    Examples
    --------
    >>> gm = GaussianMixture([0.8, 0.2], [[0, 0.8], [-0.8, -0.8]], 0.2 * np.eye(2))
    >>> gm.n_components, gm.dim, gm.is_homoscedastic
    (2, 2, True)
    """

    def __init__(self, weights: Sequence[float], means, covariances):
        w = as_float_array(weights, "weights", ndim=1)
        k = w.size
        if k == 0:
            raise ModelError("weights must hold at least one component", argument="weights")
        if np.any(w < 0):
            raise ModelError(f"weights must be non-negative, got {w.tolist()}", argument="weights")
        if abs(w.sum() - 1.0) > WEIGHT_TOLERANCE:
            raise ModelError(
                f"weights should be normalized, but got sum(weights) = {w.sum():.12g}",
                argument="weights",
            )
        mu = as_float_array(means, "means", ndim=2)
        if mu.shape[0] != k:
            raise ModelError(
                f"Incompatible dimensions of means; expected ({k}, n) but found {mu.shape}",
                argument="means",
            )
        n = mu.shape[1]
        cov = as_float_array(covariances, "covariances")
        if cov.shape == (n, n):
            cov = np.broadcast_to(cov, (k, n, n))
        if cov.shape != (k, n, n):
            raise ModelError(
                f"Incompatible dimensions of covariances; expected ({k}, {n}, {n}) or ({n}, {n}) "
                f"but found {cov.shape}",
                argument="covariances",
            )
        chol = np.empty_like(cov)
        for i, c in enumerate(cov):
            if not np.allclose(c, c.T, rtol=1e-10, atol=1e-12):
                raise ModelError(f"covariance of component {i} is not symmetric", argument="covariances")
            try:
                chol[i] = np.linalg.cholesky(c)
            except np.linalg.LinAlgError:
                eig = np.linalg.eigvalsh(c).min()
                raise ModelError(
                    f"covariance of component {i} is not positive definite "
                    f"(smallest eigenvalue {eig:.3g})",
                    argument="covariances",
                ) from None
        self.weights = w
        self.means = mu
        self.covariances = np.array(cov)
        self.covariances.setflags(write=False)
        self.cholesky = chol
        self.cholesky.setflags(write=False)

    @classmethod
    def from_gains(cls, weights, means, gains) -> "GaussianMixture":
        """Build a mixture whose covariances are ``G G^T`` for noise gains ``G``.

        The paper's Σ̄ matrices are noise gains (standard deviations), docs/method.md §10.

        Parameters
        ----------
        weights : array_like of shape (K,)
            Component weights.
        means : array_like of shape (K, n)
            Component means.
        gains : array_like of shape (K, n, n) or (n, n)
            Noise gain G of each component (one for all).
        """
        g = np.asarray(gains, dtype=float)
        cov = g @ np.swapaxes(g, -1, -2)
        return cls(weights, means, cov)

    @property
    def n_components(self) -> int:
        return self.weights.size

    @property
    def dim(self) -> int:
        return self.means.shape[1]

    @property
    def is_homoscedastic(self) -> bool:
        """Whether all components share one covariance."""
        return bool(np.all(self.covariances == self.covariances[0]))

    @property
    def is_diagonal(self) -> bool:
        """Whether every covariance is diagonal (the separable grid operator needs it)."""
        off = self.covariances * (1 - np.eye(self.dim))
        return bool(np.all(off == 0))

    @property
    def stds(self) -> np.ndarray:
        """Per-component standard deviations along the axes, shape (K, n)."""
        return np.sqrt(np.diagonal(self.covariances, axis1=1, axis2=2))

    def sample(self, size: int, rng=None) -> np.ndarray:
        """Draw ``size`` samples, array of shape (size, n).

        Parameters
        ----------
        size : int
            Number of samples.
        rng : numpy.random.Generator or int, optional
            Random source or seed.
        """
        rng = as_rng(rng)
        comp = rng.choice(self.n_components, size=size, p=self.weights / self.weights.sum())
        z = rng.standard_normal((size, self.dim))
        return self.means[comp] + np.einsum("sij,sj->si", self.cholesky[comp], z)

    def pdf(self, x) -> np.ndarray:
        """Density at points ``x`` of shape (..., n).

        Parameters
        ----------
        x : array_like of shape (..., n)
            Points.
        """
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape[:-1])
        for pi, mu, cov in zip(self.weights, self.means, self.covariances):
            out += pi * stats.multivariate_normal(mu, cov).pdf(x).reshape(out.shape)
        return out

    def box_probability(self, lower, upper) -> np.ndarray:
        """Probability of the boxes ``[lower, upper]`` (arrays of shape (..., n)).

        Exact products of 1-D normal CDFs for diagonal covariances; otherwise
        scipy's multivariate normal CDF (numerical, per box).

        Parameters
        ----------
        lower, upper : array_like of shape (..., n)
            Corners of the boxes.
        """
        lo = np.asarray(lower, dtype=float)
        hi = np.asarray(upper, dtype=float)
        lo, hi = np.broadcast_arrays(lo, hi)
        if self.is_diagonal:
            out = np.zeros(lo.shape[:-1])
            for pi, mu, sd in zip(self.weights, self.means, self.stds):
                a = (lo - mu) / sd
                b = (hi - mu) / sd
                out += pi * np.prod(special.ndtr(b) - special.ndtr(a), axis=-1)
            return out
        flat_lo = lo.reshape(-1, self.dim)
        flat_hi = hi.reshape(-1, self.dim)
        out = np.zeros(flat_lo.shape[0])
        for pi, mu, cov in zip(self.weights, self.means, self.covariances):
            dist = stats.multivariate_normal(mu, cov)
            out += pi * np.array([dist.cdf(h, lower_limit=l) for l, h in zip(flat_lo, flat_hi)])
        return out.reshape(lo.shape[:-1])

    def with_means(self, means) -> "GaussianMixture":
        """Same weights and covariances, new means.

        Parameters
        ----------
        means : array_like of shape (K, n)
            The new component means.
        """
        return GaussianMixture(self.weights, means, self.covariances)

    def to_dict(self) -> dict:
        return {
            "weights": self.weights.tolist(),
            "means": self.means.tolist(),
            "covariances": self.covariances.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "GaussianMixture":
        """Rebuild from the output of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            The output of :meth:`to_dict`.
        """
        return cls(data["weights"], data["means"], data["covariances"])

    def __repr__(self) -> str:
        kind = "homoscedastic" if self.is_homoscedastic else "heteroscedastic"
        return f"GaussianMixture(K={self.n_components}, n={self.dim}, {kind})"
