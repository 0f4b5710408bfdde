"""Inverse RL: synthetic recovery of per-agent weights, feature matching, expectations, the population."""

import numpy as np
import pytest

from mairl.irl import (
    Demonstration,
    IRLConfig,
    action_log_likelihood,
    demonstration_from_positions,
    expected_feature_counts,
    fit_mairl,
    fit_maxent_irl,
    single_agent_demo,
)
from mairl.policy import sample_rollouts
from mairl.population import WeightPopulation
from mairl.solver import Game, GameSolverConfig, feature_counts, solve_game

TRUE_WEIGHTS = np.array([[0.2, 1.0, 1.0, 10.0], [0.3, 2.0, 1.5, 8.0], [0.1, 0.5, 0.7, 15.0]])
TEMPERATURE = 0.05  # the model's max-ent lambda, known to the learner


def crossing_demos(num_demos, seed=0, weights=TRUE_WEIGHTS, temperature=TEMPERATURE, horizon=20, dt=0.2):
    """Three agents (east-, west- and north-bound) with jittered starts and goals; each demonstration is one
    rollout sampled from the forward game's Gaussian policy with the known weights."""
    rng = np.random.default_rng(seed)
    solver = GameSolverConfig(tol=1e-4, temperature=temperature)
    demos = []
    for _ in range(num_demos):
        starts = np.array([[-3.5, 0.3], [3.5, -0.3], [0.0, -3.5]]) + rng.normal(0, 0.4, (3, 2))
        goals = np.array([[3.5, 0.3], [-3.5, -0.3], [0.0, 3.5]]) + rng.normal(0, 0.4, (3, 2))
        speed = rng.uniform(1.1, 1.5, 3)
        heading = (goals - starts) / np.linalg.norm(goals - starts, axis=1, keepdims=True)
        x0 = np.concatenate([starts, heading * speed[:, None]], axis=1)
        game = Game.create(dt, horizon, goals, speed, 0.3, terminal_goal_scale=10.0)
        sol = solve_game(game, x0, weights, solver)
        roll = sample_rollouts(sol.policy(), x0, 1, rng)
        demos.append(Demonstration(game, roll.states[0], roll.controls[0], np.arange(3)))
    return demos


@pytest.fixture(scope="module")
def demos():
    return crossing_demos(30)


@pytest.fixture(scope="module")
def learner_config():
    return IRLConfig(objective="likelihood", max_iterations=30, exact_sweeps=0,
                     solver=GameSolverConfig(tol=1e-4, max_iterations=100, temperature=TEMPERATURE))


def test_likelihood_recovers_every_weight_within_ten_percent(demos, learner_config):
    res = fit_mairl(demos, config=learner_config)
    assert res.converged
    assert res.weights.shape == (3, 4)
    rel = res.weights / TRUE_WEIGHTS - 1.0
    assert np.max(np.abs(rel)) < 0.10, rel
    assert res.objective[-1] < res.objective[0]  # the mean action NLL went down


def test_feature_matching_closes_the_feature_gap_by_ninety_percent(demos, learner_config):
    cfg = IRLConfig(objective="feature_matching", max_iterations=10, step_size=1.0, solver=learner_config.solver)
    res = fit_mairl(demos, config=cfg)
    assert res.gap_reduction >= 0.90
    assert np.all(res.weights >= cfg.min_weight)
    assert res.feature_gaps.shape == (res.iterations + 1, 3, 4)


def test_closed_form_expectations_match_monte_carlo():
    demo = crossing_demos(1, seed=5, temperature=0.5)[0]
    sol = solve_game(demo.game, demo.x0, TRUE_WEIGHTS, GameSolverConfig(tol=1e-4, temperature=0.5))
    noise = np.random.default_rng(0).standard_normal((40_000, 20, 3, 2))
    expected = expected_feature_counts(demo.game, sol, demo.x0, noise)
    roll = sample_rollouts(sol.policy(), demo.x0, 40_000, noise=noise)
    mc = feature_counts(demo.game, roll.states, roll.controls)  # (M, N, F)
    for k, name in enumerate(demo.game.features):
        if name in ("goal", "effort"):  # closed form vs. sample mean of the same rollouts
            se = mc[:, :, k].std(axis=0) / np.sqrt(mc.shape[0])
            assert np.all(np.abs(expected[:, k] - mc[:, :, k].mean(axis=0)) < 5 * se + 1e-9)
        else:  # sampled: identical by construction with the same noise
            np.testing.assert_allclose(expected[:, k], mc[:, :, k].mean(axis=0), rtol=1e-10)


