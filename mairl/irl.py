"""Learning cost weights from demonstrations: MAIRL and the single-agent MaxEnt IRL baseline.

Model (DESIGN.md section 2): p(trajectory) ∝ exp(-sum_i theta_i . Phi_i), each agent i a player of the max-ent
feedback-Nash game with its own weights. Two objectives are offered:

- ``feature_matching``: d(-log L)/d theta_i = Phi_i(demo) - E_pi(theta)[Phi_i]. The expectation comes from one
  game solve per demonstration around its start, closed form for quadratic features (E phi = phi(mu) +
  1/2 tr(H C)) and M sampled rollouts with common random numbers (the same noise every iteration) for the others.
  Gaps are normalized by the demonstrated features (floored), and the step is exponentiated,
  theta_i <- max(eps, theta_i exp(-beta g_i)): a preconditioned form of theta_i - beta (Phi_D - E Phi) that keeps
  the step scale free. A pairwise feature shared by two agents only constrains the sum of their weights here.
- ``likelihood``: the demonstrated-action log-likelihood sum_t log N(u_D,t | policy mean at x_D,t, Sigma_t). Per
  block, the game is solved at the current weights and its per-feature quadratization around the nominal is kept;
  the block's weights are then optimized (L-BFGS-B on log theta) with the LQ policy of that fixed quadratization,
  whose feedforward term carries the first-order change of the nominal. Re-solving between blocks closes the loop.

Both run block coordinate descent over agents (roles): update the weights of one role, re-solve the games, go on
to the next role.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import minimize

from mairl.dynamics import CONTROL_DIM, STATE_DIM
from mairl.features import DEFAULT_FEATURES, FeatureParams, get_feature
from mairl.lq import solve_lq_games_batched
from mairl.policy import propagate_moments, sample_rollouts
from mairl.solver import Game, GameSolution, GameSolverConfig, feature_counts, quadratize, solve_game

if TYPE_CHECKING:
    from mairl.population import WeightPopulation

LOG_2PI = float(np.log(2 * np.pi))


class Objective(StrEnum):
    """What IRL maximizes."""

    FEATURE_MATCHING = "feature_matching"
    """Match expected to demonstrated feature counts (the max-ent likelihood gradient)."""
    LIKELIHOOD = "likelihood"
    """Maximize the log-likelihood of the demonstrated actions under the Gaussian policies."""


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One demonstrated scene: the game it was played in and what its N agents did.

    game: the game (dt, horizon T, goals, preferred speeds, radii, features).
    states: (T+1, N, 4) demonstrated states [m, m/s].
    controls: (T, N, 2) demonstrated controls [m/s^2].
    roles: (N,) index of the weight vector (row of theta) each agent plays with.
    """

    game: Game
    states: np.ndarray
    controls: np.ndarray
    roles: np.ndarray

    def __post_init__(self) -> None:
        T, N = self.game.horizon, self.game.num_agents
        states = np.asarray(self.states, dtype=float)
        controls = np.asarray(self.controls, dtype=float)
        roles = np.asarray(self.roles, dtype=int)
        if states.shape != (T + 1, N, STATE_DIM):
            raise ValueError(f"Demonstration: states must have shape {(T + 1, N, STATE_DIM)}, got {states.shape}")
        if controls.shape != (T, N, CONTROL_DIM):
            raise ValueError(f"Demonstration: controls must have shape {(T, N, CONTROL_DIM)}, got {controls.shape}")
        if roles.shape != (N,) or np.any(roles < 0):
            raise ValueError(f"Demonstration: roles must be {N} non-negative indices, got {roles}")
        if not (np.all(np.isfinite(states)) and np.all(np.isfinite(controls))):
            raise ValueError("Demonstration: states or controls contain NaN or inf")
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "controls", controls)
        object.__setattr__(self, "roles", roles)

    @property
    def x0(self) -> np.ndarray:
        """(n,) initial joint state."""
        return self.states[0].reshape(-1)


def demonstration_from_positions(
    xy: np.ndarray,
    dt: float,
    roles: np.ndarray | None = None,
    goals: np.ndarray | None = None,
    v_pref: np.ndarray | float | None = None,
    radii: np.ndarray | float = 0.3,
    features: tuple[str, ...] = DEFAULT_FEATURES,
    terminal_goal_scale: float = 10.0,
) -> Demonstration:
    """A demonstration from observed positions xy (N, T+1, 2) [m] sampled every dt [s].

    Velocities are backward differences (the first copies the second); controls are velocity differences,
    u_t = (v_{t+1} - v_t) / dt. Goals default to the last positions and preferred speeds to each agent's mean speed:
    both use the whole demonstrated track, which is fine for training demonstrations, never for prediction inputs.
    """
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 3 or xy.shape[2] != 2 or xy.shape[1] < 3:
        raise ValueError(f"demonstration_from_positions: xy must have shape (N, T+1 >= 3, 2), got {xy.shape}")
    n, t1, _ = xy.shape
    v = np.diff(xy, axis=1) / dt  # (N, T, 2)
    v = np.concatenate([v[:, :1], v], axis=1)  # (N, T+1, 2)
    u = np.diff(v, axis=1) / dt  # (N, T, 2)
    states = np.concatenate([xy, v], axis=-1).transpose(1, 0, 2)
    if goals is None:
        goals = xy[:, -1]
    if v_pref is None:
        v_pref = np.maximum(np.linalg.norm(v[:, 1:], axis=-1).mean(axis=1), 0.1)
    game = Game.create(dt, t1 - 1, goals, v_pref, radii, features=features, terminal_goal_scale=terminal_goal_scale)
    roles = np.arange(n) if roles is None else roles
    return Demonstration(game=game, states=states, controls=u.transpose(1, 0, 2), roles=roles)


