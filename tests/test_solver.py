"""The iterative LQ max-ent game solver on quadratic, head-on and crossing games."""

import numpy as np
import pytest

from mairl.dynamics import agent_slice
from mairl.lq import solve_lq_game
from mairl.scenes import three_agent_crossing, two_agents_head_on
from mairl.solver import Game, GameSolverConfig, feature_counts, player_costs, solve_game


def _min_centre_distance_minus_radii(sol):
    pos = sol.agent_states[:, :, :2]
    n = pos.shape[1]
    dist = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    radii = sol.game.params.radii
    margin = dist - (radii[:, None] + radii[None, :]) + np.eye(n) * 1e9
    return margin.min()


@pytest.mark.parametrize("builder", [two_agents_head_on, three_agent_crossing])
def test_agents_pass_without_overlap_and_reach_their_goals(builder):
    game, x0, theta = builder()
    sol = solve_game(game, x0, theta)
    assert sol.converged, sol.diagnostics.message
    assert _min_centre_distance_minus_radii(sol) > 0.0  # min centre distance > r_i + r_j
    final = sol.agent_states[-1, :, :2]
    assert np.all(np.linalg.norm(final - game.params.goals, axis=-1) < 0.5)


def test_head_on_agents_swerve_to_opposite_sides():
    game, x0, theta = two_agents_head_on()
    sol = solve_game(game, x0, theta)
    lateral = sol.agent_states[:, :, 1]
    mid = np.argmin(np.abs(sol.agent_states[:, 0, 0] - sol.agent_states[:, 1, 0]))
    assert lateral[mid, 0] > 0.1 and lateral[mid, 1] < -0.1  # each keeps to its side of the offset


def _quadratic_game(num_agents=3, horizon=15, dt=0.2):
    rng = np.random.default_rng(3)
    goals = rng.uniform(-3, 3, (num_agents, 2))
    game = Game.create(dt, horizon, goals, 1.3, 0.3, features=("goal", "effort"), terminal_goal_scale=5.0)
    x0 = np.concatenate([rng.uniform(-3, 3, (num_agents, 2)), rng.normal(size=(num_agents, 2))], axis=1)
    theta = np.column_stack([rng.uniform(0.1, 1.0, num_agents), rng.uniform(0.5, 2.0, num_agents)])
    return game, x0.reshape(-1), theta


def test_quadratic_game_converges_in_one_iteration_to_the_lq_solution():
    game, x0, theta = _quadratic_game()
    T, N, n = game.horizon, game.num_agents, game.state_dim
    sol = solve_game(game, x0, theta, GameSolverConfig(trust_region=np.inf, tol=1e-9))
    assert sol.converged and sol.iterations == 1
    # The same game written directly in absolute coordinates.
    A, B = game.matrices()
    Q = np.zeros((N, T + 1, n, n))
    l = np.zeros((N, T + 1, n))
    R = np.zeros((N, T, N, 2, 2))
    w = np.ones(T + 1)
    w[-1] = game.terminal_goal_scale
    for i in range(N):
        p = agent_slice(i).start
        for t in range(T + 1):
            Q[i, t, p:p + 2, p:p + 2] = 2 * theta[i, 0] * w[t] * np.eye(2)
            l[i, t, p:p + 2] = -2 * theta[i, 0] * w[t] * game.params.goals[i]
        R[i, :, i] = 2 * theta[i, 1] * np.eye(2)
    lq = solve_lq_game(A, B, Q, l, R, np.zeros((N, T, N, 2)))
    x = x0.copy()
    for t in range(T):
        u = -np.einsum("idn,n->id", lq.P[t], x) - lq.alpha[t]
        np.testing.assert_allclose(sol.controls[t], u, atol=1e-8)
        x = A[t] @ x + np.einsum("ind,id->n", B[t], u)
        np.testing.assert_allclose(sol.states[t + 1], x, atol=1e-8)
    np.testing.assert_allclose(sol.lq.alpha, 0.0, atol=1e-8)  # the nominal is the equilibrium


