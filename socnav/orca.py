"""ORCA: optimal reciprocal collision avoidance (van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision
avoidance", ISRR 2009 / STAR 70, 2011), in numpy and plain Python floats (no RVO2 build).

API
---
``orca_velocities(position, velocity, radius, preferred, max_speed, *, dt, ...) -> (N, 2)`` new velocities [m/s];
``solve_orca(...)`` returns the same velocities plus the per-agent status (`OrcaSolution`). Arguments:

- position (N, 2) [m], velocity (N, 2) [m/s]: current states; radius (N,) [m]; preferred (N, 2) [m/s]: each
  agent's preferred velocity; max_speed (N,) [m/s]: speed disc of each agent's new velocity.
- dt [s]: the control period (an overlapping pair resolves its overlap within dt, section 5.2's collision case).
- time_horizon [s] (tau for agents), time_horizon_obstacles [s] (for walls), neighbour_distance [m] (centre
  distance within which agents are neighbours), max_neighbours (the nearest that many count).
- walls (S, 2, 2) [m]: static segments (socnav.geometry convention), or None; wall_thickness [m]: their
  half-thickness (added to the agent radius against walls; the physics' wall_radius).
- reactive (N,) bool: agent j reacts to others (default all). An agent avoiding a reactive neighbour takes half of
  the avoidance (responsibility 1/2, the reciprocal rule, eq. 5 of the paper); a non-reactive one (a robot that does
  not react, a replayed track) it avoids alone (responsibility 1). A wall is always non-reactive.
- solve (N,) bool: the agents whose velocity is computed (default all); the others are neighbours only and keep
  their input velocity in the output. To plan for one agent (e.g. a robot among pedestrians), put it in the
  arrays with the pedestrians and solve only its row.

Per solved agent A (the paper's steps):
1. Neighbours: the other agents within neighbour_distance, nearest first (ties by index), at most max_neighbours;
   walls within time_horizon_obstacles * max_speed + radius.
2. Half-planes ORCA_A|B (section 4): with relative position p = p_B - p_A, relative velocity v = v_A - v_B,
   combined radius r, the truncated velocity obstacle VO^tau is the cone of the disc D(p, r) cut off by the disc
   D(p / tau, r / tau). u is the smallest change of v onto its boundary, n its outward normal; the half-plane is
   {v' : (v' - (v_A + c u)) . n >= 0} with c = 1/2 (reactive B) or 1 (non-reactive B). Overlapping agents
   (|p| < r) use the cut-off disc of time dt instead. A wall segment gives the half-plane of its closest point
   (tangent to the velocity obstacle of the infinite wall through that point: v' . n >= -(d - r) / tau_obs, n the
   unit normal from the wall to A, d the distance; (d - r) / dt when overlapping). This is conservative near a
   segment's ends and simpler than RVO2's obstacle legs.
3. The 2D linear program (section 5.2): the velocity closest to the preferred one inside every half-plane and the
   speed disc, by the incremental algorithm in the order of the constraints (walls first, then neighbours nearest
   first; the optimum of this strictly convex problem is unique, so the order only affects rounding). No
   randomisation: same inputs, same outputs.
4. When the half-planes of agents leave no feasible velocity (dense crowds), the 3D linear program: keep the wall
   half-planes hard and minimise the largest violation of the agent half-planes (move all of them back by the
   same distance d, smallest d), inside the speed disc.

Half-plane convention: a line is a point q (2,) and a unit direction e (2,); the permitted side is the left of e:
det(e, v - q) >= 0, where det(a, b) = a_x b_y - a_y b_x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from socnav.geometry import point_segment_distance

EPSILON = 1e-9
"""Two constraint directions whose cross product is at most this are treated as parallel."""

Line = tuple[float, float, float, float]
"""A half-plane boundary (q_x, q_y, e_x, e_y): point q [m/s] and unit direction e; permitted: det(e, v - q) >= 0."""


@dataclass(frozen=True, eq=False)
class OrcaSolution:
    """Result of `solve_orca` for N agents.

    velocity (N, 2) [m/s]: the new velocities (input velocity for unsolved rows); feasible (N,) bool: the 2D LP
    found a velocity inside every half-plane (False: the 3D LP's least-violation velocity, or an unsolved row);
    constraints (N,) int: half-planes of the agent (walls + neighbours); solved (N,) bool: rows computed.
    """

    velocity: np.ndarray
    feasible: np.ndarray
    constraints: np.ndarray
    solved: np.ndarray


# ----------------------------------------------------------------------------------------------------------------
# Step 2: half-planes
# ----------------------------------------------------------------------------------------------------------------


def agent_half_plane(rel_position: np.ndarray, rel_velocity: np.ndarray, combined_radius: float,
                     own_velocity: np.ndarray, responsibility: float, time_horizon: float, dt: float) -> Line:
    """ORCA_A|B for one neighbour (section 4, the collision case of 5.2 when overlapping).

    rel_position p_B - p_A (2,) [m], rel_velocity v_A - v_B (2,) [m/s], combined_radius r_A + r_B [m],
    own_velocity v_A (2,) [m/s], responsibility c (1/2 reciprocal, 1 alone), time_horizon tau [s], dt [s].
    """
    px, py = float(rel_position[0]), float(rel_position[1])
    vx, vy = float(rel_velocity[0]), float(rel_velocity[1])
    r = float(combined_radius)
    dist2, r2 = px * px + py * py, r * r
    if dist2 > r2:
        inv = 1.0 / time_horizon
        wx, wy = vx - inv * px, vy - inv * py  # from the cut-off disc's centre p / tau to v
        w2 = wx * wx + wy * wy
        dot = wx * px + wy * py
        if dot < 0.0 and dot * dot > r2 * w2:  # v is nearest to the cut-off arc
            wl = math.sqrt(w2)
            ux, uy = wx / wl, wy / wl
            ex, ey = uy, -ux
            s = r * inv - wl
            du = (s * ux, s * uy)
        else:  # nearest to a leg of the cone
            leg = math.sqrt(dist2 - r2)
            if px * wy - py * wx > 0.0:  # left leg
                ex, ey = (px * leg - py * r) / dist2, (px * r + py * leg) / dist2
            else:  # right leg
                ex, ey = -(px * leg + py * r) / dist2, -(-px * r + py * leg) / dist2
            s = vx * ex + vy * ey
            du = (s * ex - vx, s * ey - vy)
    else:  # overlapping: leave the overlap within one step (cut-off disc of time dt)
        inv = 1.0 / dt
        wx, wy = vx - inv * px, vy - inv * py
        wl = max(math.hypot(wx, wy), EPSILON)
        ux, uy = wx / wl, wy / wl
        ex, ey = uy, -ux
        s = r * inv - wl
        du = (s * ux, s * uy)
    return (float(own_velocity[0]) + responsibility * du[0], float(own_velocity[1]) + responsibility * du[1], ex, ey)


def wall_half_plane(normal: np.ndarray, distance: float, radius: float, time_horizon: float, dt: float) -> Line:
    """The half-plane v . n >= -(d - r) / tau (d >= r; (d - r) / dt when overlapping) of a wall point at distance
    d [m] with unit normal n (2,) pointing from the wall to the agent, agent radius r [m]."""
    nx, ny = float(normal[0]), float(normal[1])
    gap = distance - radius
    bound = gap / (time_horizon if gap >= 0.0 else dt)  # [m/s]: the largest speed toward the wall
    return (-nx * bound, -ny * bound, ny, -nx)  # permitted side det(e, v - q) >= 0 is v . n >= -bound


# ----------------------------------------------------------------------------------------------------------------
# Steps 3-4: the linear programs (section 5.2 and its 3D fallback)
# ----------------------------------------------------------------------------------------------------------------


def _lp1(lines: list[Line], k: int, radius: float, opt: tuple[float, float], direction_opt: bool,
         ) -> tuple[float, float] | None:
    """The optimum on the boundary of line k subject to lines[:k] and the disc |v| <= radius; None if empty."""
    qx, qy, ex, ey = lines[k]
    dot = qx * ex + qy * ey
    disc = dot * dot + radius * radius - (qx * qx + qy * qy)
    if disc < 0.0:  # the speed disc misses line k
        return None
    root = math.sqrt(disc)
    t_left, t_right = -dot - root, -dot + root
    for i in range(k):
        ax, ay, fx, fy = lines[i]
        denom = ex * fy - ey * fx  # det(e_k, e_i)
        numer = fx * (qy - ay) - fy * (qx - ax)  # det(e_i, q_k - q_i)
        if abs(denom) <= EPSILON:  # parallel
            if numer < 0.0:
                return None
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return None
    if direction_opt:
        t = t_right if opt[0] * ex + opt[1] * ey > 0.0 else t_left
    else:
        t = min(max(ex * (opt[0] - qx) + ey * (opt[1] - qy), t_left), t_right)
    return (qx + t * ex, qy + t * ey)


def _violation(line: Line, v: tuple[float, float]) -> float:
    """det(e, q - v): > 0 when v is outside the half-plane, by that distance [m/s]."""
    qx, qy, ex, ey = line
    return ex * (qy - v[1]) - ey * (qx - v[0])


def solve_lp2(lines: list[Line], radius: float, opt: tuple[float, float], direction_opt: bool = False,
              ) -> tuple[tuple[float, float], int]:
    """2D LP: the point of the disc |v| <= radius and all half-planes closest to `opt` (direction_opt: the
    farthest along the unit direction `opt`). Returns (v, failed): failed = len(lines) on success, else the index of
    the first line with no feasible point (v is then the optimum over lines[:failed])."""
    if direction_opt:
        v = (opt[0] * radius, opt[1] * radius)
    else:
        n2 = opt[0] * opt[0] + opt[1] * opt[1]
        if n2 > radius * radius:
            s = radius / math.sqrt(n2)
            v = (opt[0] * s, opt[1] * s)
        else:
            v = (float(opt[0]), float(opt[1]))
    for i in range(len(lines)):
        if _violation(lines[i], v) > 0.0:
            w = _lp1(lines, i, radius, opt, direction_opt)
            if w is None:
                return v, i
            v = w
    return v, len(lines)


def solve_lp3(lines: list[Line], num_hard: int, begin: int, radius: float,
              v: tuple[float, float]) -> tuple[float, float]:
    """3D LP: keep lines[:num_hard] hard and find the velocity in the disc minimising the largest violation of the
    other lines, starting from line `begin` (where the 2D LP failed) and the 2D LP's partial result `v`."""
    distance = 0.0
    for i in range(begin, len(lines)):
        if _violation(lines[i], v) <= distance:
            continue
        qx, qy, ex, ey = lines[i]
        projected = list(lines[:num_hard])
        for j in range(num_hard, i):  # line i's and line j's equal-violation bisector
            ax, ay, fx, fy = lines[j]
            det = ex * fy - ey * fx
            if abs(det) <= EPSILON:
                if ex * fx + ey * fy > 0.0:  # same direction: j never binds before i
                    continue
                px, py = 0.5 * (qx + ax), 0.5 * (qy + ay)
            else:
                t = (fx * (qy - ay) - fy * (qx - ax)) / det  # det(e_j, q_i - q_j) / det(e_i, e_j)
                px, py = qx + t * ex, qy + t * ey
            dx, dy = fx - ex, fy - ey
            norm = math.hypot(dx, dy)
            projected.append((px, py, dx / norm, dy / norm))
        w, failed = solve_lp2(projected, radius, (-ey, ex), direction_opt=True)
        if failed == len(projected):  # else rounding: keep v (it is feasible for this program by construction)
            v = w
        distance = _violation(lines[i], v)
    return v


# ----------------------------------------------------------------------------------------------------------------
# All agents
# ----------------------------------------------------------------------------------------------------------------


def solve_orca(position: np.ndarray, velocity: np.ndarray, radius: np.ndarray, preferred: np.ndarray,
               max_speed: np.ndarray, *, dt: float, time_horizon: float = 5.0, time_horizon_obstacles: float = 5.0,
               neighbour_distance: float = 10.0, max_neighbours: int = 10, walls: np.ndarray | None = None,
               reactive: np.ndarray | None = None, solve: np.ndarray | None = None,
               wall_thickness: float = 0.0) -> OrcaSolution:
    """ORCA velocities of N agents (see the module docstring for the arguments and the steps)."""
    position = np.asarray(position, dtype=float).reshape(-1, 2)
    n = position.shape[0]
    velocity = np.asarray(velocity, dtype=float).reshape(n, 2)
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    preferred = np.asarray(preferred, dtype=float).reshape(n, 2)
    max_speed = np.broadcast_to(np.asarray(max_speed, dtype=float), (n,))
    reactive = np.ones(n, dtype=bool) if reactive is None else np.broadcast_to(np.asarray(reactive, bool), (n,))
    solve = np.ones(n, dtype=bool) if solve is None else np.broadcast_to(np.asarray(solve, bool), (n,))
    if not (dt > 0.0 and time_horizon > 0.0 and time_horizon_obstacles > 0.0):
        raise ValueError(f"solve_orca: dt {dt}, time_horizon {time_horizon} and time_horizon_obstacles "
                         f"{time_horizon_obstacles} must be > 0")
    for name, arr in (("position", position), ("velocity", velocity), ("preferred", preferred)):
        if not np.all(np.isfinite(arr[solve] if name == "preferred" else arr)):
            raise ValueError(f"solve_orca: {name} has non-finite values")
    out = velocity.copy()
    feasible = np.zeros(n, dtype=bool)
    count = np.zeros(n, dtype=np.int64)
    rows = np.flatnonzero(solve)
    if rows.size == 0:
        return OrcaSolution(out, feasible, count, solve.copy())

    diff = position[None, :, :] - position[rows, None, :]  # (R, N, 2): p_j - p_i
    dist = np.linalg.norm(diff, axis=-1)  # (R, N)
    dist[np.arange(rows.size), rows] = np.inf
    order = np.argsort(dist, axis=1, kind="stable")[:, :max(int(max_neighbours), 0)]  # (R, K) nearest first
    segs = np.zeros((0, 2, 2)) if walls is None else np.asarray(walls, dtype=float).reshape(-1, 2, 2)
    if segs.shape[0]:
        wd, closest = point_segment_distance(position[rows], segs)  # (R, S), (R, S, 2)
        wall_order = np.argsort(wd, axis=1, kind="stable")  # (R, S)

    for a, i in enumerate(rows):
        lines: list[Line] = []
        if segs.shape[0]:
            r_wall = radius[i] + wall_thickness
            reach = time_horizon_obstacles * max_speed[i] + r_wall
            for s in wall_order[a]:
                d = float(wd[a, s])
                if d >= reach:
                    break
                nrm = (position[i] - closest[a, s]) / max(d, EPSILON)
                lines.append(wall_half_plane(nrm, d, r_wall, time_horizon_obstacles, dt))
        num_hard = len(lines)
        for j in order[a]:
            if not dist[a, j] < neighbour_distance:
                break
            lines.append(agent_half_plane(diff[a, j], velocity[i] - velocity[j], radius[i] + radius[j], velocity[i],
                                          0.5 if reactive[j] else 1.0, time_horizon, dt))
        opt = (float(preferred[i, 0]), float(preferred[i, 1]))
        v, failed = solve_lp2(lines, float(max_speed[i]), opt)
        feasible[i] = failed == len(lines)
        if not feasible[i]:
            v = solve_lp3(lines, num_hard, failed, float(max_speed[i]), v)
        out[i] = v
        count[i] = len(lines)
    return OrcaSolution(out, feasible, count, solve.copy())


def orca_velocities(position: np.ndarray, velocity: np.ndarray, radius: np.ndarray, preferred: np.ndarray,
                    max_speed: np.ndarray, *, dt: float, time_horizon: float = 5.0,
                    time_horizon_obstacles: float = 5.0, neighbour_distance: float = 10.0, max_neighbours: int = 10,
                    walls: np.ndarray | None = None, reactive: np.ndarray | None = None,
                    solve: np.ndarray | None = None, wall_thickness: float = 0.0) -> np.ndarray:
    """New velocities (N, 2) [m/s] of `solve_orca` (see the module docstring)."""
    return solve_orca(position, velocity, radius, preferred, max_speed, dt=dt, time_horizon=time_horizon,
                      time_horizon_obstacles=time_horizon_obstacles, neighbour_distance=neighbour_distance,
                      max_neighbours=max_neighbours, walls=walls, reactive=reactive, solve=solve,
                      wall_thickness=wall_thickness).velocity


__all__ = ["EPSILON", "Line", "OrcaSolution", "agent_half_plane", "orca_velocities", "solve_lp2", "solve_lp3",
           "solve_orca", "wall_half_plane"]
