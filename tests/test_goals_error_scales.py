"""The two-scale error mixture of ``mairl_goals`` (``GoalMixtureConfig.error_scales = 2``, fifth pass): the fit
recovers a known scale mixture, the forecast's weights sum to 1, its mean and moments are those of the one-scale
forecast with the mixture's mean scale, its samples are marginally exact, and it uses nothing after the present."""

from dataclasses import replace

import numpy as np
import pytest

from mairl.estimate import TrackFilter
from mairl.evaluate import independent_samples, scene_contexts
from mairl.goals import GoalPosterior
from mairl.predictors import ConstantVelocity, GoalMixturePredictor
from mairl.predictors.goals import GoalMixtureConfig, SelectionData, error_scale_nll, fit_error_scales
from tests.test_goals import _perturbed_after, _scene

PARAMS = np.array([2.0, 2.0, 1.0, 0.0, 0.0, 0.0, 0.0])


def _one_hypothesis_data(m2: np.ndarray) -> SelectionData:
    """Selection data of A agents with only the keep-going hypothesis and squared Mahalanobis distances m2 (A, H)
    under a unit covariance (log det 0)."""
    a, h = m2.shape
    return SelectionData(np.zeros((6, a, 0)), np.ones((a, 1), bool), np.ones(a, bool), m2[:, None],
                         np.zeros((a, h)), np.zeros((a, 1, h, 2)), np.arange(a))


def test_fit_recovers_a_known_two_scale_mixture():
    rng = np.random.default_rng(0)
    a, h, q, s1, s2 = 4000, 3, 0.3, 0.2, 3.0
    wide = rng.random((a, h)) < q
    e = rng.standard_normal((a, h, 2)) * np.sqrt(np.where(wide, s2, s1))[..., None]
    data = _one_hypothesis_data(np.sum(e * e, axis=-1))
    mix, nll, grad = fit_error_scales(PARAMS, data, 1.0)
    np.testing.assert_allclose(mix[:, 0].sum(), 1.0)
    np.testing.assert_allclose(mix, [[1 - q, s1], [q, s2]], rtol=0.08)
    assert np.linalg.norm(grad) < 1e-3
    # the NLL it reports is the objective at the result, below that of the best single scale (mean m2 / 2)
    one = np.mean(np.sum(e * e, axis=-1)) / 2
    x = np.array([np.log(one), np.log(one), 0.0])
    assert nll < error_scale_nll(x, PARAMS, data)


def test_two_scales_at_one_scale_reduce_to_the_gaussian_nll():
    rng = np.random.default_rng(1)
    m2 = rng.chisquare(2, size=(50, 4))
    data = _one_hypothesis_data(m2)
    s = 0.7
    x = np.array([np.log(s), np.log(s), 0.3])  # any q: both components the same Gaussian
    expected = np.mean(0.5 * m2 / s + np.log(s) + np.log(2 * np.pi))
    assert error_scale_nll(x, PARAMS, data) == pytest.approx(expected, rel=1e-12)


def _model(windows, mix=None):
    return GoalMixturePredictor(track=TrackFilter(), cv=ConstantVelocity().fit(windows),
                                weights=np.array([1.0, 0.1, 5.0]), goal_sets={},
                                posterior=GoalPosterior(kappa=4.0), cov_scale=0.5, error_mix=mix,
                                config=GoalMixtureConfig(error_scales=1 if mix is None else 2))


def test_forecast_with_error_mixture_keeps_the_mean_and_has_the_mean_scale_moments(tmp_path):
    windows = list(_scene(tmp_path))
    i = len(windows) - 15
    w = windows[i]
    ctx = scene_contexts(windows)[i]
    mix = np.array([[0.7, 0.2], [0.3, 2.5]])
    two = _model(windows, mix).predict_in_scene(w.observation, w.n_pred, np.random.default_rng(0), ctx)
    one = _model(windows).predict_in_scene(w.observation, w.n_pred, np.random.default_rng(0), ctx)
    assert two.n_modes == 2 * one.n_modes and one.n_modes > 1
    np.testing.assert_allclose(two.weights.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(two.weights.reshape(-1, one.n_modes, 2).sum(axis=2), one.weights, atol=1e-12)
    np.testing.assert_allclose(two.mixture_mean(), one.mixture_mean(), atol=1e-12)
    # law of total variance: the components share their mode's mean, so the moment-matched covariance is the
    # one-scale forecast's with the within-mode covariance scaled by E[s] / cov_scale
    mean_scale = float(mix[:, 0] @ mix[:, 1])
    scaled = replace(_model(windows), cov_scale=mean_scale)
    ref = scaled.predict_in_scene(w.observation, w.n_pred, np.random.default_rng(0), ctx).moment_matched()
    np.testing.assert_allclose(two.moment_matched().cov, ref.cov, rtol=1e-10, atol=1e-14)
    # samples are marginally exact: the empirical covariance of many draws at the last step matches the moments
    xs = independent_samples(two, 40000, np.random.default_rng(5))[:, 0, -1]  # agent 0, step H
    mm = two.moment_matched()
    np.testing.assert_allclose(xs.mean(axis=0), mm.mean[0, -1], atol=0.02 * np.sqrt(np.trace(mm.cov[0, -1])))
    np.testing.assert_allclose(np.cov(xs.T), mm.cov[0, -1], rtol=0.05, atol=0.02 * np.trace(mm.cov[0, -1]))


def test_forecast_with_error_mixture_does_not_depend_on_data_after_the_present(tmp_path):
    windows = list(_scene(tmp_path))
    i = len(windows) - 15
    w = windows[i]
    last = int(w.frame[w.n_obs - 1])
    perturbed = _perturbed_after(windows, last, np.random.default_rng(9))
    model = _model(windows, np.array([[0.6, 0.3], [0.4, 2.0]]))
    f1 = model.predict_in_scene(w.observation, w.n_pred, np.random.default_rng(0), scene_contexts(windows)[i])
    f2 = model.predict_in_scene(perturbed[i].observation, w.n_pred, np.random.default_rng(0),
                                scene_contexts(perturbed)[i])
    for a, b in ((f1.weights, f2.weights), (f1.mean, f2.mean), (f1.cov, f2.cov)):
        np.testing.assert_array_equal(a, b)


def test_error_scales_must_be_one_or_two():
    with pytest.raises(ValueError, match="error_scales"):
        GoalMixtureConfig(error_scales=3)
