"""`stand_still`: the robot stays where it is (zero velocity every tick): a parked robot, to measure whether the
crowd walks into it (issue 14). Used as a plug-in, ``socnav.planners.stand_still:StandStill``."""

from __future__ import annotations

import numpy as np

from socnav.episode import Observation, PlanOutput
from socnav.scenario import Scenario


class StandStill:
    """Desired velocity zero at every tick."""

    def reset(self, scenario: Scenario, seed: int) -> None:
        pass

    def plan(self, observation: Observation) -> PlanOutput:
        return PlanOutput(velocity=np.zeros(2))
