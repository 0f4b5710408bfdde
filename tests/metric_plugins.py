"""Plug-in metrics for the registry tests, loaded by module path (`metric_plugins:lateral`). Not a test module."""

from __future__ import annotations

import numpy as np

from socnav.metrics import MetricSpec


def _max_lateral_offset(inputs) -> float:
    """Largest distance of the robot from the straight line between its start and its goal [m]."""
    ep = inputs.episode
    start, goal = ep.robot_states[0, :2], ep.robot_goal
    d = (goal - start) / np.linalg.norm(goal - start)
    rel = ep.robot_states[:, :2] - start
    return float(np.max(np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0])))


lateral = MetricSpec("lateral_offset_max_m", "m", "largest distance from the start-goal line", _max_lateral_offset)
both = [lateral, MetricSpec("ticks_plugin", "count", "recorded ticks", lambda c: int(c.episode.num_ticks))]
not_a_metric = 42
