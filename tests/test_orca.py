"""ORCA (socnav.orca) against known solutions: a lone agent walks its preferred velocity; symmetric head-on pairs and
four agents swapping across a square's diagonals keep their symmetry, never overlap and arrive; the 2D LP's answer
satisfies every half-plane and equals a general-purpose solver's optimum; infeasible programs go to the 3D LP."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest

from socnav.orca import agent_half_plane, orca_velocities, solve_lp2, solve_lp3, solve_orca, wall_half_plane

DT = 0.1
OVERLAP_TOLERANCE = 1e-6
"""Allowed sinking [m] below the sum of radii under exact integration p += v dt: ORCA's half-planes keep every pair
apart for tau at constant velocities, so only rounding remains."""


def rollout(position: np.ndarray, goal: np.ndarray, radius: float, speed: float, steps: int, **kw):
    """Integrate p += v dt with ORCA velocities toward `goal` at `speed` (slowing onto it); positions (T+1, N, 2)."""
    p = position.astype(float).copy()
    v = np.zeros_like(p)
    out = [p.copy()]
    n = p.shape[0]
    for _ in range(steps):
        to_goal = goal - p
        d = np.linalg.norm(to_goal, axis=1, keepdims=True)
        pref = to_goal / np.maximum(d, 1e-12) * np.minimum(speed, d / DT)
        v = orca_velocities(p, v, np.full(n, radius), pref, np.full(n, speed), dt=DT, **kw)
        p = p + v * DT
        out.append(p.copy())
    return np.array(out)


def min_pair_distance(traj: np.ndarray) -> float:
    d = np.linalg.norm(traj[:, :, None] - traj[:, None], axis=-1)  # (T, N, N)
    n = traj.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return float(d.min())


def test_lone_agent_walks_its_preferred_velocity_exactly() -> None:
    sol = solve_orca(np.array([[0.0, 0.0]]), np.array([[0.3, -0.2]]), np.array([0.25]), np.array([[1.1, 0.4]]),
                     np.array([1.5]), dt=DT)
    assert sol.velocity.tolist() == [[1.1, 0.4]] and sol.feasible.tolist() == [True] and sol.constraints[0] == 0
    # a preferred velocity beyond the speed disc is cut to the disc along the same direction
    fast = orca_velocities(np.zeros((1, 2)), np.zeros((1, 2)), [0.25], np.array([[3.0, 4.0]]), [1.0], dt=DT)
    assert np.allclose(fast, [[0.6, 0.8]], atol=1e-15)
    # a far neighbour (beyond neighbour_distance) changes nothing
    two = orca_velocities(np.array([[0.0, 0.0], [20.0, 0.0]]), np.zeros((2, 2)), [0.25, 0.25],
                          np.array([[1.0, 0.0], [-1.0, 0.0]]), [1.5, 1.5], dt=DT, neighbour_distance=10.0)
    assert two.tolist() == [[1.0, 0.0], [-1.0, 0.0]]


def test_head_on_pair_stays_mirror_symmetric_and_passes_without_overlap() -> None:
    start = np.array([[-5.0, -0.01], [5.0, 0.01]])  # 2 cm off the common line: ORCA picks the legs' side
    traj = rollout(start, -start, radius=0.25, speed=1.3, steps=150, time_horizon=3.0)
    assert np.allclose(traj[:, 0], -traj[:, 1], atol=1e-12)  # point symmetry p_2 = -p_1 at every step
    assert np.abs(traj[:, 0, 1]).max() > 0.2  # they sidestep (straight lines would collide)
    assert min_pair_distance(traj) >= 0.5 - OVERLAP_TOLERANCE
    assert np.allclose(traj[-1], -start, atol=1e-6)  # both arrive


def test_exactly_head_on_pair_only_slows_down_and_never_touches() -> None:
    """On one line the velocity obstacle's nearest boundary is its cut-off arc straight ahead: the half-planes
    only slow the pair (the symmetric deadlock ORCA is known for), velocities stay on the line, nobody touches."""
    start = np.array([[-5.0, 0.0], [5.0, 0.0]])
    traj = rollout(start, -start, radius=0.25, speed=1.3, steps=150, time_horizon=3.0)
    assert np.allclose(traj[:, 0], -traj[:, 1], atol=1e-12) and np.all(traj[:, :, 1] == 0.0)
    assert np.all(np.diff(traj[:, 0, 0]) >= 0.0)  # never backs off
    assert min_pair_distance(traj) >= 0.5 - OVERLAP_TOLERANCE


def test_four_agents_swapping_across_a_square_keep_rotational_symmetry() -> None:
    """Four agents on a square's corners, each aiming 2 degrees to the left of the opposite corner (so no pair is
    exactly head-on and they all pass the centre on the same side): the solution is the four-fold rotation of one
    agent's, nobody overlaps, all arrive. (Aimed exactly at the opposite corners, all four stall around the centre:
    ORCA's known symmetric deadlock.)"""
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])  # +90 degrees: agent k+1 = agent k rotated
    s0 = np.array([4.0, 4.0])
    start = np.array([s0, rot @ s0, rot @ rot @ s0, rot @ rot @ rot @ s0])
    e = np.deg2rad(2.0)
    goal = -start @ np.array([[math.cos(e), -math.sin(e)], [math.sin(e), math.cos(e)]]).T
    traj = rollout(start, goal, radius=0.3, speed=1.0, steps=300, time_horizon=3.0)
    for k in range(4):
        assert np.allclose(traj[:, (k + 1) % 4], traj[:, k] @ rot.T, atol=1e-9)
    assert min_pair_distance(traj) >= 0.6 - OVERLAP_TOLERANCE
    assert np.allclose(traj[-1], goal, atol=1e-6)
    stalled = rollout(start, -start, radius=0.3, speed=1.0, steps=300, time_horizon=3.0)
    assert min_pair_distance(stalled) >= 0.6 - OVERLAP_TOLERANCE


