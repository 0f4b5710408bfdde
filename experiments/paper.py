"""The MAIRL paper's own Speedway experiment; writes OUT/metrics.json, table.md, timing.json, README.md and two
figures (rmse_cdf.png, qualitative.png)::

    python experiments/paper.py --data-dir ../shared/data/speedway --out results/paper

Data: ``paper_tracks.csv``, the pedestrian tracks behind the paper's Speedway experiments, each with a
``paper_group`` (left / right / up / down). Frames are at 10 Hz; every track is re-indexed here to start at its own
first frame (the tracks were recorded at different times, so the scenes built from them are synthetic). Positions
only are used; the ``speed_kmh`` column is ignored (the paper's code read it as m/s).

The file is read by mairl's Speedway reader (:func:`mairl.data.load_speedway`, with the extra ``paper_group``
column); ADE/FDE use :func:`mairl.evaluate.displacement_error` and the constant-velocity baseline is
:func:`mairl.predictors.cv.constant_velocity_mean`. The two learned methods are not :mod:`mairl.predictors`'
``mairl`` and ``maxent`` on purpose: the paper's protocol gives them the goals and speeds of the category's
training groups (not an estimated goal per agent) and the weights learned on that category (not a population),
so they solve :mod:`mairl.solver` games directly (:func:`predict_joint_game`, :func:`predict_alone_against_cv`).

Protocol (one function per step, all pure; I/O, plots and the CLI at the end of the module):

1. categories: the four 3-subsets of the groups; a category's demos are every triplet (one track of each of its
   three groups, 5^3 = 125), the three tracks started together at their frame 0;
2. resampling: every ``stride``-th frame (dt = stride / 10 Hz), the first ``obs_steps + horizon`` samples of every
   track (a fixed length, so the demos of a category share one game shape);
3. split: per category, a seeded permutation puts 60 % of the demos in training and 40 % in the test set;
4. priors from the training demos only: per group, the mean final position (the goal) and the mean speed (the
   preferred speed) over the distinct training tracks of that group;
5. learning on the training demos, both with the priors' goals and speeds (the same goal model the predictions
   get): the single-agent MaxEnt IRL baseline (:func:`mairl.irl.fit_maxent_irl`, one shared vector, from unit
   weights), then MAIRL (:func:`mairl.irl.fit_mairl`) with one weight vector per group (roles = the triplet's
   groups), started with every group at the MaxEnt weights (``mairl_init="unit"`` starts it from unit weights);
6. prediction of a test demo from its first ``obs_steps`` positions (the start state: the last observed position
   and its backward-difference velocity) over ``horizon`` steps: MAIRL solves the 3-player game with the learned
   per-group weights; MaxEnt plans each agent alone against the others' constant-velocity futures; constant
   velocity rolls the start state forward;
7. scores against each held-out demo itself (never a mean trajectory): per agent ADE, FDE and RMSE over the
   predicted steps, averaged per category and over all categories.

An oracle-goal variant (each test agent's own final position as its goal) is computed as a labelled upper bound
and kept out of the headline table.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mairl import __version__
from mairl.arguments import int_at_least
from mairl.data import DataFormatError, load_speedway
from mairl.evaluate import displacement_error
from mairl.features import DEFAULT_FEATURES
from mairl.irl import Demonstration, IRLConfig, IRLResult, fit_mairl, fit_maxent_irl, single_agent_demo
from mairl.predictors.cv import constant_velocity_mean
from mairl.report import write_report
from mairl.solver import Game, GameSolverConfig, solve_game
from mairl.types import Observation

__all__ = [
    "CATEGORIES",
    "GROUPS",
    "METHODS",
    "PAPER_COLUMNS",
    "PUBLISHED",
    "Category",
    "CategoryResult",
    "GroupPriors",
    "PaperConfig",
    "PaperData",
    "PaperDemo",
    "PaperRun",
    "PaperTrack",
    "build_category_demos",
    "build_parser",
    "find_shifted_copies",
    "group_priors",
    "load_paper_tracks",
    "main",
    "predict_alone_against_cv",
    "predict_cv",
    "predict_joint_game",
    "run_category",
    "run_paper",
    "score_prediction",
    "split_demos",
    "start_state",
    "training_demonstration",
    "write_outputs",
]

GROUPS = ("left", "right", "up", "down")
"""The paper's four flows at the Speedway intersection (``paper_group`` values)."""

PAPER_COLUMNS = ("frame", "agent_id", "agent_class", "x_m", "y_m", "speed_kmh", "paper_group")
"""Columns the reader needs: the Speedway reader's and paper_group (rotation_rad, width_m, length_m are ignored;
speed_kmh is read and checked, but not used)."""

METHODS = ("mairl", "maxent", "cv")
"""Headline methods: multi-agent IRL game, single-agent MaxEnt IRL, constant velocity."""

PUBLISHED = {
    "mairl": {"ade": 0.26, "fde": 0.60},
    "maxent": {"ade": 0.40, "fde": 0.80},
}
"""Speedway numbers printed in the MAIRL paper (m). Not comparable one to one: the paper's code reads the km/h
speed column as m/s, and its protocol details (horizon, goals, what was held out) differ from ours."""


@dataclass(frozen=True)
class Category:
    """One of the paper's categories: three groups whose flows meet (the fourth group is left out)."""

    groups: tuple[str, str, str]
    """The triplet, in :data:`GROUPS` order; the role of an agent is its group's index here."""

    @property
    def missing(self) -> str:
        return next(g for g in GROUPS if g not in self.groups)

    @property
    def name(self) -> str:
        return "+".join(self.groups)


CATEGORIES = tuple(Category(tuple(c)) for c in itertools.combinations(GROUPS, 3))
"""The four 3-subsets of the groups: left+right+up, left+right+down, left+up+down, right+up+down."""


@dataclass(frozen=True)
class PaperConfig:
    """Settings of the experiment (defaults = the committed run)."""

    stride: int = 4
    """Frames per game step: 10 Hz / 4 -> dt = 0.4 s."""
    frame_dt: float = 0.1
    """Duration of one frame [s] (10 Hz)."""
    obs_steps: int = 2
    """Observed positions at the start of every demo; prediction starts at the last of them."""
    horizon: int = 18
    """Predicted steps (18 x 0.4 s = 7.2 s); every demo has obs_steps + horizon samples."""
    train_fraction: float = 0.6
    """Fraction of each category's demos used for training (the rest is the test set)."""
    seed: int = 0
    """Seed of the split and of the IRL rollouts."""
    radius: float = 0.3
    """Pedestrian disc radius [m]."""
    terminal_goal_scale: float = 5.0
    """Weight of the goal feature at the last step, in stage steps."""
    objective: str = "likelihood"
    """IRL objective: "likelihood" (demonstrated-action log-likelihood) or "feature_matching"."""
    iterations: int = 3
    """IRL sweeps of the MaxEnt fit, from unit weights (block coordinate descent; one block for MaxEnt). The
    likelihood settles in 3 sweeps here (mean NLL per action on left+right+up: 20.4 -> 2.83 -> 1.976 -> 1.974)."""
    mairl_init: str = "maxent"
    """Start of the MAIRL fit: "maxent" (every role at the category's learned MaxEnt weights, then
    ``mairl_iterations`` sweeps) or "unit" (unit weights, then ``iterations`` sweeps). Both reach the same training
    likelihood to 0.003 nats per action on left+right+up (1.918 vs 1.915); the MaxEnt start halves the fit time."""
    mairl_iterations: int = 2
    """MAIRL sweeps after the MaxEnt start (left+right+up: 1.974 -> 1.918 -> 1.918)."""
    warm_start_sweeps: int = 0
    """Likelihood objective: feature-matching sweeps before it (0: start from unit weights)."""
    block_trust: float = 2.0
    """Likelihood objective: largest change of a log-weight in one block update."""
    irl_tol: float = 1e-2
    """IRL convergence: a sweep changes no log-weight by more than this."""
    num_samples: int = 16
    """Rollouts per demo for the expected non-quadratic features."""
    temperature: float = 1.0
    """Max-ent temperature lambda of the game."""
    solver_tol: float = 1e-3
    """Game solver tolerance [m, m/s]."""
    fit_demos: int | None = None
    """The IRL fits use a seeded subsample of this many training demos (None: all of them); the priors always
    use every training demo. For quick runs and tests."""

    def __post_init__(self) -> None:
        if self.stride < 1 or self.obs_steps < 2 or self.horizon < 2:
            raise ValueError("PaperConfig: need stride >= 1, obs_steps >= 2 (for a velocity) and horizon >= 2")
        if not 0 < self.train_fraction < 1:
            raise ValueError(f"PaperConfig: train_fraction must lie in (0, 1), got {self.train_fraction}")
        if self.iterations < 1 or self.mairl_iterations < 1:
            raise ValueError("PaperConfig: iterations and mairl_iterations must be >= 1")
        if self.mairl_init not in ("maxent", "unit"):
            raise ValueError(f"PaperConfig: mairl_init must be 'maxent' or 'unit', got {self.mairl_init!r}")
        if self.fit_demos is not None and self.fit_demos < 1:
            raise ValueError("PaperConfig: fit_demos must be >= 1 or None")

    @property
    def dt(self) -> float:
        """Game step [s]."""
        return self.stride * self.frame_dt

    @property
    def samples(self) -> int:
        """Samples per demo: obs_steps + horizon."""
        return self.obs_steps + self.horizon

    @property
    def frames_needed(self) -> int:
        """Frames a track needs: (samples - 1) * stride + 1."""
        return (self.samples - 1) * self.stride + 1

    def solver(self) -> GameSolverConfig:
        return GameSolverConfig(tol=self.solver_tol, max_iterations=50, temperature=self.temperature)

    def irl(self, iterations: int | None = None) -> IRLConfig:
        iterations = self.iterations if iterations is None else iterations
        return IRLConfig(objective=self.objective, max_iterations=iterations, tol=self.irl_tol, exact_sweeps=0,
                         warm_start_sweeps=self.warm_start_sweeps, block_trust=self.block_trust,
                         num_samples=self.num_samples, seed=self.seed, solver=self.solver())


