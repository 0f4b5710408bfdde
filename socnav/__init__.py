"""socnav: a simulation-in-the-loop social navigation evaluator.

May import mairl; mairl never imports socnav.
"""

# Public names are re-exported below, one block per module.
# scenarios, world, crowd, episodes (issue 5); outcomes, predictors, metrics (issue 6)
# batch runs, comparison statistics and regression suites (issue 7)
from socnav.batch import BatchSummary, JobSpec, expand_grid, run_batch  # noqa: E402
from socnav.check import SuiteError, load_suite, run_suite  # noqa: E402
from socnav.crowds import (  # noqa: E402
    CrowdModel,
    MairlCrowd,
    crowd_names,
    group_neighbours,
    make_crowd,
    register_crowd,
)
from socnav.episode import (  # noqa: E402
    Episode,
    GaussianForecast,
    Observation,
    Outcome,
    PlanOutput,
    RobotState,
    WorldState,
    load_episode,
    save_episode,
    validate_forecast,
    validate_observation,
)
from socnav.metrics import MetricThresholds, compute_metrics, metric_names  # noqa: E402
from socnav.planners import Planner, make_planner, planner_names, register_planner  # noqa: E402
from socnav.predictors import ForecastSetup, forecaster_names, make_forecaster, register_forecaster  # noqa: E402
from socnav.realism import RealismMetrics, Tracks, compute_realism, evaluate_realism  # noqa: E402
from socnav.rollout import Forecaster, run_counterfactual, run_episode, without_robot  # noqa: E402
from socnav.scenario import Pedestrians, Scenario, ScenarioError, expand_pedestrians, load_scenario  # noqa: E402
from socnav.stats import bootstrap_ci, paired_difference, wilson_interval  # noqa: E402
from socnav.version import __version__
