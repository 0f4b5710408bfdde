"""Game-theoretic predictors: ``mairl`` (the joint max-ent game over the agents of a scene) and ``maxent``
(single-agent MaxEnt IRL: each agent plans alone against the others' constant-velocity futures).

Both see only the observed past (:class:`mairl.types.Observation`):

- start state: the fitted track filter's estimate of the present position and velocity
  (:class:`mairl.estimate.TrackFilter`: the MAP double-integrator track through the observed positions, its
  smoothing chosen on the training windows), the velocity times the filter's speed gain kappa;
- goal: the constant-velocity extrapolation of that velocity, p_T + kappa H dt v_T (an oracle goal is never used);
- preferred speed: kappa |v_T|.

Training (``fit``) uses the training windows only: first the track filter, then each window's 12-step future,
started from the same state and goal the predictor would infer from its past, is a demonstration. ``mairl`` learns
the weights with the demonstrated-action likelihood (:func:`mairl.irl.fit_mairl`): one shared weight vector, then
per-agent weights for a sample of training agents, which give the population (a log-normal,
:class:`mairl.population.WeightPopulation`). In prediction the population is the prior of each agent's weights,
adapted online to its observed steps (the MAP weights given the actions it took since the second observed step;
``adapt=False``: the population median for everyone). ``maxent`` learns one shared vector with single-agent
games. The forecast mean is the game's nominal trajectory; its covariance is the propagated max-ent
state covariance, scaled per lead time by factors fitted on the training windows (maximum likelihood).

Scenes with many agents are split into games of at most ``max_game_size`` agents: agents closer than
``group_radius`` are linked, and connected groups are cut greedily, nearest first (:mod:`mairl.grouping`).
Companions (close, with nearly equal velocities) do not avoid each other: people walking together keep their spacing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from mairl.dynamics import DoubleIntegrator, constant_velocity_rollout
from mairl.estimate import TrackFilter, track_frames
from mairl.features import DEFAULT_FEATURES, FeatureParams
from mairl.grouping import GroupSplit, group_neighbours
from mairl.irl import Demonstration, IRLConfig, adapt_weights, fit_mairl, single_agent_demo
from mairl.policy import propagate_moments_batch
from mairl.population import WeightPopulation, load_default_population, shipped_weights_path
from mairl.solver import Game, GameSolverConfig, solve_games
from mairl.types import GaussianForecast, Observation, Window

__all__ = ["GamePredictor", "GamePredictorConfig", "infer_start"]


@dataclass(frozen=True)
class GamePredictorConfig:
    """Settings of the game predictors."""

    heading_steps: int = 1
    """Goal heading: mean of the last this many backward-difference velocities (1: the last one; on the ETH/UCY
    training splits constant velocity from means of 2-4 steps was worse than from the last step)."""
    min_speed: float = 0.0
    """Floor of the preferred speed [m/s] (a floor above 0 makes standing agents walk off: on the Speedway
    training windows 0.1 m/s cost 0.04 m ADE)."""
    radius: float = 0.25
    """Pedestrian disc radius [m]."""
    terminal_goal_scale: float = 100.0
    """Weight of the goal feature at the end of the horizon, in stage steps. Large (100 rather than 5 or 20)
    because the stage goal term pulls agents ahead of the goal's constant-velocity schedule; chosen on the
    development split of ``experiments/dev_predict.py`` (files no protocol tests on)."""
    companion_distance: float = 1.5
    """Agents closer than this [m] whose velocities differ by less than ``companion_speed`` walk together: they
    do not avoid each other (pair weight 0). 0 disables."""
    companion_speed: float = 0.3
    """Velocity difference [m/s] below which nearby agents count as companions."""
    proximity_rate: float = 0.2
    """Rate a [1/m] of the proximity kernel (a d + 1)^-10 (0.2: the paper's)."""
    max_game_size: int = 5
    """At most this many agents share one game."""
    group_radius: float = 4.0
    """Agents closer than this [m] at the present are linked into one game (maxent: obstacles considered)."""
    group_split: GroupSplit = GroupSplit.NEAREST_FIRST
    """How a linked group larger than ``max_game_size`` is cut (:func:`mairl.grouping.group_neighbours`)."""
    solver: GameSolverConfig = field(default_factory=lambda: GameSolverConfig(tol=1e-2, max_iterations=30))
    """Game solver settings for prediction."""
    fit_windows: int = 100
    """Training windows (a seeded subsample) used to learn the shared weights."""
    fit_agents: int = 20
    """Training agents whose own weights are estimated for the population (mairl only)."""
    calibration_windows: int = 100
    """Training windows used to fit the per-lead-time covariance scales."""
    seed: int = 0
    """Seed of the training subsamples."""
    static_speed: float = 0.1
    """Agents slower than this [m/s] count as standing: their covariance is scaled isotropically, that of moving
    agents along and across their track (as for ``cv``)."""
    track_gain: str = "lsq"
    """How the track filter's speed gain is fitted: "lsq" (least squares) or "ade" (mean displacement error);
    chosen on the development split of ``experiments/dev_predict.py``."""
    fit_track: bool = True
    """Fit the state estimate's smoothing and speed gain (:class:`mairl.estimate.TrackFilter`) on the training
    windows; False keeps the raw last-step estimate with gain 1."""
    train_goals: str = "heading"
    """Goals of the training demonstrations: "heading" (inferred from the past exactly as in prediction) or
    "endpoint" (each window's last position: the agents' real destinations, for weights that drive simulated
    pedestrians toward given goals). Prediction always infers goals from the past."""
    adapt: bool = True
    """mairl: adapt the population online to each agent's observed past. Every agent's weights are then the
    maximum a posteriori estimate (prior: the fitted population) from the actions of its observed steps, played
    as a one-agent game from the second observed step with its goal inferred as in prediction and its neighbours
    on their observed paths (:func:`mairl.irl.adapt_weights`); off: every agent plays with the population
    median. On the development split of ``experiments/dev_predict.py`` it lowers the NLL and minADE/minFDE@20 on all
    three sets and moves ADE / FDE by at most 0.002 m."""
    adapt_iterations: int = 10
    """L-BFGS-B iterations of the online adaptation."""
    irl: IRLConfig = field(default_factory=lambda: IRLConfig(
        objective="likelihood", max_iterations=4, exact_sweeps=0, warm_start_sweeps=4, num_samples=16,
        block_iterations=4, solver=GameSolverConfig(tol=1e-3, max_iterations=50)))
    """Inverse RL settings used by fit."""


SHIPPED_CONFIG = GamePredictorConfig(min_speed=0.1, terminal_goal_scale=5.0, companion_distance=0.0, fit_track=False,
                                     adapt=False)
"""The settings ``mairl/weights/speedway_dense.json`` was fitted with (its provenance records the whole config;
the raw last-step state estimate, as before the track filter existed). ``mairl fit --settings shipped``."""


def infer_start(obs: Observation, horizon: int, cfg: GamePredictorConfig, track: TrackFilter | None = None):
    """x0 (N, 4), goals (N, 2) and preferred speeds (N,) from the observed past only.

    The present state is ``track``'s estimate (default: the raw last position and backward difference). The goal
    extrapolates the heading velocity (the estimate, or with the raw estimate the mean of the last
    ``heading_steps`` differences) by kappa H dt; the preferred speed is kappa times its speed.
    """
    track = track or TrackFilter()
    pos, vel = track.state(obs)
    head = vel
    if track.smoothing is None and cfg.heading_steps > 1:
        k = min(cfg.heading_steps, obs.n_steps - 1)
        head = obs.velocity[:, -k:].mean(axis=1)  # (N, 2)
    head = track.speed_gain * head
    x0 = np.concatenate([pos, track.speed_gain * vel], axis=-1)
    goals = pos + horizon * obs.dt * head
    return x0, goals, np.maximum(np.linalg.norm(head, axis=-1), cfg.min_speed)


def companion_pair_weights(x0: np.ndarray, cfg: GamePredictorConfig) -> np.ndarray:
    """(N, N) proximity pair weights from present states x0 (N, 4): 0 between companions (closer than
    ``companion_distance`` and moving with velocities differing by less than ``companion_speed``: people walking
    together keep their spacing rather than avoid each other), 1 between all other pairs, 0 on the diagonal."""
    dp = np.linalg.norm(x0[:, None, :2] - x0[None, :, :2], axis=-1)
    dv = np.linalg.norm(x0[:, None, 2:] - x0[None, :, 2:], axis=-1)
    companions = (dp < cfg.companion_distance) & (dv < cfg.companion_speed)
    w = np.where(companions, 0.0, 1.0)
    np.fill_diagonal(w, 0.0)
    return w


def ml_scale_terms(resid: np.ndarray, cov: np.ndarray, frame: np.ndarray):
    """Per-sample terms of the maximum-likelihood scales of forecast covariances.

    resid (N, H, 2): truth minus forecast mean; cov (N, H, 2, 2): forecast covariance; frame (N, 2, 2): rows
    [along; across] of each agent's track frame. Returns (N, H) arrays: r_a^2 / C_aa and r_c^2 / C_cc of the
    residual components in the track frame (the ML estimates of along- and across-track scales are their means)
    and r^T C^-1 r / 2 (that of an isotropic scale)."""
    r = np.einsum("nij,nhj->nhi", frame, resid)  # (N, H, 2) residual in the track frame
    c = np.einsum("nij,nhjk,nlk->nhil", frame, cov, frame)  # (N, H, 2, 2)
    iso = np.einsum("nhi,nhij,nhj->nh", r, np.linalg.inv(c), r) / 2.0
    return r[..., 0] ** 2 / c[..., 0, 0], r[..., 1] ** 2 / c[..., 1, 1], iso


def ls_displacement_gains(displacement: np.ndarray, realized: np.ndarray) -> np.ndarray:
    """Least-squares gains (H,) of forecast displacements: g_h = sum d . r / sum |d|^2 over the samples, d the
    forecast mean minus the present position and r the realized position minus the present position (N, H, 2)
    [m]; the gain of a lead without any displacement is 1. p + g_h d is the best scaled forecast of p + r in the
    squared error."""
    num = np.einsum("nhi,nhi->h", displacement, realized)
    den = np.einsum("nhi,nhi->h", displacement, displacement)
    return np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0), 1.0)


