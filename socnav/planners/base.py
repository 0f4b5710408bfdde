"""The Planner protocol and the planner registry.

A planner is reset once per episode and asked for a PlanOutput every control tick. The harness
(socnav.rollout.run_episode) times each `plan` call and clips the returned velocity to the robot's limits; a
planner does no timing, no clipping of its own for safety, and no I/O.

Plug-ins: a planner name of the form ``package.module:Class`` (see `is_plugin`) is not looked up in the registry
but imported (socnav.registry, the one registry type of planners, crowds and forecasters): `make_planner` imports
``package.module`` (from the working directory or anywhere on sys.path), takes the attribute ``Class`` (dotted names
allowed), calls it with no arguments and checks that the result implements the Planner protocol. Every failure is a
ValueError that says what was tried.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

from socnav.episode import Observation, PlanOutput
from socnav.registry import Registry, is_plugin, load_plugin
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


PLANNERS: Registry[Planner] = Registry("planner", Planner, "reset(scenario, seed) and plan(observation) -> PlanOutput")
"""The planner registry (socnav.registry.Registry): registered names and package.module:Class plug-ins."""


def register_planner(name: str, factory: Callable[[], Planner]) -> None:
    """Add a planner factory under `name` (a duplicate name is an error)."""
    PLANNERS.register(name, factory)


def planner_names() -> list[str]:
    """Registered planner names, sorted."""
    return PLANNERS.names()


def load_planner_factory(spec: str) -> Callable[[], Planner]:
    """The class (or any no-argument callable) named by ``package.module:Class`` (socnav.registry.load_plugin)."""
    return load_plugin("planner", spec)


def make_planner(name: str) -> Planner:
    """A fresh planner by registered name, or a plug-in by module path ``package.module:Class`` (see the module
    docstring). ValueError for an unknown name, a plug-in that cannot be loaded or built, or an object that does not
    implement the Planner protocol."""
    return PLANNERS.make(name)


__all__ = ["PLANNERS", "Planner", "is_plugin", "load_planner_factory", "make_planner", "planner_names",
           "register_planner"]
