"""Per-agent linear dynamics and their joint stacking.

Per-agent state ``s = (px, py, vx, vy)`` [m, m, m/s, m/s], control ``u = (ax, ay)`` [m/s^2].
The joint state of N agents is ``x = (s_1, ..., s_N)``, n = 4N; agent i owns ``x[4i:4i+4]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STATE_DIM = 4
"""Per-agent state dimension (px, py, vx, vy)."""
CONTROL_DIM = 2
"""Per-agent control dimension (ax, ay)."""


def constant_velocity_rollout(position: np.ndarray, velocity: np.ndarray, lead_time: np.ndarray) -> np.ndarray:
    """(..., N, L, 2) positions [m] of agents keeping their velocity: p + tau v for every lead time tau.

    position, velocity (..., N, 2) [m, m/s]; lead_time (L,) [s]. The one constant-velocity rollout of mairl and
    socnav: the cv predictor and forecaster, the track filter's extrapolation, the u = 0 rollout of
    :meth:`DoubleIntegrator.constant_velocity`, the games' non-reactive obstacles.
    """
    return position[..., :, None, :] + np.asarray(lead_time)[:, None] * velocity[..., :, None, :]  # (..., N, L, 2)


def agent_slice(i: int) -> slice:
    """Slice of agent i's state inside the joint state vector."""
    return slice(STATE_DIM * i, STATE_DIM * (i + 1))


@dataclass(frozen=True)
class DoubleIntegrator:
    """Planar double integrator, discretized exactly under zero-order-hold acceleration.

    p_{t+1} = p_t + dt v_t + dt^2/2 a_t,   v_{t+1} = v_t + dt a_t.
    """

    dt: float
    """Time step [s]; must be positive and finite."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"DoubleIntegrator: dt must be a positive finite number of seconds, got {self.dt!r}")

    def agent_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of one agent: A (4, 4), B (4, 2)."""
        dt = self.dt
        eye = np.eye(2)
        a = np.block([[eye, dt * eye], [np.zeros((2, 2)), eye]])
        b = np.vstack([0.5 * dt * dt * eye, dt * eye])
        return a, b

    def joint(self, num_agents: int) -> tuple[np.ndarray, np.ndarray]:
        """Joint matrices of ``num_agents`` independent agents.

        Returns A (n, n) block diagonal and B (N, n, 2) where B[i] holds agent i's control columns
        (zero outside agent i's rows); n = 4N, so ``x' = A x + sum_i B[i] u_i``.
        """
        if int(num_agents) != num_agents or num_agents < 1:
            raise ValueError(f"joint: num_agents must be a positive integer, got {num_agents!r}")
        a1, b1 = self.agent_matrices()
        n = STATE_DIM * num_agents
        a = np.kron(np.eye(num_agents), a1)
        b = np.zeros((num_agents, n, CONTROL_DIM))
        for i in range(num_agents):
            b[i, agent_slice(i)] = b1
        return a, b

    def step(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """One step for any batch: states (..., 4), controls (..., 2) -> next states (..., 4)."""
        dt = self.dt
        p, v = states[..., :2], states[..., 2:]
        p_next = p + dt * v + 0.5 * dt * dt * controls
        v_next = v + dt * controls
        return np.concatenate([p_next, v_next], axis=-1)

    def rollout(self, initial: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Open-loop rollout: initial (..., N, 4), controls (..., T, N, 2) -> states (..., T+1, N, 4)."""
        horizon = controls.shape[-3]
        out = np.empty(controls.shape[:-3] + (horizon + 1,) + initial.shape[-2:])
        out[..., 0, :, :] = initial
        for t in range(horizon):
            out[..., t + 1, :, :] = self.step(out[..., t, :, :], controls[..., t, :, :])
        return out

    def constant_velocity(self, initial: np.ndarray, horizon: int) -> np.ndarray:
        """The u = 0 rollout: initial (..., N, 4) -> states (..., horizon+1, N, 4)."""
        steps = np.arange(horizon + 1) * self.dt  # (T+1,)
        out = np.repeat(initial[..., None, :, :], horizon + 1, axis=-3).copy()
        out[..., :, :, :2] = np.swapaxes(constant_velocity_rollout(initial[..., :2], initial[..., 2:], steps), -2, -3)
        return out
