"""Planner comparison of a run directory: per scenario family and overall, means with bootstrap intervals, outcome
rates with Wilson intervals, paired differences against a baseline; DIR/report.md and figures.

Definitions (written into the report):
- method: the planner, or `planner/predictor` when the run used more than one predictor.
- family: the scenario name up to its first '_' (crossing_low -> crossing, intersection_wes -> intersection;
  a name without '_' is its own family). Scenario names default to the file stem, so this is the file name prefix
  unless a file sets `name`.
- pair key: (scenario, seed, crowd). Paired differences use the keys both methods ran; the crowd is part of the
  key, so runs with several crowds pair within each crowd.
- rates: outcome shares; they partition the episodes: success, collision, timeout, and failure (planner_error,
  or a job that failed without an episode: outcome 'failed').
- means: over the episodes with a finite value (NaN: not defined for that episode, e.g. time_to_goal_s when the
  goal was not reached; inf: e.g. min_ttc_s when never on a collision course), with the count n.
- efficiency metrics (EFFICIENCY_METRICS) are averaged, and differenced, only over the pair keys where every
  compared method succeeded: otherwise a planner that gives up on hard episodes would look efficient.
- paired intervals come twice: resampling pairs (seeds within these scenarios) and resampling whole scenarios
  (`socnav.stats.cluster_bootstrap_ci`: would the difference hold on other scenarios like these?). A difference is
  settled only when both exclude zero.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from socnav.metrics import metric_names, units
from socnav.stats import (
    DEFAULT_RESAMPLES,
    Estimate,
    bootstrap_ci,
    cluster_bootstrap_ci,
    paired_difference,
    wilson_interval,
)
from socnav.store import read_episode_table, write_atomic

EFFICIENCY_METRICS = ("time_to_goal_s", "path_length_m", "path_efficiency", "stalled_time_s")
"""Metrics averaged only over the pair keys where every compared method succeeded."""

KEY_METRICS = ("time_to_goal_s", "path_efficiency", "min_clearance_m", "collisions", "near_misses",
               "personal_time_s", "jerk_mean_mps3", "ped_delay_mean_s", "pred_ade_m", "plan_time_median_ms")
"""Metrics of the per-family tables and the bar figure (the overall table has every numeric metric)."""

RATES = ("success", "collision", "timeout", "failure")
"""Outcome categories of the rate tables; failure = planner_error or failed."""

OVERALL = "overall"


def family_of(scenario: str) -> str:
    """The scenario family: the name up to the first '_'."""
    return scenario.split("_", 1)[0]


def rate_category(outcome: str) -> str:
    """success / collision / timeout / failure of an outcome value."""
    return outcome if outcome in ("success", "collision", "timeout") else "failure"


def numeric_metrics() -> list[str]:
    """Registered metrics with a numeric unit (not 'category'), in registry order."""
    u = units()
    return [m for m in metric_names() if u[m]["unit"] not in ("", "category")]


def method_labels(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The method label of each row (see the module docstring)."""
    several = len({r["predictor"] for r in rows}) > 1
    return [f"{r['planner']}/{r['predictor']}" if several else str(r["planner"]) for r in rows]


def resolve_baseline(methods: Sequence[str], rows: Sequence[Mapping[str, Any]], baseline: str | None) -> str:
    """The baseline method: `baseline` as a method label, or as a planner name with exactly one method; default:
    the first method of the run. ValueError when it names none or several."""
    if baseline is None:
        return methods[0]
    if baseline in methods:
        return baseline
    labels = method_labels(rows)
    matches = sorted({m for m, r in zip(labels, rows, strict=True) if r["planner"] == baseline})
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise ValueError(f"baseline '{baseline}' is not in this run (methods: {', '.join(methods)})")
    raise ValueError(f"baseline '{baseline}' is ambiguous: choose one of {', '.join(matches)}")


@dataclass(frozen=True, eq=False)
class GroupStats:
    """Statistics of one group (a family, or overall). rates[method][category], means[metric][method],
    paired[metric][method] (method - baseline; 'success' and 'collision' are indicator differences) with the
    interval from resampling pairs, paired_by_scenario[metric][method] the same difference with the interval from
    resampling scenarios, n[method] episodes, efficiency_keys: pair keys where every method succeeded."""

    name: str
    n: dict[str, int]
    rates: dict[str, dict[str, Estimate]]
    means: dict[str, dict[str, Estimate]]
    paired: dict[str, dict[str, Estimate]]
    efficiency_keys: int
    paired_by_scenario: dict[str, dict[str, Estimate]] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Comparison:
    """methods in run order, the baseline, the metrics compared, groups (OVERALL first, then the families)."""

    methods: list[str]
    baseline: str
    metrics: list[str]
    groups: dict[str, GroupStats]
    level: float
    resamples: int
    seed: int
    rows: list[dict[str, Any]] = field(repr=False)


