"""The baselines: `dwa` (the admissible velocity of largest score, hand-checked; stopping before contact), the CBF
safety filter `cbf+NAME` (h >= 0 for a standing obstacle, the nominal command when far away, exact 2-D QP) and
`orca` for the robot (lone robot at its preferred velocity, mirror symmetry, no contact with a standing person)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from socnav.crowds import make_crowd
from socnav.episode import Observation, PlanOutput, RobotState, WorldState
from socnav.planners import CBFConfig, CBFSafetyFilter, DWAConfig, DWAPlanner, make_planner, planner_names
from socnav.planners.cbf import solve_qp2
from socnav.planners.dwa import admissible, window_samples
from socnav.rollout import run_episode
from socnav.scenario import CrowdSpec, PedestrianSpec, RobotSpec, Scenario, WorldSpec

DT = 0.1
ROBOT = RobotSpec(start=(0.0, 0.0), goal=(10.0, 0.0), radius=0.3, max_speed=1.5, max_accel=1.0, preferred_speed=1.2)
SCENARIO = Scenario(robot=ROBOT, dt=DT, world=WorldSpec(bounds=(-5.0, 15.0, -5.0, 5.0)))


def observe(p=(0.0, 0.0), v=(0.0, 0.0), peds=(), ped_v=None, goal=(10.0, 0.0), t=0.0) -> Observation:
    pos = np.asarray(peds, dtype=float).reshape(-1, 2)
    vel = np.zeros_like(pos) if ped_v is None else np.asarray(ped_v, dtype=float).reshape(-1, 2)
    ws = WorldState(time=t, tick=int(round(t / DT)), position=pos, velocity=vel, active=np.ones(len(pos), bool),
                    radius=np.full(len(pos), 0.25))
    return Observation(time=t, tick=ws.tick, dt=DT, robot=RobotState(np.asarray(p, float), np.asarray(v, float), 0.3),
                       goal=np.asarray(goal, float), pedestrians=ws, walls=np.zeros((0, 2, 2)))


class Constant:
    """A nominal planner that always asks for the same velocity."""

    def __init__(self, v) -> None:  # noqa: ANN001
        self.v = np.asarray(v, dtype=float)

    def reset(self, scenario: Scenario, seed: int) -> None:
        pass

    def plan(self, observation: Observation) -> PlanOutput:
        return PlanOutput(velocity=self.v.copy())


# -- registry ----------------------------------------------------------------------------------------------------


def test_every_builtin_planner_has_a_cbf_twin_and_the_syntax_is_not_a_plugin() -> None:
    names = set(planner_names())
    assert {"dwa", "orca", "mpc", "cbf+mpc", "cbf+dwa", "cbf+orca", "cbf+goal_seek"} <= names
    assert isinstance(make_planner("cbf+mpc"), CBFSafetyFilter)
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("cbf+nope")


# -- DWA ---------------------------------------------------------------------------------------------------------


def test_dwa_from_rest_in_free_space_takes_the_window_point_straight_at_the_goal() -> None:
    # progress and speed are both largest at v0 + a dt e_goal; the clearance term is the same for all candidates
    p = DWAPlanner()
    p.reset(SCENARIO, 0)
    out = p.plan(observe(goal=(10.0, 5.0)))
    e = np.array([10.0, 5.0]) / np.hypot(10.0, 5.0)
    np.testing.assert_allclose(out.velocity, ROBOT.max_accel * DT * e, atol=1e-12)


def test_dwa_picks_the_admissible_candidate_of_largest_hand_computed_score() -> None:
    # a wall of standing pedestrians 0.37 m ahead of the robot's surface, the robot moving at 1 m/s toward them:
    # only slowing down (0.9 m/s: contact at 0.41 s, first checked at 0.5 s, 0.45 m free >= 0.81 / 2) can stop in
    # time; 1.1 m/s (0.44 m free < 1.21 / 2), 1.0 m/s and the sideways ones (0.40 m free) cannot
    cfg = DWAConfig(rings=1, headings=4)
    p = DWAPlanner(cfg)
    p.reset(SCENARIO, 0)
    gap = 0.37
    peds = [(gap + 0.3 + 0.25, y) for y in np.arange(-3.0, 3.01, 0.5)]  # touching discs: a wall of people
    obs = observe(v=(1.0, 0.0), peds=peds)
    cand = window_samples(np.array([1.0, 0.0]), np.array([1.0, 0.0]), 0.1, 1.5, 1, 4)
    # the candidates: v0, then v0 + 0.1 (cos, sin) of 0, 90, 180, 270 degrees
    np.testing.assert_allclose(cand, [[1.0, 0.0], [1.1, 0.0], [1.0, 0.1], [0.9, 0.0], [1.0, -0.1]], atol=1e-12)
    score, ok, gap_min = p.scores(obs, cand, np.asarray(obs.goal))
    horizon = cfg.horizon
    for k, v in enumerate(cand):
        t_hit = gap / v[0]  # contact with the row (the y drift before it, <= 0.04 m, moves no step boundary)
        steps = cfg.step * np.arange(1, int(round(horizon / cfg.step)) + 1)
        first = steps[np.argmax(steps >= t_hit - 1e-9)]
        d_free = np.hypot(*v) * first
        assert ok[k] == (v @ v <= 2.0 * ROBOT.max_accel * d_free), k
        progress = (10.0 - np.hypot(10.0 - horizon * v[0], horizon * v[1])) / (1.5 * horizon)
        expected = cfg.w_goal * progress + cfg.w_speed * np.hypot(*v) / 1.5  # gap_min < 0: no clearance credit
        assert gap_min[k] < 0.0 and score[k] == pytest.approx(expected, abs=1e-12)
    out = p.plan(obs)
    best = int(np.argmax(np.where(ok, score, -np.inf)))
    np.testing.assert_allclose(out.velocity, cand[best], atol=1e-12)
    assert ok.tolist() == [False, False, False, True, False]  # only braking is admissible: it is chosen
    assert admissible(np.zeros((1, 2)), np.full((1, 3), 0.5), np.array([0.0, 0.1, 0.2]), 1.0).all()


def test_dwa_stops_before_a_standing_pedestrian_on_its_line() -> None:
    ped = PedestrianSpec(start=(5.0, 0.0), goal=(5.0, 0.0), stay_until=1e9)
    s = dataclasses.replace(SCENARIO, pedestrians=(ped,), duration=20.0, crowd=CrowdSpec(model="straight_line"))
    ep = run_episode(s, make_planner("dwa"), make_crowd("straight_line"), 0)
    present = ep.ped_active[:, 0]
    gap = np.linalg.norm(ep.robot_states[present, :2] - ep.ped_states[present, 0, :2], axis=1) - 0.55
    assert gap.min() > 0.0  # never touches, goes around or waits


# -- CBF ---------------------------------------------------------------------------------------------------------


def test_cbf_keeps_h_nonnegative_for_a_standing_obstacle_driven_at_head_on() -> None:
    cfg = CBFConfig(alpha=2.0, margin=0.05)
    f = CBFSafetyFilter(Constant((1.2, 0.0)), cfg)
    f.reset(SCENARIO, 0)
    q = np.array([3.0, 0.0])
    d = 0.3 + 0.25 + cfg.margin
    p, v = np.zeros(2), np.zeros(2)
    hs = []
    for k in range(80):  # the robot moves exactly at the filtered velocity
        out = f.plan(observe(p=p, v=v, peds=[q], t=k * DT))
        v = np.asarray(out.velocity)
        p = p + DT * v
        hs.append(float(np.sum((p - q) ** 2) - d * d))
    hs = np.array(hs)
    assert hs.min() >= 0.0
    h0 = float(np.sum(q**2) - d * d)
    k = np.arange(1, hs.size + 1)
    assert np.all(hs >= (1.0 - cfg.alpha * DT) ** k * h0 - 1e-12)  # the discrete-time decay bound
    assert p[0] > 2.0  # it does approach (the barrier, not a stop at the start)


def test_cbf_returns_the_nominal_command_exactly_when_nothing_is_near() -> None:
    f = CBFSafetyFilter(Constant((0.7, -0.3)))
    f.reset(SCENARIO, 0)
    out = f.plan(observe(v=(0.7, -0.3), peds=[(40.0, 40.0)], ped_v=[(-1.0, 0.0)]))
    assert np.array_equal(out.velocity, np.array([0.7, -0.3]))
    assert out.stats["cbf_correction"] == 0.0


def test_the_2d_qp_is_the_projection_onto_the_feasible_polygon() -> None:
    # min |v - (1, 1)|^2 s.t. v_x <= 0.5, v_y <= 0.2  ->  (0.5, 0.2), both active
    a = np.array([[-1.0, 0.0], [0.0, -1.0]])
    b = np.array([-0.5, -0.2])
    v, ok = solve_qp2(np.array([1.0, 1.0]), a, b)
    assert ok and np.allclose(v, [0.5, 0.2])
    # one half-plane x + y >= 2 from the origin: the projection (1, 1)
    v, ok = solve_qp2(np.zeros(2), np.array([[1.0, 1.0]]), np.array([2.0]))
    assert ok and np.allclose(v, [1.0, 1.0])


# -- ORCA --------------------------------------------------------------------------------------------------------


def test_a_lone_orca_robot_accelerates_toward_its_goal_at_the_limit() -> None:
    p = make_planner("orca")
    p.reset(SCENARIO, 0)
    out = p.plan(observe(v=(1.2, 0.0)))
    np.testing.assert_allclose(out.velocity, [1.2, 0.0], atol=1e-12)  # the preferred velocity exactly
    out = p.plan(observe())
    np.testing.assert_allclose(out.velocity, [0.1, 0.0], atol=1e-12)  # from rest: a_max dt toward it


def test_orca_is_mirror_symmetric() -> None:
    p = make_planner("orca")
    p.reset(SCENARIO, 0)
    up = p.plan(observe(v=(1.0, 0.0), peds=[(2.0, 0.3)], ped_v=[(-1.0, 0.0)])).velocity
    down = p.plan(observe(v=(1.0, 0.0), peds=[(2.0, -0.3)], ped_v=[(-1.0, 0.0)])).velocity
    np.testing.assert_allclose(up, down * np.array([1.0, -1.0]), atol=1e-12)
    assert up[1] < 0.0  # away from the pedestrian


def test_orca_passes_a_standing_pedestrian_without_contact() -> None:
    ped = PedestrianSpec(start=(5.0, 0.1), goal=(5.0, 0.1), stay_until=1e9)
    s = dataclasses.replace(SCENARIO, pedestrians=(ped,), duration=20.0, crowd=CrowdSpec(model="straight_line"))
    ep = run_episode(s, make_planner("orca"), make_crowd("straight_line"), 0)
    assert ep.outcome == "success"
    present = ep.ped_active[:, 0]
    gap = np.linalg.norm(ep.robot_states[present, :2] - ep.ped_states[present, 0, :2], axis=1) - 0.55
    assert gap.min() > 0.0
