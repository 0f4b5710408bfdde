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
        a, b = _joint_matrices(float(self.dynamics.dt), self.num_agents)
        T = self.horizon
        return np.broadcast_to(a, (T,) + a.shape), np.broadcast_to(b, (T,) + b.shape)


_JOINT: dict[tuple[float, int], tuple[np.ndarray, np.ndarray]] = {}


def _joint_matrices(dt: float, num_agents: int) -> tuple[np.ndarray, np.ndarray]:
    """DoubleIntegrator(dt).joint(num_agents), computed once per (dt, N) and kept read-only."""
    key = (dt, num_agents)
    if key not in _JOINT:
        a, b = DoubleIntegrator(dt).joint(num_agents)
        a.flags.writeable = False
        b.flags.writeable = False
        _JOINT[key] = (a, b)
    return _JOINT[key]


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


# -- many small games at once ---------------------------------------------------------------------------------

BATCHED_FEATURES: frozenset[str] = frozenset({"goal", "speed", "effort", "proximity", "ttc"})
"""Features :func:`solve_games` quadratizes in its batched path (games with any other feature, exact Hessians or
a custom control feature are solved one by one with :func:`solve_game`)."""

PAD_OFFSET = 1.0e4
"""Where padding agents and padding obstacles of a batch sit [m] (far from everyone, at distinct points; their
pair weights and masks are exactly zero, so they change no real agent's cost)."""


@dataclass(frozen=True, eq=False)
class GamePolicySolution:
    """The policy of a solved game, as closed-loop users read it (:func:`solve_games`).

    converged, iterations, states (T+1, n), controls (T, N, 2), lin_states (T+1, n), lin_controls (T, N, 2): as in
    :class:`GameSolution`; P (T, N, d, n), alpha (T, N, d), Sigma (T, N, d, d): the last LQ pass (as
    ``GameSolution.lq``); message: why the solver stopped. The per-iteration diagnostics (costs, step norms) of
    :func:`solve_game` are not kept.
    """

    converged: bool
    iterations: int
    states: np.ndarray
    controls: np.ndarray
    P: np.ndarray
    alpha: np.ndarray
    Sigma: np.ndarray
    lin_states: np.ndarray
    lin_controls: np.ndarray
    message: str
    game: Game = field(repr=False)

    @property
    def agent_states(self) -> np.ndarray:
        """(T+1, N, 4) nominal states per agent."""
        return self.states.reshape(self.states.shape[0], -1, STATE_DIM)

    def policy(self) -> GaussianPolicy:
        """The max-ent feedback policy of the last pass: u ~ N(lin_u - P (x - lin_x) - alpha, Sigma)."""
        A, B = self.game.matrices()
        k = self.lin_controls + np.einsum("tidn,tn->tid", self.P, self.lin_states[:-1]) - self.alpha
        return GaussianPolicy(K=self.P, k=k, Sigma=self.Sigma, A=A, B=B)

    @staticmethod
    def from_solution(sol: GameSolution) -> GamePolicySolution:
        return GamePolicySolution(converged=sol.converged, iterations=sol.iterations, states=sol.states,
                                  controls=sol.controls, P=sol.lq.P, alpha=sol.lq.alpha, Sigma=sol.lq.Sigma,
                                  lin_states=sol.lin_states, lin_controls=sol.lin_controls,
                                  message=sol.diagnostics.message, game=sol.game)


def _batch_key(game: Game, config: GameSolverConfig, pad_agents: bool):
    """Games with equal keys are solved in one batch; None: solve this game alone (solve_game)."""
    if config.exact_hessian or not set(game.features) <= BATCHED_FEATURES or "effort" not in game.features:
        return None
    return (game.horizon, float(game.dynamics.dt), game.features, float(game.terminal_goal_scale),
            float(game.params.proximity_rate), 0 if pad_agents else game.num_agents)


