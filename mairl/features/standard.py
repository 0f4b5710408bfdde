"""The four features of the paper's game: goal, speed, effort and proximity (DESIGN.md section 2)."""

from __future__ import annotations

import numpy as np

from mairl.features.base import (
    DISTANCE_EPS,
    Feature,
    FeatureParams,
    FeatureTerms,
    _place_local_grad,
    register_feature,
)


def goal_feature(x, u, params: FeatureParams, exact_hessian: bool = False, derivatives: bool = True
                 ) -> FeatureTerms:
    """phi_i = ||p_i - g_i||^2 [m^2]; grad 2 (p_i - g_i); Hessian 2 I on p_i (exact)."""
    n = x.shape[-2]
    diff = x[..., :2] - params.goals  # (..., N, 2)
    value = np.sum(diff**2, axis=-1)
    if not derivatives:
        return FeatureTerms(value)
    g_local = np.zeros(x.shape)
    g_local[..., :2] = 2.0 * diff
    h_local = np.zeros(x.shape[:-1] + (4, 4))
    h_local[..., 0, 0] = 2.0
    h_local[..., 1, 1] = 2.0
    return FeatureTerms(value, _place_local_grad(g_local, n), hess_local=h_local)


def speed_feature(x, u, params: FeatureParams, exact_hessian: bool = False, derivatives: bool = True
                  ) -> FeatureTerms:
    """phi_i = (||v_i|| - v_pref_i)^2 [m^2/s^2].

    grad = 2 (||v|| - v_pref) e with e = v / ||v||; Gauss-Newton Hessian 2 e e^T (PSD). The exact Hessian adds
    2 (||v|| - v_pref) / ||v|| (I - e e^T), indefinite when ||v|| < v_pref.
    """
    n = x.shape[-2]
    v = x[..., 2:]
    speed = np.sqrt(np.sum(v**2, axis=-1) + DISTANCE_EPS**2)  # (..., N)
    e = v / speed[..., None]
    err = speed - params.v_pref
    value = err**2
    if not derivatives:
        return FeatureTerms(value)
    g_local = np.zeros(x.shape)
    g_local[..., 2:] = 2.0 * err[..., None] * e
    eet = e[..., :, None] * e[..., None, :]  # (..., N, 2, 2)
    hv = 2.0 * eet
    if exact_hessian:
        hv = hv + (2.0 * err / speed)[..., None, None] * (np.eye(2) - eet)
    h_local = np.zeros(x.shape[:-1] + (4, 4))
    h_local[..., 2:, 2:] = hv
    return FeatureTerms(value, _place_local_grad(g_local, n), hess_local=h_local)


def effort_feature(x, u, params: FeatureParams, exact_hessian: bool = False, derivatives: bool = True
                   ) -> FeatureTerms:
    """phi_i = ||u_i||^2 [m^2/s^4]; grad 2 u_i; Hessian 2 I (exact). Depends on u_i only."""
    n = u.shape[-2]
    value = np.sum(u**2, axis=-1)
    if not derivatives:
        return FeatureTerms(value)
    grad_u = np.zeros(u.shape[:-1] + (n, 2))
    hess_u = np.zeros(u.shape[:-1] + (n, 2, 2))
    idx = np.arange(n)
    grad_u[..., idx, idx, :] = 2.0 * u
    hess_u[..., idx, idx, :, :] = 2.0 * np.eye(2)
    return FeatureTerms(value, grad_u=grad_u, hess_u=hess_u)


