"""How an episode ended: exactly one Outcome per episode."""

from __future__ import annotations

import numpy as np

from socnav.episode import Episode, Outcome
from socnav.metrics.safety import count_robot_collisions


def reached_goal(ep: Episode) -> bool:
    """The last recorded robot position is within the goal tolerance: |p_T - g| <= tol (the loop stops there)."""
    return bool(np.linalg.norm(ep.robot_states[-1, :2] - ep.robot_goal) <= ep.robot_goal_tolerance)


def classify_outcome(ep: Episode, collision_distance: float = 0.0) -> Outcome:
    """The outcome, in priority order:

    planner_error  the episode holds a planner error message (it ended at that tick);
    collision      at least one robot-pedestrian collision event (socnav.metrics.safety.find_collision_events)
                   — the episode stops at the goal, so every recorded collision came before reaching it;
    success        the robot ended within its goal tolerance;
    timeout        otherwise (the time limit).
    """
    if ep.error:
        return Outcome.PLANNER_ERROR
    if count_robot_collisions(ep, collision_distance) > 0:
        return Outcome.COLLISION
    if reached_goal(ep):
        return Outcome.SUCCESS
    return Outcome.TIMEOUT
