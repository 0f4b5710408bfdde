"""Planner compute time (measured by the harness around every plan() call) and solver health (PlanLog)."""

from __future__ import annotations

from collections import Counter

import numpy as np

from socnav.episode import Episode

OK_STATUSES: frozenset[str] = frozenset({"ok", "optimal"})
"""PlanOutput statuses that mean a normal tick (anything else counts as not ok)."""

FALLBACK_STATUS = "fallback"
"""The status of a planner's counted safe fallback."""


def _stat(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else float("nan")


def compute_plan_time_median(ep: Episode) -> float:
    """Median wall-clock time of plan() over the ticks [ms]."""
    return 1e3 * _stat(ep.plans.time_s, 50.0)


def compute_plan_time_p95(ep: Episode) -> float:
    """95th percentile of the plan() time [ms]."""
    return 1e3 * _stat(ep.plans.time_s, 95.0)


def compute_plan_time_max(ep: Episode) -> float:
    """Maximum plan() time [ms]."""
    return 1e3 * _stat(ep.plans.time_s, 100.0)


def compute_overrun_share(ep: Episode) -> float:
    """Share of ticks whose plan() took longer than the control period: #{k : time_k > dt} / T [1]."""
    t = ep.plans.time_s
    return float(np.mean(t > ep.dt)) if t.size else float("nan")


def count_statuses(ep: Episode) -> dict[str, int]:
    """Ticks per PlanOutput status, e.g. {"optimal": 118, "fallback": 2} (sorted by status)."""
    return dict(sorted(Counter(str(s) for s in ep.plans.status).items()))


def format_status_counts(counts: dict[str, int]) -> str:
    """'fallback:2 optimal:118' (the episodes.csv form of count_statuses)."""
    return " ".join(f"{k}:{v}" for k, v in counts.items())


def count_not_ok(ep: Episode) -> int:
    """Ticks whose status is not in OK_STATUSES (solver trouble or a fallback) [count]."""
    return int(sum(1 for s in ep.plans.status if str(s) not in OK_STATUSES))


def count_fallbacks(ep: Episode) -> int:
    """Ticks that ended in the planner's safe fallback: status 'fallback' or stats['fallback'] == 1 [count]."""
    flagged = np.array([str(s) == FALLBACK_STATUS for s in ep.plans.status], dtype=bool)
    stat = ep.plans.stats.get("fallback")
    if stat is not None:
        flagged |= np.nan_to_num(np.asarray(stat, dtype=float)) == 1.0
    return int(np.count_nonzero(flagged))


def compute_max_slack(ep: Episode) -> float:
    """Largest collision-constraint slack the planner reported, max_k stats['max_slack'] [m] (NaN when the planner
    reports none)."""
    stat = ep.plans.stats.get("max_slack")
    if stat is None:
        return float("nan")
    x = np.asarray(stat, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else float("nan")
