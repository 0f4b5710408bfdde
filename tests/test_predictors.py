"""Predictor plug-ins: cv extrapolates the observed motion exactly, robot_free (the robot-free future) reproduces a
non-reactive crowd exactly and no reactive one, the mairl adapter feeds a mairl predictor resampled histories,
unusable mairl names fail clearly, and every registered forecaster gives well-formed Gaussians."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mairl.predictors.cv import ConstantVelocity
from mairl.types import GaussianForecast, GaussianMixtureForecast, as_mixture
from socnav.crowds import make_crowd
from socnav.episode import Observation, RobotState, WorldState
from socnav.metrics import compute_metrics
from socnav.planners import make_planner
from socnav.predictors import (
    ConstantVelocityForecaster,
    ForecastSetup,
    MairlForecaster,
    RobotFreeForecaster,
    forecaster_names,
    make_forecaster,
)
from socnav.rollout import Forecaster, Parked, run_counterfactual, run_episode
from socnav.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


def walkers(ticks: int, dt: float = 0.1, spawn_late: int = 3) -> list[Observation]:
    """Observations of 3 pedestrians: 0 walks at (1, 0.5) m/s, 1 stands, 2 appears at tick `spawn_late` walking at
    (0, -1.2) m/s."""
    start = np.array([[0.0, 0.0], [4.0, 4.0], [2.0, 6.0]])
    vel = np.array([[1.0, 0.5], [0.0, 0.0], [0.0, -1.2]])
    out = []
    for k in range(ticks):
        t = k * dt
        active = np.array([True, True, k >= spawn_late])
        since = np.array([t, t, max(k - spawn_late, 0) * dt])
        pos = start + vel * since[:, None]
        ws = WorldState(time=t, tick=k, position=pos, velocity=np.where(active[:, None], vel, 0.0), active=active,
                        radius=np.full(3, 0.25))
        rs = RobotState(position=np.array([-3.0, 0.0]), velocity=np.array([0.5, 0.0]), radius=0.3)
        out.append(Observation(time=t, tick=k, dt=dt, robot=rs, goal=np.array([5.0, 0.0]), pedestrians=ws,
                               walls=np.zeros((0, 2, 2))))
    return out


def assert_gaussian(fc, n: int, h: int) -> None:
    if isinstance(fc, GaussianMixtureForecast):  # each mode is a Gaussian
        for k in range(fc.n_modes):
            assert_gaussian(GaussianForecast(fc.mean[:, k], fc.cov[:, k], fc.dt), n, h)
        return
    assert fc.mean.shape == (n, h, 2) and fc.cov.shape == (n, h, 2, 2) and fc.dt > 0
    assert np.all(np.isfinite(fc.mean)) and np.all(np.isfinite(fc.cov))
    assert np.allclose(fc.cov, np.swapaxes(fc.cov, -1, -2))
    assert np.all(np.linalg.eigvalsh(fc.cov) >= -1e-12)


def test_cv_extrapolates_constant_velocity_from_its_own_history_with_a_growing_covariance() -> None:
    fc = ConstantVelocityForecaster(ForecastSetup(horizon=5, dt=0.4))
    fc.reset(None, 0)  # type: ignore[arg-type]
    for obs in walkers(10):
        out = fc.forecast(obs)
    pos = obs.pedestrians.position
    tau = 0.4 * np.arange(1, 6)
    assert out.mean[0] == pytest.approx(pos[0] + tau[:, None] * np.array([1.0, 0.5]))
    assert out.mean[1] == pytest.approx(np.repeat(pos[1][None], 5, axis=0))  # standing
    assert out.mean[2] == pytest.approx(pos[2] + tau[:, None] * np.array([0.0, -1.2]))  # seen for 6 ticks
    assert_gaussian(out, 3, 5)
    spread = np.linalg.eigvalsh(out.cov[0])  # (H, 2)
    assert np.all(np.diff(spread, axis=0) > 0)  # grows with lead time
    e = np.array([1.0, 0.5]) / np.hypot(1.0, 0.5)
    along = np.einsum("i,hij,j->h", e, out.cov[0], e)
    assert along == pytest.approx((0.05 + 0.25 * tau) ** 2)  # std_min + std_along_rate tau


def test_cv_ignores_the_simulators_velocity_and_starts_at_zero_for_a_pedestrian_seen_once() -> None:
    obs = walkers(4, spawn_late=3)
    fc = ConstantVelocityForecaster()
    fc.reset(None, 0)  # type: ignore[arg-type]
    for o in obs:
        out = fc.forecast(o)
    assert out.mean[2] == pytest.approx(np.repeat(obs[-1].pedestrians.position[2][None], 12, axis=0))


def test_the_robot_free_future_predicts_a_non_reactive_crowd_exactly_in_closed_loop() -> None:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "crossing_medium.toml"), duration=10.0)
    oracle = make_forecaster("robot_free", ForecastSetup(crowd="straight_line"))
    assert isinstance(oracle, RobotFreeForecaster) and isinstance(oracle, Forecaster)
    ep = run_episode(s, Parked(), make_crowd("straight_line"), seed=2, predictor=oracle)
    m = compute_metrics(ep)
    # exact at the forecast's steps (0.4 s): 2 s, 4 s, 4.8 s; between steps only the linear interpolation errs
    for name in ("pred_fde_2s_m", "pred_fde_4s_m", "pred_fde_m"):
        assert m[name] == pytest.approx(0.0, abs=1e-9), name
    assert m["pred_ade_m"] < 0.01
    # a counterfactual given in the setup is used instead of a rerun, and must be of the same scenario and seed
    cf = run_counterfactual(s, make_crowd("straight_line"), seed=2)
    given = RobotFreeForecaster(ForecastSetup(counterfactual=cf))
    given.reset(s, 2)
    assert given.future is cf
    with pytest.raises(ValueError, match="counterfactual is of"):
        given.reset(s, 3)


def fitted_mairl_cv(dt: float = 0.4, horizon: int = 12) -> ConstantVelocity:
    """mairl's cv predictor with hand-set variances (as fitting would leave it)."""
    t = dt * np.arange(1, horizon + 1)
    return ConstantVelocity(times=t, var_along=0.05 * t**2, var_across=0.02 * t**2, var_static=0.03 * t**2)