def test_converged_solution_is_a_feedback_nash_stationary_point():
    # No player can lower its cost to first order by changing its own controls while the others follow their
    # feedback strategies u_j = u_bar_j - P_j (x - x_bar) (feedback, not open-loop, Nash).
    game, x0, theta = three_agent_crossing()
    sol = solve_game(game, x0, theta, GameSolverConfig(tol=1e-7, max_iterations=300))
    assert sol.converged
    T, N = game.horizon, game.num_agents
    A, B = game.matrices()
    xbar, ubar, P = sol.lin_states, sol.lin_controls, sol.lq.P
    rng = np.random.default_rng(0)

    def cost_of_deviation(i, step, direction):
        x = x0.copy()
        xs, us = [x], []
        for t in range(T):
            u = ubar[t] - np.einsum("jdn,n->jd", P[t], x - xbar[t])
            u[i] = ubar[t, i] + step * direction[t]
            x = A[t] @ x + np.einsum("jnd,jd->n", B[t], u)
            xs.append(x)
            us.append(u)
        return player_costs(game, theta, np.array(xs).reshape(T + 1, N, 4), np.array(us))[i]

    for i in range(N):
        direction = rng.normal(size=(T, 2))
        eps = 1e-4
        slope = (cost_of_deviation(i, eps, direction) - cost_of_deviation(i, -eps, direction)) / (2 * eps)
        curvature = (cost_of_deviation(i, 0.1, direction) + cost_of_deviation(i, -0.1, direction)
                     - 2 * cost_of_deviation(i, 0.0, direction)) / 0.01
        assert curvature > 0  # a minimum along the direction, not a saddle
        assert abs(slope) < 1e-4 * curvature  # first-order stationary relative to the local curvature


def test_exact_hessians_need_the_repair_and_it_keeps_every_covariance_positive_definite():
    game, x0, theta = two_agents_head_on()
    for repair in ("eig_clip", "diag_shift"):
        sol = solve_game(game, x0, theta, GameSolverConfig(exact_hessian=True, rationality_repair=repair))
        assert sol.converged
        assert sol.diagnostics.repaired_blocks_total > 0
        sig = sol.lq.Sigma
        np.testing.assert_allclose(sig, np.swapaxes(sig, -1, -2), atol=1e-12)
        assert np.linalg.eigvalsh(sig).min() > 0
        if sol.diagnostics.repaired_blocks:
            assert sol.diagnostics.entropy_change != 0.0
    failed = solve_game(game, x0, theta, GameSolverConfig(exact_hessian=True, rationality_repair="none"))
    assert not failed.converged and "not positive definite" in failed.diagnostics.message


def test_gauss_newton_game_needs_no_repair():
    game, x0, theta = three_agent_crossing()
    sol = solve_game(game, x0, theta, GameSolverConfig(rationality_repair="none"))
    assert sol.converged and sol.diagnostics.repaired_blocks_total == 0


def test_iteration_budget_exhaustion_is_reported_not_raised():
    game, x0, theta = three_agent_crossing()
    sol = solve_game(game, x0, theta, GameSolverConfig(max_iterations=2))
    assert not sol.converged and sol.iterations == 2
    assert "budget" in sol.diagnostics.message


def test_feature_counts_weight_the_terminal_goal():
    game, x0, theta = _quadratic_game(num_agents=1, horizon=2)
    states = np.zeros((3, 1, 4))
    states[:, 0, 0] = [0.0, 1.0, 2.0]
    controls = np.ones((2, 1, 2))
    g = game.params.goals[0]
    expected_goal = sum(np.sum((states[t, 0, :2] - g) ** 2) * (5.0 if t == 2 else 1.0) for t in range(3))
    np.testing.assert_allclose(feature_counts(game, states, controls)[0], [expected_goal, 4.0])


def test_bad_theta_and_x0_are_rejected_with_their_names():
    game, x0, theta = three_agent_crossing()
    with pytest.raises(ValueError, match=r"theta must have shape \(3, 4\)"):
        solve_game(game, x0, theta[:2])
    bad = theta.copy()
    bad[1, game.feature_index("effort")] = 0.0
    with pytest.raises(ValueError, match="effort"):
        solve_game(game, x0, bad)
    with pytest.raises(ValueError, match="x0"):
        solve_game(game, x0[:5], theta)
    with pytest.raises(ValueError, match="x0 contains NaN"):
        solve_game(game, np.full_like(x0, np.nan), theta)
