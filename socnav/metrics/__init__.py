"""Metrics: pure functions of a recorded Episode."""

from socnav.metrics.safety import compute_min_clearance, count_robot_collisions, robot_clearance

__all__ = ["compute_min_clearance", "count_robot_collisions", "robot_clearance"]
