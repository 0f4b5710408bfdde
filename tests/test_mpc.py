"""The `mpc` planner: DPP structure, limits, collision avoidance (pedestrians, covariance tightening, walls),
feasibility under overlap, determinism, input checks, and the solver fallbacks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from mairl.types import GaussianForecast
from socnav.episode import Observation, RobotState, WorldState
from socnav.geometry import segment_distances
from socnav.planners import make_planner
from socnav.planners.mpc import (
    MPCConfig,
    MPCPlanner,
    pedestrian_halfspaces,
    resample_forecast,
    segments_cross,
)
from socnav.scenario import PhysicsSpec, RobotSpec, Scenario

R_ROBOT, R_PED = 0.3, 0.25
V_MAX, A_MAX = 1.5, 1.0
MARGIN = MPCConfig().safety_margin
WALL_HALF = PhysicsSpec().wall_radius
TIMING_KEYS = {"solve_wall_s", "solve_time_s"}


# -- builders ---------------------------------------------------------------------------------------------------


def scenario(goal=(8.0, 0.0)) -> Scenario:
    return Scenario(robot=RobotSpec(start=(0.0, 0.0), goal=goal, radius=R_ROBOT, max_speed=V_MAX, max_accel=A_MAX,
                                    preferred_speed=1.2))


def planner(**config) -> MPCPlanner:
    p = MPCPlanner(MPCConfig(**config))
    p.reset(scenario(), seed=0)
    return p


def crowd(positions=(), velocities=None, active=None, time=0.0) -> WorldState:
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    n = pos.shape[0]
    vel = np.zeros((n, 2)) if velocities is None else np.asarray(velocities, dtype=float).reshape(n, 2)
    act = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    return WorldState(time=time, tick=0, position=pos, velocity=vel, active=act, radius=np.full(n, R_PED))


def observe(position=(0.0, 0.0), velocity=(0.0, 0.0), goal=(8.0, 0.0), peds=(), walls=(), forecast=None,
            time=0.0, dt=0.1, ped_velocities=None, active=None) -> Observation:
    return Observation(time=time, tick=int(round(time / dt)), dt=dt,
                       robot=RobotState(np.asarray(position, dtype=float), np.asarray(velocity, dtype=float), R_ROBOT),
                       goal=np.asarray(goal, dtype=float),
                       pedestrians=crowd(peds, ped_velocities, active, time),
                       walls=np.asarray(walls, dtype=float).reshape(-1, 2, 2), forecast=forecast)


def static_forecast(positions, sigma: float, steps: int = 20, dt: float = 0.2) -> GaussianForecast:
    """Pedestrians predicted to stand still, isotropic standard deviation sigma [m] at every step."""
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    mean = np.repeat(pos[:, None], steps, axis=1)
    cov = np.broadcast_to(sigma**2 * np.eye(2), (pos.shape[0], steps, 2, 2)).copy()
    return GaussianForecast(mean=mean, cov=cov, dt=dt)


def drive(p: MPCPlanner, ticks: int, make_obs, dt: float = 0.1):
    """Closed loop: the robot moves at its commanded velocity for dt each tick. Yields (position, output)."""
    pos, vel = np.zeros(2), np.zeros(2)
    for k in range(ticks):
        out = p.plan(make_obs(pos, vel, k * dt))
        yield pos.copy(), vel.copy(), out
        vel = np.asarray(out.velocity, dtype=float)
        pos = pos + dt * vel


# -- structure --------------------------------------------------------------------------------------------------


def test_problem_is_dpp_and_registered():
    p = planner()
    assert p.problem.is_dpp()
    assert all(prob.is_dpp() for prob in p._program.problems.values())
    assert isinstance(make_planner("mpc"), MPCPlanner)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="risk"):
        MPCConfig(risk=0.0)
    with pytest.raises(ValueError, match="horizon"):
        MPCConfig(horizon=0)
    assert MPCConfig(risk=0.05).z == pytest.approx(1.6448536, abs=1e-6)
    with pytest.raises(ValueError, match="not installed"):
        MPCPlanner(MPCConfig(solvers=("NO_SUCH_SOLVER",)))


# -- empty world: straight to the goal within the limits ---------------------------------------------------------


def test_empty_world_heads_straight_to_goal_within_limits():
    p = planner()
    goal = np.array([6.0, 3.0])
    direction = goal / np.linalg.norm(goal)
    cfg = p.config
    outputs = list(drive(p, 120, lambda pos, vel, t: observe(pos, vel, goal=goal, time=t)))
    for k, (pos, vel, out) in enumerate(outputs):
        assert out.status == "optimal"
        v = np.asarray(out.velocity)
        assert np.linalg.norm(v) <= V_MAX + 1e-9
        assert np.linalg.norm(v - vel) <= A_MAX * 0.1 + 1e-6  # the command is reachable within the accel limit
        if np.linalg.norm(goal - pos) > 0.5:  # heading for the goal (within the polygonal accel limit's 1-2 degrees)
            assert np.dot(v, direction) >= math.cos(math.radians(2.0)) * np.linalg.norm(v)
        assert abs(pos[0] * direction[1] - pos[1] * direction[0]) < 0.05  # on the straight line
        if k == 0:
            x, u = p.last_states, p.last_controls
            assert out.path.shape == (cfg.horizon + 1, 2)
            assert np.all(np.linalg.norm(x[:, 2:], axis=1) <= V_MAX + 1e-6)
            assert np.all(np.linalg.norm(u, axis=1) <= A_MAX + 1e-6)
            # the plan obeys the double integrator: p_{t+1} = p_t + v_t dt + u_t dt^2 / 2
            np.testing.assert_allclose(x[1:, :2], x[:-1, :2] + cfg.dt * x[:-1, 2:] + 0.5 * cfg.dt**2 * u, atol=1e-6)
    final = outputs[-1][0]
    assert np.linalg.norm(final - goal) < 0.1


# -- pedestrians -------------------------------------------------------------------------------------------------


def test_static_pedestrian_on_the_line_is_passed_with_clearance():
    ped = np.array([4.0, 0.0])
    p = planner()
    need = R_ROBOT + R_PED + MARGIN
    outputs = list(drive(p, 130, lambda pos, vel, t: observe(pos, vel, peds=[ped], time=t)))
    for _, _, out in outputs:
        assert out.stats["max_slack"] <= 1e-6
        assert np.min(np.linalg.norm(out.path[1:] - ped, axis=1)) >= need - 1e-6
    executed = np.array([pos for pos, _, _ in outputs])
    assert executed[-1, 0] > 7.5  # got past it, to the goal
    assert np.min(np.linalg.norm(executed - ped, axis=1)) >= R_ROBOT + R_PED  # never touched it


@pytest.mark.parametrize("keep_right, sign", [(True, -1.0), (False, 1.0)])
def test_head_on_pedestrian_is_passed_on_the_configured_side(keep_right, sign):
    p = planner(keep_right=keep_right)
    out = p.plan(observe(velocity=(1.0, 0.0), peds=[(3.0, 0.0)]))
    lateral = out.path[np.argmin(np.abs(out.path[:, 0] - 3.0)), 1]
    assert sign * lateral > R_ROBOT + R_PED


def clearance_for(sigma: float) -> float:
    ped = np.array([3.0, 0.0])
    p = planner(risk_allocation="per_step")  # z = MPCConfig().z at every step (the joint one: test_mpc_risk.py)
    out = p.plan(observe(velocity=(1.2, 0.0), peds=[ped], forecast=static_forecast([ped], sigma)))
    assert out.stats["max_slack"] <= 1e-6
    return float(np.min(np.linalg.norm(out.path[1:] - ped, axis=1)))


def test_larger_covariance_gives_larger_clearance():
    z = MPCConfig().z
    small, large = clearance_for(0.05), clearance_for(0.4)
    base = R_ROBOT + R_PED + MARGIN
    assert small >= base + z * 0.05 - 1e-6
    assert large >= base + z * 0.4 - 1e-6
    assert large > small + 0.4


def test_halfspace_offset_is_the_chance_constraint_quantile():
    """On the half-space boundary, P(n^T (p - q) >= r) = 1 - eps exactly for q ~ N(mu, Sigma)."""
    path = np.array([[2.0, 1.0], [3.0, 1.5]])  # (H=2, 2)
    mean = np.array([[[0.0, 0.0], [0.5, 0.0]]])  # (K=1, H, 2)
    cov = np.array([[[[0.04, 0.01], [0.01, 0.09]], [[0.09, 0.0], [0.0, 0.16]]]])
    r, eps = 0.65, 0.1
    z = float(norm.ppf(1 - eps))
    n, b = pedestrian_halfspaces(path, mean, cov, np.array([r]), z, np.array([1.0, 0.0]), 0.0, -1.0)
    d = path - mean[0]
    np.testing.assert_allclose(n[0], d / np.linalg.norm(d, axis=1, keepdims=True))
    for t in range(2):
        nt = n[0, t]
        sd = math.sqrt(nt @ cov[0, t] @ nt)
        # a robot position on the boundary: n^T p = b
        prob = norm.cdf((b[0, t] - nt @ mean[0, t] - r) / sd)
        assert prob == pytest.approx(1 - eps, abs=1e-12)


def test_resampled_forecast_is_exact_for_constant_velocity():
    pos = np.array([[1.0, 2.0], [-3.0, 0.5]])
    vel = np.array([[0.8, -0.2], [0.0, 1.1]])
    fdt, steps = 0.4, 12  # 4.8 s forecast, resampled at 0.2 s for 6 s (past its end)
    t = fdt * np.arange(1, steps + 1)
    mean = pos[:, None] + t[None, :, None] * vel[:, None]
    cov = 0.3 * t[None, :, None, None] * np.eye(2)  # variance linear in time
    cov = np.broadcast_to(cov, (2, steps, 2, 2))
    m, c = resample_forecast(pos, mean, cov, fdt, 0.2, 30)
    tm = 0.2 * np.arange(1, 31)
    np.testing.assert_allclose(m, pos[:, None] + tm[None, :, None] * vel[:, None], atol=1e-12)
    np.testing.assert_allclose(c, np.broadcast_to(0.3 * tm[None, :, None, None] * np.eye(2), c.shape), atol=1e-12)


def test_more_pedestrians_than_slots_keeps_the_nearest():
    p = planner(max_pedestrians=3)
    peds = [(10.0, 5.0), (2.0, 1.0), (9.0, -5.0), (3.0, -1.0), (1.5, 0.8), (12.0, 6.0)]
    out = p.plan(observe(peds=peds))
    assert out.stats["num_pedestrians"] == 3
    assert out.status == "optimal"
    empty = p.plan(observe(time=1.0))
    assert empty.stats["num_pedestrians"] == 0


def test_overlapping_pedestrian_still_gives_finite_command_and_positive_slack():
    p = planner()
    out = p.plan(observe(velocity=(0.5, 0.0), peds=[(0.1, 0.05)]))
    assert out.status == "optimal"
    assert np.all(np.isfinite(out.velocity)) and np.all(np.isfinite(out.path))
    assert out.stats["max_slack"] > 0.1
    assert out.stats["fallback"] == 0.0


# -- walls -------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("wall, reaches_goal", [
    (((3.0, -1.0), (3.0, 1.0)), True),  # a short wall across the line: go around it
    (((3.0, -30.0), (3.0, 30.0)), False),  # a wall across the world: never through it
])
def test_wall_between_start_and_goal_is_never_crossed(wall, reaches_goal):
    walls = np.array([wall], dtype=float)
    goal = (6.0, 0.0)
    p = planner()
    need = R_ROBOT + WALL_HALF + MARGIN
    outputs = list(drive(p, 140, lambda pos, vel, t: observe(pos, vel, goal=goal, walls=walls, time=t)))
    executed = np.array([pos for pos, _, _ in outputs])
    for _, _, out in outputs:
        assert not segments_cross(out.path[:-1], out.path[1:], walls).any()
        if out.stats["max_slack"] <= 1e-6:
            assert segment_distances(out.path[1:], walls).min() >= need - 1e-6
    assert not segments_cross(executed[:-1], executed[1:], walls).any()
    assert np.all(executed[:, 0] < 3.0 - R_ROBOT) or reaches_goal
    assert (np.linalg.norm(executed[-1] - goal) < 0.3) == reaches_goal


# -- determinism, input checks -----------------------------------------------------------------------------------


def scripted_observations():
    peds = np.array([[3.0, 0.4], [5.0, -1.0], [2.0, -2.0]])
    vel = np.array([[-0.8, 0.0], [0.0, 0.6], [0.5, 0.5]])
    for k in range(8):
        t = 0.1 * k
        now = peds + t * vel
        steps = 0.2 * np.arange(1, 13)
        fc = GaussianForecast(mean=now[:, None] + steps[None, :, None] * vel[:, None],
                      cov=np.broadcast_to((0.01 + 0.05 * steps)[None, :, None, None] * np.eye(2), (3, 12, 2, 2)),
                      dt=0.2)
        yield observe(position=(0.12 * k, 0.0), velocity=(1.0, 0.0), peds=now, ped_velocities=vel, forecast=fc,
                      time=t)


def run_script(p: MPCPlanner):
    return [p.plan(obs) for obs in scripted_observations()]


def test_same_observations_give_identical_outputs():
    a, b = planner(), planner()
    first, second = run_script(a), run_script(b)
    a.reset(scenario(), seed=0)
    third = run_script(a)
    for x, y, w in zip(first, second, third, strict=True):
        for other in (y, w):
            assert np.array_equal(x.velocity, other.velocity)
            assert np.array_equal(x.path, other.path)
            assert x.status == other.status
            assert {k: v for k, v in x.stats.items() if k not in TIMING_KEYS} == \
                   {k: v for k, v in other.stats.items() if k not in TIMING_KEYS}


@pytest.mark.parametrize("field", ["mean", "cov"])
def test_nan_in_forecast_is_rejected_naming_the_field(field):
    fc = static_forecast([(3.0, 0.0), (5.0, 1.0)], 0.1)
    getattr(fc, field)[1, 4, 0] = np.nan
    with pytest.raises(ValueError, match=rf"forecast\.{field}.*pedestrians \[1\]"):
        planner().plan(observe(peds=[(3.0, 0.0), (5.0, 1.0)], forecast=fc))


def test_nan_in_observation_is_rejected_but_inactive_rows_are_ignored():
    p = planner()
    with pytest.raises(ValueError, match=r"robot\.position"):
        p.plan(observe(position=(np.nan, 0.0)))
    with pytest.raises(ValueError, match=r"pedestrians\.position"):
        p.plan(observe(peds=[(3.0, 0.0), (np.nan, 1.0)]))
    out = p.plan(observe(peds=[(3.0, 0.0), (np.nan, 1.0)], active=[True, False]))
    assert out.status == "optimal" and out.stats["num_pedestrians"] == 1


def test_forecast_of_the_wrong_shape_is_rejected():
    fc = static_forecast([(3.0, 0.0)], 0.1)
    with pytest.raises(ValueError, match=r"forecast\.mean must have shape \(2"):
        planner().plan(observe(peds=[(3.0, 0.0), (5.0, 0.0)], forecast=fc))


# -- solver failures ---------------------------------------------------------------------------------------------


def failing_solve(*args, **kwargs):
    raise RuntimeError("forced failure")


def test_primary_failure_falls_back_to_the_secondary_solver(monkeypatch):
    p = planner(direct=False)  # PIQP through cvxpy (the direct call: test_direct_piqp_failure_falls_back...)
    monkeypatch.setattr(p._program.problems["PIQP"], "solve", failing_solve)
    out = p.plan(observe(velocity=(1.0, 0.0), peds=[(3.0, 0.2)]))
    assert out.status == "optimal"
    assert out.stats["solver"] == 1.0 and out.stats["secondary"] == 1.0 and out.stats["fallback"] == 0.0
    assert "forced failure" in p.last_error


def test_all_solvers_failing_brakes_and_counts(monkeypatch):
    p = planner()
    for prob in p._program.problems.values():
        monkeypatch.setattr(prob, "solve", failing_solve)
    monkeypatch.setattr(p._direct, "solve", failing_solve)
    v0 = np.array([0.9, 0.6])
    speed0 = float(np.linalg.norm(v0))
    pos, vel = np.zeros(2), v0.copy()
    for k in range(3):
        out = p.plan(observe(position=pos, velocity=vel, time=0.1 * k))
        assert out.status == "fallback"
        assert out.stats["fallback"] == 1.0 and out.stats["fallback_count"] == k + 1
        v = np.asarray(out.velocity)
        assert np.linalg.norm(v) == pytest.approx(speed0 - A_MAX * 0.1 * (k + 1))  # max deceleration
        assert np.dot(v, v0) == pytest.approx(np.linalg.norm(v) * speed0)  # along the previous direction
        assert np.all(np.isfinite(out.path)) and out.path.shape == (p.config.horizon + 1, 2)
        pos, vel = pos + 0.1 * v, v
    monkeypatch.undo()
    recovered = p.plan(observe(position=pos, velocity=vel, time=0.3))
    assert recovered.status == "optimal" and recovered.stats["fallback_count"] == 3


def test_non_optimal_status_counts_as_failure(monkeypatch):
    p = planner(solvers=("PIQP",), direct=False)
    problem = p._program.problems["PIQP"]
    original = problem.solve

    def limited(*args, **kwargs):
        kwargs["max_iter"] = 1  # PIQP stops after one iteration: status user_limit
        return original(*args, **kwargs)

    monkeypatch.setattr(problem, "solve", limited)
    out = p.plan(observe(velocity=(1.0, 0.0), peds=[(2.0, 0.1)]))
    assert out.status == "fallback"
    assert out.stats["status_code"] != 0.0


def test_direct_piqp_failure_falls_back_to_the_secondary_solver(monkeypatch):
    p = planner()
    monkeypatch.setattr(p._direct, "solve", failing_solve)
    out = p.plan(observe(velocity=(1.0, 0.0), peds=[(3.0, 0.2)]))
    assert out.status == "optimal" and out.stats["solver"] == 1.0
    assert "forced failure" in p.last_error


@pytest.mark.parametrize("peds", [[(3.0, 0.4)], [(2.0, 0.1), (4.0, -0.5), (1.0, 1.0)], [(0.1, 0.05)]])
def test_the_direct_piqp_call_solves_the_same_problem_as_cvxpy(peds):
    """Same QP, two routes to PIQP: plans equal to solver tolerance over a few ticks (with slack in the last two)."""
    walls = [[[-1.0, -2.0], [9.0, -2.0]]]
    outs = []
    for direct in (True, False):
        p = planner(direct=direct)
        for k in range(5):
            out = p.plan(observe(velocity=(0.8, 0.1), peds=peds, forecast=static_forecast(peds, 0.2), time=0.1 * k,
                                 walls=walls))
        outs.append(out)
    assert outs[0].status == outs[1].status == "optimal"
    np.testing.assert_allclose(outs[0].path, outs[1].path, atol=1e-6)
    np.testing.assert_allclose(outs[0].velocity, outs[1].velocity, atol=1e-6)
    assert outs[0].stats["max_slack"] == pytest.approx(outs[1].stats["max_slack"], abs=1e-6)
