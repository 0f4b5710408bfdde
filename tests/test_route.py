"""The global route (socnav.route): a 90-degree turn out of a narrow street, a dead end, an enclosed goal (a clear
error), an open square, a re-plan around a blocked passage, and the mpc following it in closed loop (the turn,
and francis/blind_corner, where the local detour used to time out)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from socnav.crowds import make_crowd
from socnav.geometry import segment_distances
from socnav.planners import make_planner
from socnav.rollout import run_episode
from socnav.route import NoRouteError, RouteFollower, plan_route, route_length, visible
from socnav.scenario import CrowdSpec, RobotSpec, Scenario, WorldSpec, load_scenario
from socnav.scenario.schema import Wall

CLEARANCE = 0.45  # robot radius 0.3 + wall half-thickness 0.05 + margin 0.1
REPO = Path(__file__).resolve().parents[1]


def segs(*polylines, closed=False) -> np.ndarray:
    out = []
    for pts in polylines:
        p = np.asarray(pts, dtype=float)
        q = np.roll(p, -1, axis=0) if closed else p[1:]
        out.append(np.stack([p if closed else p[:-1], q], axis=1))
    return np.concatenate(out, axis=0)


def route_clearance(route: np.ndarray, walls: np.ndarray) -> float:
    pts = np.concatenate([np.linspace(a, b, 200) for a, b in zip(route[:-1], route[1:], strict=True)])
    return float(segment_distances(pts, walls).min())


# A narrow street (2 m wide, y in [-1, 1]) from the west ends in a north-south street (x in [1, 5]); the goal is
# south: a 90-degree right turn around the corner (1, -1).
TURN = segs([[-10.0, 1.0], [5.0, 1.0]], [[-10.0, -1.0], [1.0, -1.0], [1.0, -10.0]], [[5.0, 1.0], [5.0, -10.0]])
TURN_START, TURN_GOAL, CORNER = np.array([-8.0, 0.0]), np.array([3.0, -8.0]), np.array([1.0, -1.0])


def test_a_right_turn_out_of_a_narrow_street_hugs_the_corner_at_the_clearance_and_is_nearly_taut() -> None:
    route = plan_route(TURN_START, TURN_GOAL, TURN, CLEARANCE)
    assert np.allclose(route[0], TURN_START) and np.allclose(route[-1], TURN_GOAL)
    assert route_clearance(route, TURN) >= CLEARANCE - 1e-9
    # the shortest path passing the corner on the outside is at least the taut string through the corner point;
    # a route keeping the clearance plus the string-pulling margin (0.2 m) and a cell is at most the one through
    # the corner pushed out diagonally by that distance
    taut = np.linalg.norm(CORNER - TURN_START) + np.linalg.norm(TURN_GOAL - CORNER)
    out = CORNER + (CLEARANCE + 0.2 + 2 * 0.2) * np.array([1.0, 1.0]) / np.sqrt(2.0)
    loose = np.linalg.norm(out - TURN_START) + np.linalg.norm(TURN_GOAL - out)
    assert taut <= route_length(route) <= loose
    assert route.shape[0] <= 5  # string pulling leaves a few vertices, not a staircase of cells


def test_a_dead_end_is_left_the_way_it_was_entered_and_the_block_rounded() -> None:
    # a cul-de-sac open to the west (x in [0, 6], y in [-1, 1]); the goal is east of its closed end
    walls = segs([[0.0, 1.0], [6.0, 1.0], [6.0, -1.0], [0.0, -1.0]])
    start, goal = np.array([5.0, 0.0]), np.array([9.0, 0.0])
    route = plan_route(start, goal, walls, CLEARANCE)
    assert route_clearance(route, walls) >= CLEARANCE - 1e-9
    assert route[:, 0].min() < 0.0 - CLEARANCE + 1e-9  # out of the street's mouth first
    assert np.abs(route[:, 1]).max() > 1.0 + CLEARANCE - 1e-9  # then around the block
    for a, b in zip(route[:-1], route[1:], strict=True):
        assert visible(a, b, walls, CLEARANCE - 1e-9)


def test_an_enclosed_goal_and_a_too_narrow_gap_are_one_line_errors() -> None:
    box = segs([[2.0, -2.0], [6.0, -2.0], [6.0, 2.0], [2.0, 2.0]], closed=True)
    with pytest.raises(NoRouteError, match="no free path .* keeping 0.450 m"):
        plan_route(np.array([-3.0, 0.0]), np.array([4.0, 0.0]), box, CLEARANCE)
    # a 0.8 m door (narrower than 2 x 0.45 m) in the same box
    door = segs([[4.4, 2.0], [6.0, 2.0], [6.0, -2.0], [2.0, -2.0], [2.0, 2.0], [3.6, 2.0]])
    with pytest.raises(NoRouteError, match="no free path"):
        plan_route(np.array([4.0, 5.0]), np.array([4.0, 0.0]), door, CLEARANCE)
    wide = segs([[5.0, 2.0], [6.0, 2.0], [6.0, -2.0], [2.0, -2.0], [2.0, 2.0], [3.0, 2.0]])  # a 2 m door
    route = plan_route(np.array([4.0, 5.0]), np.array([4.0, 0.0]), wide, CLEARANCE)
    assert route_clearance(route, wide) >= CLEARANCE - 1e-9


def test_an_open_square_is_the_straight_segment() -> None:
    start, goal = np.array([-4.0, -3.0]), np.array([5.0, 2.0])
    assert np.array_equal(plan_route(start, goal, np.zeros((0, 2, 2)), CLEARANCE), np.stack([start, goal]))
    room = segs([[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]], closed=True)  # walls far away
    assert np.array_equal(plan_route(start, goal, room, CLEARANCE), np.stack([start, goal]))


def test_a_blocked_passage_is_replanned_through_the_other_one() -> None:
    # a wall across x = 0 with two doors: y in [-1, 1] (on the straight line) and y in [5, 7]
    walls = segs([[0.0, -10.0], [0.0, -1.0]], [[0.0, 1.0], [0.0, 5.0]], [[0.0, 7.0], [0.0, 10.0]])
    start, goal = np.array([-5.0, 0.0]), np.array([5.0, 0.0])
    follower = RouteFollower(CLEARANCE)
    direct = follower.waypoints(start, goal, walls)
    assert np.abs(direct[:, 1]).max() < 1.0
    assert follower.replan(start, goal, walls, discs=np.array([[0.0, 0.0, 0.3]]))  # someone stands in the door
    around = follower.waypoints(start, goal, walls)
    assert around[:, 1].max() > 5.0 and route_clearance(np.vstack([start, around]), walls) >= CLEARANCE - 1e-9


def turn_scenario() -> Scenario:
    walls = (Wall(name="north", points=((-10.0, 1.0), (5.0, 1.0)), closed=False),
             Wall(name="south", points=((-10.0, -1.0), (1.0, -1.0), (1.0, -10.0)), closed=False),
             Wall(name="east", points=((5.0, 1.0), (5.0, -10.0)), closed=False))
    return Scenario(name="turn", duration=30.0, world=WorldSpec(bounds=(-11.0, 6.0, -11.0, 2.0), walls=walls),
                    robot=RobotSpec(start=tuple(TURN_START), goal=tuple(TURN_GOAL)),
                    crowd=CrowdSpec(model="straight_line"))


def test_the_mpc_turns_out_of_the_narrow_street_without_touching_a_wall() -> None:
    s = turn_scenario()
    ep = run_episode(s, make_planner("mpc"), make_crowd("straight_line"), 0)
    assert ep.outcome == "success"
    walls, _ = s.world.wall_segments()
    gap = segment_distances(ep.robot_states[:, :2], walls).min() - s.robot.radius - s.physics.wall_radius
    assert gap > 0.0


def test_the_mpc_gets_round_the_blind_corner() -> None:
    s = load_scenario(REPO / "scenarios" / "francis" / "blind_corner.toml")
    ep = run_episode(s, make_planner("mpc"), make_crowd("social_force"), 0)
    assert ep.outcome == "success"


def test_an_mpc_episode_with_an_enclosed_goal_ends_with_the_route_error() -> None:
    box = (Wall(name="box", points=((2.0, -2.0), (6.0, -2.0), (6.0, 2.0), (2.0, 2.0))),)
    s = Scenario(name="enclosed", duration=5.0, world=WorldSpec(bounds=(-5.0, 8.0, -4.0, 4.0), walls=box),
                 robot=RobotSpec(start=(-3.0, 0.0), goal=(4.0, 0.0)), crowd=CrowdSpec(model="straight_line"))
    ep = run_episode(s, make_planner("mpc"), make_crowd("straight_line"), 0)
    assert ep.failure == "planner_raised" and "NoRouteError" in ep.error and "no free path" in ep.error
