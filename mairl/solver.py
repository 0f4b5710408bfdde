"""The iterative LQ max-ent game solver (iLQGames, Fridovich-Keil et al. ICRA 2020; max-ent: Mehr et al. 2023).

``solve_game`` follows the numbered steps of the algorithm:

1. linearize the dynamics around the nominal trajectory (exact: the double integrator is linear);
2. quadratize every player's cost around the nominal: Q, l, R, r (Gauss-Newton Hessians by default);
3. solve the LQ game (:func:`mairl.lq.solve_lq_game`), with the tractability-rationality repair where a block
   S_ii is not positive definite;
4. forward pass u = u_bar - P (x - x_bar) - eta alpha, backtracking on eta until the trajectory change lies
   inside the trust region; converged when the full step changes the trajectory by less than ``tol``.

Agents that start at the same point are separated by the proximity feature's deterministic direction at zero
distance (:func:`mairl.features.proximity_feature`); a pair that still coincides at every step of the solution
while it avoids the other (positive proximity weight) is reported: ``converged`` False with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mairl.dynamics import CONTROL_DIM, STATE_DIM, DoubleIntegrator
from mairl.features import DEFAULT_FEATURES, DISTANCE_EPS, FeatureParams, add_state_hessian, get_feature
from mairl.lq import LQGameSolution, Repair, _backward_pass
from mairl.policy import GaussianPolicy


@dataclass(frozen=True)
class GameSolverConfig:
    """Settings of :func:`solve_game`."""

    tol: float = 1e-2
    """Convergence: the full step changes no state component by more than this [m or m/s] (1 cm default)."""
    max_iterations: int = 50
    """Maximum number of accepted updates before giving up (converged=False)."""
    trust_region: float = 2.0
    """Largest allowed change of any state component in one update [m or m/s]."""
    backtrack_factor: float = 0.5
    """Line search: eta <- backtrack_factor * eta while the step leaves the trust region."""
    max_backtracks: int = 12
    """Line search: at most this many reductions of eta per iteration."""
    temperature: float = 1.0
    """Max-ent temperature lambda: Sigma_i = lambda inv(S_ii)."""
    rationality_repair: Repair | str = Repair.EIG_CLIP
    """Repair of non-positive-definite S_ii blocks: "eig_clip", "diag_shift" or "none"."""
    repair_shift: float = 1e-3
    """Relative extra shift used by "diag_shift"."""
    exact_hessian: bool = False
    """Use exact (indefinite) feature Hessians instead of PSD Gauss-Newton ones."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "rationality_repair", Repair(self.rationality_repair))
        for name in ("tol", "trust_region", "temperature"):
            value = getattr(self, name)
            if not (np.isfinite(value) or value == np.inf) or value <= 0:
                raise ValueError(f"GameSolverConfig: {name} must be positive, got {value!r}")
        if not 0 < self.backtrack_factor < 1:
            raise ValueError(f"GameSolverConfig: backtrack_factor must lie in (0, 1), got {self.backtrack_factor}")
        if self.max_iterations < 1 or self.max_backtracks < 0:
            raise ValueError("GameSolverConfig: max_iterations must be >= 1 and max_backtracks >= 0")


