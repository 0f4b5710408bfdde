"""`orca`: the robot as an ORCA agent (holonomic; the CrowdNav baseline), on socnav.orca's core.

Each tick the robot is row 0 of socnav.orca.solve_orca with the present pedestrians as neighbours at their current
positions and velocities (`solve` only the robot's row). Preferred velocity: toward the target (the next waypoint of
the global route, socnav.route, when there are walls; else the goal) at the preferred speed, never more than the
remaining distance to the goal per control period. `reciprocal=True` (CrowdNav's setting: it assumes the others
are ORCA agents too) takes half of each avoidance (responsibility 1/2); False avoids alone (responsibility 1, for
pedestrians that do not react). Walls: the scenario's segments with its physics half-thickness. The velocity is
limited to max_speed, its change from the current velocity to max_accel dt (ORCA's new velocity scaled back
toward the current one). Stats: feasible (1: the 2D LP found a velocity in every
half-plane; 0: the least-violation 3D LP's), constraints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from socnav.episode import Observation, PlanOutput
from socnav.orca import solve_orca
from socnav.route import RouteTarget
from socnav.scenario import Scenario


@dataclass(frozen=True)
class ORCAPlannerConfig:
    """Settings of the robot's ORCA (CrowdNav's defaults: time horizon 5 s, neighbour distance 10 m, 10 neighbours)."""

    time_horizon: float = 5.0
    time_horizon_obstacles: float = 5.0
    neighbour_distance: float = 10.0
    max_neighbours: int = 10
    reciprocal: bool = True
    """Pedestrians share the avoidance (1/2 each) as in CrowdNav; False: the robot avoids alone."""
    safety_margin: float = 0.0
    """Added to the robot's radius in the ORCA geometry [m]."""


class ORCAPlanner:
    """The `orca` planner (see the module docstring)."""

    def __init__(self, config: ORCAPlannerConfig | None = None) -> None:
        self.config = config or ORCAPlannerConfig()

    def reset(self, scenario: Scenario, seed: int) -> None:
        r = scenario.robot
        self.max_speed, self.max_accel = float(r.max_speed), float(r.max_accel)
        self.preferred_speed = float(min(r.preferred_speed, r.max_speed))
        self.wall_half = float(scenario.physics.wall_radius)
        self._target = RouteTarget(self.wall_half)

    def plan(self, observation: Observation) -> PlanOutput:
        cfg = self.config
        rob, peds = observation.robot, observation.pedestrians
        walls = np.asarray(observation.walls, dtype=float).reshape(-1, 2, 2)
        position = np.asarray(rob.position, dtype=float)
        target = self._target(observation)
        to = target - position
        dist = float(np.hypot(*to))
        to_goal = float(np.hypot(*(np.asarray(observation.goal, dtype=float) - position)))
        speed = min(self.preferred_speed, to_goal / float(observation.dt))
        preferred = to / dist * speed if dist > 1e-9 else np.zeros(2)
        act = np.flatnonzero(np.asarray(peds.active, dtype=bool))
        n = act.size + 1
        pos = np.vstack([position[None], np.asarray(peds.position, dtype=float)[act]])
        vel = np.vstack([np.asarray(rob.velocity, dtype=float)[None], np.asarray(peds.velocity, dtype=float)[act]])
        rad = np.concatenate([[float(rob.radius) + cfg.safety_margin], np.asarray(peds.radius, dtype=float)[act]])
        pref = np.zeros((n, 2))
        pref[0] = preferred
        solve = np.zeros(n, dtype=bool)
        solve[0] = True
        reactive = np.full(n, cfg.reciprocal)
        sol = solve_orca(pos, vel, rad, pref, np.full(n, self.max_speed), dt=float(observation.dt),
                         time_horizon=cfg.time_horizon, time_horizon_obstacles=cfg.time_horizon_obstacles,
                         neighbour_distance=cfg.neighbour_distance, max_neighbours=cfg.max_neighbours,
                         walls=walls if walls.shape[0] else None, reactive=reactive, solve=solve,
                         wall_thickness=self.wall_half)
        v = np.asarray(sol.velocity[0], dtype=float)
        v0 = np.asarray(rob.velocity, dtype=float)
        dv, dv_max = v - v0, self.max_accel * float(observation.dt)
        if float(np.hypot(*dv)) > dv_max:  # the acceleration limit (ORCA itself has none)
            v = v0 + dv * (dv_max / float(np.hypot(*dv)))
        return PlanOutput(velocity=v,
                          stats={"feasible": float(sol.feasible[0]), "constraints": float(sol.constraints[0])})


__all__ = ["ORCAPlanner", "ORCAPlannerConfig"]
