"""The robust posterior fit of ``mairl_goals`` (``GoalMixtureConfig.posterior_errors = 'two_scale'``, seventh pass):
fitted jointly with a two-scale error mixture it recovers a known goal share from heavy-tailed errors, the one
covariance scale refitted with that posterior held is the closed-form maximum-likelihood scale, and the predictor
reports both fits."""

from dataclasses import replace

import numpy as np
import pytest

from mairl.predictors.goals import (
    GoalMixtureConfig,
    SelectionData,
    error_scale_nll,
    fit_cov_scale,
    fit_posterior_two_scale,
    posterior_log_weights,
)
from tests.test_goals import _scene

START = np.array([2.0, 2.0, 1.0, 0.0, 0.0, 0.0, 0.0])


def _two_hypothesis_data(rng, a: int, h: int, p_keep: float, q: float, s1: float, s2: float, gap: float):
    """A moving agents, each with two hypotheses (keep going, one goal) whose modes lie ``gap`` apart along x at
    every step, unit covariance (log det 0), no posterior terms (so the keep-going probability is
    sigmoid(kappa + kappa_last + keep_bias)). Each truth follows its agent's hypothesis (keep going with probability
    p_keep) plus a two-scale error: variance s1 per axis with probability 1 - q, s2 with q, drawn per step."""
    keep = rng.random(a) < p_keep
    wide = rng.random((a, h)) < q
    err = rng.standard_normal((a, h, 2)) * np.sqrt(np.where(wide, s2, s1))[..., None]
    modes = np.zeros((a, 2, h, 2))
    modes[:, 1, :, 0] = gap
    truth = np.where(keep[:, None, None], modes[:, 0], modes[:, 1]) + err
    resid = truth[:, None] - modes
    return SelectionData(np.zeros((6, a, 1)), np.ones((a, 2), bool), np.ones(a, bool),
                         np.sum(resid * resid, axis=-1), np.zeros((a, h)), resid, np.arange(a))


def test_robust_fit_recovers_the_goal_share_and_the_error_mixture():
    rng = np.random.default_rng(3)
    p_keep, q, s1, s2 = 0.7, 0.25, 0.05, 3.0
    data = _two_hypothesis_data(rng, 3000, 4, p_keep, q, s1, s2, gap=3.0)
    params, mix, nll, grad = fit_posterior_two_scale(START, data, 1.0)
    assert params.shape == (7,) and mix.shape == (2, 2)
    p = np.exp(posterior_log_weights(params, data))[0, 0]
    assert p == pytest.approx(p_keep, abs=0.03)
    np.testing.assert_allclose(mix, [[1 - q, s1], [q, s2]], rtol=0.1)
    assert np.linalg.norm(grad) < 1e-3
    # the reported NLL is the joint objective at the result, and no higher than at the start it refines
    x = np.concatenate([params, np.log(mix[:, 1]), [np.log(mix[1, 0] / mix[0, 0])]])
    assert nll == pytest.approx(error_scale_nll(x[7:], x[:7], data), rel=1e-12)
    x0 = np.array([np.log(1.0), np.log(1.0), 0.0])
    assert nll <= error_scale_nll(x0, START, data)


def test_cov_scale_is_the_closed_form_maximum_likelihood_scale():
    # one hypothesis, unit covariance: NLL(s) = mean(m2 / (2 s) + log s) + log 2 pi is least at s = mean(m2) / 2
    rng = np.random.default_rng(4)
    a, h = 500, 3
    e = rng.standard_normal((a, h, 2)) * 0.6
    m2 = np.sum(e * e, axis=-1)
    data = SelectionData(np.zeros((6, a, 0)), np.ones((a, 1), bool), np.ones(a, bool), m2[:, None],
                         np.zeros((a, h)), e[:, None], np.arange(a))
    scale, nll, grad = fit_cov_scale(START, data)
    s = float(np.mean(m2) / 2)
    assert scale == pytest.approx(s, rel=1e-6)
    assert nll == pytest.approx(float(np.mean(m2 / (2 * s) + np.log(s)) + np.log(2 * np.pi)), rel=1e-9)
    assert grad.shape == (8,) and np.all(grad[:7] == 0) and abs(grad[7]) < 1e-5


def test_predictor_fit_with_robust_posterior_reports_both_fits(tmp_path):
    from mairl.data.protocols import SceneSplit
    from mairl.data.windows import WindowSet
    from mairl.evaluate import evaluate
    from mairl.predictors import GoalMixturePredictor

    windows = _scene(tmp_path)
    half = len(windows) // 2
    cfg = GoalMixtureConfig(n_goals=4, fit_windows=4, select_windows=8, posterior_errors="two_scale")
    cfg = replace(cfg, irl=replace(cfg.irl, warm_start_sweeps=2))
    split = SceneSplit("crossing", WindowSet(windows.windows[:half], windows.summaries),
                       WindowSet(windows.windows[half:], windows.summaries), "synthetic: first half fits")
    ev = evaluate({"mairl_goals": GoalMixturePredictor(cfg)}, [split])
    model = ev.fitted["mairl_goals", "crossing"]
    report = model.fit_report
    assert model.error_mix is None  # error_scales 1: the forecast keeps one scale
    mix = np.array(report["robust_error_mix"])
    assert mix.shape == (2, 2) and mix[:, 0].sum() == pytest.approx(1.0) and mix[0, 1] <= mix[1, 1]
    assert report["robust_gradient_norm"] < 1e-3 and report["posterior_gradient_norm"] < 1e-3
    assert model.cov_scale == pytest.approx(report["cov_scale"]) and model.cov_scale > 0
    res = ev.results()["mairl_goals"]["crossing"]
    assert np.isfinite(res["nll"]) and 0.0 <= res["coverage_90"] <= 1.0


def test_config_rejects_unknown_posterior_errors_and_the_ade_objective_with_two_scales():
    with pytest.raises(ValueError, match="posterior_errors"):
        GoalMixtureConfig(posterior_errors="student")
    with pytest.raises(ValueError, match="posterior_objective"):
        GoalMixtureConfig(posterior_errors="two_scale", posterior_objective="ade")
