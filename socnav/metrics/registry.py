"""The one metric registry: every metric with its name, unit and description; duplicate names are rejected.

A metric is `compute(inputs) -> float | int | str`, a pure function of the recorded Episode in `inputs.episode`
(plus the named thresholds, and for the effect on pedestrians the counterfactual episode without the robot);
`inputs.memo(fn, *args)` shares an intermediate result between the metrics of one compute_metrics call. The
functions themselves live in the module named for what they measure; this module only enters them.
Names carry their unit as a suffix where they have one (`_s`, `_m`, `_ms`, ...), matching the [expected] bands of
the scenario files; `units()` gives the unit and description of every column (episodes.units.json).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from socnav.episode import Episode
from socnav.metrics import compute as comp
from socnav.metrics import efficiency as eff
from socnav.metrics import outcome as out
from socnav.metrics import pedestrians as peds
from socnav.metrics import prediction as pred
from socnav.metrics import proxemics as prox
from socnav.metrics import safety as saf
from socnav.metrics import smoothness as smooth
from socnav.metrics.thresholds import DEFAULT_THRESHOLDS, MetricThresholds
from socnav.registry import load_plugin

Value = float | int | str


@dataclass(frozen=True, eq=False)
class MetricInputs:
    """What a metric sees: the episode, the thresholds, the counterfactual episode (or None)."""

    episode: Episode
    thresholds: MetricThresholds = DEFAULT_THRESHOLDS
    counterfactual: Episode | None = None
    _memo: dict[Any, Any] = field(default_factory=dict, repr=False)

    def memo(self, fn: Callable[..., Any], *args: Any) -> Any:
        """fn(*args), computed once per MetricInputs."""
        key = (fn, *args)
        if key not in self._memo:
            self._memo[key] = fn(*args)
        return self._memo[key]


Compute = Callable[[MetricInputs], Value]


@dataclass(frozen=True)
class MetricSpec:
    """One registered metric: name (a column of episodes.csv), unit ("1" dimensionless, "count", "category"),
    description, compute, and whether it needs the counterfactual episode (NaN without one)."""

    name: str
    unit: str
    description: str
    compute: Compute
    needs_counterfactual: bool = False


_REGISTRY: dict[str, MetricSpec] = {}


def register_metric(spec: MetricSpec) -> None:
    """Enter a metric (a duplicate name is an error)."""
    if spec.name in _REGISTRY:
        raise ValueError(f"metric '{spec.name}' is already registered")
    _REGISTRY[spec.name] = spec


def load_metric_plugin(spec: str) -> list[str]:
    """Register the metric(s) of a plug-in ``package.module:NAME`` (socnav.registry): NAME is a MetricSpec or a
    list/tuple of them. Returns their names. Loading the same plug-in again is harmless (the same spec objects);
    a name that clashes with another metric is a ValueError naming the plug-in."""
    obj = load_plugin("metric", spec, callable_only=False)
    specs = list(obj) if isinstance(obj, list | tuple) else [obj]
    if not specs or not all(isinstance(s, MetricSpec) for s in specs):
        raise ValueError(f"plug-in metric '{spec}': expected a socnav.metrics.MetricSpec (or a list of them), got "
                         f"{type(obj).__name__}")
    for s in specs:
        if _REGISTRY.get(s.name) is s:
            continue
        if s.name in _REGISTRY:
            raise ValueError(f"plug-in metric '{spec}': metric '{s.name}' is already registered")
        register_metric(s)
    return [s.name for s in specs]


def metric_names() -> list[str]:
    """Registered metric names, in registration order (the column order of episodes.csv)."""
    return list(_REGISTRY)


def get_metric(name: str) -> MetricSpec:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown metric '{name}' (registered: {', '.join(_REGISTRY)})") from None


def units() -> dict[str, dict[str, str]]:
    """name -> {"unit", "description"} of every registered metric."""
    return {s.name: {"unit": s.unit, "description": s.description} for s in _REGISTRY.values()}


def compute_metrics(ep: Episode, thresholds: MetricThresholds = DEFAULT_THRESHOLDS,
                    counterfactual: Episode | None = None, names: list[str] | None = None) -> dict[str, Value]:
    """name -> value of the registered metrics (all, or `names`) for one episode. Metrics that need the
    counterfactual are NaN when it is None."""
    inputs = MetricInputs(ep, thresholds, counterfactual)
    result: dict[str, Value] = {}
    for name in names if names is not None else metric_names():
        spec = get_metric(name)
        if spec.needs_counterfactual and counterfactual is None:
            result[name] = float("nan")
        else:
            result[name] = spec.compute(inputs)
    return result


# ----------------------------------------------------------------------------------------------------------------
# The built-in metrics
# ----------------------------------------------------------------------------------------------------------------


def _ade_fde(c: MetricInputs, horizon: float | None) -> tuple[float, float]:
    return c.memo(pred.compute_ade_fde, c.episode, horizon)


def _effects(c: MetricInputs) -> peds.PedestrianEffects:
    assert c.counterfactual is not None
    return c.memo(peds.compute_pedestrian_effects, c.episode, c.counterfactual)


def _scores(c: MetricInputs) -> tuple[Any, Any]:
    return c.memo(pred.score_forecasts, c.episode, c.thresholds.nll_cov_floor)


def _events(c: MetricInputs) -> saf.CollisionEvents:
    return c.memo(saf.find_collision_events, c.episode, c.thresholds.collision_distance)


def _m(name: str, unit: str, description: str, compute: Compute, needs_counterfactual: bool = False) -> None:
    register_metric(MetricSpec(name, unit, description, compute, needs_counterfactual))


_m("outcome", "category", "success / collision / timeout / planner_error (socnav.metrics.outcome)",
   lambda c: out.classify_outcome(c.episode, c.thresholds.collision_distance).value)
# efficiency
_m("time_to_goal_s", "s", "time until within the goal tolerance (NaN if not reached)",
   lambda c: eff.compute_time_to_goal(c.episode))
_m("path_length_m", "m", "length of the robot's path", lambda c: eff.compute_path_length(c.episode))
_m("path_efficiency", "1", "straight-line distance / path length (NaN if the goal was not reached)",
   lambda c: eff.compute_path_efficiency(c.episode))
_m("stalled_time_s", "s", "time moving slower than stall_speed",
   lambda c: eff.compute_stalled_time(c.episode, c.thresholds.stall_speed))
_m("spl", "1", "success weighted by path length: S l / max(p, l), l the straight start-goal distance",
   lambda c: eff.compute_spl(c.episode))
_m("failure_to_progress", "count", "1 when the robot did not reach its goal and came less than progress_distance "
   "closer to it over the last progress_window (stuck), else 0",
   lambda c: eff.failed_to_progress(c.episode, c.thresholds.progress_window, c.thresholds.progress_distance))
# safety
_m("collisions", "count", "robot-pedestrian collision events (rising edges of contacts or swept overlap)",
   lambda c: _events(c).count)
_m("wall_collisions", "count", "robot-wall touches (physics contact records)",
   lambda c: saf.count_wall_collisions(c.episode))
_m("collisions_at_fault", "count", "collision events in which the robot moved into the pedestrian faster",
   lambda c: int(_events(c).robot_at_fault.sum()))
_m("min_clearance_m", "m", "minimum robot-pedestrian surface distance (swept between ticks)",
   lambda c: saf.compute_min_clearance(c.episode))
_m("mean_clearance_m", "m", "mean surface distance to the nearest pedestrian",
   lambda c: saf.compute_mean_clearance(c.episode))
_m("near_misses", "count", "close approaches below near_miss_distance without a collision",
   lambda c: saf.count_near_misses(c.episode, c.thresholds.near_miss_distance, c.thresholds.collision_distance))
_m("min_ttc_s", "s", "minimum constant-velocity time to collision (inf: never on a collision course)",
   lambda c: saf.compute_min_ttc(c.episode))
_m("ttc_exposure_s", "s", "time with a time to collision below ttc_threshold",
   lambda c: saf.compute_ttc_exposure(c.episode, c.thresholds.ttc_threshold))
# proxemics
_m("intimate_time_s", "s", "time within intimate_distance (surface) of some pedestrian",
   lambda c: prox.compute_intimate_time(c.episode, c.thresholds.intimate_distance))
_m("personal_time_s", "s", "time in [intimate_distance, personal_distance) of the nearest pedestrian",
   lambda c: prox.compute_personal_time(c.episode, c.thresholds.intimate_distance, c.thresholds.personal_distance))
_m("space_compliance", "1", "share of ticks with every pedestrian at least space_compliance_distance away "
   "(surface distance)", lambda c: prox.compute_space_compliance(c.episode, c.thresholds.space_compliance_distance))
_m("intimate_intrusions", "count", "entries into a pedestrian's intimate zone",
   lambda c: prox.count_intrusions(c.episode, c.thresholds.intimate_distance))
_m("personal_intrusions", "count", "entries into a pedestrian's personal zone (or closer)",
   lambda c: prox.count_intrusions(c.episode, c.thresholds.personal_distance))
# smoothness
_m("speed_mean_mps", "m/s", "mean robot speed", lambda c: smooth.compute_mean_speed(c.episode))
_m("speed_max_mps", "m/s", "maximum robot speed", lambda c: smooth.compute_max_speed(c.episode))
_m("accel_mean_mps2", "m/s^2", "mean robot acceleration magnitude",
   lambda c: smooth.compute_mean_acceleration(c.episode))
_m("accel_p95_mps2", "m/s^2", "95th percentile robot acceleration",
   lambda c: smooth.compute_p95_acceleration(c.episode))
_m("accel_max_mps2", "m/s^2", "maximum robot acceleration", lambda c: smooth.compute_max_acceleration(c.episode))
_m("jerk_mean_mps3", "m/s^3", "mean robot jerk magnitude", lambda c: smooth.compute_mean_jerk(c.episode))
_m("jerk_max_mps3", "m/s^3", "maximum robot jerk", lambda c: smooth.compute_max_jerk(c.episode))
_m("jerk_p95_mps3", "m/s^3", "95th percentile robot jerk", lambda c: smooth.compute_p95_jerk(c.episode))
# effect on pedestrians (counterfactual)
for _field, _unit, _what in (("path_increase", "m", "path length increase"), ("delay", "s", "arrival delay"),
                             ("deviation", "m", "mean deviation from the no-robot trajectory")):
    for _agg, _fn in (("mean", peds.nan_mean), ("max", peds.nan_max)):
        _m(f"ped_{_field}_{_agg}_{_unit}", _unit, f"{_what} of the pedestrians, {_agg} over pedestrians",
           lambda c, f=_field, g=_fn: g(getattr(_effects(c), f)), needs_counterfactual=True)
# closed-loop prediction
_m("pred_ade_m", "m", "ADE of the planner's forecasts over their full horizon",
   lambda c: _ade_fde(c, None)[0])
_m("pred_fde_m", "m", "FDE of the planner's forecasts at their full horizon", lambda c: _ade_fde(c, None)[1])
for _h in pred.PREDICTION_HORIZONS_S:
    _m(f"pred_ade_{_h:g}s_m", "m", f"ADE of the planner's forecasts up to {_h:g} s",
       lambda c, h=_h: _ade_fde(c, h)[0])
    _m(f"pred_fde_{_h:g}s_m", "m", f"FDE of the planner's forecasts at {_h:g} s",
       lambda c, h=_h: _ade_fde(c, h)[1])
_m("pred_nll", "nats", "mean Gaussian NLL of the truth under the forecasts",
   lambda c: pred.nll_of(_scores(c)[1]))
for _p in pred.COVERAGE_LEVELS:
    _m(f"pred_coverage_{round(100 * _p)}", "1", f"share of the truth inside the {_p:g} ellipse",
       lambda c, p=_p: pred.coverage_of(_scores(c)[0], p))
# planner compute time and solver health
_m("plan_time_median_ms", "ms", "median plan() time", lambda c: comp.compute_plan_time_median(c.episode))
_m("plan_time_p95_ms", "ms", "95th percentile plan() time", lambda c: comp.compute_plan_time_p95(c.episode))
_m("plan_time_max_ms", "ms", "maximum plan() time", lambda c: comp.compute_plan_time_max(c.episode))
_m("plan_overrun_share", "1", "share of ticks whose plan() took longer than dt",
   lambda c: comp.compute_overrun_share(c.episode))
_m("plan_not_ok_ticks", "count", "ticks with a status other than ok/optimal", lambda c: comp.count_not_ok(c.episode))
_m("plan_fallback_ticks", "count", "ticks that used the planner's safe fallback",
   lambda c: comp.count_fallbacks(c.episode))
_m("plan_max_slack_m", "m", "largest collision-constraint slack reported (NaN if none)",
   lambda c: comp.compute_max_slack(c.episode))
_m("plan_status_counts", "category", "ticks per planner status, 'status:count ...'",
   lambda c: comp.format_status_counts(comp.count_statuses(c.episode)))
