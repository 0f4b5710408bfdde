"""`orca`: optimal reciprocal collision avoidance (socnav.orca, van den Berg et al. 2011), the crowd model of CrowdNav
and most social-navigation benchmarks.

Every tick each present pedestrian's preferred velocity points at its current route target (socnav.crowds.base
RouteFollower) at its preferred speed (slowing onto its final goal so it does not overshoot), and ORCA picks the
velocity closest to it that avoids the other present pedestrians (reciprocally, responsibility 1/2), the walls (their
physics half-thickness included), and
the robot when the scenario's robot_visibility is > 0 (as a non-reactive neighbour: responsibility 1, since it is
not assumed to yield; ORCA has no partial visibility, so any visibility > 0 counts as seen). The speed disc is
`max_speed_factor` x the preferred speed. Deterministic: the crowd draws no random numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from socnav.crowds.base import RouteFollower, unit
from socnav.episode import RobotState, WorldState
from socnav.orca import solve_orca
from socnav.scenario import Pedestrians, Scenario


@dataclass(frozen=True)
class OrcaCrowdParams:
    """Settings of the orca crowd; the defaults are CrowdNav's (crowd_sim/envs/policy/orca.py)."""

    time_horizon: float = 5.0
    """tau for other agents [s]."""
    time_horizon_obstacles: float = 5.0
    """tau for walls [s]."""
    neighbour_distance: float = 10.0
    """Centre distance within which agents are neighbours [m]."""
    max_neighbours: int = 10
    """At most this many nearest neighbours count."""
    safety_margin: float = 0.01
    """Added to every radius inside ORCA (not in the physics) [m], CrowdNav's 0.01 m."""
    max_speed_factor: float = 1.0
    """ORCA's speed disc = this x the preferred speed (CrowdNav: max speed = preferred speed)."""

    def __post_init__(self) -> None:
        for name in ("time_horizon", "time_horizon_obstacles", "neighbour_distance", "max_speed_factor"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"OrcaCrowdParams.{name}: must be > 0, got {getattr(self, name)}")
        if self.max_neighbours < 0 or self.safety_margin < 0.0:
            raise ValueError("OrcaCrowdParams: max_neighbours and safety_margin must be >= 0")


@dataclass(frozen=True)
class OrcaCrowdStats:
    """Diagnostics of an orca crowd episode so far: ticks, pedestrian_solves (pedestrian-ticks solved) and
    infeasible_solves (of those, where the half-planes left no velocity and the 3D LP's least violation was used)."""

    ticks: int
    pedestrian_solves: int
    infeasible_solves: int


class OrcaCrowd:
    """ORCA pedestrians (see the module docstring); `params` default to OrcaCrowdParams()."""

    def __init__(self, params: OrcaCrowdParams | None = None) -> None:
        self.params = params or OrcaCrowdParams()

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        self.dt = float(scenario.dt)
        self.visibility = float(scenario.crowd.robot_visibility)
        self.v_pref = pedestrians.preferred_speed
        self.walls, _ = scenario.world.wall_segments()
        self.wall_thickness = float(scenario.physics.wall_radius)
        self.follower = RouteFollower(pedestrians.route, scenario.crowd.waypoint_radius)
        self.final = pedestrians.route.shape[1] - 1
        self._ticks = self._solves = self._infeasible = 0

    @property
    def stats(self) -> OrcaCrowdStats:
        return OrcaCrowdStats(self._ticks, self._solves, self._infeasible)

    def act(self, world: WorldState, robot: RobotState, rng: np.random.Generator) -> np.ndarray:
        p = self.params
        target = self.follower.targets(world.position)
        idx = np.flatnonzero(world.active)  # ORCA runs over the A present pedestrians (+ the robot when seen)
        out = np.zeros_like(world.velocity)
        self._ticks += 1
        if idx.size == 0:
            return out
        e, dist = unit(target[idx] - world.position[idx])  # (A, 2), (A,)
        last = self.follower.index[idx] == self.final
        speed = np.where(last, np.minimum(self.v_pref[idx], dist / self.dt), self.v_pref[idx])
        position, velocity = world.position[idx], world.velocity[idx]
        radius = world.radius[idx] + p.safety_margin
        preferred = e * speed[:, None]
        max_speed = p.max_speed_factor * self.v_pref[idx]
        reactive = np.ones(idx.size, dtype=bool)
        if self.visibility > 0.0:  # the robot: a non-reactive neighbour row, not solved
            position = np.vstack([position, robot.position[None]])
            velocity = np.vstack([velocity, robot.velocity[None]])
            radius = np.append(radius, robot.radius + p.safety_margin)
            preferred = np.vstack([preferred, robot.velocity[None]])
            max_speed = np.append(max_speed, np.linalg.norm(robot.velocity))
            reactive = np.append(reactive, False)
        solve = np.zeros(reactive.shape[0], dtype=bool)
        solve[: idx.size] = True
        sol = solve_orca(position, velocity, radius, preferred, max_speed, dt=self.dt,
                         time_horizon=p.time_horizon, time_horizon_obstacles=p.time_horizon_obstacles,
                         neighbour_distance=p.neighbour_distance, max_neighbours=p.max_neighbours,
                         walls=self.walls, reactive=reactive, solve=solve, wall_thickness=self.wall_thickness)
        out[idx] = sol.velocity[: idx.size]
        self._solves += idx.size
        self._infeasible += int(np.count_nonzero(~sol.feasible[: idx.size]))
        return out