# ---------------------------------------------------------------------------------------------------------------
# 0. Reading paper_tracks.csv
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PaperTrack:
    """One track of paper_tracks.csv at 10 Hz.

    agent_id: the tracker's id. group: its paper_group ("" when the file gives none).
    first_frame: the frame of its first row in the file (re-indexed to 0 here).
    xy: (F, 2) positions [m] at frames first_frame .. first_frame + F - 1.
    first_line: 1-based line of its first row.
    """

    agent_id: int
    group: str
    first_frame: int
    xy: np.ndarray
    first_line: int

    @property
    def n_frames(self) -> int:
        return int(self.xy.shape[0])


@dataclass(frozen=True, eq=False)
class PaperData:
    """The tracks of paper_tracks.csv.

    tracks: {group: tracks sorted by agent id} for every group of :data:`GROUPS`.
    ungrouped: tracks with an empty paper_group (not used by any category; reported).
    source: the file. n_rows: data rows read.
    """

    tracks: dict[str, tuple[PaperTrack, ...]]
    ungrouped: tuple[PaperTrack, ...]
    source: str
    n_rows: int

    def all_tracks(self) -> tuple[PaperTrack, ...]:
        return tuple(t for g in GROUPS for t in self.tracks[g]) + self.ungrouped


def load_paper_tracks(path: str | Path) -> PaperData:
    """Read paper_tracks.csv (a directory holding it may be given) with :func:`mairl.data.load_speedway` (every
    class, plus the ``paper_group`` column), then group its rows into tracks.

    Raises:
        FileNotFoundError: no such file.
        DataError / DataFormatError: naming file, line (and column): what the Speedway reader rejects (a missing
            header column, a short row, a non-numeric or non-finite value, a track's frames decreasing, a duplicate
            (frame, agent) row, a binary or non-UTF-8 file, no data rows), and here an unknown paper_group, an agent
            whose group changes, a gap in a track's frames, or a group without tracks. Tracks may follow one
            another in the file (``frame_order="track"``).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "paper_tracks.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    rec = load_speedway(path, classes=None, extra_columns=("paper_group",), frame_order="track")
    group_col, frame_col = rec.column["paper_group"], rec.column["frame"]
    rows: dict[int, dict] = {}
    for k, (frame, agent, group, lineno) in enumerate(zip(rec.frame.tolist(), rec.agent.tolist(),
                                                          rec.extra["paper_group"].tolist(), rec.line.tolist(),
                                                          strict=True)):
        if group and group not in GROUPS:
            raise DataFormatError(path, lineno, group_col, "paper_group",
                                  f"unknown group {group!r}; expected one of {', '.join(GROUPS)} or empty")
        track = rows.get(agent)
        if track is None:
            rows[agent] = {"group": group, "frame": [frame], "rows": [k], "line": lineno}
            continue
        if group != track["group"]:
            raise DataFormatError(path, lineno, group_col, "paper_group",
                                  f"agent {agent} changes group from {track['group']!r} to {group!r}")
        last = track["frame"][-1]
        if frame != last + 1:
            raise DataFormatError(path, lineno, frame_col, "frame",
                                  f"agent {agent}: frame {frame} follows frame {last}; tracks must be "
                                  "contiguous and in increasing frame order")
        track["frame"].append(frame)
        track["rows"].append(k)
    made = [PaperTrack(a, r["group"], r["frame"][0], rec.xy[r["rows"]], r["line"]) for a, r in sorted(rows.items())]
    tracks = {g: tuple(t for t in made if t.group == g) for g in GROUPS}
    for g in GROUPS:
        if not tracks[g]:
            raise DataFormatError(path, 1, group_col, "paper_group", f"no track has group {g!r}")
    return PaperData(tracks=tracks, ungrouped=tuple(t for t in made if not t.group), source=str(path),
                     n_rows=rec.summary.n_rows)


def find_shifted_copies(tracks: Sequence[PaperTrack], tol: float = 1e-6) -> list[dict[str, object]]:
    """Pairs of tracks of equal length whose positions differ by one constant offset (to within ``tol`` m).

    Returns one entry per copy: the first track of its class (lowest agent id) as ``original``.
    """
    out = []
    seen: set[int] = set()
    ordered = sorted(tracks, key=lambda t: t.agent_id)
    for i, a in enumerate(ordered):
        if a.agent_id in seen:
            continue
        for b in ordered[i + 1:]:
            if b.agent_id in seen or b.n_frames != a.n_frames:
                continue
            d = b.xy - a.xy
            if np.max(np.abs(d - d[0])) <= tol:
                seen.add(b.agent_id)
                out.append({"original": a.agent_id, "copy": b.agent_id, "group": b.group,
                            "offset_m": [round(float(v), 6) for v in d[0]]})
    return out


# ---------------------------------------------------------------------------------------------------------------
# 1-3. Categories, resampling, split
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PaperDemo:
    """One demo of a category: three tracks (one per group of the triplet) started together.

    category: the category name. index: position in the category's demo list.
    track_ids: (3,) agent ids, in the order of the category's groups (= the roles).
    xy: (3, S, 2) positions [m] every ``stride`` frames, S = obs_steps + horizon.
    """

    category: str
    index: int
    track_ids: tuple[int, int, int]
    xy: np.ndarray


def resample_track(track: PaperTrack, config: PaperConfig) -> np.ndarray:
    """(S, 2): every ``stride``-th position from the track's first frame, the first S = ``samples`` of them."""
    if track.n_frames < config.frames_needed:
        raise ValueError(f"track {track.agent_id} ({track.group}) has {track.n_frames} frames; "
                         f"{config.samples} samples every {config.stride} frames need {config.frames_needed} "
                         "(lower --horizon)")
    return track.xy[:: config.stride][: config.samples]


def build_category_demos(data: PaperData, category: Category, config: PaperConfig) -> tuple[PaperDemo, ...]:
    """Every triplet of the category's groups (itertools.product over tracks sorted by agent id)."""
    per_group = [data.tracks[g] for g in category.groups]
    sampled = {t.agent_id: resample_track(t, config) for ts in per_group for t in ts}
    demos = []
    for k, combo in enumerate(itertools.product(*per_group)):
        ids = tuple(t.agent_id for t in combo)
        demos.append(PaperDemo(category.name, k, ids, np.stack([sampled[i] for i in ids])))
    return tuple(demos)


