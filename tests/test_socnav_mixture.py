"""socnav's mairl forecaster emits Gaussian mixtures with goals learned online from pedestrians that left, the
episode logs them, and the closed-loop prediction metrics score them (issue 15 item 5)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mairl.predictors.cv import ConstantVelocity
from mairl.types import GaussianForecast, GaussianMixtureForecast
from socnav.crowds import make_crowd
from socnav.episode import ForecastLog, Observation, RobotState, WorldState, load_episode, save_episode
from socnav.metrics.prediction import compute_coverage, compute_nll, score_forecasts
from socnav.predictors import ForecastSetup, MairlForecaster, make_forecaster
from socnav.rollout import Parked, run_episode
from socnav.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


class TowardGoals:
    """A predictor that walks every agent at its present speed straight toward a goal (the inferred goal:
    straight ahead), with a fixed isotropic covariance; offers the goal-hypothesis interface of mairl's game
    predictors."""

    name = "toward"

    def goal_hypothesis(self, observation, horizon, bearing_goals):
        return np.asarray(bearing_goals, dtype=float)

    def _walk(self, observation, horizon, goals):
        p, v = observation.position, observation.last_velocity
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        d = goals - p
        u = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
        tau = observation.dt * np.arange(1, horizon + 1)
        mean = p[:, None] + (speed * u)[:, None] * tau[None, :, None]
        cov = np.broadcast_to(0.1 * np.eye(2), (*mean.shape, 2)).copy()
        return GaussianForecast(mean, cov, observation.dt)

    def predict(self, observation, horizon, rng):
        return self._walk(observation, horizon, observation.position + observation.last_velocity)

    def predict_toward(self, observation, horizon, rng, goals):
        return self._walk(observation, horizon, goals)


def _obs(tick: int, pos: np.ndarray, vel: np.ndarray, active: np.ndarray, dt: float = 0.1) -> Observation:
    ws = WorldState(time=tick * dt, tick=tick, position=pos, velocity=vel, active=active,
                    radius=np.full(pos.shape[0], 0.25))
    rs = RobotState(position=np.array([-20.0, -20.0]), velocity=np.zeros(2), radius=0.3)
    return Observation(time=tick * dt, tick=tick, dt=dt, robot=rs, goal=np.zeros(2), pedestrians=ws,
                       walls=np.zeros((0, 2, 2)))


def test_a_pedestrian_who_left_becomes_a_goal_mode_of_the_others() -> None:
    """Pedestrian 0 walks east from (0, 0) to (6, 0) and leaves; pedestrian 1 then walks north-east from (0, -3):
    its mixture gets a mode toward the exit at (6, 0) (and the keep-going mode); before anyone left, K = 1."""
    fc = MairlForecaster("toward", ForecastSetup(predictor=TowardGoals(), refresh_every=1), include_robot=False)
    fc.reset(None, 0)  # type: ignore[arg-type]
    out = []
    for k in range(120):
        t = 0.1 * k
        p0 = np.array([min(t, 6.0), 0.0])
        p1 = np.array([0.5, 0.5]) * max(t - 6.0, 0.0) / np.sqrt(0.5) * 0.6 + np.array([0.0, -3.0])
        active = np.array([t <= 6.0, t > 6.0])
        vel = np.array([[1.0, 0.0], [0.6 * np.sqrt(0.5), 0.6 * np.sqrt(0.5)]])
        out.append(fc.forecast(_obs(k, np.stack([p0, p1]), vel, active)))
    assert all(isinstance(f, GaussianMixtureForecast) and f.n_modes == 5 for f in out)
    early = out[55]
    np.testing.assert_array_equal(early.weights[:, 1:], 0.0)  # nobody has left yet: keep going only
    late = out[-1]
    w = late.weights[1]
    assert np.count_nonzero(w) == 3  # keep going, and the start (0, 0) and exit (6, 0) of the track that ended
    exit_mode = int(np.argmin(np.linalg.norm(late.mean[1, :, -1] - np.array([6.0, 0.0]), axis=-1)))
    assert w[exit_mode] > 0
    p = out[-1].mean[1, exit_mode]
    heading = (p[-1] - p[0]) / np.linalg.norm(p[-1] - p[0])
    start = np.array([0.0, -3.0]) + 0.6 * 5.9 * np.array([np.sqrt(0.5), np.sqrt(0.5)])
    to_exit = (np.array([6.0, 0.0]) - start) / np.linalg.norm(np.array([6.0, 0.0]) - start)
    assert heading @ to_exit > 0.999  # the mode walks straight at the exit


def _episode_with(predictor_name: str, setup: ForecastSetup):
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "crossing_low.toml"), duration=4.0)
    fc = make_forecaster(predictor_name, setup)
    return run_episode(s, Parked(), make_crowd("straight_line"), seed=1, predictor=fc, predictor_name=predictor_name)


def test_the_episode_logs_mixture_modes_and_round_trips_them(tmp_path) -> None:
    t = 0.4 * np.arange(1, 13)
    cv = ConstantVelocity(times=t, var_along=0.05 * t**2, var_across=0.02 * t**2, var_static=0.03 * t**2)
    ep = _episode_with("mairl:cv", ForecastSetup(predictor=cv, crowd="straight_line"))
    log = ep.forecasts
    assert log.mode_weights is not None and log.mode_mean.shape[:3] == (*log.mean.shape[:2], 5)
    f = log.at(3)
    assert isinstance(f, GaussianMixtureForecast)
    np.testing.assert_allclose(log.mean[3], f.mixture_mean())  # the logged mean is the mixture mean
    save_episode(ep, tmp_path / "ep")
    back = load_episode(tmp_path / "ep").forecasts
    for name in ("mean", "cov", "mode_weights", "mode_mean", "mode_cov"):
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name))


def test_mixture_scores_of_one_weighted_mode_equal_the_gaussian_scores_and_two_modes_differ() -> None:
    t = 0.4 * np.arange(1, 13)
    cv = ConstantVelocity(times=t, var_along=0.05 * t**2, var_across=0.02 * t**2, var_static=0.03 * t**2)
    ep = _episode_with("mairl:cv", ForecastSetup(predictor=cv, crowd="straight_line"))
    log = ep.forecasts
    gauss = dataclasses.replace(ep, forecasts=ForecastLog(log.mean, log.cov, log.dt))
    m2_g, nll_g = score_forecasts(gauss, 1e-4)
    m2_m, nll_m = score_forecasts(ep, 1e-4)
    np.testing.assert_allclose(m2_m, m2_g, rtol=1e-12)  # every row's weight is on mode 0 (no goals yet)
    np.testing.assert_allclose(nll_m, nll_g, rtol=1e-12)
    # split each forecast into two half-weight modes shifted by +-0.5 m: the mixture density, not the moments
    w = np.zeros_like(log.mode_weights)
    w[..., :2] = 0.5
    mean = log.mode_mean.copy()
    mean[..., 0, :, 0] += 0.5
    mean[..., 1, :, :] = log.mode_mean[..., 0, :, :]
    mean[..., 1, :, 0] -= 0.5
    two = dataclasses.replace(ep, forecasts=ForecastLog(log.mean, log.cov, log.dt, w, mean, log.mode_cov))
    nll_two = compute_nll(two)
    assert np.isfinite(nll_two) and nll_two != pytest.approx(compute_nll(gauss))
    assert 0.0 <= compute_coverage(two, 0.9) <= 1.0


def test_the_shipped_mairl_forecaster_is_one_gaussian_and_mairl_mixture_has_goal_modes():
    # K = 1 is the closed-loop default (the 5-mode mixture pinned the MPC in measured episodes, see
    # socnav.predictors); the mixture stays available by name.
    assert make_forecaster("mairl").max_modes == 1 and make_forecaster("maxent").max_modes == 1
    assert make_forecaster("mairl_mixture").max_modes == 5
