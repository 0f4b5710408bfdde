"""``mairl_goals`` (:class:`GoalMixturePredictor`): the joint game played toward scene goals, one game per goal
hypothesis, combined by the goal posterior into a Gaussian-mixture forecast (issue 15).

Inputs (nothing from a window's future):

- the observed past of the scene (:class:`mairl.types.Observation`): start state from the fitted track filter
  (as ``mairl``, but with speed gain 1 by default: ``GoalMixtureConfig.speed_gain``), posterior over goals from
  the observed headings (:class:`mairl.goals.GoalPosterior`);
- a :class:`mairl.predictors.base.SceneContext` when the caller has one (``predict_in_scene``): the recording
  and the rows of its tracks up to the window's last observed frame. Goals are the training goal set of the
  recording's coordinate frame (:func:`mairl.goals.training_goal_sets`) or, where the training data has no track
  in that frame, goals from the same file's tracks that ended before that frame (:func:`mairl.goals.online_goal_set`).
  Without a context (``predict``) only the keep-going hypothesis exists: a K = 1 forecast.

Modes: the keep-going hypothesis (goal straight ahead) and the most probable goals, at most ``max_modes`` in all,
their posterior probabilities renormalized over the kept modes. Mode k of an agent is the goal-directed game toward
its k-th most probable hypothesis (features :data:`mairl.features.goal_direction.GOAL_DIRECTION_FEATURES`): by
default the agents' games are decoupled (no proximity term; the endpoint-trained proximity weight on the ETH/UCY
development split is 4e-4) and every (agent, hypothesis) pair of the scene is solved in one batched iterative-LQ
solve (:func:`solve_decoupled_games`); ``interaction=True`` plays the joint game with proximity per group and
hypothesis instead. A goal closer than the agent can walk in the horizon is moved out along its bearing (track
ends are where people leave the scene, not where they stop). Each mode's covariance is the fitted ``cv`` error
covariance (along/across the last velocity, per lead time) times a scale fitted with the posterior's parameters
(``GoalMixtureConfig.error_scales = 2``: times a two-scale mixture instead, each mode two components with its mean).

Fitting (training windows only): the track filter; ``cv``'s error model; the goal sets; the game weights by the
demonstrated-action likelihood with each training window's true endpoint as goal (endpoint-trained weights,
:func:`mairl.irl.fit_mairl`; the gradient norm of the exact likelihood at the result is recorded in
``fit_report``); then the posterior's parameters and the covariance scale by the mixture's negative
log-likelihood of the futures of a second subsample of training windows, each window seeing goals learned
without its own agents' tracks (``GoalMixtureConfig.selection_goals``), as a test window does. The
most-likely forecast scored as ADE/FDE is the mixture mean
(:meth:`~mairl.types.GaussianMixtureForecast.mixture_mean`): it minimises the expected squared error, and between
two plausible goals it hedges instead of committing to a wrong one (on the development split the top mode is the
keep-going mode for almost every agent and scores no better than it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from mairl.estimate import TrackFilter
from mairl.features.goal_direction import GOAL_DIRECTION_FEATURES
from mairl.goals import (
    GoalPosterior,
    GoalSet,
    TrackHistory,
    frame_key,
    online_goal_set,
    training_goal_set_without,
    training_goal_sets,
)
from mairl.grouping import group_neighbours
from mairl.irl import Demonstration, IRLConfig, action_log_likelihood, fit_mairl
from mairl.predictors.base import SceneContext
from mairl.predictors.cv import ConstantVelocity
from mairl.predictors.game import GamePredictorConfig, _demo_arrays, companion_pair_weights, infer_start
from mairl.solver import Game, GameSolverConfig, solve_game
from mairl.types import GaussianMixtureForecast, Observation, Window

__all__ = ["DECOUPLED_FEATURES", "ERROR_SCALE_BOUNDS", "POSTERIOR_BOUNDS", "POSTERIOR_TOLERANCE",
           "GoalMixtureConfig", "GoalMixturePredictor", "SelectionData", "error_scale_nll", "fit_cov_scale",
           "fit_error_scales", "fit_posterior", "fit_posterior_two_scale", "likelihood_gradient_norm", "mode_goals",
           "posterior_log_weights", "posterior_mean_error", "posterior_nll", "posterior_starts",
           "solve_decoupled_games"]

DECOUPLED_FEATURES: tuple[str, ...] = ("goal_direction", "speed", "effort")
"""Features of the decoupled goal games (``interaction=False``): the goal-direction game without proximity."""


@dataclass(frozen=True)
class GoalMixtureConfig:
    """Settings of ``mairl_goals``."""

    n_goals: int = 12
    """k-means goals per coordinate frame (and per online goal set)."""
    max_modes: int = 5
    """Modes K of the mixture, keep-going included."""
    reach_margin: float = 2.0
    """A goal nearer than (preferred speed x horizon + this) [m] is moved out to that distance along its bearing."""
    speed_gain: float | None = 1.0
    """Speed gain of the modes' start velocity and preferred speed (replaces the track filter's fitted gain; its
    smoothing is kept). 1: the estimated velocity as it is, because the mixture already hedges the direction (on
    the development split 1 beat the fitted least-squares gain on all three sets, e.g. ETH/UCY dev ADE / FDE
    0.449 / 0.989 against 0.460 / 1.001). None: the track filter's fitted gain (as ``mairl``)."""
    pref_speed: str = "present"
    """Preferred speed of every hypothesis: ``present`` (the start speed) or ``mean`` (the mean observed speed
    over the observed steps, times the speed gain)."""
    interaction: bool = False
    """False: the agents' goal games are decoupled (features :data:`DECOUPLED_FEATURES`, no proximity), every
    (agent, hypothesis) solved in one batch (:func:`solve_decoupled_games`); True: the joint game with proximity
    (:data:`GOAL_DIRECTION_FEATURES`) per group and hypothesis. With proximity the endpoint-trained weight of
    proximity is 4e-4 on the development split (against 1.0 for goal_direction and 13 for effort): interaction
    does not move these forecasts, and the joint solves cost 6x more."""
    game: GamePredictorConfig = field(default_factory=GamePredictorConfig)
    """Start state, companions, radius, proximity rate and grouping (as ``mairl``)."""
    solver: GameSolverConfig = field(default_factory=lambda: GameSolverConfig(tol=1e-2, max_iterations=30))
    """Game solver settings for prediction."""
    fit_windows: int = 60
    """Training windows (a seeded subsample) whose futures are the demonstrations of the weights."""
    select_windows: int = 400
    """Training windows (another seeded subsample) on which the posterior and the covariance scale are fitted (on
    the ETH/UCY development split 400 instead of 200 gave ADE / FDE 0.449 / 0.989 against 0.456 / 1.010: the
    posterior's NLL optimum moves with the subsample)."""
    irl: IRLConfig = field(default_factory=lambda: IRLConfig(
        objective="likelihood", max_iterations=30, exact_sweeps=0, warm_start_sweeps=4, num_samples=16,
        block_iterations=8, solver=GameSolverConfig(tol=1e-4, max_iterations=60)))
    """Inverse RL settings of the weights (one shared weight vector, run to convergence)."""
    posterior_objective: str = "nll"
    """What the posterior's parameters minimise on the selection windows: ``nll`` (the mixture NLL of the futures,
    jointly with the covariance scale) or ``ade`` (the mean displacement error of the mixture mean, the point
    forecast; then the covariance scale by the NLL at that posterior)."""
    selection_goals: str = "leave_out"
    """Goals of each selection window (where the posterior is fitted): ``leave_out`` (its frame's training goal
    set learned without the window's own agents' tracks, :func:`mairl.goals.training_goal_set_without`: as a
    test window sees goals) or ``shared`` (the frame's goal set, only the field without its own tracks)."""
    posterior_design: str = "grid"
    """Starts of the posterior fit (:func:`posterior_starts`; its NLL has several local minima): ``grid``, a fixed
    design over the keep-going odds and the two powers, fitted with the exact gradient; ``random``, three fixed
    and ``posterior_starts`` seeded uniform starts with finite differences (the third pass)."""
    posterior_starts: int = 6
    """Seeded random starts of the ``random`` design besides the three fixed ones (on the development split the
    fixed starts alone left ADE varying by 2 % between refits)."""
    seed: int = 0
    """Seed of the subsamples and of k-means."""
    error_scales: int = 1
    """Gaussian scales of each mode's error: 1 (one covariance scale, ``cov_scale``: the default) or 2 (a scale
    mixture: each mode becomes two components with its mean, covariances s_1 C and s_2 C and weights 1 - q, q,
    C cv's covariance; s_1, s_2, q fitted by the mixture NLL of the selection windows' futures with the posterior
    held, :func:`fit_error_scales`). The mixture mean is unchanged. Fifth pass, development split
    (``results/prediction/dev_goals15.md``): NLL better on all three sets and best-of-20 much better on Speedway,
    but ETH/UCY dev best-of-20 worse, so it is not the default."""
    posterior_errors: str = "single"
    """Error model under which the posterior's parameters are fitted: ``single`` (one covariance scale, jointly
    with it) or ``two_scale`` (jointly with a two-scale error mixture, :func:`fit_posterior_two_scale`: the
    heavy-tailed errors of the modes then weigh less in the posterior's fit). With ``two_scale`` the emitted
    forecast still follows ``error_scales``: its one scale (or its two-scale mixture) is refitted with the robust
    posterior held."""

    def __post_init__(self) -> None:
        if self.pref_speed not in ("present", "mean"):
            raise ValueError(f"GoalMixtureConfig.pref_speed must be 'present' or 'mean', got {self.pref_speed!r}")
        if self.posterior_objective not in ("nll", "ade"):
            raise ValueError(f"GoalMixtureConfig.posterior_objective must be 'nll' or 'ade', got "
                             f"{self.posterior_objective!r}")
        if self.posterior_design not in ("grid", "random"):
            raise ValueError(f"GoalMixtureConfig.posterior_design must be 'grid' or 'random', got "
                             f"{self.posterior_design!r}")
        if self.selection_goals not in ("leave_out", "shared"):
            raise ValueError(f"GoalMixtureConfig.selection_goals must be 'leave_out' or 'shared', got "
                             f"{self.selection_goals!r}")
        if self.error_scales not in (1, 2):
            raise ValueError(f"GoalMixtureConfig.error_scales must be 1 or 2, got {self.error_scales!r}")
        if self.posterior_errors not in ("single", "two_scale"):
            raise ValueError(f"GoalMixtureConfig.posterior_errors must be 'single' or 'two_scale', got "
                             f"{self.posterior_errors!r}")
        if self.posterior_errors == "two_scale" and self.posterior_objective != "nll":
            raise ValueError("GoalMixtureConfig.posterior_errors='two_scale' needs posterior_objective='nll'")
        if self.speed_gain is not None and not self.speed_gain > 0:
            raise ValueError(f"GoalMixtureConfig.speed_gain must be positive or None, got {self.speed_gain}")


