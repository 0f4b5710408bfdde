"""`dwa`: the dynamic window approach (Fox, Burgard & Thrun 1997) for the holonomic robot (velocity commands).

Each tick, with v0 the robot's velocity, a_max, v_max its limits and dt the control period:

1. Dynamic window: velocities reachable within one control period, V_d = {v : |v - v0| <= a_max dt, |v| <= v_max},
   sampled on `rings` circles of radii a_max dt i / rings (i = 1..rings) x `headings` directions (the first one
   toward the target) plus v0 itself; samples outside the speed disc are scaled back onto it.
2. Each candidate v is held for the horizon T (steps `step`): p(tau) = p + v tau. Pedestrians move along their
   forecast means (every mixture mode of weight >= `mode_threshold`, resampled as the mpc does; without a forecast,
   at their current velocities). gap(tau) is the smallest surface distance to a pedestrian (centre distance - radii)
   or a wall segment (distance - robot radius - wall half-thickness).
3. Admissible (the paper's condition): v can stop before the first contact, |v|^2 <= 2 a_max d_free(v), where
   d_free = |v| tau_c is the distance travelled before the first tau_c with gap(tau_c) <= 0 (inf if none within T),
   and gap(0) > 0 or the candidate increases the gap in its first step.
4. Score G(v) = w_goal progress + w_clear min(gap_min, cap) / cap + w_speed |v| / v_max with progress =
   (|p - w| - |p + v T - w|) / (v_max T), w the target: the first waypoint of the global route (socnav.route) when
   walls are present, else the goal; gap_min = min over tau of gap(tau). The admissible candidate of largest score is
   commanded (ties: the first sampled). None admissible: brake, |v0| reduced by a_max dt along v0.

Stats: admissible (count), score, gap_min [m] (NaN: nothing within reach), braking (1: none admissible).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mairl.types import as_mixture
from socnav.episode import Observation, PlanOutput
from socnav.route import RouteTarget
from socnav.scenario import Scenario


@dataclass(frozen=True)
class DWAConfig:
    """Settings of the dynamic window planner."""

    horizon: float = 2.0
    """T: how long each candidate velocity is held [s]."""
    step: float = 0.1
    """Simulation step of the candidates [s]."""
    rings: int = 4
    """Circles of samples in the dynamic window."""
    headings: int = 16
    """Directions per circle."""
    w_goal: float = 1.0
    """Weight of the progress toward the target."""
    w_clear: float = 0.3
    """Weight of the clearance term."""
    w_speed: float = 0.1
    """Weight of the speed term."""
    clearance_cap: float = 1.0
    """cap: clearance beyond this [m] scores no more."""
    mode_threshold: float = 0.05
    """Mixture modes lighter than this are not used as obstacles."""
    use_route: bool = True
    """Head for the global route's next waypoint when there are walls (False: the goal)."""

    def __post_init__(self) -> None:
        if not (self.horizon > 0.0 and self.step > 0.0 and self.clearance_cap > 0.0):
            raise ValueError("DWAConfig.horizon, step and clearance_cap must be > 0")
        if self.rings < 1 or self.headings < 1:
            raise ValueError("DWAConfig.rings and headings must be >= 1")


def window_samples(v0: np.ndarray, target_dir: np.ndarray, reach: float, v_max: float, rings: int,
                   headings: int) -> np.ndarray:
    """Candidate velocities (C, 2) [m/s] of the dynamic window (step 1 of the module docstring); row 0 is v0."""
    base = math.atan2(float(target_dir[1]), float(target_dir[0]))
    ang = base + 2.0 * np.pi * np.arange(headings) / headings  # (A,)
    rad = reach * np.arange(1, rings + 1) / rings  # (R,)
    ring = v0 + (rad[:, None, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)[None]).reshape(-1, 2)
    cand = np.vstack([v0[None], ring])
    speed = np.linalg.norm(cand, axis=1)
    return cand * np.minimum(1.0, v_max / np.maximum(speed, 1e-12))[:, None]


