"""Figures: top-down plots of episodes (PNG) and animations (GIF); the comparison figures of `socnav compare`
(metric bars with intervals, CDF of the minimum clearance, the worst episode of each method). matplotlib, Agg."""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Circle, Ellipse  # noqa: E402

from socnav.episode import Episode, load_episode  # noqa: E402

ROBOT_COLOR = "tab:red"
PED_COLOR = "tab:blue"


def _ellipse(mean: np.ndarray, cov: np.ndarray, n_std: float, **kw) -> Ellipse:
    """The n_std-sigma ellipse of a 2-D Gaussian; mean (2,), cov (2, 2)."""
    vals, vecs = np.linalg.eigh(cov)
    vals = np.maximum(vals, 0.0)
    angle = float(np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1])))
    return Ellipse(tuple(mean), 2 * n_std * np.sqrt(vals[1]), 2 * n_std * np.sqrt(vals[0]), angle=angle, **kw)


def _draw_static(ax: plt.Axes, ep: Episode) -> None:
    if ep.walls.shape[0]:
        ax.add_collection(LineCollection(ep.walls, colors="0.25", linewidths=2.0))
    xmin, xmax, ymin, ymax = ep.bounds
    ax.set_xlim(xmin - 0.5, xmax + 0.5)
    ax.set_ylim(ymin - 0.5, ymax + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.plot(*ep.robot_goal, marker="*", color=ROBOT_COLOR, markersize=14, linestyle="none", label="robot goal")


def _draw_tick(ax: plt.Axes, ep: Episode, k: int, trail: int | None) -> list:
    """Agents at tick k, their trajectories up to k (the last `trail` ticks, all if None), forecasts at k."""
    artists = []
    lo = 0 if trail is None else max(0, k - trail)
    pos = ep.ped_states[:, :, :2]
    for i in range(ep.num_pedestrians):
        seen = np.flatnonzero(ep.ped_active[lo : k + 1, i]) + lo
        if seen.size:
            (line,) = ax.plot(pos[seen, i, 0], pos[seen, i, 1], color=PED_COLOR, alpha=0.35, linewidth=0.8)
            artists.append(line)
        if ep.ped_active[k, i]:
            c = Circle(tuple(pos[k, i]), ep.ped_radius[i], color=PED_COLOR, alpha=0.8)
            ax.add_patch(c)
            artists.append(c)
    (line,) = ax.plot(ep.robot_states[lo : k + 1, 0], ep.robot_states[lo : k + 1, 1], color=ROBOT_COLOR, linewidth=2)
    artists.append(line)
    c = Circle(tuple(ep.robot_states[k, :2]), ep.robot_radius, color=ROBOT_COLOR, alpha=0.9)
    ax.add_patch(c)
    artists.append(c)
    if k < ep.num_ticks and ep.plans.path.shape[1]:
        path = ep.plans.path[k]
        (line,) = ax.plot(path[:, 0], path[:, 1], color=ROBOT_COLOR, linestyle="--", linewidth=1)
        artists.append(line)
    fc = ep.forecasts
    if fc is not None and k < fc.mean.shape[0]:
        for i in np.flatnonzero(ep.ped_active[k]):
            (line,) = ax.plot(fc.mean[k, i, :, 0], fc.mean[k, i, :, 1], color="tab:orange", linewidth=0.8)
            artists.append(line)
            for h in range(fc.mean.shape[2]):
                e = _ellipse(fc.mean[k, i, h], fc.cov[k, i, h], 2.0, fill=False, color="tab:orange", alpha=0.4,
                             linewidth=0.6)
                ax.add_patch(e)
                artists.append(e)
    return artists


def plot_episode(ep: Episode, ax: plt.Axes | None = None, tick: int | None = None) -> plt.Axes:
    """Top-down plot: walls, every pedestrian's trajectory, agents at `tick` (default: the last), the robot's path,
    and the forecasts (2-sigma ellipses) at `tick` if the episode has them."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 7))
    k = ep.num_ticks if tick is None else int(tick)
    _draw_static(ax, ep)
    _draw_tick(ax, ep, k, trail=None)
    ax.set_title(f"{ep.scenario} seed {ep.seed}: {ep.planner} / {ep.crowd} -> {ep.outcome.value} after "
                 f"{ep.duration_s:.1f} s (shown: t = {ep.time[k]:.1f} s)")
    return ax


def save_episode_figure(ep: Episode, path: str | os.PathLike[str], *, tick: int | None = None, fps: int = 10,
                        every: int = 2, trail: int = 30) -> Path:
    """Write a PNG (plot at `tick`) or a GIF (one frame every `every` ticks, trails of `trail` ticks)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".png":
        ax = plot_episode(ep, tick=tick)
        ax.figure.savefig(out, dpi=110, bbox_inches="tight")
        plt.close(ax.figure)
    elif out.suffix.lower() == ".gif":
        fig, ax = plt.subplots(figsize=(8, 5.6))
        _draw_static(ax, ep)
        frames = list(range(0, ep.num_ticks + 1, max(1, every)))
        drawn: list = []

        def update(k: int) -> list:
            for a in drawn:
                a.remove()
            drawn.clear()
            drawn.extend(_draw_tick(ax, ep, k, trail=trail))
            ax.set_title(f"{ep.scenario} seed {ep.seed}: t = {ep.time[k]:.1f} s")
            return drawn

        anim = FuncAnimation(fig, update, frames=frames, blit=False)
        anim.save(out, writer=PillowWriter(fps=fps))
        plt.close(fig)
    else:
        raise ValueError(f"--out: expected a .png or .gif file, got '{out}'")
    return out


# ----------------------------------------------------------------------------------------------------------------
# Comparison figures (socnav.compare)
# ----------------------------------------------------------------------------------------------------------------


def save_metric_bars(group: Any, metrics: Sequence[str], methods: Sequence[str], path: str | os.PathLike[str],
                     level_pct: str = "95%") -> Path:
    """One panel per metric: a bar per method at its mean, error bars at its interval (a compare.GroupStats)."""
    from socnav.metrics import units

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    u = units()
    methods = [m for m in methods if m in group.n]
    cols = min(4, max(1, len(metrics)))
    rows = max(1, math.ceil(len(metrics) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, metric in zip(axes.flat, metrics, strict=False):
        est = [group.means[metric][m] for m in methods]
        x = np.arange(len(methods))
        val = np.array([e.value for e in est], dtype=float)
        err = np.array([[e.value - e.lo for e in est], [e.hi - e.value for e in est]], dtype=float)  # (2, M)
        ax.bar(x, np.nan_to_num(val), yerr=np.nan_to_num(err), capsize=4,
               color=[colors[i % len(colors)] for i in range(len(methods))])
        ax.set_xticks(x, methods, rotation=30, ha="right", fontsize=8)
        if all(e.n == 0 for e in est):
            ax.text(0.5, 0.5, "no finite values", transform=ax.transAxes, ha="center", va="center", color="0.4")
        unit = u.get(metric, {}).get("unit", "")
        ax.set_title(f"{metric} [{unit}]" if unit not in ("", "1") else metric, fontsize=9)
    for ax in axes.flat[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle(f"means with bootstrap {level_pct} intervals (all scenarios)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def save_clearance_cdf(rows: Sequence[Mapping[str, Any]], methods: Sequence[str],
                       path: str | os.PathLike[str]) -> Path:
    """Empirical CDF of min_clearance_m per method (rows carry their method in '_method')."""
    from socnav.stats import empirical_cdf

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    for m in methods:
        x, f = empirical_cdf(np.array([r["min_clearance_m"] for r in rows if r["_method"] == m], dtype=float))
        if x.size:
            ax.step(np.concatenate([[x[0]], x]), np.concatenate([[0.0], f]), where="post", label=f"{m} (n={x.size})")
    ax.axvline(0.0, color="0.4", linewidth=0.8, linestyle=":")
    ax.set_xlabel("minimum robot-pedestrian clearance per episode [m] (< 0: overlap)")
    ax.set_ylabel("share of episodes")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def save_worst_episodes(rows: Sequence[Mapping[str, Any]], methods: Sequence[str], run_dir: str | os.PathLike[str],
                        fig_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Per method, the top-down plot of its worst episode: the lowest minimum clearance among the rows with an
    episode file. Returns method -> figure path (methods without an episode file are left out)."""
    out: dict[str, Path] = {}
    for m in methods:
        cand = [r for r in rows if r["_method"] == m and r.get("episode") and np.isfinite(r["min_clearance_m"])]
        if not cand:
            continue
        worst = min(cand, key=lambda r: r["min_clearance_m"])
        ep = load_episode(Path(run_dir) / str(worst["episode"]))
        ax = plot_episode(ep)
        ax.set_title(f"worst of {m}: {ep.scenario} seed {ep.seed}, min clearance {worst['min_clearance_m']:.2f} m, "
                     f"{ep.outcome.value}", fontsize=9)
        path = Path(fig_dir) / f"worst_{re.sub(r'[^A-Za-z0-9._+-]', '-', m)}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        ax.figure.savefig(path, dpi=90, bbox_inches="tight")
        plt.close(ax.figure)
        out[m] = path
    return out