def _key(r: Mapping[str, Any]) -> tuple[str, int, str]:
    return (str(r["scenario"]), int(r["seed"]), str(r["crowd"]))


def _finite(v: Any) -> bool:
    return isinstance(v, float | int) and math.isfinite(v)


def _group_stats(name: str, rows: list[dict[str, Any]], methods: list[str], baseline: str, metrics: list[str],
                 level: float, resamples: int, seed: int) -> GroupStats:
    by_method: dict[str, dict[tuple[str, int, str], dict[str, Any]]] = {m: {} for m in methods}
    for r in rows:
        by_method[r["_method"]][_key(r)] = r
    present = [m for m in methods if by_method[m]]
    n = {m: len(by_method[m]) for m in present}
    rates = {m: {c: wilson_interval(sum(rate_category(r["outcome"]) == c for r in by_method[m].values()), n[m], level)
                 for c in RATES} for m in present}
    common = set.intersection(*(set(by_method[m]) for m in present)) if present else set()
    all_success = {k for k in common if all(by_method[m][k]["outcome"] == "success" for m in present)}
    means: dict[str, dict[str, Estimate]] = {}
    paired: dict[str, dict[str, Estimate]] = {}
    by_scenario: dict[str, dict[str, Estimate]] = {}

    def add_pair(metric: str, m: str, keys: list, a: np.ndarray, b: np.ndarray) -> None:
        paired[metric][m] = paired_difference(a, b, level, resamples, seed)
        by_scenario[metric][m] = cluster_bootstrap_ci(a - b, np.array([k[0] for k in keys]), level, resamples, seed)

    for metric in metrics:
        keys_of = (lambda m: sorted(all_success)) if metric in EFFICIENCY_METRICS else (lambda m: sorted(by_method[m]))
        means[metric] = {}
        for m in present:
            vals = [by_method[m][k][metric] for k in keys_of(m)]
            means[metric][m] = bootstrap_ci(np.array([v for v in vals if _finite(v)]), level, resamples, seed)
        paired[metric], by_scenario[metric] = {}, {}
        if baseline not in present:
            continue
        for m in present:
            if m == baseline:
                continue
            keys = sorted(all_success) if metric in EFFICIENCY_METRICS else sorted(set(by_method[m]) &
                                                                                  set(by_method[baseline]))
            keys = [k for k in keys if _finite(by_method[m][k][metric]) and _finite(by_method[baseline][k][metric])]
            add_pair(metric, m, keys, np.array([by_method[m][k][metric] for k in keys], dtype=float),
                     np.array([by_method[baseline][k][metric] for k in keys], dtype=float))
    for category in ("success", "collision"):
        paired[category], by_scenario[category] = {}, {}
        if baseline not in present:
            continue
        for m in present:
            if m == baseline:
                continue
            keys = sorted(set(by_method[m]) & set(by_method[baseline]))
            a = np.array([rate_category(by_method[m][k]["outcome"]) == category for k in keys], dtype=float)
            b = np.array([rate_category(by_method[baseline][k]["outcome"]) == category for k in keys], dtype=float)
            add_pair(category, m, keys, a, b)
    return GroupStats(name, n, rates, means, paired, len(all_success), by_scenario)


def compare_rows(rows: Sequence[Mapping[str, Any]], baseline: str | None = None, metrics: Sequence[str] | None = None,
                 level: float = 0.95, resamples: int = DEFAULT_RESAMPLES, seed: int = 0) -> Comparison:
    """Statistics of episode rows (as read by socnav.store.read_episode_table), per family and overall."""
    if not rows:
        raise ValueError("no episodes to compare")
    labels = method_labels(rows)
    data = [dict(r, _method=m) for r, m in zip(rows, labels, strict=True)]
    methods = list(dict.fromkeys(labels))
    base = resolve_baseline(methods, rows, baseline)
    chosen = [m for m in (metrics if metrics is not None else numeric_metrics()) if m in rows[0]]
    families = list(dict.fromkeys(family_of(str(r["scenario"])) for r in data))
    groups = {OVERALL: _group_stats(OVERALL, data, methods, base, chosen, level, resamples, seed)}
    if len(families) > 1:
        for fam in families:
            part = [r for r in data if family_of(str(r["scenario"])) == fam]
            groups[fam] = _group_stats(fam, part, methods, base, chosen, level, resamples, seed)
    return Comparison(methods, base, chosen, groups, level, resamples, seed, data)


