"""Safety of the robot around pedestrians: collision events with fault, clearance, near misses, time to collision.

Conventions (all metrics of socnav.metrics): instants k = 0..T are the recorded states, tick k is the interval
[t_k, t_k+1]. Surface distance d = |p_robot - p_i| - r_robot - r_i [m] (negative when the discs overlap); only
pedestrians present (ped_active) count. Between two instants both discs move on straight lines (the tick's
displacement), so the swept distance of tick k is the minimum of d over that interval, in closed form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from socnav.episode import ROBOT, WALL, Episode
from socnav.geometry import time_to_contact


def surface_distance(ep: Episode) -> np.ndarray:
    """Robot-pedestrian surface distance per instant (T+1, N) [m]; inf where the pedestrian is absent."""
    diff = ep.ped_states[:, :, :2] - ep.robot_states[:, None, :2]  # (T+1, N, 2)
    surface = np.linalg.norm(diff, axis=-1) - ep.robot_radius - ep.ped_radius[None, :]  # (T+1, N)
    return np.where(ep.ped_active, surface, np.inf)


def robot_clearance(ep: Episode) -> np.ndarray:
    """Surface distance from the robot to the nearest present pedestrian per instant (T+1,) [m]; inf when none
    is present. d = min_i ||p_robot - p_i|| - r_robot - r_i, negative when the discs overlap."""
    return surface_distance(ep).min(axis=1, initial=np.inf)


def _swept(ep: Episode) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach within each tick: surface distance (T, N) [m] (inf unless the pedestrian is present at
    both ends) and the relative position pedestrian - robot at that moment (T, N, 2) [m].

    With r(s) = r_k + s (r_k+1 - r_k), s in [0, 1], the relative position along the tick, the closest point is
    s* = clip(-r_k . dr / |dr|^2, 0, 1) and the swept distance |r(s*)| - r_robot - r_i.
    """
    rel = ep.ped_states[:, :, :2] - ep.robot_states[:, None, :2]  # (T+1, N, 2)
    r0, dr = rel[:-1], rel[1:] - rel[:-1]  # (T, N, 2)
    den = np.sum(dr * dr, axis=-1)  # (T, N)
    s = np.clip(-np.sum(r0 * dr, axis=-1) / np.where(den > 0.0, den, 1.0), 0.0, 1.0)  # (T, N)
    closest = r0 + s[..., None] * dr  # (T, N, 2)
    surface = np.linalg.norm(closest, axis=-1) - ep.robot_radius - ep.ped_radius[None, :]
    present = ep.ped_active[:-1] & ep.ped_active[1:]  # (T, N)
    return np.where(present, surface, np.inf), closest


def swept_surface_distance(ep: Episode) -> np.ndarray:
    """Minimum robot-pedestrian surface distance within each tick (T, N) [m], inf unless the pedestrian is present
    at both of its instants (see `_swept` for the closed form)."""
    return _swept(ep)[0]


def contact_mask(ep: Episode) -> np.ndarray:
    """(T, N) bool: a robot-pedestrian touch began (a physics contact record) in tick k with pedestrian i."""
    c = ep.contacts
    mask = np.zeros((ep.num_ticks, ep.num_pedestrians), dtype=bool)
    ped = np.where(c.b == ROBOT, c.a, np.where(c.a == ROBOT, c.b, -1))  # (C,): the pedestrian of robot contacts
    keep = (ped >= 0) & (c.tick < ep.num_ticks)
    mask[c.tick[keep], ped[keep]] = True
    return mask


def collision_mask(ep: Episode, collision_distance: float = 0.0) -> np.ndarray:
    """(T, N) bool: robot and pedestrian i are in collision during tick k, i.e. a contact began in the tick or the
    swept surface distance dips below collision_distance [m]."""
    return contact_mask(ep) | (swept_surface_distance(ep) < collision_distance)


def rising_edges(mask: np.ndarray) -> np.ndarray:
    """(T, N) bool: mask is True at row k and False at row k - 1 (row -1 counts as False)."""
    before = np.vstack([np.zeros((1, mask.shape[1]), dtype=bool), mask[:-1]])
    return mask & ~before


@dataclass(frozen=True, eq=False)
class CollisionEvents:
    """Robot-pedestrian collision events, one per rising edge of `collision_mask`. All arrays (E,), time order.

    tick: the tick the collision began in; pedestrian: its index; robot_approach, pedestrian_approach [m/s]: the
    speed with which each moved toward the other in that tick (v_robot . n and v_ped . (-n), n the unit vector from
    the robot to the pedestrian at the closest approach, v the applied commands of the tick); robot_at_fault:
    robot_approach > pedestrian_approach.
    """

    tick: np.ndarray
    pedestrian: np.ndarray
    robot_approach: np.ndarray
    pedestrian_approach: np.ndarray
    robot_at_fault: np.ndarray

    @property
    def count(self) -> int:
        return int(self.tick.shape[0])