def pooled_ml_scales(along: list, across: list, standing: list, pooled: list) -> np.ndarray:
    """(3, H) scales from lists of (M_i, H) :func:`ml_scale_terms`: the mean along- and across-track terms of
    moving agents (rows 0, 1) and the mean isotropic term of standing agents (row 2). A row without samples falls
    back to the mean isotropic term of all agents (``pooled``)."""
    iso = np.concatenate(pooled).mean(axis=0)

    def row(parts):
        x = np.concatenate(parts)
        return x.mean(axis=0) if x.shape[0] else iso

    return np.stack([row(along), row(across), row(standing)])


def _demo_arrays(x0: np.ndarray, future: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """States (H+1, N, 4) and controls (H, N, 2) of agents starting at x0 (N, 4) and then at positions future
    (N, H, 2): velocities are forward differences from the start position, the start velocity is x0's."""
    full = np.concatenate([x0[:, None, :2], future], axis=1)  # (N, H+1, 2)
    vel = np.concatenate([x0[:, None, 2:], np.diff(full, axis=1) / dt], axis=1)  # (N, H+1, 2)
    states = np.concatenate([full, vel], axis=-1).transpose(1, 0, 2)
    controls = np.diff(vel, axis=1).transpose(1, 0, 2) / dt
    return states, controls


@dataclass(frozen=True, eq=False)
class GamePredictor:
    """The ``mairl`` (joint=True) or ``maxent`` (joint=False) predictor; see the module docstring.

    weights: (F,) weights used for every agent (the population median for mairl); None until fitted.
    population: mairl's fitted weight population (None for maxent).
    cov_scale: (3, H_fit) per-lead-time scales of the forecast covariance (along-track and across-track for
        moving agents, isotropic for standing ones), or (H_fit,) isotropic scales; None until fitted.
    track: the state estimate (fitted by ``fit``; None: the raw last-step estimate).
    mean_gain: (H_fit,) per-lead-time gains of the forecast mean's displacement from the present position (the
        mean is p + g_h (mu_h - p)), or None (1: the game's nominal trajectory as it is). Only the simulator
        calibration sets them (``with_default_weights``); ``fit`` does not.
    """

    joint: bool = True
    config: GamePredictorConfig = field(default_factory=GamePredictorConfig)
    weights: np.ndarray | None = None
    population: WeightPopulation | None = None
    cov_scale: np.ndarray | None = None
    track: TrackFilter | None = None
    mean_gain: np.ndarray | None = None
    name: ClassVar[str] = "game"

    @property
    def fitted(self) -> bool:
        return self.weights is not None and self.cov_scale is not None

    # -- the games of one scene ---------------------------------------------------------------------------
    def _games(self, obs: Observation, horizon: int, weights: np.ndarray, goals: np.ndarray | None = None):
        """[(agent indices, Game, x0 (n,), theta (k, F))] covering every agent once; ``goals`` (N, 2) [m]
        replaces the inferred goals (None: infer them from the past)."""
        cfg = self.config
        x0, inferred, vpref = infer_start(obs, horizon, cfg, self.track)
        goals = inferred if goals is None else np.asarray(goals, dtype=float)
        out = []
        if self.joint:
            adapt = cfg.adapt and self.population is not None and obs.n_steps >= 4
            theta = self.adapted_weights(obs, weights) if adapt else np.tile(weights, (obs.n_agents, 1))
            for g in self._groups(obs.position):
                game = self._game(obs.dt, horizon, x0[g], goals[g], vpref[g])
                out.append((g, game, x0[g].reshape(-1), theta[g]))
            return out
        steps = np.arange(horizon + 1) * obs.dt
        cv = constant_velocity_rollout(obs.position, x0[:, 2:], steps).transpose(1, 0, 2)  # (H+1, N, 2)
        for i in range(obs.n_agents):
            game = self._single_agent_game(obs.dt, horizon, i, goals, vpref, cv, self._near(obs.position, i))
            out.append((np.array([i]), game, x0[i], weights[None]))
        return out

    def _groups(self, positions: np.ndarray) -> list[np.ndarray]:
        """The games' agent indices (ascending) for present positions (N, 2) [m]: agents within ``group_radius``
        linked, at most ``max_game_size`` per game, cut as ``group_split`` says; every agent once."""
        cfg = self.config
        return [g.members for g in group_neighbours(positions, cfg.group_radius, cfg.max_game_size,
                                                    split=cfg.group_split)]

    def _near(self, positions: np.ndarray, i: int) -> np.ndarray:
        """Indices of the agents other than i within 2 ``group_radius`` of agent i (positions (N, 2))."""
        near = np.linalg.norm(positions - positions[i], axis=-1) < 2 * self.config.group_radius
        return np.flatnonzero(near & (np.arange(positions.shape[0]) != i))

    def _single_agent_game(self, dt: float, horizon: int, i: int, goals: np.ndarray, vpref: np.ndarray,
                           paths: np.ndarray, others: np.ndarray) -> Game:
        """Agent i's one-player game toward goals[i] at vpref[i], agents ``others`` as obstacles moving along
        paths (H+1, N, 2)."""
        cfg = self.config
        params = FeatureParams.create(goals[i:i + 1], vpref[i:i + 1], cfg.radius,
                                      obstacles=paths[:, others] if others.size else None, obstacle_radii=cfg.radius,
                                      proximity_rate=cfg.proximity_rate)
        return Game(DoubleIntegrator(dt), horizon, params, DEFAULT_FEATURES, cfg.terminal_goal_scale)

    def _game(self, dt: float, horizon: int, x0: np.ndarray, goals: np.ndarray, vpref: np.ndarray) -> Game:
        """The joint game of agents starting at x0 (k, 4) toward goals (k, 2) at preferred speeds (k,)."""
        cfg = self.config
        return Game.create(dt, horizon, goals, vpref, cfg.radius, pair_weights=companion_pair_weights(x0, cfg),
                           terminal_goal_scale=cfg.terminal_goal_scale, proximity_rate=cfg.proximity_rate)

    def past_demonstrations(self, obs: Observation) -> list[Demonstration]:
        """The observed past of every agent as a one-agent demonstration (role = agent index): its game runs from
        the second observed step to the present (T_obs - 2 steps), started and aimed as prediction would start
        and aim from the first two steps (raw estimate with the speed gain), the other nearby agents obstacles on
        their observed paths (companions excepted)."""
        xy = obs.xy  # (N, T, 2)
        track = TrackFilter(smoothing=None, speed_gain=(self.track or TrackFilter()).speed_gain)
        horizon = obs.n_steps - 2
        x0, goals, vpref = infer_start(Observation(xy[:, :2], obs.dt, obs.agent), horizon, self.config, track)
        states, controls = _demo_arrays(x0, xy[:, 2:], obs.dt)
        paths = xy[:, 1:].transpose(1, 0, 2)  # (T-1, N, 2)
        pair = companion_pair_weights(x0, self.config)
        out = []
        for i in range(obs.n_agents):
            others = np.intersect1d(self._near(obs.position, i), np.flatnonzero(pair[i] > 0))
            game = self._single_agent_game(obs.dt, horizon, i, goals, vpref, paths, others)
            out.append(Demonstration(game, states[:, i:i + 1], controls[:, i:i + 1], np.array([i])))
        return out

    def adapted_weights(self, obs: Observation, weights: np.ndarray) -> np.ndarray:
        """(N, F) every agent's MAP weights from its observed past (:meth:`past_demonstrations`), the population
        as prior, starting from ``weights`` (:func:`mairl.irl.adapt_weights`)."""
        start = np.tile(weights, (obs.n_agents, 1))
        return adapt_weights(self.past_demonstrations(obs), self.population, start,
                             replace(self.config.irl, solver=self.config.solver), self.config.adapt_iterations)

    def _raw_forecast(self, obs: Observation, horizon: int, weights: np.ndarray, goals: np.ndarray | None = None):
        """Mean (N, H, 2) and unscaled covariance (N, H, 2, 2) of the games' policies (goals: see _games)."""
        n = obs.n_agents
        mean = np.empty((n, horizon, 2))
        cov = np.empty((n, horizon, 2, 2))
        games = self._games(obs, horizon, weights, goals)
        sols = solve_games([g[1] for g in games], [g[2] for g in games], [g[3] for g in games], self.config.solver)
        by_size: dict[int, list[int]] = {}
        for j, (idx, _, _, _) in enumerate(games):
            by_size.setdefault(len(idx), []).append(j)
        for k, js in by_size.items():  # the policies' moments (mairl.policy.propagate_moments), by game size
            pols = [sols[j].policy() for j in js]
            mu, cv = propagate_moments_batch(np.stack([p.K for p in pols]), np.stack([p.k for p in pols]),
                                             np.stack([p.Sigma for p in pols]), pols[0].A[0], pols[0].B[0],
                                             np.stack([games[j][2] for j in js]))
            ar = np.arange(k)
            for q, j in enumerate(js):
                idx = games[j][0]
                mean[idx] = mu[q, 1:].reshape(horizon, k, 4)[:, :, :2].transpose(1, 0, 2)
                c = cv[q, 1:].reshape(horizon, k, 4, k, 4)
                cov[idx] = c[:, ar, :2, ar, :2]  # (k, H, 2, 2): non-adjacent indices go first
        return mean, cov

    # -- the Predictor protocol --------------------------------------------------------------------------
    def fit(self, train: Sequence[Window]) -> GamePredictor:
        """Learn weights (and for mairl the population) and the covariance scales on training windows only."""
        if not train:
            raise ValueError(f"{self.name}.fit: no training windows")
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)
        model = replace(self, track=TrackFilter.fit(train, gain=cfg.track_gain) if cfg.fit_track else TrackFilter())
        pick = np.sort(rng.choice(len(train), size=min(cfg.fit_windows, len(train)), replace=False))
        demos = [d for i in pick for d in model._demos(train[int(i)])]
        shared = fit_mairl(demos, num_roles=1, config=cfg.irl).weights[0]
        population = None
        weights = shared
        if model.joint and cfg.fit_agents > 0:
            per_agent = model._per_agent_weights(train, shared, rng)
            population = WeightPopulation.fit(np.vstack([shared[None], per_agent]), DEFAULT_FEATURES,
                                              provenance={"fitted_on": "training windows", "agents":
                                                          int(per_agent.shape[0])})
            weights = population.median
        fitted = replace(model, weights=weights, population=population, cov_scale=np.ones(1))
        return replace(fitted, cov_scale=fitted._fit_cov_scale(train, rng))

    def _demos(self, w: Window) -> list[Demonstration]:
        """Demonstrations of a training window's future, started as prediction would start."""
        obs = w.observation
        horizon = w.n_pred
        demos = []
        x0, _, _ = infer_start(obs, horizon, self.config, self.track)
        states, controls = _demo_arrays(x0, w.future, w.dt)
        joint = replace(self, joint=True, config=replace(self.config, adapt=False))
        for idx, game, _, _ in joint._games(obs, horizon, np.ones(len(DEFAULT_FEATURES))):
            if self.config.train_goals == "endpoint":
                p = game.params
                game = Game(game.dynamics, game.horizon, FeatureParams.create(
                    w.future[idx, -1], p.v_pref, p.radii, p.pair_weights, proximity_rate=p.proximity_rate),
                    game.features, game.terminal_goal_scale)
            demo = Demonstration(game, states[:, idx], controls[:, idx], np.zeros(len(idx), int))
            if self.joint:
                demos.append(demo)
            else:
                demos.extend(single_agent_demo(demo, i) for i in range(len(idx)))
        return demos

    def _per_agent_weights(self, train: Sequence[Window], shared: np.ndarray, rng) -> np.ndarray:
        """Weights of a sample of individual training agents (role 1), the others held at ``shared``."""
        by_agent: dict[tuple, list[int]] = {}
        for k, w in enumerate(train):
            for a in w.agent:
                by_agent.setdefault((w.source, int(a)), []).append(k)
        keys = sorted(by_agent)
        chosen = rng.choice(len(keys), size=min(self.config.fit_agents, len(keys)), replace=False)
        cfg = replace(self.config.irl, max_iterations=3, warm_start_sweeps=0)
        out = []
        for c in np.sort(chosen):
            _, agent = keys[int(c)]
            ks = by_agent[keys[int(c)]]
            ks = [ks[j] for j in np.linspace(0, len(ks) - 1, min(4, len(ks))).astype(int)]
            own = []
            for k in ks:
                w = train[k]
                groups = self._groups(w.observation.position)
                i = int(np.flatnonzero(w.agent == agent)[0])
                for g, d in zip(groups, replace(self, joint=True)._demos(w), strict=True):
                    if i in g:
                        own.append(Demonstration(d.game, d.states, d.controls, (g == i).astype(int)))
            res = fit_mairl(own, num_roles=2, init_weights=np.vstack([shared, shared]), config=cfg,
                            fixed_roles=(0,))
            out.append(res.weights[1])
        return np.array(out)

    def _track_frames(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """Rows [along; across] (N, 2, 2) of each agent's track frame (:func:`mairl.estimate.track_frames` of the
        estimated velocity) and a (N,) mask of moving agents (estimated speed >= ``static_speed``)."""
        _, vel = (self.track or TrackFilter()).state(obs)
        return np.stack(track_frames(vel), axis=1), np.linalg.norm(vel, axis=-1) >= self.config.static_speed

    def _fit_cov_scale(self, train: Sequence[Window], rng) -> np.ndarray:
        """Per-lead-time scales (3, H) of the game covariance, fitted by maximum likelihood on training windows
        (:func:`ml_scale_terms`, :func:`pooled_ml_scales`)."""
        pick = np.sort(rng.choice(len(train), size=min(self.config.calibration_windows, len(train)),
                                  replace=False))
        ra, rc, rs, riso = [], [], [], []
        for k in pick:
            w = train[int(k)]
            mean, cov = self._raw_forecast(w.observation, w.n_pred, self.weights)
            frame, moving = self._track_frames(w.observation)
            along, across, iso = ml_scale_terms(w.future - mean, cov + 1e-6 * np.eye(2), frame)
            ra.append(along[moving])
            rc.append(across[moving])
            rs.append(iso[~moving])
            riso.append(iso)
        return pooled_ml_scales(ra, rc, rs, riso)

    def _scaled_cov(self, obs: Observation, cov: np.ndarray, horizon: int) -> np.ndarray:
        """The game covariance (N, H, 2, 2) with the fitted scales applied (1-D scales: isotropic, per lead)."""
        scale = np.atleast_2d(np.asarray(self.cov_scale, dtype=float))  # (1 or 3, H_fit)
        if scale.shape[1] < horizon:  # beyond the fitted lead times keep the last scale
            scale = np.concatenate([scale, np.repeat(scale[:, -1:], horizon - scale.shape[1], axis=1)], axis=1)
        scale = scale[:, :horizon]
        if scale.shape[0] == 1:
            return cov * scale[0][None, :, None, None]
        frame, moving = self._track_frames(obs)
        d = np.sqrt(scale[:2].T)  # (H, 2): along, across
        c = np.einsum("nij,nhjk,nlk->nhil", frame, cov, frame) * d[None, :, :, None] * d[None, :, None, :]
        out = np.einsum("nji,nhjk,nkl->nhil", frame, c, frame)  # back to x, y
        out[~moving] = cov[~moving] * scale[2][None, :, None, None]
        return out

    def _gained_mean(self, obs: Observation, mean: np.ndarray, horizon: int) -> np.ndarray:
        """The forecast mean (N, H, 2) with ``mean_gain`` applied to its displacement from the present position
        (beyond the fitted lead times the last gain); unchanged without gains."""
        if self.mean_gain is None:
            return mean
        g = np.asarray(self.mean_gain, dtype=float).reshape(-1)
        g = np.concatenate([g, np.repeat(g[-1:], max(horizon - g.size, 0))])[:horizon]  # (H,)
        present = obs.xy[:, -1][:, None, :]  # (N, 1, 2)
        return present + g[None, :, None] * (mean - present)

    def predict(self, observation: Observation, horizon: int, rng: np.random.Generator) -> GaussianForecast:
        """Forecast every agent of the scene for ``horizon`` steps (deterministic; rng unused)."""
        del rng
        if not self.fitted:
            raise RuntimeError(f"{self.name}.predict: call fit(train_windows) first")
        observation.require_finite()
        mean, cov = self._raw_forecast(observation, horizon, self.weights)
        cov = self._scaled_cov(observation, cov, horizon) + 1e-4 * np.eye(2)
        return GaussianForecast(mean=self._gained_mean(observation, mean, horizon), cov=cov, dt=observation.dt)

    def goal_hypothesis(self, observation: Observation, horizon: int, bearing_goals: np.ndarray) -> np.ndarray:
        """(N, 2) goals [m] of a goal hypothesis in this game's convention: at the distance of the inferred goal
        (kappa |v| H dt from the present position, the constant-velocity schedule the weights were fitted with),
        in the direction of bearing_goals (N, 2) [m]; agents without a direction (at their bearing goal, or
        standing) keep the inferred goal."""
        x0, inferred, _ = infer_start(observation, horizon, self.config, self.track)
        pos = x0[:, :2]
        reach = np.linalg.norm(inferred - pos, axis=-1)  # (N,)
        d = np.asarray(bearing_goals, dtype=float) - pos
        dist = np.linalg.norm(d, axis=-1)
        ok = (dist > 1e-6) & (reach > 1e-6)
        out = inferred.copy()
        out[ok] = pos[ok] + d[ok] * (reach[ok] / dist[ok])[:, None]
        return out

    def predict_toward(self, observation: Observation, horizon: int, rng: np.random.Generator,
                       goals: np.ndarray) -> GaussianForecast:
        """The forecast with every agent's goal set to goals (N, 2) [m] instead of the inferred one (one goal
        hypothesis of a mixture; :meth:`goal_hypothesis` places a scene goal in this game's convention)."""
        del rng
        if not self.fitted:
            raise RuntimeError(f"{self.name}.predict: call fit(train_windows) first")
        observation.require_finite()
        goals = np.asarray(goals, dtype=float)
        if goals.shape != (observation.n_agents, 2) or not np.all(np.isfinite(goals)):
            raise ValueError(f"{self.name}.predict_toward: goals must be finite with shape "
                             f"({observation.n_agents}, 2), got {goals.shape}")
        mean, cov = self._raw_forecast(observation, horizon, self.weights, goals)
        cov = self._scaled_cov(observation, cov, horizon) + 1e-4 * np.eye(2)
        return GaussianForecast(mean=self._gained_mean(observation, mean, horizon), cov=cov, dt=observation.dt)

    @classmethod
    def with_default_weights(cls, config: GamePredictorConfig | None = None,
                             calibration: str = "simulated") -> GamePredictor:
        """A fitted predictor from the package's shipped weights (population median and covariance scales).

        The default config is :data:`SHIPPED_CONFIG`, the settings the shipped weights were fitted with. The
        state estimate is the raw one (simulated positions carry no tracking noise).

        calibration: which per-lead-time covariance scales of the weights file's provenance to use.
        "simulated" (default): ``sim_cov_scale``, fitted (same maximum-likelihood estimator as ``fit``) on
        socnav episodes of the MAIRL game crowd driven by these weights (falls back to ``cov_scale`` when the file
        has none); "recorded": ``cov_scale``, fitted on the real training windows by ``mairl fit`` (they absorb
        what the game does not model in real tracks: tracking noise, scooters and cyclists at 2-2.5 m/s in the
        dense Speedway recording; in the simulator they make the forecast variances 2-5x too large); "none": the
        game's own max-ent covariance, unscaled. Both fits are of the joint (mairl) forecaster; maxent reuses them.
        With "simulated", the mean too: ``sim_mean_gain`` (per-lead least-squares gains of the forecast's
        displacement, fitted on the same episodes before the covariance scales; see ``mean_gain``), when the file
        has it. The game's nominal trajectory toward a goal extrapolated 4.8 s ahead runs ahead of a walker who
        keeps its speed (the stage goal cost pulls it forward: a lone walker at 1.3 m/s is forecast 1.75 m ahead
        at 1.2 s instead of 1.56), which the simulated crowd's walkers do.
        """
        pop = load_default_population()
        prov = pop.provenance or {}
        if calibration == "simulated":
            scale = prov.get("sim_cov_scale", prov.get("cov_scale", [1.0]))
        elif calibration == "recorded":
            scale = prov.get("cov_scale", [1.0])
        elif calibration == "none":
            scale = [1.0]
        else:
            raise ValueError(f"with_default_weights: calibration must be 'simulated', 'recorded' or 'none', "
                             f"got {calibration!r}")
        scale = np.asarray(scale, dtype=float)
        gain = prov.get("sim_mean_gain") if calibration == "simulated" else None
        if gain is not None:
            try:
                gain = np.asarray(gain, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                gain = np.zeros(0)
            if gain.size == 0 or not np.all(np.isfinite(gain)) or np.any(gain <= 0.0):
                raise ValueError(f"{shipped_weights_path()}: provenance.sim_mean_gain must be a non-empty list of "
                                 f"finite positive gains, got {prov.get('sim_mean_gain')!r}")
        return cls(config=config or SHIPPED_CONFIG, weights=pop.median,
                   population=pop if cls.joint else None, cov_scale=scale, track=TrackFilter(),
                   mean_gain=gain)


@dataclass(frozen=True, eq=False)
class MAIRLPredictor(GamePredictor):
    """The joint max-ent game over the agents of the scene (MAIRL weights)."""

    name: ClassVar[str] = "mairl"


@dataclass(frozen=True, eq=False)
class MaxEntPredictor(GamePredictor):
    """Single-agent MaxEnt IRL: every agent alone against the others' constant-velocity futures."""

    joint: bool = False
    name: ClassVar[str] = "maxent"
