"""Crowd models: social force walks at v_pref and avoids others, the robot (per its visibility) and walls;
straight_line is straight and non-reactive; replay follows the recorded tracks;
the registry rejects unknown and duplicate names."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from socnav.crowds import (
    CrowdModel,
    ReplayCrowd,
    RouteFollower,
    SocialForceCrowd,
    StraightLineCrowd,
    crowd_names,
    make_crowd,
    register_crowd,
    social_force_acceleration,
)
from socnav.episode import Episode, RobotState
from socnav.planners import make_planner
from socnav.rollout import Parked, run_episode
from socnav.scenario import (
    CrowdSpec,
    PedestrianSpec,
    RobotSpec,
    Scenario,
    SocialForceParams,
    Wall,
    WorldSpec,
    load_scenario,
    resolve_data_dir,
)

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def plaza(*peds: PedestrianSpec, robot_at: tuple[float, float] = (0.0, -40.0), visibility: float = 1.0,
          walls: tuple[Wall, ...] = (), duration: float = 20.0) -> Scenario:
    return Scenario(robot=RobotSpec(start=robot_at, goal=(0.0, -45.0)),
                    world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0), walls=walls), pedestrians=peds,
                    duration=duration, crowd=CrowdSpec(robot_visibility=visibility))


def two_pedestrians_head_on(offset: float) -> Scenario:
    """Walking towards each other along x, their lanes `offset` m apart."""
    return plaza(PedestrianSpec(start=(-5.0, offset / 2), goal=(5.0, offset / 2)),
                 PedestrianSpec(start=(5.0, -offset / 2), goal=(-5.0, -offset / 2)))


def run(scenario: Scenario, crowd: str) -> Episode:
    return run_episode(scenario, Parked(), make_crowd(crowd), seed=0)


def pair_gap(ep: Episode, i: int, j: int) -> np.ndarray:
    both = ep.ped_active[:, i] & ep.ped_active[:, j]
    d = np.linalg.norm(ep.ped_states[both, i, :2] - ep.ped_states[both, j, :2], axis=1)
    return d - ep.ped_radius[i] - ep.ped_radius[j]


def left_at(ep: Episode, i: int) -> float:
    """Time pedestrian i left the world at its goal."""
    gone = np.flatnonzero(~ep.ped_active[:, i] & (np.arange(ep.time.size) > ep.ped_spawn_tick[i]))
    return float(ep.time[gone[0]])


def test_social_force_lone_pedestrian_reaches_its_goal_at_its_preferred_speed() -> None:
    ep = run(plaza(PedestrianSpec(start=(-8.0, 0.0), goal=(8.0, 0.0), preferred_speed=1.3)), "social_force")
    speed = np.linalg.norm(ep.ped_states[:, 0, 2:], axis=1)
    t = left_at(ep, 0)
    # 16 m less the 0.5 m goal tolerance at 1.3 m/s, plus the relaxation lag tau = 0.5 s of the start
    assert t == pytest.approx(15.5 / 1.3 + 0.5, abs=0.25)
    cruise = (ep.time > 2.0) & (ep.time < t - 1.0)
    assert np.allclose(speed[cruise], 1.3, rtol=0.01)
    assert np.abs(ep.ped_states[ep.ped_active[:, 0], 0, 1]).max() < 1e-9  # straight line


@pytest.mark.parametrize("offset", [0.05, 0.2, 0.5])
def test_social_force_two_head_on_pedestrians_pass_without_collision(offset: float) -> None:
    ep = run(two_pedestrians_head_on(offset), "social_force")
    assert pair_gap(ep, 0, 1).min() > 0.02
    assert ep.contacts.count == 0
    assert not ep.ped_active[-1].any()  # both arrived and left
    # they passed: the one walking east ends east of the other
    assert ep.ped_states[-1, 0, 0] > ep.ped_states[-1, 1, 0]


def test_social_force_pedestrians_avoid_a_visible_robot_and_ignore_an_invisible_one() -> None:
    walker = PedestrianSpec(start=(-6.0, 0.0), goal=(6.0, 0.0))
    seen = run(plaza(walker, robot_at=(0.0, 0.6), visibility=1.0), "social_force")
    unseen = run(plaza(walker, robot_at=(0.0, 0.6), visibility=0.0), "social_force")

    def clearance(ep: Episode) -> float:
        on = ep.ped_active[:, 0]
        d = np.linalg.norm(ep.ped_states[on, 0, :2] - ep.robot_states[on, :2], axis=1)
        return float(d.min() - ep.ped_radius[0] - ep.robot_radius)

    assert clearance(seen) > 0.1
    assert clearance(unseen) == pytest.approx(0.05, abs=0.01)  # straight past at 0.6 m: 0.6 - 0.25 - 0.3
    assert seen.contacts.count == 0


def test_social_force_keeps_pedestrians_off_a_wall_along_their_path() -> None:
    wall = Wall(name="fence", points=((-10.0, 0.4), (10.0, 0.4)), closed=False)
    ep = run(plaza(PedestrianSpec(start=(-6.0, 0.0), goal=(6.0, 0.0)), walls=(wall,)), "social_force")
    on = ep.ped_active[:, 0]
    assert ep.ped_states[on, 0, 1].max() < 0.4 - 0.05 - 0.25  # never touches the fence
    assert ep.contacts.count == 0
    assert not ep.ped_active[-1, 0]


def test_social_force_interaction_kernel_is_symmetric_for_isotropic_pedestrians() -> None:
    rng = np.random.default_rng(0)
    n = 6
    pos, vel = rng.uniform(-3, 3, (n, 2)), np.zeros((n, 2))
    radius = rng.uniform(0.2, 0.3, n)
    params = SocialForceParams(anisotropy=1.0, tau=1e15)  # no goal term
    far_robot = RobotState(position=np.array([1e3, 1e3]), velocity=np.zeros(2), radius=0.3)
    acc = social_force_acceleration(pos, vel, radius, np.ones(n, dtype=bool), pos + 1.0, np.ones(n),
                                    np.zeros((0, 2, 2)), far_robot, 0.0, params)
    assert np.allclose(acc.sum(axis=0), 0.0, atol=1e-9)  # pairwise forces cancel (Newton's third law)
    # two discs alone: magnitude A exp(-d / B) along the line of centres, d the surface distance
    p2 = np.array([[0.0, 0.0], [1.0, 0.0]])
    a2 = social_force_acceleration(p2, np.zeros((2, 2)), np.array([0.25, 0.25]), np.ones(2, dtype=bool),
                                   p2 + 1.0, np.ones(2), np.zeros((0, 2, 2)), far_robot, 0.0, params)
    assert np.allclose(a2[0], [-params.ped_strength * np.exp(-0.5 / params.ped_range), 0.0])
    # inactive pedestrians exert nothing and feel nothing
    a3 = social_force_acceleration(p2, np.zeros((2, 2)), np.array([0.25, 0.25]), np.array([True, False]),
                                   p2 + 1.0, np.ones(2), np.zeros((0, 2, 2)), far_robot, 0.0, params)
    assert np.allclose(a3, 0.0)


def test_cv_walks_a_straight_line_at_v_pref_and_does_not_react() -> None:
    walker = PedestrianSpec(start=(-6.0, 0.0), goal=(6.0, 3.0), preferred_speed=1.25)
    other = PedestrianSpec(start=(0.0, 2.0), goal=(0.0, -6.0))  # crosses its path, but not at the same time
    ep = run(plaza(walker, other, robot_at=(0.0, 2.2)), "straight_line")
    on = ep.ped_active[:, 0]
    p = ep.ped_states[on, 0, :2]
    direction = np.array([12.0, 3.0]) / np.hypot(12.0, 3.0)
    off_line = (p - [-6.0, 0.0]) @ np.array([-direction[1], direction[0]])
    assert np.abs(off_line).max() < 1e-9
    speed = np.linalg.norm(ep.ped_states[on, 0, 2:], axis=1)
    assert np.allclose(speed[3:-1], 1.25)  # after the 5 m/s^2 physics acceleration limit


def test_route_follower_turns_at_a_waypoint_once_reached_or_passed() -> None:
    route = np.array([[[0.0, 0.0], [5.0, 0.0], [5.0, 5.0]]])
    f = RouteFollower(route, radius=0.5)
    assert np.allclose(f.targets(np.array([[1.0, 0.0]])), [[5.0, 0.0]])
    assert np.allclose(f.targets(np.array([[4.6, 0.1]])), [[5.0, 5.0]])  # within the radius
    g = RouteFollower(route, radius=0.5)
    assert np.allclose(g.targets(np.array([[5.2, -1.5]])), [[5.0, 5.0]])  # pushed past it, 1.5 m away
    assert np.allclose(g.targets(np.array([[9.0, 9.0]])), [[5.0, 5.0]])  # stays on the goal


def test_pedestrians_with_waypoints_turn_the_corner_without_touching_the_building() -> None:
    s = load_scenario(SCENARIOS / "intersection_wes.toml")
    turner = PedestrianSpec(start=(-19.0, 6.5), via=((-8.5, 6.5),), goal=(-8.5, 14.5))
    s = dataclasses.replace(s, flows=(), pedestrians=(turner,), duration=25.0)
    for crowd in ("social_force", "straight_line"):
        ep = run_episode(s, Parked(), make_crowd(crowd), seed=0)
        assert not ep.ped_active[-1, 0], crowd  # reached the north arm
        assert not np.any(ep.contacts.b == -2), crowd


def test_replay_follows_the_recorded_tracks() -> None:
    s = load_scenario(SCENARIOS / "replay_speedway_dense.toml")
    assert s.replay is not None
    if not (resolve_data_dir() / s.replay.file).is_file():
        pytest.skip(f"Speedway data not found under {resolve_data_dir()} (set SOCNAV_DATA)")
    s = dataclasses.replace(s, duration=10.0, robot=dataclasses.replace(s.robot, start=(19.0, 14.0)))
    crowd = ReplayCrowd()
    ep = run_episode(s, Parked(), crowd, seed=0)
    recorded = np.array([crowd.recorded_position(t)[0] for t in ep.time])  # (T+1, N, 2)
    inside = np.array([crowd.recorded_position(t)[1] for t in ep.time])
    on = ep.ped_active & inside
    err = np.linalg.norm(ep.ped_states[..., :2] - recorded, axis=-1)[on]
    assert on.sum() > 1000
    assert np.median(err) < 0.01  # tracks followed to the centimetre, except where discs touch
    assert np.percentile(err, 95) < 0.3


def test_registry_lists_baselines_and_rejects_unknown_and_duplicate_names() -> None:
    assert {"social_force", "straight_line", "replay"} <= set(crowd_names())
    for name in ("social_force", "straight_line", "replay"):
        assert isinstance(make_crowd(name), CrowdModel)
    assert isinstance(make_crowd("social_force"), SocialForceCrowd)
    assert isinstance(make_crowd("straight_line"), StraightLineCrowd)
    with pytest.raises(ValueError, match="unknown crowd model 'nope' .*registered: .*straight_line"):
        make_crowd("nope")
    with pytest.raises(ValueError, match="already registered"):
        register_crowd("straight_line", StraightLineCrowd)


def test_replay_crowd_refuses_a_scenario_without_a_replay_window() -> None:
    s = load_scenario(SCENARIOS / "corridor.toml")
    with pytest.raises(ValueError, match="crowd 'replay' needs a scenario with \\[replay\\]"):
        run_episode(s, make_planner("goal_seek"), make_crowd("replay"), seed=0)
