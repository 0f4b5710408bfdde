"""The contact reflex lets a walker follow another at its pace (socnav.crowds.mairl.contact_reflex: toward another
pedestrian walking away at s, the gap counts s^2 / (2 max_accel) more, the least distance that one covers before it
could stand, before it is shared half and half). Before, a follower 0.9 m behind a walker at 1.2 m/s was capped at
0.58 m/s whatever the leader did, which spread walking groups apart (issue 14's dispersion); adding the leader's
whole speed to the cap instead let followers close in faster than they could brake (37 contacts against social
force's 3 in bench_sim at 80), and adding the braking distance to the follower's half of the gap still let the
leader's braking shrink it (25 against 1 on seed 2)."""

from __future__ import annotations

import numpy as np

from mairl.population import WeightPopulation
from socnav.crowds import make_crowd
from socnav.crowds.mairl import CONTACT_MARGIN, approach_cap, contact_reflex
from socnav.rollout import Parked, run_episode
from socnav.scenario import CrowdSpec, MairlCrowdParams, PedestrianSpec, RobotSpec, Scenario, WorldSpec

A, DT, VMAX, R = 5.0, 0.1, 2.5, 0.25
NONE = (np.zeros((0, 2)), np.zeros(0))


def _pair(leader_velocity: tuple[float, float], spacing: float = 0.9) -> np.ndarray:
    """A follower at the origin walking +x at 1.2 m/s, a leader `spacing` m ahead (centres) at `leader_velocity`;
    the follower wants to keep walking at 1.2 m/s. Returns the follower's capped command."""
    pos = np.array([[0.0, 0.0], [spacing, 0.0]])
    vel = np.array([[1.2, 0.0], leader_velocity])
    want = vel.copy()
    return contact_reflex(want, pos, vel, np.full(2, R), *NONE, VMAX, A, DT)[0]


def _cap(spacing: float, recede: float) -> float:
    """The follower's cap: half of the gap above the margin plus the leader's braking distance recede^2 / (2 a)."""
    return float(approach_cap(np.array(0.5 * (spacing - 2 * R - CONTACT_MARGIN + recede**2 / (2 * A))), A, DT))


def test_a_follower_may_walk_at_the_pace_of_a_walker_ahead_at_a_braking_safe_distance() -> None:
    # 1.15 m behind a walker at 1.2 m/s: half of the gap (0.6 m above the margin) plus the leader's 0.144 m of
    # braking allow 1.24 m/s
    assert _cap(1.15, 1.2) > 1.2
    np.testing.assert_allclose(_pair((1.2, 0.0), 1.15), [1.2, 0.0])
    # 0.9 m behind a walker at the same pace: no collision course (the gap stays), so no cap binds, although the
    # braking-safe speed is lower
    assert _cap(0.9, 1.2) < 1.2
    np.testing.assert_allclose(_pair((1.2, 0.0)), [1.2, 0.0])
    # 1.0 m behind a slower walker (0.8 m/s): capped at the braking-safe speed with the leader's credit
    slower = _pair((0.8, 0.0), 1.0)
    np.testing.assert_allclose(slower, [_cap(1.0, 0.8), 0.0], rtol=1e-9)
    assert _cap(1.0, 0.0) < slower[0] < 1.2
    # behind a standing one the cap (0.58 m/s at 0.9 m) is more than a tick's braking below 1.2: it brakes by a
    # whole a dt
    standing = _pair((0.0, 0.0))
    assert _cap(0.9, 0.0) < 1.2 - A * DT
    np.testing.assert_allclose(standing, [1.2 - A * DT, 0.0], rtol=1e-9)
    oncoming = _pair((-1.0, 0.0))  # walking toward the follower: no credit, the same cap as a standing disc
    np.testing.assert_allclose(oncoming, standing)


def test_the_credit_is_the_braking_distance_of_the_leaders_speed_along_the_line_between_them() -> None:
    """A leader walking at 1.2 m/s at 60 degrees to the line opens the gap at 0.6 m/s: its braking distance
    0.6^2 / (2 a) is added to the gap the follower takes half of, whatever the leader's sideways speed (the
    follower keeps pace sideways, so the two are on a collision course along the line)."""
    pos = np.array([[0.0, 0.0], [0.9, 0.0]])
    lead = 1.2 * np.array([np.cos(np.pi / 3), np.sin(np.pi / 3)])
    vel = np.array([[0.9, lead[1]], lead])
    want = np.array([[2.0, lead[1]], lead])
    out = contact_reflex(want, pos, vel, np.full(2, R), *NONE, VMAX, A, DT)
    np.testing.assert_allclose(out[0], [_cap(0.9, 0.6), lead[1]], rtol=1e-9)


def test_two_walkers_in_one_lane_keep_their_spacing_and_never_touch(tmp_path) -> None:
    """In the pymunk world, two walkers 1.15 m apart in one lane at 1.2 m/s with mean actions walk 8 s at the same
    pace (the gap stays within 0.08 m of its start; without the credit the follower drops back to a 0.77 m gap)
    and never touch, also when the leader waits at its goal."""
    WeightPopulation(("goal", "speed", "effort", "proximity"), np.log([0.01, 0.4, 0.3, 0.01]), 1e-12 * np.eye(4),
                     proximity_rate=1.0).save(tmp_path / "w.json")
    peds = (PedestrianSpec(start=(-6.0, 0.0), goal=(6.0, 0.0), preferred_speed=1.2, velocity=(1.2, 0.0),
                           stay_until=30.0),
            PedestrianSpec(start=(-7.15, 0.0), goal=(12.0, 0.0), preferred_speed=1.2, velocity=(1.2, 0.0)))
    scenario = Scenario(robot=RobotSpec(start=(0.0, -40.0), goal=(0.0, -45.0)),
                        world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), pedestrians=peds, duration=20.0,
                        crowd=CrowdSpec(model="mairl", robot_visibility=0.0,
                                        mairl=MairlCrowdParams(weights=str(tmp_path / "w.json"), temperature=0.0)))
    ep = run_episode(scenario, Parked(), make_crowd("mairl"), seed=0)
    both = ep.ped_active[:, 0] & ep.ped_active[:, 1]
    gap = np.linalg.norm(ep.ped_states[both, 0, :2] - ep.ped_states[both, 1, :2], axis=1) - 2 * R
    walking = ep.time[both] <= 8.0
    assert np.all(np.abs(gap[walking] - 0.65) < 0.08), (gap[walking].min(), gap[walking].max())
    assert gap.min() > 0.0
    assert not np.any((ep.contacts.a >= 0) & (ep.contacts.b >= 0))
