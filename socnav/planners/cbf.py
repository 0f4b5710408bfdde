"""`cbf+NAME`: a control-barrier-function safety filter around any planner (Ames et al. 2017, 2019).

Syntax: a planner name `cbf+NAME` (e.g. `cbf+mpc`, `cbf+dwa`, `cbf+goal_seek`) is the registered planner NAME
with its velocity filtered; `+` cannot occur in a `package.module:Class` plug-in name's module part, so the two
syntaxes do not collide. Every registered planner has its `cbf+` twin (socnav.planners registers them); a plug-in
is wrapped in Python, `CBFSafetyFilter(MyPlanner())`.

The robot is a single integrator p' = v (its command). With D_j = r_robot + r_j + margin and q_j, u_j pedestrian
j's position and velocity (assumed constant over the tick), and d_s, n_s the distance and unit normal from wall
segment s's closest point to the robot (D_w = r_robot + wall half-thickness + margin):

    h_j = |p - q_j|^2 - D_j^2,   dh_j/dt = 2 (p - q_j)^T (v - u_j)        (pedestrians within `range_m`)
    h_s = d_s - D_w,             dh_s/dt = n_s^T v                        (walls within `range_m`)

The filter returns the velocity closest to the nominal one that keeps dh/dt >= -alpha h for every barrier and stays
in the M-gons inscribed in the speed disc |v| <= v_max and the acceleration disc |v - v0| <= a_max dt (v0 the
current velocity; these two are hard):

    v* = argmin |v - v_nom|^2  s.t.  a_i^T v >= b_i   (a 2-D QP, solved exactly by enumeration: v_nom, the
                                                      projections onto each constraint line and the intersections
                                                      of each pair; the feasible one nearest v_nom is the optimum)

For a standing obstacle and a robot moving at exactly v* for dt (alpha dt < 1), h(t + dt) = h + dt dh/dt +
dt^2 |v|^2 >= (1 - alpha dt) h: h stays >= 0 in discrete time too. When no candidate is feasible (a pedestrian
walking into the robot faster than it can leave, or a barrier not reachable within one tick's acceleration),
the candidate of smallest largest barrier violation among those inside both polygons is taken (stat
`cbf_feasible` 0). With no barrier near, v* = v_nom exactly. The inner planner's path, status and stats are kept;
added stats: cbf_active (constraints binding at v*), cbf_correction |v* - v_nom| [m/s], cbf_feasible.
The harness's acceleration clip may keep the robot from reaching v* within one tick; the guarantee is for the
velocity-commanded robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from socnav.episode import Observation, PlanOutput
from socnav.geometry import point_segment_distance
from socnav.scenario import Scenario

CBF_PREFIX = "cbf+"
"""`cbf+NAME` wraps the planner NAME in the safety filter."""


@dataclass(frozen=True)
class CBFConfig:
    """Settings of the CBF safety filter."""

    alpha: float = 2.0
    """Class-K gain alpha [1/s] of dh/dt >= -alpha h (alpha dt < 1 for the discrete-time guarantee)."""
    margin: float = 0.05
    """Extra clearance in D [m]."""
    range_m: float = 5.0
    """Barriers of pedestrians and walls within this distance [m] of the robot."""
    polygon_faces: int = 16
    """M of the speed polygon (vertices on the speed circle)."""

    def __post_init__(self) -> None:
        if not (self.alpha > 0.0 and self.range_m > 0.0 and self.margin >= 0.0) or self.polygon_faces < 3:
            raise ValueError("CBFConfig: alpha and range_m must be > 0, margin >= 0, polygon_faces >= 3")


def solve_qp2(v_nom: np.ndarray, a: np.ndarray, b: np.ndarray, hard: np.ndarray | None = None,
              tol: float = 1e-9) -> tuple[np.ndarray, bool]:
    """min |v - v_nom|^2 s.t. a v >= b, a (C, 2), b (C,): the exact optimum by enumeration (see the module
    docstring) and whether it is feasible; infeasible: among the candidates satisfying the `hard` rows (C,) bool
    (all of them if none does), the one of smallest largest violation of the other rows."""
    cands = [v_nom[None]]
    norm2 = np.sum(a * a, axis=1)
    ok = norm2 > 1e-18
    a_ok, b_ok, n_ok = a[ok], b[ok], norm2[ok]
    if a_ok.shape[0]:
        cands.append(v_nom[None] + ((b_ok - a_ok @ v_nom) / n_ok)[:, None] * a_ok)  # projections onto the lines
        i, j = np.triu_indices(a_ok.shape[0], k=1)
        det = a_ok[i, 0] * a_ok[j, 1] - a_ok[i, 1] * a_ok[j, 0]
        good = np.abs(det) > 1e-12
        i, j, det = i[good], j[good], det[good]
        x = (b_ok[i] * a_ok[j, 1] - b_ok[j] * a_ok[i, 1]) / det
        y = (a_ok[i, 0] * b_ok[j] - a_ok[j, 0] * b_ok[i]) / det
        cands.append(np.stack([x, y], axis=1))
    cand = np.vstack(cands)
    viol = np.max(b[None] - cand @ a.T, axis=1) if a.shape[0] else np.zeros(cand.shape[0])
    dist = np.sum((cand - v_nom) ** 2, axis=1)
    feasible = viol <= tol
    if feasible.any():
        k = int(np.argmin(np.where(feasible, dist, np.inf)))
        return cand[k], True
    hard = np.zeros(a.shape[0], dtype=bool) if hard is None else hard
    hard_ok = np.max(b[hard][None] - cand @ a[hard].T, axis=1) <= tol if hard.any() else np.ones(cand.shape[0], bool)
    if not hard_ok.any():
        hard_ok[:] = True
    soft = np.max(b[~hard][None] - cand @ a[~hard].T, axis=1) if (~hard).any() else np.zeros(cand.shape[0])
    order = np.lexsort((dist, soft, ~hard_ok))
    return cand[order[0]], False


def barrier_constraints(obs: Observation, wall_half: float, v_max: float, a_max: float, config: CBFConfig
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows a (C, 2), b (C,) of a v >= b (pedestrians, walls, then the speed and acceleration polygons) and the
    barrier values h (B,) of the pedestrians and walls (the first B rows)."""
    p = np.asarray(obs.robot.position, dtype=float)
    r = float(obs.robot.radius)
    rows_a, rows_b, hs = [], [], []
    peds = obs.pedestrians
    act = np.flatnonzero(np.asarray(peds.active, dtype=bool))
    if act.size:
        q = np.asarray(peds.position, dtype=float)[act]
        u = np.asarray(peds.velocity, dtype=float)[act]
        d_req = r + np.asarray(peds.radius, dtype=float)[act] + config.margin
        rel = p - q  # (A, 2)
        near = np.linalg.norm(rel, axis=1) < config.range_m
        rel, u, d_req = rel[near], u[near], d_req[near]
        h = np.sum(rel * rel, axis=1) - d_req**2
        rows_a.append(2.0 * rel)
        rows_b.append(np.sum(2.0 * rel * u, axis=1) - config.alpha * h)
        hs.append(h)
    walls = np.asarray(obs.walls, dtype=float).reshape(-1, 2, 2)
    if walls.shape[0]:
        d, closest = point_segment_distance(p[None], walls)  # (1, S), (1, S, 2)
        d, closest = d[0], closest[0]
        near = (d < config.range_m) & (d > 1e-9)
        n = (p - closest[near]) / d[near, None]
        h = d[near] - (r + wall_half + config.margin)
        rows_a.append(n)
        rows_b.append(-config.alpha * h)
        hs.append(h)
    m = config.polygon_faces
    ang = 2.0 * np.pi * np.arange(m) / m
    c = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    rows_a.append(-c)  # c^T v <= v_max cos(pi / M)
    rows_b.append(np.full(m, -v_max * math.cos(math.pi / m)))
    v0 = np.asarray(obs.robot.velocity, dtype=float)
    rows_a.append(-c)  # c^T (v - v0) <= a_max dt cos(pi / M)
    rows_b.append(-(c @ v0) - a_max * float(obs.dt) * math.cos(math.pi / m))
    return np.vstack(rows_a), np.concatenate(rows_b), (np.concatenate(hs) if hs else np.zeros(0))


