"""mairl: learning and predicting pedestrians with multi-agent maximum-entropy inverse RL.

numpy/scipy only; never imports socnav, pymunk or cvxpy.
"""

__version__ = "0.1.0"

# Public names are re-exported below, one block per module.
from mairl.dynamics import CONTROL_DIM, STATE_DIM, DoubleIntegrator, agent_slice
from mairl.features import DEFAULT_FEATURES, FEATURES, FeatureParams, FeatureTerms, get_feature, register_feature
from mairl.lq import LQGameSolution, Repair, solve_lq_game
from mairl.policy import GaussianPolicy, Rollouts, StateMoments, propagate_moments, sample_rollouts
from mairl.predictors import Predictor, get_predictor, predictor_names, register_predictor
from mairl.predictors.cv import ConstantVelocity
from mairl.solver import (
    Game,
    GameSolution,
    GameSolverConfig,
    SolverDiagnostics,
    feature_counts,
    player_costs,
    quadratize,
    solve_game,
)
from mairl.types import GaussianForecast, GaussianMixtureForecast, Observation, ObservationError, as_mixture
