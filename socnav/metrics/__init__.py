"""Metrics: pure functions of a recorded Episode, one module per concept, entered in one registry with units.

Modules: outcome, efficiency, safety, proxemics, smoothness, pedestrians (needs the counterfactual episode),
prediction, compute; thresholds (the named MetricThresholds); registry (names, units, compute_metrics).
"""

from socnav.metrics.outcome import classify_outcome, reached_goal
from socnav.metrics.pedestrians import PedestrianEffects, compute_pedestrian_effects
from socnav.metrics.registry import (
    MetricInputs,
    MetricSpec,
    compute_metrics,
    get_metric,
    load_metric_plugin,
    metric_names,
    register_metric,
    units,
)
from socnav.metrics.safety import (
    CollisionEvents,
    compute_min_clearance,
    count_robot_collisions,
    find_collision_events,
    robot_clearance,
    time_to_collision,
)
from socnav.metrics.thresholds import DEFAULT_THRESHOLDS, MetricThresholds

__all__ = [
    "DEFAULT_THRESHOLDS",
    "CollisionEvents",
    "MetricInputs",
    "MetricSpec",
    "MetricThresholds",
    "PedestrianEffects",
    "classify_outcome",
    "compute_metrics",
    "compute_min_clearance",
    "compute_pedestrian_effects",
    "count_robot_collisions",
    "find_collision_events",
    "get_metric",
    "load_metric_plugin",
    "metric_names",
    "reached_goal",
    "register_metric",
    "robot_clearance",
    "time_to_collision",
    "units",
]
