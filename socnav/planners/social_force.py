"""`social_force`: the robot follows the crowd's own radius-aware Helbing-Molnar model toward its goal.

The acceleration is socnav.crowds.social_force_acceleration with the robot as agent 0 and the present pedestrians
as the others (so the robot is repelled by pedestrians and walls exactly as a pedestrian would be, with the field of
view around its goal direction):

    a = (v0 e - v) / tau + sum_j w(phi_j) A_p exp(-d_j / B_p) n_j + sum_s A_w exp(-d_s / B_w) n_s

with e the unit direction to the goal, v0 = min(preferred_speed, |g - p| / dt) (it slows down to arrive, like
goal_seek), d surface distances and n unit vectors away from the others. The desired velocity v + a dt is limited
to an acceleration of max_accel (|dv| <= max_accel dt) and then to max_speed. Forecasts are not used (it reacts to
the present). Parameters: the scenario's crowd.social_force unless a config gives its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from socnav.crowds import social_force_acceleration
from socnav.episode import Observation, PlanOutput, RobotState
from socnav.scenario import Scenario, SocialForceParams

_NOBODY = RobotState(position=np.array([1e9, 1e9]), velocity=np.zeros(2), radius=0.0)
"""The kernel's 'robot' argument: nobody (visibility 0); the real robot is agent 0."""


@dataclass(frozen=True)
class SocialForcePlannerConfig:
    """Settings of the social-force planner."""

    params: SocialForceParams | None = None
    """Force parameters; None: the scenario's crowd.social_force (the pedestrians' own)."""


class SocialForcePlanner:
    """The robot as a social-force agent heading for its goal (see the module docstring)."""

    def __init__(self, config: SocialForcePlannerConfig | None = None) -> None:
        self.config = config or SocialForcePlannerConfig()

    def reset(self, scenario: Scenario, seed: int) -> None:
        self.params = self.config.params or scenario.crowd.social_force
        self.preferred_speed = scenario.robot.preferred_speed
        self.max_speed = scenario.robot.max_speed
        self.max_accel = scenario.robot.max_accel

    def plan(self, observation: Observation) -> PlanOutput:
        rob, peds, dt = observation.robot, observation.pedestrians, observation.dt
        idx = np.flatnonzero(np.asarray(peds.active, dtype=bool))
        position = np.vstack([rob.position[None], peds.position[idx]])  # (1 + A, 2): the robot is agent 0
        velocity = np.vstack([rob.velocity[None], peds.velocity[idx]])
        radius = np.concatenate([[rob.radius], peds.radius[idx]])
        dist = float(np.linalg.norm(observation.goal - rob.position))
        # the others' targets and speeds only shape their own (unused) rows
        target = np.vstack([observation.goal[None], peds.position[idx] + peds.velocity[idx]])
        v_pref = np.concatenate([[min(self.preferred_speed, dist / dt)], np.zeros(idx.size)])
        acc = social_force_acceleration(position, velocity, radius, np.ones(idx.size + 1, dtype=bool), target,
                                        v_pref, np.asarray(observation.walls, dtype=float).reshape(-1, 2, 2),
                                        _NOBODY, 0.0, self.params)[0]  # (2,)
        dv = acc * dt
        norm = float(np.linalg.norm(dv))
        if norm > self.max_accel * dt:
            dv *= self.max_accel * dt / norm
        v = rob.velocity + dv
        speed = float(np.linalg.norm(v))
        if speed > self.max_speed:
            v *= self.max_speed / speed
        return PlanOutput(velocity=v, stats={"force": float(np.linalg.norm(acc))})
