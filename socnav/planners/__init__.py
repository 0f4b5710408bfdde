"""Robot planners: the Planner protocol, a registry by name, and the built-in planners."""

from socnav.planners.base import Planner, make_planner, planner_names, register_planner
from socnav.planners.goal_seek import GoalSeek

register_planner("goal_seek", GoalSeek)

__all__ = ["GoalSeek", "Planner", "make_planner", "planner_names", "register_planner"]
