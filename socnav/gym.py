"""Gymnasium environments on the same scenarios, physics, crowds, forecasters and metrics as `socnav run`.

    import gymnasium, socnav.gym
    env = gymnasium.make("socnav/Intersection-v0", scenario="intersection_wes", crowd="mairl")
    obs, info = env.reset(seed=3)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

No second simulator: an episode is `socnav.rollout.run_episode`, the loop of `socnav run`, run in a helper thread
whose planner is the environment's agent (`_AgentPlanner`): every `plan()` call hands the observation to `step`'s
caller and waits for the action. So `reset(seed=s)` followed by the actions a planner would have returned gives the
episode `socnav run` records for seed s, bit for bit (tested with goal_seek).

Observation (a Dict, float64): `robot` {position (2,), velocity (2,), heading (1,) [rad], radius (1,), goal (2,)};
`pedestrians` {position (K, 2), velocity (K, 2), radius (K,), mask (K,) int8}: the K = `max_pedestrians` present
pedestrians nearest to the robot, padded with zeros (mask 0); with `forecast=True` also `forecast` {mean (K, H, 2),
cov (K, H, 2, 2)} from the scenario's `predictor` (H = its horizon). Units: m, m/s, rad.

Action: `holonomic` (default), a desired velocity (2,) in [-max_speed, max_speed]^2 [m/s]; `unicycle`, (linear
speed in [0, max_speed] [m/s], angular velocity in [-max_turn_rate, max_turn_rate] [rad/s]): the heading turns by
omega dt, then the velocity is v (cos heading, sin heading). The harness clips to the robot's speed and
acceleration limits as for every planner.

Reward per step (weights are constructor arguments):
    progress_weight x (distance to goal before - after) [1/m]
  - collision_penalty when the robot newly overlaps a pedestrian (a touch in the physics leaves the discs
    overlapping by up to its collision slop at the next tick, where the contact record scores a collision too)
  - personal_penalty x dt while some pedestrian is within the personal zone (MetricThresholds.personal_distance)
  + success_reward on reaching the goal
  - timeout_penalty when the time limit ends the episode.
`terminated`: goal reached or (terminate_on_collision) a collision; `truncated`: the time limit. At the end
`info["metrics"]` holds the episode's metrics row
(socnav.metrics.compute_metrics) and `info["episode"]` the Episode.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

try:
    import gymnasium as gymnasium
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - the core never imports this module
    raise ImportError("socnav.gym needs Gymnasium: pip install 'socnav[gym]'") from exc

from socnav.crowds import make_crowd
from socnav.episode import Episode, Observation, PlanOutput
from socnav.metrics import DEFAULT_THRESHOLDS, compute_metrics
from socnav.predictors import ForecastSetup, make_forecaster
from socnav.rollout import EpisodeStop, run_episode
from socnav.scenario import RobotSpec, Scenario, find_shipped_scenario, load_scenario, shipped_scenario_names

ENV_IDS = {
    "socnav/Intersection-v0": "intersection_wes",
    "socnav/Crossing-v0": "crossing_low",
    "socnav/Corridor-v0": "corridor",
    "socnav/Francis-v0": "francis/frontal_approach",
}
"""Registered environment ids and their default scenario (any scenario can be passed as `scenario=`)."""

ACTIONS = ("holonomic", "unicycle")


def resolve_scenario(scenario: str | Path | Scenario) -> Scenario:
    """A Scenario, a path to a scenario file, or the name of a shipped one (socnav.scenario.find_shipped_scenario)."""
    if isinstance(scenario, Scenario):
        return scenario
    path = Path(scenario)
    if not path.is_file():
        shipped = find_shipped_scenario(str(scenario))
        if shipped is None:
            raise ValueError(f"scenario '{scenario}': no such file, and no shipped scenario of that name "
                             f"(shipped: {', '.join(shipped_scenario_names())})")
        path = shipped
    return load_scenario(path)


class _Abort(BaseException):
    """Ends the episode thread when the environment is reset or closed mid-episode (passes run_episode's
    `except Exception`)."""


TERMINATE = "terminate"
"""What the environment sends the episode thread to end it at a collision."""


class _AgentPlanner:
    """The planner of the episode thread: hands each Observation to the environment and returns its action."""

    def __init__(self, to_env: queue.Queue, from_env: queue.Queue) -> None:
        self.to_env, self.from_env = to_env, from_env

    def reset(self, scenario: Scenario, seed: int) -> None:
        pass

    def plan(self, observation: Observation) -> PlanOutput:
        self.to_env.put(("obs", observation))
        velocity = self.from_env.get()
        if velocity is None:
            raise _Abort()
        if isinstance(velocity, str):
            raise EpisodeStop("terminated at a collision")
        return PlanOutput(velocity=velocity)


def nearest_present(obs: Observation, k: int) -> np.ndarray:
    """Indices of the (at most) k present pedestrians nearest to the robot, nearest first."""
    idx = np.flatnonzero(np.asarray(obs.pedestrians.active, dtype=bool))
    d = np.linalg.norm(np.asarray(obs.pedestrians.position)[idx] - obs.robot.position, axis=1)
    return idx[np.argsort(d, kind="stable")[:k]]


def encode_observation(obs: Observation, k: int, heading: float, forecast_horizon: int = 0) -> dict[str, Any]:
    """The Dict observation of an Observation (see the module docstring)."""
    pick = nearest_present(obs, k)
    n = pick.size
    ped = obs.pedestrians
    position, velocity, radius = np.zeros((k, 2)), np.zeros((k, 2)), np.zeros(k)
    mask = np.zeros(k, dtype=np.int8)
    position[:n], velocity[:n] = np.asarray(ped.position)[pick], np.asarray(ped.velocity)[pick]
    radius[:n], mask[:n] = np.asarray(ped.radius)[pick], 1
    out: dict[str, Any] = {
        "robot": {"position": np.asarray(obs.robot.position, dtype=float).copy(),
                  "velocity": np.asarray(obs.robot.velocity, dtype=float).copy(),
                  "heading": np.array([heading]), "radius": np.array([float(obs.robot.radius)]),
                  "goal": np.asarray(obs.goal, dtype=float).copy()},
        "pedestrians": {"position": position, "velocity": velocity, "radius": radius, "mask": mask},
    }
    if forecast_horizon:
        mean, cov = np.zeros((k, forecast_horizon, 2)), np.zeros((k, forecast_horizon, 2, 2))
        if obs.forecast is not None and n:
            fc = obs.forecast.moment_matched() if hasattr(obs.forecast, "moment_matched") else obs.forecast
            h = min(forecast_horizon, fc.mean.shape[1])
            mean[:n, :h] = np.asarray(fc.mean)[pick, :h]
            cov[:n, :h] = np.asarray(fc.cov)[pick, :h]
        out["forecast"] = {"mean": mean, "cov": cov}
    return out


def observation_space(k: int, forecast_horizon: int = 0) -> spaces.Dict:
    big = 1e6

    def box(*shape: int, low: float = -big, high: float = big) -> spaces.Box:
        return spaces.Box(low=low, high=high, shape=shape, dtype=np.float64)

    d = {"robot": spaces.Dict({"position": box(2), "velocity": box(2), "heading": box(1, low=-math.pi, high=math.pi),
                               "radius": box(1, low=0.0), "goal": box(2)}),
         "pedestrians": spaces.Dict({"position": box(k, 2), "velocity": box(k, 2), "radius": box(k, low=0.0),
                                     "mask": spaces.MultiBinary(k)})}
    if forecast_horizon:
        d["forecast"] = spaces.Dict({"mean": box(k, forecast_horizon, 2), "cov": box(k, forecast_horizon, 2, 2)})
    return spaces.Dict(d)


def _wrap(angle: float) -> float:
    return float((angle + math.pi) % (2.0 * math.pi) - math.pi)


class SocnavEnv(gymnasium.Env):
    """One socnav scenario as a Gymnasium environment (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Path | Scenario = "intersection_wes", crowd: str = "", predictor: str = "none",
                 *, action: str = "holonomic", max_pedestrians: int = 20, forecast: bool = False,
                 max_turn_rate: float = 2.0, progress_weight: float = 1.0, collision_penalty: float = 10.0,
                 personal_penalty: float = 0.1, success_reward: float = 10.0, timeout_penalty: float = 5.0,
                 terminate_on_collision: bool = True, data_dir: str | None = None) -> None:
        if action not in ACTIONS:
            raise ValueError(f"action must be one of {ACTIONS}, got {action!r}")
        if max_pedestrians < 1:
            raise ValueError(f"max_pedestrians must be >= 1, got {max_pedestrians}")
        if forecast and predictor == "none":
            raise ValueError("forecast=True needs a predictor (e.g. predictor='cv')")
        self.scenario = resolve_scenario(scenario)
        self.crowd_name = crowd or self.scenario.crowd.model
        self.predictor_name = predictor
        make_crowd(self.crowd_name)  # fail now for an unknown crowd or predictor, not at reset
        self.setup = ForecastSetup(crowd=self.crowd_name, data_dir=data_dir)
        make_forecaster(predictor, self.setup)
        self.action_mode, self.k, self.data_dir = action, int(max_pedestrians), data_dir
        self.max_turn_rate = float(max_turn_rate)
        self.weights = {"progress": progress_weight, "collision": collision_penalty, "personal": personal_penalty,
                        "success": success_reward, "timeout": timeout_penalty}
        self.terminate_on_collision = terminate_on_collision
        self.forecast_horizon = self.setup.horizon if forecast else 0
        vmax = self.scenario.robot.max_speed
        self.observation_space = observation_space(self.k, self.forecast_horizon)
        if action == "holonomic":
            self.action_space = spaces.Box(-vmax, vmax, shape=(2,), dtype=np.float64)
        else:
            self.action_space = spaces.Box(np.array([0.0, -self.max_turn_rate]), np.array([vmax, self.max_turn_rate]),
                                           dtype=np.float64)
        self._thread: threading.Thread | None = None
        self.episode: Episode | None = None

    # -- the episode thread ------------------------------------------------------------------------------------

    def _start(self, seed: int) -> None:
        self._to_env: queue.Queue = queue.Queue()
        self._from_env: queue.Queue = queue.Queue()
        planner = _AgentPlanner(self._to_env, self._from_env)
        predictor = make_forecaster(self.predictor_name, self.setup)

        def body() -> None:
            try:
                ep = run_episode(self.scenario, planner, make_crowd(self.crowd_name), seed, predictor=predictor,
                                 data_dir=self.data_dir, planner_name="gym", crowd_name=self.crowd_name,
                                 predictor_name=self.predictor_name)
                self._to_env.put(("end", ep))
            except _Abort:
                self._to_env.put(("aborted", None))
            except BaseException as exc:  # surfaced in the caller's thread
                self._to_env.put(("error", exc))

        self._thread = threading.Thread(target=body, name="socnav-episode", daemon=True)
        self._thread.start()

    def _stop(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            self._from_env.put(None)
            while True:
                kind, _ = self._to_env.get()
                if kind != "obs":
                    break
            self._thread.join()
        self._thread = None

    def _next(self) -> tuple[str, Any]:
        kind, value = self._to_env.get()
        if kind == "error":
            self._thread = None
            raise value
        return kind, value

    # -- Gymnasium API -------------------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._stop()
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        self.seed_used = episode_seed
        self.episode = None
        self._start(episode_seed)
        kind, value = self._next()
        if kind != "obs":  # an episode that ends before its first decision (e.g. starting at the goal)
            self.episode = value
            raise RuntimeError(f"{self.scenario.source}: the episode ended before the first step")
        self._obs: Observation = value
        goal = np.asarray(self.scenario.robot.goal, dtype=float)
        offset = goal - np.asarray(self._obs.robot.position)
        self.heading = math.atan2(offset[1], offset[0])
        self._in_collision = False
        return self._encode(), {"seed": episode_seed, "observation": self._obs}

    def _encode(self) -> dict[str, Any]:
        return encode_observation(self._obs, self.k, self.heading, self.forecast_horizon)

    def velocity_of(self, action: np.ndarray) -> np.ndarray:
        """The desired velocity (2,) [m/s] of an action (unicycle: turns the heading first)."""
        a = np.asarray(action, dtype=float).reshape(2)
        if self.action_mode == "holonomic":
            return a
        v = float(np.clip(a[0], 0.0, self.scenario.robot.max_speed))
        omega = float(np.clip(a[1], -self.max_turn_rate, self.max_turn_rate))
        self.heading = _wrap(self.heading + omega * self.scenario.dt)
        return v * np.array([math.cos(self.heading), math.sin(self.heading)])

    def _distance_to_goal(self, obs_or_pos: Any) -> float:
        pos = obs_or_pos.robot.position if isinstance(obs_or_pos, Observation) else obs_or_pos
        return float(np.linalg.norm(np.asarray(pos) - np.asarray(self.scenario.robot.goal)))

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        if self._thread is None:
            raise RuntimeError("step() before reset() (or after the episode ended): call reset()")
        before = self._distance_to_goal(self._obs)
        self._from_env.put(self.velocity_of(action))
        kind, value = self._next()
        w = self.weights
        if kind == "obs":
            self._obs = value
            pos = value.robot.position
            reward = w["progress"] * (before - self._distance_to_goal(value))
            clearance = self._clearance(value)
            collided = clearance < DEFAULT_THRESHOLDS.collision_distance
            if collided and not self._in_collision:
                reward -= w["collision"]
            self._in_collision = collided
            if clearance < DEFAULT_THRESHOLDS.personal_distance:
                reward -= w["personal"] * self.scenario.dt
            if collided and self.terminate_on_collision:  # cut the episode here and score it
                self._from_env.put(TERMINATE)
                kind, ep = self._next()
                self._thread = None
                self.episode = ep  # cut at this tick (EpisodeStop), its outcome classified by run_episode
                info = {"collision": True, "episode": self.episode, "metrics": compute_metrics(self.episode)}
                return self._encode(), float(reward), True, False, info
            return self._encode(), float(reward), False, False, {"position": pos}
        # the episode ended: goal reached or time limit (the last state is in the Episode)
        ep: Episode = value
        self._thread = None
        self.episode = ep
        last = ep.robot_states[-1, :2]
        reward = w["progress"] * (before - self._distance_to_goal(last))
        reached = self._distance_to_goal(last) <= self.scenario.robot.goal_tolerance
        reward += w["success"] if reached else -w["timeout"]
        info = {"episode": ep, "metrics": compute_metrics(ep)}
        final = dataclasses.replace(self._obs, robot=dataclasses.replace(
            self._obs.robot, position=ep.robot_states[-1, :2].copy(), velocity=ep.robot_states[-1, 2:].copy()))
        self._obs = final
        return self._encode(), float(reward), bool(reached), not reached, info

    @staticmethod
    def _clearance(obs: Observation) -> float:
        act = np.asarray(obs.pedestrians.active, dtype=bool)
        if not act.any():
            return math.inf
        d = np.linalg.norm(np.asarray(obs.pedestrians.position)[act] - obs.robot.position, axis=1)
        return float(np.min(d - np.asarray(obs.pedestrians.radius)[act] - obs.robot.radius))

    def close(self) -> None:
        self._stop()


class PolicyPlanner:
    """A trained policy (any callable: Dict observation -> action) as a socnav planner, for `socnav run` and
    `socnav compare`. The observation is encoded exactly as the environment encodes it.

        # my_policy.py
        from socnav.gym import PolicyPlanner
        def Planner():
            return PolicyPlanner(load_my_policy(), max_pedestrians=20)

        socnav run scenarios/crossing_low.toml --planner my_policy:Planner --seeds 0:10 --out runs/policy
    """

    def __init__(self, policy: Callable[[dict], Any], *, action: str = "holonomic", max_pedestrians: int = 20,
                 forecast_horizon: int = 0, max_turn_rate: float = 2.0) -> None:
        if action not in ACTIONS:
            raise ValueError(f"action must be one of {ACTIONS}, got {action!r}")
        self.policy, self.action_mode, self.k = policy, action, int(max_pedestrians)
        self.forecast_horizon, self.max_turn_rate = int(forecast_horizon), float(max_turn_rate)

    def reset(self, scenario: Scenario, seed: int) -> None:
        self.scenario = scenario
        offset = np.asarray(scenario.robot.goal, dtype=float) - np.asarray(scenario.robot.start, dtype=float)
        self.heading = math.atan2(offset[1], offset[0])

    def plan(self, observation: Observation) -> PlanOutput:
        a = np.asarray(self.policy(encode_observation(observation, self.k, self.heading, self.forecast_horizon)),
                       dtype=float).reshape(2)
        if self.action_mode == "holonomic":
            return PlanOutput(velocity=a)
        v = float(np.clip(a[0], 0.0, self.scenario.robot.max_speed))
        self.heading = _wrap(self.heading + float(np.clip(a[1], -self.max_turn_rate, self.max_turn_rate))
                             * observation.dt)
        return PlanOutput(velocity=v * np.array([math.cos(self.heading), math.sin(self.heading)]))


def goal_seek_policy(robot: RobotSpec, dt: float) -> Callable[[dict], np.ndarray]:
    """socnav's goal_seek planner (socnav.planners.GoalSeek) as a policy on the Dict observation: toward the goal at
    the robot's preferred speed (never more than the remaining distance per tick), the change of velocity limited
    to max_accel x dt. The same arithmetic, so it reproduces goal_seek's episodes bit for bit."""

    def act(obs: dict) -> np.ndarray:
        pos, vel, goal = obs["robot"]["position"], obs["robot"]["velocity"], obs["robot"]["goal"]
        offset = goal - pos
        dist = float(np.linalg.norm(offset))
        want = offset / max(dist, 1e-9) * min(robot.preferred_speed, dist / dt)
        dv = want - vel
        norm = float(np.linalg.norm(dv))
        if norm > robot.max_accel * dt:
            dv *= robot.max_accel * dt / norm
        return vel + dv

    return act


def register_envs() -> None:
    """Register ENV_IDS with Gymnasium (done on import; repeated calls are harmless)."""
    for env_id, scenario in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="socnav.gym:SocnavEnv", kwargs={"scenario": scenario})


register_envs()

__all__ = ["ENV_IDS", "PolicyPlanner", "SocnavEnv", "encode_observation", "goal_seek_policy", "observation_space",
           "register_envs", "resolve_scenario"]
