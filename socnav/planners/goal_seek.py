"""`goal_seek`: straight to the goal at the preferred speed, acceleration-limited, no avoidance."""

from __future__ import annotations

import numpy as np

from socnav.episode import Observation, PlanOutput
from socnav.scenario import Scenario


class GoalSeek:
    """Desired velocity: toward the goal at preferred_speed (never more than the remaining distance per tick), the
    change from the current velocity limited to max_accel * dt."""

    def reset(self, scenario: Scenario, seed: int) -> None:
        self.speed = scenario.robot.preferred_speed
        self.max_accel = scenario.robot.max_accel

    def plan(self, observation: Observation) -> PlanOutput:
        offset = observation.goal - observation.robot.position
        dist = float(np.linalg.norm(offset))
        want = offset / max(dist, 1e-9) * min(self.speed, dist / observation.dt)
        dv = want - observation.robot.velocity
        dv_max = self.max_accel * observation.dt
        norm = float(np.linalg.norm(dv))
        if norm > dv_max:
            dv *= dv_max / norm
        return PlanOutput(velocity=observation.robot.velocity + dv)
