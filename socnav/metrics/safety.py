"""Safety measures of a recorded episode (pure functions of an Episode)."""

from __future__ import annotations

import numpy as np

from socnav.episode import ROBOT, Episode


def robot_clearance(ep: Episode) -> np.ndarray:
    """Surface distance from the robot to the nearest present pedestrian per instant (T+1,) [m]; inf when none
    is present. d = ||p_robot - p_i|| - r_robot - r_i, negative when the discs overlap."""
    diff = ep.ped_states[:, :, :2] - ep.robot_states[:, None, :2]  # (T+1, N, 2)
    surface = np.linalg.norm(diff, axis=-1) - ep.robot_radius - ep.ped_radius[None, :]  # (T+1, N)
    return np.where(ep.ped_active, surface, np.inf).min(axis=1, initial=np.inf)


def compute_min_clearance(ep: Episode) -> float:
    """Minimum robot-pedestrian surface distance over the episode [m] (inf if no pedestrian was ever present)."""
    return float(robot_clearance(ep).min(initial=np.inf))


def count_robot_collisions(ep: Episode) -> int:
    """Robot-pedestrian touches: contact records (pymunk begin events) between the robot and a pedestrian."""
    c = ep.contacts
    return int(np.count_nonzero(((c.a == ROBOT) & (c.b >= 0)) | ((c.b == ROBOT) & (c.a >= 0))))
