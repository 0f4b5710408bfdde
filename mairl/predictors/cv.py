"""``cv`` (:class:`ConstantVelocity`): constant velocity from the last observed step, with a covariance that grows
with the horizon, fitted by maximum likelihood on the training windows only; and the one constant-velocity rollout
(:func:`constant_velocity_mean`, on :func:`mairl.dynamics.constant_velocity_rollout`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from mairl.dynamics import constant_velocity_rollout
from mairl.estimate import track_frames
from mairl.types import GaussianForecast, Observation, Window

__all__ = ["ConstantVelocity", "constant_velocity_mean"]


def constant_velocity_mean(observation: Observation, horizon: int) -> np.ndarray:
    """(N, H, 2) constant-velocity rollout [m]: p_T + (h + 1) dt v_T, v_T the last backward difference.

    Uses the last two observed positions only.
    """
    steps = np.arange(1, horizon + 1) * observation.dt  # (H,) [s]
    return constant_velocity_rollout(observation.position, observation.last_velocity, steps)


@dataclass(frozen=True, eq=False)
class ConstantVelocity:
    """Constant velocity from the last observed step, with a fitted Gaussian error that grows with the horizon.

    Error model: the position error at lead time t is zero-mean Gaussian. For a moving agent (last speed >=
    ``static_speed``) it is diagonal in the agent's track frame, variances ``var_along(t)`` and
    ``var_across(t)`` along and across its last velocity; for a (nearly) standing agent it is isotropic,
    ``var_static(t) I``. Each variance is the maximum-likelihood estimate (the mean squared residual component) of
    the constant-velocity residuals on the training windows, per lead time. Lead times between the fitted ones are
    interpolated linearly from var(0) = 0; beyond the last one, the variance grows as t^2 (a velocity error).

    Fields (the last four are set by :meth:`fit`):
        static_speed: speed below which an agent counts as standing [m/s]; on ETH/UCY training data the error
            of agents slower than 0.1 m/s is half that of the rest, while 0.1-0.2 m/s already behave like movers.
        min_var: floor on every variance [m^2], keeps covariances positive definite.
        times: (H_fit,) fitted lead times [s].
        var_along, var_across, var_static: (H_fit,) fitted variances [m^2].
    """

    name: ClassVar[str] = "cv"

    static_speed: float = 0.1
    min_var: float = 1e-4
    times: np.ndarray | None = None
    var_along: np.ndarray | None = None
    var_across: np.ndarray | None = None
    var_static: np.ndarray | None = None

    @property
    def fitted(self) -> bool:
        return self.times is not None

    def fit(self, train: Sequence[Window]) -> ConstantVelocity:
        """Fit the per-lead-time variances on the training windows' constant-velocity residuals."""
        along_sq: list[np.ndarray] = []
        across_sq: list[np.ndarray] = []
        static_sq: list[np.ndarray] = []
        dt = horizon = None
        for w in train:
            if dt is None:
                dt, horizon = w.dt, w.n_pred
            elif not np.isclose(w.dt, dt) or w.n_pred != horizon:
                raise ValueError("ConstantVelocity.fit: training windows must share dt and n_pred")
            obs = w.observation
            resid = w.future - constant_velocity_mean(obs, w.n_pred)  # (N, H, 2)
            v = obs.last_velocity  # (N, 2)
            moving = np.linalg.norm(v, axis=-1) >= self.static_speed  # (N,)
            along, across = track_frames(v)
            r_along = np.einsum("nhi,ni->nh", resid, along)  # (N, H)
            r_across = np.einsum("nhi,ni->nh", resid, across)
            along_sq.append(r_along[moving] ** 2)
            across_sq.append(r_across[moving] ** 2)
            static_sq.append(0.5 * (r_along[~moving] ** 2 + r_across[~moving] ** 2))
        if dt is None or horizon is None:
            raise ValueError("ConstantVelocity.fit needs at least one training window")
        a = np.concatenate(along_sq) if along_sq else np.zeros((0, horizon))
        c = np.concatenate(across_sq) if across_sq else np.zeros((0, horizon))
        s = np.concatenate(static_sq) if static_sq else np.zeros((0, horizon))
        if a.shape[0] == 0 and s.shape[0] == 0:
            raise ValueError("ConstantVelocity.fit: the training windows hold no agents")
        if a.shape[0] == 0:  # nobody moving: use the standing agents' spread for both
            var_a = var_c = s.mean(axis=0)
        else:
            var_a, var_c = a.mean(axis=0), c.mean(axis=0)
        var_s = s.mean(axis=0) if s.shape[0] else 0.5 * (var_a + var_c)
        return replace(
            self,
            times=np.arange(1, horizon + 1) * dt,
            var_along=np.maximum(var_a, self.min_var),
            var_across=np.maximum(var_c, self.min_var),
            var_static=np.maximum(var_s, self.min_var),
        )

    def _variance_at(self, fitted: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Variance (H,) at lead times t (H,) [s] from the fitted curve (linear inside, t^2 growth beyond)."""
        assert self.times is not None
        t_max = self.times[-1]
        inside = np.interp(t, np.concatenate([[0.0], self.times]), np.concatenate([[0.0], fitted]))
        beyond = fitted[-1] * (t / t_max) ** 2
        return np.maximum(np.where(t <= t_max, inside, beyond), self.min_var)

    def predict(self, observation: Observation, horizon: int, rng: np.random.Generator) -> GaussianForecast:
        """Constant-velocity mean and the fitted covariance for ``horizon`` steps (``rng`` is not needed)."""
        del rng  # deterministic
        if not self.fitted:
            raise RuntimeError("ConstantVelocity.predict: call fit(train_windows) first (or use a fitted copy)")
        observation.require_finite()
        assert self.var_along is not None and self.var_across is not None and self.var_static is not None
        mean = constant_velocity_mean(observation, horizon)  # (N, H, 2)
        t = np.arange(1, horizon + 1) * observation.dt  # (H,)
        va = self._variance_at(self.var_along, t)  # (H,)
        vc = self._variance_at(self.var_across, t)
        vs = self._variance_at(self.var_static, t)
        v = observation.last_velocity
        moving = np.linalg.norm(v, axis=-1) >= self.static_speed  # (N,)
        along, across = track_frames(v)  # (N, 2)
        uu = np.einsum("ni,nj->nij", along, along)  # (N, 2, 2)
        ww = np.einsum("ni,nj->nij", across, across)
        cov_moving = va[None, :, None, None] * uu[:, None] + vc[None, :, None, None] * ww[:, None]  # (N, H, 2, 2)
        cov_static = vs[None, :, None, None] * np.eye(2)  # (1, H, 2, 2)
        cov = np.where(moving[:, None, None, None], cov_moving, cov_static)
        return GaussianForecast(mean=mean, cov=cov, dt=observation.dt)
