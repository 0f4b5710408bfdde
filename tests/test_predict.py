"""Predictors: a conformance test over every registered predictor, the cv baseline, forecasts and the registry."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mairl.data import Window
from mairl.dynamics import DoubleIntegrator, constant_velocity_rollout
from mairl.predictors import Predictor, UnknownPredictorError, get_predictor, predictor_names, register_predictor
from mairl.predictors.cv import ConstantVelocity, constant_velocity_mean
from mairl.types import GaussianForecast, GaussianMixtureForecast, Observation

DT = 0.4
N_OBS, N_PRED = 8, 12


# ---- fixture builders ------------------------------------------------------------------------------------------


def crowd_window(
    rng: np.random.Generator, n_agents: int = 3, sigma_along: float = 0.3, sigma_across: float = 0.1
) -> Window:
    """Agents walking at constant velocity for the 8 observed steps, then turning onto a perturbed velocity.

    At the present the velocity changes by dv ~ N(0, diag(sigma_along^2, sigma_across^2)) [m/s] in the track frame,
    so the constant-velocity error at lead time t is t * dv: variance sigma^2 t^2 along/across the track.
    """
    speed = rng.uniform(0.8, 1.6, n_agents)
    heading = rng.uniform(-np.pi, np.pi, n_agents)
    along = np.stack([np.cos(heading), np.sin(heading)], axis=-1)  # (N, 2)
    across = np.stack([-along[:, 1], along[:, 0]], axis=-1)
    v = speed[:, None] * along
    start = rng.uniform(-5.0, 5.0, (n_agents, 2))
    t_obs = np.arange(N_OBS) * DT  # (T_obs,)
    obs = start[:, None] + t_obs[None, :, None] * v[:, None]  # (N, T_obs, 2)
    dv_along = rng.normal(0.0, sigma_along, n_agents)[:, None]  # (N, 1) [m/s]
    dv_across = rng.normal(0.0, sigma_across, n_agents)[:, None]
    dv = dv_along * along + dv_across * across  # (N, 2)
    t_fut = np.arange(1, N_PRED + 1) * DT
    fut = obs[:, -1:] + t_fut[None, :, None] * (v + dv)[:, None]  # (N, H, 2)
    return Window(
        xy=np.concatenate([obs, fut], axis=1),
        agent=np.arange(n_agents),
        frame=np.arange(N_OBS + N_PRED) * 10,
        dt=DT,
        n_obs=N_OBS,
        source="synthetic",
    )


def standing_agent_window() -> Window:
    """Two agents standing still (jitter of a few mm) for all 20 steps."""
    rng = np.random.default_rng(3)
    xy = np.array([[0.0, 0.0], [1.0, 1.0]])[:, None] + rng.normal(0.0, 0.003, (2, 20, 2))
    return Window(xy=xy, agent=np.array([4, 5]), frame=np.arange(20) * 10, dt=DT, n_obs=N_OBS, source="synthetic")


def training_windows(n: int = 8, seed: int = 0) -> list[Window]:
    rng = np.random.default_rng(seed)
    return [crowd_window(rng) for _ in range(n)] + [standing_agent_window()]


def with_future(w: Window, future: np.ndarray) -> Window:
    return replace(w, xy=np.concatenate([w.xy[:, : w.n_obs], future], axis=1))


# ---- conformance: every registered predictor -------------------------------------------------------------------


@pytest.fixture(scope="module")
def fitted_predictors() -> dict[str, Predictor]:
    train = training_windows()
    return {name: get_predictor(name).fit(train) for name in predictor_names()}


@pytest.mark.parametrize("name", predictor_names())
def test_predictor_conformance_shapes_finite_psd(fitted_predictors, name):
    model = fitted_predictors[name]
    w = crowd_window(np.random.default_rng(42), n_agents=4)
    f = model.predict(w.observation, N_PRED, np.random.default_rng(0))
    if isinstance(f, GaussianMixtureForecast):  # a mixture (mairl_goals): its weights, then its moments
        assert f.weights.shape[0] == 4 and np.allclose(f.weights.sum(axis=1), 1.0)
        f = f.moment_matched()
    assert isinstance(f, GaussianForecast)
    assert f.mean.shape == (4, N_PRED, 2) and f.cov.shape == (4, N_PRED, 2, 2)
    assert np.all(np.isfinite(f.mean)) and np.all(np.isfinite(f.cov))
    np.testing.assert_allclose(f.cov, np.swapaxes(f.cov, -1, -2), atol=1e-12)
    assert np.linalg.eigvalsh(f.cov).min() >= -1e-12
    samples = f.sample(20, np.random.default_rng(1))
    assert samples.shape == (20, 4, N_PRED, 2) and np.all(np.isfinite(samples))


@pytest.mark.parametrize("name", predictor_names())
def test_predictor_conformance_same_seed_same_forecast(fitted_predictors, name):
    model = fitted_predictors[name]
    obs = crowd_window(np.random.default_rng(7)).observation
    a = model.predict(obs, N_PRED, np.random.default_rng(123))
    b = model.predict(obs, N_PRED, np.random.default_rng(123))
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)
    np.testing.assert_array_equal(a.sample(5, np.random.default_rng(9)), b.sample(5, np.random.default_rng(9)))


@pytest.mark.parametrize("name", predictor_names())
def test_predictor_conformance_no_future_leakage(fitted_predictors, name):
    """Replacing the future of a window by anything leaves the prediction unchanged."""
    model = fitted_predictors[name]
    w = crowd_window(np.random.default_rng(11))
    w2 = with_future(w, w.future + np.random.default_rng(5).normal(0.0, 10.0, w.future.shape))
    assert w2.observation.xy.shape[1] == N_OBS
    a = model.predict(w.observation, N_PRED, np.random.default_rng(0))
    b = model.predict(w2.observation, N_PRED, np.random.default_rng(0))
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)


@pytest.mark.parametrize("name", predictor_names())
def test_predictor_conformance_fit_returns_a_new_model_and_leaves_the_receiver(name):
    unfitted = get_predictor(name)
    fitted = unfitted.fit(training_windows(n=3))
    assert fitted is not unfitted
    assert isinstance(fitted, Predictor)
    assert fitted.name == name


# ---- the cv baseline -------------------------------------------------------------------------------------------


def test_cv_mean_continues_the_last_observed_step():
    """1.2 m/s along x for 8 steps of 0.4 s: the prediction at lead time 4.8 s is 5.76 m further."""
    xy = np.stack([np.arange(8) * 0.48, np.zeros(8)], axis=-1)[None]  # (1, 8, 2)
    obs = Observation(xy=xy, dt=DT, agent=np.array([0]))
    mean = constant_velocity_mean(obs, 12)
    np.testing.assert_allclose(mean[0, -1], [7 * 0.48 + 5.76, 0.0])
    np.testing.assert_allclose(np.diff(mean[0, :, 0]), 0.48)


def test_cv_uses_only_the_last_step_velocity():
    xy = np.array([[[0.0, 0.0], [5.0, 5.0], [1.0, 0.0], [2.0, 0.0]]])  # a wild early step, then 1 m per step
    mean = constant_velocity_mean(Observation(xy=xy, dt=0.5, agent=np.array([1])), 3)
    np.testing.assert_allclose(mean[0], [[3.0, 0.0], [4.0, 0.0], [5.0, 0.0]])


def test_the_constant_velocity_rollout_moves_each_agent_by_velocity_times_lead_time():
    """1.5 m/s along x for 2 s is 3 m; a standing agent stays; lead time 0 is the present position."""
    pos = np.array([[1.0, 2.0], [-3.0, 0.5]])
    vel = np.array([[1.5, 0.0], [0.0, 0.0]])
    out = constant_velocity_rollout(pos, vel, np.array([0.0, 1.0, 2.0]))  # (2, 3, 2)
    np.testing.assert_allclose(out[0], [[1.0, 2.0], [2.5, 2.0], [4.0, 2.0]])
    np.testing.assert_array_equal(out[1], np.tile(pos[1], (3, 1)))
    batch = constant_velocity_rollout(np.stack([pos, pos + 1.0]), np.stack([vel, -vel]), np.array([2.0]))  # (2,2,1,2)
    np.testing.assert_allclose(batch[:, 0, 0], [[4.0, 2.0], [-1.0, 3.0]])
    # the double integrator's u = 0 rollout is the same positions, time-major
    states = DoubleIntegrator(0.5).constant_velocity(np.hstack([pos, vel]), 4)  # (5, 2, 4)
    expected = constant_velocity_rollout(pos, vel, 0.5 * np.arange(5)).swapaxes(0, 1)  # (5, 2, 2)
    np.testing.assert_array_equal(states[..., :2], expected)


def test_cv_fit_recovers_the_variance_growth_of_a_known_velocity_error():
    """Residuals t * dv, dv ~ N(0, diag(0.3^2, 0.1^2)) m/s: fitted variances are 0.09 t^2 and 0.01 t^2."""
    rng = np.random.default_rng(0)
    train = [crowd_window(rng, n_agents=20) for _ in range(200)]  # 4,000 agent-windows
    cv = ConstantVelocity().fit(train)
    t = np.arange(1, N_PRED + 1) * DT
    np.testing.assert_allclose(cv.times, t)
    np.testing.assert_allclose(cv.var_along, 0.09 * t**2, rtol=0.08)
    np.testing.assert_allclose(cv.var_across, 0.01 * t**2, rtol=0.08)


def test_cv_covariance_is_oriented_along_the_track_and_grows_with_horizon():
    cv = ConstantVelocity().fit(training_windows(n=50))
    xy = np.stack([np.zeros(8), np.arange(8) * 0.5], axis=-1)[None]  # walking along +y
    f = cv.predict(Observation(xy=xy, dt=DT, agent=np.array([0])), N_PRED, np.random.default_rng(0))
    var_x, var_y = f.cov[0, :, 0, 0], f.cov[0, :, 1, 1]
    assert np.all(var_y > var_x)  # along-track (y) error larger than across-track (x)
    assert np.all(np.diff(var_y) > 0) and np.all(np.diff(var_x) > 0)
    np.testing.assert_allclose(f.cov[0, :, 0, 1], 0.0, atol=1e-12)


def test_cv_standing_agents_get_the_isotropic_static_variance():
    cv = ConstantVelocity().fit(training_windows(n=5))
    f = cv.predict(standing_agent_window().observation, N_PRED, np.random.default_rng(0))
    np.testing.assert_allclose(f.cov[:, :, 0, 0], f.cov[:, :, 1, 1])
    np.testing.assert_allclose(f.cov[0, :, 0, 0], np.maximum(cv.var_static, cv.min_var))


def test_cv_extrapolates_beyond_the_fitted_horizon_quadratically():
    cv = ConstantVelocity().fit(training_windows(n=20))
    obs = crowd_window(np.random.default_rng(1)).observation
    f = cv.predict(obs, 2 * N_PRED, np.random.default_rng(0))
    total = np.trace(f.cov, axis1=-2, axis2=-1)[0]  # (2H,)
    assert total[2 * N_PRED - 1] == pytest.approx(4.0 * total[N_PRED - 1])


def test_cv_must_be_fitted_before_predicting_and_needs_windows():
    obs = crowd_window(np.random.default_rng(1)).observation
    with pytest.raises(RuntimeError, match="fit"):
        ConstantVelocity().predict(obs, N_PRED, np.random.default_rng(0))
    with pytest.raises(ValueError, match="at least one"):
        ConstantVelocity().fit([])


# ---- GaussianForecast and the registry --------------------------------------------------------------------------


def test_forecast_samples_have_the_forecast_marginals():
    mean = np.array([[[1.0, 2.0], [3.0, -1.0]]])  # (1, 2, 2)
    cov = np.array([[[[0.5, 0.2], [0.2, 0.3]], [[2.0, -0.5], [-0.5, 1.0]]]])
    s = GaussianForecast(mean=mean, cov=cov, dt=DT).sample(40_000, np.random.default_rng(0))
    for h in range(2):
        np.testing.assert_allclose(s[:, 0, h].mean(axis=0), mean[0, h], atol=0.03)
        np.testing.assert_allclose(np.cov(s[:, 0, h].T), cov[0, h], atol=0.05)


def test_forecast_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="cov"):
        GaussianForecast(mean=np.zeros((2, 3, 2)), cov=np.zeros((2, 3, 2)), dt=DT)
    with pytest.raises(ValueError, match="k must"):
        GaussianForecast(mean=np.zeros((1, 1, 2)), cov=np.ones((1, 1, 2, 2)), dt=DT).sample(0, np.random.default_rng())


def test_registry_lists_cv_and_rejects_unknown_and_duplicate_names():
    assert "cv" in predictor_names()
    assert isinstance(get_predictor("cv"), ConstantVelocity)
    with pytest.raises(UnknownPredictorError, match="registered predictors: .*cv") as info:
        get_predictor("oracle_of_delphi")
    assert "oracle_of_delphi" in str(info.value)
    with pytest.raises(ValueError, match="already registered"):
        register_predictor("cv", ConstantVelocity)
