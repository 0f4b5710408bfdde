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

with further terms for the present heading, the goal's distance and a keep-going hypothesis (a goal straight ahead
with its own prior odds); the posterior is the softmax of the scores (:class:`GoalPosterior`). Standing agents
(present speed below ``v_min``) have no informative heading: they keep going (stand) with probability 1. The
parameters are fitted on training windows only (:mod:`mairl.predictors.goals`).
"""

from __future__ import annotations

import functools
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
    "goal_set_of_tracks",
    "frame_key",
    "online_goal_set",
    "track_end_points",
    "training_goal_sets",
    "training_goal_set_without",
    "with_track_field",
]

_SHARED_FRAMES = (
    (re.compile(r"^crowds_zara0\d$"), "zara"),
    (re.compile(r"^(students00\d|uni_examples)$"), "students"),
    (re.compile(r"^speedway_\d{8}-\d{6}$"), "speedway"),
)
"""File stems whose recordings share a coordinate frame: the UCY scenes (measured by the issue) and the BlueCity
Speedway recordings (one LiDAR at one intersection: both recordings' pedestrians walk the same sidewalks and
crosswalks at the same coordinates)."""


def frame_key(source: str) -> str:
    """The coordinate frame of a recording: the file stem without a ``_train``/``_val``/``_test`` suffix, with
    crowds_zara01/02/03 mapped to ``zara``, students001/003 and uni_examples to ``students`` and the Speedway
    recordings (``speedway_YYYYMMDD-HHMMSS``) to ``speedway``."""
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

    def rows(self, keep: np.ndarray) -> TrackHistory:
        """Only the rows where ``keep`` (R,) bool is True, in order."""
        return TrackHistory(self.source[keep], self.agent[keep], self.frame[keep], self.xy[keep])

    def until(self, frame: int) -> TrackHistory:
        """Only the rows at frames <= ``frame`` (the causal past of a window whose last observed frame it is)."""
        return self.rows(self.frame <= frame)

    def of_source(self, source: str) -> TrackHistory:
        return self.rows(self.source == source)

    def of_frame_key(self, key: str) -> TrackHistory:
        return self.rows(np.array([frame_key(s) == key for s in self.source], dtype=bool))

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
    """Goals of one coordinate frame, and where the tracks they were learned from went.

    centers: (G, 2) goal positions [m]; prior: (G,) prior probabilities (shares of the points), summing to 1.
    field_xy: (P, 2) positions [m] along the source tracks (None: no local evidence), field_dir: (P, 2) unit
        headings there, field_goal: (P,) the goal nearest to the end of each point's track.
    """

    centers: np.ndarray
    prior: np.ndarray
    field_xy: np.ndarray | None = None
    field_dir: np.ndarray | None = None
    field_goal: np.ndarray | None = None
    field_track: np.ndarray | None = None

    @functools.cached_property
    def _tree(self):
        from scipy.spatial import cKDTree

        return cKDTree(self.field_xy)

    def without_tracks(self, tracks: Sequence[str]) -> GoalSet:
        """The same goals with the field points of ``tracks`` (``"source|agent"`` keys) removed (so that a
        training window is not scored with its own agents' tracks as evidence)."""
        if self.field_track is None:
            return self
        keep = ~np.isin(self.field_track, np.asarray(list(tracks), dtype=object))
        return GoalSet(self.centers, self.prior, self.field_xy[keep], self.field_dir[keep], self.field_goal[keep],
                       self.field_track[keep])

    @property
    def n_goals(self) -> int:
        return int(self.centers.shape[0])

    @staticmethod
    def empty() -> GoalSet:
        return GoalSet(np.zeros((0, 2)), np.zeros(0))

    def local_counts(self, pos: np.ndarray, heading: np.ndarray, radius: float = 2.0, min_cos: float = 0.7
                     ) -> np.ndarray:
        """(N, G) how many source-track points within ``radius`` [m] of each position pos (N, 2), heading within
        arccos(min_cos) of heading (N, 2), belong to tracks that ended at each goal (zero without a field): where
        people who walked here, this way, went."""
        out = np.zeros((pos.shape[0], self.n_goals))
        if self.field_xy is None or self.field_xy.shape[0] == 0:
            return out
        tree = self._tree
        speed = np.linalg.norm(heading, axis=-1)
        for i, near in enumerate(tree.query_ball_point(pos, radius)):
            if not near or speed[i] <= 0:
                continue
            near = np.asarray(near)
            ok = self.field_dir[near] @ (heading[i] / speed[i]) >= min_cos
            out[i] = np.bincount(self.field_goal[near[ok]], minlength=self.n_goals)
        return out


def with_track_field(goals: GoalSet, history: TrackHistory, ended_before: int | None = None,
                     min_length: float = 1.0) -> GoalSet:
    """``goals`` with the field of ``history``'s tracks (:class:`GoalSet`): every moving step of every track
    (of the tracks that ended before ``ended_before``, if given), labelled with the goal nearest its end."""
    if goals.n_goals == 0 or history.n_rows < 2:
        return goals
    codes, _ = _codes(history.source)
    new = np.concatenate([[True], (np.diff(codes) != 0) | (np.diff(history.agent) != 0)])
    track = np.cumsum(new) - 1  # (M,)
    first = np.flatnonzero(new)
    last = np.append(first[1:], history.n_rows) - 1
    keep_track = np.linalg.norm(history.xy[last] - history.xy[first], axis=-1) >= min_length
    if ended_before is not None:
        keep_track &= history.frame[last] < ended_before
    end_goal = np.argmin(np.sum((history.xy[last][:, None] - goals.centers[None]) ** 2, axis=-1), axis=1)
    step = np.diff(history.xy, axis=0)  # (M-1, 2) from row m to m+1
    same = track[1:] == track[:-1]
    norm = np.linalg.norm(step, axis=-1)
    rows = np.flatnonzero(same & (norm > 1e-6) & keep_track[track[:-1]])
    keys = np.array([f"{s}|{a}" for s, a in zip(history.source[first], history.agent[first], strict=True)],
                    dtype=object)
    return GoalSet(goals.centers, goals.prior, history.xy[rows], step[rows] / norm[rows, None],
                   end_goal[track[rows]], keys[track[rows]])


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


def goal_set_of_tracks(tracks: TrackHistory, n_goals: int, seed: int = 0, ended_before: int | None = None
                       ) -> GoalSet:
    """The goal set of ``tracks`` (of those that ended before ``ended_before``, if given): k-means of their start
    and end points (:func:`fit_goal_set`, seeded by ``seed``) with their field (:func:`with_track_field`)."""
    goals = fit_goal_set(track_end_points(tracks, ended_before=ended_before), n_goals, np.random.default_rng(seed))
    return with_track_field(goals, tracks, ended_before=ended_before)


def training_goal_sets(train: Sequence[Window], n_goals: int, seed: int = 0) -> dict[str, GoalSet]:
    """frame key -> goal set from the start and end points of the training tracks in that frame."""
    history = TrackHistory.from_windows(train)
    return {key: goal_set_of_tracks(history.of_frame_key(key), n_goals, seed)
            for key in sorted({frame_key(s) for s in history.source})}


def training_goal_set_without(frame_tracks: TrackHistory, source: str, agents: Sequence[int], n_goals: int,
                              seed: int = 0) -> GoalSet:
    """The goal set of one coordinate frame as :func:`training_goal_sets` builds it from ``frame_tracks`` (that
    frame's training rows, ``TrackHistory.of_frame_key``), but learned without the tracks of ``agents`` in
    ``source``: neither their end points (the k-means centres and shares) nor their steps (the field).

    A training window scored with goals learned from its own agents' tracks sees a goal at the end of each
    agent's own track (with a few tracks per goal, a goal made of that one track, so with a small share):
    a posterior fitted on such windows learns to trust the goal the agent heads for and its share, which a test
    window, whose own tracks are in no goal set, cannot repeat. With this set the selection windows see goals
    as a test window does."""
    drop = (frame_tracks.source == source) & np.isin(frame_tracks.agent, np.asarray(agents, dtype=np.int64))
    return goal_set_of_tracks(frame_tracks.rows(~drop), n_goals, seed)


def online_goal_set(history: TrackHistory, source: str, frame: int, n_goals: int, seed: int = 0) -> GoalSet:
    """Goals from the tracks of ``source`` that ended before ``frame`` (rows after ``frame`` are never read)."""
    return goal_set_of_tracks(history.of_source(source).until(frame), n_goals, seed, ended_before=frame)


@dataclass(frozen=True)
class GoalPosterior:
    """p(goal | observed steps) with a keep-going hypothesis (module docstring), a softmax of scores.

    For goal g (prior share pi_g, distance d_g from the present position):
        s_g = kappa * mean_t cos(angle(v_t) - angle(g - p_t)) + kappa_last * cos(angle(v_T) - angle(g - p_T))
              + prior_power * log pi_g + dist_power * log d_g + turn_weight * turn_g
              + local_power * log(1 + n_g)
    and for keep going (a goal straight ahead): s_keep = kappa + kappa_last + keep_bias. The von Mises terms are
    the log-likelihood of the observed headings given the goal; the other terms a log prior.

    kappa, kappa_last: von Mises concentrations of the observed headings (all steps with speed > ``v_min``;
        the present step) about each goal's bearing [1].
    prior_power: exponent of the goal's share of the track end points.
    dist_power: exponent of the goal's distance [m].
    keep_bias: log prior odds of keep going against a goal straight ahead.
    turn_weight: weight [s^2/m] of the turning term (observed acceleration toward the goal's heading).
    local_power: exponent of 1 + the number of source-track points near the present position, heading the same
        way, whose track ended at the goal (where people who walked here went; :meth:`GoalSet.local_counts`).
    v_min: speed [m/s] below which a step's heading is ignored (and a present speed below it means standing:
        keep going, i.e. stand, with probability 1).
    """

    kappa: float = 4.0
    kappa_last: float = 0.0
    prior_power: float = 1.0
    dist_power: float = 0.0
    keep_bias: float = 0.0
    turn_weight: float = 0.0
    local_power: float = 0.0
    v_min: float = 0.2

    def __post_init__(self) -> None:
        values = (self.kappa, self.kappa_last, self.prior_power, self.dist_power, self.keep_bias, self.turn_weight,
                  self.local_power, self.v_min)
        if not all(np.isfinite(values)) or self.kappa < 0 or self.kappa_last < 0 or self.v_min < 0:
            raise ValueError(f"GoalPosterior: need finite values, kappa, kappa_last, v_min >= 0, got {self}")

    def terms(self, xy: np.ndarray, dt: float, goals: GoalSet) -> np.ndarray:
        """(6, N, G) the score's terms per goal: mean cos, present cos, log prior share, log distance, turning (the
        mean observed acceleration [m/s^2] along the velocity change the goal asks for, |v_t| u_g(p_t) - v_t) and
        log(1 + local count) (:meth:`GoalSet.local_counts` at the present position and heading)."""
        v = np.diff(xy, axis=1) / dt  # (N, T-1, 2)
        speed = np.linalg.norm(v, axis=-1)  # (N, T-1)
        to_goal = goals.centers[None, None] - xy[:, 1:, None]  # (N, T-1, G, 2)
        dist = np.linalg.norm(to_goal, axis=-1)  # (N, T-1, G)
        cos = np.einsum("ntk,ntgk->ntg", v, to_goal) / np.maximum(speed[..., None] * dist, 1e-9)
        use = (speed > self.v_min)[..., None]  # (N, T-1, 1)
        n_use = np.maximum(use.sum(axis=1), 1)  # (N, 1)
        mean_cos = np.where(use, cos, 0.0).sum(axis=1) / n_use  # (N, G)
        logp = np.broadcast_to(np.log(goals.prior)[None], mean_cos.shape)
        # turning: the observed acceleration a_t along the change d = |v_t| u_g - v_t that the goal asks for
        acc = np.diff(v, axis=1) / dt  # (N, T-2, 2)
        unit = to_goal[:, :-1] / np.maximum(dist[:, :-1, :, None], 1e-9)  # (N, T-2, G, 2)
        d = speed[:, :-1, None, None] * unit - v[:, :-1, None]  # (N, T-2, G, 2)
        along = np.einsum("ntk,ntgk->ntg", acc, d) / np.maximum(np.linalg.norm(d, axis=-1), 1e-3)
        use2 = use[:, :-1]
        turn = np.where(use2, along, 0.0).sum(axis=1) / np.maximum(use2.sum(axis=1), 1)  # (N, G) [m/s^2]
        local = np.log(goals.local_counts(xy[:, -1], v[:, -1]) + 1.0)  # (N, G)
        return np.stack([mean_cos, cos[:, -1], logp, np.log(np.maximum(dist[:, -1], 1e-3)), turn, local])

    def scores(self, xy: np.ndarray, dt: float, goals: GoalSet) -> np.ndarray:
        """(N, 1 + G) unnormalized log-probabilities [keep, goal 0, ...] for observed positions xy (N, T, 2)."""
        t = self.terms(xy, dt, goals)
        s_goal = (self.kappa * t[0] + self.kappa_last * t[1] + self.prior_power * t[2] + self.dist_power * t[3]
                  + self.turn_weight * t[4] + self.local_power * t[5])
        s_keep = np.full((xy.shape[0], 1), self.kappa + self.kappa_last + self.keep_bias)
        return np.concatenate([s_keep, s_goal], axis=1)

    def weights(self, xy: np.ndarray, dt: float, goals: GoalSet) -> np.ndarray:
        """(N, 1 + G) probabilities of [keep going, goal 0, ..., goal G-1] given observed positions xy (N, T, 2)."""
        n = xy.shape[0]
        out = np.zeros((n, 1 + goals.n_goals))
        out[:, 0] = 1.0
        if goals.n_goals == 0:
            return out
        moving = np.linalg.norm(xy[:, -1] - xy[:, -2], axis=-1) / dt > self.v_min  # (N,)
        s = self.scores(xy, dt, goals)
        p = np.exp(s - s.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        return np.where(moving[:, None], p, out)
