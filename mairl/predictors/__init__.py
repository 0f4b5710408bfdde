"""Predictors: observed histories -> Gaussian (or Gaussian-mixture) forecasts. The registry and protocol
(:mod:`mairl.predictors.base`), one module per family: ``cv`` (:mod:`mairl.predictors.cv`), the game predictors
``maxent`` and ``mairl`` (:mod:`mairl.predictors.game`), the scene-goal mixture ``mairl_goals``
(:mod:`mairl.predictors.goals`). Importing this package registers the built-in ones."""

from mairl.predictors.base import (
    Predictor,
    PredictorFactory,
    SceneContext,
    ScenePredictor,
    UnknownPredictorError,
    get_predictor,
    predictor_names,
    register_predictor,
)
from mairl.predictors.cv import ConstantVelocity, constant_velocity_mean
from mairl.predictors.game import SHIPPED_CONFIG, GamePredictor, GamePredictorConfig, MAIRLPredictor, MaxEntPredictor
from mairl.predictors.goals import GoalMixtureConfig, GoalMixturePredictor

register_predictor(ConstantVelocity.name, ConstantVelocity)
register_predictor(MaxEntPredictor.name, MaxEntPredictor)
register_predictor(MAIRLPredictor.name, MAIRLPredictor)
register_predictor(GoalMixturePredictor.name, GoalMixturePredictor)

__all__ = ["SHIPPED_CONFIG", "ConstantVelocity", "GamePredictor", "GamePredictorConfig", "GoalMixtureConfig",
           "GoalMixturePredictor", "MAIRLPredictor", "MaxEntPredictor", "Predictor", "PredictorFactory", "SceneContext",
           "ScenePredictor", "UnknownPredictorError", "constant_velocity_mean",
           "get_predictor", "predictor_names", "register_predictor"]