def test_robot_that_does_not_react_is_avoided_by_the_pedestrian_alone() -> None:
    """Responsibility 1 against a non-reactive neighbour: the pedestrian's half-plane moves the whole way, so the
    relative velocity lands on the velocity obstacle's boundary (u fully applied), twice the reciprocal change."""
    p = np.array([[0.0, 0.0], [4.0, 0.05]])
    v = np.array([[1.0, 0.0], [0.0, 0.0]])
    pref = np.array([[1.0, 0.0], [0.0, 0.0]])
    half = orca_velocities(p, v, [0.25, 0.3], pref, [1.5, 1.5], dt=DT, solve=np.array([True, False]))
    alone = orca_velocities(p, v, [0.25, 0.3], pref, [1.5, 1.5], dt=DT, solve=np.array([True, False]),
                            reactive=np.array([True, False]))
    assert half[1].tolist() == [0.0, 0.0] and alone[1].tolist() == [0.0, 0.0]  # unsolved rows keep their velocity
    q_half = agent_half_plane(p[1] - p[0], v[0] - v[1], 0.55, v[0], 0.5, 5.0, DT)
    q_alone = agent_half_plane(p[1] - p[0], v[0] - v[1], 0.55, v[0], 1.0, 5.0, DT)
    assert np.allclose(np.subtract(q_alone[:2], v[0]), 2.0 * np.subtract(q_half[:2], v[0]))
    assert np.linalg.norm(alone[0] - v[0]) > np.linalg.norm(half[0] - v[0])


def random_lines(rng: np.random.Generator, k: int) -> list:
    """k half-planes tangent to a circle of radius 0.3 around a random point: all contain that point."""
    centre = rng.uniform(-0.5, 0.5, 2)
    lines = []
    for ang in rng.uniform(0, 2 * np.pi, k):
        n = np.array([math.cos(ang), math.sin(ang)])  # inward normal of the permitted side
        q = centre - 0.3 * n
        lines.append((q[0], q[1], n[1], -n[0]))  # left of e = (n_y, -n_x) is the +n side
    return lines


