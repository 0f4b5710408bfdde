"""The anticipatory time-to-collision interaction term (after Karamouzas, Skinner and Guy, PRL 2014).

Karamouzas et al. found that the interaction energy of two pedestrians is a function of their time to collision
tau under constant velocity, E(tau) = k tau^-2 exp(-tau / tau_0) with tau_0 ~ 3 s: a pair on a collision course
repels long before it is close, a pair on parallel or diverging paths does not interact at all. Their tau is
undefined off a collision course and the energy jumps at grazing, so the game's term is a smoothed version that is
finite and twice differentiable everywhere:

    z = s_i - s_j = (dp, dv)                  relative state (4,) of the pair [m, m/s]
    t = softplus_st(-dp.dv / (|dv|^2 + eps_v))  time of closest approach (regularized), >= 0 [s]
    m = dp + t dv,  d = sqrt(|m|^2 + eps^2)    miss vector and miss distance [m]
    g = softplus_sg(d - (r_i + r_j))           how far the pair misses contact, >= 0 [m]
    q = t / tau_0 + 2 log((t + tau_s) / tau_s) + g^2 / (2 sigma^2)
    E = exp(-q) = exp(-t / tau_0) (tau_s / (t + tau_s))^2 exp(-g^2 / 2 sigma^2)  in (0, 1]

The first two factors are Karamouzas' energy with tau regularized at zero (tau_s: it is 1 at t = 0); the third is
the collision-course gate (1 when the pair would touch at its closest approach, decaying with the miss distance):
on a collision course t is close to the time to collision, and a pair that misses by more than a few sigma has
(near) zero cost. phi_i = sum_j w_ij E_ij (+ sum_k E_ik over the non-reactive obstacles, with their velocities
``FeatureParams.obstacle_velocities``, static when None).

Gauss-Newton Hessian: E = r^2 with r = exp(-q / 2), so the Gauss-Newton Hessian of each pair term is
2 grad r grad r^T = (E / 2) grad q grad q^T (PSD), entered as a pair block on the whole relative state
(FeatureTerms.hess_pair of shape (..., N, N, 4, 4)). The exact Hessian adds 2 r hess r (indefinite); with
``exact_hessian=True`` it is computed by central differences (step 1e-5) of the analytic gradient (a diagnostic
path: the solver uses Gauss-Newton Hessians by default).
"""

from __future__ import annotations

import numpy as np

from mairl.features.base import DISTANCE_EPS, Feature, FeatureParams, FeatureTerms, register_feature

TTC_TAU0 = 3.0
"""tau_0 [s]: Karamouzas et al.'s exponential cutoff of the anticipation time."""
TTC_TAU_S = 1.0
"""tau_s [s]: regularizes tau^-2 at tau = 0 (the energy is 1 there)."""
TTC_SIGMA = 0.35
"""sigma [m]: width of the collision-course gate in miss distance beyond contact."""
TTC_TIME_SMOOTHING = 0.2
"""st [s]: softplus scale of the time of closest approach (a pair moving apart has t -> 0 smoothly)."""
TTC_GAP_SMOOTHING = 0.1
"""sg [m]: softplus scale of the miss gap (overlapping at closest approach: g -> 0 smoothly)."""
TTC_VELOCITY_EPS = 1.0
"""eps_v [m^2/s^2]: added to |dv|^2. It keeps t finite for pairs at equal velocities, and it damps t where the
relative speed is small (below ~1 m/s): there -dp.dv / |dv|^2 changes by seconds with a few cm/s of velocity noise,
and with eps_v = 0.01 a third of 30 sampled ETH/UCY training games (up to 4 walkers) did not converge in 100 solver
iterations (with 1.0, all did); a head-on pair closing at 2.6 m/s keeps 87% of its t."""


