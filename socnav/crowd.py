"""Pedestrian controllers: a CrowdModel protocol, a registry by name, and the baselines.

A crowd model is reset once per episode with the scenario and the expanded `Pedestrians` (routes, preferred
speeds, radii, replay tracks), then asked every control tick for desired velocities of all N pedestrians given the
`WorldState` (positions, velocities, active mask, radii) and the `RobotState`. Rows of inactive pedestrians are
ignored by the world. Randomness only through the `rng` argument. Models may keep per-episode state (route
progress, cached plans) between `reset` calls; they never touch the physics.

Baselines:
- `social_force`: radius-aware Helbing-Molnar (goal attraction with relaxation time; exponential repulsion in
  surface distance from pedestrians, walls and the robot, the robot's scaled by robot_visibility).
- `cv`: straight toward the current route target at the preferred speed, non-reactive.
- `replay`: follows recorded Speedway tracks (needs a scenario with [replay]), non-reactive.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from socnav.episode import RobotState, WorldState
from socnav.scenario import SOURCE_REPLAY, Pedestrians, Scenario, SocialForceParams, point_segment_distance


@runtime_checkable
class CrowdModel(Protocol):
    """Drives the pedestrians of an episode."""

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        """Start an episode: pedestrians.count rows, fixed for the episode."""
        ...

    def act(self, world: WorldState, robot: RobotState, rng: np.random.Generator) -> np.ndarray:
        """Desired velocities (N, 2) [m/s] for the state at world.time; inactive rows are ignored."""
        ...


_REGISTRY: dict[str, Callable[[], CrowdModel]] = {}


def register_crowd(name: str, factory: Callable[[], CrowdModel]) -> None:
    """Add a crowd model factory under `name` (a duplicate name is an error)."""
    if name in _REGISTRY:
        raise ValueError(f"crowd model '{name}' is already registered")
    _REGISTRY[name] = factory


def crowd_names() -> list[str]:
    """Registered crowd model names, sorted."""
    return sorted(_REGISTRY)


def make_crowd(name: str) -> CrowdModel:
    """A fresh crowd model by registered name."""
    try:
        return _REGISTRY[name]()
    except KeyError:
        raise ValueError(f"unknown crowd model '{name}' (registered: {', '.join(crowd_names())})") from None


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


# ----------------------------------------------------------------------------------------------------------------
# Social force
# ----------------------------------------------------------------------------------------------------------------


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


def active_col(world: WorldState) -> np.ndarray:
    """world.active as a column (N, 1) for np.where over (N, 2)."""
    return world.active[:, None]


class ConstantVelocityCrowd:
    """Straight toward the current route target at the preferred speed; ignores everyone (non-reactive)."""

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        self.v_pref = pedestrians.preferred_speed
        self.dt = scenario.dt
        self.follower = RouteFollower(pedestrians.route, scenario.crowd.waypoint_radius)

    def act(self, world: WorldState, robot: RobotState, rng: np.random.Generator) -> np.ndarray:
        target = self.follower.targets(world.position)
        e, dist = unit(target - world.position)
        speed = np.minimum(self.v_pref, dist / self.dt)  # do not overshoot the goal
        return np.where(active_col(world), e * speed[:, None], 0.0)


class ReplayCrowd:
    """Follows the recorded tracks of a replay scenario: velocity = (recorded position at t + dt - position) / dt,
    with the track linearly interpolated in time; after a track's last frame, straight to its goal. Non-reactive
    (the physics still resolves contacts, e.g. with the robot)."""

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        if pedestrians.track is None or pedestrians.track_valid is None:
            raise ValueError(f"{scenario.source or scenario.name}: crowd 'replay' needs a scenario with [replay]")
        if np.any(pedestrians.source != SOURCE_REPLAY):
            raise ValueError(f"{scenario.source or scenario.name}: crowd 'replay' cannot drive non-replay "
                             "pedestrians (remove [[pedestrians]] and [[flows]] or choose another crowd)")
        self.peds = pedestrians
        self.dt = scenario.dt
        valid = pedestrians.track_valid
        self.first = np.where(valid.any(axis=1), np.argmax(valid, axis=1), 0)
        self.last = np.where(valid.any(axis=1), valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1), 0)

    def recorded_position(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated recorded positions (N, 2) [m] at time t [s] and whether t lies inside each track (N,)."""
        p = self.peds
        f = (t - p.track_t0) / p.track_dt
        f0 = np.clip(np.floor(f).astype(np.int64), self.first, self.last)
        f1 = np.clip(f0 + 1, self.first, self.last)
        w = np.clip(f - f0, 0.0, 1.0)[:, None]  # (N, 1)
        rows = np.arange(p.count)
        pos = (1.0 - w) * p.track[rows, f0] + w * p.track[rows, f1]
        inside = (f >= self.first) & (f <= self.last)
        return pos, inside

    def act(self, world: WorldState, robot: RobotState, rng: np.random.Generator) -> np.ndarray:
        want, inside = self.recorded_position(world.time + self.dt)
        v = (want - world.position) / self.dt
        e, dist = unit(self.peds.goal - world.position)
        v_goal = e * np.minimum(self.peds.preferred_speed, dist / self.dt)[:, None]
        return np.where(active_col(world), np.where(inside[:, None], v, v_goal), 0.0)


register_crowd("social_force", SocialForceCrowd)
register_crowd("cv", ConstantVelocityCrowd)
register_crowd("replay", ReplayCrowd)
