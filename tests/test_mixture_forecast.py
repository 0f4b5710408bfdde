"""GaussianMixtureForecast: the K = 1 case is the Gaussian, moments follow the law of total variance, sampling
picks modes with their weights, and malformed inputs name the field."""

import numpy as np
import pytest

from mairl.types import GaussianForecast, GaussianMixtureForecast, as_mixture


def two_mode_forecast(w=0.25, spread=2.0, sigma=0.1):
    """One agent, two modes at y = +spread and y = -spread (3 steps), isotropic variance sigma^2."""
    h = 3
    mean = np.zeros((1, 2, h, 2))
    mean[0, :, :, 0] = np.arange(1, h + 1)
    mean[0, 0, :, 1], mean[0, 1, :, 1] = spread, -spread
    cov = np.broadcast_to(sigma**2 * np.eye(2), (1, 2, h, 2, 2)).copy()
    return GaussianMixtureForecast(np.array([[w, 1.0 - w]]), mean, cov, 0.4)


def test_k1_mixture_is_the_gaussian():
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(3, 5, 2))
    a = rng.normal(size=(3, 5, 2, 2))
    g = GaussianForecast(mean, a @ np.swapaxes(a, -1, -2), 0.4)
    m = as_mixture(g)
    assert m.n_modes == 1 and as_mixture(m) is m
    for other in (m.top_mode(), m.moment_matched()):
        np.testing.assert_allclose(other.mean, g.mean, atol=1e-15)
        np.testing.assert_allclose(other.cov, g.cov, atol=1e-15)
    # Same generator state -> the same draws up to the (K, N) mode draw that precedes them.
    s = m.sample(4, np.random.default_rng(1))
    assert s.shape == (4, 3, 5, 2)


def test_moments_follow_the_law_of_total_variance():
    w, spread, sigma = 0.25, 2.0, 0.1
    m = two_mode_forecast(w, spread, sigma)
    mu = m.mixture_mean()
    np.testing.assert_allclose(mu[0, :, 1], w * spread - (1 - w) * spread)
    mm = m.moment_matched()
    # Var(y) = sigma^2 + E[y^2] - E[y]^2 = sigma^2 + spread^2 - (2w - 1)^2 spread^2; x has only sigma^2.
    expect_yy = sigma**2 + spread**2 * (1.0 - (2 * w - 1) ** 2)
    np.testing.assert_allclose(mm.cov[0, :, 1, 1], expect_yy)
    np.testing.assert_allclose(mm.cov[0, :, 0, 0], sigma**2)
    np.testing.assert_allclose(mm.cov[0, :, 0, 1], 0.0, atol=1e-15)
    top = m.top_mode()  # weight 0.75 on the y = -spread mode
    np.testing.assert_allclose(top.mean[0, :, 1], -spread)


def test_sampling_picks_modes_with_their_weights():
    m = two_mode_forecast(w=0.25)
    s = m.sample(20000, np.random.default_rng(7))  # (K, 1, 3, 2)
    upper = np.mean(s[:, 0, 0, 1] > 0.0)
    # Binomial standard error sqrt(0.25 * 0.75 / 20000) = 0.003: 5 sigma is 0.015.
    assert abs(upper - 0.25) < 0.015
    # Within a mode, the sample is one trajectory: the same z at every step (isotropic, equal covariances).
    dev = s[:, 0, :, 1] - np.where(s[:, 0, :1, 1] > 0, 2.0, -2.0)
    np.testing.assert_allclose(dev[:, 0], dev[:, 2], atol=1e-12)


@pytest.mark.parametrize("field, kwargs", [
    ("weights", dict(weights=np.ones((1, 3)) / 3)),
    ("weights", dict(weights=np.array([[0.5, 0.6]]))),
    ("weights", dict(weights=np.array([[1.5, -0.5]]))),
    ("mean", dict(mean=np.zeros((1, 2, 3)))),
    ("cov", dict(cov=np.zeros((1, 2, 3, 2)))),
])
def test_malformed_mixture_names_the_field(field, kwargs):
    base = two_mode_forecast()
    args = dict(weights=base.weights, mean=base.mean, cov=base.cov, dt=base.dt) | kwargs
    with pytest.raises(ValueError, match=f"GaussianMixtureForecast.{field}"):
        GaussianMixtureForecast(**args)
