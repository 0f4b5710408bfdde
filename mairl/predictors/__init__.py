"""Predictors: observed histories -> Gaussian forecasts. The registry and protocol (:mod:`mairl.predictors.base`),
one module per family: ``cv`` (:mod:`mairl.predictors.cv`), the game predictors ``maxent`` and ``mairl``
(:mod:`mairl.predictors.game`). Importing this package registers the built-in ones."""

from mairl.predictors.base import (
    Predictor,
    PredictorFactory,
    UnknownPredictorError,
    get_predictor,
    predictor_names,
    register_predictor,
)
from mairl.predictors.cv import ConstantVelocity, constant_velocity_mean
from mairl.predictors.game import SHIPPED_CONFIG, GamePredictor, GamePredictorConfig, MAIRLPredictor, MaxEntPredictor

register_predictor(ConstantVelocity.name, ConstantVelocity)
register_predictor(MaxEntPredictor.name, MaxEntPredictor)
register_predictor(MAIRLPredictor.name, MAIRLPredictor)

__all__ = ["SHIPPED_CONFIG", "ConstantVelocity", "GamePredictor", "GamePredictorConfig", "MAIRLPredictor",
           "MaxEntPredictor", "Predictor", "PredictorFactory", "UnknownPredictorError", "constant_velocity_mean",
           "get_predictor", "predictor_names", "register_predictor"]
