"""Planner conformance, over every registered planner: on canned observations (empty world, a pedestrian head-on
with and without a forecast, a crowd between walls, a robot already moving fast, the robot at its goal) a planner
returns finite commands within the robot's speed and acceleration limits, a finite path if any, and the same
answers for the same seed. Plus the social-force baseline's own behaviour."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mairl.types import GaussianForecast
from socnav.crowds import make_crowd
from socnav.episode import Observation, Outcome, PlanOutput, RobotState, WorldState
from socnav.metrics import compute_metrics
from socnav.planners import Planner, make_planner, planner_names
from socnav.rollout import run_episode
from socnav.scenario import PedestrianSpec, RobotSpec, Scenario, Wall, WorldSpec

DT = 0.1
ROBOT = RobotSpec(start=(0.0, 0.0), goal=(10.0, 0.0), max_speed=1.5, max_accel=1.0, preferred_speed=1.2)
CORRIDOR = (Wall("south", ((-5.0, -2.0), (15.0, -2.0)), closed=False),
            Wall("north", ((-5.0, 2.0), (15.0, 2.0)), closed=False))
SCENARIO = Scenario(robot=ROBOT, world=WorldSpec(bounds=(-5.0, 15.0, -5.0, 5.0), walls=CORRIDOR), dt=DT)


def observation(robot_p=(0.0, 0.0), robot_v=(0.0, 0.0), peds=(), ped_v=None, goal=(10.0, 0.0), tick=0,
                walls=True, forecast_steps: int = 0) -> Observation:
    """A canned observation; peds: positions of present pedestrians (plus one absent row holding garbage)."""
    pos = np.array(list(peds) + [(1e6, 1e6)], dtype=float).reshape(-1, 2)
    vel = np.zeros_like(pos) if ped_v is None else np.vstack([np.asarray(ped_v, dtype=float).reshape(-1, 2), [0, 0]])
    active = np.arange(pos.shape[0]) < len(peds)
    ws = WorldState(time=tick * DT, tick=tick, position=pos, velocity=vel, active=active,
                    radius=np.full(pos.shape[0], 0.25))
    fc = None
    if forecast_steps:
        tau = 0.4 * np.arange(1, forecast_steps + 1)
        mean = pos[:, None, :] + tau[None, :, None] * vel[:, None, :]
        cov = np.broadcast_to(np.eye(2) * (0.01 + 0.05 * tau)[:, None, None], (*mean.shape, 2)).copy()
        fc = GaussianForecast(mean=mean, cov=cov, dt=0.4)
    segs, _ = SCENARIO.world.wall_segments()
    return Observation(time=tick * DT, tick=tick, dt=DT, robot=RobotState(np.array(robot_p, float),
                       np.array(robot_v, float), ROBOT.radius), goal=np.array(goal, float), pedestrians=ws,
                       walls=segs if walls else np.zeros((0, 2, 2)), forecast=fc)


CANNED: dict[str, list[Observation]] = {
    "empty_world_at_rest": [observation(walls=False)],
    "pedestrian_head_on": [observation(robot_v=(1.0, 0.0), peds=[(3.0, 0.0)], ped_v=[(-1.2, 0.0)], tick=t)
                           for t in range(3)],
    "pedestrian_head_on_with_forecast": [observation(robot_v=(1.0, 0.0), peds=[(3.0, 0.0)], ped_v=[(-1.2, 0.0)],
                                                     tick=t, forecast_steps=12) for t in range(3)],
    "crowd_between_walls": [observation(robot_p=(2.0, 0.5), robot_v=(0.8, 0.3), tick=5, forecast_steps=12,
                                        peds=[(3.0, 1.2), (3.5, -0.8), (4.5, 0.3), (2.6, 0.5), (6.0, 0.0)],
                                        ped_v=[(-1.0, 0.0), (-1.2, 0.2), (0.0, 0.0), (1.0, 0.0), (-1.3, 0.0)])],
    "moving_fast_away_from_the_goal": [observation(robot_v=(-1.5, 0.0), peds=[(-2.0, 0.6)], ped_v=[(0.0, -1.0)])],
    "at_the_goal": [observation(robot_p=(10.0, 0.0), robot_v=(0.2, 0.0), goal=(10.0, 0.0))],
}


def plan_all(name: str, seed: int = 7) -> dict[str, list[PlanOutput]]:
    out = {}
    for case, observations in CANNED.items():
        planner = make_planner(name)
        planner.reset(SCENARIO, seed)
        out[case] = [planner.plan(o) for o in observations]
    return out


@pytest.mark.parametrize("name", planner_names())
def test_every_planner_returns_finite_commands_within_the_limits_and_is_deterministic(name: str) -> None:
    planner = make_planner(name)
    assert isinstance(planner, Planner)
    first, second = plan_all(name), plan_all(name)
    for case, outputs in first.items():
        for obs, out, again in zip(CANNED[case], outputs, second[case], strict=True):
            v = np.asarray(out.velocity, dtype=float)
            where = f"{name} on {case} tick {obs.tick}"
            assert v.shape == (2,) and np.all(np.isfinite(v)), where
            assert np.linalg.norm(v) <= ROBOT.max_speed + 1e-6, where
            assert np.linalg.norm(v - obs.robot.velocity) <= ROBOT.max_accel * DT + 1e-6, where
            if out.path is not None:
                path = np.asarray(out.path)
                assert path.ndim == 2 and path.shape[1] == 2 and np.all(np.isfinite(path)), where
            assert isinstance(out.status, str) and all(np.isfinite(float(x)) or np.isnan(float(x))
                                                       for x in out.stats.values()), where
            assert np.array_equal(v, np.asarray(again.velocity, dtype=float)), f"{where}: not deterministic"


def test_social_force_steers_around_a_slow_oncoming_pedestrian_that_goal_seek_drives_into() -> None:
    blocker = PedestrianSpec(start=(8.0, 0.3), goal=(-4.0, 0.3), preferred_speed=0.3)  # 0.3 m off the line
    s = dataclasses.replace(SCENARIO, pedestrians=(blocker,), duration=20.0,
                            world=WorldSpec(bounds=(-5.0, 15.0, -5.0, 5.0)))
    results = {}
    for name in ("goal_seek", "social_force"):
        ep = run_episode(s, make_planner(name), make_crowd("straight_line"), seed=0, planner_name=name)
        results[name] = (ep.outcome, compute_metrics(ep))
    assert results["goal_seek"][0] is Outcome.COLLISION
    outcome, m = results["social_force"]
    assert outcome is Outcome.SUCCESS and m["collisions"] == 0 and m["min_clearance_m"] > 0.1
    assert m["path_efficiency"] < 1.0  # it went around