def obstacle_tracks(obs: Observation, times: np.ndarray, mode_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Predicted pedestrian centres (P, T, 2) [m] at `times` (T,) [s] and their radii (P,) [m] (P: present
    pedestrians x kept modes)."""
    peds = obs.pedestrians
    act = np.flatnonzero(np.asarray(peds.active, dtype=bool))
    pos = np.asarray(peds.position, dtype=float)[act]
    rad = np.asarray(peds.radius, dtype=float)[act]
    if act.size == 0:
        return np.zeros((0, times.size, 2)), np.zeros(0)
    if obs.forecast is None:
        vel = np.asarray(peds.velocity, dtype=float)[act]
        return pos[:, None] + times[None, :, None] * vel[:, None], rad
    fc = as_mixture(obs.forecast)
    w = np.asarray(fc.weights, dtype=float)[act]  # (A, M)
    keep = (w >= mode_threshold) | (w == w.max(axis=1, keepdims=True))
    a_idx, m_idx = np.nonzero(keep)
    mean = np.asarray(fc.mean, dtype=float)[act][a_idx, m_idx]  # (P, F, 2)
    nodes = np.concatenate([pos[a_idx, None], mean], axis=1)  # (P, F+1, 2)
    node_t = fc.dt * np.arange(nodes.shape[1])
    s = np.minimum(times, node_t[-1])
    track = np.stack([np.stack([np.interp(s, node_t, nodes[p, :, i]) for i in range(2)], axis=1)
                      for p in range(nodes.shape[0])])  # (P, T, 2)
    beyond = np.maximum(times - node_t[-1], 0.0)
    last_v = (nodes[:, -1] - nodes[:, -2]) / fc.dt if nodes.shape[1] > 1 else np.zeros((nodes.shape[0], 2))
    return track + beyond[None, :, None] * last_v[:, None], rad[a_idx]


def candidate_gaps(position: np.ndarray, cand: np.ndarray, times: np.ndarray, tracks: np.ndarray,
                   ped_radius: np.ndarray, robot_radius: float, walls: np.ndarray, wall_half: float) -> np.ndarray:
    """Surface gaps (C, T) [m] of candidates (C, 2) held over times (T,) [s] (step 2 of the module docstring)."""
    pts = position[None, None] + times[None, :, None] * cand[:, None]  # (C, T, 2)
    gap = np.full(pts.shape[:2], np.inf)
    if tracks.shape[0]:
        d = np.linalg.norm(pts[:, None] - tracks[None], axis=-1) - ped_radius[None, :, None] - robot_radius
        gap = np.minimum(gap, d.min(axis=1))
    if walls.shape[0]:
        flat = pts.reshape(-1, 2)
        from socnav.geometry import point_segment_distance

        dw, _ = point_segment_distance(flat, walls)  # (C T, S)
        gap = np.minimum(gap, dw.min(axis=1).reshape(gap.shape) - robot_radius - wall_half)
    return gap


def admissible(cand: np.ndarray, gaps: np.ndarray, times: np.ndarray, a_max: float) -> np.ndarray:
    """Step 3 of the module docstring: (C,) bool. gaps (C, T) at times (T,) with times[0] = 0."""
    speed = np.linalg.norm(cand, axis=1)
    hit = gaps[:, 1:] <= 0.0  # (C, T-1)
    first = np.where(hit.any(axis=1), np.argmax(hit, axis=1) + 1, -1)
    d_free = np.where(first >= 0, speed * times[np.maximum(first, 0)], np.inf)
    can_stop = speed**2 <= 2.0 * a_max * d_free
    clear_now = (gaps[:, 0] > 0.0) | (gaps[:, 1] > gaps[:, 0])
    return can_stop & clear_now


class DWAPlanner:
    """The `dwa` planner (see the module docstring)."""

    def __init__(self, config: DWAConfig | None = None) -> None:
        self.config = config or DWAConfig()

    def reset(self, scenario: Scenario, seed: int) -> None:
        r = scenario.robot
        self.max_speed, self.max_accel = float(r.max_speed), float(r.max_accel)
        self.preferred_speed = float(min(r.preferred_speed, r.max_speed))
        self.wall_half = float(scenario.physics.wall_radius)
        self._route_target = RouteTarget(self.wall_half)

    def target(self, obs: Observation) -> np.ndarray:
        """The point the robot heads for: the next route waypoint (walls present) or the goal."""
        if not self.config.use_route:
            return np.asarray(obs.goal, dtype=float)
        return self._route_target(obs)

    def scores(self, obs: Observation, cand: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                       np.ndarray]:
        """Score (C,), admissibility (C,) and smallest gap (C,) [m] of candidate velocities (C, 2)."""
        cfg = self.config
        position = np.asarray(obs.robot.position, dtype=float)
        times = cfg.step * np.arange(int(round(cfg.horizon / cfg.step)) + 1)  # (T,), times[0] = 0
        tracks, ped_r = obstacle_tracks(obs, times, cfg.mode_threshold)
        walls = np.asarray(obs.walls, dtype=float).reshape(-1, 2, 2)
        gaps = candidate_gaps(position, cand, times, tracks, ped_r, float(obs.robot.radius), walls, self.wall_half)
        ok = admissible(cand, gaps, times, self.max_accel)
        horizon = times[-1]
        progress = (np.linalg.norm(position - target) - np.linalg.norm(position + horizon * cand - target, axis=1))
        progress = progress / (self.max_speed * horizon)
        gap_min = gaps.min(axis=1)
        score = (cfg.w_goal * progress + cfg.w_clear * np.minimum(np.maximum(gap_min, 0.0), cfg.clearance_cap)
                 / cfg.clearance_cap + cfg.w_speed * np.linalg.norm(cand, axis=1) / self.max_speed)
        return score, ok, gap_min

    def plan(self, observation: Observation) -> PlanOutput:
        cfg = self.config
        position = np.asarray(observation.robot.position, dtype=float)
        v0 = np.asarray(observation.robot.velocity, dtype=float)
        target = self.target(observation)
        to = target - position
        dist = float(np.hypot(*to))
        direction = to / dist if dist > 1e-9 else np.array([1.0, 0.0])
        cand = window_samples(v0, direction, self.max_accel * float(observation.dt), self.max_speed, cfg.rings,
                              cfg.headings)
        # never faster than the preferred speed (the other planners' cruise speed)
        speed = np.linalg.norm(cand, axis=1)
        cand = cand * np.minimum(1.0, max(self.preferred_speed, float(np.hypot(*v0))) / np.maximum(speed, 1e-12)
                                 )[:, None]
        score, ok, gap_min = self.scores(observation, cand, target)
        if ok.any():
            best = int(np.argmax(np.where(ok, score, -np.inf)))
            v = cand[best]
            g = float(gap_min[best])
            stats = {"admissible": float(ok.sum()), "score": float(score[best]),
                     "gap_min": g if math.isfinite(g) else math.nan, "braking": 0.0}
        else:
            s = float(np.hypot(*v0))
            v = v0 * max(s - self.max_accel * float(observation.dt), 0.0) / max(s, 1e-12)
            stats = {"admissible": 0.0, "score": math.nan, "gap_min": math.nan, "braking": 1.0}
        return PlanOutput(velocity=np.asarray(v, dtype=float), stats=stats)


__all__ = ["DWAConfig", "DWAPlanner", "admissible", "candidate_gaps", "obstacle_tracks", "window_samples"]
