"""Companions walk together (mairl.grouping.companions, socnav.crowds.mairl): two walkers side by side at the same
velocity have nothing to resolve, so their game takes them out of each other's interaction terms. Before, the
proximity kernel pushed walking groups apart (on the ETH/UCY development file crowds_zara03_train, a training file
of no fold's test scene, the median nearest-neighbour distance was 1.30 m with the rule off, 1.13 with it, real
0.89). Strangers on a collision course still avoid each other, and the contact reflex keeps companions apart."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import socnav.crowds.mairl
from mairl.grouping import COMPANION_MIN_SPEED, companions
from mairl.population import WeightPopulation
from socnav.crowds import make_crowd
from socnav.rollout import Parked, run_episode
from socnav.scenario import CrowdSpec, MairlCrowdParams, PedestrianSpec, RobotSpec, Scenario, WorldSpec


def test_companions_are_near_pairs_at_the_same_velocity_both_walking() -> None:
    pos = np.array([[0.0, 0.0], [0.0, 0.8], [0.0, 1.9], [5.0, 0.0], [0.0, -0.8], [1.0, 0.0]])
    vel = np.array([[1.3, 0.0], [1.2, 0.1], [1.3, 0.0], [1.3, 0.0], [-1.3, 0.0], [0.1, 0.0]])
    c = companions(pos, vel, 2.0, 0.4)
    assert c.dtype == bool and np.array_equal(c, c.T) and not c.diagonal().any()
    # 0-1: 0.8 m, |dv| 0.14; 0-2: 1.9 m, same velocity; 1-2: 1.1 m, |dv| 0.14
    expected = {(0, 1), (0, 2), (1, 2)}
    assert {(int(i), int(j)) for i, j in zip(*np.nonzero(np.triu(c)), strict=True)} == expected
    # 3: 5 m away; 4: oncoming (|dv| 2.6); 5: standing (below COMPANION_MIN_SPEED)
    assert np.linalg.norm(vel[5]) < COMPANION_MIN_SPEED
    assert not c[3].any() and not c[4].any() and not c[5].any()
    assert not companions(pos, vel, 0.0, 0.4).any()  # distance 0: off
    assert not companions(pos, vel, 2.0, 0.1)[0, 1]  # |dv| 0.14 >= 0.1


def _pair(tmp_path: Path, companion_distance: float, oncoming: bool = False) -> tuple[np.ndarray, int]:
    """Two walkers 0.8 m apart sideways, both heading +x at 1.3 m/s (or the second head-on, 0.1 m sideways):
    their centre distance per tick while both are present, and the pedestrian contacts. Unscaled interaction
    weights (crowd_all.json's earlier, unconverged fit, before its interaction calibration), Nash means."""
    WeightPopulation(("goal", "speed", "effort", "proximity", "ttc"),
                     np.log([0.01092, 0.2684, 0.3621, 0.00407, 0.0861]), 1e-12 * np.eye(5)).save(tmp_path / "w.json")
    second = (PedestrianSpec(start=(8.0, 0.1), goal=(-8.0, 0.1), velocity=(-1.3, 0.0)) if oncoming
              else PedestrianSpec(start=(-8.0, 0.8), goal=(8.0, 0.8), velocity=(1.3, 0.0)))
    s = Scenario(robot=RobotSpec(start=(0.0, -40.0), goal=(0.0, -45.0)),
                 world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), duration=11.0,
                 pedestrians=(PedestrianSpec(start=(-8.0, 0.0), goal=(8.0, 0.0), velocity=(1.3, 0.0)), second),
                 crowd=CrowdSpec(model="mairl", mairl=MairlCrowdParams(
                     weights=str(tmp_path / "w.json"), temperature=0.0, companion_distance=companion_distance)))
    ep = run_episode(s, Parked(), make_crowd("mairl"), seed=0)
    both = ep.ped_active.all(axis=1)
    d = np.linalg.norm(ep.ped_states[both, 0, :2] - ep.ped_states[both, 1, :2], axis=1)
    return d, int(ep.contacts.a.size)


def test_a_walking_pair_keeps_together_with_the_rule_and_drifts_apart_without(tmp_path: Path) -> None:
    together, c1 = _pair(tmp_path, 2.0)
    apart, c0 = _pair(tmp_path, 0.0)
    assert together.size > 50 and apart.size > 50
    assert c1 == 0 and c0 == 0
    # with the rule the pair walks straight: its distance stays at 0.8 m (no force acts sideways)
    assert np.max(np.abs(together - 0.8)) < 0.05
    # without it the proximity kernel pushes them apart
    assert np.max(apart) > 0.8 + 0.2


def test_walkers_on_a_collision_course_are_not_companions_and_still_avoid_each_other(tmp_path: Path) -> None:
    with_rule, c1 = _pair(tmp_path, 2.0, oncoming=True)
    without, c0 = _pair(tmp_path, 0.0, oncoming=True)
    assert c1 == 0 and c0 == 0
    np.testing.assert_allclose(with_rule, without, atol=1e-9)  # the rule never applied: same episode
    assert np.min(with_rule) > 0.5  # they passed without touching (0.5 m: the discs touch)


