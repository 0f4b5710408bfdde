"""socnav: a simulation-in-the-loop social navigation evaluator.

May import mairl; mairl never imports socnav.
"""

__version__ = "0.1.0"

# Public names are re-exported below, one block per module.

# scenarios, world, crowd, episodes (issue 5)
from socnav.crowd import CrowdModel, crowd_names, make_crowd, register_crowd  # noqa: E402
from socnav.episode import (  # noqa: E402
    Episode,
    Forecast,
    Observation,
    Outcome,
    PlanOutput,
    RobotState,
    WorldState,
    load_episode,
    save_episode,
)
from socnav.planners import Planner, make_planner, planner_names, register_planner  # noqa: E402
from socnav.rollout import Forecaster, run_episode  # noqa: E402
from socnav.scenario import Pedestrians, Scenario, ScenarioError, expand_pedestrians, load_scenario  # noqa: E402
