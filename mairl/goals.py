"""Scene goals and the goal posterior (issue 15 items 1 and 2).

- :func:`frame_key`: which coordinate frame a recording is in (zara01/02/03 share one, students001/003 and
  uni_examples another; every other file, e.g. biwi_eth, biwi_hotel or a Speedway recording, is its own).
- :class:`TrackHistory`: the rows (source, agent, frame, x, y) of a set of windows, deduplicated; ``until(f)``
  keeps only rows at frames <= f, which is how a predictor is handed causal context.
- :class:`GoalSet` and :func:`fit_goal_set`: k-means centres of the start and end points of tracks (entry and
  exit regions). :func:`training_goal_sets` builds one per coordinate frame from training tracks;
  :func:`online_goal_set` builds one from the tracks of the same file that ended before a frame (for a test scene
  whose frame has no training data). Both depend only on the rows they are given.
- :class:`GoalPosterior`: p(goal | observed steps) with a "keep going" hypothesis.

The posterior (von Mises in the heading): for goal g_k with prior weight pi_k (its share of the track end points)
and an agent observed at positions p_0..p_T with backward-difference velocities v_1..v_T,

    log L_k = kappa * mean_t cos(angle(v_t) - angle(g_k - p_t)),   t over the observed steps with |v_t| > v_min,

p(g_k | obs) = (1 - beta) pi_k L_k / sum_j pi_j L_j and p(keep going) = beta. Standing agents (present speed
below ``v_min``) have no informative heading: they keep going (stand) with probability 1. ``kappa`` and ``beta``
are chosen on training windows only (:mod:`mairl.predictors.goals`).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mairl.types import Window

__all__ = [
    "GoalPosterior",
    "GoalSet",
    "TrackHistory",
    "fit_goal_set",
    "frame_key",
    "online_goal_set",
    "track_end_points",
    "training_goal_sets",
]

_SHARED_FRAMES = (
    (re.compile(r"^crowds_zara0\d$"), "zara"),
    (re.compile(r"^(students00\d|uni_examples)$"), "students"),
)
"""File stems whose recordings share a coordinate frame (the UCY scenes; measured by the issue)."""


def frame_key(source: str) -> str:
    """The coordinate frame of a recording: the file stem without a ``_train``/``_val``/``_test`` suffix, with
    crowds_zara01/02/03 mapped to ``zara`` and students001/003 and uni_examples to ``students``."""
    stem = re.sub(r"_(train|val|test)$", "", Path(str(source)).stem)
    for pattern, key in _SHARED_FRAMES:
        if pattern.match(stem):
            return key
    return stem


@dataclass(frozen=True, eq=False)
class TrackHistory:
    """Rows of tracks, deduplicated and sorted by (source, agent, frame). All fields are (M,).

    source: recording of each row (str); agent: agent id; frame: frame id; xy: (M, 2) position [m].
    """

    source: np.ndarray
    agent: np.ndarray
    frame: np.ndarray
    xy: np.ndarray

    @staticmethod
    def from_windows(windows: Iterable[Window]) -> TrackHistory:
        """The union of the windows' rows (every agent at every step of every window; repeats dropped)."""
        src, ag, fr, xy = [], [], [], []
        for w in windows:
            n, t = w.n_agents, w.frame.shape[0]
            src.append(np.full(n * t, w.source, dtype=object))
            ag.append(np.repeat(w.agent.astype(np.int64), t))
            fr.append(np.tile(w.frame.astype(np.int64), n))
            xy.append(w.xy.reshape(-1, 2))
        if not src:
            return TrackHistory(np.zeros(0, dtype=object), np.zeros(0, np.int64), np.zeros(0, np.int64),
                                np.zeros((0, 2)))
        source, agent, frame, pos = (np.concatenate(a) for a in (src, ag, fr, xy))
        codes, names = _codes(source)
        order = np.lexsort((frame, agent, codes))
        codes, agent, frame, pos = codes[order], agent[order], frame[order], pos[order]
        keep = np.concatenate([[True], (np.diff(codes) != 0) | (np.diff(agent) != 0) | (np.diff(frame) != 0)])
        return TrackHistory(names[codes[keep]], agent[keep], frame[keep], pos[keep])

    def until(self, frame: int) -> TrackHistory:
        """Only the rows at frames <= ``frame`` (the causal past of a window whose last observed frame it is)."""
        keep = self.frame <= frame
        return TrackHistory(self.source[keep], self.agent[keep], self.frame[keep], self.xy[keep])

    def of_source(self, source: str) -> TrackHistory:
        keep = self.source == source
        return TrackHistory(self.source[keep], self.agent[keep], self.frame[keep], self.xy[keep])

    def of_frame_key(self, key: str) -> TrackHistory:
        keep = np.array([frame_key(s) == key for s in self.source], dtype=bool)
        return TrackHistory(self.source[keep], self.agent[keep], self.frame[keep], self.xy[keep])

    @property
    def n_rows(self) -> int:
        return int(self.frame.shape[0])


