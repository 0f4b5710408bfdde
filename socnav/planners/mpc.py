"""`mpc`: chance-constrained model-predictive control of a holonomic double-integrator robot (cvxpy).

The quadratic program, built once with cvxpy Parameters (DPP) and re-solved every tick. State x_t = (p_t, v_t)
(4,) [m, m/s], control u_t (2,) [m/s^2], step dt, t = 0..H:

    minimize    w_track sum_{t=1..H} ||p_t - r_t||^2 + w_term ||p_H - r_H||^2 + w_effort sum_{t<H} ||u_t||^2
                + w_smooth (||u_0 - u_prev||^2 + sum_{t=1..H-1} ||u_t - u_{t-1}||^2) + w_slack sum_{j,t} s_jt
    subject to  x_{t+1} = A x_t + B u_t                    exact discretization, (1) one vectorized constraint
                x_0 = (p_now, v_now)
                c_m^T v_t <= v_max cos(pi/M),  t = 1..H      (2) M-gon inscribed in the speed disc
                c_m^T u_t <= a_max cos(pi/M),  t = 0..H-1    (3) M-gon inscribed in the acceleration disc
                n_jt^T p_t >= b_jt - s_jt,  s_jt >= 0        (4) collision half-spaces, j = K pedestrian + W wall slots

r_t is the reference path at the preferred speed, stopping at the goal, along the global route through the free
space of the walls (socnav.route: grid shortest path + string pulling, the farthest route vertex in sight and the
rest; re-planned from the robot when none is in sight; a goal that cannot be reached is a NoRouteError, a
ValueError, at the first tick). With `MPCConfig.route = False` (the behaviour before the route): the straight line
to the goal, or, when a wall segment crosses it, a polyline around the end of that segment (`detour`, local).
u_prev is the first control of the previous plan. c_m = (cos 2 pi m / M, sin 2 pi m / M): the polygons
are inner approximations (every vertex on the circle), so a feasible plan respects the true disc limits.

Chance constraints (4), pedestrians (Blackmore, Ono & Williams 2011, linearized): pedestrian k at step t is
predicted N(mu_kt, Sigma_kt). With the unit normal n_kt pointing from mu_kt to the robot's previous plan p_bar_t,
P(n^T (p_t - q) >= r) >= 1 - eps for q ~ N(mu, Sigma) holds iff

    n^T p_t >= n^T mu + r + z_(1-eps) sqrt(n^T Sigma n),     r = r_robot + r_ped + margin.

Since |p - mu| >= n^T (p - mu), the half-space keeps the mean at least r away for any unit n. The right-hand side
b_kt is computed in numpy, so the normals and offsets are separate Parameters and n * p is parameter x variable
(DPP); n x mu would be parameter x parameter and is not (see ../shared/FACTS.md). The slack s >= 0 with its L1
penalty (an exact penalty when w_slack exceeds the multipliers) keeps the problem feasible when a pedestrian is
already too close.

Risk allocation (`MPCConfig.risk_allocation = "joint"`, the default): one budget Delta bounds the probability that
the plan violates any pedestrian half-space, over all pedestrians, mixture modes and steps, by Boole's inequality;
each constraint (j, t) gets its own eps_jt, z_jt = Phi^-1(1 - eps_jt) (see `allocate_risk`: one pass of iterative
risk allocation, Ono & Williams 2008: a constraint inactive at the linearization path keeps `headroom` times the
risk it uses there, the active ones share the rest equally, water-filling). Forecasts may be Gaussian or
Gaussian mixtures (mairl.types.as_mixture; a Gaussian is K = 1): every mode of weight >= `mode_threshold` (and
lighter ones beyond the allowance `drop_share` Delta) is a slot of its own with conditional risk eps / w (its
share of the risk); the dropped modes' weight is charged to the budget once per pedestrian. Slots go to the
pedestrian-modes nearest to the linearization path (`max_pedestrians` of them); farther pedestrians are outside
the constraint set. "per_step" is the behaviour before: eps = `risk` for every pedestrian and step (no union
bound). Deadlock escape (`_escape`): without `deadlock_progress` along the route in `deadlock_window`, Delta is
doubled per level (up to `escape_levels`; the mean clearance r, the walls and the slack penalty stay), and from
level 2 the route is re-planned around standing pedestrians. Passive safety (`passive_safety`, default on): every
half-space of a walking pedestrian is capped so that braking at max_accel from the current velocity satisfies it,
so the robot may always stop and let it pass instead of fleeing backward (intersection_sne seed 0, mairl crowd
and forecasts: without it the robot backed off 14 m and timed out); standing pedestrians keep the full one.

Walls: the W wall segments nearest to the linearization path. For any unit normal n the half-space
n^T p_t >= max(n^T a, n^T b) + r_robot + wall half-thickness + margin keeps the whole segment [a, b] that far away.
n comes from the closest point of the segment to p_bar_t; where the linearization path has crossed the segment, or
(the robot facing it) passes the far side of its line around an end that cannot be rounded (a joint turning toward
the robot, e.g. the inside of an L), the segment's line normal toward the robot is used, so no plan is pulled
through a wall (see `wall_halfspaces`).

Linearization and warm start: the previous plan shifted by the time elapsed (re-anchored at the robot's position);
the reference path on the first tick or when the previous plan is stale. (PIQP and CLARABEL take no primal start
through cvxpy; warm_start=True makes cvxpy update their existing setup instead of building a new one; the first
solve of an episode sets up afresh, so episodes are independent.)

Head-on symmetry: where a pedestrian is (nearly) straight ahead of or behind the linearization point along the
reference direction, the lateral component of the normal is raised to `min_lateral` on one side (the side the
linearization path passes on at its closest approach, else `keep_right`), so the robot does not stop in front of a
pedestrian standing on its line. Any unit normal gives a valid (conservative) half-space.

Forecasts are resampled onto the MPC's times (linear interpolation from the current position with zero
covariance; beyond the forecast horizon the mean continues at the last predicted velocity and the covariance is
scaled up linearly in time). Without a forecast the pedestrians are static obstacles at their current positions
with zero covariance (predictor `none`). Unused slots hold a valid normal and an offset 100 m below the robot, so
the shapes never change.

Solvers: `MPCConfig.solvers` in order (PIQP, then CLARABEL); a solve counts when its status is optimal and the
values are finite. PIQP is called directly (`_DirectPIQP`: the same QP assembled in numpy/scipy once, its data
updated each tick; `MPCConfig.direct`), which removes cvxpy's per-solve parameter mapping (about half the tick;
bench/bench_mpc.py); CLARABEL goes through the cvxpy program, which gets the tick's data only when it is needed.
Interaction-aware iterations (`interaction_iterations`, the `mpc_ia` planner): after the first solve, the forecast
means are conditioned on the plan (`react`: the pedestrians yield to the planned robot positions), the constraints
re-linearized about the plan and the QP solved again, a fixed number of times per tick (each warm: the solver's
setup is updated, not rebuilt); a failed iterate keeps the previous plan. When all solvers fail, the robot brakes
at the maximum deceleration along its current velocity (status "fallback", counted in `stats["fallback_count"]`).
The command is the planned velocity one control period (observation.dt) ahead. cvxpy is imported when the planner
is built, not when this module is imported.

Per-tick `PlanOutput.stats`: status_code (STATUS_CODES), solver (index into MPCConfig.solvers, -1: braking),
secondary (1: a later solver was needed), fallback (1: braking), fallback_count (braking ticks this episode),
iterations, solve_time_s (solver-reported), solve_wall_s (wall time of the problem.solve calls), max_slack and
sum_slack [m], num_pedestrians (pedestrian-mode slots) and num_walls (slots in use), detour (1: the reference
has a waypoint before the goal), escape_level, route_replans, and for the joint allocation risk_budget (Delta at
this level), risk_spent (sum w eps + dropped_mass), dropped_mass, constraints_matter, pedestrians_constrained.
"""

from __future__ import annotations

import math
import time
import types
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import ndtr, ndtri

from mairl.types import GaussianForecast, GaussianMixtureForecast, as_mixture
from socnav.episode import Observation, PlanOutput
from socnav.geometry import closest_points, segment_distances
from socnav.route import RouteFollower
from socnav.scenario import Scenario

STATUS_CODES: dict[str, int] = {
    "optimal": 0,
    "optimal_inaccurate": 1,
    "infeasible": 2,
    "infeasible_inaccurate": 3,
    "unbounded": 4,
    "unbounded_inaccurate": 5,
    "user_limit": 6,
    "solver_error": 7,
    "exception": 8,
    "non_finite": 9,
}
"""`stats["status_code"]`: cvxpy status -> code; `exception`: the solve raised; `non_finite`: no finite values."""

DISABLED_OFFSET = 100.0
"""An unused constraint slot asks for n^T p >= n^T p_now - DISABLED_OFFSET [m]: never active within a horizon."""

_SOLVER_OPTIONS: dict[str, dict[str, Any]] = {"PIQP": {"compute_timings": True, "preconditioner_reuse_on_update": True}}
"""Extra keyword arguments per solver: PIQP reports solve_time only with compute_timings; reusing its Ruiz scaling
across the per-tick updates saves ~0.25 ms a tick (measured with bench/bench_mpc.py)."""

_TINY = 1e-9


