"""Gaussian feedback policies: sampled rollouts against the closed-form moments, determinism."""

import numpy as np
import pytest

from mairl.policy import propagate_moments, sample_rollouts
from mairl.scenes import three_agent_crossing
from mairl.solver import GameSolverConfig, solve_game


@pytest.fixture(scope="module")
def crossing_policy():
    game, x0, theta = three_agent_crossing(horizon=20)
    sol = solve_game(game, x0, theta, GameSolverConfig(temperature=0.5))
    return sol, x0


def test_sample_moments_match_the_closed_form(crossing_policy):
    sol, x0 = crossing_policy
    policy = sol.policy()
    M = 100_000
    roll = sample_rollouts(policy, x0, M, np.random.default_rng(0))
    mom = propagate_moments(policy, x0)
    states = roll.states.reshape(M, policy.horizon + 1, -1)
    for t in (5, 12, 20):
        mean, cov = mom.mean[t], mom.cov[t]
        std = np.sqrt(np.diag(cov))
        assert np.all(np.abs(states[:, t].mean(0) - mean) < 5 * std / np.sqrt(M) + 1e-12)
        sample_cov = np.cov(states[:, t].T)
        tol = 5 * np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / M)
        assert np.all(np.abs(sample_cov - cov) < tol + 1e-12)
    # The policy mean rollout is the solver's nominal trajectory.
    np.testing.assert_allclose(mom.mean, sol.states, atol=1e-6)
    np.testing.assert_allclose(mom.control_mean, sol.controls, atol=1e-6)


def test_control_samples_have_the_policy_covariance(crossing_policy):
    sol, x0 = crossing_policy
    policy = sol.policy()
    M = 50_000
    roll = sample_rollouts(policy, x0, M, np.random.default_rng(1))
    u0 = roll.controls[:, 0]  # (M, N, 2): the initial state is known, so u_0 ~ N(k - K x0, Sigma_0)
    for i in range(3):
        cov = policy.Sigma[0, i]
        tol = 5 * np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / M)
        assert np.all(np.abs(np.cov(u0[:, i].T) - cov) < tol)


def test_same_seed_same_samples_and_common_random_numbers(crossing_policy):
    sol, x0 = crossing_policy
    policy = sol.policy()
    a = sample_rollouts(policy, x0, 7, np.random.default_rng(42))
    b = sample_rollouts(policy, x0, 7, np.random.default_rng(42))
    c = sample_rollouts(policy, x0, 7, np.random.default_rng(43))
    np.testing.assert_array_equal(a.states, b.states)
    assert not np.array_equal(a.states, c.states)
    noise = np.random.default_rng(42).standard_normal((7, policy.horizon, 3, 2))
    d = sample_rollouts(policy, x0, 7, noise=noise)
    np.testing.assert_array_equal(a.states, d.states)
    assert a.states.shape == (7, 21, 3, 4) and a.controls.shape == (7, 20, 3, 2)


def test_sampling_without_a_generator_is_an_error(crossing_policy):
    sol, x0 = crossing_policy
    with pytest.raises(ValueError, match="Generator"):
        sample_rollouts(sol.policy(), x0, 3)
    with pytest.raises(ValueError, match="x0 must have shape"):
        sample_rollouts(sol.policy(), x0[:3], 3, np.random.default_rng(0))
