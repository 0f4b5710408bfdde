"""Cost features of the pedestrian game: value, gradient and a PSD Gauss-Newton Hessian.

Every feature phi_f is evaluated for all agents at once and vectorized over any leading batch/time axes.
Inputs are per-agent states ``x`` (..., N, 4) and controls ``u`` (..., N, 2). A feature returns
:class:`FeatureTerms` in joint layout:

- ``value``   (..., N)               phi_f of agent i
- ``grad_x``  (..., N, N, 4)         d phi_i / d s_k
- ``hess_x``  (..., N, N, 4, N, 4)   d^2 phi_i / d s_k d s_m   (reshape to (..., N, n, n), n = 4N), assembled
                                     on demand from compact agent-local and pair blocks
- ``grad_u``  (..., N, N, 2)         d phi_i / d u_j
- ``hess_u``  (..., N, N, 2, 2)      d^2 phi_i / d u_j^2 (features have no cross-control u_j u_k terms)

State features have zero control terms and vice versa (no x-u cross terms). Features follow DESIGN.md
section 2; the registry :data:`FEATURES` looks them up by name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

DISTANCE_EPS = 1e-6
"""Smoothing [m] of ||p_i - p_j|| and [m/s] of ||v_i|| so gradients stay finite at zero."""


@dataclass(frozen=True, eq=False)
class FeatureParams:
    """Per-agent constants that features read. All fields are (N, ...).

    goals: (N, 2) goal positions g_i [m].
    v_pref: (N,) preferred speeds [m/s].
    radii: (N,) disc radii r_i [m].
    pair_weights: (N, N) weight w_ij >= 0 that agent i puts on avoiding agent j (zero diagonal); this is how a
        pedestrian's visibility of the robot enters the game.
    obstacles: optional (T+1, K, 2) positions [m] of K non-reactive movers over the horizon (e.g. the others'
        constant-velocity futures in single-agent MaxEnt IRL). Every agent avoids them with the proximity kernel;
        state features must then be evaluated on inputs whose time axis is the (T+1) axis, (..., T+1, N, 4).
    obstacle_radii: (K,) their radii [m] (present when obstacles are).
    proximity_rate: a [1/m] of the proximity kernel f(d) = (a d + 1)^-10 (0.2: the paper's; larger is shorter
        range).
    """

    goals: np.ndarray
    v_pref: np.ndarray
    radii: np.ndarray
    pair_weights: np.ndarray
    obstacles: np.ndarray | None = None
    obstacle_radii: np.ndarray | None = None
    proximity_rate: float = 0.2

    @property
    def num_agents(self) -> int:
        return self.goals.shape[0]

    @staticmethod
    def create(goals, v_pref, radii, pair_weights=None, obstacles=None, obstacle_radii=0.3,
               proximity_rate=0.2) -> FeatureParams:
        """Build and validate parameters; ``pair_weights`` defaults to all-ones off the diagonal."""
        goals = np.asarray(goals, dtype=float)
        if goals.ndim != 2 or goals.shape[1] != 2:
            raise ValueError(f"FeatureParams: goals must have shape (N, 2), got {goals.shape}")
        n = goals.shape[0]
        v_pref = np.broadcast_to(np.asarray(v_pref, dtype=float), (n,)).copy()
        radii = np.broadcast_to(np.asarray(radii, dtype=float), (n,)).copy()
        if pair_weights is None:
            pair_weights = np.ones((n, n)) - np.eye(n)
        pair_weights = np.asarray(pair_weights, dtype=float)
        if pair_weights.shape != (n, n):
            raise ValueError(f"FeatureParams: pair_weights must have shape ({n}, {n}), got {pair_weights.shape}")
        for name, arr in (("goals", goals), ("v_pref", v_pref), ("radii", radii), ("pair_weights", pair_weights)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"FeatureParams: {name} contains NaN or inf")
        if np.any(radii < 0) or np.any(radii > 2.0):
            raise ValueError(f"FeatureParams: radii must lie in [0, 2] m, got {radii}")
        if np.any(pair_weights < 0):
            raise ValueError("FeatureParams: pair_weights must be non-negative")
        pair_weights = pair_weights * (1.0 - np.eye(n))
        obs_r = None
        if obstacles is not None:
            obstacles = np.asarray(obstacles, dtype=float)
            if obstacles.ndim != 3 or obstacles.shape[2] != 2:
                raise ValueError(f"FeatureParams: obstacles must have shape (T+1, K, 2), got {obstacles.shape}")
            obs_r = np.broadcast_to(np.asarray(obstacle_radii, dtype=float), (obstacles.shape[1],)).copy()
            if not (np.all(np.isfinite(obstacles)) and np.all(np.isfinite(obs_r))):
                raise ValueError("FeatureParams: obstacles contain NaN or inf")
        if not (np.isfinite(proximity_rate) and proximity_rate > 0):
            raise ValueError(f"FeatureParams: proximity_rate must be positive, got {proximity_rate}")
        top = np.sort(radii)[::-1]
        reach = float(top[0] + top[1]) if n > 1 else 0.0  # the largest pair sum r_i + r_j, i != j
        if obs_r is not None and obs_r.size:
            reach = max(reach, float(np.max(radii, initial=0.0) + np.max(obs_r)))
        if proximity_rate * reach >= 1.0:  # (a d + 1) must stay positive down to full overlap, d = -(r_i + r_j)
            raise ValueError(f"FeatureParams: proximity_rate {proximity_rate} makes the kernel (a d + 1)^-10 "
                             f"singular for overlapping discs of radii summing to {reach:g} m; need "
                             f"proximity_rate < {1.0 / reach:g}")
        return FeatureParams(goals=goals, v_pref=v_pref, radii=radii, pair_weights=pair_weights,
                             obstacles=obstacles, obstacle_radii=obs_r, proximity_rate=float(proximity_rate))


@dataclass(frozen=True, eq=False)
class FeatureTerms:
    """Value and derivatives of one feature for all agents; shapes in the module docstring.

    The state Hessian is stored compactly and assembled by :attr:`hess_x` on demand:
    ``hess_local`` (..., N, 4, 4) holds agent-local blocks d^2 phi_i / d s_i^2, and ``hess_pair``
    (..., N, N, 2, 2) holds pair blocks M_ij of position terms m_ij(p_i - p_j), which enter agent i's Hessian as
    [[+M, -M], [-M, +M]] on (p_i, p_j). Fields that a feature does not depend on are None (zero).
    """

    value: np.ndarray
    grad_x: np.ndarray | None = None
    hess_local: np.ndarray | None = None
    hess_pair: np.ndarray | None = None
    grad_u: np.ndarray | None = None
    hess_u: np.ndarray | None = None

    @property
    def hess_x(self) -> np.ndarray | None:
        """Joint state Hessian (..., N, N, 4, N, 4), or None for control features."""
        if self.hess_local is None and self.hess_pair is None:
            return None
        n = self.value.shape[-1]
        out = np.zeros(self.value.shape + (n, 4, n, 4))
        flat = out.reshape(self.value.shape[:-1] + (n, 4 * n, 4 * n))
        add_state_hessian(flat, self, np.ones(self.value.shape))
        return out


def add_state_hessian(out: np.ndarray, terms: FeatureTerms, weights: np.ndarray) -> None:
    """out (..., N, n, n) += weights (..., N) * d^2 phi_i / d x^2, scattering the compact blocks in place."""
    n = out.shape[-3]
    o6 = out.reshape(out.shape[:-2] + (n, 4, n, 4))  # a view: (..., i, k, a, m, b)
    idx = np.arange(n)
    if terms.hess_local is not None:
        local = weights[..., None, None] * terms.hess_local  # (..., N, 4, 4)
        # Non-adjacent advanced indices put their broadcast axis first: target shape (N, ..., 4, 4).
        o6[..., idx, idx, :, idx, :] += np.moveaxis(local, -3, 0)
    if terms.hess_pair is not None:
        m = weights[..., None, None, None] * terms.hess_pair  # (..., N, N, 2, 2), zero diagonal
        mm = np.moveaxis(np.moveaxis(m, -3, 0), -3, 0)  # (N_i, N_j, ..., 2, 2)
        ii, jj = idx[:, None], idx[None, :]
        o6[..., ii, jj, :2, jj, :2] += mm  # (p_j, p_j) block of agent i
        o6[..., ii, ii, :2, jj, :2] -= mm  # (p_i, p_j)
        o6[..., ii, jj, :2, ii, :2] -= mm  # (p_j, p_i)
        o6[..., idx, idx, :2, idx, :2] += np.moveaxis(np.sum(m, axis=-3), -3, 0)  # (p_i, p_i): sum_j M_ij


@dataclass(frozen=True)
class Feature:
    """A named cost feature.

    name: registry key.
    kind: "state" (depends on x, evaluated at t = 0..T) or "control" (depends on u, t = 0..T-1).
    fn: (x (..., N, 4), u (..., N, 2) or None, params, exact_hessian, derivatives) -> FeatureTerms; with
        derivatives=False only ``value`` is computed.
    quadratic: True if the feature is exactly quadratic (its Gauss-Newton Hessian is exact).
    """

    name: str
    kind: str
    fn: Callable[..., FeatureTerms]
    quadratic: bool

    def __call__(self, x, u, params: FeatureParams, exact_hessian: bool = False,
                 derivatives: bool = True) -> FeatureTerms:
        return self.fn(x, u, params, exact_hessian, derivatives)


def _place_local_grad(local: np.ndarray, num_agents: int) -> np.ndarray:
    """Per-agent gradients (..., N, 4) -> joint layout (..., N, N, 4)."""
    out = np.zeros(local.shape[:-2] + (num_agents, num_agents, 4))
    idx = np.arange(num_agents)
    out[..., idx, idx, :] = local
    return out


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
    f = base**-10
    df = -10.0 * rate * base**-11
    d2f = 110.0 * rate * rate * base**-12  # left to right: exactly 4.4 at a = 0.2 (rate**2 is one ulp off)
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


FEATURES: dict[str, Feature] = {}
"""Registry of features by name."""


def register_feature(feature: Feature) -> Feature:
    """Add a feature to :data:`FEATURES`; a duplicate name is an error."""
    if feature.name in FEATURES:
        raise ValueError(f"register_feature: a feature named {feature.name!r} is already registered")
    if feature.kind not in ("state", "control"):
        raise ValueError(f"register_feature: kind must be 'state' or 'control', got {feature.kind!r}")
    FEATURES[feature.name] = feature
    return feature


def get_feature(name: str) -> Feature:
    """Look a feature up by name; an unknown name lists the registered ones."""
    try:
        return FEATURES[name]
    except KeyError:
        raise ValueError(f"unknown feature {name!r}; registered: {', '.join(sorted(FEATURES))}") from None


register_feature(Feature("goal", "state", goal_feature, quadratic=True))
register_feature(Feature("speed", "state", speed_feature, quadratic=False))
register_feature(Feature("effort", "control", effort_feature, quadratic=True))
register_feature(Feature("proximity", "state", proximity_feature, quadratic=False))

DEFAULT_FEATURES: tuple[str, ...] = ("goal", "speed", "effort", "proximity")
"""Feature order of the default game: theta[:, k] weights DEFAULT_FEATURES[k]."""