@dataclass(frozen=True)
class MPCConfig:
    """Settings of the MPC planner. Limits (speed, acceleration, preferred speed, radius) come from the scenario."""

    horizon: int = 20
    """Number of MPC steps H."""
    dt: float = 0.2
    """MPC step [s] (independent of the control period; forecasts are resampled onto it)."""
    max_pedestrians: int = 20
    """K: pedestrian slots; the K active pedestrians nearest to the linearization path over the horizon."""
    max_walls: int = 8
    """W: wall slots; the W wall segments nearest to the linearization path."""
    risk: float = 0.05
    """risk_allocation "per_step" only: eps, the allowed probability of violating one pedestrian half-space at one
    step; z = Phi^-1(1 - eps)."""
    risk_allocation: str = "joint"
    """"joint": one risk budget per plan over all pedestrians, modes and steps (Boole's inequality, see
    `allocate_risk`); "per_step": the same eps = `risk` for every pedestrian and step (the behaviour before)."""
    risk_budget: float = 0.2
    """Delta: bound on the probability that the plan violates any pedestrian half-space (joint allocation)."""
    floor_share: float = 0.1
    """f = floor_share B / (J H): the least share of every pedestrian constraint in use (see `allocate_risk`)."""
    headroom: float = 10.0
    """kappa of `allocate_risk`: an inactive constraint keeps this many times the risk it uses at the linearization
    path."""
    mode_threshold: float = 0.05
    """Mixture modes lighter than this may be dropped (their weight is then charged to the budget once)."""
    drop_share: float = 0.5
    """At most this share of Delta may be spent on dropped modes (lightest first)."""
    deadlock_window: float = 4.0
    """Deadlock escape: a window [s] in which the remaining route must shrink by `deadlock_progress`."""
    deadlock_progress: float = 0.3
    """Progress [m] along the route that counts as moving (else the escape level goes up by one)."""
    escape_levels: int = 3
    """Highest escape level L; level l multiplies Delta by `escape_factor`^l (eps never above 0.5); from level 2
    the route is re-planned around standing pedestrians."""
    escape_factor: float = 2.0
    """Budget factor per escape level."""
    passive_safety: bool = True
    """Cap the half-spaces of walking pedestrians (predicted faster than `walking_speed` at that step) so that
    braking at max_accel from the current velocity satisfies them: the robot may always stop and let them pass
    instead of fleeing backward from them (passive safety: if contact happens, the robot is stopped or braking);
    standing pedestrians (the robot must not creep into them) and walls are unchanged."""
    walking_speed: float = 0.3
    """A pedestrian predicted faster than this [m/s] at a step is walking there."""
    interaction_iterations: int = 0
    """Interaction-aware MPC: after the first solve, this many times: the forecast means conditioned on the plan
    (`react`), re-linearized about the plan, solved again (0: off, the shipped `mpc`; `mpc_ia` uses 2)."""
    reaction_gain: float = 1.0
    """A of `react`: the pedestrians' avoidance acceleration at the clearance distance [m/s^2]."""
    reaction_range: float = 0.5
    """B of `react`: its decay length [m]."""
    reaction_max_speed: float = 0.5
    """Cap of the avoidance velocity a pedestrian adds to its forecast [m/s]."""
    w_tracking: float = 1.0
    """Weight of the squared distance to the reference path, per step [1/m^2]."""
    w_terminal: float = 10.0
    """Weight of the squared distance to the reference at the last step [1/m^2]."""
    w_effort: float = 0.1
    """Weight of the squared acceleration, per step [s^4/m^2]."""
    w_smoothness: float = 1.0
    """Weight of the squared change of acceleration between steps (and from the previous plan's) [s^4/m^2]."""
    slack_penalty: float = 1e3
    """L1 penalty on the collision slack [1/m]."""
    safety_margin: float = 0.1
    """Extra clearance added to every collision half-space [m]."""
    min_lateral: float = 0.3
    """Minimum lateral offset used in pedestrian normals to break head-on symmetry [m] (0 disables)."""
    keep_right: bool = True
    """Pass a pedestrian exactly on the robot's line on the robot's right (False: on its left)."""
    polygon_faces: int = 12
    """M: faces of the inner polygons approximating the speed and acceleration discs."""
    solvers: tuple[str, ...] = ("PIQP", "CLARABEL")
    """cvxpy solver names, tried in order each tick."""
    direct: bool = True
    """PIQP is called directly with the same QP (_DirectPIQP: no cvxpy in the tick, ~2x faster); False: through
    cvxpy (the other solvers always are)."""
    stale_after: float = 1.0
    """A previous plan older than this [s] is not used for linearization (the reference path is)."""
    route: bool = True
    """Reference along the global route through the walls' free space (socnav.route); False: the local `detour`
    around the first blocking segments (the behaviour before the route existed)."""

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"MPCConfig.horizon must be >= 1, got {self.horizon}")
        if not self.dt > 0.0:
            raise ValueError(f"MPCConfig.dt must be > 0, got {self.dt}")
        if self.max_pedestrians < 0 or self.max_walls < 0:
            raise ValueError("MPCConfig.max_pedestrians and max_walls must be >= 0")
        if not 0.0 < self.risk <= 0.5:
            raise ValueError(f"MPCConfig.risk must be in (0, 0.5], got {self.risk}")
        if self.risk_allocation not in ("joint", "per_step"):
            raise ValueError(f"MPCConfig.risk_allocation must be 'joint' or 'per_step', got {self.risk_allocation!r}")
        if not 0.0 < self.risk_budget < 1.0:
            raise ValueError(f"MPCConfig.risk_budget must be in (0, 1), got {self.risk_budget}")
        for name in ("floor_share", "mode_threshold", "drop_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"MPCConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.interaction_iterations < 0 or self.reaction_gain < 0.0 or not self.reaction_range > 0.0:
            raise ValueError("MPCConfig.interaction_iterations and reaction_gain must be >= 0, reaction_range > 0")
        if self.escape_levels < 0 or not self.escape_factor >= 1.0 or not self.deadlock_window > 0.0:
            raise ValueError("MPCConfig.escape_levels must be >= 0, escape_factor >= 1 and deadlock_window > 0")
        for name in ("w_tracking", "w_terminal", "w_effort", "w_smoothness", "safety_margin", "min_lateral",
                     "stale_after"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"MPCConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not self.slack_penalty > 0.0:
            raise ValueError(f"MPCConfig.slack_penalty must be > 0, got {self.slack_penalty}")
        if self.polygon_faces < 3:
            raise ValueError(f"MPCConfig.polygon_faces must be >= 3, got {self.polygon_faces}")
        if not self.solvers:
            raise ValueError("MPCConfig.solvers must name at least one solver")

    @property
    def z(self) -> float:
        """z_(1-eps): the standard normal quantile of the chance constraints."""
        from scipy.stats import norm  # imported here: scipy.stats costs ~0.3 s at import time

        return float(norm.ppf(1.0 - self.risk))


# ----------------------------------------------------------------------------------------------------------------
# Constraint data in numpy (pure functions)
# ----------------------------------------------------------------------------------------------------------------


def double_integrator(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization of p'' = u for state (px, py, vx, vy): A (4, 4), B (4, 2)."""
    a = np.eye(4)
    a[0, 2] = a[1, 3] = dt
    b = np.zeros((4, 2))
    b[0, 0] = b[1, 1] = 0.5 * dt * dt
    b[2, 0] = b[3, 1] = dt
    return a, b


def polygon_normals(faces: int) -> np.ndarray:
    """Unit outward normals (M, 2) of a regular M-gon; c^T v <= R cos(pi/M) is the M-gon inscribed in radius R."""
    angle = 2.0 * np.pi * np.arange(faces) / faces
    return np.stack([np.cos(angle), np.sin(angle)], axis=1)


def reference_path(position: np.ndarray, waypoints: np.ndarray, speed: float, dt: float, horizon: int) -> np.ndarray:
    """The polyline from `position` (2,) through waypoints (M, 2) [m] (the last one is the goal) at `speed` [m/s],
    stopping at the goal: (H, 2) [m] for times dt, 2 dt, ..., H dt."""
    nodes = np.vstack([position[None], waypoints])  # (M+1, 2)
    legs = np.linalg.norm(np.diff(nodes, axis=0), axis=1)  # (M,)
    arc = np.concatenate([[0.0], np.cumsum(legs)])  # (M+1,)
    s = np.minimum(speed * dt * np.arange(1, horizon + 1), arc[-1])  # (H,)
    return np.stack([np.interp(s, arc, nodes[:, 0]), np.interp(s, arc, nodes[:, 1])], axis=1)


def resample_forecast(position: np.ndarray, mean: np.ndarray, cov: np.ndarray, forecast_dt: float, dt: float,
                      horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Forecast (steps forecast_dt, 2 forecast_dt, ...) resampled at dt, 2 dt, ..., H dt.

    position (K, 2) [m] now; mean (K, F, 2) [m]; cov (K, F, 2, 2) [m^2] -> mean (K, H, 2), cov (K, H, 2, 2).
    Linear interpolation between the nodes (now: the position with zero covariance). Past the last node the mean
    continues at the last predicted velocity and the covariance is the last one scaled by time / (F forecast_dt).
    """
    k, f = mean.shape[0], mean.shape[1]
    nodes = np.concatenate([position[:, None], mean], axis=1)  # (K, F+1, 2)
    cnodes = np.concatenate([np.zeros((k, 1, 2, 2)), cov], axis=1)  # (K, F+1, 2, 2)
    s = dt * np.arange(1, horizon + 1) / forecast_dt  # (H,) in forecast steps
    i0 = np.clip(np.floor(s + 1e-9).astype(np.int64), 0, f - 1)  # (H,)
    w = s - i0  # (H,), > 1 past the last node
    m = nodes[:, i0] + w[None, :, None] * (nodes[:, i0 + 1] - nodes[:, i0])  # (K, H, 2)
    wc = np.minimum(w, 1.0)[None, :, None, None]
    c = cnodes[:, i0] + wc * (cnodes[:, i0 + 1] - cnodes[:, i0])  # (K, H, 2, 2)
    c = c * np.maximum(s / f, 1.0)[None, :, None, None]
    return m, c


def pedestrian_halfspaces(path: np.ndarray, mean: np.ndarray, cov: np.ndarray, clearance: np.ndarray,
                          z: float | np.ndarray, direction: np.ndarray, min_lateral: float, default_side: float
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Linearized chance constraints n_kt^T p_t >= b_kt.

    path (H, 2) [m]: linearization points p_bar_t; mean (K, H, 2) [m], cov (K, H, 2, 2) [m^2]: predictions;
    clearance (K,) [m]: r_robot + r_ped + margin; z: quantile, a number or (K, H); direction (2,): unit goal
    direction (lateral = its left normal); default_side: +1 (pass on the robot's left) or -1 (right) for a
    pedestrian exactly on the line.
    -> normals (K, H, 2), offsets (K, H) [m], b = n^T mu + clearance + z sqrt(n^T Sigma n).
    """
    n = pedestrian_normals(path, mean, direction, min_lateral, default_side)
    spread = np.einsum("khi,khij,khj->kh", n, cov, n)  # (K, H): n^T Sigma n
    b = np.einsum("khi,khi->kh", n, mean) + clearance[:, None] + z * np.sqrt(np.maximum(spread, 0.0))
    return n, b


def pedestrian_normals(path: np.ndarray, mean: np.ndarray, direction: np.ndarray, min_lateral: float,
                       default_side: float) -> np.ndarray:
    """Unit normals (K, H, 2) of pedestrian_halfspaces: from mean (K, H, 2) toward path (H, 2), the lateral part
    raised to min_lateral on the passing side (see the module docstring)."""
    lateral_dir = np.array([-direction[1], direction[0]])
    d = path[None] - mean  # (K, H, 2): pedestrian -> linearization point
    lon = d @ direction  # (K, H)
    lat = d @ lateral_dir  # (K, H)
    if min_lateral > 0.0:
        # the side the linearization path passes each pedestrian on, at its closest approach
        closest = np.argmin(lon * lon + lat * lat, axis=1)  # (K,)
        side = np.sign(lat[np.arange(lat.shape[0]), closest])  # (K,)
        side = np.where(side == 0.0, default_side, side)
        lat = np.where(np.abs(lat) < min_lateral, side[:, None] * min_lateral, lat)
    n = lon[..., None] * direction + lat[..., None] * lateral_dir  # (K, H, 2)
    length = np.linalg.norm(n, axis=-1, keepdims=True)  # (K, H, 1)
    fallback = default_side * lateral_dir
    return np.where(length > _TINY, n / np.maximum(length, _TINY), fallback)


def react(mean: np.ndarray, robot_path: np.ndarray, clearance: np.ndarray, dt: float, gain: float, length: float,
          max_speed: float) -> np.ndarray:
    """Forecast means conditioned on the robot's plan: each pedestrian yields to the planned robot positions.

    mean (J, H, 2) [m] at steps dt, 2 dt, ..., H dt; robot_path (H, 2) [m] at the same times; clearance (J,) [m].
    An avoidance velocity w (zero at the present) integrates the acceleration a_t = A exp(-(d_t - D) / B) n_t
    (capped at A), with d_t the distance from the robot's planned position to the displaced mean, n_t the unit
    vector from the robot to it, D the clearance; |w| <= max_speed; the displaced mean is mu_t + sum_{s<=t} dt w_s
    (explicit Euler). A pedestrian far from the plan (d >> D + B) keeps its forecast; one on the robot's way
    steps aside, away from the plan. -> (J, H, 2).
    """
    out = mean.copy()
    shift = np.zeros((mean.shape[0], 2))
    w = np.zeros((mean.shape[0], 2))
    for t in range(mean.shape[1]):
        d_vec = mean[:, t] + shift - robot_path[t]  # (J, 2)
        d = np.linalg.norm(d_vec, axis=1)
        n = d_vec / np.maximum(d, _TINY)[:, None]
        a = gain * np.minimum(np.exp(-(d - clearance) / length), 1.0)
        w = w + dt * a[:, None] * n
        speed = np.linalg.norm(w, axis=1)
        w = w * np.minimum(1.0, max_speed / np.maximum(speed, _TINY))[:, None]
        shift = shift + dt * w
        out[:, t] = mean[:, t] + shift
    return out


def braking_positions(position: np.ndarray, velocity: np.ndarray, a_max: float, dt: float, horizon: int
                      ) -> np.ndarray:
    """Positions (H, 2) [m] at dt, ..., H dt of braking at a_max along the current velocity until stopped."""
    speed = float(np.hypot(*velocity))
    direction = velocity / speed if speed > _TINY else np.zeros(2)
    t = np.minimum(dt * np.arange(1, horizon + 1), speed / max(a_max, _TINY))
    return position + (speed * t - 0.5 * a_max * t * t)[:, None] * direction


def drop_light_modes(weights: np.ndarray, threshold: float, allowance: float) -> np.ndarray:
    """Which (pedestrian, mode) pairs to keep, weights (N, M) -> keep (N, M) bool.

    Modes lighter than `threshold` are dropped lightest first (ties by index) while the total dropped weight stays
    within `allowance`; zero-weight modes are always dropped. The most probable mode of every pedestrian is kept.
    """
    keep = weights > 0.0
    keep[np.arange(weights.shape[0]), np.argmax(weights, axis=1)] = True
    flat = np.where(keep & (weights < threshold), weights, np.inf).ravel()
    order = np.argsort(flat, kind="stable")
    spent = 0.0
    for i in order:
        if not np.isfinite(flat[i]) or spent + flat[i] > allowance:
            break
        spent += flat[i]
        keep.flat[i] = False
    keep[np.arange(weights.shape[0]), np.argmax(weights, axis=1)] = True
    return keep


def allocate_risk(budget: float, weight: np.ndarray, used: np.ndarray, dropped: float, floor_share: float,
                  headroom: float) -> np.ndarray:
    """Risk allocation of a joint chance constraint over pedestrian-mode slots and steps (Boole's inequality).

    budget: Delta, the bound on P(any pedestrian half-space of the plan is violated); weight (J,): the mode weight
    w_j of each slot (1 for a Gaussian); used (J, H): rho_jt, the probability that constraint (j, t) is violated at
    the linearization point (Phi(-(n^T (p_bar - mu) - r) / sigma)); dropped: the total weight of the modes left out
    (a pedestrian follows a left-out mode with that probability, once per trajectory, so it is charged once). With
    the event 'pedestrian k in mode m' a latent variable,

        P(any violation) <= dropped + sum_{j,t} w_j P(violation of (j, t) | mode j) = dropped + sum_{j,t} a_jt.

    The shares a_jt of B = Delta - dropped, with f = floor_share B / (J H) and v_jt = min(headroom w_j rho_jt,
    w_j / 2): a_jt = max(f, min(v_jt, lambda)), lambda solving sum a = B (water-filling: the constraints active at
    the linearization path, v >= lambda, share the budget equally; the inactive keep `headroom` times their use, so
    their tightened half-space stays clear of the path). If even lambda = max v leaves budget over, every
    constraint gets max(f, v) plus an equal part of the rest. The conditional risk of a slot's constraint is
    eps_jt = a_jt / w_j (a light mode gets a looser constraint), capped at 0.5 (z >= 0: the mean stays r away); a
    capped share is not redistributed, so sum w eps + dropped = Delta exactly when no cap binds.
    -> eps (J, H).
    """
    j, h = used.shape
    if j == 0:
        return np.zeros((0, h))
    spend = max(budget - dropped, 0.0)
    n = j * h
    floor = floor_share * spend / n
    w = np.maximum(weight, _TINY)[:, None]
    v = np.minimum(headroom * w * np.clip(used, 0.0, 1.0), 0.5 * w).ravel()  # (N,)
    base = np.maximum(v, floor)
    if base.sum() <= spend:
        share = base + (spend - base.sum()) / n
    else:
        order = np.sort(v)
        # lambda between order[k-1] and order[k]: the k smallest keep max(f, v), the other n - k get lambda
        prefix = np.concatenate([[0.0], np.cumsum(np.maximum(order, floor))])  # (N+1,)
        k = np.arange(n)
        lam = (spend - prefix[k]) / (n - k)  # (N,)
        lo = np.concatenate([[-np.inf], order[:-1]])
        valid = (lam >= lo - 1e-15) & (lam <= order + 1e-15)
        lam_star = float(lam[np.argmax(valid)]) if valid.any() else spend / n
        share = np.maximum(floor, np.minimum(v, max(lam_star, floor)))
    return np.minimum(share.reshape(j, h) / w, 0.5)


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def segments_cross(p: np.ndarray, q: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Whether the moves p -> q (P, 2) properly cross the segments (S, 2, 2): (S, P) bool."""
    a, b = segments[:, None, 0], segments[:, None, 1]  # (S, 1, 2)
    d1 = _cross(b - a, p[None] - a)  # (S, P): sides of p and q relative to the segment's line
    d2 = _cross(b - a, q[None] - a)
    d3 = _cross(q - p, a - p[None])  # (S, P): sides of a and b relative to the move
    d4 = _cross(q - p, b - p[None])
    return (d1 * d2 < 0.0) & (d3 * d4 < 0.0)


def passable_ends(segments: np.ndarray, position: np.ndarray, walls: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Whether the robot at `position` (2,) can go around each end of segments (W, 2, 2) [m]: (W, 2) bool.

    An end joined to other wall segments (from all `walls` (S, 2, 2)) can be rounded only if every joined segment
    leaves it toward the far side of the segment's line (a convex corner seen from the robot); a wall continuing
    along the line or turning toward the robot (the inside of an L) closes the way.
    """
    a, b = segments[:, 0], segments[:, 1]  # (W, 2)
    ab = b - a
    line_n = np.stack([-ab[:, 1], ab[:, 0]], axis=1)  # (W, 2)
    toward = np.sign(np.sum((position - a) * line_n, axis=1))  # (W,)
    line_n = line_n * np.where(toward == 0.0, 1.0, toward)[:, None]  # pointing to the robot's side
    ends = segments  # (W, 2, 2): [w, e] is end e
    joined = np.linalg.norm(ends[:, :, None, None] - walls[None, None], axis=-1) < tol  # (W, 2, S, 2)
    same = np.all(np.abs(walls[None] - segments[:, None]) < tol, axis=(2, 3)) | np.all(
        np.abs(walls[None, :, ::-1] - segments[:, None]) < tol, axis=(2, 3))  # (W, S): the segment itself
    joined &= ~same[:, None, :, None]
    other = walls[:, ::-1]  # (S, 2, 2): [s, e'] is the end opposite to end e'
    rel = other[None, None] - ends[:, :, None, None, :]  # (W, 2, S, 2, 2)
    side = np.einsum("weskc,wc->wesk", rel, line_n)  # (W, 2, S, 2): > 0 on the robot's side
    return ~np.any(joined & (side > -tol), axis=(2, 3))


def _round_first_blocking(position: np.ndarray, goal: np.ndarray, walls: np.ndarray, clearance: float,
                          lateral_dir: np.ndarray, previous_side: float, default_side: float, hysteresis: float
                          ) -> tuple[np.ndarray, float]:
    """Waypoints (0, 1 or 2 of them, (M, 2) [m]) around the first segment crossing position -> goal; the side."""
    rows = np.flatnonzero(segments_cross(position[None], goal[None], walls)[:, 0])  # blocking segments
    if rows.size == 0:
        return np.zeros((0, 2)), 0.0
    way = goal - position
    ab = walls[rows, 1] - walls[rows, 0]  # (B, 2)
    denom = _cross(way[None], ab)
    t_hit = _cross(walls[rows, 0] - position, ab) / np.where(np.abs(denom) < _TINY, _TINY, denom)  # (B,)
    seg = walls[rows[int(np.argmin(t_hit))]]  # (2, 2): the first one along the way
    lat = (seg - position) @ lateral_dir  # (2,): lateral position of both ends
    ok = passable_ends(seg[None], position, walls)[0]  # (2,)
    end_of = {s: int(np.argmax(s * lat)) for s in (1.0, -1.0)}
    need = {s: float(s * lat[end_of[s]]) if ok[end_of[s]] else math.inf for s in (1.0, -1.0)}
    if math.isinf(need[1.0]) and math.isinf(need[-1.0]):
        return np.zeros((0, 2)), 0.0  # no way around this segment within reach of a local planner
    side = default_side if abs(need[1.0] - need[-1.0]) < 1e-9 else min(need, key=need.__getitem__)
    if previous_side in need and need[previous_side] <= need[-previous_side] + hysteresis:
        side = previous_side
    e, f = seg[end_of[side]], seg[1 - end_of[side]]
    u = (e - f) / max(float(np.linalg.norm(e - f)), _TINY)
    m = np.array([-u[1], u[0]])
    if np.dot(position - e, m) < 0.0:
        m = -m
    near, far = e + clearance * (u + m), e + clearance * (u - m)
    if np.dot(position - near, u) >= 0.0:  # already beside the end: only go around it
        return far[None], side
    return np.stack([near, far]), side


def detour(position: np.ndarray, goal: np.ndarray, walls: np.ndarray, clearance: float, lateral_dir: np.ndarray,
           previous_side: float, default_side: float, hysteresis: float = 0.5, depth: int = 3
           ) -> tuple[np.ndarray, float]:
    """Waypoints around the wall segments that block the straight way to the goal (a local substitute for a route).

    position, goal (2,) [m]; walls (S, 2, 2) [m]; clearance [m]: distance kept from a wall end; lateral_dir (2,):
    the left normal of the goal direction. The first segment crossing the way is rounded at the end on one side,
    +1 (left) or -1 (right): of its ends that can be rounded (passable_ends), the one needing the smaller lateral
    excursion; the previous tick's side is kept unless the other is shorter by more than `hysteresis` [m]; ties go
    to `default_side`. With E that end, u the unit vector from the other end to E and m the segment's normal toward
    the robot, the waypoints are E + clearance (u + m) (skipped once the robot is past it) and E + clearance (u - m).
    From the last waypoint the same is repeated up to `depth` segments (e.g. around the next face of a building).
    -> waypoints (M, 2) [m] ending with the goal; the side chosen for the first segment (0: no detour).
    """
    if walls.shape[0] == 0:
        return goal[None], 0.0
    parts, start, side0 = [], position, 0.0
    for level in range(depth):
        lat_dir = lateral_dir
        if level:
            way = goal - start
            way = way / max(float(np.hypot(*way)), _TINY)
            lat_dir = np.array([-way[1], way[0]])
        wps, side = _round_first_blocking(start, goal, walls, clearance, lat_dir,
                                          previous_side if level == 0 else 0.0, default_side, hysteresis)
        if level == 0:
            side0 = side
        if wps.shape[0] == 0:
            break
        parts.append(wps)
        start = wps[-1]
    return np.vstack([*parts, goal[None]]), side0


def wall_halfspaces(position: np.ndarray, path: np.ndarray, segments: np.ndarray, clearance: float,
                    passable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wall half-spaces n_wt^T p_t >= b_wt for segments (W, 2, 2) [m] along the linearization path (H, 2) [m].

    position (2,) [m]: the robot now; clearance [m] = r_robot + wall half-thickness + margin; passable (W, 2):
    passable_ends. The offset is the support of the segment, b = max(n^T a, n^T b) + clearance, so the whole
    segment stays at least `clearance` away for any unit normal n. Normals:
    - from the closest point q of the segment to p_bar_t: n = (p_bar_t - q) / |p_bar_t - q|;
    - the line normal toward the robot's side where the path has crossed the segment (odd count), or where (the
      robot facing the segment) it reaches the far side of the line around an end that cannot be rounded.
    -> normals (W, H, 2), offsets (W, H) [m].
    """
    q, u = closest_points(path, segments)  # (W, H, 2), (W, H)
    d = path[None] - q  # (W, H, 2)
    length = np.linalg.norm(d, axis=-1, keepdims=True)  # (W, H, 1)
    a, b = segments[:, 0], segments[:, 1]  # (W, 2)
    ab = b - a
    line_n = np.stack([-ab[:, 1], ab[:, 0]], axis=1) / np.maximum(np.linalg.norm(ab, axis=1, keepdims=True), _TINY)
    side = np.sign(np.sum((position - a) * line_n, axis=1))  # (W,): the robot's side of each line
    line_n = line_n * np.where(side == 0.0, 1.0, side)[:, None]  # (W, 2), pointing to the robot's side
    starts = np.vstack([position[None], path[:-1]])  # (H, 2)
    crossed = np.cumsum(segments_cross(starts, path, segments), axis=1) % 2 == 1  # (W, H)
    _, u0 = closest_points(position[None], segments)  # (W, 1)
    facing = (u0 > 0.0) & (u0 < 1.0)  # (W, 1): the robot is in front of the segment's interior
    far = np.einsum("whi,wi->wh", path[None] - a[:, None], line_n) < 0.0  # (W, H): beyond the line
    closed = ((u <= 0.0) & ~passable[:, :1]) | ((u >= 1.0) & ~passable[:, 1:])  # (W, H): at an end not to round
    use_line = (crossed | (facing & far & closed))[..., None] | (length < _TINY)  # (W, H, 1)
    n = np.where(use_line, line_n[:, None], d / np.maximum(length, _TINY))  # (W, H, 2)
    support = np.maximum(np.einsum("whi,wi->wh", n, a), np.einsum("whi,wi->wh", n, b))  # (W, H)
    return n, support + clearance


def nearest_rows(distance: np.ndarray, count: int) -> np.ndarray:
    """Indices of the `count` smallest entries of distance (M,), nearest first, ties by index."""
    return np.argsort(distance, kind="stable")[:count]


def _velocity_at(x: np.ndarray, dt: float, t: float) -> np.ndarray:
    """Planned velocity (2,) at time t [s] of a plan x (H+1, 4) with steps dt (exact: u is piecewise constant)."""
    grid = dt * np.arange(x.shape[0])
    return np.array([np.interp(t, grid, x[:, 2]), np.interp(t, grid, x[:, 3])])


def check_finite(observation: Observation) -> None:
    """ValueError naming the first field of `observation` with NaN or inf (active pedestrians only)."""
    act = np.asarray(observation.pedestrians.active, dtype=bool)
    fields: list[tuple[str, Any]] = [
        ("robot.position", observation.robot.position),
        ("robot.velocity", observation.robot.velocity),
        ("robot.radius", observation.robot.radius),
        ("goal", observation.goal),
        ("pedestrians.position", np.asarray(observation.pedestrians.position)[act]),
        ("pedestrians.velocity", np.asarray(observation.pedestrians.velocity)[act]),
        ("pedestrians.radius", np.asarray(observation.pedestrians.radius)[act]),
        ("walls", observation.walls),
        ("time", observation.time),
        ("dt", observation.dt),
    ]
    fc = observation.forecast
    if fc is not None:
        fields += [("forecast.mean", np.asarray(fc.mean)[act]), ("forecast.cov", np.asarray(fc.cov)[act]),
                   ("forecast.dt", fc.dt)]
    for name, value in fields:
        arr = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(arr)):
            where = ""
            if name.startswith(("pedestrians.", "forecast.")) and arr.ndim >= 1:
                bad = ~np.isfinite(arr.reshape(arr.shape[0], -1)).all(axis=1)
                where = f" (pedestrians {np.flatnonzero(act)[bad].tolist()})"
            raise ValueError(f"mpc: observation.{name} contains NaN or inf{where}; refusing to pass it to the solver")


def _check_forecast(forecast: GaussianForecast | GaussianMixtureForecast, n: int) -> None:
    if isinstance(forecast, GaussianMixtureForecast):  # its own constructor checked the shapes and weights
        if forecast.n_agents != n or forecast.horizon < 1 or not forecast.dt > 0.0:
            raise ValueError(f"mpc: observation.forecast (a mixture) must have {n} agents, >= 1 step and dt > 0, "
                             f"got mean {forecast.mean.shape}, dt {forecast.dt}")
        return
    mean, cov = np.asarray(forecast.mean), np.asarray(forecast.cov)
    if mean.ndim != 3 or mean.shape[0] != n or mean.shape[2] != 2 or mean.shape[1] < 1:
        raise ValueError(f"mpc: observation.forecast.mean must have shape ({n}, F >= 1, 2), got {mean.shape}")
    if cov.shape != (*mean.shape, 2):
        raise ValueError(f"mpc: observation.forecast.cov must have shape {(*mean.shape, 2)}, got {cov.shape}")
    if not forecast.dt > 0.0:
        raise ValueError(f"mpc: observation.forecast.dt must be > 0, got {forecast.dt}")


# ----------------------------------------------------------------------------------------------------------------
# The planner
# ----------------------------------------------------------------------------------------------------------------


class _Program:
    """The cvxpy problem: variables, parameters and one Problem object per solver (each keeps its own compiled
    cache, so a fallback solve does not recompile the primary)."""

    def __init__(self, config: MPCConfig) -> None:
        import cvxpy as cp

        missing = [name for name in config.solvers if name.upper() not in cp.installed_solvers()]
        if missing:
            raise ValueError(f"MPCConfig.solvers: {missing} not installed (cvxpy has {cp.installed_solvers()})")
        h, j = config.horizon, config.max_pedestrians + config.max_walls
        a, b = double_integrator(config.dt)
        c = polygon_normals(config.polygon_faces)
        shrink = math.cos(math.pi / config.polygon_faces)

        self.x = cp.Variable((h + 1, 4), name="x")  # rows: t = 0..H; columns px, py, vx, vy
        self.u = cp.Variable((h, 2), name="u")
        self.s = cp.Variable((j, h), nonneg=True, name="slack")
        self.x0 = cp.Parameter(4, name="x0")
        self.ref = cp.Parameter((h, 2), name="ref")
        self.u_prev = cp.Parameter(2, name="u_prev")
        self.normal = cp.Parameter((2 * j, h), name="normal")  # rows 0..J-1: x components, J..2J-1: y
        self.offset = cp.Parameter((j, h), name="offset")
        self.v_max = cp.Parameter(nonneg=True, name="v_max")
        self.a_max = cp.Parameter(nonneg=True, name="a_max")

        px = cp.reshape(self.x[1:, 0], (1, h), order="C")
        py = cp.reshape(self.x[1:, 1], (1, h), order="C")
        constraints = [
            self.x[1:] == self.x[:-1] @ a.T + self.u @ b.T,  # (1) dynamics, whole horizon
            self.x[0] == self.x0,
            self.x[1:, 2:] @ c.T <= shrink * self.v_max,  # (2) (H, M)
            self.u @ c.T <= shrink * self.a_max,  # (3) (H, M)
            cp.multiply(self.normal[:j], px) + cp.multiply(self.normal[j:], py) + self.s >= self.offset,  # (4) (J, H)
        ]
        # one sum of squares of stacked, square-root-weighted residuals (fewer atoms: cheaper to evaluate per solve)
        residuals = [math.sqrt(config.w_tracking) * (self.x[1:, :2] - self.ref),  # (H, 2)
                     math.sqrt(config.w_terminal) * cp.reshape(self.x[h, :2] - self.ref[h - 1], (1, 2), order="C"),
                     math.sqrt(config.w_effort) * self.u,  # (H, 2)
                     math.sqrt(config.w_smoothness) * cp.reshape(self.u[0] - self.u_prev, (1, 2), order="C")]
        if h > 1:
            residuals.append(math.sqrt(config.w_smoothness) * (self.u[1:] - self.u[:-1]))  # (H-1, 2)
        cost = cp.sum_squares(cp.vstack(residuals)) + config.slack_penalty * cp.sum(self.s)
        objective = cp.Minimize(cost)
        self.problems = {name.upper(): cp.Problem(objective, constraints) for name in config.solvers}
        self.compiled: set[str] = set()

    def is_dpp(self) -> bool:
        return all(p.is_dpp() for p in self.problems.values())


class _DirectPIQP:
    """The same quadratic program as _Program, handed to PIQP's sparse solver directly (no cvxpy in the tick).

    Variables z = (x_0..x_H (4 each), u_0..u_{H-1} (2 each), s (J H, row-major)); PIQP minimizes 1/2 z^T P z + c^T z
    s.t. A z = b, G z <= h_u, z >= x_l, with P twice the Hessian of the module docstring's cost (its constant term
    dropped), A the dynamics and the initial state, G the speed and acceleration polygons and the collision
    half-spaces (-n^T p_t - s_jt <= -b_jt), x_l = 0 on the slack. The structure is built once; each tick updates
    c (reference, u_prev), b (x_0), h_u (offsets, limits) and the values of G's normal entries (the sparsity
    never changes: normals are kept nonzero). The first solve of an episode sets the solver up afresh.
    """

    def __init__(self, config: MPCConfig) -> None:
        import scipy.sparse as sp

        h, j = config.horizon, config.max_pedestrians + config.max_walls
        self.h, self.j = h, j
        self.nx, self.nu, self.ns = 4 * (h + 1), 2 * h, j * h
        n = self.nx + self.nu + self.ns
        self.n = n
        xi = lambda t, i: 4 * t + i  # noqa: E731
        ui = lambda t, i: self.nx + 2 * t + i  # noqa: E731
        # cost Hessian (of z^T Q z): P = 2 Q
        q = np.zeros(n)
        rows, cols, vals = [], [], []
        for t in range(1, h + 1):
            for i in range(2):
                q[xi(t, i)] += config.w_tracking + (config.w_terminal if t == h else 0.0)
        for t in range(h):
            for i in range(2):
                q[ui(t, i)] += config.w_effort + config.w_smoothness * (1.0 if t == 0 else 0.0)
        for t in range(1, h):
            for i in range(2):
                q[ui(t, i)] += config.w_smoothness
                q[ui(t - 1, i)] += config.w_smoothness
                rows += [ui(t, i), ui(t - 1, i)]
                cols += [ui(t - 1, i), ui(t, i)]
                vals += [-config.w_smoothness, -config.w_smoothness]
        diag = np.flatnonzero(q)
        self.P = sp.csc_matrix((2.0 * np.concatenate([q[diag], vals]),
                                (np.concatenate([diag, rows]), np.concatenate([diag, cols]))), shape=(n, n))
        # equalities: x_{t+1} - A x_t - B u_t = 0, x_0 = x0
        a, b = double_integrator(config.dt)
        er, ec, ev = [], [], []
        for t in range(h):
            for r in range(4):
                row = 4 * t + r
                er.append(row)
                ec.append(xi(t + 1, r))
                ev.append(1.0)
                for c in range(4):
                    if a[r, c] != 0.0:
                        er.append(row)
                        ec.append(xi(t, c))
                        ev.append(-a[r, c])
                for c in range(2):
                    if b[r, c] != 0.0:
                        er.append(row)
                        ec.append(ui(t, c))
                        ev.append(-b[r, c])
        for r in range(4):
            er.append(4 * h + r)
            ec.append(xi(0, r))
            ev.append(1.0)
        self.A = sp.csc_matrix((ev, (er, ec)), shape=(4 * h + 4, n))
        # inequalities: speed polygon (H M), acceleration polygon (H M), half-spaces (J H)
        m = polygon_normals(config.polygon_faces)
        nm = m.shape[0]
        self.shrink = math.cos(math.pi / config.polygon_faces)
        gr, gc, gv = [], [], []
        for t in range(h):
            for f in range(nm):
                for i in range(2):
                    gr.append(t * nm + f)
                    gc.append(xi(t + 1, 2 + i))
                    gv.append(m[f, i])
                    gr.append(h * nm + t * nm + f)
                    gc.append(ui(t, i))
                    gv.append(m[f, i])
        self.n_poly = 2 * h * nm
        base = len(gv)
        for jj in range(j):
            for t in range(h):
                row = self.n_poly + jj * h + t
                gr += [row, row, row]
                gc += [xi(t + 1, 0), xi(t + 1, 1), self.nx + self.nu + jj * h + t]
                gv += [1.0, 1.0, -1.0]
        marker = np.arange(1, len(gv) + 1, dtype=float)
        g = sp.csc_matrix((marker, (gr, gc)), shape=(self.n_poly + j * h, n))
        order = g.data.astype(np.int64) - 1  # CSC position -> COO entry
        self._values = np.asarray(gv)[order]
        where = np.empty_like(order)
        where[order] = np.arange(order.size)
        k = np.arange(j * h)
        self._pos_nx = where[base + 3 * k]  # CSC positions of the n_x, n_y entries of half-space row k = jj H + t
        self._pos_ny = where[base + 3 * k + 1]
        self.G = g
        self.x_l = np.full(n, -np.inf)
        self.x_l[self.nx + self.nu:] = 0.0
        self.solver: Any = None
        self.result: Any = None

    def data(self, x0: np.ndarray, ref: np.ndarray, u_prev: np.ndarray, normals: np.ndarray, offsets: np.ndarray,
             v_max: float, a_max: float, config: MPCConfig) -> tuple[np.ndarray, np.ndarray, Any, np.ndarray]:
        """c, b, G, h_u for this tick; normals (J, H, 2), offsets (J, H)."""
        h = self.h
        c = np.zeros(self.n)
        p_idx = 4 * np.arange(1, h + 1)
        w = np.full(h, config.w_tracking)
        w[-1] += config.w_terminal
        c[p_idx] = -2.0 * w * ref[:, 0]
        c[p_idx + 1] = -2.0 * w * ref[:, 1]
        c[self.nx: self.nx + 2] = -2.0 * config.w_smoothness * u_prev
        c[self.nx + self.nu:] = config.slack_penalty
        b = np.zeros(4 * h + 4)
        b[4 * h:] = x0
        values = self._values.copy()
        values[self._pos_nx] = -normals[..., 0].ravel()
        values[self._pos_ny] = -normals[..., 1].ravel()
        g = self.G.copy()
        g.data = values
        nm = (self.n_poly // 2) // h
        h_u = np.concatenate([np.full(h * nm, self.shrink * v_max), np.full(h * nm, self.shrink * a_max),
                              -offsets.ravel()])
        return c, b, g, h_u

    def solve(self, c: np.ndarray, b: np.ndarray, g: Any, h_u: np.ndarray, fresh: bool
              ) -> tuple[str, np.ndarray | None, int, float]:
        """Status ('optimal' or PIQP's status name), z or None, iterations, solver time [s]."""
        import piqp

        if fresh or self.solver is None:
            self.solver = piqp.SparseSolver()
            self.solver.settings.compute_timings = True
            self.solver.settings.preconditioner_reuse_on_update = True
            self.solver.setup(self.P, c, self.A, b, g, None, h_u, self.x_l, None)
        else:
            self.solver.update(c=c, b=b, G=g, h_u=h_u)
        st = self.solver.solve()
        res = self.solver.result
        status = "optimal" if st == piqp.PIQP_SOLVED else str(st).rsplit(".", 1)[-1].lower()
        z = np.array(res.x) if st == piqp.PIQP_SOLVED else None
        return status, z, int(res.info.iter), float(res.info.run_time)


class MPCPlanner:
    """The `mpc` planner (see the module docstring). Build once; `reset` per episode; `plan` per tick."""

    def __init__(self, config: MPCConfig | None = None) -> None:
        self.config = config or MPCConfig()
        self._program = _Program(self.config)
        self._direct = _DirectPIQP(self.config)
        self._solver_stats: tuple[Any, Any] = (None, None)
        self._qp: dict[str, np.ndarray] = {}  # the tick's data: x0, ref, u_prev, normals (J, H, 2), offsets (J, H)
        self._sol: tuple[np.ndarray, np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0), np.zeros(0))  # x, u, s
        self._primary = self.config.solvers[0].upper()
        self.last_error = ""
        """Message of the last failed solve (exception text or cvxpy status), for diagnostics."""
        self.reset_limits(max_speed=1.5, max_accel=1.0, preferred_speed=1.2, wall_half_thickness=0.05)
        self._clear()
        if not (self._primary == "PIQP" and self.config.direct):
            self._compile(self._primary)

    @property
    def problem(self) -> Any:
        """The primary solver's cvxpy Problem (for inspection, e.g. `problem.is_dpp()`)."""
        return self._program.problems[self._primary]

    @property
    def last_states(self) -> np.ndarray | None:
        """The last plan's states (H+1, 4) [m, m/s] (px, py, vx, vy at t = 0..H), or None before the first plan."""
        return None if self._prev_x is None else self._prev_x.copy()

    @property
    def last_controls(self) -> np.ndarray | None:
        """The last plan's accelerations (H, 2) [m/s^2], or None before the first plan."""
        return None if self._prev_u is None else self._prev_u.copy()

    def reset_limits(self, max_speed: float, max_accel: float, preferred_speed: float,
                     wall_half_thickness: float) -> None:
        """Robot limits [m/s, m/s^2, m/s] and the walls' half-thickness [m] (reset() takes them from a scenario)."""
        self.max_speed, self.max_accel = float(max_speed), float(max_accel)
        self.preferred_speed = float(min(preferred_speed, max_speed))
        self.wall_half_thickness = float(wall_half_thickness)
        self._program.v_max.value = self.max_speed
        self._program.a_max.value = self.max_accel

    def reset(self, scenario: Scenario, seed: int) -> None:
        r = scenario.robot
        self.reset_limits(r.max_speed, r.max_accel, r.preferred_speed, scenario.physics.wall_radius)
        self._clear()

    def _clear(self) -> None:
        self._prev_time: float | None = None
        self._prev_x: np.ndarray | None = None  # (H+1, 4)
        self._prev_u: np.ndarray | None = None  # (H, 2)
        self.fallback_count = 0
        self._warm: set[str] = set()  # solvers already set up in this episode
        self._wall_side = 0.0  # the side blocking walls were passed on last tick (+1 left, -1 right, 0 none)
        self._route: RouteFollower | None = None  # built at the first tick (the clearance needs the robot radius)
        self._level = 0  # deadlock escape level
        self._best = math.inf  # shortest remaining route seen in the current window [m]
        self._since = math.nan  # start of the current progress window [s]
        self._goal_key = b""
        self._around_people = False  # the route avoids standing pedestrians (escape level >= 2)

    def _escape(self, now: float, position: np.ndarray, goal: np.ndarray, waypoints: np.ndarray,
                obs: Observation) -> float:
        """Deadlock escape: update the level from the progress along the route and return the joint risk budget.

        The remaining route length (robot -> waypoints -> goal) must shrink by `deadlock_progress` within every
        `deadlock_window`; when it does not, the level goes up by one (at most `escape_levels`), when it does, down
        by one. Level l plans with Delta_l = min(risk_budget escape_factor^l, 0.99): the probabilistic tightening
        shrinks while the mean clearance (radii + margin), the wall constraints and the slack penalty stay. Entering
        level 2 re-plans the route with the pedestrians standing (< 0.3 m/s) within 4 m as disc obstacles (another
        way round a blocked passage, when there is one); back at level 0 the route is re-planned without them.
        """
        cfg = self.config
        key = goal.tobytes()
        remaining = float(np.sum(np.linalg.norm(np.diff(np.vstack([position[None], waypoints]), axis=0), axis=1)))
        if key != self._goal_key or not math.isfinite(self._since):
            self._goal_key, self._best, self._since, self._level = key, remaining, now, 0
        elif remaining < self._best - cfg.deadlock_progress:
            self._best, self._since = remaining, now
            self._level = max(self._level - 1, 0)
        elif now - self._since > cfg.deadlock_window:
            self._best, self._since = remaining, now
            self._level = min(self._level + 1, cfg.escape_levels)
        walls = np.asarray(obs.walls, dtype=float).reshape(-1, 2, 2)
        if self._route is not None and walls.shape[0]:
            if self._level >= 2 and not self._around_people:
                peds = obs.pedestrians
                act = np.asarray(peds.active, dtype=bool)
                p = np.asarray(peds.position, dtype=float)[act]
                slow = np.linalg.norm(np.asarray(peds.velocity, dtype=float)[act], axis=1) < 0.3
                near = np.linalg.norm(p - position, axis=1) < 4.0
                r = np.asarray(peds.radius, dtype=float)[act] + cfg.safety_margin
                discs = np.column_stack([p, r])[slow & near]
                self._around_people = bool(discs.shape[0]) and self._route.replan(position, goal, walls, discs)
            elif self._level == 0 and self._around_people:
                self._route.replan(position, goal, walls)
                self._around_people = False
        return min(cfg.risk_budget * cfg.escape_factor ** self._level, 0.99)

    def _wall_clearance(self, robot_radius: float) -> float:
        """Distance kept between the robot centre and a wall segment [m]."""
        return robot_radius + self.wall_half_thickness + self.config.safety_margin

    def _compile(self, name: str) -> None:
        """Compile (canonicalize) the problem for solver `name` once, with placeholder parameter values."""
        if name in self._program.compiled:
            return
        prog = self._program
        for param in (prog.x0, prog.ref, prog.u_prev, prog.normal, prog.offset):
            if param.value is None:
                param.value = np.ones(param.shape) if param is prog.normal else np.zeros(param.shape)
        prog.problems[name].get_problem_data(name)
        prog.compiled.add(name)

    # -- numpy constraint data ----------------------------------------------------------------------------------

    def _linearization(self, time_now: float, position: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Positions p_bar_t (H, 2), t = 1..H: the previous plan shifted by the elapsed time and re-anchored at the
        robot's position, or the reference path when there is no recent plan."""
        cfg = self.config
        h = cfg.horizon
        if self._prev_x is None or self._prev_time is None:
            return ref
        elapsed = time_now - self._prev_time
        if elapsed < 0.0 or elapsed > cfg.stale_after:
            return ref
        tau = elapsed / cfg.dt + np.arange(h + 1)  # (H+1,) in previous-plan steps
        grid = np.arange(h + 1)
        p_prev, v_end = self._prev_x[:, :2], self._prev_x[h, 2:]
        p = np.stack([np.interp(tau, grid, p_prev[:, i]) for i in range(2)], axis=1)  # (H+1, 2)
        beyond = np.maximum(tau - h, 0.0)  # (H+1,)
        p = p + beyond[:, None] * cfg.dt * v_end
        return p[1:] + (position - p[0])

    def _constraint_data(self, obs: Observation, path: np.ndarray, direction: np.ndarray, robot_r: float,
                         budget: float, robot_plan: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray, int, int, dict[str, float]]:
        """Normals (J, H, 2), offsets (J, H) [m] of all slots, the numbers of pedestrian(-mode) and wall slots used,
        and the risk statistics; `budget`: Delta of the joint allocation at the current escape level."""
        cfg = self.config
        h, k_max, w_max = cfg.horizon, cfg.max_pedestrians, cfg.max_walls
        position = np.asarray(obs.robot.position, dtype=float)
        normals = np.zeros((k_max + w_max, h, 2))
        normals[..., 0] = 1.0
        offsets = np.full((k_max + w_max, h), position[0] - DISABLED_OFFSET)

        peds = obs.pedestrians
        idx = np.flatnonzero(np.asarray(peds.active, dtype=bool))
        n_peds = 0
        risk = {"risk_budget": math.nan, "risk_spent": math.nan, "dropped_mass": 0.0, "constraints_matter": 0.0,
                "pedestrians_constrained": 0.0}
        if idx.size and k_max:
            pos = np.asarray(peds.position, dtype=float)[idx]
            if obs.forecast is None:
                mean = np.repeat(pos[:, None, None], h, axis=2)  # (Na, 1, H, 2): static at the current positions
                cov = np.zeros((idx.size, 1, h, 2, 2))
                weights = np.ones((idx.size, 1))
            else:
                fc = as_mixture(obs.forecast)
                m_all = np.asarray(fc.mean, dtype=float)[idx]  # (Na, M, F, 2)
                c_all = np.asarray(fc.cov, dtype=float)[idx]
                n_modes = m_all.shape[1]
                mean, cov = resample_forecast(np.repeat(pos, n_modes, axis=0), m_all.reshape(-1, *m_all.shape[2:]),
                                              c_all.reshape(-1, *c_all.shape[2:]), float(fc.dt), cfg.dt, h)
                mean = mean.reshape(idx.size, n_modes, h, 2)
                cov = cov.reshape(idx.size, n_modes, h, 2, 2)
                weights = np.asarray(fc.weights, dtype=float)[idx]  # (Na, M)
            joint = cfg.risk_allocation == "joint"
            allowance = cfg.drop_share * budget if joint else 0.0
            keep = drop_light_modes(weights, cfg.mode_threshold, allowance)  # (Na, M)
            ped_of, mode_of = np.nonzero(keep)  # candidate slots, pedestrian-major
            radius = np.asarray(peds.radius, dtype=float)[idx]
            gap = np.min(np.linalg.norm(mean[ped_of, mode_of] - path[None], axis=-1), axis=1)  # (C,)
            gap = np.minimum(gap, np.linalg.norm(pos[ped_of] - position, axis=1)) - radius[ped_of]
            pick = nearest_rows(gap, k_max)
            kp, km = ped_of[pick], mode_of[pick]
            w = weights[kp, km]  # (J,)
            constrained = np.unique(kp)
            slotted = np.zeros_like(weights)
            slotted[kp, km] = weights[kp, km]
            dropped = float(np.sum(1.0 - slotted[constrained].sum(axis=1)))  # left-out modes of constrained peds
            side = -1.0 if cfg.keep_right else 1.0
            mu, sig = mean[kp, km], cov[kp, km]  # (J, H, 2), (J, H, 2, 2)
            clearance = robot_r + radius[kp] + cfg.safety_margin  # (J,)
            if robot_plan is not None:  # the forecast conditioned on the robot's plan
                mu = react(mu, robot_plan, clearance, cfg.dt, cfg.reaction_gain, cfg.reaction_range,
                           cfg.reaction_max_speed)
            n = pedestrian_normals(path, mu, direction, cfg.min_lateral, side)
            sd = np.sqrt(np.maximum(np.einsum("khi,khij,khj->kh", n, sig, n), 0.0))  # (J, H)
            if joint:
                excess = np.einsum("khi,khi->kh", n, path[None] - mu) - clearance[:, None]  # (J, H)
                used = np.where(sd > _TINY, ndtr(-excess / np.maximum(sd, _TINY)), (excess < 0.0).astype(float))
                eps = allocate_risk(budget, w, used, dropped, cfg.floor_share, cfg.headroom)
                share = w[:, None] * eps
                matters = share >= share.max() * (1.0 - 1e-9)  # the active constraints (at lambda)
                risk.update({"risk_budget": budget, "dropped_mass": dropped,
                             "risk_spent": float(np.sum(w[:, None] * eps) + dropped),
                             "constraints_matter": float(matters.sum())})
            else:  # one eps per pedestrian and step, shared by its kept modes in proportion to their number
                count = np.bincount(kp, minlength=idx.size)[kp]  # (J,)
                eps = np.broadcast_to(np.minimum(cfg.risk / (count * np.maximum(w, _TINY)), 0.5)[:, None],
                                      (kp.size, h))
            z = -ndtri(eps)  # Phi^-1(1 - eps)
            b = np.einsum("khi,khi->kh", n, mu) + clearance[:, None] + z * sd
            if cfg.passive_safety:  # braking to a stop satisfies the half-spaces of walking pedestrians
                stop = braking_positions(position, np.asarray(obs.robot.velocity, dtype=float), self.max_accel,
                                         cfg.dt, h)  # (H, 2)
                steps = np.concatenate([pos[kp][:, None], mu], axis=1)  # (J, H+1, 2)
                walking = np.linalg.norm(np.diff(steps, axis=1), axis=-1) / cfg.dt > cfg.walking_speed  # (J, H)
                b = np.where(walking, np.minimum(b, np.einsum("khi,hi->kh", n, stop) - 1e-6), b)
            normals[: kp.size], offsets[: kp.size] = n, b
            n_peds = int(kp.size)
            risk["pedestrians_constrained"] = float(constrained.size)

        walls = np.asarray(obs.walls, dtype=float).reshape(-1, 2, 2)
        n_walls = 0
        if walls.shape[0] and w_max:
            points = np.vstack([position[None], path])
            segs = walls[nearest_rows(segment_distances(points, walls), w_max)]
            n, b = wall_halfspaces(position, path, segs, self._wall_clearance(robot_r),
                                   passable_ends(segs, position, walls))
            normals[k_max: k_max + segs.shape[0]], offsets[k_max: k_max + segs.shape[0]] = n, b
            n_walls = int(segs.shape[0])
        # keep every normal entry nonzero: cvxpy drops exact zeros, and a changed sparsity pattern forces the solver
        # to set up from scratch instead of updating
        normals = np.where(np.abs(normals) < _TINY, np.where(normals < 0.0, -_TINY, _TINY), normals)
        return normals, offsets, n_peds, n_walls, risk

    # -- the tick -------------------------------------------------------------------------------------------------

    def plan(self, observation: Observation) -> PlanOutput:
        """Solve the MPC for this tick; see the module docstring. Raises ValueError on NaN/inf inputs."""
        if observation.forecast is not None:
            _check_forecast(observation.forecast, int(np.asarray(observation.pedestrians.position).shape[0]))
        check_finite(observation)
        cfg = self.config
        h = cfg.horizon
        position = np.asarray(observation.robot.position, dtype=float)
        velocity = np.asarray(observation.robot.velocity, dtype=float)
        goal = np.asarray(observation.goal, dtype=float)
        robot_r = float(observation.robot.radius)

        # 1. reference, linearization path, constraint data (numpy)
        speed = float(np.hypot(*velocity))
        v0 = velocity * (self.max_speed / speed) if speed > self.max_speed else velocity  # keeps (2) feasible
        walls = np.asarray(observation.walls, dtype=float).reshape(-1, 2, 2)
        to_goal = goal - position
        dist = float(np.hypot(*to_goal))
        if dist > _TINY:
            direction = to_goal / dist
        elif speed > _TINY:
            direction = velocity / speed
        else:
            direction = np.array([1.0, 0.0])
        if cfg.route and walls.shape[0]:
            if self._route is None:
                self._route = RouteFollower(self._wall_clearance(robot_r))
            waypoints = self._route.waypoints(position, goal, walls)  # NoRouteError (a ValueError) if unreachable
            self._wall_side = float(waypoints.shape[0] > 1)
        else:
            waypoints, self._wall_side = detour(position, goal, walls,
                                                self._wall_clearance(robot_r) + cfg.safety_margin,
                                                np.array([-direction[1], direction[0]]), self._wall_side,
                                                -1.0 if cfg.keep_right else 1.0)
        ref = reference_path(position, waypoints, self.preferred_speed, cfg.dt, h)
        first = waypoints[0] - position
        if float(np.hypot(*first)) > _TINY:
            direction = first / float(np.hypot(*first))
        path = self._linearization(float(observation.time), position, ref)
        budget = self._escape(float(observation.time), position, goal, waypoints, observation)
        normals, offsets, n_peds, n_walls, risk = self._constraint_data(observation, path, direction, robot_r,
                                                                         budget)

        # 2. parameters
        self._qp = {"x0": np.concatenate([position, v0]), "ref": ref,
                    "u_prev": np.zeros(2) if self._prev_u is None else self._prev_u[0].copy(),
                    "normals": normals, "offsets": offsets}

        # 3. solve: solvers in order, then the braking fallback
        solved_by, status, code, wall_time = self._solve()
        # 3b. interaction-aware iterations: forecast conditioned on the plan (reaction model), plan again
        reacted = 0
        for _ in range(cfg.interaction_iterations if solved_by >= 0 else 0):
            plan_path = self._sol[0][1:, :2].copy()
            normals, offsets, n_peds, n_walls, risk = self._constraint_data(observation, plan_path, direction,
                                                                             robot_r, budget, plan_path)
            self._qp.update(normals=normals, offsets=offsets)
            keep = self._sol
            again, st, cd, wt = self._solve()
            wall_time += wt
            if again < 0:  # keep the previous iterate's plan
                self._sol = keep
                break
            solved_by, status, code = again, st, cd
            reacted += 1

        stats: dict[str, float] = {
            "status_code": float(code),
            "solver": float(solved_by),
            "secondary": float(solved_by > 0),
            "solve_wall_s": wall_time,
            "num_pedestrians": float(n_peds),
            "num_walls": float(n_walls),
            "detour": float(self._wall_side != 0.0),
            "escape_level": float(self._level),
            "interaction_iterations": float(reacted),
            "route_replans": float(0 if self._route is None else self._route.replans),
            **risk,
        }
        if solved_by < 0:
            return self._brake(observation, position, velocity, stats)

        x, u = self._sol[0].copy(), self._sol[1].copy()
        slack = np.maximum(self._sol[2], 0.0)
        iters, solve_time = self._solver_stats
        stats.update({
            "fallback": 0.0,
            "fallback_count": float(self.fallback_count),
            "iterations": math.nan if iters is None else float(iters),
            "solve_time_s": math.nan if solve_time is None else float(solve_time),
            "max_slack": float(slack.max(initial=0.0)),
            "sum_slack": float(slack.sum()),
        })
        self._prev_time, self._prev_x, self._prev_u = float(observation.time), x, u
        command = _velocity_at(x, cfg.dt, float(observation.dt))
        return PlanOutput(velocity=command, path=x[:, :2].copy(), status=status,
                          stats=types.MappingProxyType(stats))

    def _solve(self) -> tuple[int, str, int, float]:
        """Solve with the configured solvers in order: (index of the solver that succeeded or -1, status, status
        code, wall time [s])."""
        cfg, prog = self.config, self._program
        wall_time, code, solved_by = 0.0, STATUS_CODES["exception"], -1
        pushed = False
        status = "fallback"
        for i, name in enumerate(cfg.solvers):
            name = name.upper()
            problem = prog.problems[name]
            t0 = time.perf_counter()
            if name == "PIQP" and cfg.direct:
                ok, code, status = self._solve_direct()
                wall_time += time.perf_counter() - t0
                if ok:
                    solved_by = i
                    break
                if status != "exception":
                    self.last_error = f"{name} (direct): status {status}"
                continue
            if not pushed:  # the tick's data into the cvxpy Parameters (only when cvxpy solves)
                q = self._qp
                prog.x0.value, prog.ref.value, prog.u_prev.value = q["x0"], q["ref"], q["u_prev"]
                prog.normal.value = np.concatenate([q["normals"][..., 0], q["normals"][..., 1]], axis=0)
                prog.offset.value = q["offsets"]
                pushed = True
            try:
                with warnings.catch_warnings():  # the status is recorded; cvxpy's "may be inaccurate" is not printed
                    warnings.simplefilter("ignore")
                    # the first solve of an episode sets the solver up afresh (warm_start=False), so an episode
                    # does not depend on the ones before it; later ones update that setup
                    problem.solve(solver=name, warm_start=name in self._warm, **_SOLVER_OPTIONS.get(name, {}))
                    self._warm.add(name)
                self._solver_stats = (problem.solver_stats.num_iters, problem.solver_stats.solve_time)
                status = str(problem.status)
                code = STATUS_CODES.get(status, STATUS_CODES["solver_error"])
                ok = status == "optimal"
                if ok and not (prog.x.value is not None and prog.u.value is not None
                               and np.all(np.isfinite(prog.x.value)) and np.all(np.isfinite(prog.u.value))):
                    ok, code, status = False, STATUS_CODES["non_finite"], "non_finite"
                if ok:
                    self._sol = (np.array(prog.x.value), np.array(prog.u.value), np.array(prog.s.value))
            except Exception as exc:  # any solver failure ends in the counted fallback, never in a crash
                ok, code, status = False, STATUS_CODES["exception"], "exception"
                self.last_error = f"{name}: {type(exc).__name__}: {exc}"
            wall_time += time.perf_counter() - t0
            if ok:
                solved_by = i
                break
            if status != "exception":
                self.last_error = f"{name}: status {status}"

        return solved_by, status, code, wall_time

    def _solve_direct(self) -> tuple[bool, int, str]:
        """PIQP without cvxpy (_DirectPIQP) on the tick's data (self._qp); the solution into self._sol."""
        d, q = self._direct, self._qp
        try:
            c, b, g, h_u = d.data(q["x0"], q["ref"], q["u_prev"], q["normals"], q["offsets"], self.max_speed,
                                  self.max_accel, self.config)
            status, z, iters, run_time = d.solve(c, b, g, h_u, fresh="PIQP_DIRECT" not in self._warm)
            self._warm.add("PIQP_DIRECT")
        except Exception as exc:  # any solver failure ends in the next solver or the fallback, never in a crash
            self.last_error = f"PIQP (direct): {type(exc).__name__}: {exc}"
            return False, STATUS_CODES["exception"], "exception"
        self._solver_stats = (iters, run_time)
        if z is None:
            return False, STATUS_CODES.get(status, STATUS_CODES["solver_error"]), status
        if not np.all(np.isfinite(z)):
            return False, STATUS_CODES["non_finite"], "non_finite"
        self._sol = (z[: d.nx].reshape(d.h + 1, 4), z[d.nx: d.nx + d.nu].reshape(d.h, 2),
                     np.maximum(z[d.nx + d.nu:].reshape(d.j, d.h), 0.0))
        return True, STATUS_CODES["optimal"], "optimal"

    def _brake(self, obs: Observation, position: np.ndarray, velocity: np.ndarray,
               stats: dict[str, float]) -> PlanOutput:
        """Safe fallback: decelerate at max_accel along the current velocity direction until stopped."""
        cfg = self.config
        self.fallback_count += 1
        speed = float(np.hypot(*velocity))
        direction = velocity / speed if speed > _TINY else np.zeros(2)
        t = cfg.dt * np.arange(cfg.horizon + 1)  # (H+1,)
        t_stop = speed / self.max_accel
        tc = np.minimum(t, t_stop)
        travelled = speed * tc - 0.5 * self.max_accel * tc * tc  # (H+1,)
        speeds = np.maximum(speed - self.max_accel * t, 0.0)
        x = np.concatenate([position + travelled[:, None] * direction, speeds[:, None] * direction], axis=1)
        u = np.diff(x[:, 2:], axis=0) / cfg.dt
        self._prev_time, self._prev_x, self._prev_u = float(obs.time), x, u
        command = direction * max(speed - self.max_accel * float(obs.dt), 0.0)
        stats.update({"fallback": 1.0, "fallback_count": float(self.fallback_count), "iterations": math.nan,
                      "solve_time_s": math.nan, "max_slack": math.nan, "sum_slack": math.nan})
        return PlanOutput(velocity=command, path=x[:, :2].copy(), status="fallback",
                          stats=types.MappingProxyType(stats))
