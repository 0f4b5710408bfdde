"""The metrics added for Francis et al.'s list (SPL, failure to progress, space compliance, wall collisions), on
hand-built episodes whose answer is known from geometry."""

from __future__ import annotations

import numpy as np
import pytest
from test_metrics import DT, R_PED, R_ROBOT, build_episode, line, static

from socnav.episode import ROBOT, WALL, ContactLog
from socnav.metrics import compute_metrics, units
from socnav.metrics import efficiency as eff
from socnav.metrics import proxemics as prox
from socnav.metrics import safety as saf


def test_spl_is_the_straight_distance_over_the_driven_one_on_success_and_zero_otherwise() -> None:
    straight = line((0.0, 0.0), (1.0, 0.0), 40)  # 4 m straight onto the goal
    assert eff.compute_spl(build_episode(straight, static((0.0, 9.0), 40), goal=(4.0, 0.0))) == pytest.approx(1.0)
    # a detour along two 3-4-5 legs, (0, 0) -> (3, 4) -> (6, 0): 10 m driven for a 6 m straight line
    leg1 = np.linspace((0.0, 0.0), (3.0, 4.0), 51)
    leg2 = np.linspace((3.0, 4.0), (6.0, 0.0), 51)[1:]
    path = np.vstack([leg1, leg2])
    ep = build_episode(path, static((0.0, 9.0), path.shape[0] - 1), goal=(6.0, 0.0))
    assert eff.compute_spl(ep) == pytest.approx(0.6)
    short = build_episode(straight, static((0.0, 9.0), 40), goal=(8.0, 0.0))  # 4 m short of the goal
    assert eff.compute_spl(short) == 0.0


def test_failure_to_progress_tells_a_stuck_robot_from_a_slow_one() -> None:
    ticks = 200  # 20 s
    stuck = np.vstack([line((0.0, 0.0), (1.0, 0.0), 50), np.repeat([[5.0, 0.0]], ticks - 50, axis=0)])
    ep = build_episode(stuck, static((0.0, 9.0), ticks), goal=(20.0, 0.0))
    assert eff.failed_to_progress(ep, window=10.0, distance=0.5) == 1  # stood still for the last 15 s
    slow = line((0.0, 0.0), (0.1, 0.0), ticks)  # 1 m closer over the last 10 s: slow, not stuck
    assert eff.failed_to_progress(build_episode(slow, static((0.0, 9.0), ticks), goal=(20.0, 0.0))) == 0
    crawl = line((0.0, 0.0), (0.04, 0.0), ticks)  # 0.4 m in 10 s: below the 0.5 m threshold
    assert eff.failed_to_progress(build_episode(crawl, static((0.0, 9.0), ticks), goal=(20.0, 0.0))) == 1
    done = line((0.0, 0.0), (1.0, 0.0), 40)
    assert eff.failed_to_progress(build_episode(done, static((0.0, 9.0), 40), goal=(4.0, 0.0))) == 0


def test_space_compliance_is_the_share_of_ticks_with_everyone_beyond_the_distance() -> None:
    ticks = 100
    robot = line((-5.0, 0.0), (1.0, 0.0), ticks)  # passes (0, 0) at t = 5 s
    ped = static((0.0, 1.0), ticks)  # centre 1 m off the robot's line: surface distance 1 - 0.55 = 0.45 at closest
    ep = build_episode(robot, ped)
    d = np.hypot(robot[:ticks, 0], 1.0) - R_ROBOT - R_PED  # (T,)
    expected = np.mean(d >= 0.5)
    assert prox.compute_space_compliance(ep, 0.5) == pytest.approx(expected)
    assert 0.0 < expected < 1.0
    far = build_episode(robot, static((0.0, 9.0), ticks))
    assert prox.compute_space_compliance(far, 0.5) == 1.0


def test_wall_collisions_count_robot_wall_touches_and_nothing_else() -> None:
    ticks = 30
    robot = line((0.0, 0.0), (1.0, 0.0), ticks)
    contacts = ContactLog(tick=np.array([3, 5, 9, 12]), time=DT * np.array([3, 5, 9, 12]),
                          a=np.array([ROBOT, 0, 0, ROBOT]), b=np.array([WALL, ROBOT, WALL, WALL]),
                          wall=np.array([0, -1, 0, 1]), impulse=np.ones(4))
    ep = build_episode(robot, static((0.0, 9.0), ticks), contacts=contacts)
    assert saf.count_wall_collisions(ep) == 2  # (robot, wall) twice; the pedestrian's contacts are not the robot's
    assert saf.count_robot_collisions(ep) == 1


def test_the_new_metrics_are_registered_with_units() -> None:
    ep = build_episode(line((0.0, 0.0), (1.0, 0.0), 40), static((0.0, 9.0), 40), goal=(4.0, 0.0))
    row = compute_metrics(ep)
    assert row["spl"] == pytest.approx(1.0) and row["failure_to_progress"] == 0
    assert row["space_compliance"] == 1.0 and row["wall_collisions"] == 0
    u = units()
    assert u["spl"]["unit"] == "1" and u["wall_collisions"]["unit"] == "count"


def test_speed_acceleration_and_jerk_maxima_of_a_known_motion() -> None:
    # rest, then a constant 1 m/s^2 for 2 s (speed 0 -> 2 m/s), then 2 m/s cruising: max |a| = 1, max speed = 2
    t = DT * np.arange(61)
    x = np.where(t <= 2.0, 0.5 * t**2, 2.0 + 2.0 * (t - 2.0))
    robot = np.stack([x, np.zeros_like(x)], axis=1)
    v = np.where(t <= 2.0, t, 2.0)
    ep = build_episode(robot, static((0.0, 9.0), 60), robot_velocity=np.stack([v, np.zeros_like(v)], axis=1))
    row = compute_metrics(ep)
    assert row["speed_max_mps"] == pytest.approx(2.0)
    assert row["speed_mean_mps"] == pytest.approx(v.mean())
    assert row["accel_max_mps2"] == pytest.approx(1.0)
    assert row["jerk_max_mps3"] == pytest.approx(1.0 / DT)  # the step from 1 m/s^2 to 0 within one tick
