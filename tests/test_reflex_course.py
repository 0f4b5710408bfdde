"""The contact reflex caps an approach only on a collision course (socnav.crowds.mairl.contact_reflex): walkers
passing each other clear of the margin keep their pace. Before, every pedestrian within 1 m was capped on the part
of the velocity along the line between the two, so people passing one another slowed down (on the ETH/UCY
development file crowds_zara03_train: ADE 0.99 m with the old reflex, 0.90 with this one, 0.89 with no reflex at
all, which had 62 contacts against 0). A pedestrian still never walks into a standing one."""

from __future__ import annotations

import numpy as np

from mairl.grouping import closest_approach
from socnav.crowds.mairl import CONTACT_MARGIN, REFLEX_RANGE, approach_cap, contact_reflex
from socnav.physics import World
from socnav.scenario import CrowdSpec, PedestrianSpec, RobotSpec, Scenario, WorldSpec

A, DT, VMAX, R = 5.0, 0.1, 2.5, 0.25
NONE = (np.zeros((0, 2)), np.zeros(0))


def _world(starts: list[tuple[float, float]]) -> tuple[World, Scenario]:
    s = Scenario(robot=RobotSpec(start=(0.0, -40.0), goal=(0.0, -45.0)),
                 world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), duration=10.0, crowd=CrowdSpec(model="mairl"),
                 pedestrians=tuple(PedestrianSpec(start=p, goal=p, radius=R) for p in starts))
    w = World(s, np.full(len(starts), R))
    for i, p in enumerate(starts):
        w.spawn(i, np.asarray(p))
    return w, s


def _walk(starts: list[tuple[float, float]], command, ticks: int,
          reflex: bool = True) -> tuple[np.ndarray, np.ndarray, int]:
    """Pedestrians in the pymunk world, each tick commanded `command(position, velocity)` (M, 2) [m/s] through
    the reflex (or not). Returns the positions (T, M, 2) and speeds (T, M) after each tick and the pedestrian
    contacts."""
    w, s = _world(starts)
    ws, _ = w.state()
    w.command(command(ws.position, ws.velocity), np.zeros(2))  # start moving (no neighbour is near yet)
    w.step()
    positions, speeds = [], []
    for _ in range(ticks):
        ws, _ = w.state()
        want = command(ws.position, ws.velocity)
        if reflex:
            want = contact_reflex(want, ws.position, ws.velocity, np.full(len(starts), R), *NONE, s.crowd.max_speed,
                                  s.crowd.max_accel, s.dt)
        w.command(want, np.zeros(2))
        w.step()
        ws, _ = w.state()
        positions.append(ws.position.copy())
        speeds.append(np.linalg.norm(ws.velocity, axis=1))
    return np.asarray(positions), np.asarray(speeds), int(w.contacts().a.size)


def test_two_walkers_passing_clear_of_the_margin_keep_their_commands_where_the_line_rule_would_slow_them() -> None:
    """Head-on at 1.3 m/s each with centres 0.7 m apart sideways (0.2 m clear): their straight lines miss by more
    than the margin at every point of the pass, so the reflex returns their commands as they are, also where the
    part of the velocity along the line between them exceeds the cap of that line (the rule before)."""
    v = np.array([[1.3, 0.0], [-1.3, 0.0]])
    slowed_before = 0
    for ahead in np.linspace(1.6, -1.6, 33):  # the oncoming walker's lead along x
        pos = np.array([[0.0, 0.0], [ahead, 0.7]])
        assert closest_approach(pos[:1], v[:1], np.inf, pos[1:], v[1:])[0, 0] >= 2 * R + CONTACT_MARGIN
        np.testing.assert_array_equal(contact_reflex(v, pos, v, np.full(2, R), *NONE, VMAX, A, DT), v)
        d = pos[1] - pos[0]
        dist = float(np.linalg.norm(d))
        gap = dist - 2 * R
        if gap < REFLEX_RANGE and v[0] @ d / dist > approach_cap(np.array(0.5 * (gap - CONTACT_MARGIN)), A, DT):
            slowed_before += 1
    assert slowed_before >= 5