@dataclass(frozen=True)
class IRLConfig:
    """Settings of :func:`fit_mairl` and :func:`fit_maxent_irl`."""

    objective: Objective | str = Objective.LIKELIHOOD
    """"likelihood" or "feature_matching"."""
    max_iterations: int = 30
    """Maximum number of block-coordinate sweeps over all roles."""
    tol: float = 1e-3
    """Converged when a sweep changes no log-weight by more than this (likelihood) or every normalized feature
    gap is below 10 x tol (feature matching)."""
    step_size: float = 0.5
    """Feature matching: beta of the exponentiated step theta <- theta exp(-beta g)."""
    block_iterations: int = 8
    """Likelihood: L-BFGS-B iterations per block update."""
    block_trust: float = 0.7
    """Likelihood: a block update changes no log-weight by more than this (a factor e^0.7 ~ 2)."""
    exact_sweeps: int = 2
    """Likelihood: final sweeps on the exact likelihood (games re-solved at every evaluation); the fast sweeps
    before them keep each block's quadratization fixed, which biases the weights of non-quadratic features."""
    fd_step: float = 0.02
    """Likelihood, exact sweeps: central-difference step in log-weight (also that of :func:`adapt_weights`)."""
    warm_start_sweeps: int = 8
    """Likelihood without init_weights: feature-matching sweeps that find the starting point."""
    num_samples: int = 64
    """Feature matching: rollouts M per demonstration for the non-quadratic features."""
    seed: int = 0
    """Seed of the common random numbers of the sampled rollouts."""
    min_weight: float = 1e-4
    """eps: every weight stays >= eps."""
    max_weight: float = 1e4
    """Upper bound of every weight."""
    feature_floor: float = 1e-2
    """Floor of |Phi_D| in the normalization of the feature gaps."""
    solver: GameSolverConfig = field(default_factory=lambda: GameSolverConfig(tol=1e-4, max_iterations=100))
    """Game solver settings (the temperature is the max-ent lambda of the model)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "objective", Objective(self.objective))
        if self.max_iterations < 1 or self.block_iterations < 1 or self.num_samples < 1:
            raise ValueError("IRLConfig: max_iterations, block_iterations and num_samples must be >= 1")
        if not 0 < self.min_weight < self.max_weight:
            raise ValueError("IRLConfig: need 0 < min_weight < max_weight")


@dataclass(frozen=True, eq=False)
class IRLResult:
    """Learned weights and the learning history.

    weights: (K, F) weights per role, columns in the order of ``features``.
    features: feature names.
    objective_name: which objective was optimized.
    objective: (I+1,) per sweep (0 = initial): mean negative log-likelihood per demonstrated action [nats]
        (likelihood) or the RMS normalized feature gap (feature matching).
    feature_gaps: (I+1, K, F) normalized feature gaps (Phi_D - E Phi) / max(|Phi_D|, floor) after each sweep.
    converged: the convergence test of :class:`IRLConfig` passed.
    iterations: sweeps done.
    """

    weights: np.ndarray
    features: tuple[str, ...]
    objective_name: str
    objective: np.ndarray
    feature_gaps: np.ndarray
    converged: bool
    iterations: int

    @property
    def gap_reduction(self) -> float:
        """1 - |final gap| / |initial gap| (Euclidean norm over roles and features)."""
        g0 = np.linalg.norm(self.feature_gaps[0])
        return float(1.0 - np.linalg.norm(self.feature_gaps[-1]) / g0) if g0 > 0 else 0.0


# ---------------------------------------------------------------------------------------------------------------
# Expectations and likelihoods of one demonstration
# ---------------------------------------------------------------------------------------------------------------


def expected_feature_counts(game: Game, sol: GameSolution, x0: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """E_pi[Phi] (N, F) under the solution's Gaussian policy from x0.

    Quadratic features in closed form, E phi(x) = phi(mu) + 1/2 tr(H C) with the propagated state (and control)
    moments; the others as the mean over the rollouts driven by ``noise`` (M, T, N, 2) standard normals.
    """
    policy = sol.policy()
    T, N, n = game.horizon, game.num_agents, game.state_dim
    need_samples = any(not get_feature(f).quadratic for f in game.features)
    samples = sample_rollouts(policy, x0, noise.shape[0], noise=noise) if need_samples else None
    mom = propagate_moments(policy, x0)
    mean_states = mom.mean.reshape(T + 1, N, STATE_DIM)
    out = np.empty((N, game.num_features))
    for k, name in enumerate(game.features):
        feat = get_feature(name)
        w = game.time_weights(name)
        if not feat.quadratic:
            counts = feature_counts(Game(game.dynamics, T, game.params, (name,), game.terminal_goal_scale),
                                    samples.states, samples.controls)  # (M, N, 1)
            out[:, k] = counts[..., 0].mean(axis=0)
            continue
        if feat.kind == "state":
            terms = feat(mean_states, None, game.params)
            hess = terms.hess_x.reshape(T + 1, N, n, n)
            val = terms.value + 0.5 * np.einsum("tiab,tba->ti", hess, mom.cov)  # (T+1, N)
        else:
            terms = feat(mean_states[:-1], mom.control_mean, game.params)
            K = policy.K  # (T, N, d, n)
            cov_u = np.einsum("tjdn,tnm,tjem->tjde", K, mom.cov[:-1], K) + policy.Sigma  # (T, N, d, d)
            val = terms.value + 0.5 * np.einsum("tijab,tjba->ti", terms.hess_u, cov_u)
        out[:, k] = val.T @ w
    return out


def action_log_likelihood(sol: GameSolution, demo: Demonstration) -> np.ndarray:
    """(N,) sum over t of log N(u_D,t,i | k_t,i - K_t,i x_D,t, Sigma_t,i) [nats] under the solution's policy."""
    policy = sol.policy()
    T = demo.game.horizon
    x = demo.states[:-1].reshape(T, -1)  # (T, n)
    mean = policy.k - np.einsum("tidn,tn->tid", policy.K, x)  # (T, N, d)
    return _gaussian_loglik(demo.controls - mean, policy.Sigma).sum(axis=0)


