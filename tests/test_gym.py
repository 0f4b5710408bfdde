"""socnav.gym: Gymnasium environments on socnav's own loop. The env checker passes; a seed reproduces the episode
`socnav run` records bit for bit; the policy adapter runs a policy as a planner; vector envs, unicycle actions and
collision termination behave as documented."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="Gymnasium is an optional extra: pip install 'socnav[gym]'")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import socnav.gym  # noqa: E402,F401  (registers the environments)
from socnav.batch import JobSpec, execute_job, file_sha256  # noqa: E402
from socnav.crowds import make_crowd  # noqa: E402
from socnav.gym import PolicyPlanner, SocnavEnv, goal_seek_policy  # noqa: E402
from socnav.planners import make_planner  # noqa: E402
from socnav.rollout import run_episode  # noqa: E402
from socnav.scenario import PedestrianSpec, RobotSpec, Scenario, load_scenario  # noqa: E402

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
FIELDS = ("time", "robot_states", "robot_commands", "ped_states", "ped_active", "ped_commands")


def short(name: str = "crossing_low", duration: float = 6.0) -> Scenario:
    import dataclasses

    return dataclasses.replace(load_scenario(SCENARIOS / f"{name}.toml"), duration=duration)


def test_the_gymnasium_env_checker_passes() -> None:
    env = SocnavEnv(short(), crowd="social_force", predictor="cv", forecast=True, max_pedestrians=5)
    check_env(env, skip_render_check=True)
    env.close()


def test_a_seed_reproduces_the_socnav_run_episode_bit_for_bit() -> None:
    scenario = short(duration=20.0)
    env = SocnavEnv(scenario, crowd="social_force")
    seek = goal_seek_policy(scenario.robot, scenario.dt)
    obs, info = env.reset(seed=3)
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(seek(obs))
        done = terminated or truncated
    ep = info["episode"]
    assert terminated and not truncated and info["metrics"]["outcome"] == "success"
    ref = run_episode(scenario, make_planner("goal_seek"), make_crowd("social_force"), 3)
    for name in FIELDS:
        assert np.array_equal(getattr(ep, name), getattr(ref, name)), name
    path = SCENARIOS / "crossing_low.toml"  # and the batch's row for that seed has the same metrics
    spec = JobSpec("crossing_low", str(path), file_sha256(path), "goal_seek", "none", "social_force", 3, False)
    row = execute_job(spec, scenario).row
    for key in ("time_to_goal_s", "path_length_m", "min_clearance_m", "collisions"):
        assert row[key] == info["metrics"][key], key
    env.close()


def test_the_policy_planner_runs_a_policy_as_the_planner_of_an_episode() -> None:
    scenario = short(duration=8.0)
    ep = run_episode(scenario, PolicyPlanner(goal_seek_policy(scenario.robot, scenario.dt)), make_crowd("social_force"),
                     1)
    ref = run_episode(scenario, make_planner("goal_seek"), make_crowd("social_force"), 1)
    assert np.array_equal(ep.robot_states, ref.robot_states)


def test_a_random_policy_rollout_stays_in_the_spaces_and_ends_with_metrics() -> None:
    env = gymnasium.make("socnav/Crossing-v0", max_pedestrians=4)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    steps, done, info = 0, False, {}
    while not done:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and math.isfinite(reward)
        steps, done = steps + 1, terminated or truncated
    assert "metrics" in info and steps <= 400
    env.close()


def test_a_vector_env_steps_two_seeds_in_lockstep() -> None:
    vec = gymnasium.vector.SyncVectorEnv([lambda: SocnavEnv(short(), crowd="straight_line", max_pedestrians=3)] * 2)
    obs, _ = vec.reset(seed=[0, 1])
    assert obs["pedestrians"]["position"].shape == (2, 3, 2)
    for _ in range(5):
        obs, reward, term, trunc, _ = vec.step(np.zeros((2, 2)))
    assert reward.shape == (2,) and np.all(obs["robot"]["velocity"] == 0.0)
    vec.close()


def test_unicycle_actions_turn_the_heading_by_omega_dt() -> None:
    env = SocnavEnv(short(), crowd="straight_line", action="unicycle")
    obs, _ = env.reset(seed=0)
    h0 = float(obs["robot"]["heading"][0])
    assert h0 == pytest.approx(math.pi / 2)  # facing the goal, due north
    obs, *_ = env.step(np.array([0.5, 1.0]))
    assert float(obs["robot"]["heading"][0]) == pytest.approx(h0 + 0.1)
    v = obs["robot"]["velocity"]  # accelerated (at most 1 m/s^2 x 0.1 s) along the new heading
    assert np.arctan2(v[1], v[0]) == pytest.approx(h0 + 0.1, abs=1e-9) and 0.0 < np.linalg.norm(v) <= 0.1 + 1e-9
    env.close()


def test_a_pedestrian_walking_into_a_standing_robot_terminates_the_episode_as_a_collision() -> None:
    ped = PedestrianSpec(start=(0.0, 4.0), goal=(0.0, -4.0), preferred_speed=1.0)
    scenario = Scenario(robot=RobotSpec(start=(0.0, 0.0), goal=(6.0, 6.0)), duration=10.0, pedestrians=(ped,))
    env = SocnavEnv(scenario, crowd="straight_line", collision_penalty=10.0, personal_penalty=0.0, progress_weight=0.0)
    env.reset(seed=0)
    rewards, done = [], False
    while not done:
        _, reward, terminated, truncated, info = env.step(np.zeros(2))
        rewards.append(reward)
        done = terminated or truncated
    assert terminated and info["collision"] and info["metrics"]["outcome"] == "collision"
    assert rewards[-1] == -10.0 and all(r == 0.0 for r in rewards[:-1])
    # the cv walker at 1 m/s touches the robot after (4 - 0.55) / 1 = 3.45 s; the overlap shows at the next tick end
    assert 3.45 <= info["episode"].time[-1] <= 3.45 + 0.2 + 1e-9
    assert info["metrics"]["collisions"] == 1
    env.close()


def test_bad_arguments_are_errors_naming_them() -> None:
    with pytest.raises(ValueError, match="action must be one of"):
        SocnavEnv(short(), action="car")
    with pytest.raises(ValueError, match="no shipped scenario of that name"):
        SocnavEnv("nowhere")
    with pytest.raises(ValueError, match="unknown crowd model 'crowdz'"):
        SocnavEnv(short(), crowd="crowdz")
    with pytest.raises(ValueError, match="forecast=True needs a predictor"):
        SocnavEnv(short(), forecast=True)
