"""Plug-in planners for the batch tests, loaded by module path (`planner_plugins:Raises`): each misbehaves in one
named way. Not a test module (pytest collects test_*.py only); tests/ is on sys.path under pytest."""

from __future__ import annotations

import time

import numpy as np

from socnav.episode import Observation, PlanOutput
from socnav.planners import GoalSeek
from socnav.scenario import Scenario


class Raises(GoalSeek):
    """goal_seek until tick 3, then a RuntimeError."""

    def plan(self, observation: Observation) -> PlanOutput:
        if observation.tick == 3:
            raise RuntimeError("deliberate failure at tick 3")
        return super().plan(observation)


class ReturnsNaN(GoalSeek):
    """A NaN velocity from tick 2 on."""

    def plan(self, observation: Observation) -> PlanOutput:
        if observation.tick >= 2:
            return PlanOutput(velocity=np.array([np.nan, 0.0]))
        return super().plan(observation)


class Sleeps(GoalSeek):
    """Hangs for 60 s in its second plan() call (only a timer can stop it)."""

    def plan(self, observation: Observation) -> PlanOutput:
        if observation.tick == 1:
            time.sleep(60.0)
        return super().plan(observation)


class Slow(GoalSeek):
    """goal_seek, 10 ms of wall clock per plan() call (episodes long enough to be killed mid-run)."""

    def plan(self, observation: Observation) -> PlanOutput:
        time.sleep(0.01)
        return super().plan(observation)


class NotAPlanner:
    """Has no plan()."""

    def reset(self, scenario: Scenario, seed: int) -> None:
        pass
