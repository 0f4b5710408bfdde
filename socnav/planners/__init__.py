"""Robot planners: the Planner protocol, a registry by name, and the built-in planners."""

from socnav.planners.base import (
    PLANNERS,
    Planner,
    is_plugin,
    load_planner_factory,
    make_planner,
    planner_names,
    register_planner,
)
from socnav.planners.goal_seek import GoalSeek
from socnav.planners.mpc import MPCConfig, MPCPlanner
from socnav.planners.social_force import SocialForcePlanner, SocialForcePlannerConfig

register_planner("goal_seek", GoalSeek)
register_planner("mpc", MPCPlanner)
register_planner("social_force", SocialForcePlanner)

__all__ = ["PLANNERS", "GoalSeek", "MPCConfig", "MPCPlanner", "Planner", "SocialForcePlanner",
           "SocialForcePlannerConfig", "is_plugin", "load_planner_factory", "make_planner", "planner_names",
           "register_planner"]