def test_in_the_physics_walkers_pass_at_pace_and_walkers_on_one_line_never_touch() -> None:
    def toward(goal: np.ndarray, speed: float):
        def command(position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
            e = goal - position
            return speed * e / np.linalg.norm(e, axis=1)[:, None]
        return command

    # passing 0.2 m clear: once at pace (3 ticks from rest at 5 m/s^2), never below it, never touching
    pos, speed, contacts = _walk([(-3.0, 0.0), (3.0, 0.7)], toward(np.array([[30.0, 0.0], [-30.0, 0.7]]), 1.3), 50)
    assert contacts == 0
    assert speed[2:].min() > 1.3 - 1e-6
    np.testing.assert_allclose(pos[-1, :, 1], [0.0, 0.7], atol=1e-9)  # not pushed sideways either
    # on one line: the reflex brakes them before the margin, so they never touch (without it they collide)
    pos, speed, contacts = _walk([(-3.0, 0.0), (3.0, 0.0)], toward(np.array([[30.0, 0.0], [-30.0, 0.0]]), 1.3), 50)
    assert contacts == 0
    gaps = np.linalg.norm(pos[:, 0] - pos[:, 1], axis=1) - 2 * R
    assert gaps.min() > 0.0 and speed[-1].max() < 0.1
    assert _walk([(-3.0, 0.0), (3.0, 0.0)], toward(np.array([[30.0, 0.0], [-30.0, 0.0]]), 1.3), 50, reflex=False)[2]


def test_a_walker_that_turns_into_a_standing_person_while_passing_it_never_touches() -> None:
    """A walker passes a standing person 0.2 m clear at 1.5 m/s; from beside it on, it is commanded straight at
    the person's centre. The turn puts the two on a collision course, so the cap binds and the walker stops short
    of the margin."""
    person = np.array([0.0, 0.7])

    def command(position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        out = np.zeros_like(position)
        if position[0, 0] < -0.3:
            out[0] = (1.5, 0.0)
        else:
            e = person - position[0]
            out[0] = 1.5 * e / np.linalg.norm(e)
        return out

    pos, speed, contacts = _walk([(-3.0, 0.0), tuple(person)], command, 40)
    assert contacts == 0
    assert _walk([(-3.0, 0.0), tuple(person)], command, 40, reflex=False)[2] > 0  # the command alone walks into it
    gaps = np.linalg.norm(pos[:, 0] - person, axis=1) - 2 * R
    assert gaps.min() > 0.0
    assert speed[-1, 0] < 0.1  # it stands in front of the person


def test_the_reflex_course_test_on_given_pairs_equals_the_all_pairs_closest_approach_bit_for_bit() -> None:
    """contact_reflex tests the collision course on its near pairs only (mairl.grouping.relative_closest_approach);
    element by element it is closest_approach's value, so the reflex's output is unchanged (bit-identical
    episodes on this machine; results/bench/speed.md, last section)."""
    from mairl.grouping import relative_closest_approach

    rng = np.random.default_rng(5)
    pos, vel = rng.normal(size=(30, 2)) * 3.0, rng.normal(size=(30, 2))
    vel[3] = vel[4]  # a pair at equal velocity (dv = 0)
    other, other_vel = rng.normal(size=(12, 2)) * 3.0, rng.normal(size=(12, 2))
    for h in (np.inf, 1.5, 0.0):
        full = closest_approach(pos, vel, h, other, other_vel)  # (30, 12)
        i, j = np.nonzero(rng.random(full.shape) < 0.3)
        np.testing.assert_array_equal(relative_closest_approach(pos[i] - other[j], vel[i] - other_vel[j], h),
                                      full[i, j])
        np.testing.assert_array_equal(closest_approach(pos, vel, h), relative_closest_approach(
            pos[:, None] - pos[None], vel[:, None] - vel[None], h))
