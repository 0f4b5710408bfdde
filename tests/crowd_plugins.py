"""Plug-in crowd models for the registry tests, loaded by module path (`crowd_plugins:Still`). Not a test module."""

from __future__ import annotations

import numpy as np

from socnav.episode import RobotState, WorldState
from socnav.scenario import Pedestrians, Scenario


class Still:
    """Everyone stands still where they spawn."""

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        self.n = pedestrians.count

    def act(self, world: WorldState, robot: RobotState, rng: np.random.Generator) -> np.ndarray:
        return np.zeros((self.n, 2))


class NotACrowd:
    """Has no act()."""

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        pass


class NeedsArgs(Still):
    def __init__(self, speed: float) -> None:
        self.speed = speed