def find_collision_events(ep: Episode, collision_distance: float = 0.0) -> CollisionEvents:
    """The collision events of an episode with at-fault attribution.

    An event is a rising edge (per pedestrian, over ticks) of collision_mask: a physics contact that began, or a
    swept surface distance below collision_distance. Fault: with n the unit vector from the robot to the pedestrian
    at the closest approach of the tick (the relative position at tick start if they coincide), the robot is at
    fault when it moved into the pedestrian faster than the pedestrian moved into it:
    v_robot,k . n > v_ped,k . (-n), with the applied (desired, clipped) velocity commands of tick k.
    """
    edges = rising_edges(collision_mask(ep, collision_distance))  # (T, N)
    tick, ped = np.nonzero(edges)  # row-major: time order
    _, closest = _swept(ep)
    rel = closest[tick, ped]  # (E, 2)
    start = ep.ped_states[tick, ped, :2] - ep.robot_states[tick, :2]
    length = np.linalg.norm(rel, axis=-1, keepdims=True)
    rel = np.where(length > 1e-9, rel, start)
    n = rel / np.maximum(np.linalg.norm(rel, axis=-1, keepdims=True), 1e-12)  # (E, 2): robot -> pedestrian
    robot_in = np.sum(ep.robot_commands[tick] * n, axis=-1)
    ped_in = -np.sum(ep.ped_commands[tick, ped] * n, axis=-1)
    return CollisionEvents(tick=tick.astype(np.int64), pedestrian=ped.astype(np.int64), robot_approach=robot_in,
                           pedestrian_approach=ped_in, robot_at_fault=robot_in > ped_in)


def count_robot_collisions(ep: Episode, collision_distance: float = 0.0) -> int:
    """Number of robot-pedestrian collision events E (rising edges, see find_collision_events) [count]."""
    return find_collision_events(ep, collision_distance).count


def count_at_fault_collisions(ep: Episode, collision_distance: float = 0.0) -> int:
    """Collision events in which the robot is at fault: #{e : v_robot . n > v_ped . (-n)} [count]."""
    return int(np.count_nonzero(find_collision_events(ep, collision_distance).robot_at_fault))


def compute_min_clearance(ep: Episode) -> float:
    """Minimum robot-pedestrian surface distance over the episode, swept between instants:
    min_{k, i} min_{s in [0, 1]} d_i(t_k + s dt) [m] (inf if no pedestrian was ever present)."""
    swept = swept_surface_distance(ep)
    instant = robot_clearance(ep)
    return float(min(swept.min(initial=np.inf), instant.min(initial=np.inf)))


def compute_mean_clearance(ep: Episode) -> float:
    """Mean over the instants k = 0..T with some pedestrian present of the nearest surface distance
    mean_k min_i d_i(t_k) [m] (NaN if nobody was ever present)."""
    c = robot_clearance(ep)
    c = c[np.isfinite(c)]
    return float(c.mean()) if c.size else float("nan")


def count_near_misses(ep: Episode, near_miss_distance: float = 0.2, collision_distance: float = 0.0) -> int:
    """Close approaches that never became a collision [count].

    Per pedestrian, a close approach is a maximal run of ticks with swept surface distance < near_miss_distance;
    it is a near miss when no tick of the run is in collision (collision_mask).
    """
    close = swept_surface_distance(ep) < near_miss_distance  # (T, N)
    colliding = collision_mask(ep, collision_distance) & close
    run = np.cumsum(rising_edges(close), axis=0) * close  # (T, N): run number within the column, 0 outside
    count = 0
    for i in np.flatnonzero(close.any(axis=0)):
        runs = np.unique(run[close[:, i], i])
        hit = np.unique(run[colliding[:, i], i])
        count += int(np.setdiff1d(runs, hit).size)
    return count


def time_to_collision(ep: Episode) -> np.ndarray:
    """Constant-velocity time to collision per instant and pedestrian (T+1, N) [s].

    With relative position r = p_i - p_robot, relative velocity w = v_i - v_robot and R = r_robot + r_i, the
    first t >= 0 with |r + t w| = R solves a t^2 + b t + c = 0, a = w.w, b = 2 r.w, c = r.r - R^2:
    TTC = 0 if c <= 0 (overlapping), (-b - sqrt(b^2 - 4ac)) / 2a if b < 0 and b^2 - 4ac >= 0, else inf.
    inf for absent pedestrians. Velocities are the recorded states.
    """
    r = ep.ped_states[:, :, :2] - ep.robot_states[:, None, :2]  # (T+1, N, 2)
    w = ep.ped_states[:, :, 2:] - ep.robot_states[:, None, 2:]  # (T+1, N, 2)
    ttc = time_to_contact(r, w, ep.robot_radius + ep.ped_radius[None, :])  # (T+1, N)
    return np.where(ep.ped_active, ttc, np.inf)


def compute_min_ttc(ep: Episode) -> float:
    """min over instants and present pedestrians of the constant-velocity TTC [s] (inf: never on a collision
    course)."""
    return float(time_to_collision(ep).min(initial=np.inf))


def compute_ttc_exposure(ep: Episode, ttc_threshold: float = 1.5) -> float:
    """Time exposed to a low TTC: dt x #{k in 0..T-1 : min_i TTC_i(t_k) < ttc_threshold} [s]."""
    ttc = time_to_collision(ep)[: ep.num_ticks].min(axis=1, initial=np.inf)  # (T,)
    return float(ep.dt * np.count_nonzero(ttc < ttc_threshold))


def count_wall_collisions(ep: Episode) -> int:
    """Robot-wall collisions: touches of the robot with a wall (one physics contact record each) [count]."""
    c = ep.contacts
    return int(np.count_nonzero(((c.a == ROBOT) & (c.b == WALL)) | ((c.a == WALL) & (c.b == ROBOT))))
