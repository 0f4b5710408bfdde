"""The data every room shares: world state, observation, plan output, and the recorded Episode.

All state is frozen dataclasses of numpy arrays; shapes and units are in the docstrings. N is the number of
pedestrians of the episode (fixed; `active` masks say who is in the world), T the number of control ticks.
Serialization (`save_episode` / `load_episode`: one .npz of arrays plus one .json of everything else) is derived
from `dataclasses.fields` in one place (`_flatten` / `_unflatten`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from mairl.types import GaussianForecast, GaussianMixtureForecast

ROBOT = -1
"""Contact participant code of the robot (pedestrians are 0..N-1)."""
WALL = -2
"""Contact participant code of a wall (ContactLog.wall holds which one)."""

FORMAT_VERSION = 1


class Outcome(StrEnum):
    """How an episode ended: exactly one per episode, decided by `socnav.metrics.outcome.classify_outcome` in the
    priority order planner_error > collision > success > timeout."""

    SUCCESS = "success"
    """The robot came within its goal tolerance before the time limit, with no collision before."""
    COLLISION = "collision"
    """The robot collided with a pedestrian (a collision event, see socnav.metrics.safety); the episode goes on
    (collisions are recorded, they do not end it), but it can no longer succeed."""
    TIMEOUT = "timeout"
    """The time limit was reached first, without a collision."""
    PLANNER_ERROR = "planner_error"
    """The planner (or its predictor) raised or returned a non-finite command; the episode ended at that tick and
    Episode.error keeps the message and Episode.failure its kind."""


class FailureKind(StrEnum):
    """Why a job did not run to its end: the `failure` of an Episode (the first three, set by
    socnav.rollout.run_episode with outcome planner_error) and of a batch row (also the last three, set by
    socnav.batch for a job without an episode). The values are the strings of the episodes.csv column."""

    NONE = ""
    """The episode ran to its end (success, collision or timeout)."""
    PLANNER_RAISED = "planner_raised"
    """The planner's plan() raised."""
    PLANNER_NAN = "planner_nan"
    """The planner returned a non-finite or malformed velocity (not 2 finite numbers)."""
    PREDICTOR_ERROR = "predictor_error"
    """The predictor raised or returned a bad forecast (NaN, wrong shape)."""
    WALL_CLOCK = "wall_clock"
    """socnav.batch: the job exceeded its wall-clock limit (no episode)."""
    CRASH = "crash"
    """socnav.batch: the simulation itself raised (no episode)."""
    WORKER_DIED = "worker_died"
    """socnav.batch: the job raised SystemExit/KeyboardInterrupt, or its worker process died (no episode)."""


EPISODE_FAILURES = (FailureKind.PLANNER_RAISED, FailureKind.PLANNER_NAN, FailureKind.PREDICTOR_ERROR)
"""The failure kinds an episode can have (each with outcome planner_error)."""


@dataclass(frozen=True, eq=False)
class WorldState:
    """Pedestrians at one instant. All arrays are (N, ...); rows of inactive pedestrians hold their last (or
    first) position and zero velocity.

    time [s], tick (control tick index), position (N, 2) [m], velocity (N, 2) [m/s], active (N,) bool,
    radius (N,) [m].
    """

    time: float
    tick: int
    position: np.ndarray
    velocity: np.ndarray
    active: np.ndarray
    radius: np.ndarray

    @property
    def states(self) -> np.ndarray:
        """(N, 4): px, py, vx, vy [m, m/s]."""
        return np.concatenate([self.position, self.velocity], axis=1)


@dataclass(frozen=True, eq=False)
class RobotState:
    """The robot at one instant: position (2,) [m], velocity (2,) [m/s], radius [m]."""

    position: np.ndarray
    velocity: np.ndarray
    radius: float

    @property
    def state(self) -> np.ndarray:
        """(4,): px, py, vx, vy."""
        return np.concatenate([self.position, self.velocity])


