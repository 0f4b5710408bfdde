"""Small named games for demos, tests and benchmarks (fixture builders, not data).

Each builder returns ``(game, x0, theta)``: a :class:`mairl.solver.Game`, the initial joint state (n,) and
per-agent weights (N, F) in the order of ``game.features``.
"""

from __future__ import annotations

import numpy as np

from mairl.solver import Game

DEFAULT_THETA = {"goal": 0.2, "speed": 1.0, "effort": 1.0, "proximity": 10.0}
"""Hand-set weights of the demo games [cost per feature unit]; learned weights replace them in the simulator."""

TERMINAL_GOAL_SCALE = 50.0
"""The goal feature at t = T weighs this many stage steps in the demo games."""


def _theta(num_agents: int, game: Game) -> np.ndarray:
    return np.tile([DEFAULT_THETA[f] for f in game.features], (num_agents, 1))


def _state(starts: np.ndarray, goals: np.ndarray, speed: np.ndarray) -> np.ndarray:
    heading = goals - starts
    heading /= np.linalg.norm(heading, axis=-1, keepdims=True)
    return np.concatenate([starts, heading * speed[:, None]], axis=-1).reshape(-1)


def two_agents_head_on(horizon: int = 40, dt: float = 0.2, offset: float = 0.1):
    """Two agents walking towards each other along x, 10 m apart, with a small lateral offset [m]."""
    starts = np.array([[-5.0, offset / 2], [5.0, -offset / 2]])
    goals = np.array([[5.0, offset / 2], [-5.0, -offset / 2]])
    v = np.array([1.3, 1.3])
    game = Game.create(dt, horizon, goals, v, radii=0.3, terminal_goal_scale=TERMINAL_GOAL_SCALE)
    return game, _state(starts, goals, v), _theta(2, game)


def three_agent_crossing(horizon: int = 40, dt: float = 0.2):
    """Three agents crossing an intersection: east-bound, west-bound (offset) and north-bound."""
    starts = np.array([[-5.0, 0.3], [4.8, -0.3], [0.2, -5.5]])
    goals = np.array([[5.0, 0.3], [-4.8, -0.3], [0.2, 5.5]])
    v = np.array([1.3, 1.2, 1.4])
    game = Game.create(dt, horizon, goals, v, radii=0.3, terminal_goal_scale=TERMINAL_GOAL_SCALE)
    return game, _state(starts, goals, v), _theta(3, game)


def crossing(num_agents: int, horizon: int = 20, dt: float = 0.2, seed: int = 0):
    """num_agents agents on a circle of radius 4 m walking to the antipode, angles jittered by ``seed``."""
    rng = np.random.default_rng(seed)
    angles = 2 * np.pi * (np.arange(num_agents) + 0.3 * rng.uniform(-1, 1, num_agents)) / num_agents
    starts = 4.0 * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    goals = -starts
    v = np.full(num_agents, 1.3)
    game = Game.create(dt, horizon, goals, v, radii=0.25, terminal_goal_scale=TERMINAL_GOAL_SCALE)
    return game, _state(starts, goals, v), _theta(num_agents, game)


SCENES = {"head_on": two_agents_head_on, "crossing": three_agent_crossing}


def build_scene(name: str, horizon: int = 40, dt: float = 0.2):
    """A named scene: "head_on" or "crossing"."""
    try:
        return SCENES[name](horizon=horizon, dt=dt)
    except KeyError:
        raise ValueError(f"unknown scene {name!r}; known: {', '.join(SCENES)}") from None