def _softplus(x: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """scale log(1 + exp(x / scale)) and its derivative sigmoid(x / scale), overflow-safe."""
    y = x / scale
    e = np.exp(-np.abs(y))  # one exponential for both: log(1 + exp(y)) = max(y, 0) + log1p(exp(-|y|))
    return scale * (np.maximum(y, 0.0) + np.log1p(e)), np.where(y >= 0.0, 1.0, e) / (1.0 + e)


def ttc_energy(z: np.ndarray, contact: np.ndarray, derivatives: bool = True
               ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The smoothed energy E (...), its gradient grad q (..., 4) of q = -log E, for relative states z (..., 4) =
    (dp, dv) [m, m/s] and contact distances (...) r_i + r_j [m] (see the module docstring).

    Returns (E, grad q, grad E = -E grad q); the last two are None with derivatives=False.
    """
    energy, dq = ttc_parts(z[..., 0], z[..., 1], z[..., 2], z[..., 3], contact, derivatives)
    if not derivatives:
        return energy, None, None
    dq = np.stack(dq, axis=-1)  # (..., 4)
    return energy, dq, -energy[..., None] * dq


def ttc_parts(dpx: np.ndarray, dpy: np.ndarray, dvx: np.ndarray, dvy: np.ndarray, contact: np.ndarray,
              derivatives: bool = True) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """:func:`ttc_energy` on the components of z (each (...)): E and the four components of grad q (None with
    derivatives=False). Component arithmetic (no length-2 or length-4 inner axes), the module docstring's formulas
    with the divisions by |dv|^2 + eps_v and by d done once as reciprocals (equal to the direct form to rounding)."""
    a = dvx * dvx + dvy * dvy + TTC_VELOCITY_EPS  # (...)
    b = dpx * dvx + dpy * dvy
    ia = 1.0 / a
    t, dt_ds = _softplus(-b * ia, TTC_TIME_SMOOTHING)
    mx, my = dpx + t * dvx, dpy + t * dvy  # miss vector m = dp + t dv
    d = np.sqrt(mx * mx + my * my + DISTANCE_EPS**2)
    g, dg_dd = _softplus(d - contact, TTC_GAP_SMOOTHING)
    q = t / TTC_TAU0 + 2.0 * np.log((t + TTC_TAU_S) / TTC_TAU_S) + g * g / (2.0 * TTC_SIGMA**2)
    energy = np.exp(-q)
    if not derivatives:
        return energy, None
    # s = -b / a: d s / d dp = -dv / a ;  d s / d dv = -dp / a + 2 b dv / a^2 ; dt = dt_ds ds
    w = dt_ds * ia
    k = 2.0 * b * ia * w
    dt = (-w * dvx, -w * dvy, k * dvx - w * dpx, k * dvy - w * dpy)
    # m = dp + t dv: d m / d dp = I + dv dt_dp^T, d m / d dv = t I + dv dt_dv^T ; d d = m^T d m / d
    inv_d = 1.0 / d
    ex, ey = mx * inv_d, my * inv_d
    edv = ex * dvx + ey * dvy
    k1 = 1.0 / TTC_TAU0 + 2.0 / (t + TTC_TAU_S)
    k2 = g * dg_dd / TTC_SIGMA**2
    # grad q = k1 dt + k2 dd, dd = edv dt + (ex, ey, t ex, t ey)
    c = k1 + k2 * edv
    k2x, k2y = k2 * ex, k2 * ey
    return energy, [c * dt[0] + k2x, c * dt[1] + k2y, c * dt[2] + t * k2x, c * dt[3] + t * k2y]


FD_STEP = 1e-5
"""Central-difference step [m, m/s] of the exact Hessian (exact_hessian=True only)."""


def _exact_energy_hessian(z: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """Hessian (..., 4, 4) of E at z (..., 4), by central differences of the analytic gradient."""
    cols = []
    for a in range(4):
        step = np.zeros(4)
        step[a] = FD_STEP
        cols.append((ttc_energy(z + step, contact)[2] - ttc_energy(z - step, contact)[2]) / (2 * FD_STEP))
    h = np.stack(cols, axis=-1)
    return 0.5 * (h + np.swapaxes(h, -1, -2))


def ttc_feature(x, u, params: FeatureParams, exact_hessian: bool = False, derivatives: bool = True
                ) -> FeatureTerms:
    """phi_i = sum_{j != i} w_ij E(s_i - s_j) (+ sum_k E(s_i - o_k) over obstacles); E in (0, 1].

    Gradient: d phi_i / d s_i = sum_j w_ij grad E_ij, d phi_i / d s_j = -w_ij grad E_ij. Gauss-Newton Hessian:
    pair blocks w_ij (E / 2) grad q grad q^T on (s_i, s_j) (and local blocks for the obstacles), PSD.
    x (..., N, 4) -> FeatureTerms in the layout of mairl.features.base.
    """
    n = x.shape[-2]
    z = x[..., :, None, :] - x[..., None, :, :]  # (..., N, N, 4): s_i - s_j
    contact = params.radii[:, None] + params.radii[None, :]  # (N, N)
    energy, dq, de = ttc_energy(z, contact, derivatives)
    w = params.pair_weights  # (N, N), zero diagonal
    value = np.sum(w * energy, axis=-1)
    obstacle_terms = None
    if params.obstacles is not None and params.obstacles.shape[1] > 0:
        ov = params.obstacle_velocities if params.obstacle_velocities is not None else np.zeros_like(
            params.obstacles)
        obs = np.concatenate([params.obstacles, ov], axis=-1)  # (T+1, K, 4)
        zo = x[..., :, None, :] - obs[:, None, :, :]  # (..., T+1, N, K, 4)
        ocontact = params.radii[:, None] + params.obstacle_radii[None, :]  # (N, K)
        obstacle_terms = ttc_energy(zo, ocontact, derivatives)
        value = value + np.sum(obstacle_terms[0], axis=-1)
    if not derivatives:
        return FeatureTerms(value)
    gi = w[..., None] * de  # (..., N, N, 4)
    idx = np.arange(n)
    grad_x = -gi  # d phi_i / d s_j (zero for j = i since w_ii = 0)
    grad_x[..., idx, idx, :] = np.sum(gi, axis=-2)  # d phi_i / d s_i
    if exact_hessian:
        pair = w[..., None, None] * _exact_energy_hessian(z, contact)
    else:
        pair = (0.5 * w * energy)[..., None, None] * (dq[..., :, None] * dq[..., None, :])  # (..., N, N, 4, 4)
    local = None
    if obstacle_terms is not None:
        oe, odq, ode = obstacle_terms
        grad_x[..., idx, idx, :] += np.sum(ode, axis=-2)
        if exact_hessian:
            local = np.sum(_exact_energy_hessian(zo, ocontact), axis=-3)
        else:
            local = np.sum((0.5 * oe)[..., None, None] * (odq[..., :, None] * odq[..., None, :]), axis=-3)
    return FeatureTerms(value, grad_x, hess_local=local, hess_pair=pair)


register_feature(Feature("ttc", "state", ttc_feature, quadratic=False))

CROWD_FEATURES: tuple[str, ...] = ("goal", "speed", "effort", "proximity", "ttc")
"""The feature set of the simulated crowd's games (the predictor's default stays DEFAULT_FEATURES)."""