@dataclass(frozen=True, eq=False)
class _Batch:
    """D games padded to G agents, with their interacting pairs and agent-obstacle pairs listed (only those carry
    cost: padding agents have zero pair weights and no obstacles).

    goals (D, G, 2), v_pref (D, G), theta (D, G, F) (padding agents: effort 1, the rest 0), sizes (D,) the
    games' numbers of agents, tw_goal (T+1,) the goal feature's time weights. Pairs i < j of a game with
    w_ij + w_ji > 0: game pd (M,), agents pi, pj (M,),
    contact distance pc (M,) r_i + r_j, weights wf (M,) w_ij and wr (M,) w_ji. Agent-obstacle pairs, sorted by
    (game, agent): od, oi (M2,), the obstacle's states obs (T+1, M2, 4) (positions, velocities), contact oc (M2,).
    """

    goals: np.ndarray
    v_pref: np.ndarray
    theta: np.ndarray
    sizes: np.ndarray
    tw_goal: np.ndarray
    features: tuple[str, ...]
    rate: float
    pd: np.ndarray
    pi: np.ndarray
    pj: np.ndarray
    pc: np.ndarray
    wf: np.ndarray
    wr: np.ndarray
    od: np.ndarray
    oi: np.ndarray
    obs: np.ndarray
    oc: np.ndarray

    def take(self, a: np.ndarray, G: int) -> _Batch:
        """The sub-batch of games a (ascending indices), padded to G agents (at least their largest size)."""
        new = np.full(self.goals.shape[0], -1, dtype=np.int64)
        new[a] = np.arange(a.size)
        kp = new[self.pd] >= 0
        ko = new[self.od] >= 0
        return _Batch(self.goals[a, :G], self.v_pref[a, :G], self.theta[a, :G], self.sizes[a], self.tw_goal,
                      self.features, self.rate,
                      new[self.pd[kp]], self.pi[kp], self.pj[kp], self.pc[kp], self.wf[kp], self.wr[kp],
                      new[self.od[ko]], self.oi[ko], self.obs[:, ko], self.oc[ko])


def _make_batch(games: list[Game], thetas: list[np.ndarray], G: int) -> _Batch:
    D, T = len(games), games[0].horizon
    F = len(games[0].features)
    eff = games[0].feature_index("effort")
    goals = np.zeros((D, G, 2))
    v_pref = np.zeros((D, G))
    theta = np.zeros((D, G, F))
    theta[:, :, eff] = 1.0
    pairs, obst = [], []
    for k, (g, th) in enumerate(zip(games, thetas, strict=True)):
        p, m = g.params, g.num_agents
        goals[k, :m], v_pref[k, :m] = p.goals, p.v_pref
        theta[k, :m] = th
        w = p.pair_weights
        ii, jj = np.nonzero(np.triu(w + w.T, 1) > 0)
        pairs.append((np.full(ii.size, k), ii, jj, p.radii[ii] + p.radii[jj], w[ii, jj], w[jj, ii]))
        if p.obstacles is not None and p.obstacles.shape[1]:
            kk = p.obstacles.shape[1]
            ov = np.zeros_like(p.obstacles) if p.obstacle_velocities is None else p.obstacle_velocities
            o4 = np.concatenate([p.obstacles, ov], axis=-1)  # (T+1, K, 4)
            ai, ok = np.repeat(np.arange(m), kk), np.tile(np.arange(kk), m)  # sorted by agent
            obst.append((np.full(ai.size, k), ai, o4[:, ok], p.radii[ai] + p.obstacle_radii[ok]))
    cat = [np.concatenate(c) for c in zip(*pairs, strict=True)]
    pd, pi, pj = (c.astype(np.int64) for c in cat[:3])
    if obst:
        od, oi = (np.concatenate([o[j] for o in obst]).astype(np.int64) for j in (0, 1))
        obs, oc = np.concatenate([o[2] for o in obst], axis=1), np.concatenate([o[3] for o in obst])
    else:
        od = oi = np.zeros(0, dtype=np.int64)
        obs, oc = np.zeros((T + 1, 0, 4)), np.zeros(0)
    sizes = np.array([g.num_agents for g in games], dtype=np.int64)
    return _Batch(goals, v_pref, theta, sizes, games[0].time_weights("goal"), games[0].features,
                  float(games[0].params.proximity_rate), pd, pi, pj, cat[3], cat[4], cat[5], od, oi, obs, oc)