def mode_goals(pos: np.ndarray, vel: np.ndarray, vpref: np.ndarray, goals: GoalSet, horizon: int, dt: float,
               margin: float) -> np.ndarray:
    """(N, 1 + G, 2) goal of every hypothesis: [keep going, goal 0, ...], from present positions pos (N, 2) [m]
    and heading velocities vel (N, 2) [m/s].

    Keep going: a point straight ahead at the reach distance (with ``goal_direction`` the desired velocity is
    then the present heading at the preferred speed); standing agents: their position. Goals nearer than the
    reach distance vpref H dt + margin are moved out to it along their bearing.
    """
    reach = vpref * horizon * dt + margin  # (N,)
    speed = np.linalg.norm(vel, axis=-1)
    ahead = np.where(speed[:, None] > 1e-9, vel / np.maximum(speed, 1e-9)[:, None], 0.0)
    keep = pos + ahead * reach[:, None]  # (N, 2)
    d = goals.centers[None] - pos[:, None]  # (N, G, 2)
    dist = np.linalg.norm(d, axis=-1)  # (N, G)
    far = np.maximum(dist, reach[:, None]) / np.maximum(dist, 1e-9)
    return np.concatenate([keep[:, None], pos[:, None] + d * far[..., None]], axis=1)


def solve_decoupled_games(dt: float, horizon: int, x0: np.ndarray, goals: np.ndarray, vpref: np.ndarray,
                          theta: np.ndarray, features: tuple[str, ...] = DECOUPLED_FEATURES, tol: float = 1e-3,
                          max_iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Batched Gauss-Newton iterative LQ solve of B independent one-agent games (every (agent, goal hypothesis)
    pair of a scene at once): double integrator, stage cost theta . phi over ``features`` (agent-local features
    only: goal_direction, speed, effort), no terminal scaling.

    x0 (B, 4) start states, goals (B, 2) [m], vpref (B,) [m/s], theta (F,) weights in the order of ``features``.
    Each iteration quadratizes every problem at its nominal trajectory (the features' PSD Gauss-Newton Hessians),
    solves the B Riccati recursions at once and takes the largest step of 1, 1/2, 1/4, ... that lowers each
    problem's cost (per problem). Returns the states (B, T+1, 4) and a (B,) converged mask (the largest state
    change of the last step below ``tol``). For one agent a feedback-Nash game is an optimal control problem, so
    this equals :func:`mairl.solver.solve_game` of each one-agent game (tested).
    """
    from mairl.dynamics import DoubleIntegrator
    from mairl.features import FeatureParams, get_feature

    a1, b1 = DoubleIntegrator(dt).agent_matrices()  # (4, 4), (4, 2)
    n_b, t_h = x0.shape[0], horizon
    # one agent per problem, the problems on a leading batch axis: inputs (..., B, 1, k), constants (B, 1, ...)
    check = FeatureParams.create(goals, vpref, 0.25)
    params = FeatureParams(goals=check.goals[:, None], v_pref=check.v_pref[:, None], radii=check.radii[:, None],
                           pair_weights=np.zeros((n_b, 1, 1)))
    feats = [(get_feature(f), float(w)) for f, w in zip(features, theta, strict=True)]
    if any(f.kind == "state" and f.name not in ("goal_direction", "speed") for f, _ in feats):
        raise ValueError(f"solve_decoupled_games: agent-local features only, got {features}")

    def rollout(u):
        x = np.empty((t_h + 1, n_b, 4))
        x[0] = x0
        for t in range(t_h):
            x[t + 1] = x[t] @ a1.T + u[t] @ b1.T
        return x

    def cost(x, u):
        total = np.zeros(n_b)
        for f, w in feats:
            if w == 0.0:
                continue
            v = f(x[:, :, None] if f.kind == "state" else None, u[:, :, None] if f.kind == "control" else None,
                  params, derivatives=False).value  # (T or T+1, B, 1)
            total += w * v[..., 0].sum(axis=0)
        return total

    u = np.zeros((t_h, n_b, 2))
    x = rollout(u)
    c = cost(x, u)
    converged = np.zeros(n_b, bool)
    for _ in range(max_iterations):
        qx = np.zeros((t_h + 1, n_b, 4))
        qxx = np.zeros((t_h + 1, n_b, 4, 4))
        ru = np.zeros((t_h, n_b, 2))
        ruu = np.zeros((t_h, n_b, 2, 2))
        for f, w in feats:
            if w == 0.0:
                continue
            if f.kind == "state":
                terms = f(x[:, :, None], None, params)
                qx += w * terms.grad_x[:, :, 0, 0]
                qxx += w * terms.hess_local[:, :, 0]
            else:
                terms = f(None, u[:, :, None], params)
                ru += w * terms.grad_u[:, :, 0, 0]
                ruu += w * terms.hess_u[:, :, 0, 0]
        # 1. backward Riccati recursion in deviations (dx, du), every problem at once
        vx, vxx = qx[-1], qxx[-1]
        gain = np.empty((t_h, n_b, 2, 4))
        ff = np.empty((t_h, n_b, 2))
        for t in range(t_h - 1, -1, -1):
            vb = vxx @ b1  # (B, 4, 2)
            quu = ruu[t] + b1.T @ vb  # (B, 2, 2)
            qux = np.swapaxes(vb, -1, -2) @ a1  # (B, 2, 4)
            qu = ru[t] + vx @ b1  # (B, 2)
            qxt = qx[t] + vx @ a1
            qxxt = qxx[t] + a1.T @ vxx @ a1
            inv = np.linalg.inv(quu)
            gain[t] = -inv @ qux
            ff[t] = -np.einsum("bij,bj->bi", inv, qu)
            vx = qxt + np.einsum("bji,bj->bi", gain[t], qu)
            vxx = qxxt + np.swapaxes(qux, -1, -2) @ gain[t]
            vxx = 0.5 * (vxx + np.swapaxes(vxx, -1, -2))
        # 2. forward pass with a per-problem backtracking step
        step = np.ones(n_b)
        best_x, best_u, best_c = x, u, c
        accepted = np.zeros(n_b, bool)
        for _ in range(6):
            xn = np.empty_like(x)
            un = np.empty_like(u)
            xn[0] = x0
            for t in range(t_h):
                un[t] = u[t] + step[:, None] * ff[t] + np.einsum("bij,bj->bi", gain[t], xn[t] - x[t])
                xn[t + 1] = xn[t] @ a1.T + un[t] @ b1.T
            cn = cost(xn, un)
            better = (cn < best_c - 1e-12) & ~accepted
            best_x = np.where(better[None, :, None], xn, best_x)
            best_u = np.where(better[None, :, None], un, best_u)
            best_c = np.where(better, cn, best_c)
            accepted |= better
            if accepted.all():
                break
            step = np.where(accepted, step, 0.5 * step)
        change = np.max(np.abs(best_x - x), axis=(0, 2))  # (B,)
        x, u, c = best_x, best_u, best_c
        converged = change < tol
        if converged.all():
            break
    return x.transpose(1, 0, 2), converged


def likelihood_gradient_norm(demos: Sequence[Demonstration], weights: np.ndarray, solver: GameSolverConfig,
                             step: float = 1e-3) -> tuple[float, np.ndarray]:
    """Norm and (F,) gradient of the exact mean negative log-likelihood per demonstrated action with respect to
    the log-weights, by central differences (every game re-solved at every evaluation)."""
    n_actions = sum(d.game.horizon * d.game.num_agents for d in demos)

    def nll(w):
        total = 0.0
        for d in demos:
            theta = np.tile(w, (d.game.num_agents, 1))
            sol = solve_game(d.game, d.x0, theta, solver)
            total += float(action_log_likelihood(sol, d).sum())
        return -total / n_actions

    grad = np.zeros(weights.shape[0])
    for f in range(weights.shape[0]):
        hi, lo = weights.copy(), weights.copy()
        hi[f] *= np.exp(step)
        lo[f] *= np.exp(-step)
        grad[f] = (nll(hi) - nll(lo)) / (2 * step)
    return float(np.linalg.norm(grad)), grad


@dataclass(frozen=True, eq=False)
class GoalMixturePredictor:
    """The scene-goal mixture predictor; see the module docstring.

    Fields set by ``fit``: track (state estimate), cv (covariance model), weights (F,) of
    GOAL_DIRECTION_FEATURES, goal_sets (frame key -> goals), posterior, cov_scale, fit_report (dict).
    """

    config: GoalMixtureConfig = field(default_factory=GoalMixtureConfig)
    track: TrackFilter | None = None
    cv: ConstantVelocity | None = None
    weights: np.ndarray | None = None
    goal_sets: dict | None = None
    posterior: GoalPosterior | None = None
    cov_scale: float = 1.0
    fit_report: dict | None = None
    error_mix: np.ndarray | None = None
    """(S, 2) rows (weight, scale) of the modes' error scale mixture (``GoalMixtureConfig.error_scales = 2``), weights
    summing to 1; None: one scale, ``cov_scale``."""
    name: ClassVar[str] = "mairl_goals"

    @property
    def fitted(self) -> bool:
        return self.weights is not None and self.posterior is not None

    @property
    def features(self) -> tuple[str, ...]:
        """The features of the goal games (see ``GoalMixtureConfig.interaction``)."""
        return GOAL_DIRECTION_FEATURES if self.config.interaction else DECOUPLED_FEATURES

    # -- goals of a scene -------------------------------------------------------------------------------------
    def scene_goals(self, context: SceneContext | None) -> GoalSet:
        """The goal set for a window: the training goals of its coordinate frame, else online goals from the
        context's tracks that ended before its last observed frame, else none."""
        if context is None:
            return GoalSet.empty()
        key = frame_key(context.source)
        if self.goal_sets and key in self.goal_sets and self.goal_sets[key].n_goals:
            return self.goal_sets[key]
        return online_goal_set(context.history, context.source, context.frame, self.config.n_goals,
                               self.config.seed)

    def _start(self, obs: Observation, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """Start states x0 (N, 4) and preferred speeds (N,) from the observed past (``config.pref_speed``)."""
        x0, _, vpref = infer_start(obs, horizon, self.config.game, self.track)
        if self.config.pref_speed == "mean":
            gain = self.track.speed_gain if self.track is not None else 1.0
            vpref = np.maximum(gain * np.linalg.norm(obs.velocity, axis=-1).mean(axis=1), self.config.game.min_speed)
        return x0, vpref

    # -- the modes --------------------------------------------------------------------------------------------
    def _hypotheses(self, obs: Observation, horizon: int, goals: GoalSet):
        """x0 (N, 4), vpref (N,), hypothesis goals (N, 1 + G, 2)."""
        x0, vpref = self._start(obs, horizon)
        g = mode_goals(x0[:, :2], x0[:, 2:], vpref, goals, horizon, obs.dt, self.config.reach_margin)
        return x0, vpref, g

    def _mode_means(self, obs: Observation, horizon: int, x0: np.ndarray, vpref: np.ndarray, goals: np.ndarray,
                    weights: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """(N, M, H, 2) mean positions of the games toward goals (N, M, 2): game m sends every agent to its goal
        m. active (N, M) bool: a group's game m is solved only if one of its agents has an active mode m (else the
        mode repeats mode 0)."""
        cfg = self.config.game
        n, m = goals.shape[:2]
        out = np.empty((n, m, horizon, 2))
        if not self.config.interaction:
            use = np.ones((n, m), bool) if active is None else active.copy()
            use[:, 0] = True
            ai, ki = np.nonzero(use)
            states, _ = solve_decoupled_games(obs.dt, horizon, x0[ai], goals[ai, ki], vpref[ai], weights,
                                              self.features, tol=self.config.solver.tol * 0.1,
                                              max_iterations=self.config.solver.max_iterations)
            out[:] = 0.0
            out[ai, ki] = states[:, 1:, :2]
            rest = ~use
            out[rest] = np.broadcast_to(out[:, :1], out.shape)[rest]
            return out
        pair = companion_pair_weights(x0, cfg)
        groups = [g.members for g in group_neighbours(obs.position, cfg.group_radius, cfg.max_game_size,
                                                      split=cfg.group_split)]
        for idx in groups:
            theta = np.tile(weights, (len(idx), 1))
            for k in range(m):
                if k > 0 and active is not None and not active[idx, k].any():
                    out[idx, k] = out[idx, 0]
                    continue
                game = Game.create(obs.dt, horizon, goals[idx, k], vpref[idx], cfg.radius,
                                   pair_weights=pair[np.ix_(idx, idx)], features=GOAL_DIRECTION_FEATURES,
                                   terminal_goal_scale=1.0, proximity_rate=cfg.proximity_rate)
                sol = solve_game(game, x0[idx].reshape(-1), theta, self.config.solver)
                out[idx, k] = sol.agent_states[1:, :, :2].transpose(1, 0, 2)
        return out

    def _select(self, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Top-K hypotheses of probabilities (N, 1 + G): indices (N, K) and renormalized weights (N, K)."""
        k = min(self.config.max_modes, probs.shape[1])
        order = np.argsort(-probs, axis=1, kind="stable")[:, :k]
        w = np.take_along_axis(probs, order, axis=1)
        return order, w / w.sum(axis=1, keepdims=True)

    def predict_in_scene(self, observation: Observation, horizon: int, rng: np.random.Generator,
                         context: SceneContext | None) -> GaussianMixtureForecast:
        """The mixture forecast of every agent (deterministic; rng unused)."""
        del rng
        if not self.fitted:
            raise RuntimeError(f"{self.name}.predict: call fit(train_windows) first")
        observation.require_finite()
        assert self.posterior is not None and self.cv is not None and self.weights is not None
        goals = self.scene_goals(context)
        x0, vpref, hyp = self._hypotheses(observation, horizon, goals)
        probs = self.posterior.weights(observation.xy, observation.dt, goals)  # (N, 1 + G)
        order, w = self._select(probs)
        chosen = np.take_along_axis(hyp, order[..., None], axis=1)  # (N, K, 2)
        mean = self._mode_means(observation, horizon, x0, vpref, chosen, self.weights, active=w > 0)
        base = self.cv.predict(observation, horizon, np.random.default_rng(0)).cov  # (N, H, 2, 2)
        k = w.shape[1]
        if self.error_mix is None:
            return GaussianMixtureForecast(w, mean, np.repeat((self.cov_scale * base)[:, None], k, axis=1),
                                           observation.dt)
        q, sc = self.error_mix[:, 0], self.error_mix[:, 1]  # (S,) each
        n, ns = w.shape[0], q.size
        weights = (w[:, :, None] * q[None, None]).reshape(n, k * ns)  # mode k's components k * S .. k * S + S - 1
        means = np.repeat(mean, ns, axis=1)
        cov = (sc[None, None, :, None, None, None] * base[:, None, None]).reshape(n, 1, ns, horizon, 2, 2)
        cov = np.broadcast_to(cov, (n, k, ns, horizon, 2, 2)).reshape(n, k * ns, horizon, 2, 2)
        return GaussianMixtureForecast(weights / weights.sum(axis=1, keepdims=True), means, cov, observation.dt)

    def predict(self, observation: Observation, horizon: int, rng: np.random.Generator
                ) -> GaussianMixtureForecast:
        """Without scene context: the keep-going hypothesis only (K = 1)."""
        return self.predict_in_scene(observation, horizon, rng, None)

    # -- fitting ----------------------------------------------------------------------------------------------
    def _endpoint_demos(self, w: Window) -> list[Demonstration]:
        """The window's future as demonstrations of the goal-directed game, each agent's goal its true endpoint
        moved out as in prediction (:func:`mode_goals`)."""
        obs = w.observation
        cfg = self.config.game
        x0, vpref = self._start(obs, w.n_pred)
        states, controls = _demo_arrays(x0, w.future, w.dt)
        end = GoalSet(w.future[:, -1], np.ones(w.n_agents) / w.n_agents)
        hyp = mode_goals(x0[:, :2], x0[:, 2:], vpref, end, w.n_pred, w.dt, self.config.reach_margin)
        goal = hyp[np.arange(w.n_agents), 1 + np.arange(w.n_agents)]  # (N, 2) each agent's own endpoint
        pair = companion_pair_weights(x0, cfg)
        demos = []
        for g in group_neighbours(obs.position, cfg.group_radius, cfg.max_game_size, split=cfg.group_split):
            idx = g.members
            game = Game.create(w.dt, w.n_pred, goal[idx], vpref[idx], cfg.radius, pair_weights=pair[np.ix_(idx, idx)],
                               features=self.features, terminal_goal_scale=1.0,
                               proximity_rate=cfg.proximity_rate)
            demos.append(Demonstration(game, states[:, idx], controls[:, idx], np.zeros(len(idx), int)))
        return demos

    def fit(self, train: Sequence[Window]) -> GoalMixturePredictor:
        """Fit on training windows only (module docstring)."""
        if not train:
            raise ValueError(f"{self.name}.fit: no training windows")
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)
        gcfg = cfg.game
        track = TrackFilter.fit(train, gain=gcfg.track_gain) if gcfg.fit_track else TrackFilter()
        if cfg.speed_gain is not None:
            track = replace(track, speed_gain=cfg.speed_gain)
        model = replace(self, track=track, cv=ConstantVelocity().fit(train),
                        goal_sets=training_goal_sets(train, cfg.n_goals, cfg.seed))
        pick = np.sort(rng.choice(len(train), size=min(cfg.fit_windows, len(train)), replace=False))
        demos = [d for i in pick for d in model._endpoint_demos(train[int(i)])]
        res = fit_mairl(demos, num_roles=1, config=cfg.irl)
        weights = res.weights[0]
        gnorm, grad = likelihood_gradient_norm(demos, weights, cfg.irl.solver)
        model = replace(model, weights=weights, posterior=GoalPosterior())
        sel = np.sort(rng.choice(len(train), size=min(cfg.select_windows, len(train)), replace=False))
        data = model.selection_data([train[int(i)] for i in sel], train)
        posterior, scale, nll, pgrad, starts = fit_posterior(
            data, cfg.posterior_objective, posterior_starts(cfg.posterior_design, cfg.posterior_starts, cfg.seed),
            exact=cfg.posterior_design == "grid")
        error_mix, mix_report = None, {}
        params = np.array([posterior.kappa, posterior.kappa_last, posterior.prior_power, posterior.dist_power,
                           posterior.keep_bias, posterior.turn_weight, posterior.local_power])
        if cfg.posterior_errors == "two_scale":
            params, robust_mix, robust_nll, robust_grad = fit_posterior_two_scale(params, data, scale)
            posterior = _posterior_from(params)
            scale, nll, scale_grad = fit_cov_scale(params, data)
            pgrad = np.append(robust_grad[:7], scale_grad[7])  # each part at its own objective's optimum
            starts = {**starts, "robust_error_mix": robust_mix.tolist(), "robust_selection_nll": robust_nll,
                      "robust_gradient_norm": float(np.linalg.norm(robust_grad))}
        if cfg.error_scales == 2:
            error_mix, mix_nll_value, mix_grad = fit_error_scales(params, data, scale)
            mix_report = {"error_mix": error_mix.tolist(), "error_mix_selection_nll": mix_nll_value,
                          "error_mix_gradient_norm": float(np.linalg.norm(mix_grad))}
        report = {"weights": dict(zip(self.features, weights.tolist(), strict=True)),
                  "irl_converged": bool(res.converged), "irl_sweeps": int(res.iterations),
                  "irl_mean_nll": float(res.objective[-1]), "gradient_norm": gnorm, "gradient": grad.tolist(),
                  "n_demonstrations": len(demos), "posterior": dataclasses.asdict(posterior),
                  "cov_scale": scale, "selection_nll": nll, "posterior_gradient_norm": float(np.linalg.norm(pgrad)),
                  "posterior_gradient": pgrad.tolist(), **starts, "n_selection_windows": int(sel.size),
                  "goal_sets": {k: int(v.n_goals) for k, v in (model.goal_sets or {}).items()}, **mix_report}
        return replace(model, posterior=posterior, cov_scale=scale, fit_report=report, error_mix=error_mix)

    def selection_goals(self, windows: Sequence[Window], train: Sequence[Window] | None = None) -> list[GoalSet]:
        """The goal set of each selection window (``GoalMixtureConfig.selection_goals``; ``train``: the training
        windows the goal sets were learned from, needed by ``leave_out``)."""
        out = []
        by_key: dict[str, TrackHistory] = {}
        history = TrackHistory.from_windows(train) if train is not None else None
        for w in windows:
            key = frame_key(w.source)
            goals = (self.goal_sets or {}).get(key, GoalSet.empty())
            if self.config.selection_goals == "leave_out" and goals.n_goals and history is not None:
                if key not in by_key:
                    by_key[key] = history.of_frame_key(key)
                out.append(training_goal_set_without(by_key[key], w.source, w.agent, self.config.n_goals,
                                                     self.config.seed))
            else:
                out.append(goals.without_tracks([f"{w.source}|{a}" for a in w.agent]))  # no evidence from them
        return out

    def selection_data(self, windows: Sequence[Window], train: Sequence[Window] | None = None) -> SelectionData:
        """The closed-form inputs of the posterior fit on these windows (:class:`SelectionData`): each window's goals
        are the training goal set of its frame without its own agents' tracks (:meth:`selection_goals`), and the
        games toward every hypothesis are solved once here, so the fit itself costs closed-form scores only."""
        g_max = 1 + max((g.n_goals for g in (self.goal_sets or {}).values()), default=0)
        terms, valid, moving, m2, logdet, resid, win = [], [], [], [], [], [], []
        for i, (w, goals) in enumerate(zip(windows, self.selection_goals(windows, train), strict=True)):
            obs = w.observation
            x0, vpref, hyp = self._hypotheses(obs, w.n_pred, goals)
            means = self._mode_means(obs, w.n_pred, x0, vpref, hyp, self.weights)  # (N, 1 + G, H, 2)
            cov = self.cv.predict(obs, w.n_pred, np.random.default_rng(0)).cov  # (N, H, 2, 2)
            n, g1 = means.shape[:2]
            t = np.zeros((6, n, g_max - 1))
            if goals.n_goals:
                t[:, :, :goals.n_goals] = GoalPosterior().terms(obs.xy, obs.dt, goals)
            ok = np.zeros((n, g_max), bool)
            ok[:, :g1] = True
            e = w.future[:, None] - means  # (N, M, H, 2)
            inv = np.linalg.inv(cov)[:, None]  # (N, 1, H, 2, 2)
            d2 = np.zeros((n, g_max, w.n_pred))
            d2[:, :g1] = np.einsum("nmhi,nmhij,nmhj->nmh", e, inv, e)
            r = np.zeros((n, g_max, w.n_pred, 2))
            r[:, :g1] = e
            resid.append(r)
            terms.append(t)
            valid.append(ok)
            moving.append(np.linalg.norm(obs.xy[:, -1] - obs.xy[:, -2], axis=-1) / obs.dt > GoalPosterior().v_min)
            m2.append(d2)
            logdet.append(np.log(np.linalg.det(cov)))
            win.append(np.full(n, i, np.int64))
        return SelectionData(np.concatenate(terms, axis=1), np.concatenate(valid), np.concatenate(moving),
                             np.concatenate(m2), np.concatenate(logdet), np.concatenate(resid), np.concatenate(win))

    def _select_posterior(self, windows: Sequence[Window], train: Sequence[Window] | None = None
                          ) -> tuple[GoalPosterior, float, float, np.ndarray, dict]:
        """(posterior, covariance scale, mean NLL, projected gradient (8,), multi-start report): the posterior's
        parameters and the log covariance scale that minimise the mixture NLL of the windows' futures
        (:func:`fit_posterior` on :meth:`selection_data`)."""
        cfg = self.config
        return fit_posterior(self.selection_data(windows, train), cfg.posterior_objective,
                             posterior_starts(cfg.posterior_design, cfg.posterior_starts, cfg.seed),
                             exact=cfg.posterior_design == "grid")


@dataclass(frozen=True, eq=False)
class SelectionData:
    """Closed-form inputs of the posterior fit; A agent-windows, M = 1 + G_max hypotheses (keep going first),
    G_max - 1 goal columns (unused ones invalid), H steps.

    Fields:
        terms: (6, A, G_max - 1) the :meth:`mairl.goals.GoalPosterior.terms` of each goal.
        valid: (A, M) the hypothesis exists.
        moving: (A,) the agent's present speed exceeds ``GoalPosterior.v_min`` (standing agents keep going).
        m2: (A, M, H) squared Mahalanobis distance of the truth from each hypothesis' mode under cv's covariance.
        logdet: (A, H) log det of cv's covariance.
        resid: (A, M, H, 2) truth minus each hypothesis' mode mean [m].
        window: (A,) index of each row's window.
    """

    terms: np.ndarray
    valid: np.ndarray
    moving: np.ndarray
    m2: np.ndarray
    logdet: np.ndarray
    resid: np.ndarray
    window: np.ndarray

    def rows(self, windows: np.ndarray) -> SelectionData:
        """The rows of the given window indices (a subsample of the selection windows)."""
        keep = np.isin(self.window, windows)
        return SelectionData(self.terms[:, keep], self.valid[keep], self.moving[keep], self.m2[keep],
                             self.logdet[keep], self.resid[keep], self.window[keep])


POSTERIOR_BOUNDS = ((0.0, 50.0), (0.0, 50.0), (-3.0, 3.0), (-3.0, 3.0), (-10.0, 10.0), (-20.0, 20.0), (0.0, 5.0),
                    (-4.0, 2.0))
"""Box of the posterior fit's parameters (kappa, kappa_last, prior_power, dist_power, keep_bias, turn_weight,
local_power, log covariance scale)."""

POSTERIOR_TOLERANCE = 1e-4
"""A start "reached the best" when its final objective is within this [nats per step, or m for ``ade``] of the
lowest (``fit_report['posterior_starts_at_best']``)."""


def posterior_starts(design: str, n_random: int = 6, seed: int = 0) -> list[np.ndarray]:
    """Starts of the posterior fit, (8,) each in the order of :data:`POSTERIOR_BOUNDS`.

    ``grid``: the three fixed starts of the earlier fit and a factorial design over the keep-going odds
    keep_bias in {-6, -2, 2, 6} and the goal-share and distance powers in {-2, 0, 2} each (kappa 2, kappa_last 2,
    turning 0, field power 1, log scale 0): 39 starts, independent of the seed. ``random``: the three fixed starts
    and ``n_random`` uniform ones in the box (capped at +-5) drawn with ``seed`` (the third pass)."""
    fixed = [[2.0, 2.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], [2.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
             [0.0, 2.0, 0.0, 1.0, 4.0, 0.0, 1.5, 0.0]]
    if design == "grid":
        grid = [[2.0, 2.0, prior, dist, keep, 0.0, 1.0, 0.0] for keep in (-6.0, -2.0, 2.0, 6.0)
                for prior in (-2.0, 0.0, 2.0) for dist in (-2.0, 0.0, 2.0)]
        return [np.array(x) for x in fixed + grid]
    if design == "random":
        rng = np.random.default_rng(seed)
        for _ in range(n_random):
            fixed.append([*(rng.uniform(max(lo, -5.0), min(hi, 5.0)) for lo, hi in POSTERIOR_BOUNDS[:-1]), 0.0])
        return [np.array(x) for x in fixed]
    raise ValueError(f"posterior_starts: design must be 'grid' or 'random', got {design!r}")


def posterior_log_weights(params: np.ndarray, data: SelectionData) -> np.ndarray:
    """(A, M) log posterior of the hypotheses under params (:data:`POSTERIOR_BOUNDS` order; the first 7 used):
    the softmax of :class:`mairl.goals.GoalPosterior`'s score over the valid hypotheses; standing agents keep
    going (invalid and excluded hypotheses -inf)."""
    kappa, kappa_last, prior_power, dist_power, keep_bias, turn, local = params[:7]
    t = data.terms
    s_goal = kappa * t[0] + kappa_last * t[1] + prior_power * t[2] + dist_power * t[3] + turn * t[4] + local * t[5]
    s = np.concatenate([np.full((s_goal.shape[0], 1), kappa + kappa_last + keep_bias), s_goal], axis=1)
    standing = np.zeros_like(data.valid)
    standing[:, 0] = True
    s = np.where(data.valid & (data.moving[:, None] | standing), s, -np.inf)
    logw = s - s.max(axis=1, keepdims=True)
    return logw - np.log(np.exp(logw).sum(axis=1, keepdims=True))


def posterior_nll(params: np.ndarray, data: SelectionData, gradient: bool = False):
    """Mean mixture NLL [nats per agent and step] of the truths under the posterior ``params`` with every
    hypothesis a mode of cv's covariance times exp(params[7]); with ``gradient`` also its exact (8,) gradient.

    The gradient: with r_amh the responsibility of hypothesis m for step h and p_am the posterior weight,
    d NLL / d s_am = -(1 / A H) sum_h (r_amh - p_am) for the softmax score s, chained through the score's linear
    terms, and d NLL / d log scale = -(1 / A H) sum r_amh (m2_amh / (2 scale) - 1)."""
    log_scale = params[7]
    logw = posterior_log_weights(params, data)
    comp = logw[..., None] - 0.5 * data.m2 * np.exp(-log_scale) - log_scale - 0.5 * data.logdet[:, None] \
        - np.log(2 * np.pi)  # (A, M, H)
    top = comp.max(axis=1)
    lse = top + np.log(np.exp(comp - top[:, None]).sum(axis=1))  # (A, H)
    value = float(-np.mean(lse))
    if not gradient:
        return value
    a, _, h = comp.shape
    r = np.exp(comp - lse[:, None])  # (A, M, H) responsibilities
    p = np.exp(logw)  # (A, M), 0 where invalid
    g_s = -(r.sum(axis=2) - h * p) / (a * h)  # (A, M)
    g_goal = g_s[:, 1:]
    t = np.nan_to_num(data.terms, nan=0.0, posinf=0.0, neginf=0.0)
    lin = np.einsum("tag,ag->t", t, g_goal)  # (6,) kappa, kappa_last, prior, dist, turn, local
    keep = float(g_s[:, 0].sum())
    grad = np.array([lin[0] + keep, lin[1] + keep, lin[2], lin[3], keep, lin[4], lin[5],
                     float(-np.sum(r * (0.5 * data.m2 * np.exp(-log_scale) - 1.0)) / (a * h))])
    return value, grad


def posterior_mean_error(params: np.ndarray, data: SelectionData) -> float:
    """Mean displacement error [m] of the all-hypotheses mixture mean (the point forecast) over agents and
    steps."""
    d = np.einsum("am,amhi->ahi", np.exp(posterior_log_weights(params, data)), data.resid)
    return float(np.mean(np.sqrt(np.sum(d * d, axis=-1) + 1e-8)))


def fit_posterior(data: SelectionData, objective: str, starts: Sequence[np.ndarray], exact: bool = True
                  ) -> tuple[GoalPosterior, float, float, np.ndarray, dict]:
    """(posterior, covariance scale, mean NLL, projected gradient (8,), report) of the posterior fit by L-BFGS-B
    in :data:`POSTERIOR_BOUNDS` from every start, the lowest final objective kept (the objective has several
    local minima: keep going and a goal straight ahead trade off).

    objective ``nll``: the mixture NLL jointly with the log covariance scale (:func:`posterior_nll`; ``exact``:
    with its exact gradient, else scipy's finite differences, as the third pass); ``ade``: the mean error of the
    mixture mean (:func:`posterior_mean_error`), then the scale by the NLL at that posterior. The projected
    gradient is the objective's central-difference gradient at the result with the components pointing out of
    the box at an active bound set to 0. The report lists each start's final objective and projected gradient
    norm and how many starts ended within :data:`POSTERIOR_TOLERANCE` of the best."""
    from scipy.optimize import minimize

    bounds = list(POSTERIOR_BOUNDS)

    def nll(x):
        return posterior_nll(x, data)

    if objective == "nll":
        if exact:
            runs = [minimize(lambda x: posterior_nll(x, data, gradient=True), np.array(x0, float), jac=True,
                             method="L-BFGS-B", bounds=bounds, options={"maxiter": 1000}) for x0 in starts]
        else:
            runs = [minimize(nll, np.array(x0, float), method="L-BFGS-B", bounds=bounds, options={"maxiter": 300})
                    for x0 in starts]
        finals = [float(nll(r.x)) for r in runs]
        grads = [float(np.linalg.norm(projected_gradient(nll, r.x, bounds))) for r in runs]
        best = int(np.argmin(finals))
        x, grad = runs[best].x, projected_gradient(nll, runs[best].x, bounds)
    elif objective == "ade":
        def err(v):
            return posterior_mean_error(v, data)

        runs = [minimize(err, np.array(x0[:7], float), method="L-BFGS-B", bounds=bounds[:7],
                         options={"maxiter": 300}) for x0 in starts]
        finals = [float(err(r.x)) for r in runs]
        grads = [float(np.linalg.norm(projected_gradient(err, r.x, bounds[:7]))) for r in runs]
        best = int(np.argmin(finals))
        xb = runs[best].x
        sc = minimize(lambda v: nll(np.append(xb, v)), np.zeros(1), method="L-BFGS-B", bounds=bounds[7:])
        x = np.append(xb, sc.x)
        grad = np.append(projected_gradient(err, xb, bounds[:7]),
                         projected_gradient(lambda v: nll(np.append(xb, v)), sc.x, bounds[7:]))
    else:
        raise ValueError(f"fit_posterior: objective must be 'nll' or 'ade', got {objective!r}")
    post, log_scale = _posterior_from(x), float(x[7])
    report = {"posterior_objective": objective, "posterior_n_starts": len(runs),
              "posterior_start_objectives": finals, "posterior_start_gradient_norms": grads,
              "posterior_best_start": best,
              "posterior_starts_at_best": int(sum(f <= finals[best] + POSTERIOR_TOLERANCE for f in finals)),
              "posterior_tolerance": POSTERIOR_TOLERANCE}
    return post, float(np.exp(log_scale)), nll(x), grad, report


def _posterior_from(params: np.ndarray) -> GoalPosterior:
    """The posterior of the first 7 parameters in :data:`POSTERIOR_BOUNDS` order."""
    kappa, kappa_last, prior_power, dist_power, keep_bias, turn, local = (float(v) for v in params[:7])
    return GoalPosterior(kappa=kappa, kappa_last=kappa_last, prior_power=prior_power, dist_power=dist_power,
                         keep_bias=keep_bias, turn_weight=turn, local_power=local)


def _mixture_rows(x: np.ndarray) -> np.ndarray:
    """(2, 2) rows (weight, scale) sorted by scale of the error mixture x = (log s_1, log s_2, logit q)."""
    q = 1.0 / (1.0 + np.exp(-x[2]))
    mix = np.array([[1.0 - q, np.exp(x[0])], [q, np.exp(x[1])]])
    return mix[np.argsort(mix[:, 1])]


def error_scale_nll(x: np.ndarray, params: np.ndarray, data: SelectionData) -> float:
    """Mean mixture NLL [nats per agent and step] of the selection truths with the posterior ``params`` (first 7 of
    :data:`POSTERIOR_BOUNDS`) held and every hypothesis' error a two-scale Gaussian mixture:
    x = (log s_1, log s_2, logit q), component weights 1 - q and q, covariances s_j C (C cv's covariance)."""
    logw = posterior_log_weights(params, data)  # (A, M)
    log_s = np.array([x[0], x[1]])
    log_q = np.array([-np.logaddexp(0.0, x[2]), -np.logaddexp(0.0, -x[2])])  # log(1 - q), log q
    comp = (logw[:, :, None, None] + log_q[None, None, :, None]
            - 0.5 * data.m2[:, :, None] * np.exp(-log_s)[None, None, :, None] - log_s[None, None, :, None]
            - 0.5 * data.logdet[:, None, None] - np.log(2 * np.pi))  # (A, M, 2, H)
    comp = comp.reshape(comp.shape[0], -1, comp.shape[-1])
    top = comp.max(axis=1)
    return float(-np.mean(top + np.log(np.exp(comp - top[:, None]).sum(axis=1))))


ERROR_SCALE_BOUNDS = ((-6.0, 4.0), (-6.0, 4.0), (-8.0, 8.0))
"""Box of :func:`fit_error_scales`' parameters (log s_1, log s_2, logit q)."""


def fit_error_scales(params: np.ndarray, data: SelectionData, scale: float) -> tuple[np.ndarray, float, np.ndarray]:
    """((2, 2) rows (weight, scale) sorted by scale, mean NLL, projected gradient (3,)) of the two-scale error
    mixture minimising :func:`error_scale_nll` on the selection data, by L-BFGS-B from three starts about the
    single fitted ``scale`` (narrow / wide pairs), the lowest final objective kept."""
    from scipy.optimize import minimize

    ls = float(np.log(scale))
    starts = [[ls - np.log(2.0), ls + np.log(2.0), 0.0], [ls - np.log(5.0), ls + np.log(3.0), -1.0],
              [ls - np.log(1.5), ls + np.log(5.0), -2.5]]
    bounds = list(ERROR_SCALE_BOUNDS)

    def f(x):
        return error_scale_nll(x, params, data)

    runs = [minimize(f, np.clip(np.array(x0), [b[0] for b in bounds], [b[1] for b in bounds]), method="L-BFGS-B",
                     bounds=bounds, options={"maxiter": 500}) for x0 in starts]
    best = runs[int(np.argmin([r.fun for r in runs]))]
    x = best.x
    return _mixture_rows(x), f(x), projected_gradient(f, x, bounds)


def fit_posterior_two_scale(params: np.ndarray, data: SelectionData, scale: float
                            ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """((7,) posterior parameters, (2, 2) error mixture rows (weight, scale), mean NLL, projected gradient (10,)) of
    the posterior refitted jointly with the two-scale error mixture (:func:`error_scale_nll` over the posterior's
    7 parameters and (log s_1, log s_2, logit q)) by L-BFGS-B, started from the single-scale fit ``params`` /
    ``scale`` and the mixture :func:`fit_error_scales` finds with those held (``posterior_errors = 'two_scale'``).
    The error mixture's components are sorted by scale; the gradient is in the optimizer's order."""
    from scipy.optimize import minimize

    mix0, _, _ = fit_error_scales(params, data, scale)
    x0 = np.concatenate([params, np.log(mix0[:, 1]), [np.log(mix0[1, 0] / mix0[0, 0])]])
    bounds = list(POSTERIOR_BOUNDS[:7]) + list(ERROR_SCALE_BOUNDS)

    def f(x):
        return error_scale_nll(x[7:], x[:7], data)

    res = minimize(f, x0, method="L-BFGS-B", bounds=bounds, options={"maxiter": 1000})
    x = res.x
    return x[:7].copy(), _mixture_rows(x[7:]), float(f(x)), projected_gradient(f, x, bounds)


def fit_cov_scale(params: np.ndarray, data: SelectionData) -> tuple[float, float, np.ndarray]:
    """(scale, mean NLL, projected gradient (8,) with the posterior's 7 components 0) of the one covariance scale
    minimising :func:`posterior_nll` with the posterior ``params`` (7,) held."""
    from scipy.optimize import minimize_scalar

    lo, hi = POSTERIOR_BOUNDS[7]
    res = minimize_scalar(lambda v: posterior_nll(np.append(params, v), data), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-8})
    ls = float(res.x)
    g = projected_gradient(lambda v: posterior_nll(np.append(params, v), data), np.array([ls]), [(lo, hi)])
    return float(np.exp(ls)), float(posterior_nll(np.append(params, ls), data)), np.append(np.zeros(7), g)


def projected_gradient(f, x: np.ndarray, bounds: Sequence[tuple[float, float]], step: float = 1e-5) -> np.ndarray:
    """Central-difference gradient of f at x, with each component at a bound that points out of the box
    (descent would leave it) set to 0: the first-order optimality measure of a box-constrained minimum."""
    g = np.zeros(x.size)
    for i in range(x.size):
        hi, lo = x.copy(), x.copy()
        hi[i] += step
        lo[i] -= step
        g[i] = (f(hi) - f(lo)) / (2 * step)
    low = np.array([b[0] for b in bounds])
    high = np.array([b[1] for b in bounds])
    at_low, at_high = x <= low + 1e-8, x >= high - 1e-8
    g[(at_low & (g > 0)) | (at_high & (g < 0))] = 0.0
    return g


def mixture_nll(weights: np.ndarray, mean: np.ndarray, cov: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N, H) negative log-density [nats] of truth (N, H, 2) under per-step mixtures: weights (N, K), means
    (N, K, H, 2), one covariance per agent and step cov (N, H, 2, 2) shared by the modes."""
    e = truth[:, None] - mean  # (N, K, H, 2)
    a, b, c = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]  # (N, H)
    det = a * c - b * b
    m2 = (c[:, None] * e[..., 0] ** 2 - 2 * b[:, None] * e[..., 0] * e[..., 1] + a[:, None] * e[..., 1] ** 2) \
        / det[:, None]  # (N, K, H)
    with np.errstate(divide="ignore"):
        logw = np.log(weights)[..., None]  # (N, K, 1)
    log_comp = logw - 0.5 * m2 - 0.5 * np.log(det)[:, None] - np.log(2 * np.pi)
    top = log_comp.max(axis=1)
    return -(top + np.log(np.exp(log_comp - top[:, None]).sum(axis=1)))