def select_crowds(rows: Sequence[Mapping[str, Any]], crowds: Sequence[str] | None) -> list[Mapping[str, Any]]:
    """The rows whose crowd is one of `crowds` (None: all rows). ValueError naming the run's crowds when one of
    `crowds` is not among them."""
    if crowds is None:
        return list(rows)
    present = list(dict.fromkeys(str(r["crowd"]) for r in rows))
    missing = [c for c in crowds if c not in present]
    if missing:
        raise ValueError(f"crowd '{missing[0]}' is not in this run (crowds: {', '.join(present) or 'none'})")
    return [r for r in rows if str(r["crowd"]) in crowds]


def load_comparison(run_dir: str | os.PathLike[str], baseline: str | None = None, level: float = 0.95,
                    resamples: int = DEFAULT_RESAMPLES, seed: int = 0,
                    crowds: Sequence[str] | None = None) -> Comparison:
    """The comparison of DIR/episodes.csv, restricted to the episodes of `crowds` when given (select_crowds)."""
    table = Path(run_dir) / "episodes.csv"
    if not table.is_file():
        raise FileNotFoundError(f"{table}: no episode table (run `socnav run ... --out {run_dir}` first)")
    rows = select_crowds(read_episode_table(table), crowds)
    return compare_rows(rows, baseline, level=level, resamples=resamples, seed=seed)


# ----------------------------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------------------------


