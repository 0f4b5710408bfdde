"""The mairl crowd: pedestrians playing receding-horizon max-ent games walk at their preferred speed, pass each
other, avoid a visible robot and ignore an invisible one; the grouping respects the game-size cap; episodes are
reproducible; temperature 0 is deterministic; the goal lookahead and the route lookahead are what they claim.

Behaviour tests use a fixed weight population (the hand-set prior, hand_set_population(), written to a file and
named in the scenario), so they do not change when the shipped learned weights do; one test runs the shipped
default."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mairl import Game, solve_game
from mairl.population import WeightPopulation, hand_set_population
from socnav.crowds import (
    MairlCrowd,
    closest_approach,
    equilibrium_lookahead_time,
    group_neighbours,
    make_crowd,
    route_lookahead,
)
from socnav.episode import Episode, RobotState, WorldState
from socnav.planners import make_planner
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
TERMINAL = MairlCrowdParams().terminal_goal_scale
HANDSET: dict[str, str] = {}


@pytest.fixture(autouse=True, scope="module")
def handset_weights(tmp_path_factory: pytest.TempPathFactory) -> None:
    """The hand-set prior (mairl.population.hand_set_population) as a weights file for every scenario of this
    module."""
    path = tmp_path_factory.mktemp("weights") / "handset.json"
    hand_set_population().save(path)
    HANDSET["path"] = str(path)


def mairl_params(**kw: float) -> MairlCrowdParams:
    return MairlCrowdParams(**{"weights": HANDSET["path"], **kw})


def plaza(*peds: PedestrianSpec, robot_at: tuple[float, float] = (0.0, -40.0), visibility: float = 1.0,
          duration: float = 20.0, **mairl: float) -> Scenario:
    """An open plaza with a parked robot (far away by default) and the mairl crowd."""
    return Scenario(robot=RobotSpec(start=robot_at, goal=(0.0, -45.0)),
                    world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), pedestrians=peds, duration=duration,
                    crowd=CrowdSpec(model="mairl", robot_visibility=visibility, mairl=mairl_params(**mairl)))


def two_pedestrians_head_on(offset: float, **mairl: float) -> Scenario:
    """Walking towards each other along x, 10 m apart, their lanes `offset` m apart."""
    return plaza(PedestrianSpec(start=(-5.0, offset / 2), goal=(5.0, offset / 2)),
                 PedestrianSpec(start=(5.0, -offset / 2), goal=(-5.0, -offset / 2)), **mairl)


def run(scenario: Scenario, seed: int = 0) -> tuple[Episode, MairlCrowd]:
    crowd = make_crowd("mairl")
    return run_episode(scenario, Parked(), crowd, seed=seed), crowd


def left_at(ep: Episode, i: int) -> float:
    """Time pedestrian i left the world at its goal (inf if it never did)."""
    gone = np.flatnonzero(~ep.ped_active[:, i] & (np.arange(ep.time.size) > ep.ped_spawn_tick[i]))
    return float(ep.time[gone[0]]) if gone.size else np.inf


def pair_gap(ep: Episode, i: int, j: int) -> np.ndarray:
    both = ep.ped_active[:, i] & ep.ped_active[:, j]
    d = np.linalg.norm(ep.ped_states[both, i, :2] - ep.ped_states[both, j, :2], axis=1)
    return d - ep.ped_radius[i] - ep.ped_radius[j]


def robot_clearance(ep: Episode) -> float:
    on = ep.ped_active[:, 0]
    d = np.linalg.norm(ep.ped_states[on, 0, :2] - ep.robot_states[on, :2], axis=1)
    return float(d.min() - ep.ped_radius[0] - ep.robot_radius)


# ---------------------------------------------------------------------------------------------------------------
# Walking
# ---------------------------------------------------------------------------------------------------------------


def test_lone_mairl_pedestrian_with_mean_actions_cruises_at_its_preferred_speed_in_a_straight_line() -> None:
    ep, crowd = run(plaza(PedestrianSpec(start=(-8.0, 0.0), goal=(8.0, 0.0), preferred_speed=1.3), temperature=0.0))
    t = left_at(ep, 0)
    speed = np.linalg.norm(ep.ped_states[:, 0, 2:], axis=1)
    cruise = (ep.time > 3.0) & (ep.time < t - 0.5)
    # the receding-horizon walk oscillates slightly inside each 1 s replanning cycle, around v_pref
    assert speed[cruise].mean() == pytest.approx(1.3, rel=0.01)
    assert np.abs(speed[cruise] - 1.3).max() < 0.05
    # 15.5 m (16 m less the 0.5 m goal tolerance) at 1.3 m/s, plus about 1 s to accelerate from rest
    assert t == pytest.approx(15.5 / 1.3 + 1.0, abs=0.6)
    assert np.abs(ep.ped_states[ep.ped_active[:, 0], 0, 1]).max() < 1e-9
    assert crowd.stats.solves >= 1 and crowd.stats.unconverged_solves == 0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lone_mairl_pedestrian_with_sampled_actions_reaches_its_goal_at_about_its_preferred_speed(seed: int) -> None:
    ep, _ = run(plaza(PedestrianSpec(start=(-8.0, 0.0), goal=(8.0, 0.0), preferred_speed=1.3)), seed=seed)
    t = left_at(ep, 0)
    assert t == pytest.approx(15.5 / 1.3 + 1.0, rel=0.12)  # bounded rationality: noisy, not slower on average
    on = ep.ped_active[:, 0]
    assert np.abs(ep.ped_states[on, 0, 1]).max() < 2.0  # wanders a little sideways, never far


@pytest.mark.parametrize("offset", [0.05, 0.2, 0.5])
@pytest.mark.parametrize("seed", [0, 1])
def test_two_head_on_mairl_pedestrians_pass_without_contact(offset: float, seed: int) -> None:
    ep, crowd = run(two_pedestrians_head_on(offset), seed=seed)
    assert pair_gap(ep, 0, 1).min() > 0.2
    assert ep.contacts.count == 0
    assert not ep.ped_active[-1].any()  # both arrived and left
    assert ep.ped_states[-1, 0, 0] > ep.ped_states[-1, 1, 0]  # they passed each other
    assert crowd.stats.max_game_size == 2  # they played one game together


def test_pedestrians_avoid_a_visible_robot_and_ignore_an_invisible_one() -> None:
    walker = PedestrianSpec(start=(-6.0, 0.0), goal=(6.0, 0.0))
    for seed in range(3):
        seen, _ = run(plaza(walker, robot_at=(0.0, 0.6), visibility=1.0), seed=seed)
        unseen, crowd = run(plaza(walker, robot_at=(0.0, 0.6), visibility=0.0, temperature=0.0), seed=seed)
        half, _ = run(plaza(walker, robot_at=(0.0, 0.6), visibility=0.5, temperature=0.0), seed=seed)
        seen0, _ = run(plaza(walker, robot_at=(0.0, 0.6), visibility=1.0, temperature=0.0), seed=seed)
        # invisible: straight past at 0.6 m, i.e. 0.6 - 0.25 - 0.3 = 0.05 m surface clearance
        assert robot_clearance(unseen) == pytest.approx(0.05, abs=0.01)
        assert crowd.stats.game_sizes[2:] == (0,) * (len(crowd.stats.game_sizes) - 2)  # the robot was in no game
        assert robot_clearance(seen) > 0.5 and seen.contacts.count == 0
        assert robot_clearance(unseen) < robot_clearance(half) < robot_clearance(seen0)


# ---------------------------------------------------------------------------------------------------------------
# Grouping
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("max_size", [1, 2, 3, 6])
def test_grouping_partitions_everyone_never_exceeds_the_cap_and_keeps_components_apart(max_size: int) -> None:
    rng = np.random.default_rng(max_size)
    for _ in range(20):
        m = int(rng.integers(1, 40))
        pos = rng.uniform(-15.0, 15.0, (m, 2))
        vel = rng.normal(0.0, 1.0, (m, 2))
        robot = rng.uniform(-15.0, 15.0, 2)
        groups = group_neighbours(pos, 6.0, max_size, robot, vel, 3.0)
        members = np.concatenate([g.members for g in groups])
        assert np.array_equal(np.sort(members), np.arange(m))  # a partition
        assert max(g.size for g in groups) <= max_size
        dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
        for g in groups:
            near_robot = np.linalg.norm(pos[g.members] - robot, axis=1) < 6.0
            assert g.with_robot == (bool(near_robot.any()) and g.members.size + 1 <= max_size)
            if g.members.size > 1:  # a group is connected in the within-radius graph (single linkage)
                sub = dist[np.ix_(g.members, g.members)] < 6.0
                reached = {0}
                for _ in range(g.members.size):
                    reached |= {j for i in reached for j in np.flatnonzero(sub[i])}
                assert len(reached) == g.members.size


def test_grouping_puts_a_small_cluster_in_one_game_and_the_most_urgent_pair_first() -> None:
    # three within radius and two far away: two games
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [30.0, 0.0], [32.0, 0.0]])
    groups = group_neighbours(pos, 6.0, 6)
    assert [g.members.tolist() for g in groups] == [[0, 1, 2], [3, 4]]
    # a pair cap: 0 walks beside 1 (1 m apart, same velocity) while 2 comes head-on 5 m away: 0 plays with 2
    pos = np.array([[0.0, 0.0], [0.0, 1.0], [5.0, 0.1]])
    vel = np.array([[1.3, 0.0], [1.3, 0.0], [-1.3, 0.0]])
    assert closest_approach(pos, vel, 3.0)[0, 2] == pytest.approx(0.1)
    groups = group_neighbours(pos, 6.0, 2, velocity=vel, horizon_time=3.0)
    assert [g.members.tolist() for g in groups] == [[0, 2], [1]]
    assert [g.members.tolist() for g in group_neighbours(pos, 6.0, 2)] == [[0, 1], [2]]  # by distance only


def test_games_in_a_dense_intersection_never_exceed_max_game_size() -> None:
    base = load_scenario(SCENARIOS / "intersection_dense.toml")
    scenario = dataclasses.replace(
        base, duration=6.0,
        crowd=dataclasses.replace(base.crowd, model="mairl", mairl=mairl_params(max_game_size=3)))
    crowd = make_crowd("mairl")
    ep = run_episode(scenario, make_planner("goal_seek"), crowd, seed=0)
    st = crowd.stats
    assert st.max_game_size == 3 and len(st.game_sizes) == 4
    assert st.solves == sum(st.game_sizes) and st.solves > 2 * st.replans  # many games per pass
    assert st.fallback_ticks == 0
    assert ep.ped_active.sum(axis=1).max() > 15


# ---------------------------------------------------------------------------------------------------------------
# Reproducibility and randomness
# ---------------------------------------------------------------------------------------------------------------


def crossing_trio(**mairl: float) -> Scenario:
    """Three pedestrians crossing near a walking robot (the robot is in their games)."""
    return Scenario(robot=RobotSpec(start=(0.0, -6.0), goal=(0.0, 8.0)),
                    world=WorldSpec(bounds=(-10.0, 10.0, -10.0, 10.0)),
                    pedestrians=(PedestrianSpec(start=(-6.0, 0.3), goal=(6.0, 0.3)),
                                 PedestrianSpec(start=(6.0, -0.3), goal=(-6.0, -0.3), preferred_speed=1.2),
                                 PedestrianSpec(start=(0.5, 6.0), goal=(0.5, -6.0), spawn_time=0.45)),
                    duration=12.0, crowd=CrowdSpec(model="mairl", mairl=mairl_params(**mairl)))


def test_same_seed_gives_a_bit_identical_episode_and_another_seed_a_different_one() -> None:
    scenario = crossing_trio()
    a = run_episode(scenario, make_planner("goal_seek"), make_crowd("mairl"), seed=3)
    b = run_episode(scenario, make_planner("goal_seek"), make_crowd("mairl"), seed=3)
    c = run_episode(scenario, make_planner("goal_seek"), make_crowd("mairl"), seed=4)
    for name in ("ped_states", "ped_active", "ped_commands", "robot_states"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.contacts.time, b.contacts.time)
    assert not np.array_equal(a.ped_states, c.ped_states)


def _world(peds: np.ndarray, tick: int) -> WorldState:
    n = peds.shape[0]
    return WorldState(time=tick * 0.1, tick=tick, position=peds[:, :2].copy(), velocity=peds[:, 2:].copy(),
                      active=np.ones(n, dtype=bool), radius=np.full(n, 0.25))


def test_temperature_zero_actions_are_deterministic_and_independent_of_the_generator() -> None:
    def actions(temperature: float, act_seed: int) -> np.ndarray:
        scenario = crossing_trio(temperature=temperature)
        peds = expand_pedestrians(scenario, np.random.default_rng(0))
        crowd = MairlCrowd()
        crowd.reset(scenario, peds, np.random.default_rng(1))  # same weights for every call
        rng = np.random.default_rng(act_seed)
        robot = RobotState(np.array([0.0, -3.0]), np.array([0.0, 1.0]), 0.3)
        state = np.array([[-3.0, 0.3, 1.3, 0.0], [3.0, -0.3, -1.2, 0.0], [0.5, 3.0, 0.0, -1.3]])
        out = []
        for tick in range(12):  # a scheduled pass at 0 and 10, the stored policies in between
            state[:, :2] += 0.1 * state[:, 2:]
            out.append(crowd.act(_world(state, tick), robot, rng))
        return np.array(out)

    means = actions(0.0, 0)
    assert np.array_equal(means, actions(0.0, 1))
    assert np.array_equal(means, actions(0.0, 2))
    assert not np.allclose(actions(1.0, 1), actions(1.0, 2))  # sampled actions do depend on the draws


# ---------------------------------------------------------------------------------------------------------------
# Pieces
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("horizon, game_dt, replan_time", [(10, 0.3, 1.0), (20, 0.2, 0.5), (12, 0.25, 0.3)])
def test_equilibrium_lookahead_makes_the_lone_replanning_walk_periodic_at_the_preferred_speed_on_average(
        horizon: int, game_dt: float, replan_time: float) -> None:
    theta = np.array([[0.2, 1.0, 1.0, 10.0], [0.4, 0.7, 0.5, 8.0]])
    tau = equilibrium_lookahead_time(theta[:, 0], theta[:, 1], theta[:, 2], game_dt, horizon,
                                     TERMINAL, replan_time)
    assert np.all((tau > 0.5) & (tau < horizon * game_dt))
    k = int(np.floor(replan_time / game_dt + 1e-9))
    r = replan_time - k * game_dt
    for i, v_pref in ((0, 1.3), (1, 2.1)):
        game = Game.create(game_dt, horizon, np.array([[v_pref * tau[i], 0.0]]), np.array([v_pref]),
                           np.array([0.25]), terminal_goal_scale=TERMINAL)
        v0 = v_pref
        for _ in range(60):  # replan from the state the last plan reached: converge to the periodic cycle
            sol = solve_game(game, np.array([0.0, 0.0, v0, 0.0]), theta[i:i + 1])
            x, u = sol.agent_states[k, 0], sol.controls[k, 0]
            v_next = x[2] + u[0] * r
            advance = x[0] + x[2] * r + 0.5 * u[0] * r * r
            if abs(v_next - v0) < 1e-10:
                break
            v0 = v_next
        assert v_next == pytest.approx(v0, abs=1e-8)  # periodic
        assert advance / replan_time == pytest.approx(v_pref, rel=1e-6)  # at v_pref on average


def test_route_lookahead_walks_along_the_route_and_through_its_end() -> None:
    route = np.array([[[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]],
                      [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]],
                      [[0.0, 0.0], [4.0, 0.0], [4.0, 0.0]]])  # padded: the goal repeated
    position = np.array([[1.0, 0.0], [3.0, 0.0], [3.0, 1.0]])
    index = np.array([1, 1, 1])
    out = route_lookahead(position, route, index, np.array([2.0, 3.0, 3.0]))
    assert np.allclose(out[0], [3.0, 0.0])  # on the first leg
    assert np.allclose(out[1], [4.0, 2.0])  # around the corner: 1 m to it, then 2 m up
    # past the goal along the direction from the position to the goal: (1, -1)/sqrt(2) for 3 m
    assert np.allclose(out[2], np.array([3.0, 1.0]) + 3.0 * np.array([1.0, -1.0]) / np.sqrt(2.0))


def test_weights_come_from_the_file_named_in_the_scenario(tmp_path: Path) -> None:
    median = np.array([0.3, 2.0, 0.7, 5.0])
    WeightPopulation(("goal", "speed", "effort", "proximity"), np.log(median), 1e-12 * np.eye(4)).save(
        tmp_path / "w.json")
    scenario = crossing_trio(weights=str(tmp_path / "w.json"))
    crowd = MairlCrowd()
    crowd.reset(scenario, expand_pedestrians(scenario, np.random.default_rng(0)), np.random.default_rng(0))
    assert np.allclose(crowd.theta, median, rtol=1e-4)
    assert np.allclose(crowd.robot_theta, [0.3, 2.0, 7.0, 0.0], rtol=1e-4)  # effort x 10, no proximity
    missing = crossing_trio(weights=str(tmp_path / "nope.json"))
    with pytest.raises(ValueError, match="crowd.mairl.weights"):
        crowd.reset(missing, expand_pedestrians(missing, np.random.default_rng(0)), np.random.default_rng(0))


def test_unconverged_games_are_counted_and_still_drive_their_pedestrians() -> None:
    ep, crowd = run(two_pedestrians_head_on(0.1, max_iterations=1, solver_tol=1e-9))
    st = crowd.stats
    assert st.unconverged_solves == st.solves > 0
    assert st.unconverged_pedestrians == st.game_sizes[1] + 2 * st.game_sizes[2]  # apart, then in one game
    assert st.fallback_ticks == 0 and st.failed_solves == 0
    assert not ep.ped_active[-1].any()  # they still arrived


def test_a_pedestrian_spawning_between_passes_gets_a_game_at_once() -> None:
    crowd = MairlCrowd()
    ep = run_episode(crossing_trio(), make_planner("goal_seek"), crowd, seed=0)
    assert ep.ped_spawn_tick[2] == 5  # spawn_time 0.45 s: between the passes at ticks 0 and 10
    assert crowd.stats.newcomer_passes >= 1 and crowd.stats.fallback_ticks == 0
    assert ep.contacts.count == 0


def test_the_shipped_default_population_drives_a_lone_pedestrian_to_its_goal() -> None:
    scenario = plaza(PedestrianSpec(start=(-8.0, 0.0), goal=(8.0, 0.0), preferred_speed=1.3), duration=40.0,
                     weights="")
    for seed in range(3):
        ep, crowd = run(scenario, seed=seed)
        assert left_at(ep, 0) < 40.0  # arrives (the learned weights may be noisier than the hand-set ones)
        assert crowd.stats.solves > 0