def _gaussian_loglik(resid: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(resid | 0, cov) for (..., d) residuals and (..., d, d) covariances -> (...)."""
    chol = np.linalg.cholesky(cov)
    z = np.linalg.solve(chol, resid[..., None])[..., 0]
    logdet = 2 * np.sum(np.log(np.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    d = resid.shape[-1]
    return -0.5 * (np.sum(z**2, axis=-1) + logdet + d * LOG_2PI)


# ---------------------------------------------------------------------------------------------------------------
# Block coordinate descent
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class _DemoCache:
    """Per-demonstration working state of a fit (mutable, private to the fit)."""

    demo: Demonstration
    noise: np.ndarray
    warm: np.ndarray | None = None


def _solve(cache: _DemoCache, weights: np.ndarray, config: IRLConfig) -> GameSolution:
    theta = weights[cache.demo.roles]
    sol = solve_game(cache.demo.game, cache.demo.x0, theta, config.solver, initial_controls=cache.warm)
    cache.warm = sol.controls
    return sol


def _normalized_gaps(phi_d: np.ndarray, phi_e: np.ndarray, floor: float) -> np.ndarray:
    return (phi_d - phi_e) / np.maximum(np.abs(phi_d), floor)


def _role_sums(values: Sequence[np.ndarray], demos: Sequence[Demonstration], num_roles: int) -> np.ndarray:
    """Sum per-agent rows (N, F) of every demonstration into per-role rows (K, F)."""
    out = np.zeros((num_roles, values[0].shape[-1]))
    for v, d in zip(values, demos, strict=True):
        np.add.at(out, d.roles, v)
    return out


def _resolve(caches, weights, config) -> list[GameSolution]:
    return [_solve(c, weights, config) for c in caches]


def _expectations(caches, sols, num_roles) -> np.ndarray:
    per_demo = [expected_feature_counts(c.demo.game, s, c.demo.x0, c.noise) for c, s in zip(caches, sols, strict=True)]
    return _role_sums(per_demo, [c.demo for c in caches], num_roles)


def _per_feature_quadratization(demo: Demonstration, lin_states: np.ndarray, lin_controls: np.ndarray,
                                config: IRLConfig):
    """Unit-weight quadratizations around the linearization point lin_states (T+1, n), lin_controls (T, N, d),
    stacked over features: Q (F, N, T+1, n, n), l (F, N, T+1, n), R (F, N, T, N, d, d), r (F, N, T, N, d)."""
    game = demo.game
    xs = lin_states.reshape(game.horizon + 1, game.num_agents, STATE_DIM)
    out = [[], [], [], []]
    unit = np.ones((game.num_agents, 1))
    for name in game.features:  # each feature alone (the same sums as unit weights on all, F times cheaper)
        alone = replace(game, features=(name,))
        for slot, arr in zip(out, quadratize(alone, unit, xs, lin_controls, config.solver.exact_hessian),
                             strict=True):
            slot.append(arr)
    return tuple(np.stack(slot) for slot in out)


@dataclass(frozen=True, eq=False)
class _LikelihoodGroup:
    """Same-shaped demonstrations whose LQ policies are evaluated in one batched backward pass.

    A (T, n, n), B (T, N, n, d); Q..r: per-feature quadratizations stacked (D, F, ...); roles (D, N);
    dx (D, T, n) demo state minus linearization state; lin_u (D, T, N, d); u_demo (D, T, N, d).
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    l: np.ndarray
    R: np.ndarray
    r: np.ndarray
    roles: np.ndarray
    dx: np.ndarray
    lin_u: np.ndarray
    u_demo: np.ndarray

    def loglik(self, weights: np.ndarray, config: IRLConfig) -> float:
        theta = weights[self.roles]  # (D, N, F)
        Q = np.einsum("dif,dfitab->ditab", theta, self.Q)
        l = np.einsum("dif,dfita->dita", theta, self.l)
        R = np.einsum("dif,dfitjab->ditjab", theta, self.R)
        r = np.einsum("dif,dfitja->ditja", theta, self.r)
        pol = solve_lq_games_batched(self.A, self.B, Q, l, R, r, config.solver.temperature,
                                     config.solver.rationality_repair, config.solver.repair_shift)
        if not pol.ok.all():
            return -np.inf
        mean = self.lin_u - np.einsum("btiun,btn->btiu", pol.P, self.dx) - pol.alpha
        return float(_gaussian_loglik(self.u_demo - mean, pol.Sigma).sum())

    def loglik_terms(self, weights: np.ndarray, config: IRLConfig) -> np.ndarray:
        """(P, D) log-likelihood of each demonstration under each of P weight sets (P, K, F), all in one batched
        backward pass; -inf where a game's policy is not defined."""
        theta = weights[:, self.roles]  # (P, D, N, F)
        P, D = theta.shape[:2]

        def flat(x):
            return x.reshape((P * D,) + x.shape[2:])

        Q = flat(np.einsum("pdif,dfitab->pditab", theta, self.Q))
        l = flat(np.einsum("pdif,dfita->pdita", theta, self.l))
        R = flat(np.einsum("pdif,dfitjab->pditjab", theta, self.R))
        r = flat(np.einsum("pdif,dfitja->pditja", theta, self.r))
        pol = solve_lq_games_batched(self.A, self.B, Q, l, R, r, config.solver.temperature,
                                     config.solver.rationality_repair, config.solver.repair_shift)
        dx = np.broadcast_to(self.dx, (P,) + self.dx.shape).reshape((P * D,) + self.dx.shape[1:])
        mean = np.tile(self.lin_u, (P, 1, 1, 1)) - np.einsum("btiun,btn->btiu", pol.P, dx) - pol.alpha
        ll = _gaussian_loglik(np.tile(self.u_demo, (P, 1, 1, 1)) - mean, pol.Sigma).reshape(P, D, -1).sum(axis=2)
        return np.where(pol.ok.reshape(P, D), ll, -np.inf)


def _stack_groups(members, config: IRLConfig) -> list[_LikelihoodGroup]:
    """Group (demo, lin_states (T+1, n), lin_controls (T, N, d)) triples by (agents, horizon, dt) and stack their
    per-feature quadratizations around the linearization points."""
    groups: dict[tuple, list] = {}
    for m in members:
        g = m[0].game
        groups.setdefault((g.num_agents, g.horizon, g.dynamics.dt), []).append(m)
    out = []
    for same in groups.values():
        game = same[0][0].game
        A, B = game.matrices()
        terms = [_per_feature_quadratization(d, xs, us, config) for d, xs, us in same]
        T = game.horizon
        out.append(_LikelihoodGroup(
            A=A, B=B, Q=np.stack([t[0] for t in terms]), l=np.stack([t[1] for t in terms]),
            R=np.stack([t[2] for t in terms]), r=np.stack([t[3] for t in terms]),
            roles=np.stack([d.roles for d, _, _ in same]),
            dx=np.stack([d.states[:-1].reshape(T, -1) - xs[:-1] for d, xs, _ in same]),
            lin_u=np.stack([us for _, _, us in same]),
            u_demo=np.stack([d.controls for d, _, _ in same]),
        ))
    return out


def _likelihood_groups(caches, sols, role: int, config: IRLConfig) -> list[_LikelihoodGroup]:
    """The demonstrations that contain ``role``, quadratized around their solutions' nominals and stacked."""
    return _stack_groups([(c.demo, s.lin_states, s.lin_controls) for c, s in zip(caches, sols, strict=True)
                          if np.any(c.demo.roles == role)], config)


def _prior_penalty(prior, psi: np.ndarray) -> np.ndarray | float:
    """0.5 (psi - m)^T S^-1 (psi - m) for log-weights psi (..., F): minus the log prior density, up to a
    constant (0 without a prior)."""
    if prior is None:
        return 0.0
    z = psi - prior.log_mean
    return 0.5 * np.einsum("...f,fg,...g->...", z, np.linalg.inv(prior.log_cov), z)


def _likelihood_block(caches, sols, weights, role, config: IRLConfig, prior=None) -> np.ndarray:
    """Maximize the demonstrated-action log-likelihood (plus the log prior: MAP) over log theta_role with the
    quadratizations fixed."""
    groups = _likelihood_groups(caches, sols, role, config)
    lo, hi = np.log(config.min_weight), np.log(config.max_weight)

    def negloglik(psi):
        w = weights.copy()
        w[role] = np.exp(psi)
        total = sum(g.loglik(w, config) for g in groups)
        return -total + float(_prior_penalty(prior, psi)) if np.isfinite(total) else 1e30

    psi0 = np.log(weights[role])
    # A trust region in log-weight keeps the step where the fixed quadratization is accurate.
    bounds = [(max(lo, p - config.block_trust), min(hi, p + config.block_trust)) for p in psi0]
    res = minimize(negloglik, psi0, method="L-BFGS-B", bounds=bounds, options={"maxiter": config.block_iterations})
    return np.exp(res.x)


def _exact_block(caches, weights, role, config: IRLConfig, prior=None) -> np.ndarray:
    """Refine log theta_role on the exact demonstrated-action likelihood (plus the log prior: MAP; games re-solved
    at every evaluation, warm-started; gradient by central differences of step ``config.fd_step`` in log-weight)."""
    involved = [c for c in caches if np.any(c.demo.roles == role)]
    n = weights.shape[1]
    lo, hi = np.log(config.min_weight), np.log(config.max_weight)
    base_warm = [c.warm for c in involved]

    def nll(psi) -> float:
        w = weights.copy()
        w[role] = np.exp(psi)
        total = 0.0
        for c, warm in zip(involved, base_warm, strict=True):
            sol = solve_game(c.demo.game, c.demo.x0, w[c.demo.roles], config.solver, initial_controls=warm)
            total += float(action_log_likelihood(sol, c.demo).sum())
        return -total + float(_prior_penalty(prior, psi))

    def fun(psi):
        f0 = nll(psi)
        g = np.empty(n)
        for k in range(n):
            e = np.zeros(n)
            e[k] = config.fd_step
            g[k] = (nll(psi + e) - nll(psi - e)) / (2 * config.fd_step)
        return f0, g

    psi0 = np.log(weights[role])
    bounds = [(max(lo, p - config.block_trust), min(hi, p + config.block_trust)) for p in psi0]
    res = minimize(fun, psi0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": config.block_iterations})
    return np.exp(res.x)


def fit_mairl(
    demos: Sequence[Demonstration],
    num_roles: int | None = None,
    init_weights: np.ndarray | None = None,
    config: IRLConfig = IRLConfig(),
    fixed_roles: Sequence[int] = (),
    prior: WeightPopulation | None = None,
) -> IRLResult:
    """Learn per-role weights theta (K, F) from demonstrations by block coordinate descent over roles.

    Args:
        demos: demonstrations; every demo's agents name their role (row of theta) in ``roles``; all demos share
            the feature list.
        num_roles: K (default: 1 + the largest role index).
        init_weights: (K, F) starting weights. Default: 1 for every feature, followed for the likelihood
            objective by ``config.warm_start_sweeps`` feature-matching sweeps (the likelihood is flat where a
            weight has collapsed, so it needs a start inside the right basin).
        config: objective and settings.
        fixed_roles: roles whose weights stay at ``init_weights`` (e.g. the population while one agent's own
            weights are estimated).
        prior: likelihood objective only: a log-normal prior on every free role's weights (a
            :class:`mairl.population.WeightPopulation`); the fit is then the maximum a posteriori estimate
            (the reported objective stays the mean negative log-likelihood). Used to adapt the population to an
            agent's few observed steps.
    """
    if not demos:
        raise ValueError("fit_mairl: no demonstrations")
    features = demos[0].game.features
    for d in demos:
        if d.game.features != features:
            raise ValueError(f"fit_mairl: every demonstration needs the features {features}, got {d.game.features}")
    K = int(num_roles if num_roles is not None else 1 + max(int(d.roles.max()) for d in demos))
    F = len(features)
    if prior is not None and tuple(prior.features) != tuple(features):
        raise ValueError(f"fit_mairl: the prior's features {tuple(prior.features)} differ from the games' {features}")
    if init_weights is None and config.objective is Objective.LIKELIHOOD and config.warm_start_sweeps > 0:
        warm = fit_mairl(demos, K, None, replace(config, objective=Objective.FEATURE_MATCHING,
                                                 max_iterations=config.warm_start_sweeps), fixed_roles)
        init_weights = warm.weights
    weights = np.ones((K, F)) if init_weights is None else np.array(init_weights, dtype=float)
    if weights.shape != (K, F):
        raise ValueError(f"fit_mairl: init_weights must have shape {(K, F)}, got {weights.shape}")
    weights = np.clip(weights, config.min_weight, config.max_weight)
    rng = np.random.default_rng(config.seed)
    caches = [_DemoCache(d, rng.standard_normal((config.num_samples, d.game.horizon, d.game.num_agents,
                                                   CONTROL_DIM))) for d in demos]
    phi_d = _role_sums([feature_counts(d.game, d.states, d.controls) for d in demos], demos, K)
    present = np.zeros(K, bool)
    for d in demos:
        present[d.roles] = True
    present[list(fixed_roles)] = False
    n_actions = sum(d.game.horizon * d.game.num_agents for d in demos)
    likelihood = config.objective is Objective.LIKELIHOOD

    def mean_nll(sols):
        total = sum(float(action_log_likelihood(s, c.demo).sum()) for c, s in zip(caches, sols, strict=True))
        return -total / n_actions

    sols = _resolve(caches, weights, config)
    phi_e = _expectations(caches, sols, K)
    gaps = [_normalized_gaps(phi_d, phi_e, config.feature_floor)]
    objective = [mean_nll(sols) if likelihood else float(np.sqrt(np.mean(gaps[0][present] ** 2)))]
    converged = False
    sweeps = 0
    for _ in range(config.max_iterations):
        old = weights.copy()
        for i in np.flatnonzero(present):
            if likelihood:
                weights[i] = _likelihood_block(caches, sols, weights, i, config, prior)
                sols = _resolve(caches, weights, config)
            else:
                g = _normalized_gaps(phi_d[i], phi_e[i], config.feature_floor)
                weights[i] = np.clip(weights[i] * np.exp(-config.step_size * np.clip(g, -2, 2)),
                                     config.min_weight, config.max_weight)
                sols = _resolve(caches, weights, config)
                phi_e = _expectations(caches, sols, K)
        sweeps += 1
        if likelihood:
            phi_e = _expectations(caches, sols, K)
        gap = _normalized_gaps(phi_d, phi_e, config.feature_floor)
        gaps.append(gap)
        if likelihood:
            objective.append(mean_nll(sols))
            if np.max(np.abs(np.log(weights) - np.log(old))) < config.tol:
                converged = True
                break
        else:
            objective.append(float(np.sqrt(np.mean(gap[present] ** 2))))
            if np.max(np.abs(gap[present])) < 10 * config.tol:
                converged = True
                break
    if likelihood and config.exact_sweeps > 0:
        for _ in range(config.exact_sweeps):
            old = weights.copy()
            for i in np.flatnonzero(present):
                weights[i] = _exact_block(caches, weights, i, config, prior)
                sols = _resolve(caches, weights, config)
            sweeps += 1
            phi_e = _expectations(caches, sols, K)
            gaps.append(_normalized_gaps(phi_d, phi_e, config.feature_floor))
            objective.append(mean_nll(sols))
            converged = bool(np.max(np.abs(np.log(weights) - np.log(old))) < config.tol)
            if converged:
                break
    return IRLResult(weights=weights, features=features, objective_name=str(config.objective),
                     objective=np.asarray(objective), feature_gaps=np.asarray(gaps), converged=converged,
                     iterations=sweeps)


def fit_maxent_irl(
    demos: Sequence[Demonstration],
    init_weights: np.ndarray | None = None,
    config: IRLConfig = IRLConfig(),
) -> IRLResult:
    """Single-agent MaxEnt IRL: one theta (1, F) shared by every agent, each agent planning alone against the
    others' constant-velocity futures (Ziebart et al. 2008; Gonon & Billard 2023).

    Every agent of every demonstration becomes a one-player demonstration whose game has the other agents as
    non-reactive obstacles moving at their initial velocities; all share role 0.
    """
    singles = [single_agent_demo(d, i) for d in demos for i in range(d.game.num_agents)]
    return fit_mairl(singles, num_roles=1, init_weights=None if init_weights is None else
                     np.asarray(init_weights, dtype=float).reshape(1, -1), config=config)


def single_agent_demo(demo: Demonstration, i: int) -> Demonstration:
    """Agent i of ``demo`` alone, the others replaced by their constant-velocity futures (obstacles)."""
    game = demo.game
    others = [j for j in range(game.num_agents) if j != i]
    x0 = demo.states[0]
    cv = game.dynamics.constant_velocity(x0[others], game.horizon)[:, :, :2]  # (T+1, N-1, 2)
    p = game.params
    params = FeatureParams.create(p.goals[i:i + 1], p.v_pref[i:i + 1], p.radii[i:i + 1],
                                  obstacles=cv if others else None,
                                  obstacle_radii=p.radii[others] if others else 0.3,
                                  proximity_rate=p.proximity_rate)
    single = Game(game.dynamics, game.horizon, params, game.features, game.terminal_goal_scale)
    return Demonstration(single, demo.states[:, i:i + 1], demo.controls[:, i:i + 1], np.zeros(1, int))


def adapt_weights(
    demos: Sequence[Demonstration],
    prior: WeightPopulation,
    init_weights: np.ndarray | None = None,
    config: IRLConfig = IRLConfig(),
    iterations: int = 10,
) -> np.ndarray:
    """MAP weights (K, F) of the roles of one-agent demonstrations, the log-normal ``prior`` as the prior: the
    online adaptation of a population to a few observed steps of each agent.

    Each demonstration is quadratized once around its own demonstrated trajectory, so no game is solved: there the
    LQ policy's mean is u_D - alpha and the likelihood is that of its feedforward correction alpha (exact for the
    quadratic features; the locally-optimal-examples approximation of continuous inverse optimal control, Levine
    & Koltun 2012). A one-agent demonstration depends on its own role only, so the objective separates over roles;
    all roles are optimized together (L-BFGS-B on log theta, ``iterations`` steps, within ``config.block_trust``
    of the start), the central-difference gradient (step ``config.fd_step``) of every role from one batched pass.

    Args:
        demos: one-agent demonstrations (other agents enter as obstacles, see :func:`single_agent_demo`).
        prior: the population; its median is the default start.
        init_weights: (K, F) start (default: the prior median for each of 1 + the largest role).
        config: solver, trust region, difference step and weight bounds.
        iterations: L-BFGS-B iterations.
    """
    if not demos:
        raise ValueError("adapt_weights: no demonstrations")
    if any(d.game.num_agents != 1 for d in demos):
        raise ValueError("adapt_weights: every demonstration must have one agent (see single_agent_demo)")
    features = demos[0].game.features
    if tuple(prior.features) != tuple(features) or any(d.game.features != features for d in demos):
        raise ValueError(f"adapt_weights: the prior's features {tuple(prior.features)} and every game's must agree")
    K = 1 + max(int(d.roles[0]) for d in demos)
    F = len(features)
    start = np.tile(prior.median, (K, 1)) if init_weights is None else np.asarray(init_weights, dtype=float)
    if start.shape != (K, F):
        raise ValueError(f"adapt_weights: init_weights must have shape {(K, F)}, got {start.shape}")
    groups = _stack_groups([(d, d.states.reshape(d.game.horizon + 1, -1), d.controls) for d in demos], config)
    h = config.fd_step
    steps = np.vstack([np.zeros(F), h * np.eye(F), -h * np.eye(F)])  # (2F+1, F): the same step for every role

    def fun(flat):
        psi = flat.reshape(K, F)
        w = np.exp(psi[None] + steps[:, None, :])  # (2F+1, K, F)
        nll = np.zeros((steps.shape[0], K))
        for g in groups:  # per-demo terms, summed into their roles
            np.add.at(nll.T, g.roles[:, 0], -g.loglik_terms(w, config).T)
        nll += _prior_penalty(prior, np.log(w))
        if not np.all(np.isfinite(nll)):
            return 1e30, np.zeros(K * F)
        grad = (nll[1:F + 1] - nll[F + 1:]).T / (2 * h)  # (K, F): role k's terms move only with its own weights
        return float(nll[0].sum()), grad.reshape(-1)

    psi0 = np.log(np.clip(start, config.min_weight, config.max_weight)).reshape(-1)
    lo, hi = np.log(config.min_weight), np.log(config.max_weight)
    bounds = [(max(lo, p - config.block_trust), min(hi, p + config.block_trust)) for p in psi0]
    res = minimize(fun, psi0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": iterations})
    return np.exp(res.x.reshape(K, F))


# ---------------------------------------------------------------------------------------------------------------
# Shared weights on the exact likelihood (the simulated crowd's fit) and the simulation noise level
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SharedFit:
    """One weight vector shared by every agent of every demonstration, fitted on the exact demonstrated-action
    likelihood (games re-solved at every evaluation).

    weights: (F,) the weights, in the order of ``features``.
    features: feature names.
    objective: mean negative log-likelihood per demonstrated action [nats] at ``weights``.
    gradient: (F,) d objective / d log theta at ``weights`` (central differences of step ``fd_step``).
    gradient_norm: Euclidean norm of ``gradient`` over the weights not at a bound (the projected gradient).
    converged: the optimizer's test passed (projected gradient norm below ``gtol``) and the last solves converged.
    iterations: optimizer iterations; evaluations: objective evaluations (each solves every game).
    message: the optimizer's message.
    history: (I+1,) objective per iteration (0 = start).
    unconverged_solves: game solves that did not converge at ``weights`` (the last evaluation at that point).
    unconverged_evaluations: evaluations along the whole fit in which at least one game's solve did not converge
        (there the objective is that of unfinished solves, and its finite-difference gradient is noise).
    """

    weights: np.ndarray
    features: tuple[str, ...]
    objective: float
    gradient: np.ndarray
    gradient_norm: float
    converged: bool
    iterations: int
    evaluations: int
    message: str
    history: np.ndarray
    unconverged_solves: int = 0
    unconverged_evaluations: int = 0


MAX_LOG_STEP = float(np.log(10.0))
"""fit_shared_weights moves each log-weight by at most this per L-BFGS-B run (a factor of 10), see there."""


def minimize_in_steps(fun, x0: np.ndarray, lo: float, hi: float, max_step: float, max_iterations: int, gtol: float,
                      callback=None):
    """L-BFGS-B on fun (value and gradient) within [lo, hi] per coordinate, in runs that each stay within
    ``max_step`` of the run's start. A single run's first line search may otherwise leap many orders of magnitude
    in one weight, into a region where the games do not converge and the objective is the noise of unconverged
    solves (the Speedway fit's second start went from effort 1.25 to 0.00025 in its first step, every game
    unconverged there, and stopped). A run that ends on its box, or stops short of the gradient test (L-BFGS-B's
    "relative reduction of f" on an objective with solver noise), is followed by a fresh run from its end, as long
    as each run lowers the objective; the last ends when the projected gradient (on [lo, hi]) is below gtol, a run
    no longer lowers the objective, or max_iterations are spent. Returns (x, total iterations, the last message).

    gtol bounds the Euclidean norm of the projected gradient. L-BFGS-B's own test is on its largest component, so
    each run is given gtol / sqrt(n): a run that stops on its test then meets ours (with L-BFGS-B given gtol
    itself, a point whose components are all just below gtol stopped every run at once, unconverged in norm).
    """
    x = np.asarray(x0, dtype=float).copy()
    component_tol = gtol / np.sqrt(max(x.size, 1))  # max |g_i| <= gtol / sqrt(n) implies ||g|| <= gtol
    total = 0
    f_prev = np.inf
    while True:
        box_lo, box_hi = np.maximum(lo, x - max_step), np.minimum(hi, x + max_step)
        res = minimize(fun, x, jac=True, method="L-BFGS-B", bounds=list(zip(box_lo, box_hi, strict=True)),
                       callback=callback, options={"maxiter": max(max_iterations - total, 1), "gtol": component_tol,
                                                   "ftol": 1e-12})
        total += int(res.nit)
        g = np.asarray(res.jac, dtype=float)
        held = ((res.x <= lo + 1e-9) & (g > 0)) | ((res.x >= hi - 1e-9) & (g < 0))  # at a bound of [lo, hi]
        converged = float(np.linalg.norm(g[~held])) < gtol
        improved = not np.isfinite(f_prev) or float(res.fun) < f_prev - 1e-12 * max(1.0, abs(f_prev))
        x, f_prev = res.x, min(f_prev, float(res.fun))
        if converged or not improved or total >= max_iterations:
            return x, total, str(res.message)


def fit_shared_weights(demos: Sequence[Demonstration], init_weights: np.ndarray, config: IRLConfig = IRLConfig(),
                       max_iterations: int = 60, gtol: float = 1e-4, fd_step: float = 1e-3,
                       max_log_step: float = MAX_LOG_STEP, warm_start: bool = True) -> SharedFit:
    """Maximize the exact demonstrated-action likelihood over one shared weight vector (F,) by L-BFGS-B on
    log theta, the gradient by central differences of step ``fd_step`` in log-weight (each evaluation re-solves
    every game). Every agent plays with the same weights (``Demonstration.roles`` are ignored). Each L-BFGS-B run
    moves a log-weight by at most ``max_log_step`` (`minimize_in_steps`). Converged when the projected gradient
    norm is below ``gtol`` [nats per action per unit log-weight] and the last solves converged; the returned
    gradient is recomputed at the final weights.

    warm_start True: each solve starts from the game's last solution at the optimizer's current point (fewer
    solver iterations). What the iterative game solver ends at depends on where it starts, so the objective then
    depends on the optimizer's path as well as on the weights (on the 40 games of the shipped
    crowd's fit: 2.99322 along the path against 2.99253 from rest at the same weights, more than the gradient test
    can resolve). False: every solve starts from rest (zero controls), so the objective, its gradient and the
    test are functions of the weights alone.
    """
    if not demos:
        raise ValueError("fit_shared_weights: no demonstrations")
    features = demos[0].game.features
    if any(d.game.features != features for d in demos):
        raise ValueError(f"fit_shared_weights: every demonstration needs the features {features}")
    F = len(features)
    w0 = np.asarray(init_weights, dtype=float)
    if w0.shape != (F,) or np.any(w0 <= 0):
        raise ValueError(f"fit_shared_weights: init_weights must be ({F},) positive, got {w0}")
    n_actions = sum(d.game.horizon * d.game.num_agents for d in demos)
    warm: list[np.ndarray | None] = [None] * len(demos)
    count = {"evaluations": 0, "unconverged": 0, "unconverged_evaluations": 0}

    def nll(psi: np.ndarray, keep: bool = False) -> float:
        theta = np.exp(psi)
        total = 0.0
        count["evaluations"] += 1
        unconverged = 0
        for k, d in enumerate(demos):
            sol = solve_game(d.game, d.x0, np.tile(theta, (d.game.num_agents, 1)), config.solver,
                             initial_controls=warm[k])
            unconverged += int(not sol.converged)
            if keep and warm_start:
                warm[k] = sol.controls
            total += float(action_log_likelihood(sol, d).sum())
        count["unconverged_evaluations"] += int(unconverged > 0)
        if keep:
            count["unconverged"] = unconverged
        return -total / n_actions

    def fun(psi):
        f0 = nll(psi, keep=True)
        g = np.empty(F)
        for k in range(F):
            e = np.zeros(F)
            e[k] = fd_step
            g[k] = (nll(psi + e) - nll(psi - e)) / (2 * fd_step)
        return f0, g

    lo, hi = np.log(config.min_weight), np.log(config.max_weight)
    history = [nll(np.log(w0), keep=True)]
    x, iterations, message = minimize_in_steps(fun, np.log(w0), lo, hi, max_log_step, max_iterations, gtol,
                                               callback=lambda xk: history.append(nll(xk)))
    f_end, g_end = fun(x)
    free = (x > lo + 1e-9) & (x < hi - 1e-9)
    gnorm = float(np.linalg.norm(g_end[free]))
    return SharedFit(weights=np.exp(x), features=tuple(features), objective=float(f_end), gradient=g_end,
                     gradient_norm=gnorm, converged=bool(gnorm < gtol and count["unconverged"] == 0),
                     iterations=iterations, evaluations=count["evaluations"], message=message,
                     history=np.asarray(history), unconverged_solves=count["unconverged"],
                     unconverged_evaluations=count["unconverged_evaluations"])


@dataclass(frozen=True)
class NoiseEstimate:
    """The behavioural action noise of demonstrations, separated from the tracker's position jitter.

    residual_var: (2,) per-axis variance [(m/s^2)^2] of the residuals u_D - policy mean (lag 0), pooled.
    lag1_cov: (2,) per-axis lag-1 autocovariance of the residuals along time (within each agent's demonstration).
    jitter_var: (2,) per-axis position noise variance [m^2] of the tracker: -lag1 dt^4 / 4 (>= 0).
    behaviour_var: (2,) per-axis behavioural acceleration noise variance [(m/s^2)^2]: lag 0 + 1.5 lag 1 (>= 0).
    policy_var: mean over the demonstrated actions of tr(Sigma) / 2 of the max-ent policy at temperature 1.
    covariance_scale: mean(behaviour_var) / policy_var: the scale c of the policy covariance with the same
        per-axis acceleration variance.
    num_actions: residuals used.
    dt: the step [s].
    """

    residual_var: np.ndarray
    lag1_cov: np.ndarray
    jitter_var: np.ndarray
    behaviour_var: np.ndarray
    policy_var: float
    covariance_scale: float
    num_actions: int
    dt: float


NOISE_CRITERION = ("u_D - policy mean = w + (e_{t+2} - 2 e_{t+1} + e_t) / dt^2, w white behavioural acceleration "
                   "noise, e white tracker position noise: lag-1 autocovariance -4 var(e) / dt^4, lag 0 var(w) + "
                   "6 var(e) / dt^4; so var(w) = lag0 + 1.5 lag1 (per axis, pooled), and c = mean var(w) / mean "
                   "tr(Sigma) / 2 at temperature 1")
"""The criterion of :func:`estimate_action_noise` in one line (stored with the estimate)."""


def estimate_action_noise(demos: Sequence[Demonstration], weights: np.ndarray,
                          config: IRLConfig = IRLConfig()) -> NoiseEstimate:
    """Estimate the simulated crowd's noise level from demonstrations at the fitted shared weights (F,).

    The residuals r_t = u_D,t - (k_t - K_t x_D,t) of the demonstrated actions around the equilibrium policy's mean
    are modelled as white behavioural acceleration noise w plus the second difference of white tracker position
    noise e (the controls are second differences of tracked positions): per axis, lag 0 = var(w) + 6 var(e)/dt^4
    and lag 1 = -4 var(e)/dt^4 (lag-1 products within each agent's demonstration). Solved for var(w) and var(e)
    (each clipped at 0), and matched to the policy covariance: c = mean var(w) / mean tr(Sigma) / 2.
    """
    lag0, lag1, pol = np.zeros(2), np.zeros(2), 0.0
    n0, n1 = 0, 0
    dt = float(demos[0].game.dynamics.dt)
    for d in demos:
        sol = solve_game(d.game, d.x0, np.tile(weights, (d.game.num_agents, 1)), config.solver)
        policy = sol.policy()
        T = d.game.horizon
        x = d.states[:-1].reshape(T, -1)
        r = d.controls - (policy.k - np.einsum("tidn,tn->tid", policy.K, x))  # (T, N, 2)
        lag0 += np.sum(r**2, axis=(0, 1))
        lag1 += np.sum(r[1:] * r[:-1], axis=(0, 1))
        n0 += T * d.game.num_agents
        n1 += (T - 1) * d.game.num_agents
        pol += float(np.sum(np.trace(policy.Sigma, axis1=-2, axis2=-1))) / 2.0
    lag0, lag1 = lag0 / n0, lag1 / n1
    jitter = np.maximum(-lag1 / 4.0, 0.0) * dt**4
    behaviour = np.maximum(lag0 - 6.0 * jitter / dt**4, 0.0)
    policy_var = pol / n0
    return NoiseEstimate(residual_var=lag0, lag1_cov=lag1, jitter_var=jitter, behaviour_var=behaviour,
                         policy_var=policy_var, covariance_scale=float(np.mean(behaviour) / policy_var),
                         num_actions=n0, dt=dt)