class CBFSafetyFilter:
    """The CBF filter around `inner` (see the module docstring)."""

    def __init__(self, inner, config: CBFConfig | None = None) -> None:  # noqa: ANN001 - any Planner
        self.inner = inner
        self.config = config or CBFConfig()

    def reset(self, scenario: Scenario, seed: int) -> None:
        self.inner.reset(scenario, seed)
        self.max_speed, self.max_accel = float(scenario.robot.max_speed), float(scenario.robot.max_accel)
        self.wall_half = float(scenario.physics.wall_radius)

    def filter(self, observation: Observation, v_nom: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        """The filtered velocity (2,) [m/s] and the filter's stats."""
        a, b, h = barrier_constraints(observation, self.wall_half, self.max_speed, self.max_accel, self.config)
        nb = h.size
        if np.all(a[:nb] @ v_nom >= b[:nb]):  # the nominal command is safe: unchanged
            return v_nom.copy(), {"cbf_active": 0.0, "cbf_correction": 0.0, "cbf_feasible": 1.0}
        hard = np.arange(a.shape[0]) >= nb
        v, feasible = solve_qp2(v_nom, a, b, hard)
        active = float(np.sum(np.abs(a @ v - b) <= 1e-7))
        return v, {"cbf_active": active, "cbf_correction": float(np.linalg.norm(v - v_nom)),
                   "cbf_feasible": float(feasible)}

    def plan(self, observation: Observation) -> PlanOutput:
        out = self.inner.plan(observation)
        v, stats = self.filter(observation, np.asarray(out.velocity, dtype=float))
        return PlanOutput(velocity=v, path=out.path, status=out.status, stats={**dict(out.stats or {}), **stats})


__all__ = ["CBF_PREFIX", "CBFConfig", "CBFSafetyFilter", "barrier_constraints", "solve_qp2"]