@dataclass(frozen=True, eq=False)
class Game:
    """A max-ent dynamic game of N agents over T steps.

    Player i's cost is sum_{t<T} theta_i . phi_i(x_t, u_t) plus the state features at T, where the terminal
    goal feature is scaled by ``terminal_goal_scale``.

    dynamics: per-agent double integrator (dt).
    horizon: T steps.
    params: goals (N, 2), v_pref (N,), radii (N,), pair_weights (N, N).
    features: names of the features, theta[:, k] weights features[k].
    terminal_goal_scale: multiplier of the goal feature at t = T.
    """

    dynamics: DoubleIntegrator
    horizon: int
    params: FeatureParams
    features: tuple[str, ...] = DEFAULT_FEATURES
    terminal_goal_scale: float = 10.0

    def __post_init__(self) -> None:
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"Game: horizon must be a positive integer, got {self.horizon!r}")
        for name in self.features:
            get_feature(name)
        if len(set(self.features)) != len(self.features):
            raise ValueError(f"Game: duplicate feature names in {self.features}")

    @staticmethod
    def create(dt, horizon, goals, v_pref, radii, pair_weights=None, features=DEFAULT_FEATURES,
               terminal_goal_scale=10.0, proximity_rate=0.2) -> Game:
        params = FeatureParams.create(goals, v_pref, radii, pair_weights, proximity_rate=proximity_rate)
        return Game(DoubleIntegrator(dt), int(horizon), params, tuple(features), float(terminal_goal_scale))

    @property
    def num_agents(self) -> int:
        return self.params.num_agents

    @property
    def num_features(self) -> int:
        return len(self.features)

    @property
    def state_dim(self) -> int:
        return STATE_DIM * self.num_agents

    def feature_index(self, name: str) -> int:
        return self.features.index(name)

    def time_weights(self, name: str) -> np.ndarray:
        """Weights over time of a feature: (T+1,) for state features, (T,) for control features."""
        if get_feature(name).kind == "control":
            return np.ones(self.horizon)
        w = np.ones(self.horizon + 1)
        if name == "goal":
            w[-1] = self.terminal_goal_scale
        return w

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """Time-stacked dynamics: A (T, n, n), B (T, N, n, 2) (read-only broadcast views)."""
        a, b = self.dynamics.joint(self.num_agents)
        T = self.horizon
        return np.broadcast_to(a, (T,) + a.shape), np.broadcast_to(b, (T,) + b.shape)


@dataclass(frozen=True, eq=False)
class SolverDiagnostics:
    """What the solver did, per accepted iteration k = 1..K.

    step_norms: (K',) full-step trajectory change max|x_new - x_bar| of each LQ pass (K' = K or K + 1).
    step_sizes: (K,) accepted eta of each update.
    costs: (K+1, N) each player's total cost at each nominal.
    repaired_blocks: repaired (t, i) blocks in the last LQ pass.
    repaired_blocks_total: repaired blocks summed over all LQ passes.
    entropy_change: [nats] summed entropy change of the repaired blocks in the last LQ pass.
    message: why the solver stopped.
    """

    step_norms: np.ndarray
    step_sizes: np.ndarray
    costs: np.ndarray
    repaired_blocks: int
    repaired_blocks_total: int
    entropy_change: float
    message: str


@dataclass(frozen=True, eq=False)
class GameSolution:
    """Result of :func:`solve_game`.

    converged: the last full step changed the trajectory by less than tol.
    iterations: number of accepted updates.
    states: (T+1, n) nominal joint states.
    controls: (T, N, 2) nominal controls.
    lq: the LQ game solution of the last pass, in deviation coordinates around (lin_states, lin_controls).
    diagnostics: :class:`SolverDiagnostics`.
    game: the game that was solved.
    lin_states: (T+1, n) the nominal the last LQ pass was computed around.
    lin_controls: (T, N, 2) its controls. The policy u ~ N(lin_u - P (x - lin_x) - alpha, Sigma) has mean
        trajectory ``states`` exactly.
    """

    converged: bool
    iterations: int
    states: np.ndarray
    controls: np.ndarray
    lq: LQGameSolution
    diagnostics: SolverDiagnostics
    game: Game = field(repr=False)
    lin_states: np.ndarray = field(repr=False, default=None)
    lin_controls: np.ndarray = field(repr=False, default=None)

    @property
    def agent_states(self) -> np.ndarray:
        """(T+1, N, 4) nominal states per agent."""
        return self.states.reshape(self.states.shape[0], -1, STATE_DIM)

    def policy(self) -> GaussianPolicy:
        """The max-ent feedback policy of the last pass: u ~ N(lin_u - P (x - lin_x) - alpha, Sigma)."""
        A, B = self.game.matrices()
        P = self.lq.P
        k = self.lin_controls + np.einsum("tidn,tn->tid", P, self.lin_states[:-1]) - self.lq.alpha
        return GaussianPolicy(K=P, k=k, Sigma=self.lq.Sigma, A=A, B=B)

    def summary(self) -> str:
        """A few lines for people: status, iterations, costs, repairs, separations and goal errors."""
        s = self.agent_states
        g = self.game.params
        pos = s[:, :, :2]
        dist = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)  # (T+1, N, N)
        n = self.game.num_agents
        if n > 1:
            iu = np.triu_indices(n, 1)
            clear = dist[:, iu[0], iu[1]] - (g.radii[iu[0]] + g.radii[iu[1]])
            min_clear = float(clear.min())
        else:
            min_clear = float("nan")
        goal_err = np.linalg.norm(pos[-1] - g.goals, axis=-1)
        lines = [
            f"converged: {self.converged} after {self.iterations} iterations ({self.diagnostics.message})",
            f"agents: {n}, horizon: {self.game.horizon} steps of {self.game.dynamics.dt} s",
            f"final costs: {np.array2string(self.diagnostics.costs[-1], precision=3)}",
            f"min surface clearance between agents: {min_clear:.3f} m",
            f"final distance to goal per agent: {np.array2string(goal_err, precision=3)} m",
            f"repaired blocks (last pass): {self.diagnostics.repaired_blocks}, "
            f"entropy change {self.diagnostics.entropy_change:.4f} nats",
        ]
        return "\n".join(lines)


