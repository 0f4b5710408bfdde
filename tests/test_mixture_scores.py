"""Scores of Gaussian-mixture forecasts (issue 15 item 3): K = 1 is the Gaussian bit for bit, the mixture NLL is
the closed form, and HDR coverage is calibrated when the truth is drawn from the forecast."""

import numpy as np
import pytest

from mairl.evaluate import hdr_statistic, mixture_density_nll, score_forecast, summarize
from mairl.types import GaussianForecast, GaussianMixtureForecast


def _gaussian(rng, n=4, h=6):
    mean = rng.normal(size=(n, h, 2))
    a = rng.normal(size=(n, h, 2, 2)) * 0.5
    return GaussianForecast(mean, a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2), 0.4)


def test_one_mode_mixture_scores_exactly_as_the_gaussian():
    rng = np.random.default_rng(0)
    g = _gaussian(rng)
    truth = rng.normal(size=g.mean.shape)
    a = score_forecast(g, truth, np.random.default_rng(5))
    b = score_forecast(GaussianMixtureForecast.from_gaussian(g), truth, np.random.default_rng(5))
    for field in ("error", "min_ade", "min_fde", "mahalanobis2", "nll", "min_ade_lattice", "min_fde_lattice"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_mixture_nll_is_minus_log_of_the_weighted_densities():
    mean = np.array([[[[0.0, 0.0]], [[3.0, 0.0]]]])  # (1, 2, 1, 2)
    cov = np.broadcast_to(np.diag([0.5, 2.0]), (1, 2, 1, 2, 2))
    f = GaussianMixtureForecast(np.array([[0.3, 0.7]]), mean, cov, 0.4)
    x = np.array([1.0, 0.5])

    def density(mu):
        d = x - mu
        return np.exp(-0.5 * (d[0] ** 2 / 0.5 + d[1] ** 2 / 2.0)) / (2 * np.pi * 1.0)

    expected = -np.log(0.3 * density(np.array([0.0, 0.0])) + 0.7 * density(np.array([3.0, 0.0])))
    np.testing.assert_allclose(mixture_density_nll(f, x[None, None, None]), [[[expected]]], rtol=1e-12)


def test_hdr_coverage_of_a_bimodal_mixture_is_calibrated():
    rng = np.random.default_rng(1)
    n, h = 300, 2
    mean = np.zeros((n, 2, h, 2))
    mean[:, 1, :, 0] = 2.5  # two overlapping modes
    cov = np.broadcast_to(np.diag([0.6, 0.3]), (n, 2, h, 2, 2)).copy()
    f = GaussianMixtureForecast(np.tile([0.35, 0.65], (n, 1)), mean, cov, 0.4)
    truth = f.sample(1, rng)[0]  # (N, H, 2): one draw from the forecast itself
    s = score_forecast(f, truth, rng)
    out = summarize(s)
    sigma = np.sqrt(0.9 * 0.1 / (n * h))
    assert abs(out["coverage_90"] - 0.9) < 5 * sigma + 0.02  # +0.02: the HDR mass is itself estimated
    assert abs(out["coverage_50"] - 0.5) < 5 * np.sqrt(0.25 / (n * h)) + 0.02
    # the mixture mean is what ADE scores
    np.testing.assert_allclose(s.error, np.linalg.norm(truth - f.mixture_mean(), axis=-1))


def test_hdr_statistic_of_two_equal_modes_is_the_mahalanobis_distance():
    rng = np.random.default_rng(2)
    g = _gaussian(rng, n=3, h=4)
    f = GaussianMixtureForecast(np.full((3, 2), 0.5), np.repeat(g.mean[:, None], 2, 1), np.repeat(g.cov[:, None], 2, 1),
                                0.4)
    truth = g.mean + rng.normal(size=g.mean.shape) * 0.7
    m2 = np.einsum("nhi,nhij,nhj->nh", truth - g.mean, np.linalg.inv(g.cov), truth - g.mean)
    mass = -np.expm1(-0.5 * hdr_statistic(f, truth, rng, n_samples=20000))
    np.testing.assert_allclose(mass, -np.expm1(-0.5 * m2), atol=0.02)  # chi2_2 cdf of d^2, 5 binomial sigma


@pytest.mark.parametrize("normals", ["independent", "lattice"])
def test_stratified_samples_give_each_mode_its_share_and_the_mode_its_spread(normals: str):
    from mairl.evaluate import stratified_samples

    w = np.array([[0.55, 0.3, 0.15], [0.05, 0.05, 0.9]])
    mean = np.zeros((2, 3, 4, 2))
    mean[:, :, :, 0] = np.array([0.0, 100.0, 200.0])[None, :, None]  # modes far apart: the sample tells its mode
    cov = np.broadcast_to(0.01 * np.eye(2), (2, 3, 4, 2, 2))
    f = GaussianMixtureForecast(w, mean, cov, 0.4)
    rng = np.random.default_rng(0)
    counts = np.zeros((2, 3))
    for _ in range(200):
        s = stratified_samples(f, 20, rng, normals=normals)  # (20, 2, 4, 2)
        mode = np.rint(s[:, :, 0, 0] / 100.0).astype(int)  # (20, 2)
        c = np.stack([np.bincount(mode[:, i], minlength=3) for i in range(2)])
        # systematic sampling: every mode gets floor or ceil of k w of the 20 samples
        assert np.all(c >= np.floor(20 * w)) and np.all(c <= np.ceil(20 * w))
        counts += c
    np.testing.assert_allclose(counts / counts.sum(axis=1, keepdims=True), w, atol=0.01)  # unbiased shares
    s = np.concatenate([stratified_samples(f, 20, rng, normals=normals) for _ in range(300)])  # (6000, 2, 4, 2)
    off = s[..., 0, :] - np.rint(s[..., 0, :] / 100.0) * 100.0 * np.array([1.0, 0.0])  # within its mode
    np.testing.assert_allclose(off.std(axis=0), 0.1, rtol=0.05)  # each mode's own spread (sd 0.1 m)