def split_demos(n: int, train_fraction: float, seed: int, key: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Seeded split of n demos: (train indices, test indices), each sorted, disjoint, covering 0..n-1.

    ``key`` (e.g. the category's index) gives each category its own permutation from the same seed.
    """
    order = np.random.default_rng([seed, key]).permutation(n)
    n_train = int(round(train_fraction * n))
    return np.sort(order[:n_train]), np.sort(order[n_train:])


# ---------------------------------------------------------------------------------------------------------------
# 4. Priors from the training demos
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GroupPriors:
    """Per role (group of the triplet), from the distinct training tracks of that group only.

    goals: (3, 2) mean final position [m]. v_pref: (3,) mean speed over the predicted part [m/s].
    n_tracks: (3,) distinct training tracks per group.
    """

    goals: np.ndarray
    v_pref: np.ndarray
    n_tracks: np.ndarray


def group_priors(train: Sequence[PaperDemo], config: PaperConfig) -> GroupPriors:
    """Goals and preferred speeds per role from training demos (each distinct track counted once)."""
    if not train:
        raise ValueError("group_priors: no training demos")
    n_roles = train[0].xy.shape[0]
    goals, speeds, counts = np.zeros((n_roles, 2)), np.zeros(n_roles), np.zeros(n_roles, int)
    o = config.obs_steps - 1
    for r in range(n_roles):
        tracks = {d.track_ids[r]: d.xy[r] for d in train}
        ends = np.array([xy[-1] for xy in tracks.values()])
        v = np.array([np.linalg.norm(np.diff(xy[o:], axis=0), axis=-1).mean() / config.dt for xy in tracks.values()])
        goals[r], speeds[r], counts[r] = ends.mean(axis=0), max(float(v.mean()), 0.1), len(tracks)
    return GroupPriors(goals=goals, v_pref=speeds, n_tracks=counts)


# ---------------------------------------------------------------------------------------------------------------
# 5-6. Demonstrations, start states, predictions
# ---------------------------------------------------------------------------------------------------------------


def _states(xy: np.ndarray, dt: float) -> np.ndarray:
    """(S-1, N, 4) states from positions (N, S, 2): sample k >= 1 with its backward-difference velocity."""
    v = np.diff(xy, axis=1) / dt  # (N, S-1, 2): v[k-1] is the velocity at sample k
    return np.concatenate([xy[:, 1:], v], axis=-1).transpose(1, 0, 2)


def start_state(xy: np.ndarray, config: PaperConfig) -> np.ndarray:
    """(N, 4) start state of a demo from its first ``obs_steps`` positions only (never the future)."""
    obs = np.asarray(xy, dtype=float)[:, : config.obs_steps]
    return _states(obs, config.dt)[-1]


def _game(goals: np.ndarray, v_pref: np.ndarray, config: PaperConfig) -> Game:
    return Game.create(config.dt, config.horizon, goals, v_pref, config.radius, features=DEFAULT_FEATURES,
                       terminal_goal_scale=config.terminal_goal_scale)


def training_demonstration(demo: PaperDemo, priors: GroupPriors, config: PaperConfig) -> Demonstration:
    """The demo from its start state (sample obs_steps - 1) on, roles 0..2, goals and speeds from the priors."""
    states = _states(demo.xy, config.dt)[config.obs_steps - 2:]  # (horizon + 1, N, 4)
    controls = np.diff(states[:, :, 2:], axis=0) / config.dt
    n = demo.xy.shape[0]
    return Demonstration(_game(priors.goals, priors.v_pref, config), states, controls, np.arange(n))


def predict_cv(xy: np.ndarray, config: PaperConfig) -> np.ndarray:
    """(T+1, N, 2): the start position, then mairl's constant-velocity rollout
    (:func:`mairl.predictors.cv.constant_velocity_mean`) of a demo's first ``obs_steps`` positions (N, S, 2)."""
    obs = Observation(np.asarray(xy, dtype=float)[:, : config.obs_steps], config.dt, np.arange(xy.shape[0]))
    future = constant_velocity_mean(obs, config.horizon)  # (N, T, 2)
    return np.concatenate([obs.position[:, None], future], axis=1).transpose(1, 0, 2)


def predict_joint_game(x0: np.ndarray, goals: np.ndarray, v_pref: np.ndarray, weights: np.ndarray,
                       config: PaperConfig) -> tuple[np.ndarray, bool]:
    """MAIRL's prediction in this protocol: (T+1, N, 2) mean of the 3-player max-ent game from the start state
    (N, 4) with the category's per-role weights (N, F) and the training groups' goals (N, 2) and speeds (N,);
    and its converged flag."""
    sol = solve_game(_game(goals, v_pref, config), x0.reshape(-1), weights, config.solver())
    return sol.agent_states[:, :, :2], bool(sol.converged)


def predict_alone_against_cv(x0: np.ndarray, goals: np.ndarray, v_pref: np.ndarray, weight: np.ndarray,
                             config: PaperConfig) -> tuple[np.ndarray, bool]:
    """MaxEnt's prediction in this protocol: (T+1, N, 2), each agent plans alone with the shared weight (F,)
    against the others' constant-velocity futures (their start states rolled forward); and whether every solve
    converged."""
    game = _game(goals, v_pref, config)
    n = x0.shape[0]
    # A start-only demonstration: its states are the constant-velocity rollout (no future information); only its
    # start state and game are read by single_agent_demo for the obstacle game.
    cv = game.dynamics.constant_velocity(x0, config.horizon)
    start_only = Demonstration(game, cv, np.zeros((config.horizon, n, 2)), np.arange(n))
    out = np.empty((config.horizon + 1, n, 2))
    ok = True
    for i in range(n):
        single = single_agent_demo(start_only, i).game
        sol = solve_game(single, x0[i], weight[None, :], config.solver())
        out[:, i] = sol.agent_states[:, 0, :2]
        ok &= bool(sol.converged)
    return out, ok


def score_prediction(pred: np.ndarray, truth: np.ndarray) -> dict[str, np.ndarray]:
    """Per agent (N,) ADE, FDE and RMSE [m] over the predicted steps 1..T of (T+1, N, 2) arrays (step 0 is the
    shared start)."""
    err = displacement_error(pred[1:], truth[1:])  # (T, N)
    return {"ade": err.mean(axis=0), "fde": err[-1], "rmse": np.sqrt((err**2).mean(axis=0))}


# ---------------------------------------------------------------------------------------------------------------
# The experiment
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CategoryResult:
    """Everything one category produced.

    train_idx, test_idx: demo indices. priors: from the training demos.
    mairl, maxent: the IRL results (weights (3, F) and (1, F)).
    truth: (n_test, T+1, 3, 2) the test demos from their start sample on.
    predictions: {method: (n_test, T+1, 3, 2)} for METHODS and the oracle-goal variants "mairl_oracle_goal",
        "maxent_oracle_goal".
    scores: {method: {"ade"|"fde"|"rmse": (n_test, 3)}}.
    converged: {method: (n_test,) bool} solver convergence of the game predictions.
    fit_seconds: {"mairl": s, "maxent": s}.
    """

    category: Category
    demos: tuple[PaperDemo, ...]
    train_idx: np.ndarray
    test_idx: np.ndarray
    priors: GroupPriors
    mairl: IRLResult
    maxent: IRLResult
    truth: np.ndarray
    predictions: dict[str, np.ndarray]
    scores: dict[str, dict[str, np.ndarray]]
    converged: dict[str, np.ndarray]
    fit_seconds: dict[str, float]


ORACLE_METHODS = ("mairl_oracle_goal", "maxent_oracle_goal")


def fit_subset(train_idx: np.ndarray, config: PaperConfig, key: int = 0) -> np.ndarray:
    """The training demos the IRL fits use: a seeded subsample of ``config.fit_demos`` of them (sorted)."""
    train_idx = np.asarray(train_idx)
    if config.fit_demos is None or config.fit_demos >= train_idx.size:
        return train_idx
    pick = np.random.default_rng([config.seed, key, 1]).choice(train_idx.size, config.fit_demos, replace=False)
    return np.sort(train_idx[pick])


def fit_category(demos: Sequence[PaperDemo], train_idx: np.ndarray, config: PaperConfig,
                 which: str, key: int = 0, maxent: IRLResult | None = None) -> tuple[IRLResult, float]:
    """Fit "mairl" (3 roles) or "maxent" (one shared vector) on (a subsample of) the training demos, with the
    priors of all training demos; (result, seconds). MAIRL starts from ``maxent``'s weights when
    ``config.mairl_init`` is "maxent" (then ``maxent`` is required)."""
    priors = group_priors([demos[i] for i in train_idx], config)
    irl_demos = [training_demonstration(demos[i], priors, config) for i in fit_subset(train_idx, config, key)]
    t0 = time.perf_counter()
    if which == "mairl":
        n_roles = irl_demos[0].game.num_agents
        if config.mairl_init == "maxent":
            if maxent is None:
                raise ValueError("fit_category: mairl_init='maxent' needs the category's MaxEnt result")
            res = fit_mairl(irl_demos, num_roles=n_roles, init_weights=np.tile(maxent.weights[0], (n_roles, 1)),
                            config=config.irl(config.mairl_iterations))
        else:
            res = fit_mairl(irl_demos, num_roles=n_roles, config=config.irl())
    elif which == "maxent":
        res = fit_maxent_irl(irl_demos, config=config.irl())
    else:
        raise ValueError(f"fit_category: unknown method {which!r}")
    return res, time.perf_counter() - t0


def predict_category(demos: Sequence[PaperDemo], test_idx: np.ndarray, priors: GroupPriors, mairl: IRLResult,
                     maxent: IRLResult, config: PaperConfig, oracle: bool = True):
    """Predictions, scores and convergence flags of the test demos (see :class:`CategoryResult`)."""
    o = config.obs_steps - 1
    methods = METHODS + (ORACLE_METHODS if oracle else ())
    preds = {m: [] for m in methods}
    conv = {m: [] for m in methods if m != "cv"}
    truth = []
    for i in test_idx:
        d = demos[i]
        x0 = start_state(d.xy, config)
        truth.append(d.xy[:, o:].transpose(1, 0, 2))
        p, ok = predict_joint_game(x0, priors.goals, priors.v_pref, mairl.weights, config)
        preds["mairl"].append(p)
        conv["mairl"].append(ok)
        p, ok = predict_alone_against_cv(x0, priors.goals, priors.v_pref, maxent.weights[0], config)
        preds["maxent"].append(p)
        conv["maxent"].append(ok)
        preds["cv"].append(predict_cv(d.xy, config))
        if oracle:  # upper bound: the test agents' own final positions as goals
            own = d.xy[:, -1]
            p, ok = predict_joint_game(x0, own, priors.v_pref, mairl.weights, config)
            preds["mairl_oracle_goal"].append(p)
            conv["mairl_oracle_goal"].append(ok)
            p, ok = predict_alone_against_cv(x0, own, priors.v_pref, maxent.weights[0], config)
            preds["maxent_oracle_goal"].append(p)
            conv["maxent_oracle_goal"].append(ok)
    truth_a = np.stack(truth)
    pred_a = {m: np.stack(v) for m, v in preds.items()}
    scores = {}
    for m, p in pred_a.items():
        per = [score_prediction(p[k], truth_a[k]) for k in range(len(truth_a))]
        scores[m] = {key: np.stack([s[key] for s in per]) for key in ("ade", "fde", "rmse")}
    return truth_a, pred_a, scores, {m: np.asarray(v) for m, v in conv.items()}


def run_category(data: PaperData, category: Category, config: PaperConfig, oracle: bool = True) -> CategoryResult:
    """The whole protocol for one category (serial)."""
    key = CATEGORIES.index(category) if category in CATEGORIES else 0
    demos = build_category_demos(data, category, config)
    train_idx, test_idx = split_demos(len(demos), config.train_fraction, config.seed, key)
    priors = group_priors([demos[i] for i in train_idx], config)
    maxent, t_maxent = fit_category(demos, train_idx, config, "maxent", key)
    mairl, t_mairl = fit_category(demos, train_idx, config, "mairl", key, maxent)
    truth, preds, scores, conv = predict_category(demos, test_idx, priors, mairl, maxent, config, oracle)
    return CategoryResult(category, demos, train_idx, test_idx, priors, mairl, maxent, truth, preds, scores, conv,
                          {"mairl": t_mairl, "maxent": t_maxent})


@dataclass(frozen=True, eq=False)
class PaperRun:
    """The experiment over all categories, plus what was found in the data."""

    config: PaperConfig
    data: PaperData
    categories: tuple[CategoryResult, ...]
    copies: list[dict[str, object]]
    seconds: float
    cpu_seconds: float = float("nan")
    """CPU time of the run, this process and its finished worker processes together."""
    workers: int = 1


# Worker-process state for the pool (fork start method: the data is inherited, not pickled per task).
_POOL_STATE: dict[str, object] = {}


def _pool_fit(task):
    cat_index, which, maxent = task
    data, config = _POOL_STATE["data"], _POOL_STATE["config"]
    category = CATEGORIES[cat_index]
    demos = build_category_demos(data, category, config)
    train_idx, _ = split_demos(len(demos), config.train_fraction, config.seed, cat_index)
    res, secs = fit_category(demos, train_idx, config, which, cat_index, maxent)
    return cat_index, which, res, secs


def _pool_predict(task):
    cat_index, mairl, maxent, oracle = task
    data, config = _POOL_STATE["data"], _POOL_STATE["config"]
    demos = build_category_demos(data, CATEGORIES[cat_index], config)
    train_idx, test_idx = split_demos(len(demos), config.train_fraction, config.seed, cat_index)
    priors = group_priors([demos[i] for i in train_idx], config)
    return cat_index, predict_category(demos, test_idx, priors, mairl, maxent, config, oracle)


def run_paper(data: PaperData, config: PaperConfig = PaperConfig(), *, workers: int = 1, oracle: bool = True,
              progress: Callable[[str], None] | None = None) -> PaperRun:
    """Run every category: the MaxEnt fits, the MAIRL fits (started from them when ``config.mairl_init`` is
    "maxent"), then the predictions of the test demos; one phase after the other, each spread over the pool.

    ``workers`` > 1 spreads every phase over a process pool (fork); results are identical to the serial run.
    ``progress(label)`` is called once per finished task (12 in all).
    """
    t0, cpu0 = time.perf_counter(), _cpu_seconds()
    tick = progress or (lambda label: None)
    _POOL_STATE.update(data=data, config=config)
    cats = range(len(CATEGORIES))
    fits: dict[tuple[int, str], tuple[IRLResult, float]] = {}
    preds = {}
    pool = None
    try:
        if workers > 1:
            import multiprocessing as mp

            pool = mp.get_context("fork").Pool(min(workers, len(CATEGORIES)))
            imap = pool.imap_unordered
        else:
            imap = map

        for c, w, res, secs in imap(_pool_fit, [(c, "maxent", None) for c in cats]):
            fits[c, w] = (res, secs)
            tick(f"fit maxent {CATEGORIES[c].name}")
        for c, w, res, secs in imap(_pool_fit, [(c, "mairl", fits[c, "maxent"][0]) for c in cats]):
            fits[c, w] = (res, secs)
            tick(f"fit mairl {CATEGORIES[c].name}")
        tasks = [(c, fits[c, "mairl"][0], fits[c, "maxent"][0], oracle) for c in cats]
        for c, out in imap(_pool_predict, tasks):
            preds[c] = out
            tick(f"predict {CATEGORIES[c].name}")
    finally:
        if pool is not None:
            pool.close()
            pool.join()
        _POOL_STATE.clear()
    results = []
    for c, category in enumerate(CATEGORIES):
        demos = build_category_demos(data, category, config)
        train_idx, test_idx = split_demos(len(demos), config.train_fraction, config.seed, c)
        priors = group_priors([demos[i] for i in train_idx], config)
        truth, pred, scores, conv = preds[c]
        results.append(CategoryResult(category, demos, train_idx, test_idx, priors, fits[c, "mairl"][0],
                                      fits[c, "maxent"][0], truth, pred, scores, conv,
                                      {"mairl": fits[c, "mairl"][1], "maxent": fits[c, "maxent"][1]}))
    all_tracks = [t for g in GROUPS for t in data.tracks[g]] + list(data.ungrouped)
    return PaperRun(config, data, tuple(results), find_shifted_copies(all_tracks), time.perf_counter() - t0,
                    _cpu_seconds() - cpu0, max(1, workers))


def _cpu_seconds() -> float:
    """User + system CPU time of this process and of its reaped children [s]."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


# ---------------------------------------------------------------------------------------------------------------
# Summaries (pure)
# ---------------------------------------------------------------------------------------------------------------


def data_findings(data: PaperData, config: PaperConfig) -> dict[str, object]:
    """What the file holds: tracks per group, the ungrouped ones, tracks not starting at frame 0, rigid copies."""
    def heading(t: PaperTrack) -> str:
        d = t.xy[-1] - t.xy[0]
        if abs(d[0]) >= abs(d[1]):
            return "left (-x)" if d[0] < 0 else "right (+x)"
        return "down (-y)" if d[1] < 0 else "up (+y)"

    def describe(t: PaperTrack) -> dict[str, object]:
        return {"agent_id": t.agent_id, "group": t.group, "n_frames": t.n_frames, "first_frame": t.first_frame,
                "first_line": t.first_line, "start_m": [round(float(v), 3) for v in t.xy[0]],
                "end_m": [round(float(v), 3) for v in t.xy[-1]], "heading": heading(t)}

    every = data.all_tracks()
    lengths = [t.n_frames for t in every]
    return {
        "source": data.source,
        "n_rows": data.n_rows,
        "n_tracks": len(every),
        "tracks_per_group": {g: [t.agent_id for t in data.tracks[g]] for g in GROUPS},
        "ungrouped_tracks": [describe(t) for t in data.ungrouped],
        "tracks_not_starting_at_frame_0": [describe(t) for t in every if t.first_frame != 0],
        "shifted_copies": find_shifted_copies(every),
        "track_frames_min_max": [min(lengths), max(lengths)],
        "frames_used_per_track": config.frames_needed,
        "tracks": [describe(t) for t in every],
    }


def closest_approach(demo: PaperDemo) -> float:
    """Smallest distance [m] between two agents of the demo at the same sample (centre to centre)."""
    n = demo.xy.shape[0]
    return float(min(np.linalg.norm(demo.xy[i] - demo.xy[j], axis=-1).min()
                     for i in range(n) for j in range(i + 1, n)))


def _track_overlap(res: CategoryResult) -> float:
    """Fraction of test agent-trajectories whose track also plays the same role in some training demo."""
    train = [{res.demos[i].track_ids[r] for i in res.train_idx} for r in range(3)]
    hits = [res.demos[i].track_ids[r] in train[r] for i in res.test_idx for r in range(3)]
    return float(np.mean(hits)) if hits else 0.0


def _summary(scores: dict[str, np.ndarray]) -> dict[str, float]:
    return {k: float(v.mean()) for k, v in scores.items()} | {"n_trajectories": int(scores["ade"].size)}


def _pooled(run: PaperRun, method: str) -> dict[str, np.ndarray]:
    return {k: np.concatenate([r.scores[method][k].ravel() for r in run.categories]) for k in ("ade", "fde", "rmse")}


def _methods(run: PaperRun) -> tuple[str, ...]:
    return tuple(m for m in METHODS + ORACLE_METHODS if m in run.categories[0].scores)


def _last_change(objective: np.ndarray) -> float:
    """|J_last - J_previous| / |J_previous| (0 with a single value)."""
    if len(objective) < 2 or objective[-2] == 0:
        return 0.0
    return float(abs(objective[-1] - objective[-2]) / abs(objective[-2]))


def _r(x: float, nd: int = 4) -> float:
    return float(round(float(x), nd))


def metrics_document(run: PaperRun, command: str) -> dict[str, object]:
    """Everything measured, JSON-ready (no timings, so that it is identical from run to run)."""
    cfg = run.config
    features = list(run.categories[0].mairl.features)
    cats = {}
    for res in run.categories:
        cats[res.category.name] = {
            "groups": list(res.category.groups),
            "left_out_group": res.category.missing,
            "n_demos": len(res.demos),
            "n_train": int(res.train_idx.size),
            "n_test": int(res.test_idx.size),
            "n_fit": int(fit_subset(res.train_idx, cfg, CATEGORIES.index(res.category)).size),
            "test_demos_track_ids": [list(res.demos[i].track_ids) for i in res.test_idx],
            "test_trajectories_whose_track_is_in_training": _r(_track_overlap(res)),
            "demos_with_overlapping_discs": _r(np.mean([closest_approach(d) < 2 * cfg.radius for d in res.demos])),
            "median_closest_approach_m": _r(np.median([closest_approach(d) for d in res.demos])),
            "priors": {g: {"goal_m": [_r(v, 3) for v in res.priors.goals[r]], "v_pref_ms": _r(res.priors.v_pref[r], 3),
                           "n_training_tracks": int(res.priors.n_tracks[r])}
                       for r, g in enumerate(res.category.groups)},
            "weights": {
                "mairl": {g: dict(zip(features, (_r(w, 5) for w in res.mairl.weights[r]), strict=True))
                          for r, g in enumerate(res.category.groups)},
                "maxent": dict(zip(features, (_r(w, 5) for w in res.maxent.weights[0]), strict=True)),
            },
            "irl": {m: {"objective": [_r(v) for v in getattr(res, m).objective],
                        "last_sweep_relative_objective_change": _r(_last_change(getattr(res, m).objective), 6),
                        "converged": getattr(res, m).converged, "sweeps": getattr(res, m).iterations}
                    for m in ("mairl", "maxent")},
            "results": {m: {k: _r(v) for k, v in _summary(res.scores[m]).items()} for m in _methods(run)},
            "results_per_group": {m: {g: {k: _r(res.scores[m][k][:, r].mean()) for k in ("ade", "fde")}
                                      for r, g in enumerate(res.category.groups)} for m in _methods(run)},
            "prediction_solves_converged": {m: _r(v.mean()) for m, v in res.converged.items()},
        }
    overall = {m: {k: _r(v) for k, v in _summary(_pooled(run, m)).items()} for m in _methods(run)}
    return {
        "command": command,
        "mairl_version": __version__,
        "config": asdict(cfg) | {"dt": cfg.dt, "samples_per_demo": cfg.samples},
        "protocol": {
            "categories": "the four 3-subsets of the groups; 125 demos each = every triplet of tracks, one per group, "
                          "the three started together at their own frame 0",
            "resampling": f"every {cfg.stride}th frame (dt = {cfg.dt:g} s), the first {cfg.samples} samples",
            "start": f"the first {cfg.obs_steps} positions are observed; the start state is the last of them with "
                     "its backward-difference velocity",
            "horizon": f"{cfg.horizon} predicted steps ({cfg.horizon * cfg.dt:g} s)",
            "split": f"{cfg.train_fraction:.0%} / {1 - cfg.train_fraction:.0%} of each category's demos, seeded "
                     f"permutation (seed {cfg.seed}, key = category index)",
            "goals": "per group: the mean final position of the distinct training tracks of that group (training demos "
                     "only); preferred speed: their mean speed. Used in training and prediction alike.",
            "scores": "per agent of each test demo against that demo (never a mean trajectory): ADE (mean L2 error "
                      "over the predicted steps), FDE (at the last step), RMSE (root mean square over the predicted "
                      "steps); averaged over the test agent-trajectories",
            "oracle_goal": "the *_oracle_goal methods use each test agent's own final position as its goal: an upper "
                           "bound, not a prediction",
        },
        "units": {"ade": "m", "fde": "m", "rmse": "m", "v_pref_ms": "m/s", "goal_m": "m"},
        "features": features,
        "data": data_findings(run.data, cfg),
        "categories": cats,
        "overall": overall,
        "published_paper_numbers": {"values": PUBLISHED, "note": PUBLISHED_NOTE},
    }


PUBLISHED_NOTE = ("Speedway numbers printed in the MAIRL paper (ADE/FDE, m). Not comparable one to one: the paper's "
                  "code reads the speed column (km/h) as m/s, so its rollouts move 3.6x too fast, and its horizon, "
                  "goal model and error definition differ from this protocol.")


def _fmt(x: float) -> str:
    return f"{x:.2f}"


def table_markdown(run: PaperRun, command: str) -> str:
    """The headline table (ADE/FDE per category and overall), the oracle upper bound, the learned weights."""
    cfg = run.config
    lines = ["# The paper's Speedway experiment: MAIRL vs single-agent MaxEnt IRL vs constant velocity", "",
             f"`{command}`", "",
             f"ADE / FDE [m] over {cfg.horizon} predicted steps of {cfg.dt:g} s ({cfg.horizon * cfg.dt:g} s) after "
             f"{cfg.obs_steps} observed positions; test = 40 % of each category's 125 demos, scored per agent "
             "against each held-out demo; goals from the training tracks only.", ""]
    names = [r.category.name for r in run.categories]
    head = "| method | " + " | ".join(names) + " | all |"
    sep = "|---" * (len(names) + 2) + "|"

    def rows(methods, label=lambda m: m):
        out = []
        for m in methods:
            cells = [f"{_fmt(r.scores[m]['ade'].mean())} / {_fmt(r.scores[m]['fde'].mean())}" for r in run.categories]
            pooled = _pooled(run, m)
            cells.append(f"**{_fmt(pooled['ade'].mean())} / {_fmt(pooled['fde'].mean())}**")
            out.append(f"| {label(m)} | " + " | ".join(cells) + " |")
        return out

    n_traj = [r.scores["cv"]["ade"].size for r in run.categories]
    lines += ["## Headline: ADE / FDE [m]", "", head, sep, *rows(METHODS),
              "| test agent-trajectories | " + " | ".join(str(n) for n in n_traj) + f" | {sum(n_traj)} |", ""]
    lines += ["## Per-trajectory RMSE [m], mean (median)", "", head, sep]
    for m in METHODS:
        cells = [f"{r.scores[m]['rmse'].mean():.2f} ({np.median(r.scores[m]['rmse']):.2f})" for r in run.categories]
        pooled = _pooled(run, m)["rmse"]
        cells.append(f"{pooled.mean():.2f} ({np.median(pooled):.2f})")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines.append("")
    lines += ["## Per group: ADE / FDE [m]", "", "| category | group | " + " | ".join(METHODS) + " |",
              "|---" * (len(METHODS) + 2) + "|"]
    for r in run.categories:
        for k, g in enumerate(r.category.groups):
            cells = [f"{_fmt(r.scores[m]['ade'][:, k].mean())} / {_fmt(r.scores[m]['fde'][:, k].mean())}"
                     for m in METHODS]
            lines.append(f"| {r.category.name} | {g} | " + " | ".join(cells) + " |")
    lines.append("")
    if all(m in run.categories[0].scores for m in ORACLE_METHODS):
        lines += ["## Upper bound, not a prediction: oracle goals (each test agent's own final position)", "",
                  head, sep, *rows(ORACLE_METHODS), ""]
    features = run.categories[0].mairl.features
    lines += ["## Learned weights (" + ", ".join(features) + ")", "",
              "| category | who | " + " | ".join(features) + " | IRL sweeps | converged |",
              "|---" * (len(features) + 4) + "|"]
    for r in run.categories:
        for k, g in enumerate(r.category.groups):
            w = " | ".join(f"{v:.3g}" for v in r.mairl.weights[k])
            lines.append(f"| {r.category.name} | MAIRL {g} | {w} | {r.mairl.iterations} | {r.mairl.converged} |")
        w = " | ".join(f"{v:.3g}" for v in r.maxent.weights[0])
        lines.append(f"| {r.category.name} | MaxEnt (shared) | {w} | {r.maxent.iterations} | {r.maxent.converged} |")
    lines += ["", "Goal weights multiply squared distances [m^2] at every step (x "
              f"{cfg.terminal_goal_scale:g} at the last); speed: (|v| - v_pref)^2; effort: |u|^2; proximity: "
              "sum over the others of (0.2 d + 1)^-10, d the gap between discs.", ""]
    lines += ["## Published numbers (MAIRL paper, Speedway), for reference only", "",
              "| method | ADE | FDE |", "|---|---|---|",
              *(f"| {m} (paper) | {v['ade']:.2f} | {v['fde']:.2f} |" for m, v in PUBLISHED.items()), "",
              PUBLISHED_NOTE, ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------------
# Figures (matplotlib imported lazily, Agg backend)
# ---------------------------------------------------------------------------------------------------------------

_STYLE = {"mairl": ("C0", "-"), "maxent": ("C1", "-"), "cv": ("C2", "-"),
          "mairl_oracle_goal": ("C0", ":"), "maxent_oracle_goal": ("C1", ":")}


def plot_rmse_cdf(run: PaperRun, path: str | Path) -> None:
    """CDF of the per-trajectory RMSE, every method (oracle-goal variants dotted), per category and pooled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [r.category.name for r in run.categories] + ["all categories"]
    ncol = 3
    nrow = math.ceil(len(panels) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.4 * ncol, 3.5 * nrow), squeeze=False, sharey=True)
    lo = max(1e-2, min(float(np.min(_pooled(run, m)["rmse"])) for m in _methods(run)) * 0.8)
    hi = max(float(np.max(_pooled(run, m)["rmse"])) for m in _methods(run)) * 1.2
    for ax, panel in zip(axes.flat, panels, strict=False):
        for m in _methods(run):
            if panel == "all categories":
                x = _pooled(run, m)["rmse"]
            else:
                x = next(r for r in run.categories if r.category.name == panel).scores[m]["rmse"].ravel()
            x = np.sort(x)
            color, ls = _STYLE[m]
            label = m.replace("_oracle_goal", " oracle goal (upper bound)")
            ax.step(x, np.arange(1, x.size + 1) / x.size, where="post", color=color, ls=ls,
                    label=f"{label} (median {np.median(x):.2f})")
        ax.set_title(panel, fontsize=9)
        ax.set_xscale("log")
        ax.set_xlim(lo, hi)
        ax.set_xlabel("per-trajectory RMSE [m] (log scale)")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6, loc="upper left")
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    for row in axes:
        row[0].set_ylabel("fraction of test trajectories")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_qualitative(run: PaperRun, path: str | Path) -> None:
    """One test demo per category (the one with the median MAIRL ADE): demonstration solid (observed part dark,
    the rest faded), predictions dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = run.config
    n = len(run.categories)
    ncol = min(n, 2)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(6.0 * ncol, 5.4 * nrow), squeeze=False)
    for ax, res in zip(axes.flat, run.categories, strict=False):
        ade = res.scores["mairl"]["ade"].mean(axis=1)
        k = int(np.argsort(ade, kind="stable")[len(ade) // 2])
        demo = res.demos[res.test_idx[k]]
        for a, g in enumerate(res.category.groups):
            obs, fut = demo.xy[a, : cfg.obs_steps], demo.xy[a, cfg.obs_steps - 1:]
            ax.plot(fut[:, 0], fut[:, 1], "-", color="k", lw=2.0, alpha=0.25, label="demonstration" if a == 0 else None)
            ax.plot(obs[:, 0], obs[:, 1], "-", color="k", lw=2.0, label="observed" if a == 0 else None)
            ax.plot(*obs[0], "o", color="k", ms=3)
            ax.annotate(f"{g} ({demo.track_ids[a]})", obs[0], fontsize=6, xytext=(3, 3), textcoords="offset points")
            for m in METHODS:
                p = res.predictions[m][k][:, a]
                ax.plot(p[:, 0], p[:, 1], "--", color=_STYLE[m][0], lw=1.3, label=m if a == 0 else None)
        ax.set_title(f"{res.category.name}: test demo {demo.index}\nMAIRL ADE {ade[k]:.2f} m (median of the test set)",
                     fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------------------
# Outputs and the CLI entry
# ---------------------------------------------------------------------------------------------------------------


def _speed_facts(data: PaperData, config: PaperConfig) -> dict[str, tuple[float, float, float, float]]:
    """Per group: (min, max) start speed (the start state's) and (min, max) mean speed over the predicted part."""
    out = {}
    for g in GROUPS:
        starts, walks = [], []
        for t in data.tracks[g]:
            xy = resample_track(t, config)[None]
            starts.append(float(np.linalg.norm(start_state(xy, config)[0, 2:])))
            step = np.linalg.norm(np.diff(xy[0, config.obs_steps - 1:], axis=0), axis=-1) / config.dt
            walks.append(float(step.mean()))
        out[g] = (min(starts), max(starts), min(walks), max(walks))
    return out


def _lanes(data: PaperData) -> dict[str, tuple[float, float]]:
    """Per group: range over its tracks of the mean cross-track coordinate (y for left/right, x for up/down)."""
    out = {}
    for g in GROUPS:
        axis = 1 if g in ("left", "right") else 0
        means = [float(t.xy[:, axis].mean()) for t in data.tracks[g]]
        out[g] = (min(means), max(means))
    return out


def _span(a: float, b: float) -> str:
    return f"{a:.2f}" if f"{a:.2f}" == f"{b:.2f}" else f"{a:.2f}-{b:.2f}"


UNIT_INIT_DIR = "mairl_unit_init"
"""Subdirectory of the output directory where the ``--mairl-init unit`` sensitivity run may be written."""


def readme_markdown(run: PaperRun, command: str, table: str, variant: dict | None = None) -> str:
    """results/paper/README.md: the command, the numbers, and what in this data is synthetic (all computed).

    ``variant``: the metrics.json document of a ``--mairl-init unit`` run (e.g. OUT/mairl_unit_init), if any; its
    overall numbers are then quoted as a sensitivity result."""
    cfg = run.config
    f = data_findings(run.data, cfg)
    copies = f["shifted_copies"]
    originals = sorted({c["original"] for c in copies})
    by_orig = {o: [c for c in copies if c["original"] == o] for o in originals}
    copy_lines = [f"  - track {o} ({by_orig[o][0]['group']}) has {len(by_orig[o])} copies: "
                  + ", ".join(f"{c['copy']} (offset {c['offset_m'][0]:+g}, {c['offset_m'][1]:+g} m)"
                              for c in by_orig[o])
                  for o in originals]
    copied = {c["copy"] for c in copies}
    distinct = {g: sum(t.agent_id not in copied for t in run.data.tracks[g]) for g in GROUPS}
    ung_lines = [f"  - track {t['agent_id']}: {t['n_frames']} frames, {t['start_m']} -> {t['end_m']} m (heading "
                 f"{t['heading']}); it has no paper_group, so no category uses it" for t in f["ungrouped_tracks"]]
    late_lines = [f"- Track {t['agent_id']} ({t['group']}) starts at frame {t['first_frame']} (line "
                  f"{t['first_line']}), not 0; it is re-indexed to 0 here like the others."
                  for t in f["tracks_not_starting_at_frame_0"]]
    overlap = np.mean([_track_overlap(r) for r in run.categories])
    lanes = _lanes(run.data)
    speeds = _speed_facts(run.data, cfg)
    n_per_group = {g: len(v) for g, v in f["tracks_per_group"].items()}
    pooled = {m: _pooled(run, m) for m in METHODS}
    cats = run.categories

    def wins(metric: str) -> int:
        return sum(r.scores["mairl"][metric].mean() < r.scores["maxent"][metric].mean() for r in cats)

    nll = ", ".join(f"{r.category.name} {r.mairl.objective[-1]:.3f} vs {r.maxent.objective[-1]:.3f}" for r in cats)
    return "\n".join([
        "# The paper's own Speedway experiment", "",
        "Reproduce (from the repository root; the data directory is not part of the repository):", "",
        "```", command, "```", "",
        f"`run_paper` took {run.seconds:.0f} s of wall time and {run.cpu_seconds:.0f} s of CPU time with "
        f"{run.workers} worker process(es) (a wall time well above CPU time / workers means that other jobs shared "
        "the machine); the whole command's wall time is in timing.json. "
        "Code: `experiments/paper.py`; every number below is also in `metrics.json` (with the protocol, the priors, "
        "the learned weights, the IRL objective per sweep and the data findings). Figures: `rmse_cdf.png` (CDF of the "
        "per-trajectory RMSE, all methods, oracle-goal upper bounds dotted) and `qualitative.png` (the held-out demo "
        "of median MAIRL error in each category: demonstration solid, its observed start dark and the rest faded; "
        "predictions dashed).", "",
        "## Protocol", "",
        f"- Categories: the four 3-subsets of {{{', '.join(GROUPS)}}}; a demo is one track of each of the three "
        "groups, started together at their own frame 0: 5 x 5 x 5 = 125 demos of 3 agents per category. The role "
        "of an agent (its MAIRL weight vector) is its group.",
        f"- Resampled to dt = {cfg.dt:g} s (every {cfg.stride}th 10 Hz frame); every demo is the first "
        f"{cfg.samples} samples ({(cfg.samples - 1) * cfg.dt:g} s; the shortest track has "
        f"{f['track_frames_min_max'][0]} frames; {cfg.frames_needed} frames of every track are used). "
        f"The first {cfg.obs_steps} positions are observed; the start state is the last of them with its "
        f"backward-difference velocity; {cfg.horizon} steps ({cfg.horizon * cfg.dt:g} s) are predicted.",
        f"- Split: a seeded permutation per category, {cfg.train_fraction:.0%} training "
        f"({cats[0].train_idx.size}) / {1 - cfg.train_fraction:.0%} test ({cats[0].test_idx.size}).",
        "- Goals and preferred speeds come from the training demos only: per group, the mean final position and "
        "the mean speed of its distinct training tracks. Training and prediction use the same goal model.",
        f"- MaxEnt: `fit_maxent_irl`, objective {cfg.objective}, {cfg.iterations} sweeps from unit weights, one "
        "shared vector, each agent planning alone against the others' constant-velocity futures, in fitting and "
        "prediction alike. MAIRL: `fit_mairl`, one weight vector per group, "
        + (f"started with every group at the category's MaxEnt weights, then {cfg.mairl_iterations} sweeps"
           if cfg.mairl_init == "maxent" else f"{cfg.iterations} sweeps from unit weights")
        + "; prediction = the mean of the 3-player max-ent game. CV: the start state rolled forward.",
        "- Scores: per agent of each held-out demo, against that demo (never a mean trajectory); ADE over the "
        "predicted steps, FDE at the last, RMSE per trajectory for the CDF.", "",
        "## What in this data is synthetic, and what else was found", "",
        f"- `paper_tracks.csv` holds {f['n_tracks']} pedestrian tracks ({f['n_rows']} rows, 10 Hz): "
        + ", ".join(f"{n} {g}" for g, n in n_per_group.items()) + f", and {len(f['ungrouped_tracks'])} without "
        "a group:",
        *ung_lines,
        "- The tracks were recorded at different times. Each is re-indexed to start at frame 0 and a demo starts "
        "its three tracks together, so the *interactions* in every demo are synthetic: nobody in these demos "
        "reacted to the others. The flows share lanes: left and right tracks run along y = "
        f"{min(lanes['left'][0], lanes['right'][0]):.1f}-{max(lanes['left'][1], lanes['right'][1]):.1f} m in "
        f"opposite directions, up and down along x = {min(lanes['up'][0], lanes['down'][0]):.1f} to "
        f"{max(lanes['up'][1], lanes['down'][1]):.1f} m. Re-timed partners therefore often walk through each "
        f"other: two agents come closer than {2 * cfg.radius:g} m (centre to centre, the game's two radii) at the "
        "same instant in " + ", ".join(
            f"{np.mean([closest_approach(d) < 2 * cfg.radius for d in r.demos]):.0%} ({r.category.name})"
            for r in cats) + " of the demos, and nobody reacts.",
        *late_lines,
        f"- {len(copies)} of the {f['n_tracks']} tracks are rigid shifted copies of {len(originals)} others "
        "(the same positions up to one constant offset, frame for frame):",
        *copy_lines,
        "  Distinct trajectories per group: " + ", ".join(f"{g} {n}" for g, n in distinct.items()) + ".",
        f"- The split is over demos (triplets), not tracks: {overlap:.0%} of the test agent-trajectories replay a "
        "track that also appears, in the same role, in some training demo (with other partners). The scores "
        "measure how well each model reproduces these tracks from their start, not generalization to new "
        "pedestrians.",
        "- Start speeds (the start state) vs. walking speeds (mean over the predicted part), m/s: "
        + "; ".join(f"{g} {_span(a, b)} vs {_span(c, d)}" for g, (a, b, c, d) in speeds.items())
        + ". Most pedestrians start from (near) rest, which is why constant velocity from the start state is a "
        "weak baseline here.",
        "- The speed column (km/h) is not used: velocities are backward differences of the positions.", "",
        "## Summary of the numbers", "",
        f"- Overall ADE / FDE [m]: MAIRL {pooled['mairl']['ade'].mean():.2f} / {pooled['mairl']['fde'].mean():.2f}, "
        f"MaxEnt {pooled['maxent']['ade'].mean():.2f} / {pooled['maxent']['fde'].mean():.2f}, constant velocity "
        f"{pooled['cv']['ade'].mean():.2f} / {pooled['cv']['fde'].mean():.2f}. MAIRL has the lower ADE in "
        f"{wins('ade')} of {len(cats)} categories and the lower FDE in {wins('fde')} of {len(cats)}.",
        f"- Training fit, mean negative log-likelihood per demonstrated action (MAIRL vs MaxEnt): {nll}.",
        "- The proximity weights are weakly identified: nobody in these re-timed demos reacts to the others, so the "
        "demonstrated-action likelihood barely depends on them, and fits of about equal training likelihood "
        "(within a few thousandths of a nat per action) differ in them and in their predictions. "
        + ("Rerun with `--mairl-init unit` (MAIRL from unit weights, "
           f"{cfg.iterations} sweeps) for a second such fit." if cfg.mairl_init == "maxent" else
           "This run started MAIRL from unit weights; the default starts it from the MaxEnt weights."),
        *_variant_lines(run, variant),
        "- Published Speedway numbers (MAIRL paper: MAIRL 0.26 / 0.60, MaxEnt 0.40 / 0.80) are not comparable: the "
        "paper's code reads the km/h speed column as m/s and its protocol differs.", "",
        table,
    ])


def _variant_lines(run: PaperRun, variant: dict | None) -> list[str]:
    if not variant or run.config.mairl_init != "maxent":
        return []
    ov = variant["overall"]
    nll = ", ".join(f"{name} {c['irl']['mairl']['objective'][-1]:.3f}" for name, c in variant["categories"].items())
    return [f"  Such a run is in `{UNIT_INIT_DIR}/` (`{variant['command']}`): MAIRL {ov['mairl']['ade']:.2f} / "
            f"{ov['mairl']['fde']:.2f} overall (MaxEnt and CV unchanged), training NLL per action {nll}. The default "
            "(MaxEnt start) was chosen for its shorter fit time, not for its test scores."]


def write_outputs(run: PaperRun, out_dir: str | Path, command: str, *, figures: bool = True,
                  extra_timing: dict[str, float] | None = None) -> dict[str, Path]:
    """Write metrics.json, table.md, timing.json, README.md and (unless figures is False) the two figures with
    :func:`mairl.report.write_report`."""
    out = Path(out_dir)
    timing = {"run_seconds": round(run.seconds, 2), "run_cpu_seconds": round(run.cpu_seconds, 2),
              "fit_seconds": {r.category.name: {k: round(v, 2) for k, v in r.fit_seconds.items()}
                              for r in run.categories}} | (extra_timing or {})
    table = table_markdown(run, command)
    variant_path = out / UNIT_INIT_DIR / "metrics.json"
    variant = json.loads(variant_path.read_text()) if variant_path.is_file() else None
    drawings = {"rmse_cdf.png": lambda path: plot_rmse_cdf(run, path),
                "qualitative.png": lambda path: plot_qualitative(run, path)}
    return write_report(out, command=command, versions={"mairl": __version__},
                        document=metrics_document(run, command), table=table,
                        files={"timing.json": json.dumps(timing, indent=2) + "\n",
                               "README.md": readme_markdown(run, command, table[table.index("## Headline"):],
                                                            variant)},
                        figures=drawings if figures else None)


_CLI_FLAGS = (("--horizon", "horizon"), ("--stride", "stride"), ("--seed", "seed"), ("--iterations", "iterations"),
              ("--mairl-init", "mairl_init"), ("--mairl-iterations", "mairl_iterations"),
              ("--objective", "objective"), ("--fit-demos", "fit_demos"))
"""CLI options that override :class:`PaperConfig` fields (flag, field)."""


def paper_command(args) -> str:
    """The canonical command line of a run (written into the outputs)."""
    parts = ["python", "experiments/paper.py", "--data-dir", str(args.data_dir), "--out", str(args.out)]
    defaults = PaperConfig()
    for flag, name in _CLI_FLAGS:
        value = getattr(args, name, None)
        if value is not None and value != getattr(defaults, name):
            parts += [flag, str(value)]
    if getattr(args, "no_oracle", False):
        parts.append("--no-oracle")
    return shlex.join(parts)


def config_from_args(args) -> PaperConfig:
    """PaperConfig with the CLI's overrides (None = the default)."""
    kw = {name: getattr(args, name) for _, name in _CLI_FLAGS if getattr(args, name, None) is not None}
    return PaperConfig(**kw)


def build_parser() -> argparse.ArgumentParser:
    """The experiment's options; the defaults (None) are :class:`PaperConfig`'s."""
    positive = int_at_least(1)
    p = argparse.ArgumentParser(
        prog="experiments/paper.py",
        description="The paper's Speedway experiment: build the four categories (triplets of the left/right/up/down "
        "groups, 125 demos of 3 agents each) from paper_tracks.csv, fit MAIRL and single-agent MaxEnt IRL on 60% of "
        "each category's demos and score ADE/FDE on the other 40%. Writes OUT/metrics.json, table.md, timing.json, "
        "README.md and figures.",
    )
    p.add_argument("--data-dir", type=Path, default=None,
                   help="the speedway folder holding paper_tracks.csv (default: $SOCNAV_DATA/speedway)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--horizon", type=int_at_least(2), default=None, help="predicted steps (default 18 = 7.2 s)")
    p.add_argument("--stride", type=positive, default=None, help="frames per game step at 10 Hz (default 4 = 0.4 s)")
    p.add_argument("--seed", type=int_at_least(0), default=None,
                   help="seed of the split and the IRL rollouts (default 0)")
    p.add_argument("--iterations", type=positive, default=None, help="IRL sweeps of MaxEnt (default 3)")
    p.add_argument("--mairl-init", choices=["maxent", "unit"], default=None,
                   help="MAIRL start: the category's MaxEnt weights (default) or unit weights (then --iterations)")
    p.add_argument("--mairl-iterations", type=positive, default=None,
                   help="MAIRL sweeps after the MaxEnt start (default 2)")
    p.add_argument("--objective", choices=["likelihood", "feature_matching"], default=None,
                   help="IRL objective (default likelihood)")
    p.add_argument("--fit-demos", type=positive, default=None,
                   help="fit on a seeded subsample of this many training demos (default: all 75)")
    p.add_argument("--workers", type=positive, default=None, help="processes (default min(2, cores))")
    p.add_argument("--no-oracle", action="store_true", help="skip the oracle-goal upper bound")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the experiment and write the outputs (see the module docstring).

    A user error (no data directory, a bad or missing file, a horizon the tracks are too short for, an --out that
    is a file) is one line on stderr and exit code 2 (``parser.error``).
    """
    parser = build_parser()
    args = parser.parse_args(argv)

    def fail(message: str) -> int:
        parser.error(message)  # exits 2
        return 2

    t0 = time.perf_counter()
    if args.data_dir is None:
        root = os.environ.get("SOCNAV_DATA")
        if not root:
            return fail("give --data-dir (the speedway folder) or set $SOCNAV_DATA")
        args.data_dir = Path(root) / "speedway"
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return fail(f"argument --out: {out} exists and is not a directory")
    blocking = next((q for q in out.parents if q.exists() and not q.is_dir()), None)
    if blocking is not None:
        return fail(f"argument --out: {blocking} is a file, so {out} cannot be created")
    try:
        config = config_from_args(args)
        data = load_paper_tracks(args.data_dir)
        for g in GROUPS:  # fail early, naming the track, when a track is too short for the horizon
            for t in data.tracks[g]:
                resample_track(t, config)
    except (OSError, ValueError) as exc:  # DataError / DataFormatError are ValueErrors
        return fail(str(exc))
    for key, category in enumerate(CATEGORIES):  # an empty training or test set is a data error, not a crash
        n = math.prod(len(data.tracks[g]) for g in category.groups)
        train_idx, test_idx = split_demos(n, config.train_fraction, config.seed, key)
        if not train_idx.size or not test_idx.size:
            return fail(f"{data.source}: category {category.name} has {n} demo(s) ({train_idx.size} to train, "
                        f"{test_idx.size} to test); every group needs more tracks")
    from tqdm import tqdm

    workers = args.workers if args.workers is not None else min(2, os.cpu_count() or 1)
    with tqdm(total=3 * len(CATEGORIES), desc="experiments/paper.py", unit="task", file=sys.stderr,
              disable=True if args.no_progress else None) as bar:
        def tick(label: str) -> None:
            bar.set_postfix_str(label)
            bar.update()

        run = run_paper(data, config, workers=workers, oracle=not args.no_oracle, progress=tick)
    command = paper_command(args)
    paths = write_outputs(run, args.out, command, figures=not args.no_figures,
                          extra_timing={"command_seconds": round(time.perf_counter() - t0, 2), "workers": workers})
    for res in run.categories:
        cells = "  ".join(f"{m} {res.scores[m]['ade'].mean():.2f}/{res.scores[m]['fde'].mean():.2f}" for m in METHODS)
        print(f"{res.category.name:>16s}  ADE/FDE  {cells}")
    cells = "  ".join(f"{m} {_pooled(run, m)['ade'].mean():.2f}/{_pooled(run, m)['fde'].mean():.2f}" for m in METHODS)
    print(f"{'all':>16s}  ADE/FDE  {cells}")
    print(f"wrote {', '.join(str(p) for p in paths.values())} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