def _proximity_kernel(d: np.ndarray, rate: float = 0.2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """f(d) = (a d + 1)^-10 and its first two derivatives, a = ``rate`` (0.2: the paper's code); d > -1/a [m]."""
    base = rate * d + 1.0
    inv = 1.0 / base  # powers by products (about 10x faster than three float powers; equal to rounding)
    i2 = inv * inv
    i5 = i2 * i2 * inv
    f = i5 * i5
    i11 = f * inv
    df = -10.0 * rate * i11
    d2f = 110.0 * rate * rate * (i11 * inv)  # left to right: exactly 4.4 at a = 0.2 (rate**2 is one ulp off)
    return f, df, d2f


def _lateral(v: np.ndarray) -> np.ndarray:
    """(..., 2) unit vectors perpendicular (rotated +90 degrees) to v (..., 2); (0, 1) where v is zero."""
    perp = np.stack([-v[..., 1], v[..., 0]], axis=-1)
    norm = np.sqrt(np.sum(perp**2, axis=-1, keepdims=True))
    return np.where(norm > 0.0, perp / np.where(norm > 0.0, norm, 1.0), np.array([0.0, 1.0]))


def _break_coincidence(e: np.ndarray, dp: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The pair directions e_ij (..., N, N, 2), with a deterministic choice where p_i = p_j exactly (i != j).

    At zero distance (p_i - p_j) / ||p_i - p_j|| has no direction and the smoothed one is zero, so the proximity
    gradient vanishes and a symmetric game keeps coincident agents together. There e_ij = +n for i < j and -n for
    i > j, n the unit vector perpendicular to v_i + v_j ((0, 1) if that is zero): the lower-index agent is pushed
    to the left of the pair's common motion, the other to the right, and e stays antisymmetric (e_ji = -e_ij).
    Every pair with p_i != p_j keeps e_ij bit for bit.
    """
    n = dp.shape[-2]
    coincident = np.all(dp == 0.0, axis=-1) & ~np.eye(n, dtype=bool)  # (..., N, N)
    if not coincident.any():
        return e
    lateral = _lateral(v[..., :, None, :] + v[..., None, :, :])  # (..., N, N, 2), symmetric in i, j
    sign = np.where(np.arange(n)[:, None] < np.arange(n)[None, :], 1.0, -1.0)  # (N, N)
    return np.where(coincident[..., None], sign[..., None] * lateral, e)


def proximity_feature(x, u, params: FeatureParams, exact_hessian: bool = False, derivatives: bool = True
                      ) -> FeatureTerms:
    """phi_i = sum_{j != i} w_ij f(d_ij), d_ij = ||p_i - p_j|| - (r_i + r_j), f(d) = (0.2 d + 1)^-10.

    With e_ij = (p_i - p_j) / ||p_i - p_j||: d phi_i / d p_i = sum_j w_ij f'(d_ij) e_ij and
    d phi_i / d p_j = -w_ij f'(d_ij) e_ij. Gauss-Newton Hessian of each pair term: w_ij f'' e e^T on the
    [[+, -], [-, +]] blocks of (p_i, p_j) (PSD since f'' > 0); the exact Hessian adds
    w_ij f' / ||p_i - p_j|| (I - e e^T) (negative: indefinite). For coincident agents (p_i = p_j exactly) e_ij is
    a deterministic lateral direction (:func:`_break_coincidence`), so the game can separate them.
    """
    n = x.shape[-2]
    p = x[..., :2]
    dp = p[..., :, None, :] - p[..., None, :, :]  # (..., N, N, 2): p_i - p_j
    dist = np.sqrt(np.sum(dp**2, axis=-1) + DISTANCE_EPS**2)  # (..., N, N)
    e = dp / dist[..., None]  # (..., N, N, 2)
    e = _break_coincidence(e, dp, x[..., 2:])
    gap = dist - (params.radii[:, None] + params.radii[None, :])  # (..., N, N)
    f, df, d2f = _proximity_kernel(gap, params.proximity_rate)
    w = params.pair_weights  # (N, N), zero diagonal
    value = np.sum(w * f, axis=-1)
    if params.obstacles is not None:
        # Non-reactive obstacles: local terms sum_k f(d_ik) on p_i only.
        dq = p[..., :, None, :] - params.obstacles[:, None, :, :]  # (..., T+1, N, K, 2)
        qdist = np.sqrt(np.sum(dq**2, axis=-1) + DISTANCE_EPS**2)
        qf, qdf, qd2f = _proximity_kernel(qdist - (params.radii[:, None] + params.obstacle_radii[None, :]),
                                          params.proximity_rate)
        value = value + np.sum(qf, axis=-1)
    if not derivatives:
        return FeatureTerms(value)
    wdf = w * df  # (..., N, N)
    # Gradient: (..., N, N, 4) with [i, k, :2].
    grad_x = np.zeros(x.shape[:-2] + (n, n, 4))
    gi = wdf[..., None] * e  # (..., N, N, 2): contribution to d phi_i / d p_i from j, and minus it for p_j
    idx = np.arange(n)
    grad_x[..., :2] = -gi  # d phi_i / d p_j for j != i (gi[i, i] = 0 since w_ii = 0)
    grad_x[..., idx, idx, :2] = np.sum(gi, axis=-2)  # d phi_i / d p_i
    # Pair Hessian blocks M_ij (..., N, N, 2, 2).
    eet = e[..., :, None] * e[..., None, :]
    m = (w * d2f)[..., None, None] * eet
    if exact_hessian:
        m = m + (wdf / dist)[..., None, None] * (np.eye(2) - eet)
    if params.obstacles is None:
        return FeatureTerms(value, grad_x, hess_pair=m)
    qe = dq / qdist[..., None]
    coincident = np.all(dq == 0.0, axis=-1)  # (..., T+1, N, K): an agent exactly on an obstacle
    if coincident.any():
        qe = np.where(coincident[..., None], _lateral(x[..., 2:])[..., :, None, :], qe)
    grad_x[..., idx, idx, :2] += np.sum(qdf[..., None] * qe, axis=-2)
    qeet = qe[..., :, None] * qe[..., None, :]
    qh = qd2f[..., None, None] * qeet
    if exact_hessian:
        qh = qh + (qdf / qdist)[..., None, None] * (np.eye(2) - qeet)
    local = np.zeros(x.shape[:-1] + (4, 4))
    local[..., :2, :2] = np.sum(qh, axis=-3)
    return FeatureTerms(value, grad_x, hess_local=local, hess_pair=m)


register_feature(Feature("goal", "state", goal_feature, quadratic=True))
register_feature(Feature("speed", "state", speed_feature, quadratic=False))
register_feature(Feature("effort", "control", effort_feature, quadratic=True))
register_feature(Feature("proximity", "state", proximity_feature, quadratic=False))

DEFAULT_FEATURES: tuple[str, ...] = ("goal", "speed", "effort", "proximity")
"""Feature order of the default game: theta[:, k] weights DEFAULT_FEATURES[k]."""