@dataclass(frozen=True, eq=False)
class Observation:
    """What a planner sees at a tick.

    time [s], tick, dt (control period) [s]; robot: the robot's state; goal (2,) [m];
    pedestrians: the world state of all N pedestrians (use pedestrians.active); walls (S, 2, 2) [m] wall edges;
    forecast: the predictor's output for this tick, or None.
    """

    time: float
    tick: int
    dt: float
    robot: RobotState
    goal: np.ndarray
    pedestrians: WorldState
    walls: np.ndarray
    forecast: GaussianForecast | GaussianMixtureForecast | None = None


@dataclass(frozen=True, eq=False)
class PlanOutput:
    """A planner's answer for one tick.

    velocity (2,) [m/s]: desired robot velocity (the harness clips it to the speed and acceleration limits);
    path (H, 2) [m] or None: the planned positions, if the planner has them; status: free-form solver status
    ("ok" when there is nothing to say); stats: named scalar diagnostics (slack, iterations, ...).
    """

    velocity: np.ndarray
    path: np.ndarray | None = None
    status: str = "ok"
    stats: Mapping[str, float] = field(default_factory=lambda: types.MappingProxyType({}))


@dataclass(frozen=True, eq=False)
class ContactLog:
    """Contacts, one record per touch (a pymunk `begin` event), in time order. All arrays are (C,).

    tick: control tick; time [s]: end of the substep in which the touch began; a, b: participants
    (pedestrian index >= 0, ROBOT or WALL), ordered pedestrians first (a < b between two), then the robot, then
    the wall: (i, j), (i, ROBOT), (i, WALL), (ROBOT, WALL);
    wall: index into Episode.wall_names when a participant is WALL, else -1;
    impulse [N s]: magnitude of the contact impulse applied in the substep where the touch began.
    """

    tick: np.ndarray
    time: np.ndarray
    a: np.ndarray
    b: np.ndarray
    wall: np.ndarray
    impulse: np.ndarray

    @property
    def count(self) -> int:
        return int(self.tick.shape[0])

    @staticmethod
    def empty() -> ContactLog:
        i, f = np.zeros(0, dtype=np.int64), np.zeros(0)
        return ContactLog(tick=i, time=f, a=i, b=i, wall=i, impulse=f)


@dataclass(frozen=True, eq=False)
class PlanLog:
    """The planner's outputs per tick. velocity (T, 2) [m/s] as returned (before clipping); status (T,) str;
    path (T, H, 2) [m], NaN where a planner gave no (or a shorter) path, H = 0 when it never did;
    time_s (T,) [s]: wall-clock time of each plan() call, measured by the harness;
    stats: name -> (T,) array of the PlanOutput.stats values (NaN where absent)."""

    velocity: np.ndarray
    status: np.ndarray
    path: np.ndarray
    time_s: np.ndarray
    stats: Mapping[str, np.ndarray] = field(default_factory=lambda: types.MappingProxyType({}))


@dataclass(frozen=True, eq=False)
class ForecastLog:
    """The forecasts the planner saw, stacked over ticks: mean (T, N, H, 2) [m], cov (T, N, H, 2, 2) [m^2], step
    dt [s]; :meth:`at` gives tick k's forecast back. Gaussian-mixture forecasts (K modes) are logged with their
    mixture mean and moment-matched covariance in ``mean``/``cov`` and their modes in ``mode_weights``
    (T, N, K), ``mode_mean`` (T, N, K, H, 2) and ``mode_cov`` (T, N, K, H, 2, 2) (None for Gaussians)."""

    mean: np.ndarray
    cov: np.ndarray
    dt: float
    mode_weights: np.ndarray | None = None
    mode_mean: np.ndarray | None = None
    mode_cov: np.ndarray | None = None

    def at(self, tick: int) -> GaussianForecast | GaussianMixtureForecast:
        """The forecast the planner saw at `tick` (views of the logged arrays)."""
        if self.mode_weights is not None and self.mode_mean is not None and self.mode_cov is not None:
            return GaussianMixtureForecast(self.mode_weights[tick], self.mode_mean[tick], self.mode_cov[tick], self.dt)
        return GaussianForecast(mean=self.mean[tick], cov=self.cov[tick], dt=self.dt)

    def mixture(self, tick: int) -> GaussianMixtureForecast:
        """Tick `tick`'s forecast as a mixture (a logged Gaussian is K = 1)."""
        f = self.at(tick)
        return f if isinstance(f, GaussianMixtureForecast) else GaussianMixtureForecast.from_gaussian(f)


