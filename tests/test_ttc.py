"""The time-to-collision interaction term (mairl.features.ttc): derivatives, PSD Gauss-Newton Hessian, and what it
does to a game's best responses."""

from __future__ import annotations

import numpy as np
import pytest

from mairl import Game, GameSolverConfig, solve_game
from mairl.features import CROWD_FEATURES, FeatureParams, get_feature
from mairl.features.ttc import ttc_energy

TTC = get_feature("ttc")


def _random_scene(seed: int, n: int = 3) -> tuple[np.ndarray, FeatureParams]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 4)) * np.array([1.5, 1.5, 1.0, 1.0])
    return x, FeatureParams.create(rng.normal(size=(n, 2)), 1.0, 0.3, pair_weights=rng.uniform(0.2, 1.0, (n, n)))


def _fd_gradient(fn, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of fn (N, 4) -> (N,) : (N, N, 4)."""
    n = x.shape[0]
    g = np.zeros((n, n, 4))
    for k in range(n):
        for a in range(4):
            e = np.zeros_like(x)
            e[k, a] = h
            g[:, k, a] = (fn(x + e) - fn(x - e)) / (2 * h)
    return g


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_ttc_gradient_matches_finite_differences(seed):
    x, params = _random_scene(seed)
    terms = TTC(x, None, params)
    fd = _fd_gradient(lambda y: TTC(y, None, params, derivatives=False).value, x)
    assert np.allclose(terms.grad_x, fd, atol=1e-8, rtol=1e-6)


def test_ttc_obstacle_terms_match_finite_differences():
    x, _ = _random_scene(5, n=2)
    rng = np.random.default_rng(7)
    obstacles = rng.normal(size=(1, 3, 2)) * 2.0  # one time step (T+1 = 1), K = 3 obstacles
    velocities = rng.normal(size=(1, 3, 2))
    params = FeatureParams.create(np.zeros((2, 2)), 1.0, 0.3, obstacles=obstacles, obstacle_radii=0.25,
                                  obstacle_velocities=velocities)
    terms = TTC(x[None], None, params)  # inputs carry the (T+1) axis with obstacles
    fd = _fd_gradient(lambda y: TTC(y[None], None, params, derivatives=False).value[0], x)
    assert np.allclose(terms.grad_x[0], fd, atol=1e-8, rtol=1e-6)
    assert np.linalg.eigvalsh(terms.hess_x[0].reshape(2, 8, 8)).min() > -1e-12


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ttc_gauss_newton_hessian_is_psd(seed):
    x, params = _random_scene(seed, n=4)
    hess = TTC(x, None, params).hess_x.reshape(4, 16, 16)
    assert np.linalg.eigvalsh(hess).min() > -1e-12 * np.abs(hess).max()


def test_ttc_gauss_newton_is_the_exact_hessian_minus_the_curvature_of_the_residual():
    """E = r^2, r = exp(-q / 2): the exact Hessian is 2 grad r grad r^T + 2 r hess r, so it equals the Gauss-Newton
    one where r is linear (hess r = 0). Checked as the identity exact - GN = 2 r hess r with both sides by finite
    differences of the pair energy, and GN alone against 2 grad r grad r^T from differences of r."""
    z = np.array([-3.0, 0.2, 1.4, 0.1])  # closing in almost head-on
    contact = np.array(0.6)
    h = 1e-4

    def energy(v):
        return float(ttc_energy(v, contact, derivatives=False)[0])

    def r(v):
        return np.sqrt(energy(v))

    def fd_hess(fn):
        out = np.zeros((4, 4))
        for a in range(4):
            for b in range(4):
                ea, eb = np.eye(4)[a] * h, np.eye(4)[b] * h
                out[a, b] = (fn(z + ea + eb) - fn(z + ea - eb) - fn(z - ea + eb) + fn(z - ea - eb)) / (4 * h * h)
        return out

    e, dq, _ = ttc_energy(z, contact)
    gauss_newton = 0.5 * e * np.outer(dq, dq)
    grad_r = np.array([(r(z + np.eye(4)[a] * h) - r(z - np.eye(4)[a] * h)) / (2 * h) for a in range(4)])
    assert np.allclose(gauss_newton, 2 * np.outer(grad_r, grad_r), rtol=1e-5, atol=1e-9)
    assert np.allclose(fd_hess(energy) - gauss_newton, 2 * r(z) * fd_hess(r), rtol=1e-3, atol=1e-6)


def test_ttc_exact_hessian_is_indefinite_where_gauss_newton_is_not():
    params = FeatureParams.create(np.zeros((2, 2)), 1.3, 0.3)
    x = np.array([[0.0, 0.0, 1.3, 0.0], [3.0, 0.3, -1.3, 0.0]])
    exact = TTC(x, None, params, exact_hessian=True).hess_x.reshape(2, 8, 8)
    gn = TTC(x, None, params).hess_x.reshape(2, 8, 8)
    assert np.linalg.eigvalsh(exact[0]).min() < -1e-3
    assert np.linalg.eigvalsh(gn[0]).min() >= -1e-12


def test_ttc_is_finite_everywhere_including_coincident_and_equal_velocities():
    params = FeatureParams.create(np.zeros((2, 2)), 1.0, 0.3)
    for x in (np.zeros((2, 4)), np.array([[0.0, 0, 1, 0], [0.0, 0, 1, 0]]), np.array([[0.0, 0, 1, 0],
                                                                                       [1e-9, 0, 1, 0]])):
        terms = TTC(x, None, params)
        assert np.all(np.isfinite(terms.value)) and np.all(np.isfinite(terms.grad_x))
        assert np.all(np.isfinite(terms.hess_x))
        assert np.all(terms.value <= 1.0 + 1e-12)


def test_ttc_is_near_zero_on_parallel_paths_and_large_on_a_collision_course():
    params = FeatureParams.create(np.zeros((2, 2)), 1.3, 0.3)
    parallel = np.array([[0.0, 0.0, 1.3, 0.0], [0.0, 2.5, 1.3, 0.0]])  # side by side 2.5 m apart, same velocity
    diverging = np.array([[0.0, 0.0, 1.3, 0.0], [0.0, 2.5, 1.3, 0.5]])
    head_on = np.array([[0.0, 0.0, 1.3, 0.0], [6.0, 0.1, -1.3, 0.0]])  # 6 m apart, closing at 2.6 m/s
    assert TTC(parallel, None, params).value.max() < 1e-3
    assert TTC(diverging, None, params).value.max() < 1e-3
    # Karamouzas' energy at the time to closest approach (~2.3 s) of a pair that would touch
    t = 6.0 / 2.6
    assert TTC(head_on, None, params).value[0] > 0.5 * np.exp(-t / 3.0) / (1.0 + t) ** 2


def _head_on_game(ttc_weight: float) -> tuple[Game, np.ndarray, np.ndarray]:
    """Two walkers 8 m apart walking at each other at 1.3 m/s, 5 cm lateral offset (breaks the mirror symmetry)."""
    x0 = np.array([[0.0, 0.0, 1.3, 0.0], [8.0, 0.05, -1.3, 0.0]])
    goals = np.array([[4.0, 0.0], [4.0, 0.05]]) + np.array([[4.0, 0.0], [-4.0, 0.0]])
    game = Game.create(0.3, 10, goals, 1.3, 0.3, features=CROWD_FEATURES)
    theta = np.tile([0.05, 1.0, 0.5, 0.1, ttc_weight], (2, 1))
    return game, x0, theta


def test_ttc_makes_head_on_walkers_deviate_laterally_earlier():
    lateral = {}
    for w in (0.0, 5.0):
        game, x0, theta = _head_on_game(w)
        sol = solve_game(game, x0, theta, GameSolverConfig(tol=1e-4, max_iterations=100))
        assert sol.converged
        s = sol.agent_states
        lateral[w] = np.abs(s[:, 0, 1] - s[:, 1, 1] - (x0[0, 1] - x0[1, 1]))  # (T+1,) extra lateral separation
    early = 3  # 0.9 s in: the walkers are still ~5.7 m apart
    assert lateral[5.0][early] > 2.0 * lateral[0.0][early] + 0.01
    # and they end up further apart sideways when they pass
    assert lateral[5.0].max() > lateral[0.0].max()


def test_ttc_costs_nothing_to_walkers_on_parallel_paths():
    """Best response of parallel walkers 2.5 m apart: the ttc term changes (almost) nothing."""
    x0 = np.array([[0.0, 0.0, 1.3, 0.0], [0.0, 2.5, 1.3, 0.0]])
    goals = x0[:, :2] + np.array([4.0, 0.0])
    paths = []
    for w in (0.0, 5.0):
        game = Game.create(0.3, 10, goals, 1.3, 0.3, features=CROWD_FEATURES)
        theta = np.tile([0.05, 1.0, 0.5, 0.0, w], (2, 1))
        sol = solve_game(game, x0, theta, GameSolverConfig(tol=1e-6, max_iterations=100))
        paths.append(sol.agent_states)
    assert np.max(np.abs(paths[0] - paths[1])) < 5e-3