def _table(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return lines


def _with_n(e: Estimate, show_n: bool) -> str:
    text = e.format()
    return f"{text} (n={e.n})" if show_n and e.n else text


def _group_section(c: Comparison, g: GroupStats, metrics: Sequence[str], level_pct: str) -> list[str]:
    u = units()
    methods = [m for m in c.methods if m in g.n]
    out = [f"Episodes per method: {', '.join(f'{m} {g.n[m]}' for m in methods)}; pair keys where every method "
           f"succeeded (efficiency metrics): {g.efficiency_keys}.", ""]
    out += [f"**Outcome rates** (Wilson {level_pct} interval)", ""]
    out += _table(["method", "n", *RATES], [[m, str(g.n[m]), *(g.rates[m][cat].format() for cat in RATES)]
                                            for m in methods])
    out += ["", f"**Means** (bootstrap {level_pct} interval; n = episodes with a finite value; "
            "efficiency metrics marked * over the all-succeeded pair keys)", ""]
    body = []
    for metric in metrics:
        star = "*" if metric in EFFICIENCY_METRICS else ""
        vals = g.means[metric]
        ns = {vals[m].n for m in methods}
        body.append([f"{metric}{star}", u.get(metric, {}).get("unit", ""),
                     *(_with_n(vals[m], len(ns) > 1 or vals[m].n != g.n[m]) for m in methods)])
    out += _table(["metric", "unit", *methods], body)
    others = [m for m in methods if m != c.baseline]
    if others and c.baseline in g.n:
        n_scen = len({str(r["scenario"]) for r in c.rows if (group_of(r) == g.name or g.name == OVERALL)})
        out += ["", f"**Paired differences** (method - {c.baseline} on the same scenario, seed and crowd; mean with "
                f"bootstrap {level_pct} intervals from resampling pairs, n = pairs, and from resampling the "
                f"{n_scen} scenario(s), 'scen.')", ""]
        body = []
        for metric in ["success", "collision", *metrics]:
            unit = "1" if metric in ("success", "collision") else u.get(metric, {}).get("unit", "")
            star = "*" if metric in EFFICIENCY_METRICS else ""
            cells = []
            for m in others:
                cells.append(_with_n(g.paired[metric][m], True))
                e = g.paired_by_scenario.get(metric, {}).get(m)
                cells.append("-" if e is None or e.n == 0 else f"[{e.lo:.3g}, {e.hi:.3g}]")
            body.append([f"{metric}{star}", unit, *cells])
        header = [h for m in others for h in (f"{m} - {c.baseline}", "scen.")]
        out += _table(["metric", "unit", *header], body)
    return out


def group_of(row: Mapping[str, Any]) -> str:
    """The family group of an episode row (see the module docstring)."""
    return family_of(str(row["scenario"]))


def per_scenario_section(c: Comparison) -> list[str]:
    """One row per scenario: episodes, success and collision rates and timeouts per method."""
    scenarios = sorted({str(r["scenario"]) for r in c.rows})
    body = []
    for scen in scenarios:
        cells = []
        for m in c.methods:
            rows = [r for r in c.rows if r["_method"] == m and str(r["scenario"]) == scen]
            if not rows:
                cells.append("-")
                continue
            cats = [rate_category(str(r["outcome"])) for r in rows]
            cells.append(f"{cats.count('success')}/{len(rows)} ok, {cats.count('collision')} coll., "
                         f"{cats.count('timeout')} t/o, {cats.count('failure')} fail")
        body.append([scen, *cells])
    return ["## Per scenario", "", "Episodes that succeeded / ran, collision episodes, timeouts and failures.", "",
            *_table(["scenario", *c.methods], body), ""]


def write_report(c: Comparison, run_dir: str | os.PathLike[str], figures: bool = True,
                 command: str = "", out_dir: str | os.PathLike[str] | None = None) -> list[Path]:
    """OUT/report.md and, with `figures`, OUT/figures/{metrics.png, clearance_cdf.png, worst_METHOD.png}, where
    OUT is `out_dir` (default: the run directory DIR, whose episode files the worst-episode figures read).
    Returns the paths written."""
    run_dir = Path(run_dir)
    out = run_dir if out_dir is None else Path(out_dir)
    level_pct = f"{100 * c.level:g}%"
    written: list[Path] = []
    fig_lines: list[str] = []
    if figures:
        from socnav.report import save_clearance_cdf, save_metric_bars, save_worst_episodes

        fig_dir = out / "figures"
        overall = c.groups[OVERALL]
        bars = save_metric_bars(overall, [m for m in KEY_METRICS if m in c.metrics], c.methods,
                                fig_dir / "metrics.png", level_pct)
        cdf = save_clearance_cdf(c.rows, c.methods, fig_dir / "clearance_cdf.png")
        worst = save_worst_episodes(c.rows, c.methods, run_dir, fig_dir)
        written += [bars, cdf, *worst.values()]
        fig_lines = ["## Figures", "", f"![metric means with {level_pct} intervals](figures/{bars.name})", "",
                     f"![CDF of the minimum clearance](figures/{cdf.name})", ""]
        for m, path in worst.items():
            fig_lines += [f"Worst episode of {m} (lowest minimum clearance): ![worst {m}](figures/{path.name})", ""]
    scen = sorted({str(r["scenario"]) for r in c.rows})
    seeds = sorted({int(r["seed"]) for r in c.rows})
    crowds = sorted({str(r["crowd"]) for r in c.rows})
    lines = [f"# Planner comparison: {run_dir.name}", ""]
    if command:
        lines += [f"Made by `{command}`.", ""]
    lines += [f"{len(c.rows)} episodes; methods: {', '.join(c.methods)} (baseline {c.baseline}); scenarios: "
              f"{', '.join(scen)}; seeds: {seeds[0]}..{seeds[-1]} ({len(seeds)}); crowd: {', '.join(crowds)}.", "",
              "Definitions: family = scenario name up to its first '_'; rates partition the episodes (failure = "
              "planner_error or a job that failed without an episode); means over episodes with a finite value; "
              f"bootstrap: percentile, {c.resamples} resamples, seed {c.seed}; efficiency metrics (*: "
              f"{', '.join(EFFICIENCY_METRICS)}) only over the (scenario, seed, crowd) keys where every method "
              "succeeded.", ""]
    lines += [f"## {OVERALL.capitalize()}", "", *_group_section(c, c.groups[OVERALL], c.metrics, level_pct), ""]
    for name, g in c.groups.items():
        if name != OVERALL:
            lines += [f"## Family: {name}", "",
                      *_group_section(c, g, [m for m in KEY_METRICS if m in c.metrics], level_pct), ""]
    lines += per_scenario_section(c)
    lines += fig_lines
    out.mkdir(parents=True, exist_ok=True)
    report = write_atomic(out / "report.md", "\n".join(lines).rstrip() + "\n")
    return [report, *written]