@dataclass(frozen=True, eq=False)
class Episode:
    """One recorded episode. T ticks, states at T + 1 instants, N pedestrians, S wall edges.

    time (T+1,) [s]. Pedestrians: ped_states (T+1, N, 4) [m, m/s] (px, py, vx, vy), ped_active (T+1, N) bool,
    ped_commands (T, N, 2) [m/s] desired velocities as applied (after clipping), ped_radius (N,) [m],
    ped_goal (N, 2) [m], ped_spawn_time (N,) [s] scheduled, ped_spawn_tick (N,) actual (-1: never spawned).
    Robot: robot_states (T+1, 4), robot_commands (T, 2) [m/s] as applied, robot_radius [m], robot_goal (2,) [m],
    robot_goal_tolerance [m]. Walls: walls (S, 2, 2) [m], wall_owner (S,) index into wall_names.
    crowd_time_s, physics_time_s (T,) [s]: wall-clock per tick. spawn_delayed: pedestrians whose spawn waited
    for a free start. bounds: (xmin, xmax, ymin, ymax) [m] of the world. forecasts: what the planner saw (None
    without a predictor); predictor: its name ("" for none); error: the message of a planner_error ("" otherwise);
    failure: its kind (FailureKind.NONE otherwise).
    """

    scenario: str
    seed: int
    planner: str
    crowd: str
    dt: float
    outcome: Outcome
    time: np.ndarray
    ped_states: np.ndarray
    ped_active: np.ndarray
    ped_commands: np.ndarray
    ped_radius: np.ndarray
    ped_goal: np.ndarray
    ped_spawn_time: np.ndarray
    ped_spawn_tick: np.ndarray
    robot_states: np.ndarray
    robot_commands: np.ndarray
    robot_radius: float
    robot_goal: np.ndarray
    robot_goal_tolerance: float
    walls: np.ndarray
    wall_owner: np.ndarray
    wall_names: tuple[str, ...]
    bounds: tuple[float, float, float, float]
    contacts: ContactLog
    plans: PlanLog
    crowd_time_s: np.ndarray
    physics_time_s: np.ndarray
    spawn_delayed: int = 0
    forecasts: ForecastLog | None = None
    predictor: str = ""
    error: str = ""
    failure: FailureKind = FailureKind.NONE

    def __post_init__(self) -> None:
        if self.failure is not FailureKind.NONE and self.failure not in EPISODE_FAILURES:
            raise ValueError(f"Episode.failure: {self.failure!r} is not a failure an episode can have (expected one of "
                             f"{', '.join(f.value for f in EPISODE_FAILURES)}, or FailureKind.NONE)")

    @property
    def num_ticks(self) -> int:
        return int(self.robot_commands.shape[0])

    @property
    def num_pedestrians(self) -> int:
        return int(self.ped_states.shape[1])

    @property
    def duration_s(self) -> float:
        """Simulated time [s]."""
        return float(self.time[-1] - self.time[0])


# ----------------------------------------------------------------------------------------------------------------
# Input checks at the planner boundary
# ----------------------------------------------------------------------------------------------------------------