def test_the_mairl_adapter_resamples_histories_at_the_predictors_step_and_maps_the_rows_back() -> None:
    seen = []

    class Spy:
        name = "spy"

        def predict(self, observation, horizon, rng):
            seen.append(observation)
            return fitted_mairl_cv().predict(observation, horizon, rng)

    fc = MairlForecaster("spy", ForecastSetup(predictor=Spy(), refresh_every=1))
    fc.reset(None, 0)  # type: ignore[arg-type]
    obs = walkers(12, spawn_late=5)
    for o in obs[:4]:
        fc.forecast(o)
    assert seen[-1].xy.shape == (3, 8, 2)  # pedestrians 0 and 1, then the robot (2 is absent)
    assert list(seen[-1].agent) == [0, 1, -1]
    for o in obs[4:]:
        out = fc.forecast(o)
    last = seen[-1]
    assert last.dt == 0.4 and list(last.agent) == [0, 1, 2, -1]
    # constant-velocity walkers: the history (extrapolated backwards before a first sighting) is exactly linear
    t = 1.1 - 0.4 * np.arange(7, -1, -1)
    assert last.xy[0] == pytest.approx(np.array([1.0, 0.5]) * t[:, None])
    assert last.xy[2] == pytest.approx(np.array([2.0, 6.0]) + np.array([0.0, -1.2]) * (t - 0.5)[:, None])
    assert_gaussian(out, 3, 12)
    tau = 0.4 * np.arange(1, 13)
    mean = as_mixture(out).mixture_mean()  # the adapter emits mixtures; no pedestrian has left: K = 1 in effect
    assert mean[2] == pytest.approx(obs[-1].pedestrians.position[2] + np.array([0.0, -1.2]) * tau[:, None])


def test_unusable_mairl_predictors_fail_with_a_message_that_says_what_to_do() -> None:
    with pytest.raises(ValueError, match=r"predictor 'nope': mairl.predictors.get_predictor\('nope'\) failed .*"
                                         r"registered mairl predictors: .*cv"):
        make_forecaster("mairl:nope")
    with pytest.raises(ValueError, match=r"not fitted and has no default weights"):
        make_forecaster("mairl:cv")  # mairl's cv must be fitted on windows first
    assert isinstance(make_forecaster("mairl:cv", ForecastSetup(predictor=fitted_mairl_cv())), MairlForecaster)
    with pytest.raises(ValueError, match=r"unknown predictor 'psychic' \(registered: .*cv.*robot_free"):
        make_forecaster("psychic")
    assert make_forecaster("none") is None


