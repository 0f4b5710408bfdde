"""State estimation from the observed past: where each agent is, how fast it moves, and where it heads.

The game predictors start each agent's game from an estimate of its present state (position, velocity) and send
it toward a goal extrapolated from that estimate. Tracked positions carry measurement noise (the Speedway LiDAR
tracks jitter by tens of centimetres per 0.4 s step; the ETH/UCY annotations are smooth splines), so the best
estimate depends on the data. :class:`TrackFilter` is the maximum a posteriori track of the double integrator
(the game's own dynamics) through the observed positions, with white acceleration noise:

    min over p_0, v_0, a_0..a_{T-2}:  sum_t ||y_t - p_t||^2 + lam sum_t ||a_t dt^2||^2

(the Kalman/Rauch-Tung-Striebel smoother with measurement-to-process noise ratio lam), evaluated at the last
observed step, so it uses the observed past only. It is linear in the positions: ``p_T = sum_t f_p[t] y_t`` and
``v_T = sum_t f_v[t] y_t`` with fixed weights per (lam, T, dt). ``lam=None`` is the raw estimate (last position,
last backward difference: what ``cv`` uses).

The goal extrapolates the estimated velocity with a speed gain ``kappa`` (how far, on average, agents really go
relative to constant velocity): g = p_T + kappa H dt v_T. :meth:`TrackFilter.fit` chooses lam from a grid by the
mean displacement error (the ADE criterion) of this extrapolation on training windows' futures only, with kappa
fitted for each lam by least squares (or by the mean displacement error itself).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import minimize_scalar

from mairl.dynamics import constant_velocity_rollout
from mairl.types import Observation

if TYPE_CHECKING:
    from mairl.data.windows import Window

__all__ = ["SMOOTHING_GRID", "TrackFilter", "smoother_weights", "track_frames"]

SMOOTHING_GRID: tuple[float | None, ...] = (None, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)
"""Candidate noise ratios lam of :meth:`TrackFilter.fit` (None: the raw last-step estimate)."""


def track_frames(velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit along-track and across-track directions (N, 2) from velocities (N, 2); zero velocity -> +x."""
    speed = np.linalg.norm(velocity, axis=-1, keepdims=True)  # (N, 1)
    along = np.where(speed > 0, velocity / np.where(speed > 0, speed, 1.0), np.array([1.0, 0.0]))
    across = np.stack([-along[:, 1], along[:, 0]], axis=-1)
    return along, across


@lru_cache(maxsize=64)
def smoother_weights(n_steps: int, lam: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Weights (f_p (T,), f_v (T,)) of the MAP double-integrator track at the last of T observed positions.

    Unknowns z = (p_0, v_0, a_0, ..., a_{T-2}) per axis; p_t = P[t] z and v_t = V[t] z exactly (zero-order-hold
    acceleration). z* = (P^T P + lam D)^-1 P^T y with D = diag(0, 0, dt^4, ...), so the estimate is linear in y.
    """
    if n_steps < 2:
        raise ValueError(f"smoother_weights: need at least 2 observed steps, got {n_steps}")
    if not lam > 0:
        raise ValueError(f"smoother_weights: lam must be positive, got {lam}")
    n = n_steps + 1
    pos = np.zeros((n_steps, n))
    vel = np.zeros((n_steps, n))
    p, v = np.eye(n)[0], np.eye(n)[1]
    for t in range(n_steps):
        pos[t], vel[t] = p, v
        if t < n_steps - 1:
            a = np.eye(n)[2 + t]
            p, v = p + dt * v + 0.5 * dt**2 * a, v + dt * a
    penalty = np.zeros((n, n))
    penalty[2:, 2:] = lam * dt**4 * np.eye(n_steps - 1)
    solve = np.linalg.solve(pos.T @ pos + penalty, pos.T)  # (n, T): z* = solve @ y
    f_p, f_v = pos[-1] @ solve, vel[-1] @ solve
    f_p.setflags(write=False)
    f_v.setflags(write=False)
    return f_p, f_v


@dataclass(frozen=True)
class TrackFilter:
    """Present-state estimate and goal extrapolation from observed positions; see the module docstring.

    smoothing: noise ratio lam of the MAP track (None: raw last position and last backward difference).
    speed_gain: kappa, the goal's distance as a multiple of the constant-velocity distance.
    """

    smoothing: float | None = None
    speed_gain: float = 1.0

    def __post_init__(self) -> None:
        if self.smoothing is not None and not self.smoothing > 0:
            raise ValueError(f"TrackFilter.smoothing must be positive or None, got {self.smoothing}")
        if not self.speed_gain > 0:
            raise ValueError(f"TrackFilter.speed_gain must be positive, got {self.speed_gain}")

    def state(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """Estimated present positions (N, 2) and velocities (N, 2) [m, m/s]."""
        if self.smoothing is None:
            return obs.position, obs.last_velocity
        f_p, f_v = smoother_weights(obs.n_steps, float(self.smoothing), float(obs.dt))
        return np.einsum("t,ntd->nd", f_p, obs.xy), np.einsum("t,ntd->nd", f_v, obs.xy)

    def extrapolate(self, obs: Observation, horizon: int) -> np.ndarray:
        """(N, horizon, 2) positions p_T + kappa h dt v_T, h = 1..horizon."""
        p, v = self.state(obs)
        steps = np.arange(1, horizon + 1) * obs.dt * self.speed_gain
        return constant_velocity_rollout(p, v, steps)

    @classmethod
    def fit(cls, train: Sequence[Window], grid: Sequence[float | None] = SMOOTHING_GRID,
            gain: str = "lsq", gain_bounds: tuple[float, float] = (0.5, 1.5)) -> TrackFilter:
        """The (lam, kappa) with the lowest mean displacement error of :meth:`extrapolate` on the training
        windows' futures, lam from ``grid``. For each lam, kappa minimises the squared error in closed form
        (``gain="lsq"``) or the mean displacement error (``gain="ade"``; convex in kappa), within
        ``gain_bounds``. Ties keep the earlier entry of the grid."""
        if not train:
            raise ValueError("TrackFilter.fit: no training windows")
        if gain not in ("ade", "lsq"):
            raise ValueError(f"TrackFilter.fit: gain must be 'ade' or 'lsq', got {gain!r}")
        best, best_err = None, np.inf
        for lam in grid:
            filt = cls(lam, 1.0)
            disp, step = [], []  # future displacement from the estimate; the estimated velocity x lead time
            for w in train:
                p, v = filt.state(w.observation)
                h = np.arange(1, w.n_pred + 1) * w.dt
                disp.append((w.future - p[:, None]).reshape(-1, 2))
                step.append((h[None, :, None] * v[:, None]).reshape(-1, 2))
            d, s = np.concatenate(disp), np.concatenate(step)

            def err(k, d=d, s=s):
                return float(np.mean(np.linalg.norm(d - k * s, axis=1)))

            if gain == "ade":
                kappa = float(minimize_scalar(err, bounds=gain_bounds, method="bounded",
                                              options={"xatol": 1e-6}).x)
            else:
                ss = float(np.sum(s * s))
                kappa = float(np.clip(np.sum(d * s) / ss, *gain_bounds)) if ss > 0 else 1.0
            if err(kappa) < best_err - 1e-12:
                best, best_err = cls(lam, kappa), err(kappa)
        return best
