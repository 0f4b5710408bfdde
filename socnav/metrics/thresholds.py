"""The named thresholds of the metrics: one frozen dataclass, defaults here, written into every result table."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class MetricThresholds:
    """Every threshold a metric uses. Distances are surface distances (centre distance minus both radii) [m]."""

    collision_distance: float = 0.0
    """Robot and pedestrian collide while their surface distance is below this [m] (0: the discs overlap)."""
    near_miss_distance: float = 0.2
    """A close approach below this surface distance [m] that never becomes a collision is a near miss."""
    ttc_threshold: float = 1.5
    """Time exposed to a time-to-collision below this [s] is counted."""
    intimate_distance: float = 0.45
    """Outer edge of the intimate zone (Hall) [m], surface distance."""
    personal_distance: float = 1.2
    """Outer edge of the personal zone (Hall) [m], surface distance; the personal zone is [intimate, personal)."""
    stall_speed: float = 0.1
    """The robot is stalled in a tick in which it moves less than stall_speed x dt [m/s]."""
    space_compliance_distance: float = 0.5
    """Space compliance counts the ticks at which the robot keeps at least this surface distance to every
    pedestrian [m] (Francis et al. 2023 suggest 0.5 m)."""
    progress_window: float = 10.0
    """Failure to progress looks at the last this many seconds of an unsuccessful episode [s]."""
    progress_distance: float = 0.5
    """... and counts it when the robot came less than this much closer to its goal in that window [m]."""
    nll_cov_floor: float = 1e-4
    """Added to every forecast covariance (times I) before the Gaussian NLL and coverage [m^2]; keeps a
    zero-covariance forecast (robot_free's) finite."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name != "collision_distance" and not value > 0.0:
                raise ValueError(f"MetricThresholds.{f.name} must be > 0, got {value}")
        if not self.intimate_distance < self.personal_distance:
            raise ValueError("MetricThresholds: intimate_distance must be < personal_distance")
        if not self.collision_distance < self.near_miss_distance:
            raise ValueError("MetricThresholds: collision_distance must be < near_miss_distance")

    def to_dict(self) -> dict[str, float]:
        """name -> value, for writing into results."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}


DEFAULT_THRESHOLDS = MetricThresholds()
"""The thresholds used when none are given (and by run_episode to decide the outcome)."""
