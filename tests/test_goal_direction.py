"""The goal-direction feature (issue 15 item 4): derivatives, PSD Gauss-Newton Hessian, and distant goals do not
change the walking speed (the squared goal distance does)."""

import numpy as np

from mairl.features import FeatureParams, get_feature
from mairl.features.goal_direction import ARRIVAL_RADIUS, GOAL_DIRECTION_FEATURES
from mairl.solver import Game, GameSolverConfig, solve_game


def _numeric_grad(fun, x, eps=1e-6):
    out = np.zeros(fun(x).shape + x.shape[-2:])
    for k in range(x.shape[-2]):
        for a in range(x.shape[-1]):
            hi, lo = x.copy(), x.copy()
            hi[..., k, a] += eps
            lo[..., k, a] -= eps
            out[..., k, a] = (fun(hi) - fun(lo)) / (2 * eps)
    return out


def test_value_is_the_velocity_error_against_the_desired_velocity():
    params = FeatureParams.create([[30.0, 0.0], [0.0, 0.0]], [1.2, 1.0], 0.25)
    x = np.array([[0.0, 0.0, 1.2, 0.0], [0.0, 0.0, 0.3, 0.4]])
    value = get_feature("goal_direction")(x, None, params).value
    far = 1.2 * 30.0 / np.sqrt(900.0 + ARRIVAL_RADIUS**2)  # desired speed toward a goal 30 m ahead
    np.testing.assert_allclose(value, [(1.2 - far) ** 2, 0.25])  # at the goal the desired velocity is zero


def test_gradient_and_gauss_newton_hessian_on_a_batch():
    rng = np.random.default_rng(4)
    params = FeatureParams.create(rng.normal(size=(3, 2)) * 20, rng.uniform(0.5, 1.5, 3), 0.25)
    x = rng.normal(size=(5, 3, 4)) * np.array([5.0, 5.0, 1.0, 1.0])
    feat = get_feature("goal_direction")
    terms = feat(x, None, params)
    np.testing.assert_allclose(terms.grad_x, _numeric_grad(lambda z: feat(z, None, params).value, x), atol=1e-6)
    hess = terms.hess_x.reshape(5, 3, 12, 12)
    assert np.linalg.eigvalsh(hess).min() >= -1e-10
    # Gauss-Newton = 2 J^T J with J = [s M, I]: its velocity block is exactly 2 I
    np.testing.assert_allclose(terms.hess_local[..., 2:, 2:], np.broadcast_to(2 * np.eye(2), (5, 3, 2, 2)))


def _walk(features, goal_x, theta):
    game = Game.create(0.4, 12, [[goal_x, 0.0]], [1.2], 0.25, features=features, terminal_goal_scale=1.0)
    sol = solve_game(game, np.array([0.0, 0.0, 1.2, 0.0]), np.array([theta]),
                     GameSolverConfig(tol=1e-6, max_iterations=100))
    assert sol.converged
    return np.linalg.norm(sol.agent_states[:, 0, 2:], axis=-1)  # (T+1,) speeds


def test_a_distant_goal_does_not_change_the_walking_speed():
    theta = [1.0, 1.0, 1.0, 0.0]  # goal_direction, speed, effort, proximity
    near, far = _walk(GOAL_DIRECTION_FEATURES, 30.0, theta), _walk(GOAL_DIRECTION_FEATURES, 60.0, theta)
    np.testing.assert_allclose(near, 1.2, atol=2e-3)
    np.testing.assert_allclose(far, 1.2, atol=1e-3)
    # the paper's squared distance pulls the walker ahead of its schedule, more the farther the goal
    sq_near = _walk(("goal", "speed", "effort", "proximity"), 30.0, [0.01, 1.0, 1.0, 0.0])
    sq_far = _walk(("goal", "speed", "effort", "proximity"), 60.0, [0.01, 1.0, 1.0, 0.0])
    assert sq_near.max() > 1.3 and sq_far.max() > sq_near.max() + 0.1