def test_action_log_likelihood_is_the_gaussian_formula():
    demo = crossing_demos(1, seed=6)[0]
    sol = solve_game(demo.game, demo.x0, TRUE_WEIGHTS, GameSolverConfig(tol=1e-4, temperature=TEMPERATURE))
    pol = sol.policy()
    total = np.zeros(3)
    for t in range(demo.game.horizon):
        for i in range(3):
            mean = pol.k[t, i] - pol.K[t, i] @ demo.states[t].reshape(-1)
            r = demo.controls[t, i] - mean
            S = pol.Sigma[t, i]
            total[i] += -0.5 * (r @ np.linalg.solve(S, r) + np.log(np.linalg.det(S)) + 2 * np.log(2 * np.pi))
    np.testing.assert_allclose(action_log_likelihood(sol, demo), total, rtol=1e-10)


def test_maxent_shares_one_weight_vector_and_sees_others_as_constant_velocity(demos):
    single = single_agent_demo(demos[0], 1)
    assert single.game.num_agents == 1
    obstacles = single.game.params.obstacles  # (T+1, 2, 2): agents 0 and 2 at constant velocity
    x0 = demos[0].states[0]
    np.testing.assert_allclose(obstacles[5, 0], x0[0, :2] + 5 * 0.2 * x0[0, 2:], atol=1e-12)
    cfg = IRLConfig(objective="feature_matching", max_iterations=3, step_size=1.0,
                    solver=GameSolverConfig(tol=1e-3, temperature=TEMPERATURE))
    res = fit_maxent_irl(demos[:5], config=cfg)
    assert res.weights.shape == (1, 4) and res.gap_reduction > 0


def test_demonstration_from_positions_derives_velocities_and_controls():
    t = np.arange(6) * 0.4
    xy = np.stack([np.stack([1.0 * t + 0.5 * 0.25 * t**2, np.zeros_like(t)], -1)])  # (1, 6, 2): a = 0.25 m/s^2
    demo = demonstration_from_positions(xy, 0.4)
    np.testing.assert_allclose(demo.states[2:, 0, 2], 1.0 + 0.25 * (t[2:] - 0.2), atol=1e-12)  # mid-interval
    np.testing.assert_allclose(demo.controls[1:, 0], [[0.25, 0.0]] * 4, atol=1e-12)
    np.testing.assert_allclose(demo.game.params.goals, xy[:, -1])
    with pytest.raises(ValueError, match="xy must have shape"):
        demonstration_from_positions(xy[:, :2], 0.4)


def test_population_fit_sample_and_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    logs = rng.multivariate_normal([0.0, 1.0, -1.0, 2.0], np.diag([0.1, 0.2, 0.05, 0.3]), size=4000)
    pop = WeightPopulation.fit(np.exp(logs), ("goal", "speed", "effort", "proximity"))
    np.testing.assert_allclose(pop.log_mean, [0.0, 1.0, -1.0, 2.0], atol=0.03)
    np.testing.assert_allclose(np.diag(pop.log_cov), [0.1, 0.2, 0.05, 0.3], rtol=0.1)
    a = pop.sample(5, np.random.default_rng(1))
    np.testing.assert_array_equal(a, pop.sample(5, np.random.default_rng(1)))
    pop.save(tmp_path / "w.json")
    back = WeightPopulation.load(tmp_path / "w.json")
    np.testing.assert_allclose(back.log_cov, pop.log_cov)
    assert back.features == pop.features
    with pytest.raises(ValueError, match="positive"):
        WeightPopulation.fit(-np.ones((3, 4)), pop.features)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        WeightPopulation.load(tmp_path / "bad.json")


def test_bad_demonstrations_are_rejected():
    game = Game.create(0.2, 5, [[1.0, 0.0]], 1.0, 0.3)
    with pytest.raises(ValueError, match="states must have shape"):
        Demonstration(game, np.zeros((5, 1, 4)), np.zeros((5, 1, 2)), [0])
    with pytest.raises(ValueError, match="NaN"):
        Demonstration(game, np.full((6, 1, 4), np.nan), np.zeros((5, 1, 2)), [0])
