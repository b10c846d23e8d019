import numpy as np
import pytest
from scipy import integrate

from subsim import GaussianMixture
from subsim.errors import ModelError


@pytest.mark.parametrize(
    "weights, means, covs, match",
    [
        ([0.5, 0.4], [[0.0], [1.0]], [[1.0]], r"normalized, but got sum\(weights\) = 0.9"),
        ([1.2, -0.2], [[0.0], [1.0]], [[1.0]], "non-negative"),
        ([1.0], [[0.0, 0.0]], [[1.0, 2.0], [2.0, 1.0]], "not positive definite"),
        ([1.0], [[0.0, 0.0]], [[1.0, 0.1], [0.0, 1.0]], "not symmetric"),
        ([1.0], [[0.0, 0.0]], np.eye(3), "Incompatible dimensions of covariances"),
        ([0.5, 0.5], [[0.0, 0.0]], np.eye(2), "Incompatible dimensions of means"),
        ([1.0], [[np.nan]], [[1.0]], "finite"),
        ([], np.zeros((0, 1)), [[1.0]], "at least one"),
    ],
)
def test_constructor_invalid(weights, means, covs, match):
    with pytest.raises(ModelError, match=match):
        GaussianMixture(weights, means, covs)


@pytest.mark.slow
def test_pdf_integrates_to_one_and_box_probability_matches_quadrature():
    gm = GaussianMixture([0.3, 0.7], [[0.5, -0.2], [-0.4, 0.3]],
                         [[[0.2, 0.05], [0.05, 0.1]], [[0.1, 0.0], [0.0, 0.3]]])
    f = lambda y, x: gm.pdf(np.array([x, y]))
    total, _ = integrate.dblquad(f, -6, 6, -6, 6, epsabs=1e-10)
    assert total == pytest.approx(1.0, abs=1e-7)
    box, _ = integrate.dblquad(f, -0.3, 0.8, -1.0, 0.4, epsabs=1e-10)
    assert gm.box_probability([-0.3, -1.0], [0.8, 0.4]) == pytest.approx(box, abs=1e-5)


def test_diagonal_box_probability_matches_quadrature():
    gm = GaussianMixture([0.8, 0.2], [[0, 0.8], [-0.8, -0.8]], 0.2 * np.eye(2))
    f = lambda y, x: gm.pdf(np.array([x, y]))
    box, _ = integrate.dblquad(f, -0.5, 0.2, 0.1, 1.3, epsabs=1e-12)
    assert gm.box_probability([-0.5, 0.1], [0.2, 1.3]) == pytest.approx(box, rel=1e-8)


def test_sampling_moments_and_reproducibility():
    gm = GaussianMixture.from_gains([0.3, 0.7], [[0.1, 0.0], [0.0, 0.0]], np.diag([0.05, 0.025]))
    a = gm.sample(200_000, rng=5)
    assert np.array_equal(a, gm.sample(200_000, rng=5))
    mean = gm.weights @ gm.means
    assert np.allclose(a.mean(axis=0), mean, atol=4 * 0.06 / np.sqrt(200_000) * 10)
    assert np.allclose(gm.covariances[0], np.diag([0.05**2, 0.025**2]))
    assert gm.is_homoscedastic and gm.is_diagonal


def test_round_trip():
    gm = GaussianMixture([0.5, 0.5], [[0.0], [1.0]], [[[1.0]], [[2.0]]])
    back = GaussianMixture.from_dict(gm.to_dict())
    assert np.array_equal(back.covariances, gm.covariances) and not back.is_homoscedastic
