"""`straight_line`: straight toward the current route target at the preferred speed, non-reactive."""

from __future__ import annotations

import numpy as np

from socnav.crowds.base import RouteFollower, active_col, unit
from socnav.episode import RobotState, WorldState
from socnav.scenario import Pedestrians, Scenario


class StraightLineCrowd:
    """Straight toward the current route target at the preferred speed; ignores everyone (non-reactive)."""

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        self.v_pref = pedestrians.preferred_speed
        self.dt = scenario.dt
        self.follower = RouteFollower(pedestrians.route, scenario.crowd.waypoint_radius)

    def act(self, world: WorldState, robot: RobotState, rng: np.random.Generator) -> np.ndarray:
        target = self.follower.targets(world.position)
        e, dist = unit(target - world.position)
        speed = np.minimum(self.v_pref, dist / self.dt)  # do not overshoot the goal
        return np.where(active_col(world), e * speed[:, None], 0.0)


