"""`social_force`: radius-aware Helbing-Molnar social force (goal attraction with a relaxation time; exponential
repulsion in surface distance from pedestrians, walls and the robot, the robot's scaled by robot_visibility)."""

from __future__ import annotations

import numpy as np

from socnav.crowds.base import RouteFollower, unit
from socnav.episode import RobotState, WorldState
from socnav.geometry import point_segment_distance
from socnav.scenario import Pedestrians, Scenario, SocialForceParams


def social_force_acceleration(position: np.ndarray, velocity: np.ndarray, radius: np.ndarray, active: np.ndarray,
                              target: np.ndarray, v_pref: np.ndarray, walls: np.ndarray,
                              robot: RobotState, visibility: float, p: SocialForceParams) -> np.ndarray:
    """Radius-aware Helbing-Molnar acceleration (N, 2) [m/s^2].

    a_i = (v_pref,i e_i - v_i) / tau                                        goal attraction
        + sum_j w(phi_ij) A_p exp(-d_ij / B_p) n_ij                         pedestrians, d_ij = |p_i - p_j| - r_i - r_j
        + sum_s A_w exp(-d_is / B_w) n_is                                   wall edges, d_is = dist - r_i
        + visibility w(phi_iR) A_R exp(-d_iR / B_R) n_iR                    the robot
    with n the unit vector pointing away from the other, e_i the unit direction to the target, and the field-of-view
    weight w(phi) = lambda + (1 - lambda)(1 + cos phi) / 2 where cos phi = e_i . (-n). Interactions beyond
    p.cutoff surface distance and with inactive pedestrians are masked out.

    position, velocity, target (N, 2); radius, v_pref, active (N,); walls (S, 2, 2); p: SocialForceParams.
    """
    n = position.shape[0]
    e, _ = unit(target - position)  # (N, 2)
    acc = (v_pref[:, None] * e - velocity) / p.tau

    def fov(normal: np.ndarray) -> np.ndarray:  # normal (..., 2) pointing away from the other
        cos_phi = -np.sum(e[:, None, :] * normal, axis=-1) if normal.ndim == 3 else -np.sum(e * normal, axis=-1)
        return p.anisotropy + (1.0 - p.anisotropy) * 0.5 * (1.0 + cos_phi)

    diff = position[:, None, :] - position[None, :, :]  # (N, N, 2): from j to i
    nij, dist = unit(diff)  # (N, N, 2), (N, N)
    surface = dist - (radius[:, None] + radius[None, :])  # (N, N)
    mask = active[:, None] & active[None, :] & ~np.eye(n, dtype=bool) & (surface < p.cutoff)  # (N, N)
    mag = np.where(mask, p.ped_strength * np.exp(-np.maximum(surface, -p.ped_range) / p.ped_range), 0.0)  # (N, N)
    acc += np.sum((mag * fov(nij))[..., None] * nij, axis=1)

    if walls.shape[0]:
        d, closest = point_segment_distance(position, walls)  # (N, S), (N, S, 2)
        niw, _ = unit(position[:, None, :] - closest)  # (N, S, 2)
        surf = d - radius[:, None]  # (N, S)
        magw = np.where(surf < p.cutoff, p.wall_strength * np.exp(-np.maximum(surf, -p.wall_range) / p.wall_range),
                        0.0)  # (N, S)
        acc += np.sum(magw[..., None] * niw, axis=1)

    if visibility > 0.0:
        nir, dr = unit(position - robot.position[None, :])  # (N, 2), (N,)
        surf = dr - radius - robot.radius
        magr = np.where(surf < p.cutoff, p.robot_strength * np.exp(-np.maximum(surf, -p.robot_range) / p.robot_range),
                        0.0)
        acc += (visibility * magr * fov(nir))[:, None] * nir
    return np.where(active[:, None], acc, 0.0)


class SocialForceCrowd:
    """Helbing-Molnar social force; desired velocity v + a dt, capped at max_speed_factor x v_pref."""

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        self.params = scenario.crowd.social_force
        self.visibility = scenario.crowd.robot_visibility
        self.dt = scenario.dt
        self.v_pref = pedestrians.preferred_speed
        self.walls, _ = scenario.world.wall_segments()
        self.follower = RouteFollower(pedestrians.route, scenario.crowd.waypoint_radius)

    def act(self, world: WorldState, robot: RobotState, rng: np.random.Generator) -> np.ndarray:
        target = self.follower.targets(world.position)
        idx = np.flatnonzero(world.active)  # the kernel runs over the A present pedestrians only
        acc = social_force_acceleration(world.position[idx], world.velocity[idx], world.radius[idx],
                                        np.ones(idx.shape[0], dtype=bool), target[idx], self.v_pref[idx],
                                        self.walls, robot, self.visibility, self.params)  # (A, 2)
        v = world.velocity[idx] + acc * self.dt
        v_dir, speed = unit(v)
        v_max = self.params.max_speed_factor * self.v_pref[idx]
        out = np.zeros_like(world.velocity)
        out[idx] = v_dir * np.minimum(speed, v_max)[:, None]
        return out


