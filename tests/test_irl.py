"""Inverse RL: synthetic recovery of per-agent weights, feature matching, expectations, the population."""

from dataclasses import replace

import numpy as np
import pytest

from mairl.irl import (
    Demonstration,
    IRLConfig,
    _stack_groups,
    action_log_likelihood,
    adapt_weights,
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
    # 15 demonstrations identify every weight within 10 % (7.5 % measured; 12 do not: 95 %, unconverged), at half
    # the cost of the 30 used before (8.8 %)
    return crossing_demos(15)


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
    noise = np.random.default_rng(0).standard_normal((10_000, 20, 3, 2))
    expected = expected_feature_counts(demo.game, sol, demo.x0, noise)
    roll = sample_rollouts(sol.policy(), demo.x0, 10_000, noise=noise)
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


def test_prior_makes_the_fit_a_map_estimate_between_prior_and_data(demos, learner_config):
    """With a log-normal prior the likelihood fit is the MAP estimate. At the optimum of NLL + penalty, where the
    penalty is the prior's squared Mahalanobis distance / 2, it can neither beat the MLE's NLL nor lie farther
    from the prior mean than the MLE does; a very tight prior pins the weights to the prior median."""
    few = demos[:4]
    feats = few[0].game.features
    mle = fit_mairl(few, config=learner_config)
    prior = WeightPopulation(feats, np.log(2.0 * TRUE_WEIGHTS.mean(axis=0)), 0.05 * np.eye(4))
    init = np.tile(prior.median, (3, 1))
    map_ = fit_mairl(few, init_weights=init, config=learner_config, prior=prior)
    assert map_.converged

    def dist2(w):
        z = np.log(w) - prior.log_mean
        return np.einsum("kf,fg,kg->k", z, np.linalg.inv(prior.log_cov), z)

    assert np.all(dist2(map_.weights) < dist2(mle.weights))
    assert map_.objective[-1] >= mle.objective[-1] - 1e-3  # the MAP pays in likelihood
    tight = WeightPopulation(feats, prior.log_mean, 1e-8 * np.eye(4))
    pinned = fit_mairl(few, init_weights=init, config=learner_config, prior=tight)
    np.testing.assert_allclose(pinned.weights, init, rtol=1e-3)
    with pytest.raises(ValueError, match="prior's features"):
        fit_mairl(few, init_weights=init, config=learner_config,
                  prior=WeightPopulation(("a", "b", "c", "d"), prior.log_mean, prior.log_cov))


def walker_demos(num, theta, role=0, seed=0, horizon=12, dt=0.4):
    """One-agent demonstrations sampled from the forward game of a lone walker with weights theta (F,)."""
    rng = np.random.default_rng(seed)
    solver = GameSolverConfig(tol=1e-6, temperature=TEMPERATURE)
    out = []
    for _ in range(num):
        speed = rng.uniform(0.8, 1.6)
        x0 = np.array([[0.0, 0.0, speed * rng.uniform(0.6, 1.2), rng.normal(0, 0.3)]])
        game = Game.create(dt, horizon, [[horizon * dt * speed, rng.normal(0, 1.0)]], speed, 0.3)
        sol = solve_game(game, x0, theta[None], solver)
        roll = sample_rollouts(sol.policy(), x0, 1, rng)
        out.append(Demonstration(game, roll.states[0], roll.controls[0], np.array([role])))
    return out


def test_batched_likelihood_terms_equal_one_at_a_time(demos, learner_config):

    sols = [solve_game(d.game, d.x0, TRUE_WEIGHTS, learner_config.solver) for d in demos[:3]]
    members = [(d, s.lin_states, s.lin_controls) for d, s in zip(demos[:3], sols, strict=True)]
    (group,) = _stack_groups(members, learner_config)
    w = TRUE_WEIGHTS[None] * np.exp(np.random.default_rng(0).normal(0, 0.2, (4, 3, 4)))
    terms = group.loglik_terms(w, learner_config)
    assert terms.shape == (4, 3)
    for p in range(4):
        np.testing.assert_allclose(terms[p].sum(), group.loglik(w[p], learner_config), rtol=1e-10)


def test_adaptation_recovers_a_walkers_weights_and_keeps_the_prior_where_data_say_nothing(learner_config):
    """A lone walker's goal, speed and effort weights are recovered from its actions under a broad prior; it has
    nobody to avoid, so its proximity weight is not identified and stays at the prior's. The objective separates
    over roles: two walkers adapted together get what each gets alone."""

    theta = TRUE_WEIGHTS[1]
    feats = ("goal", "speed", "effort", "proximity")
    broad = WeightPopulation(feats, np.log(TRUE_WEIGHTS[0]), 4.0 * np.eye(4))
    cfg = replace(learner_config, block_trust=3.0)
    est = adapt_weights(walker_demos(40, theta), broad, config=cfg, iterations=50)[0]
    np.testing.assert_allclose(est[:3], theta[:3], rtol=0.10)
    np.testing.assert_allclose(est[3], broad.median[3], rtol=1e-6)
    other = walker_demos(10, TRUE_WEIGHTS[2], role=1, seed=1)
    both = adapt_weights(walker_demos(10, theta) + other, broad, config=cfg, iterations=50)
    alone = adapt_weights([Demonstration(d.game, d.states, d.controls, np.array([0])) for d in other], broad,
                          config=cfg, iterations=50)
    np.testing.assert_allclose(both[1], alone[0], rtol=1e-3)
    with pytest.raises(ValueError, match="one agent"):
        adapt_weights(crossing_demos(1), broad, config=cfg)

