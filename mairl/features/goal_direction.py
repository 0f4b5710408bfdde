"""Goal features consistent with distant goals: walk toward the goal at the preferred speed (issue 15 item 4).

The paper's goal feature ||p_i - g_i||^2 at every step pulls a walker ahead of its schedule toward a distant goal
(the pull grows with the distance, so a goal 30 m away speeds the walker up). ``goal_direction`` instead
penalizes the difference between the velocity and a desired velocity that points at the goal with the preferred
speed (a social-force-like driving term):

    phi_i = ||v_i - s_i u_i||^2,   u_i = (g_i - p_i) / D_i,   D_i = sqrt(||g_i - p_i||^2 + d0^2),

with s_i = v_pref_i and d0 = :data:`ARRIVAL_RADIUS`. Far from the goal (||g - p|| >> d0) |u| -> 1, so the desired
speed is the preferred speed whatever the distance: a goal 30 m away does not change the walking speed, only the
heading. Within about d0 of the goal the desired speed falls smoothly to zero (arrival), and the feature is smooth
everywhere (no division by zero at the goal).

Derivatives (w = g - p, M = I / D - w w^T / D^3 = -du/dp, symmetric, r = v - s u):
d phi / d p = 2 s M r, d phi / d v = 2 r; the Gauss-Newton Hessian 2 J^T J with J = dr/ds = [s M, I] is PSD by
construction: [[2 s^2 M M, 2 s M], [2 s M, 2 I]] on (p, v). It is an agent-local state feature (compact
``hess_local`` blocks, :mod:`mairl.features.base`).
"""

from __future__ import annotations

import numpy as np

from mairl.features.base import Feature, FeatureParams, FeatureTerms, _place_local_grad, register_feature

__all__ = ["ARRIVAL_RADIUS", "GOAL_DIRECTION_FEATURES", "goal_direction_feature"]

ARRIVAL_RADIUS = 1.0
"""d0 [m]: the desired speed is v_pref |g - p| / sqrt(|g - p|^2 + d0^2), so 0.71 v_pref at d0 from the goal,
0.99 v_pref at 7 d0 and zero at the goal."""


def goal_direction_feature(x, u, params: FeatureParams, exact_hessian: bool = False, derivatives: bool = True
                           ) -> FeatureTerms:
    """phi_i = ||v_i - v_pref_i (g_i - p_i) / sqrt(||g_i - p_i||^2 + d0^2)||^2 [m^2/s^2] (module docstring).

    x (..., N, 4) states; returns value (..., N), the gradient in joint layout and the PSD Gauss-Newton Hessian
    as agent-local (..., N, 4, 4) blocks. ``exact_hessian`` adds the r-weighted curvature of u on (p, p),
    -2 s sum_k r_k d^2 u_k / d p^2 (indefinite in general).
    """
    n = x.shape[-2]
    w = params.goals - x[..., :2]  # (..., N, 2) g - p
    dist2 = np.sum(w**2, axis=-1) + ARRIVAL_RADIUS**2  # (..., N) D^2
    d = np.sqrt(dist2)
    s = params.v_pref  # (N,)
    unit = w / d[..., None]  # (..., N, 2)
    r = x[..., 2:] - s[..., None] * unit  # (..., N, 2)
    value = np.sum(r**2, axis=-1)
    if not derivatives:
        return FeatureTerms(value)
    m = np.eye(2) / d[..., None, None] - w[..., :, None] * w[..., None, :] / (dist2 * d)[..., None, None]
    sm = s[..., None, None] * m  # (..., N, 2, 2), symmetric
    g_local = np.zeros(x.shape)
    g_local[..., :2] = 2.0 * np.einsum("...ij,...j->...i", sm, r)
    g_local[..., 2:] = 2.0 * r
    h_local = np.zeros(x.shape[:-1] + (4, 4))
    h_local[..., :2, :2] = 2.0 * np.einsum("...ij,...jk->...ik", sm, sm)
    h_local[..., :2, 2:] = 2.0 * sm
    h_local[..., 2:, :2] = 2.0 * sm
    h_local[..., 2:, 2:] = 2.0 * np.eye(2)
    if exact_hessian:
        # sum_k r_k d^2 u_k / dw_a dw_b = -(r_a w_b + r_b w_a + (r.w) delta_ab) / D^3 + 3 (r.w) w_a w_b / D^5
        rw = np.sum(r * w, axis=-1)  # (..., N)
        outer = r[..., :, None] * w[..., None, :]
        curv = (-(outer + np.swapaxes(outer, -1, -2) + rw[..., None, None] * np.eye(2)) / (dist2 * d)[..., None, None]
                + 3.0 * (rw / (dist2 * dist2 * d))[..., None, None] * w[..., :, None] * w[..., None, :])
        h_local[..., :2, :2] -= 2.0 * s[..., None, None] * curv
    return FeatureTerms(value, _place_local_grad(g_local, n), hess_local=h_local)


register_feature(Feature("goal_direction", "state", goal_direction_feature, quadratic=False))

GOAL_DIRECTION_FEATURES: tuple[str, ...] = ("goal_direction", "speed", "effort", "proximity")
"""Feature order of the goal-directed game (the scene-goal predictor): the squared goal distance is replaced by
the goal-direction term; speed, effort and proximity as in the paper's game."""