def _first_bad(value: Any) -> int | None:
    """Flat index of the first non-finite entry of `value`, or None."""
    bad = np.flatnonzero(~np.isfinite(np.asarray(value, dtype=float)))
    return int(bad[0]) if bad.size else None


def validate_forecast(forecast: GaussianForecast | GaussianMixtureForecast, active: np.ndarray) -> None:
    """Raise ValueError naming the field when `forecast` has the wrong shape or a NaN/inf for a present pedestrian.

    active (N,) bool: which pedestrians are present (rows of absent ones are not checked). Expected shapes:
    mean (N, H, 2), cov (N, H, 2, 2), dt > 0; a mixture is checked mode by mode (its constructor checked the
    weights).
    """
    if isinstance(forecast, GaussianMixtureForecast):
        n = int(np.asarray(active).shape[0])
        if forecast.n_agents != n:
            raise ValueError(f"forecast.mean: expected {n} agents, got a mixture of {forecast.n_agents}")
        for k in range(forecast.n_modes):
            validate_forecast(GaussianForecast(forecast.mean[:, k], forecast.cov[:, k], forecast.dt), active)
        return
    n = int(np.asarray(active).shape[0])
    mean, cov = np.asarray(forecast.mean), np.asarray(forecast.cov)
    if mean.ndim != 3 or mean.shape[0] != n or mean.shape[2] != 2:
        raise ValueError(f"forecast.mean: expected shape ({n}, H, 2), got {mean.shape}")
    if cov.shape != (*mean.shape, 2):
        raise ValueError(f"forecast.cov: expected shape {(*mean.shape, 2)}, got {cov.shape}")
    if not (np.isfinite(forecast.dt) and forecast.dt > 0.0):
        raise ValueError(f"forecast.dt: expected a finite value > 0, got {forecast.dt}")
    act = np.asarray(active, dtype=bool)
    for name, arr in (("forecast.mean", mean), ("forecast.cov", cov)):
        rows = np.flatnonzero(act)
        bad = _first_bad(arr[rows])
        if bad is not None:
            ped = int(rows[bad // int(np.prod(arr.shape[1:]))])
            raise ValueError(f"{name}: NaN or inf for pedestrian {ped}")


def validate_observation(observation: Observation) -> None:
    """Raise ValueError naming the field when `observation` holds a NaN or inf (pedestrian arrays: present rows
    only), or a forecast that fails `validate_forecast`. Called by the harness before every plan()."""
    ws = observation.pedestrians
    act = np.asarray(ws.active, dtype=bool)
    fields: list[tuple[str, Any]] = [
        ("time", observation.time), ("dt", observation.dt),
        ("robot.position", observation.robot.position), ("robot.velocity", observation.robot.velocity),
        ("robot.radius", observation.robot.radius), ("goal", observation.goal), ("walls", observation.walls),
    ]
    for name, value in fields:
        if _first_bad(value) is not None:
            raise ValueError(f"observation.{name}: NaN or inf ({np.asarray(value).tolist()})")
    for name, arr in (("position", ws.position), ("velocity", ws.velocity), ("radius", ws.radius)):
        arr = np.asarray(arr, dtype=float)
        rows = np.flatnonzero(act)
        bad = _first_bad(arr[rows])
        if bad is not None:
            ped = int(rows[bad // max(int(np.prod(arr.shape[1:])), 1)])
            raise ValueError(f"observation.pedestrians.{name}: NaN or inf for pedestrian {ped}")
    if observation.forecast is not None:
        validate_forecast(observation.forecast, act)


# ----------------------------------------------------------------------------------------------------------------
# Serialization, derived from dataclasses.fields in one place
# ----------------------------------------------------------------------------------------------------------------


def _field_kind(tp: Any) -> tuple[str, Any]:
    """Classify a field type: ('array'|'dataclass'|'mapping'|'enum'|'tuple'|'scalar', inner type)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        tp = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is np.ndarray:
        return "array", tp
    if dataclasses.is_dataclass(tp):
        return "dataclass", tp
    if origin in (Mapping, dict):
        return "mapping", args[1]
    if isinstance(tp, type) and issubclass(tp, Enum):
        return "enum", tp
    if origin is tuple:
        return "tuple", tp
    return "scalar", tp


def _flatten(obj: Any, prefix: str, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        key, value = prefix + f.name, getattr(obj, f.name)
        kind, _ = _field_kind(hints[f.name])
        if value is None:
            meta[key] = None
        elif kind == "array":
            arrays[key] = np.asarray(value)
        elif kind == "dataclass":
            meta[key] = {}
            _flatten(value, key + ".", arrays, meta)
        elif kind == "mapping":
            meta[key] = sorted(value)
            for k, v in value.items():
                arrays[f"{key}.{k}"] = np.asarray(v)
        elif kind == "enum":
            meta[key] = value.value
        elif kind == "tuple":
            meta[key] = list(value)
        else:
            meta[key] = value


def _unflatten(cls: type, prefix: str, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = prefix + f.name
        kind, inner = _field_kind(hints[f.name])
        if key not in meta and key not in arrays and f.default is not dataclasses.MISSING:
            continue  # a field added after the file was written: its default
        if key in meta and meta[key] is None:
            kwargs[f.name] = None
        elif kind == "array":
            kwargs[f.name] = arrays[key]
        elif kind == "dataclass":
            kwargs[f.name] = _unflatten(inner, key + ".", arrays, meta)
        elif kind == "mapping":
            kwargs[f.name] = types.MappingProxyType({k: arrays[f"{key}.{k}"] for k in meta[key]})
        elif kind == "enum":
            kwargs[f.name] = inner(meta[key])
        elif kind == "tuple":
            kwargs[f.name] = tuple(meta[key])
        else:
            kwargs[f.name] = meta[key]
    return cls(**kwargs)


def episode_paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """The (.npz, .json) pair of an episode path given with or without a suffix."""
    p = Path(path)
    if p.suffix in (".npz", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".npz"), p.with_name(p.name + ".json")


def save_episode(episode: Episode, path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """Write `path`.npz (arrays, no pickles) and `path`.json (everything else); returns both paths."""
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {}
    _flatten(episode, "", arrays, meta)
    npz, js = episode_paths(path)
    npz.parent.mkdir(parents=True, exist_ok=True)
    with npz.open("wb") as fh:
        np.savez_compressed(fh, **arrays)
    js.write_text(json.dumps({"format_version": FORMAT_VERSION, "fields": meta}, indent=1) + "\n")
    return npz, js


def legacy_failure(outcome: Outcome, error: str) -> FailureKind:
    """The failure kind of an episode saved before Episode.failure existed, derived once from its run_episode
    message ('tick K: predictor: ...', 'tick K: planner: returned velocity ...', 'tick K: planner: ...'); used only
    by load_episode for such files."""
    if outcome is not Outcome.PLANNER_ERROR:
        return FailureKind.NONE
    if ": predictor:" in error:
        return FailureKind.PREDICTOR_ERROR
    if "returned velocity" in error:
        return FailureKind.PLANNER_NAN
    return FailureKind.PLANNER_RAISED


def load_episode(path: str | os.PathLike[str]) -> Episode:
    """Read an episode written by save_episode (`path` with or without .npz/.json). A file written before
    Episode.failure existed (no 'failure' field) gets the kind its outcome and message say (legacy_failure)."""
    npz, js = episode_paths(path)
    doc = json.loads(js.read_text())
    if doc.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{js}: format_version {doc.get('format_version')!r}, expected {FORMAT_VERSION}")
    with np.load(npz, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    episode = _unflatten(Episode, "", arrays, doc["fields"])
    if "failure" not in doc["fields"]:
        episode = dataclasses.replace(episode, failure=legacy_failure(episode.outcome, episode.error))
    return episode
