"""The fifth pass's development-study helpers (experiments/dev_goals.py, ``--study fifth``): time correlations of
the samples, the spatial-median point forecast, best-of-k draws and the per-mode mixture NLL, checked on cases with
known answers."""

from __future__ import annotations

import numpy as np

from experiments import dev_goals
from mairl.predictors.goals import mixture_nll


def ar1(h: int, rho: float) -> np.ndarray:
    idx = np.arange(h)
    return rho ** np.abs(idx[:, None] - idx[None])


def test_correlation_factor_reproduces_the_correlation_and_keeps_every_marginal_exact() -> None:
    corr = ar1(12, 0.8)
    a = dev_goals.correlation_factor(corr)
    np.testing.assert_allclose(a @ a.T, corr, atol=1e-10)
    for rank in (1, 2, 3):
        ar = dev_goals.correlation_factor(corr, rank)
        assert ar.shape == (12, rank)
        np.testing.assert_allclose(np.sum(ar * ar, axis=1), 1.0, atol=1e-12)  # unit variance at every step
    ones = dev_goals.correlation_factor(np.ones((6, 6)), 1)  # fully correlated: one pair shared by all steps
    np.testing.assert_allclose(np.abs(ones), 1.0, atol=1e-12)


def test_residual_correlation_recovers_a_known_time_correlation() -> None:
    rng = np.random.default_rng(3)
    h, n, rho = 8, 20000, 0.7
    corr = ar1(h, rho)
    scale = np.linspace(0.1, 1.0, h)
    cov = np.broadcast_to((scale ** 2)[None, :, None, None] * np.eye(2), (n, h, 2, 2)).copy()
    z = np.einsum("hj,njc->nhc", np.linalg.cholesky(corr), rng.standard_normal((n, h, 2)))
    mean = rng.normal(size=(n, 1, h, 2))
    truth = mean[:, 0] + scale[None, :, None] * z
    est = dev_goals.residual_correlation(np.ones((n, 1)), mean, cov, truth)
    np.testing.assert_allclose(np.diag(est), 1.0, atol=1e-12)
    np.testing.assert_allclose(est, corr, atol=0.02)


def test_geometric_median_is_the_mean_of_a_gaussian_and_the_heavier_of_two_narrow_modes() -> None:
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(3, 1, 4, 2))
    a = rng.normal(size=(3, 4, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)
    med = dev_goals.geometric_median(np.ones((3, 1)), mean, cov)
    np.testing.assert_allclose(med, mean[:, 0], atol=1e-9)  # a symmetric quadrature: the median is the centre
    # two far-apart, narrow modes: the spatial median (minimiser of the expected distance) sits at the heavier one,
    # while the mean lies between them
    means = np.zeros((1, 2, 3, 2))
    means[0, 1, :, 0] = 10.0
    w = np.array([[0.3, 0.7]])
    tiny = np.broadcast_to(1e-6 * np.eye(2), (1, 3, 2, 2)).copy()
    med2 = dev_goals.geometric_median(w, means, tiny, iters=200)
    np.testing.assert_allclose(med2[0, :, 0], 10.0, atol=1e-2)
    np.testing.assert_allclose(np.einsum("ak,akhi->ahi", w, means)[0, :, 0], 7.0)


def test_best_of_draws_finds_the_true_mode_and_mixture_nll_modes_matches_the_shared_covariance_case() -> None:
    h = 5
    means = np.zeros((1, 2, h, 2))
    means[0, 1, :, 1] = np.arange(1, h + 1)  # mode 1 walks along +y
    truth = means[:, 1].copy()
    cov = np.broadcast_to(1e-12 * np.eye(2), (1, 2, h, 2, 2)).copy()
    w = np.array([[0.5, 0.5]])
    for lattice in (False, True):
        a, f = dev_goals.best_of_draws(w, means, cov, truth, lattice=lattice)
        assert a < 1e-5 and f < 1e-5  # 20 draws at weight 0.5 miss mode 1 with probability 1e-6 (never here)
    a1, f1 = dev_goals.best_of_draws(np.array([[1.0, 0.0]]), means, cov, truth)
    np.testing.assert_allclose([a1, f1], [np.arange(1, h + 1).mean(), h], atol=1e-5)  # only mode 0 is drawn
    rng = np.random.default_rng(1)
    n, k = 4, 3
    wk = rng.dirichlet(np.ones(k), size=n)
    mk = rng.normal(size=(n, k, h, 2))
    b = rng.normal(size=(n, h, 2, 2))
    shared = b @ np.swapaxes(b, -1, -2) + 0.2 * np.eye(2)
    tr = rng.normal(size=(n, h, 2))
    np.testing.assert_allclose(dev_goals.mixture_nll_modes(wk, mk, np.repeat(shared[:, None], k, axis=1), tr),
                               mixture_nll(wk, mk, shared, tr).mean(), rtol=1e-10)