@pytest.mark.parametrize("seed", range(6))
def test_lp2_answer_satisfies_every_half_plane_and_is_the_optimum(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lines = random_lines(rng, 6)
    opt = rng.uniform(-2.0, 2.0, 2)
    radius = 1.5
    v, failed = solve_lp2(lines, radius, (opt[0], opt[1]))
    assert failed == len(lines)
    for qx, qy, ex, ey in lines:
        assert ex * (v[1] - qy) - ey * (v[0] - qx) >= -1e-12  # det(e, v - q) >= 0
    assert math.hypot(*v) <= radius + 1e-12
    x = cp.Variable(2)  # the same convex program by a general-purpose conic solver
    cons = [ln[2] * (x[1] - ln[1]) - ln[3] * (x[0] - ln[0]) >= 0 for ln in lines] + [cp.norm(x) <= radius]
    problem = cp.Problem(cp.Minimize(cp.sum_squares(x - opt)), cons)
    problem.solve(solver=cp.CLARABEL)
    assert problem.status == "optimal"
    assert np.allclose(v, x.value, atol=1e-6)


def test_infeasible_program_goes_to_the_3d_lp_and_balances_the_violations() -> None:
    """v_x >= 1 and v_x <= -1 cannot both hold: the least largest violation is 1, at v_x = 0."""
    lines = [(1.0, 0.0, 0.0, -1.0), (-1.0, 0.0, 0.0, 1.0)]
    v, failed = solve_lp2(lines, 2.0, (0.5, 0.3))
    assert failed == 1
    w = solve_lp3(lines, 0, failed, 2.0, v)
    assert w[0] == pytest.approx(0.0, abs=1e-12) and math.hypot(*w) <= 2.0 + 1e-12
    # a wall line stays hard: with v_x >= 1 as a wall, the agent line v_x <= -1 gives way entirely
    w = solve_lp3(lines, 1, failed, 2.0, v)
    assert w[0] == pytest.approx(1.0, abs=1e-12)


def test_agent_squeezed_by_overlapping_neighbours_gets_a_finite_least_violation_velocity() -> None:
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ring = 0.4 * np.stack([np.cos(ang), np.sin(ang)], axis=1)  # overlapping (radii 0.25) and all closing in
    p = np.vstack([[0.0, 0.0], ring])
    v = np.vstack([[0.0, 0.0], -ring * 2.0])
    sol = solve_orca(p, v, np.full(9, 0.25), np.vstack([[1.0, 0.0], np.zeros((8, 2))]), np.full(9, 1.5), dt=DT,
                     reactive=np.r_[True, np.zeros(8, bool)], solve=np.r_[True, np.zeros(8, bool)])
    assert not sol.feasible[0] and sol.constraints[0] == 8
    assert np.all(np.isfinite(sol.velocity)) and np.linalg.norm(sol.velocity[0]) <= 1.5 + 1e-12


def test_agent_walking_at_a_wall_stops_before_it() -> None:
    wall = np.array([[[2.0, -5.0], [2.0, 5.0]]])
    traj = rollout(np.array([[0.0, 0.0]]), np.array([[5.0, 0.0]]), radius=0.25, speed=1.2, steps=100, walls=wall)
    assert traj[:, 0, 0].max() <= 2.0 - 0.25 + OVERLAP_TOLERANCE
    # the half-plane v_x <= gap / tau_obs binds from the start (1.75 m / 5 s < 1.2 m/s): the gap shrinks by the
    # factor (1 - dt / tau_obs) per step
    gap = 2.0 - 0.25 - traj[:, 0, 0]
    assert np.allclose(gap, 1.75 * (1.0 - DT / 5.0) ** np.arange(101), atol=1e-12)
    line = wall_half_plane(np.array([-1.0, 0.0]), 1.25, 0.25, 5.0, DT)  # v_x <= (1.25 - 0.25) / 5
    assert solve_lp2([line], 1.2, (1.2, 0.0))[0] == pytest.approx((0.2, 0.0))


def test_same_inputs_give_bit_identical_outputs() -> None:
    rng = np.random.default_rng(3)
    p, v, pref = rng.uniform(-3, 3, (12, 2)), rng.uniform(-1, 1, (12, 2)), rng.uniform(-1, 1, (12, 2))
    a = orca_velocities(p, v, np.full(12, 0.25), pref, np.full(12, 1.3), dt=DT)
    b = orca_velocities(p, v, np.full(12, 0.25), pref, np.full(12, 1.3), dt=DT)
    assert np.array_equal(a, b)