def _converging(tmp_path: Path) -> tuple[np.ndarray, int]:
    """Two companions 0.7 m apart walking +x at 1.3 m/s toward one goal point: their centre distance while both
    are present, and the pedestrian contacts."""
    WeightPopulation(("goal", "speed", "effort", "proximity", "ttc"),
                     np.log([0.01092, 0.2684, 0.3621, 0.00407, 0.0861]), 1e-12 * np.eye(5)).save(tmp_path / "w.json")
    peds = (PedestrianSpec(start=(-8.0, 0.0), goal=(8.0, 0.35), velocity=(1.3, 0.0)),
            PedestrianSpec(start=(-8.0, 0.7), goal=(8.0, 0.35), velocity=(1.3, 0.0)))
    s = Scenario(robot=RobotSpec(start=(0.0, -40.0), goal=(0.0, -45.0)),
                 world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), duration=11.0, pedestrians=peds,
                 crowd=CrowdSpec(model="mairl", mairl=MairlCrowdParams(weights=str(tmp_path / "w.json"),
                                                                       temperature=0.0)))
    ep = run_episode(s, Parked(), make_crowd("mairl"), seed=0)
    both = ep.ped_active.all(axis=1)
    return np.linalg.norm(ep.ped_states[both, 0, :2] - ep.ped_states[both, 1, :2], axis=1), int(ep.contacts.a.size)


def test_companions_drifting_together_never_touch_and_the_reflex_is_what_keeps_them_apart(tmp_path: Path,
                                                                                         monkeypatch) -> None:
    """No interaction term keeps converging companions apart in their game; the contact reflex does (measured: min
    centre distance 0.55 m with it; 0.496 and a contact without it; 0.7 with the rule off)."""
    d, contacts = _converging(tmp_path)
    assert contacts == 0
    assert np.min(d) > 0.5  # the discs (radius 0.25) never touch
    assert np.min(d) < 0.6  # they did come together: the companions were not pushed apart by their game
    monkeypatch.setattr(socnav.crowds.mairl, "contact_reflex", lambda want, *args, **kwargs: want)
    _, contacts = _converging(tmp_path)
    assert contacts > 0


def test_standers_near_each_other_are_companions_only_with_the_standing_rule() -> None:
    pos = np.array([[0.0, 0.0], [0.0, 0.8], [0.0, 3.0], [1.0, 0.0]])
    vel = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.0], [0.35, 0.0]])  # 0-2 stand, 3 walks slowly past them
    off = companions(pos, vel, 2.0, 0.4)
    on = companions(pos, vel, 2.0, 0.4, standing=True)
    assert not off.any()  # the walking rule needs both at COMPANION_MIN_SPEED or more
    assert np.array_equal(on, on.T) and not on.diagonal().any()
    # 0-1: both stand, 0.8 m apart; 0-2 and 1-2: 3.0 and 2.2 m apart; 3 walks (|v| 0.35), so never a stander's
    # companion even though |dv| 0.25-0.35 < 0.4
    assert {(int(i), int(j)) for i, j in zip(*np.nonzero(np.triu(on)), strict=True)} == {(0, 1)}
    assert not companions(pos, vel, 0.0, 0.4, standing=True).any()  # distance 0: off


def _from_rest(tmp_path: Path, standing: bool) -> np.ndarray:
    """Two pedestrians standing 0.8 m apart side by side, both setting off at once toward goals 16 m ahead on
    parallel lines: their centre distance per tick while both are present. Unscaled interaction weights, Nash
    means."""
    WeightPopulation(("goal", "speed", "effort", "proximity", "ttc"),
                     np.log([0.01092, 0.2684, 0.3621, 0.00407, 0.0861]), 1e-12 * np.eye(5)).save(tmp_path / "w.json")
    peds = (PedestrianSpec(start=(-8.0, 0.0), goal=(8.0, 0.0)), PedestrianSpec(start=(-8.0, 0.8), goal=(8.0, 0.8)))
    s = Scenario(robot=RobotSpec(start=(0.0, -40.0), goal=(0.0, -45.0)),
                 world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), duration=12.0, pedestrians=peds,
                 crowd=CrowdSpec(model="mairl", mairl=MairlCrowdParams(
                     weights=str(tmp_path / "w.json"), temperature=0.0, companions_standing=standing)))
    ep = run_episode(s, Parked(), make_crowd("mairl"), seed=0)
    both = ep.ped_active.all(axis=1)
    return np.linalg.norm(ep.ped_states[both, 0, :2] - ep.ped_states[both, 1, :2], axis=1)


def test_a_group_setting_off_from_rest_keeps_together_with_the_standing_rule(tmp_path: Path) -> None:
    together = _from_rest(tmp_path, True)
    apart = _from_rest(tmp_path, False)
    assert together.size > 50 and apart.size > 50
    # standing companions at the first pass, walking companions after it: nothing acts sideways, 0.8 m throughout
    assert np.max(np.abs(together - 0.8)) < 0.05
    # without the standing rule their first game (both at rest) has them avoid each other: they spread
    assert np.max(apart) > 0.8 + 0.1
