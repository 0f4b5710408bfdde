"""The CrowdModel protocol, the crowd registry, and the helpers every route-walking model shares.

A crowd model is reset once per episode with the scenario and the expanded `Pedestrians` (routes, preferred
speeds, radii, replay tracks), then asked every control tick for desired velocities of all N pedestrians given the
`WorldState` (positions, velocities, active mask, radii) and the `RobotState`. Rows of inactive pedestrians are
ignored by the world. Randomness only through the `rng` argument. Models may keep per-episode state (route
progress, cached plans) between `reset` calls; they never touch the physics.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from socnav.episode import RobotState, WorldState
from socnav.registry import Registry
from socnav.scenario import Pedestrians, Scenario


@runtime_checkable
class CrowdModel(Protocol):
    """Drives the pedestrians of an episode."""

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        """Start an episode: pedestrians.count rows, fixed for the episode."""
        ...

    def act(self, world: WorldState, robot: RobotState, rng: np.random.Generator) -> np.ndarray:
        """Desired velocities (N, 2) [m/s] for the state at world.time; inactive rows are ignored."""
        ...


CROWDS: Registry[CrowdModel] = Registry(
    "crowd model", CrowdModel, "reset(scenario, pedestrians, rng) and act(world, robot, rng) -> (N, 2) velocities")
"""The crowd registry (socnav.registry.Registry): registered names and package.module:Class plug-ins."""


def register_crowd(name: str, factory: Callable[[], CrowdModel]) -> None:
    """Add a crowd model factory under `name` (a duplicate name is an error)."""
    CROWDS.register(name, factory)


def crowd_names() -> list[str]:
    """Registered crowd model names, sorted."""
    return CROWDS.names()


def make_crowd(name: str) -> CrowdModel:
    """A fresh crowd model by registered name, or a plug-in by module path ``package.module:Class``; ValueError for
    an unknown name or a plug-in that cannot be loaded, built, or does not implement CrowdModel."""
    return CROWDS.make(name)


def crowd_error(name: str) -> str:
    """'' when `name` is a usable crowd model (registered, or a plug-in that loads and builds), else why not."""
    return CROWDS.error_for(name)


# ----------------------------------------------------------------------------------------------------------------
# Route following, shared by all models that walk routes
# ----------------------------------------------------------------------------------------------------------------


class RouteFollower:
    """Which waypoint of its route each pedestrian heads for.

    route (N, K, 2) [m] from Pedestrians.route (index 0 = start). The target index starts at 1 and advances when the
    pedestrian is within `radius` of its target, or has passed it (moved beyond it along the incoming leg).
    """

    def __init__(self, route: np.ndarray, radius: float) -> None:
        self.route = route
        self.radius = float(radius)
        self.index = np.full(route.shape[0], min(1, route.shape[1] - 1), dtype=np.int64)

    def targets(self, position: np.ndarray) -> np.ndarray:
        """Update progress from position (N, 2) [m]; return the current targets (N, 2) [m]."""
        n, k = self.route.shape[:2]
        rows = np.arange(n)
        for _ in range(k):  # at most K advances per call
            target = self.route[rows, self.index]
            prev = self.route[rows, self.index - 1]
            near = np.linalg.norm(position - target, axis=1) < self.radius
            passed = np.sum((position - target) * (target - prev), axis=1) > 0.0
            advance = (near | passed) & (self.index < k - 1)
            if not advance.any():
                break
            self.index = self.index + advance
        return self.route[rows, self.index]


def unit(v: np.ndarray, eps: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors and norms along the last axis; zero vectors stay zero."""
    norm = np.linalg.norm(v, axis=-1)
    return v / np.maximum(norm, eps)[..., None], norm


def active_col(world: WorldState) -> np.ndarray:
    """world.active as a column (N, 1) for np.where over (N, 2)."""
    return world.active[:, None]