_PAIR_INDEX: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _layout(G: int) -> tuple[np.ndarray, np.ndarray]:
    """The component-major state layout of mairl.lq.solve_double_integrator_games for G agents: cm (n,) the
    agent-major index at each component-major position, and pos (n,) its inverse."""
    if G not in _PAIR_INDEX:
        from mairl.lq import component_major

        cm = component_major(G)
        _PAIR_INDEX[G] = (cm, np.argsort(cm))
    return _PAIR_INDEX[G]


def _block_index(G: int, player: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Flat indices (M, 4, 4) into one game's (G, n, n) component-major Hessians of the (4, 4) blocks of agents
    rows x cols (agent-local order p, v) in the Hessian of player (all (M,))."""
    n = STATE_DIM * G
    pos = _layout(G)[1]
    a = np.arange(4)[:, None]
    b = np.arange(4)[None, :]
    return (player[:, None, None] * n + pos[4 * rows[:, None, None] + a]) * n + pos[4 * cols[:, None, None] + b]


_UPPER4 = [(i, j) for i in range(4) for j in range(i, 4)]
"""The upper triangle of a (4, 4) block, row by row (10 entries)."""
_SYM4 = np.array([[_UPPER4.index((min(i, j), max(i, j))) for j in range(4)] for i in range(4)])
"""(4, 4) index of each entry of a symmetric block in _UPPER4."""
_UPPER4_I, _UPPER4_J = (np.array(c) for c in zip(*_UPPER4, strict=True))
"""Row and column (10,) of each _UPPER4 entry."""


def _quadratize_batch(b: _Batch, xs: np.ndarray, us: np.ndarray):
    """The quadratization of :func:`quadratize` for a batch, Gauss-Newton Hessians, time-major:
    xs (T+1, D, G, 4), us (T, D, G, 2) -> Q as flat indices (L,) into the real players' (M, n, n) Hessians with
    values (T+1, L) there (the agent-local and pair blocks; zero elsewhere), l (T+1, M, n), both in the
    component-major state layout (:func:`_layout`), c (D, G) (R_ii = c I), r (T, M, 2) (player i's gradient
    in u_i), players (M,) the flat indices game * G + i of the real players (padding players have no cost).
    The same terms as the features' own functions (goal, speed, effort, proximity, ttc), each pair
    computed once (its terms are exactly symmetric: E and f of s_i - s_j, gradients odd); agrees with
    :func:`quadratize` to rounding."""
    from mairl.features.standard import _lateral, _proximity_kernel
    from mairl.features.ttc import ttc_parts

    T1, D, G, _ = xs.shape
    n = STATE_DIM * G
    col = {f: k for k, f in enumerate(b.features)}
    th = b.theta  # (D, G, F)
    zero = np.zeros((D, G))
    wp = th[:, :, col["proximity"]] if "proximity" in col else zero
    wt = th[:, :, col["ttc"]] if "ttc" in col else zero
    p, v = xs[..., :2], xs[..., 2:]
    gl = np.zeros((T1, D, G, 4))  # player i's gradient in its own state
    hl = np.zeros((T1, D, G, 4, 4))  # player i's Hessian block (s_i, s_i)
    if "goal" in col:
        wg = b.tw_goal[:, None, None] * th[:, :, col["goal"]]  # (T+1, D, G)
        gl[..., :2] += wg[..., None] * (2.0 * (p - b.goals))
        hl[..., 0, 0] += 2.0 * wg
        hl[..., 1, 1] += 2.0 * wg
    if "speed" in col:
        ws = th[:, :, col["speed"]]
        speed = np.sqrt(np.sum(v**2, axis=-1) + DISTANCE_EPS**2)
        e = v / speed[..., None]
        err = speed - b.v_pref
        gl[..., 2:] += ws[..., None] * (2.0 * err[..., None] * e)
        hl[..., 2:, 2:] += ws[..., None, None] * (2.0 * (e[..., :, None] * e[..., None, :]))
    if b.od.size:  # agent-obstacle pairs: local terms, summed per (game, agent); component arithmetic
        xa = xs[:, b.od, b.oi]  # (T+1, M2, 4) the agents' states
        z = np.subtract(xa.transpose(2, 0, 1), b.obs.transpose(2, 0, 1), order="C")  # (4, T+1, M2)
        zx, zy, zvx, zvy = z
        acc = np.zeros((14,) + zx.shape)  # gradient (4) and upper triangle of the Hessian (10) per pair
        if "proximity" in col:
            qdist = np.sqrt(zx**2 + zy**2 + DISTANCE_EPS**2)
            ex, ey = zx / qdist, zy / qdist
            coincident = (zx == 0.0) & (zy == 0.0)
            if coincident.any():  # an agent exactly on an obstacle: the lateral of its own velocity
                lat = _lateral(xa[..., 2:])
                ex, ey = np.where(coincident, lat[..., 0], ex), np.where(coincident, lat[..., 1], ey)
            _, qdf, qd2f = _proximity_kernel(qdist - b.oc, b.rate)
            w = wp[b.od, b.oi]  # (M2,)
            wd, wd2 = w * qdf, w * qd2f
            np.multiply(wd, ex, out=acc[0])
            np.multiply(wd, ey, out=acc[1])
            acc[4], acc[5], acc[8] = wd2 * (ex * ex), wd2 * (ex * ey), wd2 * (ey * ey)
        if "ttc" in col:
            oe, dq = ttc_parts(zx, zy, zvx, zvy, b.oc)
            w = wt[b.od, b.oi]
            dq = np.stack(dq)  # (4, T+1, M2)
            acc[:4] -= (w * oe) * dq
            acc[4:] += (0.5 * w * oe) * (dq[_UPPER4_I] * dq[_UPPER4_J])
        key = b.od * G + b.oi
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        ud, ui = b.od[starts], b.oi[starts]
        tot = np.add.reduceat(acc, starts, axis=2)  # (14, T+1, U)
        gl[:, ud, ui] += tot[:4].transpose(1, 2, 0)
        hl[:, ud, ui] += tot[4 + _SYM4].transpose(2, 3, 0, 1)
    grad = np.zeros((T1, D, G, G, 4))
    cm, _ = _layout(G)
    players = (np.arange(D)[:, None] * G + np.arange(G)[None, :])[np.arange(G)[None, :] < b.sizes[:, None]]
    d_all, i_all = np.divmod(players, G)  # the real players (M,), in order
    compact = np.full(D * G, -1, dtype=np.int64)
    compact[players] = np.arange(players.size)
    nn = n * n
    diag_idx = compact[players][:, None, None] * nn + _block_index(G, i_all, i_all, i_all) % nn  # (M, 4, 4)
    if b.pd.size:  # interacting pairs i < j: i's term with j (forward) and j's with i (reverse)
        pd, pi, pj = b.pd, b.pi, b.pj
        si, sj = xs[:, pd, pi], xs[:, pd, pj]  # (T+1, M, 4)
        zx, zy, zvx, zvy = (si[..., k] - sj[..., k] for k in range(4))  # s_i - s_j
        acc = np.zeros(zx.shape + (2, 14))  # [forward, reverse]: gradient in own state (4), Hessian upper (10)
        if "proximity" in col:
            dist = np.sqrt(zx**2 + zy**2 + DISTANCE_EPS**2)
            ex, ey = zx / dist, zy / dist
            coincident = (zx == 0.0) & (zy == 0.0)
            if coincident.any():  # i < j: +lateral of v_i + v_j (mairl.features.standard._break_coincidence)
                lat = _lateral(si[..., 2:] + sj[..., 2:])
                ex, ey = np.where(coincident, lat[..., 0], ex), np.where(coincident, lat[..., 1], ey)
            _, df, d2f = _proximity_kernel(dist - b.pc, b.rate)
            wpr = np.stack([wp[pd, pi] * b.wf, wp[pd, pj] * b.wr], axis=-1)  # (M, 2)
            gsign = np.array([1.0, -1.0])  # e_ji = -e_ij
            wd, wd2 = df[..., None] * (wpr * gsign), d2f[..., None] * wpr  # (T+1, M, 2)
            acc[..., 0], acc[..., 1] = wd * ex[..., None], wd * ey[..., None]
            for u, prod in ((4, ex * ex), (5, ex * ey), (8, ey * ey)):
                acc[..., u] = wd2 * prod[..., None]
        if "ttc" in col:
            energy, dq = ttc_parts(zx, zy, zvx, zvy, b.pc)
            wtr = np.stack([wt[pd, pi] * b.wf, wt[pd, pj] * b.wr], axis=-1)  # (M, 2)
            we = energy[..., None] * (wtr * np.array([-1.0, 1.0]))  # grad E = -E grad q, odd in z
            hw = (0.5 * energy)[..., None] * wtr
            for k in range(4):
                acc[..., k] += we * dq[k][..., None]
            for u, (i, j) in enumerate(_UPPER4):
                acc[..., 4 + u] += hw * (dq[i] * dq[j])[..., None]
        # gradients: d phi_i / d s_j = -g_i (g_i: i's own-state gradient of its term with j); own sums below
        grad[:, pd, pi, pj] = -acc[:, :, 0, :4]
        grad[:, pd, pj, pi] = -acc[:, :, 1, :4]
        key = np.concatenate([pd * G + pi, pd * G + pj])
        order = np.argsort(key, kind="stable")
        ks = key[order]
        starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
        both = np.concatenate([acc[:, :, 0], acc[:, :, 1]], axis=1)[:, order]  # (T+1, 2 M, 14)
        tot = np.add.reduceat(both, starts, axis=1)
        ud, ui = np.divmod(ks[starts], G)
        gl[:, ud, ui] += tot[..., :4]
        hl[:, ud, ui] += tot[..., 4 + _SYM4]
        # off-diagonal blocks: player i: (s_j, s_j) +H, (s_i, s_j) -H, (s_j, s_i) -H; player j likewise
        hf, hr = acc[:, :, 0, 4 + _SYM4], acc[:, :, 1, 4 + _SYM4]  # (T+1, M, 4, 4)
        bi, bj = (compact[pd * G + pi] * nn)[:, None, None], (compact[pd * G + pj] * nn)[:, None, None]
        off_idx = np.concatenate([bi + _block_index(G, pi, pj, pj) % nn, bi + _block_index(G, pi, pi, pj) % nn,
                                  bi + _block_index(G, pi, pj, pi) % nn, bj + _block_index(G, pj, pi, pi) % nn,
                                  bj + _block_index(G, pj, pj, pi) % nn, bj + _block_index(G, pj, pi, pj) % nn])
        off_val = np.concatenate([hf, -hf, -hf, hr, -hr, -hr], axis=1)  # (T+1, 6 M, 4, 4)
        idx = np.concatenate([off_idx.reshape(-1), diag_idx.reshape(-1)])
        vals = np.concatenate([off_val.reshape(T1, -1), hl.reshape(T1, D * G, 16)[:, players].reshape(T1, -1)],
                              axis=1)
    else:
        idx, vals = diag_idx.reshape(-1), hl.reshape(T1, D * G, 16)[:, players].reshape(T1, -1)
    g_idx = np.arange(G)
    grad[..., g_idx, g_idx, :] = gl
    ce = 2.0 * th[:, :, col["effort"]]  # (D, G)
    r = (ce[..., None] * us).reshape(T1 - 1, D * G, 2)[:, players]
    return idx, vals, grad.reshape(T1, D * G, n)[:, players][..., cm], ce, r, players


def _rollout_batch(A1T, BcatT, x0, xbar, ubar, P, alpha, eta):
    """Step 4 for a batch: u = u_bar - P (x - x_bar) - eta alpha. x0 (D, n), xbar (D, T+1, n), ubar (D, T, N d),
    P (T, D, N d, n) or None (open loop: u = u_bar), alpha (T, D, N d), eta (D,) -> states, controls."""
    D, T = ubar.shape[:2]
    xs = np.empty_like(xbar)
    us = np.empty_like(ubar)
    xs[:, 0] = x0
    x = x0
    for t in range(T):
        if P is None:
            u = ubar[:, t]
        else:
            u = ubar[:, t] - (P[t] @ (x - xbar[:, t])[..., None])[..., 0] - eta[:, None] * alpha[t]
        us[:, t] = u
        x = x @ A1T + u @ BcatT
        xs[:, t + 1] = x
    return xs, us


def _solve_batch(games: list[Game], x0s: list[np.ndarray], thetas: list[np.ndarray],
                 warms: list[np.ndarray | None], config: GameSolverConfig) -> list[GamePolicySolution | None]:
    """Solve same-key games together (the iterations of :func:`solve_game`, per game); None for a game whose LQ
    pass failed (the caller re-solves it alone)."""
    from mairl.lq import OwnControlBatch, solve_double_integrator_games

    D, T = len(games), games[0].horizon
    dt = float(games[0].dynamics.dt)
    sizes = np.array([g.num_agents for g in games])
    G = int(sizes.max())
    n, nd = STATE_DIM * G, CONTROL_DIM * G
    A1, B = _joint_matrices(dt, G)  # the forward pass (the backward pass slices instead)
    A1T_G = np.ascontiguousarray(A1.T)
    BcatT_G = np.ascontiguousarray(B.transpose(1, 0, 2).reshape(n, nd).T)
    batch = _make_batch(games, thetas, G)
    pos_G = _layout(G)[1]
    x0 = np.zeros((D, G, STATE_DIM))
    x0[:, :, 0] = PAD_OFFSET + 10.0 * np.arange(G)
    x0[:, :, 1] = PAD_OFFSET
    ubar = np.zeros((D, T, G, CONTROL_DIM))
    for k in range(D):
        m = sizes[k]
        x0[k, :m] = x0s[k].reshape(m, STATE_DIM)
        if warms[k] is not None:
            ubar[k, :, :m] = warms[k]
    x0 = x0.reshape(D, n)
    xbar, ubar = _rollout_batch(A1T_G, BcatT_G, x0, np.zeros((D, T + 1, n)), ubar.reshape(D, T, nd), None, None,
                                None)
    lin_x, lin_u = xbar.copy(), ubar.copy()
    P_out = np.zeros((D, T, nd, n))
    a_out = np.zeros((D, T, nd))
    S_out = np.zeros((D, T, G, CONTROL_DIM, CONTROL_DIM))
    iterations = np.zeros(D, dtype=np.int64)
    converged = np.zeros(D, dtype=bool)
    failed = np.zeros(D, dtype=bool)
    active = np.ones(D, dtype=bool)
    change_last = np.zeros(D)
    while active.any():
        a = np.flatnonzero(active)
        Ga = int(sizes[a].max())  # the active games' largest size: drop padding agents no active game needs
        na, nda = STATE_DIM * Ga, CONTROL_DIM * Ga
        if Ga == G:
            A1T, BcatT, pos = A1T_G, BcatT_G, pos_G
        else:
            A1a, Ba = _joint_matrices(dt, Ga)
            A1T, BcatT, pos = A1a.T, Ba.transpose(1, 0, 2).reshape(na, nda).T, _layout(Ga)[1]
        sub = batch if a.size == D and Ga == G else batch.take(a, Ga)
        xa, ua, x0a = xbar[a, :, :na], ubar[a, :, :nda], x0[a, :na]
        q_index, q_values, l, c, r, players = _quadratize_batch(
            sub, xa.reshape(-1, T + 1, Ga, STATE_DIM).transpose(1, 0, 2, 3),
            ua.reshape(-1, T, Ga, CONTROL_DIM).transpose(1, 0, 2, 3))
        z_T = np.zeros(players.size * na * na)
        z_T[q_index] = q_values[T]
        lq = solve_double_integrator_games(dt, z_T.reshape(players.size, na, na), q_index, q_values[:T], l, c, r,
                                           config.temperature, config.rationality_repair, config.repair_shift,
                                           players=players)
        if not lq.ok.all():
            failed[a[~lq.ok]] = True
            active[a[~lq.ok]] = False
            keep = np.flatnonzero(lq.ok)
            a, xa, ua, x0a = a[keep], xa[keep], ua[keep], x0a[keep]
            lq = OwnControlBatch(lq.P[:, keep], lq.alpha[:, keep], lq.Sigma[:, keep], lq.repaired[keep], lq.ok[keep])
            if not a.size:
                continue
        Pk, ak = lq.P[..., pos], lq.alpha  # gains back in the agent-major layout
        P_out[a, :, :nda, :na] = Pk.transpose(1, 0, 2, 3)
        a_out[a, :, :nda] = ak.transpose(1, 0, 2)
        S_out[a, :, :Ga] = lq.Sigma.transpose(1, 0, 2, 3, 4)
        eta = np.ones(a.size)
        xs, us = _rollout_batch(A1T, BcatT, x0a, xa, ua, Pk, ak, eta)
        change = np.max(np.abs(xs - xa), axis=(1, 2))
        conv = change < config.tol
        budget = ~conv & (iterations[a] >= config.max_iterations)
        stop = conv | budget
        lin_x[a[stop], :, :na], lin_u[a[stop], :, :nda] = xa[stop], ua[stop]
        xbar[a[conv], :, :na], ubar[a[conv], :, :nda] = xs[conv], us[conv]
        converged[a[conv]] = True
        change_last[a[conv]] = change[conv]
        active[a[stop]] = False
        rest = np.flatnonzero(~stop)
        if not rest.size:
            continue
        for _ in range(config.max_backtracks):
            need = rest[change[rest] > config.trust_region]
            if not need.size:
                break
            eta[need] *= config.backtrack_factor
            xs[need], us[need] = _rollout_batch(A1T, BcatT, x0a[need], xa[need], ua[need], Pk[:, need],
                                                ak[:, need], eta[need])
            change[need] = np.max(np.abs(xs[need] - xa[need]), axis=(1, 2))
        xbar[a[rest], :, :na], ubar[a[rest], :, :nda] = xs[rest], us[rest]
        iterations[a[rest]] += 1
    # coincident_pairs needs a pair closer than DISTANCE_EPS at every step: test the last step for all games at once
    last = xbar[:, T].reshape(D, G, STATE_DIM)[..., :2]  # (D, G, 2)
    gap = np.sqrt(np.sum((last[:, :, None] - last[:, None]) ** 2, axis=-1))  # (D, G, G)
    real = np.arange(G)[None, :] < sizes[:, None]  # (D, G)
    close = np.any(np.triu((gap < DISTANCE_EPS) & real[:, :, None] & real[:, None, :], 1), axis=(1, 2))  # (D,)
    out: list[GamePolicySolution | None] = []
    for k, g in enumerate(games):
        if failed[k]:
            out.append(None)
            continue
        m = int(sizes[k])
        nk, dk = STATE_DIM * m, CONTROL_DIM * m
        states = xbar[k, :, :nk].copy()
        if converged[k]:
            message = f"trajectory change {change_last[k]:.2e} < tol {config.tol:g}"
        else:
            message = "iteration budget exhausted"
        conv_k = bool(converged[k])
        stuck = coincident_pairs(g, thetas[k], states) if close[k] else []
        if stuck:
            conv_k = False
            message = (f"agents {', '.join(f'{i} and {j}' for i, j in stuck)} stay coincident at every step "
                       f"(could not be separated); {message}")
        out.append(GamePolicySolution(
            converged=conv_k, iterations=int(iterations[k]), states=states,
            controls=ubar[k, :, :dk].reshape(T, m, CONTROL_DIM).copy(),
            P=P_out[k, :, :dk, :nk].reshape(T, m, CONTROL_DIM, nk).copy(),
            alpha=a_out[k, :, :dk].reshape(T, m, CONTROL_DIM).copy(), Sigma=S_out[k, :, :m].copy(),
            lin_states=lin_x[k, :, :nk].copy(), lin_controls=lin_u[k, :, :dk].reshape(T, m, CONTROL_DIM).copy(),
            message=message, game=g))
    return out


def solve_games(games, x0s, thetas, config: GameSolverConfig = GameSolverConfig(),
                initial_controls=None, pad_agents: bool = True) -> list[GamePolicySolution]:
    """Solve many games, each as :func:`solve_game` would, the compatible ones together in one batch.

    Games sharing horizon, step, features, terminal goal scale and proximity rate (and whose features are all in
    :data:`BATCHED_FEATURES`, with Gauss-Newton Hessians) are padded to the batch's largest game (pad_agents
    False: one batch per game size) and iterated together: every numpy call of the quadratization
    (:func:`_quadratize_batch`: only the interacting pairs and agent-obstacle pairs, each pair once), the LQ
    backward pass (:func:`mairl.lq.solve_double_integrator_games`: products by A and B by slicing, only the players
    with costs) and the forward pass serves all of them, so the per-call overhead that dominates small games is
    paid once per batch, not once per game (one padded batch measured faster than per-size batches on the crowd's
    and the forecaster's games). Each game keeps its own iterations, line search and stopping rule, and drops out
    when it stops (the batch shrinks to the active games' largest size), so its result equals solve_game's to
    rounding (padding agents carry exactly zero weight; tests/test_solve_games.py: 1e-9 relative). Any other game,
    and a game whose batched LQ pass fails, is solved by :func:`solve_game` (GamePolicySolution.from_solution).

    games: list of Game; x0s: per game (n,) or (N, 4); thetas: per game (N, F); initial_controls: None or per game
    None or (T, N, 2). Returns one GamePolicySolution per game, in order.
    """
    D = len(games)
    warms = [None] * D if initial_controls is None else list(initial_controls)
    out: list[GamePolicySolution | None] = [None] * D
    buckets: dict = {}
    checked = []
    for k, g in enumerate(games):
        th, x0 = _check_theta(g, thetas[k]), _check_x0(g, x0s[k])
        w = warms[k]
        if w is not None:
            w = np.asarray(w, dtype=float)
            shape = (g.horizon, g.num_agents, CONTROL_DIM)
            if w.shape != shape or not np.all(np.isfinite(w)):
                raise ValueError(f"solve_games: initial_controls[{k}] must be finite with shape {shape}, "
                                 f"got {w.shape}")
        checked.append((th, x0, w))
        key = _batch_key(g, config, pad_agents)
        if key is None:
            out[k] = GamePolicySolution.from_solution(solve_game(g, x0, th, config, w))
        else:
            buckets.setdefault(key, []).append(k)
    for ks in buckets.values():
        res = _solve_batch([games[k] for k in ks], [checked[k][1] for k in ks], [checked[k][0] for k in ks],
                           [checked[k][2] for k in ks], config)
        for k, sol in zip(ks, res, strict=True):
            if sol is None:
                th, x0, w = checked[k]
                sol = GamePolicySolution.from_solution(solve_game(games[k], x0, th, config, w))
            out[k] = sol
    return out
