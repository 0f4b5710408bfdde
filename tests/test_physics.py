"""The pymunk world: commanded velocities integrate exactly, contacts resolve (no passing through walls or each
other), and each touch is recorded once with the right pair, time and impulse."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from socnav.crowds import make_crowd
from socnav.episode import ROBOT, WALL
from socnav.geometry import point_in_polygon, point_segment_distance
from socnav.physics import World, clip_velocity
from socnav.planners import make_planner
from socnav.rollout import run_episode
from socnav.scenario import (
    CrowdSpec,
    RobotSpec,
    Scenario,
    Wall,
    WorldSpec,
    load_scenario,
)

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
R = 0.25


def empty_world_scenario(walls: tuple[Wall, ...] = ()) -> Scenario:
    """No flows; the robot parked far away; pedestrian limits high enough not to interfere."""
    return Scenario(robot=RobotSpec(start=(0.0, -40.0), goal=(0.0, -45.0)),
                    world=WorldSpec(bounds=(-50.0, 50.0, -50.0, 50.0), walls=walls),
                    crowd=CrowdSpec(max_speed=10.0, max_accel=1e6), dt=0.1, duration=10.0)


def drive(world: World, velocities: np.ndarray, ticks: int) -> np.ndarray:
    """Command constant pedestrian velocities (N, 2) for `ticks` ticks; return positions (ticks + 1, N, 2)."""
    out = [world.state()[0].position]
    for _ in range(ticks):
        world.command(velocities, np.zeros(2))
        world.step()
        out.append(world.state()[0].position)
    return np.array(out)


def test_a_body_commanded_at_1_m_per_s_for_2_s_travels_2_m() -> None:
    world = World(empty_world_scenario(), np.array([R]))
    world.spawn(0, np.array([0.0, 0.0]))
    path = drive(world, np.array([[1.0, 0.0]]), ticks=20)
    assert path[-1, 0, 0] == pytest.approx(2.0, abs=1e-9)
    assert path[-1, 0, 1] == pytest.approx(0.0, abs=1e-12)
    assert world.time == pytest.approx(2.0)


def test_commands_are_clipped_to_speed_and_acceleration_limits() -> None:
    v = clip_velocity(np.array([[3.0, 0.0], [0.0, 0.5]]), np.zeros((2, 2)), np.array([2.0, 2.0]),
                      np.array([100.0, 1.0]), dt=0.1)
    assert np.allclose(v, [[2.0, 0.0], [0.0, 0.1]])  # speed cap; acceleration cap 1 m/s^2 x 0.1 s


def test_a_disc_driven_into_a_wall_never_passes_through_it() -> None:
    wall = Wall(name="fence", points=((1.0, -5.0), (1.0, 5.0)), closed=False)
    s = empty_world_scenario((wall,))
    world = World(s, np.array([R]))
    world.spawn(0, np.array([0.0, 0.0]))
    path = drive(world, np.array([[2.0, 0.0]]), ticks=30)  # 6 m of commanded travel into a wall 1 m away
    face = 1.0 - s.physics.wall_radius - R
    assert path[:, 0, 0].max() < face + 0.03  # at most a few cm of penetration, never through
    assert path[-1, 0, 0] == pytest.approx(face, abs=0.03)
    contacts = world.contacts()
    assert contacts.count == 1 and contacts.a[0] == 0 and contacts.b[0] == WALL and contacts.wall[0] == 0


def test_two_pedestrians_driven_into_each_other_head_on_never_overlap_by_more_than_2_cm() -> None:
    world = World(empty_world_scenario(), np.array([R, R]))
    world.spawn(0, np.array([-1.0, 0.0]))
    world.spawn(1, np.array([1.0, 0.0]))
    path = drive(world, np.array([[1.3, 0.0], [-1.3, 0.0]]), ticks=40)
    gap = np.linalg.norm(path[:, 0] - path[:, 1], axis=1) - 2 * R
    assert gap.min() > -0.02
    assert path[-1, 0, 0] < path[-1, 1, 0]  # still in order: nobody passed through


def test_contacts_are_recorded_once_per_touch_with_pair_time_and_impulse() -> None:
    world = World(empty_world_scenario(), np.array([R, R]))
    world.spawn(0, np.array([-1.0, 0.0]))
    world.spawn(1, np.array([1.0, 0.0]))
    # 1.5 m gap closing at 2 m/s: touch at t = 0.75 s; pushing on for a while is still the same touch
    drive(world, np.array([[1.0, 0.0], [-1.0, 0.0]]), ticks=15)
    drive(world, np.array([[-1.0, 0.0], [1.0, 0.0]]), ticks=5)  # apart: a ~1 m gap at t = 2.0 s
    p = world.state()[0].position
    again = 2.0 + (np.linalg.norm(p[1] - p[0]) - 2 * R) / 2.0
    drive(world, np.array([[1.0, 0.0], [-1.0, 0.0]]), ticks=10)  # touch again after ~0.5 s
    c = world.contacts()
    assert c.count == 2
    assert c.a.tolist() == [0, 0] and c.b.tolist() == [1, 1]
    h = world.dt / world.substeps
    assert 0.75 <= c.time[0] <= 0.75 + h + 1e-9
    assert again <= c.time[1] <= again + h + 1e-9
    assert np.array_equal(c.tick, np.floor(c.time / world.dt - 1e-9).astype(int))  # tick k covers (k dt, (k+1) dt]
    # first-substep impulse of a perfectly inelastic head-on touch: reduced mass 35 kg x closing speed 2 m/s
    assert np.allclose(c.impulse, 70.0, rtol=0.05)


def test_despawned_pedestrians_leave_the_space_and_keep_their_last_position() -> None:
    world = World(empty_world_scenario(), np.array([R, R]))
    world.spawn(0, np.array([0.0, 0.0]))
    world.spawn(1, np.array([0.3, 0.0]))  # overlapping on purpose: pushed apart while both are present
    drive(world, np.zeros((2, 2)), ticks=5)
    world.despawn(1)
    last = world.state()[0].position[1].copy()
    drive(world, np.array([[1.0, 0.0], [5.0, 0.0]]), ticks=5)
    ws, _ = world.state()
    assert ws.active.tolist() == [True, False]
    assert np.array_equal(ws.position[1], last) and np.array_equal(ws.velocity[1], [0.0, 0.0])
    assert ws.position[0, 0] > 0.4  # walked through where pedestrian 1 was


def test_robot_is_a_dynamic_disc_that_pedestrians_cannot_pass_through() -> None:
    s = dataclasses.replace(empty_world_scenario(), robot=RobotSpec(start=(1.0, 0.0), goal=(5.0, 5.0)))
    world = World(s, np.array([R]))
    world.spawn(0, np.array([0.0, 0.0]))
    path = drive(world, np.array([[1.0, 0.0]]), ticks=20)
    _, rs = world.state()
    gap = np.linalg.norm(path[:, 0] - rs.position) - R - s.robot.radius
    assert gap.min() > -0.03 and path[-1, 0, 0] < rs.position[0]
    c = world.contacts()
    assert c.count == 1 and (c.a[0], c.b[0]) == (0, ROBOT)


def test_no_pedestrian_passes_through_a_wall_or_another_in_a_dense_social_force_episode() -> None:
    s = load_scenario(SCENARIOS / "intersection_dense.toml")
    s = dataclasses.replace(s, duration=25.0, robot=dataclasses.replace(s.robot, goal=(-6.0, 14.5)))
    ep = run_episode(s, make_planner("goal_seek"), make_crowd("social_force"), seed=3)
    assert ep.ped_active.sum(axis=1).max() >= 25
    worst_pair, worst_wall = np.inf, np.inf
    polygons = [np.asarray(w.points) for w in s.world.walls]
    for k in range(ep.time.shape[0]):
        idx = np.flatnonzero(ep.ped_active[k])
        p, r = ep.ped_states[k, idx, :2], ep.ped_radius[idx]
        gap = np.linalg.norm(p[:, None] - p[None], axis=-1) - r[:, None] - r[None]  # (A, A)
        gap[np.eye(idx.size, dtype=bool)] = np.inf
        worst_pair = min(worst_pair, gap.min(initial=np.inf))
        d, _ = point_segment_distance(p, ep.walls)
        worst_wall = min(worst_wall, (d.min(axis=1) - r).min(initial=np.inf) - s.physics.wall_radius)
        for q in p:
            assert not any(point_in_polygon(q, poly) for poly in polygons)
    assert worst_pair > -0.03, worst_pair
    assert worst_wall > -0.03, worst_wall
