"""Issue 14's crowd-side defaults: flow pedestrians enter at their preferred speed; the MAIRL crowd's noise is the
weights file's fitted level; a seen robot near a full game is still avoided; a parked robot mid-route is not walked
into by the shipped MAIRL crowd."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mairl.population import SimNoise, WeightPopulation, hand_set_population, shipped_crowd_weights_path
from socnav.crowds import make_crowd
from socnav.metrics.safety import find_collision_events
from socnav.rollout import Parked, run_episode
from socnav.scenario import (
    CrowdSpec,
    MairlCrowdParams,
    PedestrianSpec,
    RobotSpec,
    Scenario,
    WorldSpec,
    expand_pedestrians,
    load_scenario,
)

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def test_flow_pedestrians_start_at_their_preferred_speed_along_their_first_leg() -> None:
    s = load_scenario(SCENARIOS / "crossing_medium.toml")
    peds = expand_pedestrians(s, np.random.default_rng(0))
    flow = peds.source >= 0
    assert flow.any()
    speed = np.linalg.norm(peds.start_velocity[flow], axis=1)
    np.testing.assert_allclose(speed, peds.preferred_speed[flow], rtol=1e-12)
    leg = peds.route[flow, 1] - peds.route[flow, 0]
    cos = np.sum(leg * peds.start_velocity[flow], axis=1) / (np.linalg.norm(leg, axis=1) * speed)
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    assert np.all(peds.start_velocity[~flow] == 0.0)


def test_a_flow_pedestrian_is_already_walking_in_its_first_tick() -> None:
    s = dataclasses.replace(load_scenario(SCENARIOS / "crossing_medium.toml"), duration=6.0)
    ep = run_episode(s, Parked(), make_crowd("social_force"), seed=0)
    spawned = np.flatnonzero(ep.ped_spawn_tick > 0)  # spawned during the episode (not pre-filled at t = 0)
    assert spawned.size
    k = ep.ped_spawn_tick[spawned]
    speed = np.linalg.norm(ep.ped_states[k, spawned, 2:], axis=1)
    rng_peds = np.random.default_rng(np.random.SeedSequence(0).spawn(2)[0])  # run_episode's expansion generator
    v_pref = expand_pedestrians(s, rng_peds).preferred_speed[spawned]
    np.testing.assert_allclose(speed, v_pref, atol=0.15)


def _plaza(weights: str, temperature: float = 1.0) -> Scenario:
    walker = PedestrianSpec(start=(-6.0, 0.0), goal=(6.0, 0.0))
    return Scenario(robot=RobotSpec(start=(0.0, -40.0), goal=(0.0, -45.0)),
                    world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), pedestrians=(walker,), duration=10.0,
                    crowd=CrowdSpec(model="mairl", mairl=MairlCrowdParams(weights=weights, temperature=temperature)))


def test_the_crowd_draws_its_noise_at_the_weights_files_fitted_scale(tmp_path) -> None:
    """A file with sim_noise scale 0 plays like temperature 0 (the Nash means); scale 1 like the old files."""
    base = hand_set_population()
    quiet = WeightPopulation(base.features, base.log_mean, base.log_cov, 0, {}, SimNoise(0.0))
    (tmp_path / "quiet.json").write_text("")
    quiet.save(tmp_path / "quiet.json")
    base.save(tmp_path / "old.json")
    runs = {}
    for name, w, temp in (("quiet", "quiet.json", 1.0), ("old_t0", "old.json", 0.0), ("old", "old.json", 1.0)):
        runs[name] = run_episode(_plaza(str(tmp_path / w), temp), Parked(), make_crowd("mairl"), seed=3)
    np.testing.assert_array_equal(runs["quiet"].ped_states, runs["old_t0"].ped_states)
    assert not np.array_equal(runs["old"].ped_states, runs["old_t0"].ped_states)


def test_a_seen_robot_next_to_a_full_game_is_an_obstacle(tmp_path: Path) -> None:
    """With games capped at one agent the robot is in no game; the walker still keeps off it (obstacle term). The
    weights are crowd_all.json's earlier, unconverged fit before its interaction calibration (the first row of
    results/crowd_fit/README.md), so that the test is about the obstacle term, not about a shipped interaction
    scale (with that fit's x 0.25 the seen robot was passed 0.10 m wider than an unseen one, not 0.2)."""
    WeightPopulation(("goal", "speed", "effort", "proximity", "ttc"),
                     np.log([0.01092, 0.2684, 0.3621, 0.00407, 0.0861]), 1e-12 * np.eye(5)).save(tmp_path / "w.json")
    walker = PedestrianSpec(start=(-6.0, 0.0), goal=(6.0, 0.0))
    gaps = {}
    for vis in (0.0, 1.0):
        s = Scenario(robot=RobotSpec(start=(0.0, 0.4), goal=(0.0, -45.0)),
                     world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), pedestrians=(walker,), duration=14.0,
                     crowd=CrowdSpec(model="mairl", robot_visibility=vis,
                                     mairl=MairlCrowdParams(weights=str(tmp_path / "w.json"), max_game_size=1,
                                                            temperature=0.0)))
        ep = run_episode(s, Parked(), make_crowd("mairl"), seed=0)
        alive = ep.ped_active[:, 0]
        gaps[vis] = float(np.min(np.linalg.norm(ep.ped_states[alive, 0, :2] - ep.robot_states[alive, :2], axis=1)))
    assert gaps[0.0] < 0.6  # straight past (0.55 m is touching)
    assert gaps[1.0] > gaps[0.0] + 0.2


@pytest.mark.skipif(not shipped_crowd_weights_path().is_file(), reason="the shipped crowd weights file is absent")
@pytest.mark.parametrize("scenario,seed", [("crossing_medium", 0), ("crossing_high", 1)])
def test_the_shipped_crowd_does_not_walk_into_a_parked_robot(scenario: str, seed: int) -> None:
    s = load_scenario(SCENARIOS / f"{scenario}.toml")
    mid = 0.5 * (np.asarray(s.robot.start) + np.asarray(s.robot.goal))
    s = dataclasses.replace(s, robot=dataclasses.replace(s.robot, start=(float(mid[0]), float(mid[1]))),
                            duration=min(s.duration, 40.0))
    ep = run_episode(s, Parked(), make_crowd("mairl"), seed=seed)
    events = find_collision_events(ep)
    assert int(np.count_nonzero(~events.robot_at_fault)) == 0
