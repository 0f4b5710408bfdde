"""Gaussian feedback policies of the max-ent game: sampling rollouts and closed-form moments.

A policy is affine in the joint state with Gaussian noise, per player i and step t:

    u_i,t ~ N(k[t, i] - K[t, i] x_t, Sigma[t, i]),    x_{t+1} = A_t x_t + sum_j B_j,t u_j,t.

The LQ solution gives K = P, k = -alpha; an iLQ solution around a nominal (x_bar, u_bar) gives
K = P, k = u_bar + P x_bar - alpha.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class GaussianPolicy:
    """Time-varying linear-Gaussian feedback policy of all N players.

    K: (T, N, d, n) feedback gains.
    k: (T, N, d) offsets [m/s^2].
    Sigma: (T, N, d, d) control covariances [(m/s^2)^2].
    A: (T, n, n) state transitions.
    B: (T, N, n, d) control matrices.
    """

    K: np.ndarray
    k: np.ndarray
    Sigma: np.ndarray
    A: np.ndarray
    B: np.ndarray

    @property
    def horizon(self) -> int:
        return self.K.shape[0]

    @property
    def num_agents(self) -> int:
        return self.K.shape[1]

    @property
    def state_dim(self) -> int:
        return self.K.shape[3]

    def closed_loop(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closed-loop F (T, n, n), offset beta (T, n) and process noise W (T, n, n) of x_{t+1} = F x + beta + w."""
        T, N, d, n = self.K.shape
        bcat = self.B.transpose(0, 2, 1, 3).reshape(T, n, N * d)  # (T, n, N d)
        F = self.A - bcat @ self.K.reshape(T, N * d, n)
        beta = np.einsum("tnj,tj->tn", bcat, self.k.reshape(T, N * d))
        W = np.einsum("tind,tide,time->tnm", self.B, self.Sigma, self.B)  # sum_j B_j Sigma_j B_j^T
        return F, beta, W


@dataclass(frozen=True, eq=False)
class Rollouts:
    """M sampled rollouts of a policy.

    states: (M, T+1, N, 4) per-agent states [m, m/s].
    controls: (M, T, N, 2) per-agent controls [m/s^2].
    """

    states: np.ndarray
    controls: np.ndarray


@dataclass(frozen=True, eq=False)
class StateMoments:
    """Closed-form moments of the joint state under a Gaussian policy.

    mean: (T+1, n) state means.
    cov: (T+1, n, n) state covariances.
    control_mean: (T, N, d) control means.
    """

    mean: np.ndarray
    cov: np.ndarray
    control_mean: np.ndarray


