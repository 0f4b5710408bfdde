"""The data plane of mairl: the types that data, predictors, evaluation and socnav's planners exchange.

This module imports nothing else of mairl (numpy only), so every other module may import it and no import runs
back up.

- :class:`Observation`: observed histories of all N agents of a scene on a common clock (a predictor's input).
- :class:`GaussianForecast`: per-agent, per-step Gaussian marginals over future positions (a predictor's output),
  with trajectory samples on request. socnav's planners receive this type too.
- :class:`Window`: one observation/prediction window of a recording (observed steps and the future to score).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GaussianForecast", "Observation", "ObservationError", "Window"]


class ObservationError(ValueError):
    """An observation a predictor cannot use: a NaN or inf position of ``agent`` (its id) at observed ``step``
    (0 = the oldest of the observed steps, T_obs - 1 = the present)."""

    def __init__(self, agent: object, row: int, step: int, n_steps: int, value: np.ndarray) -> None:
        self.agent = agent
        self.row = row
        self.step = step
        super().__init__(f"Observation.xy: agent {agent} (row {row}) has a non-finite position "
                         f"{np.asarray(value).tolist()} at observed step {step} of 0..{n_steps - 1} "
                         f"({n_steps - 1 - step} steps before the present)")


@dataclass(frozen=True, eq=False)
class Observation:
    """Observed histories of all N agents of a scene, sampled every ``dt`` seconds.

    Fields:
        xy: (N, T_obs, 2) positions [m]; ``xy[:, -1]`` is the present.
        dt: time step [s].
        agent: (N,) integer agent ids (labels only; predictors must not depend on their values).

    Everything a predictor may use is in here; the future is not. Velocities are derived from the positions
    by backward differences (see :attr:`velocity`), so they cannot leak the future either. Every observed
    position must be finite (:class:`ObservationError` names the first agent and step that is not).
    """

    xy: np.ndarray
    dt: float
    agent: np.ndarray

    def __post_init__(self) -> None:
        xy = np.asarray(self.xy, dtype=float)
        if xy.ndim != 3 or xy.shape[2] != 2 or xy.shape[1] < 2:
            raise ValueError(f"Observation.xy must have shape (N, T_obs >= 2, 2), got {xy.shape}")
        agent = np.asarray(self.agent)
        if agent.shape != (xy.shape[0],):
            raise ValueError(f"Observation.agent must have shape ({xy.shape[0]},), got {agent.shape}")
        if not self.dt > 0:
            raise ValueError(f"Observation.dt must be positive, got {self.dt}")
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "agent", agent)
        self.require_finite()

    def require_finite(self) -> None:
        """Raise :class:`ObservationError` for the first (agent, step) with a NaN or inf position."""
        ok = np.isfinite(self.xy).all(axis=-1)  # (N, T_obs)
        if not ok.all():
            row, step = (int(i) for i in np.argwhere(~ok)[0])
            agent = self.agent[row].item() if hasattr(self.agent[row], "item") else self.agent[row]
            raise ObservationError(agent, row, step, self.xy.shape[1], self.xy[row, step])

    @property
    def n_agents(self) -> int:
        return int(self.xy.shape[0])

    @property
    def n_steps(self) -> int:
        return int(self.xy.shape[1])

    @property
    def position(self) -> np.ndarray:
        """(N, 2) current (last observed) positions [m]."""
        return self.xy[:, -1]

    @property
    def velocity(self) -> np.ndarray:
        """(N, T_obs, 2) velocities [m/s] by backward differences, v_t = (p_t - p_{t-1}) / dt.

        The first step has no predecessor inside the window; it repeats v_1 (the first difference), so every
        entry is finite and depends on observed positions only.
        """
        v = np.diff(self.xy, axis=1) / self.dt  # (N, T_obs - 1, 2)
        return np.concatenate([v[:, :1], v], axis=1)

    @property
    def last_velocity(self) -> np.ndarray:
        """(N, 2) backward-difference velocity at the last observed step [m/s]."""
        return (self.xy[:, -1] - self.xy[:, -2]) / self.dt


@dataclass(frozen=True, eq=False)
class GaussianForecast:
    """Gaussian marginals over the future positions of N agents for H steps.

    Fields:
        mean: (N, H, 2) predicted mean positions [m]; step h is ``(h + 1) * dt`` after the present.
        cov: (N, H, 2, 2) covariance of each position [m^2], symmetric positive semi-definite.
        dt: time step [s].

    :meth:`sample` draws whole trajectories whose per-step marginals are exactly ``N(mean, cov)``.
    """

    mean: np.ndarray
    cov: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        mean = np.asarray(self.mean, dtype=float)
        cov = np.asarray(self.cov, dtype=float)
        if mean.ndim != 3 or mean.shape[2] != 2:
            raise ValueError(f"GaussianForecast.mean must have shape (N, H, 2), got {mean.shape}")
        if cov.shape != (*mean.shape, 2):
            raise ValueError(f"GaussianForecast.cov must have shape {(*mean.shape, 2)}, got {cov.shape}")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)

    @property
    def n_agents(self) -> int:
        return int(self.mean.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.mean.shape[1])

    def cholesky(self) -> np.ndarray:
        """(N, H, 2, 2) lower Cholesky factors of ``cov`` (a 1e-12 m^2 jitter keeps singular PSD blocks valid)."""
        return np.linalg.cholesky(self.cov + 1e-12 * np.eye(2))

    def sample(self, k: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``k`` trajectory samples, shape (K, N, H, 2) [m].

        One standard normal pair is drawn per (sample, agent) and shared by all steps, scaled by each step's
        Cholesky factor: x_h = mean_h + L_h z. Every marginal is exactly ``N(mean_h, cov_h)``, and the errors are
        fully correlated in time (as they are for an uncertain velocity), so samples are smooth trajectories
        rather than independent per-step jitter.
        """
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        z = rng.standard_normal((k, self.n_agents, 2))  # (K, N, 2), shared by all H steps
        chol = self.cholesky()  # (N, H, 2, 2)
        return self.mean[None] + np.einsum("nhij,knj->knhi", chol, z)  # (K, N, H, 2)


