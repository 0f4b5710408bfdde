"""Figures of episodes: top-down plots (PNG) and animations (GIF), matplotlib with the Agg backend."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Circle, Ellipse  # noqa: E402

from socnav.episode import Episode  # noqa: E402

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