def _codes(source: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    names, codes = np.unique(source.astype(str), return_inverse=True)
    return codes, names.astype(object)


def track_end_points(history: TrackHistory, ended_before: int | None = None, min_length: float = 1.0
                     ) -> np.ndarray:
    """(P, 2) first and last positions [m] of every track (source, agent) of ``history``.

    ended_before: keep only tracks whose last row is at a frame < this (tracks that have left the scene by then;
    with ``history.until(f)`` and ``ended_before=f`` nothing at or after frame f is used).
    min_length: tracks whose two end points are closer than this [m] (people standing) give no points.
    """
    if history.n_rows == 0:
        return np.zeros((0, 2))
    codes, _ = _codes(history.source)
    new = np.concatenate([[True], (np.diff(codes) != 0) | (np.diff(history.agent) != 0)])
    first = np.flatnonzero(new)
    last = np.append(first[1:], history.n_rows) - 1
    keep = np.ones(first.size, bool)
    if ended_before is not None:
        keep &= history.frame[last] < ended_before
    keep &= np.linalg.norm(history.xy[last] - history.xy[first], axis=-1) >= min_length
    return np.concatenate([history.xy[first[keep]], history.xy[last[keep]]])


@dataclass(frozen=True, eq=False)
class GoalSet:
    """Goals of one coordinate frame.

    centers: (G, 2) goal positions [m]; prior: (G,) prior probabilities (shares of the points), summing to 1.
    """

    centers: np.ndarray
    prior: np.ndarray

    @property
    def n_goals(self) -> int:
        return int(self.centers.shape[0])

    @staticmethod
    def empty() -> GoalSet:
        return GoalSet(np.zeros((0, 2)), np.zeros(0))


def fit_goal_set(points: np.ndarray, n_goals: int, rng: np.random.Generator, iterations: int = 30) -> GoalSet:
    """k-means (k-means++ start, ``iterations`` Lloyd steps) of points (P, 2) [m] into at most ``n_goals``
    centres; the prior is each centre's share of the points. Fewer points than ``n_goals``: one goal per point."""
    points = np.asarray(points, dtype=float)
    if points.shape[0] == 0:
        return GoalSet.empty()
    k = min(n_goals, points.shape[0])
    centers = [points[rng.integers(points.shape[0])]]
    for _ in range(1, k):
        d2 = np.min(np.sum((points[:, None] - np.asarray(centers)[None]) ** 2, axis=-1), axis=1)
        total = d2.sum()
        centers.append(points[rng.choice(points.shape[0], p=d2 / total)] if total > 0 else points[0])
    c = np.asarray(centers)
    for _ in range(iterations):
        label = np.argmin(np.sum((points[:, None] - c[None]) ** 2, axis=-1), axis=1)  # (P,)
        new = np.array([points[label == j].mean(axis=0) if np.any(label == j) else c[j] for j in range(k)])
        if np.allclose(new, c):
            break
        c = new
    label = np.argmin(np.sum((points[:, None] - c[None]) ** 2, axis=-1), axis=1)
    counts = np.bincount(label, minlength=k).astype(float)
    keep = counts > 0
    return GoalSet(c[keep], counts[keep] / counts.sum())


def training_goal_sets(train: Sequence[Window], n_goals: int, seed: int = 0) -> dict[str, GoalSet]:
    """frame key -> goal set from the start and end points of the training tracks in that frame."""
    history = TrackHistory.from_windows(train)
    out = {}
    for key in sorted({frame_key(s) for s in history.source}):
        pts = track_end_points(history.of_frame_key(key))
        out[key] = fit_goal_set(pts, n_goals, np.random.default_rng(seed))
    return out


def online_goal_set(history: TrackHistory, source: str, frame: int, n_goals: int, seed: int = 0) -> GoalSet:
    """Goals from the tracks of ``source`` that ended before ``frame`` (rows after ``frame`` are never read)."""
    past = history.of_source(source).until(frame)
    return fit_goal_set(track_end_points(past, ended_before=frame), n_goals, np.random.default_rng(seed))


@dataclass(frozen=True)
class GoalPosterior:
    """p(goal | observed steps) with a keep-going hypothesis (module docstring).

    kappa: von Mises concentration of the heading about each goal's bearing [1].
    beta: probability of keep going for a moving agent.
    v_min: speed [m/s] below which a step's heading is ignored (and a present speed below it means standing).
    """

    kappa: float = 4.0
    beta: float = 0.3
    v_min: float = 0.2

    def __post_init__(self) -> None:
        if not (self.kappa >= 0 and 0.0 < self.beta <= 1.0 and self.v_min >= 0):
            raise ValueError(f"GoalPosterior: need kappa >= 0, 0 < beta <= 1, v_min >= 0, got {self}")

    def log_likelihood(self, xy: np.ndarray, dt: float, goals: GoalSet) -> np.ndarray:
        """(N, G) kappa mean_t cos(heading_t - bearing_t(g)) for observed positions xy (N, T, 2) [m]."""
        v = np.diff(xy, axis=1) / dt  # (N, T-1, 2)
        speed = np.linalg.norm(v, axis=-1)  # (N, T-1)
        to_goal = goals.centers[None, None] - xy[:, 1:, None]  # (N, T-1, G, 2)
        dist = np.linalg.norm(to_goal, axis=-1)  # (N, T-1, G)
        cos = np.einsum("ntk,ntgk->ntg", v, to_goal) / np.maximum(speed[..., None] * dist, 1e-9)
        use = (speed > self.v_min)[..., None]  # (N, T-1, 1)
        n_use = np.maximum(use.sum(axis=1), 1)  # (N, 1)
        return self.kappa * np.where(use, cos, 0.0).sum(axis=1) / n_use

    def weights(self, xy: np.ndarray, dt: float, goals: GoalSet) -> np.ndarray:
        """(N, 1 + G) probabilities of [keep going, goal 0, ..., goal G-1] given observed positions xy (N, T, 2)."""
        n = xy.shape[0]
        out = np.zeros((n, 1 + goals.n_goals))
        moving = np.linalg.norm(xy[:, -1] - xy[:, -2], axis=-1) / dt > self.v_min  # (N,)
        if goals.n_goals == 0:
            out[:, 0] = 1.0
            return out
        logp = self.log_likelihood(xy, dt, goals) + np.log(goals.prior)[None]  # (N, G)
        logp -= logp.max(axis=1, keepdims=True)
        p = np.exp(logp)
        p /= p.sum(axis=1, keepdims=True)
        out[:, 0] = np.where(moving, self.beta, 1.0)
        out[:, 1:] = np.where(moving[:, None], (1.0 - self.beta) * p, 0.0)
        return out
