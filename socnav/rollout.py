"""run_episode: the simulation loop, in one visible function.

Per tick k (time t = k dt):
  1. pedestrians at their goal leave; due pedestrians enter where their start is free (else they wait: delayed);
  2. record the state; stop on success (robot within goal tolerance) or at the time limit;
  3. observe, predict (optional), plan — the harness times the plan() call;
  4. the crowd model gives the pedestrians' desired velocities;
  5. the world clips all commands to their limits, applies them and steps dt.
Randomness: one SeedSequence(seed) spawns the generators of the pedestrian expansion and of the crowd; the planner
and predictor get the integer seed in reset(). Same scenario and seed give a bit-identical Episode (timings aside).

Bad inputs and failing plug-ins: the observation is checked before every plan (`validate_observation`: a NaN or inf
is a ValueError naming the field — the simulator's own state, so it is raised). A predictor that raises or returns
a bad forecast (NaN, wrong shape), and a planner that raises or returns a non-finite velocity, end the episode at
that tick as `planner_error` with the message in Episode.error and its kind in Episode.failure
(FailureKind.PREDICTOR_ERROR, PLANNER_RAISED, PLANNER_NAN); nothing non-finite reaches the planner or the
physics, and a batch goes on with its next episode.

Outcome (socnav.metrics.outcome.classify_outcome, with the default thresholds): planner_error, else collision if
any robot-pedestrian collision event was recorded (a collision does not end the episode: the robot drives on, so
its later behaviour and all metrics stay defined, but it can no longer succeed), else success at the goal, else
timeout.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time as _time
from typing import Protocol, runtime_checkable

import numpy as np

from mairl.types import GaussianForecast, GaussianMixtureForecast
from socnav.crowds import CrowdModel
from socnav.episode import (
    Episode,
    FailureKind,
    ForecastLog,
    Observation,
    Outcome,
    PlanLog,
    PlanOutput,
    RobotState,
    validate_forecast,
    validate_observation,
)
from socnav.geometry import time_to_contact
from socnav.metrics.outcome import classify_outcome
from socnav.physics import World
from socnav.planners.base import Planner
from socnav.scenario import Pedestrians, Scenario, expand_pedestrians


@runtime_checkable
class Forecaster(Protocol):
    """Predicts the pedestrians for the planner (adapters around mairl predictors implement this)."""

    def reset(self, scenario: Scenario, seed: int) -> None: ...

    def forecast(self, observation: Observation) -> GaussianForecast | GaussianMixtureForecast:
        """Gaussian futures of all N pedestrians (inactive rows are ignored by planners)."""
        ...


def _despawn_arrivals(world: World, peds: Pedestrians, scenario: Scenario) -> None:
    """Active pedestrians within the crowd goal tolerance of their goal (and past despawn_after) leave."""
    ws, _ = world.state()
    dist = np.linalg.norm(ws.position - peds.goal, axis=1)
    leaving = ws.active & (dist < scenario.crowd.goal_tolerance) & (ws.time + 1e-9 >= peds.despawn_after)
    for i in np.flatnonzero(leaving):
        world.despawn(int(i))


def _spawn_due(world: World, peds: Pedestrians, pending: np.ndarray, clearance: float,
               reaction_time: float = 0.0) -> np.ndarray:
    """Spawn pending pedestrians whose time has come, in index order, where no disc (pedestrian or robot) is within
    `clearance` surface distance of their start and, with `reaction_time` > 0, where the start velocity would not
    bring the pedestrian into contact with any present disc (the robot or a pedestrian, each moving at its present
    velocity; one spawned earlier in the same call at its start velocity) within `reaction_time` [s].
    Returns the (N,) mask of those that were due but had to wait."""
    ws, rs = world.state()
    due = pending & (peds.spawn_time <= ws.time + 1e-9)
    waited = np.zeros_like(pending)
    if not due.any():
        return waited
    pos = np.vstack([ws.position, rs.position[None]])  # (N+1, 2)
    vel = np.vstack([ws.velocity, rs.velocity[None]])  # (N+1, 2)
    rad = np.concatenate([ws.radius, [rs.radius]])  # (N+1,)
    present = np.concatenate([ws.active, [True]])  # (N+1,)
    for i in np.flatnonzero(due):
        start = peds.start[i]
        velocity = np.zeros(2) if peds.start_velocity is None else peds.start_velocity[i]
        surface = np.linalg.norm(pos - start, axis=1) - rad - peds.radius[i]  # (N+1,)
        if np.any(present & (surface < clearance)):
            waited[i] = True
            continue
        if reaction_time > 0.0:
            ttc = time_to_contact(start - pos[present], velocity - vel[present], peds.radius[i] + rad[present])
            if np.any(ttc < reaction_time):
                waited[i] = True
                continue
        world.spawn(int(i), start, None if peds.start_velocity is None else velocity)
        pending[i] = False
        present[i], pos[i], vel[i] = True, start, velocity
    return waited


class EpisodeStop(Exception):  # noqa: N818 - a signal, not an error
    """Raised by a planner's plan() to end the episode at this tick as a normal end: no error, no failure kind,
    the outcome classified from what was recorded (socnav.gym ends an episode at a collision with it)."""


def run_episode(scenario: Scenario, planner: Planner, crowd: CrowdModel, seed: int,
                predictor: Forecaster | None = None, *, data_dir: str | os.PathLike[str] | None = None,
                planner_name: str = "", crowd_name: str = "", predictor_name: str = "") -> Episode:
    """Simulate one episode of `scenario` with `planner` driving the robot and `crowd` the pedestrians."""
    rng_peds, rng_crowd = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    peds = expand_pedestrians(scenario, rng_peds, data_dir)
    world = World(scenario, peds.radius)
    crowd.reset(scenario, peds, rng_crowd)
    planner.reset(scenario, seed)
    if predictor is not None:
        predictor.reset(scenario, seed)
    walls, wall_owner = scenario.world.wall_segments()
    goal = np.asarray(scenario.robot.goal, dtype=float)
    n, t_max = peds.count, scenario.num_ticks

    ped_states = np.zeros((t_max + 1, n, 4))
    ped_active = np.zeros((t_max + 1, n), dtype=bool)
    ped_cmd = np.zeros((t_max, n, 2))
    robot_states = np.zeros((t_max + 1, 4))
    robot_cmd = np.zeros((t_max, 2))
    times = np.zeros(t_max + 1)
    plan_time, crowd_time, physics_time = np.zeros(t_max), np.zeros(t_max), np.zeros(t_max)
    plans: list[PlanOutput] = []
    forecasts: list[GaussianForecast] = []
    pending = np.ones(n, dtype=bool)
    spawn_tick = np.full(n, -1, dtype=np.int64)
    delayed = np.zeros(n, dtype=bool)
    error, failure = "", FailureKind.NONE

    k = 0
    while True:
        # 1. pedestrians leave at their goals and enter when due and free
        _despawn_arrivals(world, peds, scenario)
        was_pending = pending.copy()
        delayed |= _spawn_due(world, peds, pending, scenario.physics.spawn_clearance,
                              scenario.physics.spawn_reaction_time)
        spawn_tick[was_pending & ~pending] = k
        # 2. record; stop on success or at the time limit
        ws, rs = world.state()
        times[k] = ws.time
        ped_states[k], ped_active[k], robot_states[k] = ws.states, ws.active, rs.state
        if np.linalg.norm(rs.position - goal) <= scenario.robot.goal_tolerance:
            break
        if k == t_max:
            break
        # 3. observe, predict, plan (timed here, by the harness); a failing plug-in ends the episode
        obs = Observation(time=ws.time, tick=k, dt=scenario.dt, robot=rs, goal=goal, pedestrians=ws, walls=walls)
        validate_observation(obs)
        if predictor is not None:
            try:
                forecast = predictor.forecast(obs)
                validate_forecast(forecast, ws.active)
            except Exception as exc:  # the predictor's failure is the planning stack's: planner_error
                error = f"tick {k}: predictor: {type(exc).__name__}: {exc}"
                failure = FailureKind.PREDICTOR_ERROR
                break
            obs = dataclasses.replace(obs, forecast=forecast)
        t0 = _time.perf_counter()
        try:
            out = planner.plan(obs)
        except EpisodeStop:  # the caller ends the episode here, as a normal end (e.g. a Gymnasium env's collision)
            break
        except Exception as exc:
            error = f"tick {k}: planner: {type(exc).__name__}: {exc}"
            failure = FailureKind.PLANNER_RAISED
            break
        plan_time[k] = _time.perf_counter() - t0
        velocity = np.asarray(out.velocity, dtype=float)
        if velocity.shape != (2,) or not np.all(np.isfinite(velocity)):
            error = f"tick {k}: planner: returned velocity {velocity.tolist()} (expected 2 finite numbers)"
            failure = FailureKind.PLANNER_NAN
            break
        plans.append(out)
        if predictor is not None:
            forecasts.append(forecast)
        # 4. the crowd
        t0 = _time.perf_counter()
        want = crowd.act(ws, RobotState(rs.position, rs.velocity, rs.radius), rng_crowd)
        crowd_time[k] = _time.perf_counter() - t0
        # 5. physics: clip, apply, step
        t0 = _time.perf_counter()
        ped_cmd[k], robot_cmd[k] = world.command(want, velocity)
        world.step()
        physics_time[k] = _time.perf_counter() - t0
        k += 1

    ep = Episode(
        scenario=scenario.name, seed=int(seed), planner=planner_name or type(planner).__name__,
        crowd=crowd_name or type(crowd).__name__, dt=float(scenario.dt), outcome=Outcome.TIMEOUT,
        time=times[: k + 1], ped_states=ped_states[: k + 1], ped_active=ped_active[: k + 1], ped_commands=ped_cmd[:k],
        ped_radius=peds.radius.copy(), ped_goal=peds.goal.copy(), ped_spawn_time=peds.spawn_time.copy(),
        ped_spawn_tick=spawn_tick, robot_states=robot_states[: k + 1], robot_commands=robot_cmd[:k],
        robot_radius=float(scenario.robot.radius), robot_goal=goal, robot_goal_tolerance=scenario.robot.goal_tolerance,
        walls=walls, wall_owner=wall_owner, wall_names=tuple(w.name for w in scenario.world.walls),
        bounds=tuple(float(b) for b in scenario.world.bounds), contacts=world.contacts(),
        plans=_plan_log(plans, plan_time[:k]), crowd_time_s=crowd_time[:k], physics_time_s=physics_time[:k],
        spawn_delayed=int(np.count_nonzero(delayed)), forecasts=_forecast_log(forecasts, n),
        predictor=predictor_name or ("" if predictor is None else type(predictor).__name__), error=error,
        failure=failure)
    return dataclasses.replace(ep, outcome=classify_outcome(ep))


def _plan_log(plans: list[PlanOutput], time_s: np.ndarray) -> PlanLog:
    t = len(plans)
    horizon = max((0 if p.path is None else len(p.path) for p in plans), default=0)
    path = np.full((t, horizon, 2), np.nan)
    for i, p in enumerate(plans):
        if p.path is not None and len(p.path):
            path[i, : len(p.path)] = p.path
    keys = sorted({k for p in plans for k in p.stats})
    stats = {k: np.array([float(p.stats.get(k, math.nan)) for p in plans]) for k in keys}
    return PlanLog(velocity=np.array([p.velocity for p in plans], dtype=float).reshape(t, 2),
                   status=np.array([p.status for p in plans], dtype=str), path=path, time_s=time_s, stats=stats)


def _forecast_log(forecasts: list[GaussianForecast | GaussianMixtureForecast], n: int) -> ForecastLog | None:
    if not forecasts:
        return None
    if any(isinstance(f, GaussianMixtureForecast) for f in forecasts):  # log the modes and their moments
        mix = [f if isinstance(f, GaussianMixtureForecast) else GaussianMixtureForecast.from_gaussian(f)
               for f in forecasts]
        if len({m.n_modes for m in mix}) == 1:
            moments = [m.moment_matched() for m in mix]
            return ForecastLog(mean=np.stack([g.mean for g in moments]), cov=np.stack([g.cov for g in moments]),
                               dt=float(mix[0].dt), mode_weights=np.stack([m.weights for m in mix]),
                               mode_mean=np.stack([m.mean for m in mix]), mode_cov=np.stack([m.cov for m in mix]))
        forecasts = [m.moment_matched() for m in mix]  # varying mode counts: the moments only
    return ForecastLog(mean=np.stack([f.mean for f in forecasts]), cov=np.stack([f.cov for f in forecasts]),
                       dt=float(forecasts[0].dt))


# ----------------------------------------------------------------------------------------------------------------
# The counterfactual: the same scenario and seed without the robot
# ----------------------------------------------------------------------------------------------------------------

COUNTERFACTUAL_OFFSET = 1000.0
"""The counterfactual robot parks this far [m] below and left of the world's bounds, out of everyone's reach."""


class Parked:
    """A planner that never moves (the counterfactual's robot)."""

    def reset(self, scenario: Scenario, seed: int) -> None:
        pass

    def plan(self, observation: Observation) -> PlanOutput:
        return PlanOutput(velocity=np.zeros(2))


def without_robot(scenario: Scenario) -> Scenario:
    """`scenario` with the robot removed from the pedestrians' world: it is parked COUNTERFACTUAL_OFFSET beyond the
    bounds (no contact, outside every interaction radius and spawn check) and the crowd's robot_visibility is 0.
    The pedestrian expansion and the crowd's random stream are those of the original for the same seed."""
    xmin, _, ymin, _ = scenario.world.bounds
    far = (xmin - COUNTERFACTUAL_OFFSET, ymin - COUNTERFACTUAL_OFFSET)
    robot = dataclasses.replace(scenario.robot, start=far, goal=(far[0] - 10.0 * scenario.robot.goal_tolerance, far[1]))
    return dataclasses.replace(scenario, robot=robot, crowd=dataclasses.replace(scenario.crowd, robot_visibility=0.0))


def run_counterfactual(scenario: Scenario, crowd: CrowdModel, seed: int, *,
                       data_dir: str | os.PathLike[str] | None = None, crowd_name: str = "") -> Episode:
    """The episode of `scenario` and `seed` without the robot (see `without_robot`), over the full time limit:
    what the pedestrians do undisturbed. Pedestrian indices match run_episode's for the same scenario and seed."""
    return run_episode(without_robot(scenario), Parked(), crowd, seed, data_dir=data_dir, planner_name="none",
                       crowd_name=crowd_name)
