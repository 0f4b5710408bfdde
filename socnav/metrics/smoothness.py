"""Smoothness of the robot's motion: speed, acceleration and jerk magnitudes from the recorded velocities.

a_k = (v_k+1 - v_k) / dt, k = 0..T-1 [m/s^2]; j_k = (a_k+1 - a_k) / dt, k = 0..T-2 [m/s^3]; v the recorded
robot velocity (after physics). Percentiles by linear interpolation (numpy's default).
"""

from __future__ import annotations

import numpy as np

from socnav.episode import Episode


def robot_speed(ep: Episode) -> np.ndarray:
    """|v_k| (T+1,) [m/s], the recorded robot speed at every instant."""
    return np.linalg.norm(ep.robot_states[:, 2:], axis=1)


def robot_acceleration(ep: Episode) -> np.ndarray:
    """|a_k| (T,) [m/s^2]."""
    return np.linalg.norm(np.diff(ep.robot_states[:, 2:], axis=0), axis=1) / ep.dt


def robot_jerk(ep: Episode) -> np.ndarray:
    """|j_k| (T-1,) [m/s^3]."""
    acc = np.diff(ep.robot_states[:, 2:], axis=0) / ep.dt  # (T, 2)
    return np.linalg.norm(np.diff(acc, axis=0), axis=1) / ep.dt


def _mean(x: np.ndarray) -> float:
    return float(x.mean()) if x.size else float("nan")


def _p95(x: np.ndarray) -> float:
    return float(np.percentile(x, 95.0)) if x.size else float("nan")


def _max(x: np.ndarray) -> float:
    return float(x.max()) if x.size else float("nan")


def compute_mean_speed(ep: Episode) -> float:
    """mean_k |v_k| over the instants [m/s]."""
    return _mean(robot_speed(ep))


def compute_max_speed(ep: Episode) -> float:
    """max_k |v_k| [m/s]."""
    return _max(robot_speed(ep))


def compute_max_acceleration(ep: Episode) -> float:
    """max_k |a_k| [m/s^2]."""
    return _max(robot_acceleration(ep))


def compute_max_jerk(ep: Episode) -> float:
    """max_k |j_k| [m/s^3]."""
    return _max(robot_jerk(ep))


def compute_mean_acceleration(ep: Episode) -> float:
    """mean_k |a_k| [m/s^2]."""
    return _mean(robot_acceleration(ep))


def compute_p95_acceleration(ep: Episode) -> float:
    """95th percentile of |a_k| [m/s^2]."""
    return _p95(robot_acceleration(ep))


def compute_mean_jerk(ep: Episode) -> float:
    """mean_k |j_k| [m/s^3]."""
    return _mean(robot_jerk(ep))


def compute_p95_jerk(ep: Episode) -> float:
    """95th percentile of |j_k| [m/s^3]."""
    return _p95(robot_jerk(ep))
