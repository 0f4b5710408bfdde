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
    obstacle_velocities: optional (T+1, K, 2) velocities [m/s] of the obstacles (features that anticipate, such as
        the time-to-collision term, read them; None: they are taken as static).
    """

    goals: np.ndarray
    v_pref: np.ndarray
    radii: np.ndarray
    pair_weights: np.ndarray
    obstacles: np.ndarray | None = None
    obstacle_radii: np.ndarray | None = None
    proximity_rate: float = 0.2
    obstacle_velocities: np.ndarray | None = None

    @property
    def num_agents(self) -> int:
        return self.goals.shape[0]

    @staticmethod
    def create(goals, v_pref, radii, pair_weights=None, obstacles=None, obstacle_radii=0.3,
               proximity_rate=0.2, obstacle_velocities=None) -> FeatureParams:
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
            if obstacle_velocities is not None:
                obstacle_velocities = np.asarray(obstacle_velocities, dtype=float)
                if obstacle_velocities.shape != obstacles.shape or not np.all(np.isfinite(obstacle_velocities)):
                    raise ValueError(f"FeatureParams: obstacle_velocities must be finite with the obstacles' shape "
                                     f"{obstacles.shape}, got {obstacle_velocities.shape}")
        elif obstacle_velocities is not None:
            raise ValueError("FeatureParams: obstacle_velocities given without obstacles")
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
                             obstacles=obstacles, obstacle_radii=obs_r, proximity_rate=float(proximity_rate),
                             obstacle_velocities=obstacle_velocities)


@dataclass(frozen=True, eq=False)
class FeatureTerms:
    """Value and derivatives of one feature for all agents; shapes in the module docstring.

    The state Hessian is stored compactly and assembled by :attr:`hess_x` on demand:
    ``hess_local`` (..., N, 4, 4) holds agent-local blocks d^2 phi_i / d s_i^2, and ``hess_pair``
    (..., N, N, 2, 2) holds pair blocks M_ij of position terms m_ij(p_i - p_j), which enter agent i's Hessian as
    [[+M, -M], [-M, +M]] on (p_i, p_j); a pair block of shape (..., N, N, 4, 4) is that of a term
    m_ij(s_i - s_j) of the whole relative state (positions and velocities: the time-to-collision term), entered
    the same way on (s_i, s_j). Fields that a feature does not depend on are None (zero).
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
        k = terms.hess_pair.shape[-1]  # 2: positions only; 4: the whole state
        m = weights[..., None, None, None] * terms.hess_pair  # (..., N, N, k, k), zero diagonal
        mm = np.moveaxis(np.moveaxis(m, -3, 0), -3, 0)  # (N_i, N_j, ..., k, k)
        ii, jj = idx[:, None], idx[None, :]
        o6[..., ii, jj, :k, jj, :k] += mm  # (p_j, p_j) block of agent i
        o6[..., ii, ii, :k, jj, :k] -= mm  # (p_i, p_j)
        o6[..., ii, jj, :k, ii, :k] -= mm  # (p_j, p_i)
        o6[..., idx, idx, :k, idx, :k] += np.moveaxis(np.sum(m, axis=-3), -3, 0)  # (p_i, p_i): sum_j M_ij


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