def _check_theta(game: Game, theta) -> np.ndarray:
    theta = np.asarray(theta, dtype=float)
    shape = (game.num_agents, game.num_features)
    if theta.shape != shape:
        raise ValueError(f"solve_game: theta must have shape {shape} (agents, features {game.features}), "
                         f"got {theta.shape}")
    if not np.all(np.isfinite(theta)) or np.any(theta < 0):
        raise ValueError("solve_game: theta must be finite and non-negative")
    if "effort" in game.features:
        eff = theta[:, game.feature_index("effort")]
        if np.any(eff <= 0):
            raise ValueError(f"solve_game: theta[:, effort] must be positive for every agent (S would be "
                             f"singular), got {eff}")
    else:
        raise ValueError("solve_game: the game needs the 'effort' feature (S would be singular)")
    return theta


def _check_x0(game: Game, x0) -> np.ndarray:
    x0 = np.asarray(x0, dtype=float)
    n = game.state_dim
    if x0.shape == (game.num_agents, STATE_DIM):
        x0 = x0.reshape(n)
    if x0.shape != (n,):
        raise ValueError(f"solve_game: x0 must have shape ({n},) or ({game.num_agents}, 4), got {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise ValueError("solve_game: x0 contains NaN or inf")
    return x0


def feature_counts(game: Game, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Accumulated features Phi (..., N, F) of trajectories: states (..., T+1, N, 4), controls (..., T, N, 2).

    Phi_i,f = sum_t w_f[t] phi_f,i(x_t, u_t), with the time weights of :meth:`Game.time_weights`
    (state features over t = 0..T, the terminal goal scaled; control features over t = 0..T-1).
    """
    out = []
    for name in game.features:
        feat = get_feature(name)
        w = game.time_weights(name)
        if feat.kind == "state":
            val = feat(states, None, game.params, derivatives=False).value  # (..., T+1, N)
        else:
            val = feat(states[..., :-1, :, :], controls, game.params, derivatives=False).value  # (..., T, N)
        out.append(np.einsum("...tn,t->...n", val, w))
    return np.stack(out, axis=-1)


def player_costs(game: Game, theta: np.ndarray, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Each player's total cost (..., N) of trajectories states (..., T+1, N, 4), controls (..., T, N, 2)."""
    return np.sum(feature_counts(game, states, controls) * theta, axis=-1)


def quadratize(game: Game, theta: np.ndarray, states: np.ndarray, controls: np.ndarray,
               exact_hessian: bool = False):
    """Step 2: Q (N, T+1, n, n), l (N, T+1, n), R (N, T, N, 2, 2), r (N, T, N, 2) around a nominal.

    states (T+1, N, 4), controls (T, N, 2).
    """
    T, N, n = game.horizon, game.num_agents, game.state_dim
    d = CONTROL_DIM
    Qt = np.zeros((T + 1, N, n, n))  # time-major while accumulating
    lt = np.zeros((T + 1, N, n))
    Rt = np.zeros((T, N, N, d, d))
    rt = np.zeros((T, N, N, d))
    for k, name in enumerate(game.features):
        feat = get_feature(name)
        w = game.time_weights(name)[:, None] * theta[:, k][None, :]  # (T+1, N) or (T, N)
        if feat.kind == "state":
            terms = feat(states, None, game.params, exact_hessian)
            lt += w[:, :, None] * terms.grad_x.reshape(T + 1, N, n)
            add_state_hessian(Qt, terms, w)
        else:
            terms = feat(states[:-1], controls, game.params, exact_hessian)
            rt += w[:, :, None, None] * terms.grad_u
            Rt += w[:, :, None, None, None] * terms.hess_u
    Q = np.ascontiguousarray(Qt.transpose(1, 0, 2, 3))
    l = np.ascontiguousarray(lt.transpose(1, 0, 2))
    R = np.ascontiguousarray(Rt.transpose(1, 0, 2, 3, 4))
    r = np.ascontiguousarray(rt.transpose(1, 0, 2, 3))
    return Q, l, R, r


def coincident_pairs(game: Game, theta: np.ndarray, states: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, at distance below DISTANCE_EPS at every step t = 1..T of states (T+1, n) although at
    least one of them avoids the other (theta proximity weight times pair weight > 0)."""
    if "proximity" not in game.features or game.num_agents < 2:
        return []
    pos = states.reshape(states.shape[0], game.num_agents, STATE_DIM)[1:, :, :2]  # (T, N, 2)
    dist = np.sqrt(np.sum((pos[:, :, None] - pos[:, None]) ** 2, axis=-1))  # (T, N, N)
    avoid = theta[:, game.feature_index("proximity")][:, None] * game.params.pair_weights  # (N, N)
    stuck = np.all(dist < DISTANCE_EPS, axis=0) & ((avoid + avoid.T) > 0)
    return [(int(i), int(j)) for i, j in zip(*np.nonzero(np.triu(stuck, 1)), strict=True)]


def _forward(A1, Bcat, x0, xbar, ubar, P, alpha, eta):
    """Step 4: roll u = u_bar - P (x - x_bar) - eta alpha forward. Returns states (T+1, n), controls (T, N d)."""
    T = ubar.shape[0]
    xs = np.empty_like(xbar)
    us = np.empty_like(ubar)
    xs[0] = x0
    x = x0
    for t in range(T):
        u = ubar[t] - P[t] @ (x - xbar[t]) - eta * alpha[t]
        us[t] = u
        x = A1 @ x + Bcat @ u
        xs[t + 1] = x
    return xs, us


def solve_game(game: Game, x0, theta, config: GameSolverConfig = GameSolverConfig(),
               initial_controls: np.ndarray | None = None) -> GameSolution:
    """Solve the max-ent dynamic game from x0 by iterative LQ approximation.

    Args:
        game: the game (dynamics, horizon, feature parameters, features).
        x0: (n,) or (N, 4) initial joint state.
        theta: (N, F) non-negative feature weights, effort weights positive.
        config: solver settings.
        initial_controls: optional (T, N, 2) warm start; default zero controls (constant velocity).

    Returns:
        GameSolution; ``converged`` is False (never an exception) when the iteration budget runs out, an LQ pass
        fails, or two agents that avoid each other stay coincident at every step (``diagnostics.message`` says
        which).
    """
    theta = _check_theta(game, theta)
    x0 = _check_x0(game, x0)
    T, N, n, d = game.horizon, game.num_agents, game.state_dim, CONTROL_DIM
    A, B = game.matrices()
    A1 = A[0]
    Bcat = B[0].transpose(1, 0, 2).reshape(n, N * d)

    ubar = np.zeros((T, N * d))
    if initial_controls is not None:
        ic = np.asarray(initial_controls, dtype=float)
        if ic.shape != (T, N, d) or not np.all(np.isfinite(ic)):
            raise ValueError(f"solve_game: initial_controls must be finite with shape {(T, N, d)}, got {ic.shape}")
        ubar = ic.reshape(T, N * d).copy()
    xbar, ubar = _forward(A1, Bcat, x0, np.zeros((T + 1, n)), ubar, np.zeros((T, N * d, n)),
                          np.zeros((T, N * d)), 0.0)

    nominals = [(xbar, ubar)]  # costs are evaluated once, vectorized, at the end
    step_norms, step_sizes = [], []
    repaired_total = 0
    converged = False
    message = "iteration budget exhausted"
    lq = None
    iterations = 0
    lin_x, lin_u = xbar, ubar
    while True:
        # 1-2. linearize (exact) and quadratize around the nominal.
        Q, l, R, r = quadratize(game, theta, xbar.reshape(T + 1, N, STATE_DIM), ubar.reshape(T, N, d),
                                config.exact_hessian)
        # 3. LQ game in deviation coordinates.
        try:
            lq = _backward_pass(A, B, Q, l, R, r, config.temperature, config.rationality_repair,
                                config.repair_shift)
        except ValueError as err:
            message = f"LQ pass failed: {err}"
            lq = None
            lin_x, lin_u = xbar, ubar
            break
        repaired_total += lq.num_repaired
        Pcat = lq.P.reshape(T, N * d, n)
        acat = lq.alpha.reshape(T, N * d)
        # 4. forward pass with backtracking inside the trust region.
        xs, us = _forward(A1, Bcat, x0, xbar, ubar, Pcat, acat, 1.0)
        change = float(np.max(np.abs(xs - xbar)))
        step_norms.append(change)
        if change < config.tol:
            # Take the last (tiny) full step too, so the nominal is exactly the mean of the returned policy.
            lin_x, lin_u = xbar, ubar
            xbar, ubar = xs, us
            converged, message = True, f"trajectory change {change:.2e} < tol {config.tol:g}"
            break
        if iterations >= config.max_iterations:
            lin_x, lin_u = xbar, ubar
            break
        eta = 1.0
        for _ in range(config.max_backtracks):
            if change <= config.trust_region:
                break
            eta *= config.backtrack_factor
            xs, us = _forward(A1, Bcat, x0, xbar, ubar, Pcat, acat, eta)
            change = float(np.max(np.abs(xs - xbar)))
        xbar, ubar = xs, us
        iterations += 1
        step_sizes.append(eta)
        nominals.append((xbar, ubar))

    if lq is None:  # an LQ pass failed: report the nominal with an open-loop policy of unit covariance
        lq = LQGameSolution(P=np.zeros((T, N, d, n)), alpha=np.zeros((T, N, d)),
                            Sigma=np.broadcast_to(np.eye(d), (T, N, d, d)).copy(), Z=np.zeros((N, T + 1, n, n)),
                            zeta=np.zeros((N, T + 1, n)), repaired=np.zeros((T, N), bool),
                            entropy_change=np.zeros((T, N)))
    stuck = coincident_pairs(game, theta, xbar)
    if stuck:
        converged = False
        message = (f"agents {', '.join(f'{i} and {j}' for i, j in stuck)} stay coincident at every step "
                   f"(could not be separated); {message}")
    all_x = np.stack([xs_ for xs_, _ in nominals]).reshape(len(nominals), T + 1, N, STATE_DIM)
    all_u = np.stack([us_ for _, us_ in nominals]).reshape(len(nominals), T, N, d)
    costs = player_costs(game, theta, all_x, all_u)  # (K+1, N)
    diagnostics = SolverDiagnostics(
        step_norms=np.asarray(step_norms), step_sizes=np.asarray(step_sizes), costs=costs,
        repaired_blocks=lq.num_repaired, repaired_blocks_total=repaired_total,
        entropy_change=float(np.sum(lq.entropy_change)), message=message,
    )
    return GameSolution(converged=converged, iterations=iterations, states=xbar, controls=ubar.reshape(T, N, d),
                        lq=lq, diagnostics=diagnostics, game=game, lin_states=lin_x,
                        lin_controls=lin_u.reshape(T, N, d))
