"""The batched solver is the one-by-one solver, faster: mairl.solver.solve_games gives every game the result of
mairl.solve_game (same convergence and iteration count; states, controls, gains, feedforward and covariances equal
to 1e-9 relative), whatever the mix of game sizes, obstacles, robot rows and warm starts in the batch; the
double-integrator LQ pass equals the generic coupled backward pass; and the MAIRL crowd acts the same on the
batched path as on the reference path (MairlCrowd(batched=False)), tick by tick, on the same world states."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mairl import DoubleIntegrator, Game, GameSolverConfig, solve_game
from mairl.dynamics import constant_velocity_rollout
from mairl.features import CROWD_FEATURES, DEFAULT_FEATURES, FeatureParams
from mairl.lq import component_major, solve_double_integrator_games, solve_lq_game
from mairl.solver import solve_games
from socnav.crowds import MairlCrowd
from socnav.planners import make_planner
from socnav.rollout import run_episode
from socnav.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
RTOL = 1e-9


def random_games(rng: np.random.Generator, count: int, features: tuple[str, ...], horizon: int = 10,
                 dt: float = 0.3, max_size: int = 6, obstacles: bool = True):
    """Crowd-like games: 1..max_size agents within a few metres, some with a robot row (pair weights to it w,
    none from it), some with constant-velocity obstacles, some warm-started."""
    games, x0s, thetas, warms = [], [], [], []
    base = {"goal": 0.01, "speed": 0.27, "effort": 0.36, "proximity": 0.004, "ttc": 0.09}
    mean = np.array([base[f] for f in features])
    for k in range(count):
        m = int(rng.integers(1, max_size + 1))
        pos = rng.uniform(-3.0, 3.0, (m, 2))
        vel = rng.normal(0.0, 1.0, (m, 2))
        pair = np.ones((m, m)) - np.eye(m)
        if m > 1 and k % 3 == 0:  # the last agent is a robot: seen with weight 0.7, blind to the others
            pair[:-1, -1], pair[-1, :] = 0.7, 0.0
        obs = ov = None
        orad = 0.0
        kk = int(rng.integers(0, 5)) if obstacles else 0
        if kk:
            op, ovv = rng.uniform(-5.0, 5.0, (kk, 2)), rng.normal(0.0, 1.0, (kk, 2))
            obs = constant_velocity_rollout(op, ovv, dt * np.arange(horizon + 1)).transpose(1, 0, 2)
            ov = np.broadcast_to(ovv[None], obs.shape) if k % 2 else None
            orad = rng.uniform(0.2, 0.35, kk)
        params = FeatureParams.create(pos + rng.normal(0.0, 3.0, (m, 2)), rng.uniform(0.8, 1.5, m),
                                      rng.uniform(0.2, 0.3, m), pair, obs, orad, obstacle_velocities=ov)
        games.append(Game(DoubleIntegrator(dt), horizon, params, features, 10.0))
        x0s.append(np.hstack([pos, vel]))
        thetas.append(mean * rng.uniform(0.5, 2.0, (m, len(features))))
        warms.append(rng.normal(0.0, 0.3, (horizon, m, 2)) if k % 2 else None)
    return games, x0s, thetas, warms


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(a))), 1e-12))


def assert_same(ref, new) -> None:
    assert new.converged == ref.converged and new.iterations == ref.iterations
    for name, a, b in (("states", ref.states, new.states), ("controls", ref.controls, new.controls),
                       ("P", ref.lq.P, new.P), ("alpha", ref.lq.alpha, new.alpha),
                       ("Sigma", ref.lq.Sigma, new.Sigma), ("lin_states", ref.lin_states, new.lin_states),
                       ("lin_controls", ref.lin_controls, new.lin_controls)):
        assert a.shape == b.shape, name
        assert rel(a, b) < RTOL, (name, rel(a, b))


@pytest.mark.parametrize("pad_agents", [True, False])
def test_batched_crowd_games_equal_one_by_one_solves(pad_agents: bool) -> None:
    games, x0s, thetas, warms = random_games(np.random.default_rng(1), 24, CROWD_FEATURES)
    config = GameSolverConfig(tol=0.1, max_iterations=8)
    new = solve_games(games, x0s, thetas, config, warms, pad_agents=pad_agents)
    for g, x0, th, w, sol in zip(games, x0s, thetas, warms, new, strict=True):
        assert_same(solve_game(g, x0, th, config, initial_controls=w), sol)


def test_batched_predictor_games_equal_one_by_one_solves() -> None:
    """The forecaster's games: the paper's four features, 12 steps of 0.4 s, tight tolerance, many iterations."""
    games, x0s, thetas, _ = random_games(np.random.default_rng(2), 16, DEFAULT_FEATURES, horizon=12, dt=0.4,
                                         max_size=5, obstacles=False)
    config = GameSolverConfig(tol=1e-2, max_iterations=30)
    new = solve_games(games, x0s, thetas, config)
    assert max(s.iterations for s in new) > 2
    for g, x0, th, sol in zip(games, x0s, thetas, new, strict=True):
        assert_same(solve_game(g, x0, th, config), sol)
        # the policy's moments reproduce the mean trajectory the solver returned
        assert np.allclose(sol.policy().K, solve_game(g, x0, th, config).policy().K, rtol=0, atol=1e-9)


def test_games_outside_the_batched_features_are_solved_by_solve_game_bit_for_bit() -> None:
    games, x0s, thetas, _ = random_games(np.random.default_rng(3), 4, CROWD_FEATURES, max_size=3)
    config = GameSolverConfig(tol=0.1, max_iterations=8, exact_hessian=True)
    for g, x0, th, sol in zip(games, x0s, thetas, solve_games(games, x0s, thetas, config), strict=True):
        ref = solve_game(g, x0, th, config)
        assert np.array_equal(ref.states, sol.states) and np.array_equal(ref.lq.P, sol.P)


def test_bad_initial_controls_name_the_game() -> None:
    games, x0s, thetas, _ = random_games(np.random.default_rng(4), 2, CROWD_FEATURES, max_size=2)
    with pytest.raises(ValueError, match=r"initial_controls\[1\]"):
        solve_games(games, x0s, thetas, GameSolverConfig(), [None, np.zeros((3, 1, 2))])


def test_double_integrator_lq_pass_equals_the_coupled_backward_pass() -> None:
    """solve_double_integrator_games (component-major, sparse Q) against solve_lq_game on the same LQ games."""
    rng = np.random.default_rng(5)
    T, D, N, dt = 6, 3, 3, 0.3
    n = 4 * N
    A, B = DoubleIntegrator(dt).joint(N)
    M = rng.normal(size=(D, N, T + 1, n, n))
    Q = 0.1 * M @ np.swapaxes(M, -1, -2)  # PSD
    l = rng.normal(size=(D, N, T + 1, n))
    c = rng.uniform(0.5, 1.0, (D, N))
    r = rng.normal(size=(D, N, T, 2))
    cm = component_major(N)
    Qc = Q[..., cm, :][..., cm]
    batch = solve_double_integrator_games(dt, Qc[:, :, T], np.arange(D * N * n * n),
                                          Qc[:, :, :T].transpose(2, 0, 1, 3, 4).reshape(T, -1),
                                          l[..., cm].transpose(2, 0, 1, 3), c, r.transpose(2, 0, 1, 3))
    assert batch.ok.all()
    idx = np.arange(N)
    for k in range(D):
        R = np.zeros((N, T, N, 2, 2))
        R[idx, :, idx] = c[k][:, None, None, None] * np.eye(2)
        rr = np.zeros((N, T, N, 2))
        rr[idx, :, idx] = r[k]
        ref = solve_lq_game(np.broadcast_to(A, (T, n, n)), np.broadcast_to(B, (T, N, n, 2)), Q[k], l[k], R, rr)
        P = np.empty((T, 2 * N, n))
        P[..., cm] = batch.P[:, k]
        assert rel(ref.P.reshape(T, 2 * N, n), P) < RTOL
        assert rel(ref.alpha.reshape(T, -1), batch.alpha[:, k]) < RTOL
        assert rel(ref.Sigma, batch.Sigma[:, k]) < RTOL


class Twin:
    """A crowd that acts with the reference MairlCrowd(batched=False) and records what the batched crowd would
    have done on exactly the same inputs (its generator a copy of the reference's before each call)."""

    def __init__(self) -> None:
        self.ref, self.new = MairlCrowd(batched=False), MairlCrowd()
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = []

    def reset(self, scenario, pedestrians, rng) -> None:  # noqa: ANN001
        self.new.reset(scenario, pedestrians, copy.deepcopy(rng))
        self.ref.reset(scenario, pedestrians, rng)

    def act(self, world, robot, rng) -> np.ndarray:  # noqa: ANN001
        mine = self.new.act(world, robot, copy.deepcopy(rng))
        out = self.ref.act(world, robot, rng)
        self.pairs.append((out, mine))
        return out


def test_batched_crowd_acts_like_the_reference_crowd_on_the_same_world_states() -> None:
    base = load_scenario(SCENARIOS / "intersection_dense.toml")
    scenario = dataclasses.replace(base, duration=5.0, crowd=dataclasses.replace(base.crowd, model="mairl"))
    twin = Twin()
    run_episode(scenario, make_planner("goal_seek"), twin, seed=0)
    assert twin.ref.stats.solves > 20 and twin.ref.stats.max_game_size >= 4
    assert twin.new.stats == twin.ref.stats
    worst = max(float(np.max(np.abs(a - b), initial=0.0)) for a, b in twin.pairs)
    scale = max(float(np.max(np.abs(a), initial=0.0)) for a, _ in twin.pairs)
    assert worst <= RTOL * scale, worst


@pytest.mark.parametrize("name", ["mairl", "maxent"])
def test_game_predictor_forecast_equals_the_one_by_one_reference(name: str) -> None:
    """GamePredictor._raw_forecast (batched solves and moments) against solve_game + propagate_moments per game."""
    from mairl.policy import propagate_moments
    from mairl.predictors import get_predictor
    from mairl.types import Observation

    pred = get_predictor(name).with_default_weights()
    rng = np.random.default_rng(6)
    n, steps, dt = 9, 8, 0.4
    start = rng.uniform(-6.0, 6.0, (n, 2))
    vel = rng.normal(0.0, 1.0, (n, 2))
    xy = start[:, None] + vel[:, None] * dt * np.arange(steps)[None, :, None] + rng.normal(0, 0.02, (n, steps, 2))
    obs = Observation(xy=xy, dt=dt, agent=np.arange(n))
    horizon = 12
    mean, cov = pred._raw_forecast(obs, horizon, pred.weights)
    ref_mean, ref_cov = np.empty_like(mean), np.empty_like(cov)
    sizes = []
    for idx, game, x0, theta in pred._games(obs, horizon, pred.weights):
        mom = propagate_moments(solve_game(game, x0, theta, pred.config.solver).policy(), x0)
        k = len(idx)
        sizes.append(k)
        ref_mean[idx] = mom.mean[1:].reshape(horizon, k, 4)[:, :, :2].transpose(1, 0, 2)
        c = mom.cov[1:].reshape(horizon, k, 4, k, 4)
        ref_cov[idx] = c[:, np.arange(k), :2, np.arange(k), :2]
    assert len(sizes) > 1
    assert rel(ref_mean, mean) < RTOL and rel(ref_cov, cov) < RTOL


def test_an_indefinite_lq_block_is_repaired_as_in_the_coupled_pass() -> None:
    """A negative state cost makes some S_ii indefinite: the pass re-runs with the test at every step and repairs
    exactly as solve_lq_game does (eig_clip)."""
    rng = np.random.default_rng(7)
    T, N, dt = 5, 2, 0.3
    n = 4 * N
    A, B = DoubleIntegrator(dt).joint(N)
    M = rng.normal(size=(N, T + 1, n, n))
    Q = -3.0 * M @ np.swapaxes(M, -1, -2)
    l = rng.normal(size=(N, T + 1, n))
    c = np.array([[0.5, 0.8]])
    cm = component_major(N)
    Qc = Q[..., cm, :][..., cm]
    batch = solve_double_integrator_games(dt, Qc[None, :, T], np.arange(N * n * n),
                                          Qc[:, :T].transpose(1, 0, 2, 3).reshape(T, -1),
                                          l[None][..., cm].transpose(2, 0, 1, 3), c, np.zeros((T, 1, N, 2)))
    assert batch.repaired[0] > 0
    idx = np.arange(N)
    R = np.zeros((N, T, N, 2, 2))
    R[idx, :, idx] = c[0][:, None, None, None] * np.eye(2)
    ref = solve_lq_game(np.broadcast_to(A, (T, n, n)), np.broadcast_to(B, (T, N, n, 2)), Q, l, R,
                        np.zeros((N, T, N, 2)), repair="eig_clip")
    assert ref.num_repaired == batch.repaired[0]
    P = np.empty((T, 2 * N, n))
    P[..., cm] = batch.P[:, 0]
    assert rel(ref.P.reshape(T, 2 * N, n), P) < RTOL and rel(ref.Sigma, batch.Sigma[:, 0]) < RTOL
