"""Predictor plug-ins for planners: Forecasters by name (`none`, `cv`, `robot_free`, `mairl`, `maxent`, `mairl_mixture`,
`mairl:NAME`).

A Forecaster (socnav.rollout.Forecaster) is reset once per episode and asked every tick for Gaussian futures of all
N pedestrians (mairl.types.GaussianForecast: mean (N, H, 2), cov (N, H, 2, 2), step dt). Rows of absent pedestrians hold
their current position with zero covariance (planners and metrics ignore them). Forecasters see only what the
observation holds, tick by tick, and keep their own history; none of them looks into the simulator, except the
privileged diagnostic `robot_free`.

- `none`: no forecast (make_forecaster returns None; planners treat pedestrians as they please, e.g. static).
- `cv`: constant velocity estimated from the forecaster's own position history (ConstantVelocityForecaster).
- `robot_free` (formerly `oracle`): the pedestrians' own future in the counterfactual run of the same scenario and
  seed without the robot (RobotFreeForecaster), with zero covariance. A privileged diagnostic, NOT an upper bound:
  exact for a non-reactive, deterministic crowd (cv, replay) until a contact with the robot, but a reactive or
  noisy crowd (mairl, social_force) departs from it as soon as it sees the robot, and a planner trusting its zero
  covariance then does worse than with cv forecasts. The name `oracle` is an error that says so.
- `mairl`, `maxent`: an adapter around a mairl predictor (MairlForecaster), fed the per-pedestrian position
  histories resampled at the predictor's step; one Gaussian per pedestrian (K = 1).
- `mairl_mixture`, `mairl:NAME`: the same adapter emitting goal mixtures (K = 5: keep going plus the most probable
  goals learned online from pedestrians who have left). Not the default: measured with the mpc planner among the
  mairl crowd (intersection_wes, seeds 300-302), `mairl_mixture` timed out in 3 of 3 episodes (stalled 31-47 s of
  60: the extra modes' constraints pin the robot), while `mairl` (K = 1) succeeded on seeds 300 and 301.
"""

from __future__ import annotations

from socnav.predictors.base import (
    FORECASTERS,
    MAIRL_PREFIX,
    ForecastSetup,
    forecaster_names,
    register_forecaster,
)
from socnav.predictors.cv import ConstantVelocityConfig, ConstantVelocityForecaster
from socnav.predictors.mairl import MairlForecaster, resolve_mairl_predictor
from socnav.predictors.robot_free import RobotFreeForecaster
from socnav.registry import is_plugin
from socnav.rollout import Forecaster


def make_forecaster(name: str, setup: ForecastSetup | None = None) -> Forecaster | None:
    """A fresh forecaster by name (None for `none`), `mairl:NAME` for any mairl predictor, or a plug-in by module
    path (its class is called with the ForecastSetup). ValueError for an unknown name, a plug-in that cannot be
    loaded, or a mairl predictor that cannot be used (not registered, or not fitted and without default weights)."""
    setup = setup or ForecastSetup()
    if name.startswith(MAIRL_PREFIX) and len(name) > len(MAIRL_PREFIX):
        return MairlForecaster(name[len(MAIRL_PREFIX):], setup)
    if name == "oracle":
        raise ValueError("predictor 'oracle' is now called 'robot_free': it is the pedestrians' future without the "
                         "robot, a privileged diagnostic, not an upper bound (a reactive or noisy crowd departs "
                         "from it)")
    if not is_plugin(name) and name not in FORECASTERS:
        raise ValueError(f"unknown predictor '{name}' (registered: {', '.join(forecaster_names())}, "
                         f"or {MAIRL_PREFIX}NAME for a mairl predictor, or a plug-in as package.module:Class)")
    return FORECASTERS.make(name, setup)


def forecaster_error(name: str) -> str:
    """'' when `name` is a usable predictor (it builds), else why not (the ValueError's message)."""
    try:
        make_forecaster(name)
    except ValueError as e:
        return str(e)
    return ""


register_forecaster("none", lambda setup: None)
register_forecaster("cv", ConstantVelocityForecaster)
register_forecaster("robot_free", RobotFreeForecaster)
register_forecaster("mairl", lambda setup: MairlForecaster("mairl", setup, max_modes=1))
register_forecaster("maxent", lambda setup: MairlForecaster("maxent", setup, max_modes=1))
register_forecaster("mairl_mixture", lambda setup: MairlForecaster("mairl", setup, max_modes=5))

__all__ = ["FORECASTERS", "MAIRL_PREFIX", "ConstantVelocityConfig", "ConstantVelocityForecaster", "ForecastSetup",
           "MairlForecaster", "RobotFreeForecaster", "forecaster_error", "forecaster_names", "make_forecaster",
           "register_forecaster", "resolve_mairl_predictor"]
