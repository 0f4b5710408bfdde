"""The episode loop: bit-identical across processes for a scenario and seed; goal_seek arrives when kinematics
say it should; episodes end on success or at the time limit; spawns wait for a free start and are counted; a
collision is an outcome, a failing planner or predictor ends its episode as planner_error; NaN inputs are
rejected naming the field; the counterfactual without the robot reproduces the crowd."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mairl.types import GaussianForecast
from socnav.crowds import make_crowd
from socnav.episode import ROBOT, Episode, FailureKind, Observation, Outcome, PlanOutput, load_episode
from socnav.planners import GoalSeek, Planner, make_planner, planner_names
from socnav.rollout import EpisodeStop, Forecaster, Parked, run_episode
from socnav.scenario import CrowdSpec, PedestrianSpec, RobotSpec, Scenario, Wall, WorldSpec, load_scenario

REPO = Path(__file__).resolve().parents[1]
TIMINGS = {"plans.time_s", "crowd_time_s", "physics_time_s"}

RUN_ONE = """
import dataclasses, sys
from socnav.crowds import make_crowd
from socnav.episode import save_episode
from socnav.planners import make_planner
from socnav.rollout import run_episode
from socnav.scenario import load_scenario
s = load_scenario(sys.argv[1])
s = dataclasses.replace(s, duration=12.0)
ep = run_episode(s, make_planner("goal_seek"), make_crowd("social_force"), seed=5)
save_episode(ep, sys.argv[2])
"""


def flat_arrays(ep: Episode) -> dict[str, np.ndarray]:
    from socnav.episode import _flatten

    arrays: dict[str, np.ndarray] = {}
    meta: dict = {}
    _flatten(ep, "", arrays, meta)
    return arrays | {k: np.asarray(v) for k, v in meta.items() if v is not None and not isinstance(v, dict)}


def test_same_scenario_and_seed_give_bit_identical_episodes_in_two_processes(tmp_path: Path) -> None:
    paths = []
    for run in ("a", "b"):
        out = tmp_path / run
        subprocess.run([sys.executable, "-c", RUN_ONE, str(REPO / "scenarios" / "intersection_wes.toml"), str(out)],
                       check=True, cwd=REPO, timeout=120)
        paths.append(out)
    a, b = (flat_arrays(load_episode(p)) for p in paths)
    assert a.keys() == b.keys()
    assert load_episode(paths[0]).contacts.count >= 0 and a["ped_states"].shape[1] > 10
    for key in sorted(a.keys() - TIMINGS):
        assert np.array_equal(a[key], b[key]), key
    # and a different seed gives a different crowd
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "intersection_wes.toml"), duration=2.0)
    other = run_episode(s, make_planner("goal_seek"), make_crowd("social_force"), seed=6)
    assert other.ped_states.shape[1] != a["ped_states"].shape[1] or not np.array_equal(
        other.ped_states, a["ped_states"][: other.ped_states.shape[0]])


def empty_world(distance: float = 10.0, speed: float = 1.2, accel: float = 1.0, tol: float = 0.3,
                walls: tuple[Wall, ...] = (), duration: float = 30.0) -> Scenario:
    return Scenario(robot=RobotSpec(start=(0.0, 0.0), goal=(distance, 0.0), preferred_speed=speed, max_speed=1.5,
                                    max_accel=accel, goal_tolerance=tol),
                    world=WorldSpec(bounds=(-5.0, 20.0, -5.0, 5.0), walls=walls), duration=duration)


@pytest.mark.parametrize(("distance", "speed", "accel"), [(10.0, 1.2, 1.0), (6.0, 1.0, 0.5), (15.0, 1.4, 2.0)])
def test_goal_seek_reaches_its_goal_in_an_empty_world_in_the_kinematic_time(distance: float, speed: float,
                                                                             accel: float) -> None:
    s = empty_world(distance, speed, accel)
    ep = run_episode(s, GoalSeek(), make_crowd("social_force"), seed=0)
    assert ep.outcome is Outcome.SUCCESS
    # ramp to v at a, then cruise: t = (d - tol) / v + v / (2 a), to within the tick discretization
    expected = (distance - s.robot.goal_tolerance) / speed + speed / (2 * accel)
    assert ep.duration_s == pytest.approx(expected, abs=2 * s.dt)
    assert np.abs(ep.robot_states[:, 1]).max() == 0.0  # straight line
    speeds = np.linalg.norm(ep.robot_commands, axis=1)
    assert speeds.max() == pytest.approx(speed)
    assert np.all(np.diff(speeds) <= accel * s.dt + 1e-12)  # acceleration limited


def test_an_unreachable_goal_ends_at_the_time_limit() -> None:
    fence = Wall(name="fence", points=((5.0, -4.0), (5.0, 4.0)), closed=False)
    s = empty_world(walls=(fence,), duration=12.0)
    ep = run_episode(s, GoalSeek(), make_crowd("social_force"), seed=0)
    assert ep.outcome is Outcome.TIMEOUT
    assert ep.num_ticks == s.num_ticks == 120 and ep.time[-1] == pytest.approx(12.0)
    assert ep.robot_states[:, 0].max() < 5.0 - 0.05 - 0.3 + 0.03  # pressed against the fence, not through it
    assert np.count_nonzero(ep.contacts.a == -1) == 1  # one robot-wall touch


def test_a_spawn_onto_an_occupied_start_is_delayed_not_dropped_and_counted() -> None:
    first = PedestrianSpec(start=(0.0, 3.0), goal=(0.0, -3.0), preferred_speed=1.0)
    second = PedestrianSpec(start=(0.0, 3.0), goal=(0.0, -3.0), preferred_speed=1.0, spawn_time=0.1)
    s = dataclasses.replace(empty_world(), pedestrians=(first, second), duration=12.0,
                            robot=RobotSpec(start=(3.0, 0.0), goal=(15.0, 0.0)), crowd=CrowdSpec())
    ep = run_episode(s, Parked(), make_crowd("straight_line"), seed=0)
    assert ep.outcome is Outcome.TIMEOUT
    assert ep.spawn_delayed == 1
    assert ep.ped_spawn_tick[0] == 0 and ep.ped_spawn_tick[1] > 1  # waited until the first walked off its start
    both = ep.ped_active.all(axis=1)
    gap = np.linalg.norm(ep.ped_states[both, 0, :2] - ep.ped_states[both, 1, :2], axis=1) - 0.5
    assert gap.min() >= s.physics.spawn_clearance - 1e-9
    assert not ep.ped_active[-1].any()  # both arrived


@pytest.mark.parametrize("reaction", [1.0, 0.0])
def test_a_walker_that_would_enter_on_another_walkers_body_waits(reaction: float) -> None:
    """A walker at 1.3 m/s heading for a point where another is due 0.8 m ahead of it, walking back at it at 1.3
    m/s (centres touch in (0.8 - 0.5) / 2.6 = 0.12 s: nobody could react) waits while they are on that course and
    enters once the first has passed; with the reaction time off (0) it enters at once and the two collide."""
    first = PedestrianSpec(start=(-0.8, 0.0), goal=(6.0, 0.0), preferred_speed=1.3, velocity=(1.3, 0.0))
    second = PedestrianSpec(start=(0.0, 0.0), goal=(-6.0, 0.0), preferred_speed=1.3, velocity=(-1.3, 0.0))
    s = dataclasses.replace(empty_world(), pedestrians=(first, second), duration=4.0, crowd=CrowdSpec(),
                            robot=RobotSpec(start=(0.0, -20.0), goal=(0.0, -25.0)),
                            physics=dataclasses.replace(empty_world().physics, spawn_reaction_time=reaction))
    ep = run_episode(s, Parked(), make_crowd("straight_line"), seed=0)
    assert ep.ped_spawn_tick[0] == 0
    pair = (ep.contacts.a == 0) & (ep.contacts.b == 1)
    if reaction > 0.0:
        assert ep.spawn_delayed == 1 and ep.ped_spawn_tick[1] > 0
        assert not pair.any()
        # it entered only once the first had walked past its start (straight walkers never turn)
        t = int(ep.ped_spawn_tick[1])
        assert ep.ped_states[t, 0, 0] > 0.0
    else:
        assert ep.spawn_delayed == 0 and ep.ped_spawn_tick[1] == 0
        assert pair.any()


@pytest.mark.parametrize("reaction", [1.0, 0.0])
def test_a_walker_that_would_enter_on_the_robots_body_waits(reaction: float) -> None:
    """A pedestrian due 0.1 m from a standing robot and walking at it at 1.2 m/s (contact in 0.08 s, faster than
    anyone reacts) waits while it is on that course; one at the same place walking away enters at once. With the
    reaction time off (0), the first enters and walks into the robot."""
    toward = PedestrianSpec(start=(0.65, 0.0), goal=(-4.0, 0.0), preferred_speed=1.2, velocity=(-1.2, 0.0))
    away = PedestrianSpec(start=(-0.65, 0.0), goal=(-4.0, 0.0), preferred_speed=1.2, velocity=(-1.2, 0.0))
    s = dataclasses.replace(empty_world(), pedestrians=(toward, away), duration=2.0, crowd=CrowdSpec(),
                            physics=dataclasses.replace(empty_world().physics, spawn_reaction_time=reaction))
    ep = run_episode(s, Parked(), make_crowd("straight_line"), seed=0)
    assert ep.ped_spawn_tick[1] == 0  # walking away: no wait
    if reaction > 0.0:
        assert ep.spawn_delayed == 1 and not ep.ped_active[:, 0].any()  # still on its course after 2 s
        assert not np.any(ep.contacts.b == ROBOT)  # nobody touched the robot
    else:
        assert ep.ped_spawn_tick[0] == 0
        gap = np.linalg.norm(ep.ped_states[:, 0, :2] - ep.robot_states[:, :2], axis=1) - 0.55
        assert gap[ep.ped_active[:, 0]].min() < 0.01  # it reached the robot's body
        assert np.any((ep.contacts.a == 0) & (ep.contacts.b == ROBOT))


class ConstantVelocityForecaster:
    """Straight-line forecasts with a growing isotropic covariance, for the test."""

    def reset(self, scenario: Scenario, seed: int) -> None:
        self.calls = 0

    def forecast(self, observation: Observation) -> GaussianForecast:
        self.calls += 1
        ws, h = observation.pedestrians, np.arange(1, 9)
        mean = ws.position[:, None, :] + ws.velocity[:, None, :] * (h[None, :, None] * 0.4)
        cov = np.broadcast_to(np.eye(2) * (0.1 * h)[:, None, None], (ws.position.shape[0], 8, 2, 2)).copy()
        return GaussianForecast(mean=mean, cov=cov, dt=0.4)


def test_forecasts_reach_the_planner_and_are_recorded_each_tick() -> None:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "crossing_medium.toml"), duration=3.0)
    seen: list[int] = []

    class Checking(GoalSeek):
        def plan(self, observation: Observation):
            assert observation.forecast is not None
            seen.append(observation.forecast.mean.shape[1])
            return super().plan(observation)

    fc = ConstantVelocityForecaster()
    assert isinstance(fc, Forecaster) and isinstance(Checking(), Planner)
    ep = run_episode(s, Checking(), make_crowd("social_force"), seed=1, predictor=fc)
    assert fc.calls == ep.num_ticks == len(seen) and set(seen) == {8}
    assert ep.forecasts is not None
    assert ep.forecasts.mean.shape == (ep.num_ticks, ep.num_pedestrians, 8, 2)
    assert ep.forecasts.cov.shape == (ep.num_ticks, ep.num_pedestrians, 8, 2, 2)
    assert np.all(ep.plans.time_s > 0.0)


def test_planner_registry_has_goal_seek_and_rejects_unknown_names() -> None:
    assert "goal_seek" in planner_names()
    assert isinstance(make_planner("goal_seek"), GoalSeek)
    with pytest.raises(ValueError, match="unknown planner 'mpc9' .*goal_seek"):
        make_planner("mpc9")


# ----------------------------------------------------------------------------------------------------------------
# outcomes, failing plug-ins and bad inputs
# ----------------------------------------------------------------------------------------------------------------


def head_on_with_one_pedestrian(duration: float = 30.0) -> Scenario:
    """The robot drives (0, 0) -> (10, 0); one non-reactive pedestrian walks the other way 0.1 m off its line."""
    return Scenario(robot=RobotSpec(start=(0.0, 0.0), goal=(10.0, 0.0)),
                    world=WorldSpec(bounds=(-5.0, 15.0, -5.0, 5.0)), duration=duration,
                    pedestrians=(PedestrianSpec(start=(10.0, 0.1), goal=(0.0, 0.1), preferred_speed=1.0),))


class FailingAt:
    """goal_seek until tick `tick`, then raises or returns NaN."""

    def __init__(self, tick: int, nan: bool = False) -> None:
        self.tick, self.nan, self.calls = tick, nan, 0

    def reset(self, scenario: Scenario, seed: int) -> None:
        self.inner = GoalSeek()
        self.inner.reset(scenario, seed)

    def plan(self, observation: Observation) -> PlanOutput:
        self.calls += 1
        if observation.tick == self.tick:
            if self.nan:
                return PlanOutput(velocity=np.array([np.nan, 0.0]))
            raise RuntimeError("solver exploded")
        return self.inner.plan(observation)


def test_a_robot_driving_into_a_pedestrian_ends_as_collision_but_drives_on_to_its_goal() -> None:
    ep = run_episode(head_on_with_one_pedestrian(), GoalSeek(), make_crowd("straight_line"), seed=0)
    assert ep.outcome is Outcome.COLLISION and ep.error == "" and ep.failure is FailureKind.NONE
    assert np.linalg.norm(ep.robot_states[-1, :2] - ep.robot_goal) <= ep.robot_goal_tolerance  # it went on


@pytest.mark.parametrize(("nan", "words", "kind"), [
    (False, "tick 5: planner: RuntimeError: solver exploded", FailureKind.PLANNER_RAISED),
    (True, "tick 5: planner: returned velocity [nan, 0.0]", FailureKind.PLANNER_NAN)])
def test_a_planner_that_raises_or_returns_nan_ends_its_episode_as_planner_error_with_the_message_and_kind(
        nan: bool, words: str, kind: FailureKind) -> None:
    planner = FailingAt(5, nan=nan)
    ep = run_episode(head_on_with_one_pedestrian(), planner, make_crowd("straight_line"), seed=0)
    assert ep.outcome is Outcome.PLANNER_ERROR and ep.error.startswith(words) and ep.failure is kind
    assert ep.num_ticks == 5 and ep.robot_states.shape == (6, 4) and planner.calls == 6
    assert np.all(np.isfinite(ep.robot_states)) and ep.plans.time_s.shape == (5,)
    # and the next episode of a batch runs normally
    fine = run_episode(head_on_with_one_pedestrian(3.0), GoalSeek(), make_crowd("straight_line"), seed=0)
    assert fine.error == "" and fine.failure is FailureKind.NONE and fine.outcome is Outcome.TIMEOUT


def test_a_planner_message_that_looks_like_another_kind_keeps_the_kind_it_had() -> None:
    """The kind is set where the failure happens, not read back from the message: a planner raising with the words
    of a NaN velocity or of a predictor failure is planner_raised."""

    class Misleading(GoalSeek):
        def plan(self, observation: Observation) -> PlanOutput:
            raise RuntimeError("x: predictor: returned velocity [nan]")

    ep = run_episode(head_on_with_one_pedestrian(3.0), Misleading(), make_crowd("straight_line"), seed=0)
    assert ep.failure is FailureKind.PLANNER_RAISED and ep.outcome is Outcome.PLANNER_ERROR and ep.num_ticks == 0


class NanForecaster(ConstantVelocityForecaster):
    def forecast(self, observation: Observation) -> GaussianForecast:
        f = super().forecast(observation)
        if observation.tick == 2:
            f.mean[0, 3, 1] = np.nan
        return f


def test_a_nan_forecast_is_rejected_before_the_planner_sees_it() -> None:
    seen: list[int] = []

    class Recording(GoalSeek):
        def plan(self, observation: Observation) -> PlanOutput:
            seen.append(observation.tick)
            return super().plan(observation)

    ep = run_episode(head_on_with_one_pedestrian(), Recording(), make_crowd("straight_line"), seed=0,
                     predictor=NanForecaster())
    assert ep.outcome is Outcome.PLANNER_ERROR
    assert ep.error == "tick 2: predictor: ValueError: forecast.mean: NaN or inf for pedestrian 0"
    assert ep.failure is FailureKind.PREDICTOR_ERROR
    assert seen == [0, 1] and ep.forecasts is not None and ep.forecasts.mean.shape[0] == 2


def test_nan_in_an_observation_is_a_value_error_naming_the_field_and_absent_rows_are_not_checked() -> None:
    from socnav.episode import RobotState, WorldState, validate_observation

    def obs(ped_pos: np.ndarray, robot_v: tuple[float, float] = (0.0, 0.0), forecast: GaussianForecast | None = None):
        ws = WorldState(time=0.0, tick=0, position=ped_pos, velocity=np.zeros((2, 2)),
                        active=np.array([True, False]), radius=np.full(2, 0.25))
        rs = RobotState(np.zeros(2), np.array(robot_v), 0.3)
        return Observation(time=0.0, tick=0, dt=0.1, robot=rs, goal=np.ones(2), pedestrians=ws,
                           walls=np.zeros((0, 2, 2)), forecast=forecast)

    validate_observation(obs(np.array([[1.0, 1.0], [np.nan, np.nan]])))  # the absent pedestrian may hold NaN
    with pytest.raises(ValueError, match=r"observation.pedestrians.position: NaN or inf for pedestrian 0"):
        validate_observation(obs(np.array([[np.nan, 1.0], [0.0, 0.0]])))
    with pytest.raises(ValueError, match=r"observation.robot.velocity: NaN or inf"):
        validate_observation(obs(np.zeros((2, 2)), robot_v=(np.inf, 0.0)))
    bad = GaussianForecast(mean=np.zeros((2, 4, 2)), cov=np.full((2, 4, 2, 2), np.nan), dt=0.4)
    with pytest.raises(ValueError, match=r"forecast.cov: NaN or inf for pedestrian 0"):
        validate_observation(obs(np.zeros((2, 2)), forecast=bad))
    with pytest.raises(ValueError, match=r"forecast.mean: expected shape \(2, H, 2\)"):
        wrong = GaussianForecast(np.zeros((3, 4, 2)), np.zeros((3, 4, 2, 2)), 0.4)
        validate_observation(obs(np.zeros((2, 2)), forecast=wrong))


def test_the_counterfactual_reproduces_a_non_reactive_crowd_exactly_when_the_robot_keeps_away() -> None:
    from socnav.rollout import run_counterfactual

    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "crossing_medium.toml"), duration=8.0)
    ep = run_episode(s, Parked(), make_crowd("straight_line"), seed=3)
    cf = run_counterfactual(s, make_crowd("straight_line"), seed=3)
    assert cf.num_pedestrians == ep.num_pedestrians > 0 and cf.outcome is Outcome.TIMEOUT
    assert np.array_equal(cf.ped_active, ep.ped_active)
    assert np.array_equal(cf.ped_states, ep.ped_states)
    assert np.linalg.norm(cf.robot_states[:, :2] - ep.robot_states[:, :2], axis=1).min() > 900.0


def test_a_planner_raising_episode_stop_ends_the_episode_normally_at_that_tick() -> None:
    class StopsAt3(GoalSeek):
        def plan(self, observation: Observation) -> PlanOutput:
            if observation.tick == 3:
                raise EpisodeStop("the caller is done")
            return super().plan(observation)

    s = Scenario(robot=RobotSpec(start=(0.0, 0.0), goal=(10.0, 0.0)), duration=5.0)
    ep = run_episode(s, StopsAt3(), make_crowd("straight_line"), 0)
    assert ep.num_ticks == 3 and ep.time[-1] == pytest.approx(0.3)
    assert ep.error == "" and ep.failure is FailureKind.NONE and ep.outcome is Outcome.TIMEOUT
