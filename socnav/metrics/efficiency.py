"""How efficiently the robot reached its goal: time to goal, path length, path efficiency, SPL, stalled time and
failure to progress."""

from __future__ import annotations

import numpy as np

from socnav.episode import Episode
from socnav.metrics.outcome import reached_goal


def _steps(ep: Episode) -> np.ndarray:
    """Robot displacement per tick |p_k+1 - p_k| (T,) [m]."""
    return np.linalg.norm(np.diff(ep.robot_states[:, :2], axis=0), axis=1)


def compute_time_to_goal(ep: Episode) -> float:
    """t_T - t_0 [s] when the robot ended within its goal tolerance, else NaN."""
    return float(ep.time[-1] - ep.time[0]) if reached_goal(ep) else float("nan")


def compute_path_length(ep: Episode) -> float:
    """Length of the driven path L = sum_k |p_k+1 - p_k| [m]."""
    return float(_steps(ep).sum())


def compute_path_efficiency(ep: Episode) -> float:
    """Straight-line distance over driven distance |p_T - p_0| / L [1] (1 for a straight path), defined only when
    the goal was reached (NaN otherwise, and when L = 0)."""
    length = compute_path_length(ep)
    if not reached_goal(ep) or length <= 0.0:
        return float("nan")
    return float(np.linalg.norm(ep.robot_states[-1, :2] - ep.robot_states[0, :2]) / length)


def compute_stalled_time(ep: Episode, stall_speed: float = 0.1) -> float:
    """Time the robot stood (nearly) still: dt x #{k : |p_k+1 - p_k| < stall_speed dt} [s]."""
    return float(ep.dt * np.count_nonzero(_steps(ep) < stall_speed * ep.dt))


def compute_spl(ep: Episode) -> float:
    """Success weighted by path length (Anderson et al. 2018; Francis et al. 2023): S l / max(p, l) [1], with S = 1
    when the goal was reached (else 0), l the straight-line distance from the start to the goal and p the driven
    path length. Walls between start and goal make the shortest path longer than l, so SPL is then an upper bound
    of the geodesic SPL."""
    if not reached_goal(ep):
        return 0.0
    shortest = float(np.linalg.norm(ep.robot_goal - ep.robot_states[0, :2]))
    longest = max(compute_path_length(ep), shortest)
    return 1.0 if longest <= 0.0 else shortest / longest


def failed_to_progress(ep: Episode, window: float = 10.0, distance: float = 0.5) -> int:
    """1 when the robot did not reach its goal and came less than `distance` [m] closer to it over the last
    `window` [s] of the episode (the whole episode if shorter): it was stuck, not merely slow; else 0."""
    if reached_goal(ep):
        return 0
    to_goal = np.linalg.norm(ep.robot_states[:, :2] - ep.robot_goal, axis=1)  # (T+1,)
    first = int(np.searchsorted(ep.time, ep.time[-1] - window - 1e-9))
    return int(to_goal[first] - to_goal[-1] < distance)
