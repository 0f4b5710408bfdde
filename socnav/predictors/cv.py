"""`cv`: constant velocity estimated from the forecaster's own position history."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mairl.dynamics import constant_velocity_rollout
from mairl.types import GaussianForecast
from socnav.episode import Observation
from socnav.predictors.base import ForecastSetup, absent_rows, require_finite_present
from socnav.scenario import Scenario


@dataclass(frozen=True)
class ConstantVelocityConfig:
    """Settings of the `cv` forecaster (hand-set: nothing is fitted)."""

    velocity_window: float = 0.4
    """Velocity = displacement over the last this many seconds of a pedestrian's history / elapsed time [s]."""
    static_speed: float = 0.1
    """Below this estimated speed a pedestrian counts as standing: isotropic covariance [m/s]."""
    std_along_rate: float = 0.25
    """Growth of the position standard deviation along the walking direction [m per s of lead time]."""
    std_across_rate: float = 0.15
    """Growth of the standard deviation across the walking direction (and of a standing pedestrian's, isotropic,
    is std_along_rate) [m/s]."""
    std_min: float = 0.05
    """Standard deviation at lead time 0 [m] (keeps every covariance positive definite)."""


class ConstantVelocityForecaster:
    """`cv`: each pedestrian continues at the velocity estimated from the forecaster's own history.

    History: the positions and presence of every tick seen since reset. Velocity v_i = (p_i(t) - p_i(t - w)) / w
    over the last w <= velocity_window seconds during which i was continuously present (0 when seen once).
    Mean mu_ih = p_i + tau_h v_i, tau_h = (h + 1) dt. Covariance in the track frame (e along v, n across):
    Sigma_ih = s_a(tau)^2 e e^T + s_c(tau)^2 n n^T, s_a = std_min + std_along_rate tau, s_c = std_min +
    std_across_rate tau; isotropic s_a(tau)^2 I for a standing pedestrian.
    """

    def __init__(self, setup: ForecastSetup | None = None, config: ConstantVelocityConfig | None = None) -> None:
        self.setup = setup or ForecastSetup()
        self.config = config or ConstantVelocityConfig()
        self._times: list[float] = []
        self._pos: list[np.ndarray] = []
        self._act: list[np.ndarray] = []

    def reset(self, scenario: Scenario, seed: int) -> None:
        self._times, self._pos, self._act = [], [], []

    def _remember(self, observation: Observation) -> None:
        ws = observation.pedestrians
        require_finite_present("cv forecaster", observation, np.asarray(ws.position, dtype=float),
                                np.asarray(ws.active, dtype=bool))
        self._times.append(float(observation.time))
        self._pos.append(np.asarray(ws.position, dtype=float).copy())
        self._act.append(np.asarray(ws.active, dtype=bool).copy())
        keep = int(np.ceil(self.config.velocity_window / observation.dt - 1e-9)) + 1
        del self._times[:-keep], self._pos[:-keep], self._act[:-keep]

    def velocity(self) -> np.ndarray:
        """(N, 2) [m/s] estimated velocities from the kept history."""
        t = np.asarray(self._times)  # (M,)
        pos, act = np.stack(self._pos), np.stack(self._act)  # (M, N, 2), (M, N)
        run = np.cumprod(act[::-1], axis=0).sum(axis=0)  # (N,): trailing run of presence, in records
        first = np.clip(act.shape[0] - run, 0, act.shape[0] - 1)  # (N,): first record of that run
        elapsed = t[-1] - t[first]  # (N,)
        disp = pos[-1] - pos[first, np.arange(pos.shape[1])]  # (N, 2)
        return np.where((elapsed > 0.0)[:, None], disp / np.where(elapsed > 0.0, elapsed, 1.0)[:, None], 0.0)

    def forecast(self, observation: Observation) -> GaussianForecast:
        self._remember(observation)
        cfg, h, dt = self.config, self.setup.horizon, self.setup.dt
        ws = observation.pedestrians
        pos = np.asarray(ws.position, dtype=float)
        v = self.velocity()  # (N, 2)
        tau = dt * np.arange(1, h + 1)  # (H,)
        mean = constant_velocity_rollout(pos, v, tau)  # (N, H, 2)
        speed = np.linalg.norm(v, axis=1)
        moving = speed >= cfg.static_speed
        e = np.where(moving[:, None], v / np.maximum(speed, 1e-12)[:, None], np.array([1.0, 0.0]))  # (N, 2)
        n = np.stack([-e[:, 1], e[:, 0]], axis=1)
        s_a = cfg.std_min + cfg.std_along_rate * tau  # (H,)
        s_c = np.where(moving[:, None], cfg.std_min + cfg.std_across_rate * tau[None, :], s_a[None, :])  # (N, H)
        ee = np.einsum("ni,nj->nij", e, e)[:, None]  # (N, 1, 2, 2)
        nn = np.einsum("ni,nj->nij", n, n)[:, None]
        cov = (s_a**2)[None, :, None, None] * ee + (s_c**2)[..., None, None] * nn  # (N, H, 2, 2)
        absent_rows(mean, cov, pos, np.asarray(ws.active, dtype=bool))
        return GaussianForecast(mean=mean, cov=cov, dt=dt)
