"""Predictor plug-ins for planners: Forecasters by name (`none`, `cv`, `oracle`, `mairl`, `maxent`, `mairl:NAME`).

A Forecaster (socnav.rollout.Forecaster) is reset once per episode and asked every tick for Gaussian futures of all
N pedestrians (mairl.types.GaussianForecast: mean (N, H, 2), cov (N, H, 2, 2), step dt). Rows of absent pedestrians hold
their current position with zero covariance (planners and metrics ignore them). Forecasters see only what the
observation holds, tick by tick, and keep their own history; none of them looks into the simulator, except the
labelled upper bound `oracle`.

- `none`: no forecast (make_forecaster returns None; planners treat pedestrians as they please, e.g. static).
- `cv`: constant velocity estimated from the forecaster's own position history (ConstantVelocityForecaster).
- `oracle`: the pedestrians' own future in the counterfactual run of the same scenario and seed without the robot
  (OracleForecaster). An UPPER BOUND for any predictor that does not model the robot's influence: exact for
  non-reactive crowds (cv, replay) until a physical contact with the robot, and for a reactive crowd exact until
  the robot starts to influence a pedestrian.
- `mairl`, `maxent`, `mairl:NAME`: an adapter around a mairl predictor (MairlForecaster), fed the per-pedestrian
  position histories resampled at the predictor's step.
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
from socnav.predictors.oracle import OracleForecaster
from socnav.registry import is_plugin
from socnav.rollout import Forecaster


def make_forecaster(name: str, setup: ForecastSetup | None = None) -> Forecaster | None:
    """A fresh forecaster by name (None for `none`), `mairl:NAME` for any mairl predictor, or a plug-in by module
    path (its class is called with the ForecastSetup). ValueError for an unknown name, a plug-in that cannot be
    loaded, or a mairl predictor that cannot be used (not registered, or not fitted and without default weights)."""
    setup = setup or ForecastSetup()
    if name.startswith(MAIRL_PREFIX) and len(name) > len(MAIRL_PREFIX):
        return MairlForecaster(name[len(MAIRL_PREFIX):], setup)
    if not is_plugin(name) and name not in FORECASTERS:
        raise ValueError(f"unknown predictor '{name}' (registered: {', '.join(forecaster_names())}, "
                         f"or {MAIRL_PREFIX}NAME for a mairl predictor, or a plug-in as package.module:Class)")
    return FORECASTERS.make(name, setup)


register_forecaster("none", lambda setup: None)
register_forecaster("cv", ConstantVelocityForecaster)
register_forecaster("oracle", OracleForecaster)
register_forecaster("mairl", lambda setup: MairlForecaster("mairl", setup))
register_forecaster("maxent", lambda setup: MairlForecaster("maxent", setup))

__all__ = ["FORECASTERS", "MAIRL_PREFIX", "ConstantVelocityConfig", "ConstantVelocityForecaster", "ForecastSetup",
           "MairlForecaster", "OracleForecaster", "forecaster_names", "make_forecaster", "register_forecaster",
           "resolve_mairl_predictor"]
