"""The Planner protocol and the planner registry.

A planner is reset once per episode and asked for a PlanOutput every control tick. The harness
(socnav.rollout.run_episode) times each `plan` call and clips the returned velocity to the robot's limits; a
planner does no timing, no clipping of its own for safety, and no I/O.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

from socnav.episode import Observation, PlanOutput
from socnav.scenario import Scenario


@runtime_checkable
class Planner(Protocol):
    """Plans the robot's motion."""

    def reset(self, scenario: Scenario, seed: int) -> None:
        """Start an episode of `scenario` (robot limits in scenario.robot); `seed` for any randomness."""
        ...

    def plan(self, observation: Observation) -> PlanOutput:
        """The desired velocity (and optionally a path and diagnostics) for this tick."""
        ...


_REGISTRY: dict[str, Callable[[], Planner]] = {}


def register_planner(name: str, factory: Callable[[], Planner]) -> None:
    """Add a planner factory under `name` (a duplicate name is an error)."""
    if name in _REGISTRY:
        raise ValueError(f"planner '{name}' is already registered")
    _REGISTRY[name] = factory


def planner_names() -> list[str]:
    """Registered planner names, sorted."""
    return sorted(_REGISTRY)


def make_planner(name: str) -> Planner:
    """A fresh planner by registered name."""
    try:
        return _REGISTRY[name]()
    except KeyError:
        raise ValueError(f"unknown planner '{name}' (registered: {', '.join(planner_names())})") from None