@pytest.mark.parametrize("name", forecaster_names())
def test_every_registered_predictor_gives_finite_gaussians_for_the_present_pedestrians(name: str) -> None:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "crossing_low.toml"), duration=3.0)
    try:
        fc = make_forecaster(name, ForecastSetup(crowd="straight_line"))
    except ValueError as e:  # a mairl predictor that the package does not provide (yet)
        pytest.skip(str(e))
    if fc is None:
        assert name == "none"
        return
    ep = run_episode(s, Parked(), make_crowd("straight_line"), seed=1, predictor=fc, predictor_name=name)
    assert ep.error == "" and ep.forecasts is not None and ep.predictor == name
    assert ep.forecasts.mean.shape[:3] == (ep.num_ticks, ep.num_pedestrians, 12)
    for k in (0, ep.num_ticks - 1):
        act = ep.ped_active[k]
        assert np.all(np.isfinite(ep.forecasts.mean[k][act])) and np.all(np.isfinite(ep.forecasts.cov[k][act]))
        assert np.all(np.linalg.eigvalsh(ep.forecasts.cov[k][act]) >= -1e-9)
    # deterministic for a seed, and every forecast is mairl's one forecast type
    fresh = make_forecaster(name, ForecastSetup(crowd="straight_line"))
    kinds: set[type] = set()

    class Spy:
        def reset(self, scenario, seed: int) -> None:
            fresh.reset(scenario, seed)

        def forecast(self, observation):
            out = fresh.forecast(observation)
            kinds.add(GaussianForecast if isinstance(out, GaussianMixtureForecast) else type(out))  # or its mixture
            return out

    again = run_episode(s, Parked(), make_crowd("straight_line"), seed=1, predictor=Spy())
    assert np.array_equal(again.forecasts.mean, ep.forecasts.mean)
    assert kinds == {GaussianForecast}


def test_between_refreshes_the_mairl_adapter_shifts_its_last_forecast_exactly_for_straight_walkers() -> None:
    calls = []

    class Counting:
        name = "counting"

        def predict(self, observation, horizon, rng):
            calls.append(observation)
            return fitted_mairl_cv().predict(observation, horizon, rng)

    obs = walkers(14, spawn_late=0)
    every = MairlForecaster("c", ForecastSetup(predictor=Counting(), refresh_every=1))
    lazy = MairlForecaster("c", ForecastSetup(predictor=Counting(), refresh_every=4))
    every.reset(None, 0)  # type: ignore[arg-type]
    lazy.reset(None, 0)  # type: ignore[arg-type]
    n_before = len(calls)
    for o in obs:
        a, b = every.forecast(o), lazy.forecast(o)
    n_lazy = len(calls) - n_before - len(obs)
    assert n_lazy == int(np.ceil(len(obs) / 4))  # one solve every 4 ticks
    # constant-velocity walkers: the shifted forecast equals a fresh one
    assert b.mean == pytest.approx(a.mean, abs=1e-9)


def test_the_mairl_adapter_picks_the_covariance_calibration_of_the_crowd():
    """Simulated crowds: the scales fitted on simulated episodes; the replay of real tracks: the real-data fit."""
    from socnav.predictors import resolve_mairl_predictor

    prov = resolve_mairl_predictor("mairl").population.provenance
    for crowd in ("mairl", "social_force", ""):
        np.testing.assert_array_equal(MairlForecaster("mairl", ForecastSetup(crowd=crowd)).predictor.cov_scale,
                                      np.asarray(prov["sim_cov_scale"], dtype=float))
    np.testing.assert_array_equal(MairlForecaster("mairl", ForecastSetup(crowd="replay")).predictor.cov_scale,
                                  np.asarray(prov["cov_scale"], dtype=float))


def test_the_old_name_oracle_is_an_error_that_says_what_the_forecaster_is() -> None:
    with pytest.raises(ValueError, match="now called 'robot_free'.*not an upper bound"):
        make_forecaster("oracle")


def test_the_robot_free_future_is_no_upper_bound_among_a_crowd_that_reacts_to_the_robot() -> None:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "crossing_medium.toml"), duration=15.0)
    ep = run_episode(s, make_planner("goal_seek"), make_crowd("social_force"), 2,
                     predictor=make_forecaster("robot_free", ForecastSetup(crowd="social_force")))
    m = compute_metrics(ep)
    # pedestrians who dodge the robot leave their robot-free paths: its zero-covariance forecast is then wrong
    assert m["pred_fde_m"] > 0.05 and m["pred_coverage_90"] < 0.9
