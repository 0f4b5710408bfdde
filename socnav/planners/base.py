"""The Planner protocol and the planner registry.

A planner is reset once per episode and asked for a PlanOutput every control tick. The harness
(socnav.rollout.run_episode) times each `plan` call and clips the returned velocity to the robot's limits; a
planner does no timing, no clipping of its own for safety, and no I/O.

Plug-ins: a planner name of the form ``package.module:Class`` (see `is_plugin`) is not looked up in the registry
but imported: `make_planner` imports ``package.module`` (from the working directory or anywhere on sys.path),
takes the attribute ``Class`` (dotted names allowed), calls it with no arguments and checks that the result
implements the Planner protocol. Every failure is a ValueError that says what was tried.
"""

from __future__ import annotations

import importlib
import os
import sys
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


def is_plugin(name: str) -> bool:
    """True for a plug-in planner given by module path, ``package.module:Class``."""
    return ":" in name


def load_planner_factory(spec: str) -> Callable[[], Planner]:
    """The class (or any no-argument callable) named by ``package.module:Class``. ValueError naming the module or
    the attribute when the import or the lookup fails. The working directory is put on sys.path (as `python -m`
    does) so a module next to the user's files is found by the `socnav` console script too."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr or ":" in attr:
        raise ValueError(f"plug-in planner '{spec}': expected 'package.module:Class'")
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.append(cwd)
    try:
        obj: object = importlib.import_module(module_name)
    except Exception as exc:  # ImportError, but also a SyntaxError or any error raised by the module's code
        raise ValueError(f"plug-in planner '{spec}': cannot import module '{module_name}' "
                         f"({type(exc).__name__}: {exc})") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"plug-in planner '{spec}': module '{module_name}' has no attribute '{attr}'")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(f"plug-in planner '{spec}': '{attr}' is not a class or callable")
    return obj  # type: ignore[return-value]


def make_planner(name: str) -> Planner:
    """A fresh planner by registered name, or a plug-in by module path ``package.module:Class`` (see the module
    docstring). ValueError for an unknown name, a plug-in that cannot be loaded or built, or an object that does not
    implement the Planner protocol."""
    if is_plugin(name):
        factory = load_planner_factory(name)
        try:
            planner = factory()
        except Exception as exc:
            raise ValueError(f"plug-in planner '{name}': calling it with no arguments failed "
                             f"({type(exc).__name__}: {exc})") from None
        if not isinstance(planner, Planner):
            raise ValueError(f"plug-in planner '{name}': {type(planner).__name__} does not implement the Planner "
                             "protocol (reset(scenario, seed) and plan(observation) -> PlanOutput)")
        return planner
    try:
        return _REGISTRY[name]()
    except KeyError:
        raise ValueError(f"unknown planner '{name}' (registered: {', '.join(planner_names())}; "
                         "or a plug-in as package.module:Class)") from None
