"""Cost features of the pedestrian game: value, gradient and a PSD Gauss-Newton Hessian.

- :mod:`mairl.features.base`: the layout (:class:`FeatureParams`, :class:`FeatureTerms`, :class:`Feature`) and the
  registry (:data:`FEATURES`, :func:`register_feature`, :func:`get_feature`).
- :mod:`mairl.features.standard`: the paper's four features (goal, speed, effort, proximity).

A new feature is a module in this package that builds a :class:`Feature` and registers it; import it here so that
every game sees it. See the base module's docstring for shapes.
"""

from mairl.features import goal_direction  # noqa: F401  (registers the goal_direction feature)
from mairl.features.base import (
    DISTANCE_EPS,
    FEATURES,
    Feature,
    FeatureParams,
    FeatureTerms,
    add_state_hessian,
    get_feature,
    register_feature,
)
from mairl.features.standard import (
    DEFAULT_FEATURES,
    _proximity_kernel,
    effort_feature,
    goal_feature,
    proximity_feature,
    speed_feature,
)
from mairl.features.ttc import CROWD_FEATURES, ttc_feature  # noqa: E402 (the time-to-collision term, issue 14)

__all__ = [
    "DEFAULT_FEATURES", "DISTANCE_EPS", "FEATURES", "Feature", "FeatureParams", "FeatureTerms", "_proximity_kernel",
    "add_state_hessian", "effort_feature", "get_feature", "goal_feature", "proximity_feature", "register_feature",
    "speed_feature", "CROWD_FEATURES", "ttc_feature",
]