@dataclass(frozen=True, eq=False)
class GaussianMixtureForecast:
    """A mixture of K Gaussian trajectory hypotheses per agent (e.g. one per goal), over H future steps.

    Fields:
        weights: (N, K) mode probabilities, non-negative, each row summing to 1.
        mean: (N, K, H, 2) mean positions of each mode [m]; step h is ``(h + 1) * dt`` after the present.
        cov: (N, K, H, 2, 2) covariance of each mode's positions [m^2], symmetric positive semi-definite.
        dt: time step [s].

    A single Gaussian is the K = 1 case (:meth:`from_gaussian`). Every agent has the same K; an agent with fewer
    hypotheses carries zero-weight modes. :meth:`sample` draws a mode per (sample, agent) from ``weights`` and then
    a whole trajectory of that mode, as :meth:`GaussianForecast.sample` does.
    """

    weights: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        weights = np.asarray(self.weights, dtype=float)
        mean = np.asarray(self.mean, dtype=float)
        cov = np.asarray(self.cov, dtype=float)
        if mean.ndim != 4 or mean.shape[3] != 2:
            raise ValueError(f"GaussianMixtureForecast.mean must have shape (N, K, H, 2), got {mean.shape}")
        if weights.shape != mean.shape[:2]:
            raise ValueError(f"GaussianMixtureForecast.weights must have shape {mean.shape[:2]}, got {weights.shape}")
        if cov.shape != (*mean.shape, 2):
            raise ValueError(f"GaussianMixtureForecast.cov must have shape {(*mean.shape, 2)}, got {cov.shape}")
        if not np.all(np.isfinite(weights)) or np.any(weights < 0.0):
            raise ValueError("GaussianMixtureForecast.weights must be finite and non-negative")
        if weights.size and not np.allclose(weights.sum(axis=1), 1.0, atol=1e-9):
            raise ValueError("GaussianMixtureForecast.weights must sum to 1 over the modes of each agent")
        object.__setattr__(self, "weights", weights)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)

    @staticmethod
    def from_gaussian(forecast: GaussianForecast) -> GaussianMixtureForecast:
        """The K = 1 mixture of one Gaussian forecast."""
        return GaussianMixtureForecast(np.ones((forecast.n_agents, 1)), forecast.mean[:, None],
                                       forecast.cov[:, None], forecast.dt)

    @property
    def n_agents(self) -> int:
        return int(self.mean.shape[0])

    @property
    def n_modes(self) -> int:
        return int(self.mean.shape[1])

    @property
    def horizon(self) -> int:
        return int(self.mean.shape[2])

    def mixture_mean(self) -> np.ndarray:
        """(N, H, 2) the mixture's mean, sum_k w_k mu_k [m]: the expected position (minimises expected squared
        error; between two far-apart modes it lies where neither goes)."""
        return np.einsum("nk,nkhi->nhi", self.weights, self.mean)

    def top_mode(self) -> GaussianForecast:
        """The most probable mode of each agent as a Gaussian forecast (ties: the lowest mode index)."""
        k = np.argmax(self.weights, axis=1)  # (N,)
        idx = np.arange(self.n_agents)
        return GaussianForecast(self.mean[idx, k], self.cov[idx, k], self.dt)

    def moment_matched(self) -> GaussianForecast:
        """The single Gaussian with the mixture's mean and covariance per agent and step (law of total variance)."""
        mu = self.mixture_mean()  # (N, H, 2)
        d = self.mean - mu[:, None]  # (N, K, H, 2)
        cov = np.einsum("nk,nkhij->nhij", self.weights, self.cov + d[..., :, None] * d[..., None, :])
        return GaussianForecast(mu, cov, self.dt)

    def sample(self, k: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``k`` trajectory samples, shape (K, N, H, 2) [m]: a mode per (sample, agent) with probability
        ``weights``, then one standard normal pair shared by all steps, scaled by each step's Cholesky factor."""
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        u = rng.random((k, self.n_agents))  # (K, N) inverse-CDF draw of each mode
        cdf = np.cumsum(self.weights, axis=1)  # (N, M)
        mode = np.minimum((u[..., None] > cdf[None]).sum(axis=-1), self.n_modes - 1)  # (K, N)
        z = rng.standard_normal((k, self.n_agents, 2))
        idx = np.arange(self.n_agents)[None]
        mean = self.mean[idx, mode]  # (K, N, H, 2)
        chol = np.linalg.cholesky(self.cov[idx, mode] + 1e-12 * np.eye(2))  # (K, N, H, 2, 2)
        return mean + np.einsum("knhij,knj->knhi", chol, z)


def as_mixture(forecast: GaussianForecast | GaussianMixtureForecast) -> GaussianMixtureForecast:
    """Either forecast type as a mixture (a Gaussian becomes K = 1)."""
    if isinstance(forecast, GaussianMixtureForecast):
        return forecast
    return GaussianMixtureForecast.from_gaussian(forecast)


@dataclass(frozen=True, eq=False)
class Window:
    """One window: N agents present at all T = n_obs + n_pred consecutive steps of one recording.

    Fields:
        xy: (N, T, 2) positions [m]; steps ``[:n_obs]`` are observed, ``[n_obs:]`` are the future to predict.
        agent: (N,) agent ids, ascending.
        frame: (T,) frame ids of the steps.
        dt: duration of one step [s].
        n_obs: number of observed steps.
        source: the recording the window was cut from.
    """

    xy: np.ndarray
    agent: np.ndarray
    frame: np.ndarray
    dt: float
    n_obs: int
    source: str

    def __post_init__(self) -> None:
        n, t = self.agent.shape[0], self.frame.shape[0]
        if self.xy.shape != (n, t, 2):
            raise ValueError(f"Window.xy must have shape ({n}, {t}, 2), got {self.xy.shape}")
        if not 2 <= self.n_obs < t:
            raise ValueError(f"Window.n_obs must be in [2, {t}), got {self.n_obs}")

    @property
    def n_agents(self) -> int:
        return int(self.agent.shape[0])

    @property
    def n_pred(self) -> int:
        return int(self.frame.shape[0]) - self.n_obs

    @property
    def observation(self) -> Observation:
        """What a predictor may see: the first n_obs steps."""
        return Observation(xy=self.xy[:, : self.n_obs], dt=self.dt, agent=self.agent)

    @property
    def future(self) -> np.ndarray:
        """(N, n_pred, 2) ground-truth future positions [m]."""
        return self.xy[:, self.n_obs :]