def _as_initial(x0, n: int, num_samples: int) -> np.ndarray:
    x0 = np.asarray(x0, dtype=float)
    if x0.shape == (n // 4, 4):
        x0 = x0.reshape(n)
    if x0.shape == (n,):
        return np.broadcast_to(x0, (num_samples, n)).copy()
    if x0.shape == (num_samples, n):
        return x0.copy()
    raise ValueError(f"x0 must have shape ({n},), ({n // 4}, 4) or ({num_samples}, {n}), got {x0.shape}")


def sample_rollouts(
    policy: GaussianPolicy,
    x0,
    num_samples: int,
    rng: np.random.Generator | None = None,
    noise: np.ndarray | None = None,
) -> Rollouts:
    """Sample rollouts of the policy, vectorized over samples.

    Args:
        policy: the Gaussian policy.
        x0: (n,), (N, 4) or (M, n) initial joint state(s).
        num_samples: M.
        rng: explicit generator for the control noise (required unless ``noise`` is given).
        noise: optional (M, T, N, d) standard-normal draws, for common random numbers across calls.

    Returns:
        Rollouts with states (M, T+1, N, 4) and controls (M, T, N, d).
    """
    T, N, d, n = policy.K.shape
    if noise is None:
        if rng is None:
            raise ValueError("sample_rollouts: pass an explicit np.random.Generator as rng (or noise)")
        noise = rng.standard_normal((num_samples, T, N, d))
    elif noise.shape != (num_samples, T, N, d):
        raise ValueError(f"sample_rollouts: noise must have shape {(num_samples, T, N, d)}, got {noise.shape}")
    chol = np.linalg.cholesky(policy.Sigma)  # (T, N, d, d)
    x = _as_initial(x0, n, num_samples)  # (M, n)
    states = np.empty((num_samples, T + 1, n))
    controls = np.empty((num_samples, T, N, d))
    states[:, 0] = x
    bcat = policy.B.transpose(0, 2, 1, 3).reshape(T, n, N * d)
    for t in range(T):
        u = policy.k[t] - np.einsum("idn,mn->mid", policy.K[t], x)  # (M, N, d)
        u = u + np.einsum("ide,mie->mid", chol[t], noise[:, t])
        controls[:, t] = u
        x = x @ policy.A[t].T + u.reshape(num_samples, N * d) @ bcat[t].T
        states[:, t + 1] = x
    return Rollouts(states=states.reshape(num_samples, T + 1, N, 4), controls=controls)


def propagate_moments(policy: GaussianPolicy, x0, x0_cov: np.ndarray | None = None) -> StateMoments:
    """Closed-form state moments: mu_{t+1} = F mu_t + beta, C_{t+1} = F C F^T + sum_j B_j Sigma_j B_j^T.

    Args:
        x0: (n,) or (N, 4) initial mean.
        x0_cov: optional (n, n) initial covariance (default zero: a known start).
    """
    T, N, d, n = policy.K.shape
    mu = _as_initial(x0, n, 1)[0]
    cov = np.zeros((n, n)) if x0_cov is None else np.asarray(x0_cov, dtype=float)
    if cov.shape != (n, n):
        raise ValueError(f"propagate_moments: x0_cov must have shape ({n}, {n}), got {cov.shape}")
    F, beta, W = policy.closed_loop()
    mean = np.empty((T + 1, n))
    covs = np.empty((T + 1, n, n))
    umean = np.empty((T, N, d))
    mean[0], covs[0] = mu, cov
    for t in range(T):
        umean[t] = policy.k[t] - policy.K[t] @ mu
        mu = F[t] @ mu + beta[t]
        cov = F[t] @ cov @ F[t].T + W[t]
        mean[t + 1], covs[t + 1] = mu, 0.5 * (cov + cov.T)
    return StateMoments(mean=mean, cov=covs, control_mean=umean)


def propagate_moments_batch(K: np.ndarray, k: np.ndarray, Sigma: np.ndarray, A: np.ndarray, B: np.ndarray,
                            x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`propagate_moments` of D same-shaped time-invariant-dynamics policies from known starts, at once.

    K (D, T, N, d, n), k (D, T, N, d), Sigma (D, T, N, d, d); A (n, n) and B (N, n, d) shared; x0 (D, n).
    Returns means (D, T+1, n) and covariances (D, T+1, n, n), equal to propagate_moments' to rounding.
    """
    D, T, N, d, n = K.shape
    bcat = B.transpose(1, 0, 2).reshape(n, N * d)  # (n, N d)
    F = A - bcat @ K.reshape(D, T, N * d, n)  # (D, T, n, n)
    beta = (k.reshape(D, T, N * d) @ bcat.T)  # (D, T, n)
    W = np.einsum("ind,ytide,ime->ytnm", B, Sigma, B)  # sum_j B_j Sigma_j B_j^T (D, T, n, n)
    mean = np.empty((D, T + 1, n))
    covs = np.empty((D, T + 1, n, n))
    mu = np.asarray(x0, dtype=float)
    cov = np.zeros((D, n, n))
    mean[:, 0], covs[:, 0] = mu, cov
    for t in range(T):
        Ft = F[:, t]
        mu = (Ft @ mu[..., None])[..., 0] + beta[:, t]
        cov = Ft @ cov @ np.swapaxes(Ft, -1, -2) + W[:, t]
        mean[:, t + 1], covs[:, t + 1] = mu, 0.5 * (cov + np.swapaxes(cov, -1, -2))
    return mean, covs
