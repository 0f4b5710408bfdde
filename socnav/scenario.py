"""Scenarios: frozen configuration dataclasses, the TOML loader and the expansion of flows into pedestrians.

`load_scenario(path)` is the only TOML parser of the project. It converts the file into the dataclasses below by
walking their fields (type hints), so every table rejects unknown keys, every value is type-checked, and every
error names the file and the key path, e.g. ``scenarios/x.toml: pedestrians[2].start: inside wall 'corner_ne'``.

`expand_pedestrians(scenario, rng)` turns explicit agents, flows and a replay window into one fixed set of
`Pedestrians` (arrays, one row per pedestrian of the episode), deterministically from an `np.random.Generator`.

Units: metres, seconds, m/s, m/s^2, kg. Points are (x, y) pairs in the world frame.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from socnav.geometry import point_in_polygon, point_segment_distance, polygon_segments

Vec2 = tuple[float, float]
Bounds = tuple[float, float, float, float]

SPEEDWAY_FRAME_DT = 0.1
"""Frame period of the Speedway recordings [s] (10 Hz)."""


class ScenarioError(ValueError):
    """A scenario file (or a Scenario built in code) is invalid; the message names the file and the key path."""

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source = source
        self.key = key
        self.message = message
        prefix = f"{source}: " if source else ""
        super().__init__(f"{prefix}{key}: {message}" if key else f"{prefix}{message}")


class _FieldError(ValueError):
    """Raised by `__post_init__` checks; `field` is the offending key relative to the dataclass."""

    def __init__(self, field_name: str, message: str) -> None:
        self.field = field_name
        self.message = message
        super().__init__(f"{field_name}: {message}")


def _require(condition: bool, field_name: str, message: str) -> None:
    if not condition:
        raise _FieldError(field_name, message)


def _toml_key(name: str) -> dict[str, str]:
    """Field metadata: the key of this field in the TOML file when it differs from the attribute name."""
    return {"toml": name}


ALLOW_INF = types.MappingProxyType({"allow_inf": True})
"""Field metadata: this float field (or the floats inside it) may be +-inf in a file. Every other float must be
finite, and nan is rejected everywhere."""

DT_MIN = 0.01
"""Smallest control period a scenario file may set [s]."""
DT_MAX = 0.5
"""Largest control period a scenario file may set [s]."""
TUNNEL_MARGIN = 0.5
"""A body may sink at most this fraction of the way to an obstacle's centre line (see check_timestep)."""


# ----------------------------------------------------------------------------------------------------------------
# Configuration dataclasses (the schema). Every field has a default unless the file must give it.
# ----------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Wall:
    """A static obstacle: a closed polygon (building outline) or an open polyline (a segment is two points)."""

    name: str
    """Unique name, used in error messages and contact records."""
    points: tuple[Vec2, ...]
    """Vertices [m]; a closed wall joins the last vertex back to the first."""
    closed: bool = True
    """True: polygon (its inside is solid); False: polyline/segment."""

    def __post_init__(self) -> None:
        _require(len(self.points) >= (3 if self.closed else 2), "points",
                 f"a {'closed' if self.closed else 'open'} wall needs at least {3 if self.closed else 2} points")

    def segments(self) -> np.ndarray:
        """Edges as an array (S, 2, 2) [m]: segment s goes from [s, 0] to [s, 1]."""
        return polygon_segments(np.asarray(self.points, dtype=float), self.closed)


@dataclass(frozen=True)
class Arm:
    """One entrance/exit of the walkable area (an arm of an intersection, the end of a corridor)."""

    name: str
    mouth: Vec2
    """Centre of the arm's end, where flows enter and leave [m]."""
    inward: Vec2
    """Direction pointing from the mouth into the world (any length, normalized on use)."""
    half_width: float = 1.0
    """Half-width of the band across the mouth where pedestrian centres enter and leave [m]."""

    def __post_init__(self) -> None:
        _require(math.hypot(*self.inward) > 1e-9, "inward", "must be a non-zero direction")
        _require(self.half_width >= 0.0, "half_width", "must be >= 0")

    @property
    def direction(self) -> np.ndarray:
        """Unit inward direction (2,)."""
        d = np.asarray(self.inward, dtype=float)
        return d / np.linalg.norm(d)


@dataclass(frozen=True)
class WorldSpec:
    """Geometry: walls and arms. `bounds` is the drawing and sanity box (xmin, xmax, ymin, ymax) [m]."""

    bounds: Bounds = (-20.0, 20.0, -10.0, 15.0)
    walls: tuple[Wall, ...] = ()
    arms: tuple[Arm, ...] = ()

    def __post_init__(self) -> None:
        _require(self.bounds[0] < self.bounds[1] and self.bounds[2] < self.bounds[3], "bounds",
                 "must be (xmin, xmax, ymin, ymax) with xmin < xmax and ymin < ymax")
        for kind, items in (("walls", self.walls), ("arms", self.arms)):
            names = [x.name for x in items]
            for i, n in enumerate(names):
                _require(n not in names[:i], f"{kind}[{i}].name", f"duplicate name '{n}'")

    def arm(self, name: str) -> Arm:
        for a in self.arms:
            if a.name == name:
                return a
        raise KeyError(name)

    def wall_segments(self) -> tuple[np.ndarray, np.ndarray]:
        """All wall edges (S, 2, 2) [m] and the index of the wall each edge belongs to (S,)."""
        if not self.walls:
            return np.zeros((0, 2, 2)), np.zeros(0, dtype=np.int64)
        segs = [w.segments() for w in self.walls]
        owner = np.concatenate([np.full(len(s), i, dtype=np.int64) for i, s in enumerate(segs)])
        return np.concatenate(segs, axis=0), owner


@dataclass(frozen=True)
class RobotSpec:
    """The robot: a disc with a holonomic velocity command."""

    start: Vec2
    goal: Vec2
    goal_tolerance: float = 0.3
    """Success when the robot centre is within this distance of the goal [m]."""
    radius: float = 0.3
    """Disc radius [m]."""
    max_speed: float = 1.5
    """Speed limit [m/s]."""
    max_accel: float = 1.0
    """Acceleration limit [m/s^2]."""
    preferred_speed: float = 1.2
    """Cruise speed of simple planners [m/s]."""

    def __post_init__(self) -> None:
        for name in ("goal_tolerance", "radius", "max_speed", "max_accel", "preferred_speed"):
            _require(getattr(self, name) > 0.0, name, "must be > 0")
        _require(self.preferred_speed <= self.max_speed, "preferred_speed", "must be <= max_speed")


@dataclass(frozen=True)
class PedestrianSpec:
    """An explicit pedestrian."""

    start: Vec2
    goal: Vec2
    via: tuple[Vec2, ...] = ()
    """Waypoints between start and goal [m], visited in order."""
    preferred_speed: float = 1.3
    """[m/s]"""
    radius: float = 0.25
    """[m]"""
    spawn_time: float = 0.0
    """Time the pedestrian enters the world [s] (delayed while its start is occupied)."""

    def __post_init__(self) -> None:
        _require(self.preferred_speed > 0.0, "preferred_speed", "must be > 0")
        _require(self.radius > 0.0, "radius", "must be > 0")
        _require(self.spawn_time >= 0.0, "spawn_time", "must be >= 0")


@dataclass(frozen=True)
class SpeedDistribution:
    """Normal distribution of preferred speeds, clipped to [min, max] [m/s]."""

    mean: float = 1.3
    std: float = 0.1
    min: float = 1.0
    max: float = 1.6

    def __post_init__(self) -> None:
        _require(self.std >= 0.0, "std", "must be >= 0")
        _require(0.0 < self.min <= self.mean <= self.max, "mean", "must satisfy 0 < min <= mean <= max")


@dataclass(frozen=True)
class FlowSpec:
    """A stream of pedestrians from one arm to another: Poisson arrivals at `rate` pedestrians per second.

    Each pedestrian keeps a lateral position s * half_width (s ~ U(-1, 1), relative to its walking direction) from
    entry to exit; a turning pedestrian walks via the intersection of its entry and exit lane lines.
    """

    from_arm: str = field(metadata=_toml_key("from"))
    """Name of the entry arm (TOML key `from`)."""
    to_arm: str = field(metadata=_toml_key("to"))
    """Name of the exit arm (TOML key `to`)."""
    rate: float
    """Mean arrival rate [pedestrians/s]."""
    speed: SpeedDistribution = SpeedDistribution()
    radius: float = 0.25
    """[m]"""
    start_time: float = 0.0
    """First arrival not before this time [s]."""
    end_time: float = field(default=math.inf, metadata=ALLOW_INF)
    """No arrivals at or after this time [s] (default: the whole episode; inf allowed)."""
    warmup: float = 0.0
    """Arrivals are simulated from start_time - warmup; those before t = 0 start part-way along their route [s]."""

    def __post_init__(self) -> None:
        _require(self.rate >= 0.0, "rate", "must be >= 0")
        _require(self.radius > 0.0, "radius", "must be > 0")
        _require(self.start_time >= 0.0, "start_time", "must be >= 0")
        _require(self.end_time > self.start_time, "end_time", "must be > start_time")
        _require(self.warmup >= 0.0, "warmup", "must be >= 0")
        _require(self.from_arm != self.to_arm, "to", f"must differ from 'from' ('{self.from_arm}')")


@dataclass(frozen=True)
class ReplaySpec:
    """A window of a Speedway recording (CSV: frame, agent_id, agent_class, x_m, y_m, speed_kmh, ...) at 10 Hz."""

    file: str
    """Path relative to the data directory (CLI --data-dir, env SOCNAV_DATA, default <repo>/../shared/data), else to
    the scenario file's directory; outside both only with --allow-outside-paths."""
    duration: float
    """Length of the window [s]."""
    start_frame: int = 0
    classes: tuple[str, ...] = ("pedestrian",)
    """agent_class values to keep."""
    region: Bounds | None = None
    """Keep only points inside (xmin, xmax, ymin, ymax) [m]; default: world.bounds."""
    radius: float = 0.25
    """Disc radius of replayed agents [m]."""
    min_frames: int = 5
    """Track pieces shorter than this many frames are left out (and counted)."""

    def __post_init__(self) -> None:
        _require(self.duration > 0.0, "duration", "must be > 0")
        _require(self.start_frame >= 0, "start_frame", "must be >= 0")
        _require(self.radius > 0.0, "radius", "must be > 0")
        _require(self.min_frames >= 2, "min_frames", "must be >= 2")


@dataclass(frozen=True)
class SocialForceParams:
    """Radius-aware Helbing-Molnar social force, per unit mass (accelerations) [m/s^2, m, s]."""

    tau: float = 0.5
    """Relaxation time of the goal attraction [s]."""
    ped_strength: float = 5.0
    """Pedestrian repulsion at contact [m/s^2]."""
    ped_range: float = 0.5
    """Decay length of the pedestrian repulsion in surface distance [m]."""
    anisotropy: float = 0.35
    """Weight of interactions behind a pedestrian (1 = isotropic, 0 = only ahead)."""
    wall_strength: float = 5.0
    """Wall repulsion at contact [m/s^2]."""
    wall_range: float = 0.2
    """Decay length of the wall repulsion [m]."""
    robot_strength: float = 5.0
    """Robot repulsion at contact before the robot_visibility scale [m/s^2]."""
    robot_range: float = 0.5
    """Decay length of the robot repulsion [m]."""
    max_speed_factor: float = 1.3
    """Speed cap as a multiple of the preferred speed."""
    cutoff: float = 5.0
    """Interactions beyond this surface distance are ignored [m]."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _require(getattr(self, f.name) >= 0.0, f.name, "must be >= 0")
        for name in ("tau", "ped_range", "wall_range", "robot_range", "max_speed_factor"):
            _require(getattr(self, name) > 0.0, name, "must be > 0")
        _require(self.anisotropy <= 1.0, "anisotropy", "must be in [0, 1]")


@dataclass(frozen=True)
class MairlCrowdParams:
    """Settings of the MAIRL game crowd (receding-horizon max-ent games over neighbour groups).

    The defaults keep a 60 s intersection_dense episode with 20+ pedestrians above 20x real time on one core
    (results/bench/sim_mairl.md): games of at most 6 agents over 3 s, re-solved every second; between passes every
    pedestrian follows its game's feedback policy, which reacts to the others at every tick.
    """

    replan_every: int = 10
    """Re-solve the games every this many control ticks."""
    neighbour_radius: float = 6.0
    """Pedestrians (and the robot) within this distance share a game [m]."""
    max_game_size: int = 6
    """Cap on the number of agents in one game."""
    horizon: int = 10
    """Game horizon [steps of game_dt]."""
    game_dt: float = 0.3
    """Time step of the game [s]."""
    temperature: float = 1.0
    """Max-ent temperature of the sampled policy (0 = deterministic Nash means)."""
    terminal_goal_scale: float = 10.0
    """The goal feature at the horizon weighs this many stage steps (use the value the weights were fitted with)."""
    solver_tol: float = 0.1
    """Game solver convergence: trajectory change below this [m or m/s] (GameSolverConfig.tol)."""
    max_iterations: int = 8
    """Game solver iteration budget per solve (GameSolverConfig.max_iterations); unconverged solves are counted."""
    weights: str = ""
    """Path of a weights JSON (mairl fit); empty: the weights shipped with the package. A relative path is taken
    from the scenario file's directory; outside it and the data directory only with --allow-outside-paths."""

    def __post_init__(self) -> None:
        _require(self.replan_every >= 1, "replan_every", "must be >= 1")
        _require(self.neighbour_radius > 0.0, "neighbour_radius", "must be > 0")
        _require(self.max_game_size >= 1, "max_game_size", "must be >= 1")
        _require(self.horizon >= 1, "horizon", "must be >= 1")
        _require(self.game_dt > 0.0, "game_dt", "must be > 0")
        _require(self.temperature >= 0.0, "temperature", "must be >= 0")
        _require(self.terminal_goal_scale >= 0.0, "terminal_goal_scale", "must be >= 0")
        _require(self.solver_tol > 0.0, "solver_tol", "must be > 0")
        _require(self.max_iterations >= 1, "max_iterations", "must be >= 1")


@dataclass(frozen=True)
class CrowdSpec:
    """Which crowd model drives the pedestrians, and the parameters shared by all models."""

    model: str = "social_force"
    """Name in the crowd registry (socnav.crowd): social_force, cv, replay, mairl, ..."""
    robot_visibility: float = 1.0
    """How visible the robot is to pedestrians in [0, 1]: 0 = ignored, 1 = seen like a pedestrian."""
    goal_tolerance: float = 0.5
    """A pedestrian leaves the world within this distance of its goal [m]."""
    waypoint_radius: float = 1.0
    """A waypoint counts as reached within this distance (or once passed) [m]."""
    max_speed: float = 2.5
    """Pedestrian speed limit applied by the physics [m/s]."""
    max_accel: float = 5.0
    """Pedestrian acceleration limit applied by the physics [m/s^2]."""
    social_force: SocialForceParams = SocialForceParams()
    mairl: MairlCrowdParams = MairlCrowdParams()

    def __post_init__(self) -> None:
        _require(0.0 <= self.robot_visibility <= 1.0, "robot_visibility", "must be in [0, 1]")
        for name in ("goal_tolerance", "waypoint_radius", "max_speed", "max_accel"):
            _require(getattr(self, name) > 0.0, name, "must be > 0")


@dataclass(frozen=True)
class PhysicsSpec:
    """The pymunk world."""

    substeps: int = 10
    """Physics substeps per control tick."""
    iterations: int = 10
    """Contact solver iterations per substep."""
    collision_slop: float = 0.005
    """Overlap allowed before the solver pushes apart [m]."""
    collision_bias: float = 1e-6
    """Fraction of an overlap left uncorrected after 1 s (pymunk's default 0.0018 lets driven discs sink ~3.5 cm)."""
    wall_radius: float = 0.05
    """Half-thickness of wall segments [m]."""
    pedestrian_mass: float = 70.0
    """[kg]"""
    robot_mass: float = 50.0
    """[kg]"""
    spawn_clearance: float = 0.05
    """A spawn waits until no disc is within this surface distance of its start [m]."""

    def __post_init__(self) -> None:
        _require(1 <= self.substeps <= 1000, "substeps", "must be in [1, 1000]")
        _require(1 <= self.iterations <= 1000, "iterations", "must be in [1, 1000]")
        for name in ("collision_slop", "wall_radius", "spawn_clearance"):
            _require(getattr(self, name) >= 0.0, name, "must be >= 0")
        _require(0.0 < self.collision_bias < 1.0, "collision_bias", "must be in (0, 1)")
        for name in ("pedestrian_mass", "robot_mass"):
            _require(getattr(self, name) > 0.0, name, "must be > 0")


@dataclass(frozen=True)
class LimitsSpec:
    """Caps that keep one episode's memory and run time bounded. They are checked when a file is loaded, from
    expected values (deterministic, no sampling); a scenario that needs more raises them here, explicitly."""

    max_pedestrians: int = 500
    """Expected pedestrians per episode: explicit ones + per flow rate x (min(end_time, duration) - start_time +
    warmup)."""
    max_alive: int = 200
    """Expected pedestrians in the world at once: explicit ones + per flow rate x min(walk time of its route at the
    mean speed, its arrival window)."""
    max_ticks: int = 36_000
    """Control ticks per episode, duration / dt (and frames of a replay window): one hour at dt = 0.1 s."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _require(getattr(self, f.name) >= 1, f.name, "must be >= 1")


@dataclass(frozen=True)
class Scenario:
    """One scenario file. Pedestrians come from `pedestrians`, `flows` and/or `replay` (see expand_pedestrians)."""

    robot: RobotSpec
    name: str = ""
    """Defaults to the file stem."""
    description: str = ""
    dt: float = 0.1
    """Control period [s]."""
    duration: float = 60.0
    """Time limit of an episode [s]."""
    seeds: tuple[int, ...] = (0,)
    """Default seeds of `socnav run`."""
    world: WorldSpec = WorldSpec()
    pedestrians: tuple[PedestrianSpec, ...] = ()
    flows: tuple[FlowSpec, ...] = ()
    replay: ReplaySpec | None = None
    crowd: CrowdSpec = CrowdSpec()
    physics: PhysicsSpec = PhysicsSpec()
    limits: LimitsSpec = LimitsSpec()
    expected: Mapping[str, tuple[float, float]] = field(default_factory=lambda: types.MappingProxyType({}),
                                                        metadata=ALLOW_INF)
    """Metric bands for CI: metric name -> [lo, hi] (inclusive; inf allowed)."""
    source: str = field(default="", metadata={"toml": None})
    """File the scenario was loaded from (not a TOML key)."""

    def __post_init__(self) -> None:
        try:
            self._check()
        except _FieldError as e:
            if not self.source:
                raise
            # a loaded scenario changed in code (dataclasses.replace, e.g. a suite case's duration): name its file
            raise ScenarioError(self.source, e.field, e.message) from None

    def _check(self) -> None:
        _require(self.dt > 0.0, "dt", "must be > 0")
        _require(self.duration > 0.0, "duration", "must be > 0")
        if math.isfinite(self.dt) and math.isfinite(self.duration):
            # the episode ends at tick num_ticks, time num_ticks x dt: that must be the time limit itself, so that no
            # time (to goal) can exceed the duration
            ticks = self.duration / self.dt
            n = round(ticks)
            _require(n >= 1 and abs(ticks - n) <= 1e-9 * max(1, n), "duration",
                     f"{self.duration:g} s is not a whole number of ticks of dt = {self.dt:g} s ({ticks:.6g} ticks): "
                     "the last tick would end after the time limit; use "
                     + " or ".join(f"{k * self.dt:g}" for k in (math.floor(ticks), math.floor(ticks) + 1) if k >= 1))
        _require(len(self.seeds) >= 1, "seeds", "must list at least one seed")
        for k, band in self.expected.items():
            _require(band[0] <= band[1], f"expected.{k}", f"band must be [lo, hi] with lo <= hi, got {list(band)}")

    @property
    def num_ticks(self) -> int:
        """Number of control ticks in the time limit."""
        return int(math.ceil(self.duration / self.dt - 1e-9))


# ----------------------------------------------------------------------------------------------------------------
# The TOML -> dataclass converter
# ----------------------------------------------------------------------------------------------------------------


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is str:
        return "a string"
    if tp is bool:
        return "true or false"
    if dataclasses.is_dataclass(tp):
        return "a table"
    origin = typing.get_origin(tp)
    if origin is tuple:
        return "an array"
    if origin in (Mapping, dict):
        return "a table"
    return str(tp)


def _convert(value: Any, tp: Any, path: str, source: str, allow_inf: bool = False) -> Any:
    """Convert one TOML value to type `tp`, raising ScenarioError(source, path, ...) on a mismatch. Floats must be
    finite (TOML can write inf and nan) unless `allow_inf` (field metadata ALLOW_INF); nan is never accepted."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], path, source, allow_inf)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(source, path, f"expected a number, got {value!r}")
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            raise ScenarioError(source, path, f"expected a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(source, path, f"expected an integer, got {value!r}")
        return int(value)
    if tp is str or tp is bool:
        if not isinstance(value, tp):
            raise ScenarioError(source, path, f"expected {_type_name(tp)}, got {value!r}")
        return value
    if isinstance(tp, type) and issubclass(tp, Enum):
        choices = [m.value for m in tp]
        if value not in choices:
            raise ScenarioError(source, path, f"expected one of {choices}, got {value!r}")
        return tp(value)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, path, source)
    if origin is tuple:
        if not isinstance(value, list):
            raise ScenarioError(source, path, f"expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]", source, allow_inf) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(source, path, f"expected an array of {len(args)} values, got {value!r}")
        return tuple(_convert(v, a, f"{path}[{i}]", source, allow_inf)
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (Mapping, dict):
        if not isinstance(value, dict):
            raise ScenarioError(source, path, f"expected a table, got {value!r}")
        return types.MappingProxyType(
            {k: _convert(v, args[1], _join(path, k), source, allow_inf) for k, v in value.items()})
    raise TypeError(f"unsupported schema type {tp!r} at {path}")  # a bug in the schema, not in the file


def _build(cls: type, table: Any, path: str, source: str) -> Any:
    """Build dataclass `cls` from a TOML table, rejecting unknown keys and reporting missing ones."""
    if not isinstance(table, dict):
        raise ScenarioError(source, path, f"expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    by_key = {}
    for f in dataclasses.fields(cls):
        key = f.metadata.get("toml", f.name)
        if key is not None:
            by_key[key] = f
    for key in table:
        if key not in by_key:
            raise ScenarioError(source, _join(path, key), f"unknown key (allowed: {', '.join(by_key)})")
    kwargs = {}
    for key, f in by_key.items():
        if key in table:
            kwargs[f.name] = _convert(table[key], hints[f.name], _join(path, key), source,
                                      bool(f.metadata.get("allow_inf", False)))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ScenarioError(source, _join(path, key), "missing field")
    try:
        return cls(**kwargs)
    except _FieldError as e:
        # map an attribute name back to its TOML key
        key = e.field
        for k, f in by_key.items():
            if f.name == key.split(".")[0].split("[")[0]:
                key = k + key[len(f.name):]
        raise ScenarioError(source, _join(path, key), e.message) from None


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Parse a scenario TOML file into a validated, frozen `Scenario`.

    Raises ScenarioError naming the file and the key path for unreadable TOML, unknown keys, wrong types, missing
    fields, non-finite numbers (inf only where a field allows it: ALLOW_INF), bad values, a dt outside
    [DT_MIN, DT_MAX] or one at which bodies can pass through walls or each other (check_timestep), a duration that is
    not a whole number of ticks, the caps of [limits] (check_limits), unknown arms, starts or goals inside (or within
    a radius of) a wall, and overlapping agents. The paths the file names are checked separately, by
    check_scenario_paths (the command line does it unless --allow-outside-paths).
    """
    p = Path(path)
    source = str(path)
    try:
        with p.open("rb") as fh:
            table = tomllib.load(fh)
    except OSError as e:
        raise ScenarioError(source, "", f"cannot read: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(source, "", f"invalid TOML: {e}") from None
    scenario = _build(Scenario, table, "", source)
    scenario = dataclasses.replace(scenario, name=scenario.name or p.stem, source=source)
    validate_scenario(scenario)
    return scenario


# ----------------------------------------------------------------------------------------------------------------
# Geometry checks
# ----------------------------------------------------------------------------------------------------------------


def _wall_conflict(world: WorldSpec, point: Vec2, clearance: float, wall_radius: float) -> str | None:
    """Why a disc of radius `clearance` at `point` collides with a wall, or None."""
    p = np.asarray(point, dtype=float)
    for w in world.walls:
        if w.closed and point_in_polygon(p, np.asarray(w.points, dtype=float)):
            return f"inside wall '{w.name}'"
        d = float(np.min(point_segment_distance(p[None], w.segments())[0]))
        if d < clearance + wall_radius:
            return (f"within {clearance + wall_radius:.2f} m of wall '{w.name}' (distance {d:.2f} m; radius "
                    f"{clearance:.2f} m + wall half-thickness {wall_radius:.2f} m)")
    return None


def validate_scenario(s: Scenario) -> None:
    """Cross-field checks that need the whole scenario; raises ScenarioError naming s.source and the key."""
    src, wr = s.source, s.physics.wall_radius
    for key, pt, r in (("robot.start", s.robot.start, s.robot.radius), ("robot.goal", s.robot.goal, 0.0)):
        why = _wall_conflict(s.world, pt, r, wr)
        if why:
            raise ScenarioError(src, key, why)
    arm_names = [a.name for a in s.world.arms]
    for i, fl in enumerate(s.flows):
        for key, name in (("from", fl.from_arm), ("to", fl.to_arm)):
            if name not in arm_names:
                raise ScenarioError(src, f"flows[{i}].{key}",
                                    f"unknown arm '{name}' (world.arms: {', '.join(arm_names) or 'none'})")
        for key, name in (("from", fl.from_arm), ("to", fl.to_arm)):
            arm = s.world.arm(name)
            n = np.array([-arm.direction[1], arm.direction[0]])
            for side in (-1.0, 0.0, 1.0):
                pt = tuple(np.asarray(arm.mouth) + side * arm.half_width * n)
                why = _wall_conflict(s.world, pt, fl.radius, wr)
                if why:
                    raise ScenarioError(src, f"flows[{i}].{key}", f"the lane of arm '{name}' at {pt}: {why}")
    for i, ped in enumerate(s.pedestrians):
        for key, pt in (("start", ped.start), ("goal", ped.goal)):
            why = _wall_conflict(s.world, pt, ped.radius if key == "start" else 0.0, wr)
            if why:
                raise ScenarioError(src, f"pedestrians[{i}].{key}", why)
        for j, via in enumerate(ped.via):
            why = _wall_conflict(s.world, via, 0.0, wr)
            if why:
                raise ScenarioError(src, f"pedestrians[{i}].via[{j}]", why)
    # overlapping agents: explicit pedestrians spawning at the same time, and with the robot at t = 0
    for i, a in enumerate(s.pedestrians):
        if a.spawn_time == 0.0:
            d, reach = math.dist(a.start, s.robot.start), a.radius + s.robot.radius
            if d < reach:
                raise ScenarioError(src, f"pedestrians[{i}].start",
                                    f"overlaps the robot start (distance {d:.2f} m < {reach:.2f} m)")
        for j in range(i):
            b = s.pedestrians[j]
            d = math.dist(a.start, b.start)
            if a.spawn_time == b.spawn_time and d < a.radius + b.radius:
                raise ScenarioError(src, f"pedestrians[{i}].start",
                                    f"overlaps pedestrians[{j}] spawning at the same time "
                                    f"(distance {d:.2f} m < {a.radius + b.radius:.2f} m)")
    if s.replay is not None and s.replay.region is not None:
        r = s.replay.region
        if not (r[0] < r[1] and r[2] < r[3]):
            raise ScenarioError(src, "replay.region", "must be (xmin, xmax, ymin, ymax) with min < max")
    check_timestep(s)
    check_limits(s)


def _smallest_pedestrian(s: Scenario) -> tuple[float, str] | None:
    """The smallest pedestrian radius [m] of the scenario and the key that sets it, or None without pedestrians."""
    radii = [(p.radius, f"pedestrians[{i}].radius") for i, p in enumerate(s.pedestrians)]
    radii += [(f.radius, f"flows[{i}].radius") for i, f in enumerate(s.flows) if f.rate > 0.0]
    if s.replay is not None:
        radii.append((s.replay.radius, "replay.radius"))
    return min(radii, key=lambda x: x[0]) if radii else None


def sink_depth(speed: float, dt: float, physics: PhysicsSpec) -> float:
    """How deep [m] a body driven at `speed` [m/s] into an obstacle sinks at steady state.

    pymunk has no continuous collision detection, and each tick's new velocity command moves a body by
    speed x dt / substeps in the first substep before the contact solver acts again; the solver's position correction
    then removes a fraction 1 - collision_bias^dt of the overlap per tick. The overlap settles at
    speed x (dt / substeps) / (1 - collision_bias^dt), and a disc passes a thin wall once that reaches
    radius + wall_radius. Measured in pymunk (a disc of 0.25 m driven into a segment of half-thickness 0.05 m, 17
    phases, dt 0.02-0.5 s, 1-10 substeps, collision_bias 1e-6-0.5): the speed at which discs start to pass is 0.8-1.05
    times the one this predicts (exact with 1 substep), for two discs of 0.25 m head-on 0.95-1.05 times; at 0.5
    times (TUNNEL_MARGIN) none passed."""
    return speed * dt / physics.substeps / (1.0 - physics.collision_bias ** dt)


def check_timestep(s: Scenario) -> None:
    """dt within [DT_MIN, DT_MAX], and no body can pass through a wall or another body (ScenarioError naming `dt`).

    A disc of radius r passes a wall segment of half-thickness w once its overlap (sink_depth) reaches the wall's
    centre line, r + w past first contact; two discs swap sides once their overlap reaches r_a + r_b (closing speed
    v_a + v_b). Required: sink_depth <= TUNNEL_MARGIN x that distance, for the robot (robot.max_speed) and the
    pedestrians (crowd.max_speed, the smallest pedestrian radius).
    """
    src, ph = s.source, s.physics
    if not DT_MIN <= s.dt <= DT_MAX:
        raise ScenarioError(src, "dt", f"must be in [{DT_MIN:g}, {DT_MAX:g}] s, got {s.dt:g}")
    wr = ph.wall_radius
    cases: list[tuple[float, str, float, str]] = []  # speed, whose, distance to the centre line, of what
    wall = f"wall '{s.world.walls[0].name}'" if s.world.walls else ""
    rv = s.robot.max_speed
    if wall:
        cases.append((rv, f"the robot (robot.max_speed {rv:g} m/s)", s.robot.radius + wr,
                      f"{wall} (robot.radius + physics.wall_radius)"))
    smallest = _smallest_pedestrian(s)
    if smallest is not None:
        r, key = smallest
        pv = s.crowd.max_speed
        if wall:
            cases.append((pv, f"a pedestrian (crowd.max_speed {pv:g} m/s)", r + wr,
                          f"{wall} ({key} + physics.wall_radius)"))
        cases.append((rv + pv, f"the robot and a pedestrian closing at robot.max_speed + crowd.max_speed = "
                      f"{rv + pv:g} m/s", s.robot.radius + r, f"each other (robot.radius + {key})"))
        cases.append((2.0 * pv, f"two pedestrians closing at 2 x crowd.max_speed = {2.0 * pv:g} m/s", 2.0 * r,
                      f"each other (2 x {key})"))
    for speed, whose, reach, what in cases:
        depth, allowed = sink_depth(speed, s.dt, ph), TUNNEL_MARGIN * reach
        if depth <= allowed:
            continue
        per_tick = speed * s.dt / (1.0 - ph.collision_bias ** s.dt)
        substeps = per_tick / allowed
        fixes = [f"physics.substeps >= {math.ceil(substeps)}"] if substeps <= 1000 else []
        lo, hi = 0.0, s.dt  # the largest safe dt at these substeps, if any (sink_depth grows with dt)
        if sink_depth(speed, DT_MIN, ph) <= allowed:
            lo = DT_MIN
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if sink_depth(speed, mid, ph) <= allowed else (lo, mid)
            fixes.insert(0, f"dt <= {math.floor(lo * 1000.0) / 1000.0:g}")
        raise ScenarioError(src, "dt", f"{s.dt:g} s is unsafe for the physics: {whose}: "
                            f"{speed * s.dt / ph.substeps:.4g} m per substep (dt / physics.substeps), sinking "
                            f"{depth:.4g} m into {what}, more than {TUNNEL_MARGIN:g} x {reach:.3g} m, so they can pass "
                            f"through; use {' or '.join(fixes) or 'a lower speed limit'}")


def _flow_window(s: Scenario, fl: FlowSpec) -> float:
    """Length of a flow's arrival window [s] (warmup included), see expand_pedestrians."""
    return max(0.0, min(fl.end_time, s.duration) - fl.start_time + fl.warmup)


def _count(n: float) -> str:
    return f"{n:.0f}" if n < 1e9 else f"{n:.3g}"


def check_limits(s: Scenario) -> None:
    """The caps of s.limits (ScenarioError naming the key that exceeds one, the number and the cap)."""
    src, lim = s.source, s.limits
    if s.num_ticks > lim.max_ticks:
        raise ScenarioError(src, "duration", f"{s.duration:g} s at dt = {s.dt:g} s is {s.num_ticks} ticks, more than "
                            f"limits.max_ticks = {lim.max_ticks} (raise limits.max_ticks to allow it)")
    if s.replay is not None:
        frames = round(s.replay.duration / SPEEDWAY_FRAME_DT)
        if frames > lim.max_ticks:
            raise ScenarioError(src, "replay.duration", f"{s.replay.duration:g} s is {frames} frames, more than "
                                f"limits.max_ticks = {lim.max_ticks} (raise limits.max_ticks to allow it)")
    explicit = len(s.pedestrians)
    window = [_flow_window(s, fl) for fl in s.flows]  # arrival window per flow [s]
    walk = []  # walk time of each flow's (centre-lane) route at the mean speed [s]
    for fl in s.flows:
        route = flow_route(s.world, fl, 0.0)
        walk.append(float(np.sum(np.linalg.norm(np.diff(route, axis=0), axis=1))) / fl.speed.mean)
    total = [(w, "arrival window") for w in window]
    alive = [(w, "walk") if w < win else (win, "arrival window") for w, win in zip(walk, window, strict=True)]
    for times, cap, name, what in ((total, lim.max_pedestrians, "max_pedestrians", "pedestrians per episode"),
                                   (alive, lim.max_alive, "max_alive", "pedestrians in the world at once")):
        per_flow = [fl.rate * t for fl, (t, _) in zip(s.flows, times, strict=True)]
        n = explicit + sum(per_flow)
        if n <= cap:
            continue
        if per_flow and max(per_flow) > explicit:
            i = int(np.argmax(per_flow))
            key, fix = f"flows[{i}].rate", "lower the rate"
            detail = (f"flows[{i}] alone {_count(per_flow[i])}: {s.flows[i].rate:g} /s x {times[i][0]:.3g} s "
                      f"{times[i][1]}")
        else:
            key, fix, detail = "pedestrians", "use fewer", f"{explicit} explicit pedestrians"
        raise ScenarioError(src, key, f"expected {_count(n)} {what} ({detail}), more than limits.{name} = {cap} "
                            f"({fix}, or raise limits.{name} to allow it)")


def scenario_paths(s: Scenario) -> list[tuple[str, str]]:
    """The file paths a scenario names, as (key, path): replay.file, crowd.mairl.weights (when set)."""
    out = [("replay.file", s.replay.file)] if s.replay is not None else []
    return out + ([("crowd.mairl.weights", s.crowd.mairl.weights)] if s.crowd.mairl.weights else [])


def _inside(path: str | os.PathLike[str], root: str | os.PathLike[str]) -> bool:
    """Lexically (after os.path.abspath, without following symlinks): is `path` `root` or below it?"""
    p, r = os.path.abspath(path), os.path.abspath(root)
    return os.path.commonpath([p, r]) == r


def check_scenario_paths(s: Scenario, data_dir: str | os.PathLike[str] | None = None) -> None:
    """Every path the scenario names must lie inside the scenario file's directory or the data directory
    (resolve_data_dir(data_dir): --data-dir, else env SOCNAV_DATA, else the default), where they are resolved:
    replay.file relative to the data directory, else the scenario's directory; crowd.mairl.weights relative to the
    scenario's directory. An absolute path, or one whose `..` leads out of them, is a ScenarioError naming the file and
    the key (the command line's --allow-outside-paths skips this check)."""
    roots = [resolve_data_dir(data_dir)] + ([Path(s.source).parent] if s.source else [])
    for key, text in scenario_paths(s):
        bases = roots if key == "replay.file" else roots[1:]
        if not any(_inside(os.path.join(base, text), root) for base in bases or [Path.cwd()] for root in roots):
            where = " and ".join(f"'{os.path.abspath(r)}'" for r in roots)
            raise ScenarioError(s.source, key, f"'{text}' is outside {where} (the data and the scenario's directory; "
                                "pass --allow-outside-paths to use it anyway)")


# ----------------------------------------------------------------------------------------------------------------
# Pedestrians of an episode
# ----------------------------------------------------------------------------------------------------------------

SOURCE_EXPLICIT = -1
"""Pedestrians.source value of a [[pedestrians]] entry."""
SOURCE_REPLAY = -2
"""Pedestrians.source value of a replayed track."""


@dataclass(frozen=True, eq=False)
class Pedestrians:
    """Every pedestrian of one episode (fixed count N, ordered by spawn time). All fields are (N, ...).

    route (N, K, 2) [m]: start, waypoints, goal; shorter routes are padded by repeating the goal, so
    route[:, 0] is the start and route[:, -1] the goal. preferred_speed (N,) [m/s], radius (N,) [m],
    spawn_time (N,) [s] (scheduled; the world delays a spawn while its start is occupied),
    despawn_after (N,) [s] (earliest time the pedestrian may leave at its goal: 0, or a replayed track's end),
    source (N,) int (flow index, SOURCE_EXPLICIT or SOURCE_REPLAY), track_id (N,) int (replay agent id, else -1).
    track (N, F, 2) [m] and track_valid (N, F) bool: the recorded positions at frame times
    track_t0 + f * track_dt for replayed pedestrians (None otherwise).
    dropped_tracks: replay track pieces left out for being shorter than min_frames.
    """

    route: np.ndarray
    preferred_speed: np.ndarray
    radius: np.ndarray
    spawn_time: np.ndarray
    despawn_after: np.ndarray
    source: np.ndarray
    track_id: np.ndarray
    track: np.ndarray | None = None
    track_valid: np.ndarray | None = None
    track_t0: float = 0.0
    track_dt: float = SPEEDWAY_FRAME_DT
    dropped_tracks: int = 0

    @property
    def count(self) -> int:
        return int(self.route.shape[0])

    @property
    def start(self) -> np.ndarray:
        """(N, 2) [m]"""
        return self.route[:, 0]

    @property
    def goal(self) -> np.ndarray:
        """(N, 2) [m]"""
        return self.route[:, -1]


def _pack(routes: list[np.ndarray], v: list[float], r: list[float], t: list[float], after: list[float],
          src: list[int], tid: list[int], **extra: Any) -> Pedestrians:
    k = max((len(x) for x in routes), default=2)
    route = np.zeros((len(routes), k, 2))
    for i, x in enumerate(routes):
        route[i, : len(x)] = x
        route[i, len(x):] = x[-1]
    order = np.argsort(np.asarray(t, dtype=float), kind="stable")
    track = extra.pop("track", None)
    valid = extra.pop("track_valid", None)
    return Pedestrians(
        route=route[order], preferred_speed=np.asarray(v, dtype=float)[order],
        radius=np.asarray(r, dtype=float)[order], spawn_time=np.asarray(t, dtype=float)[order],
        despawn_after=np.asarray(after, dtype=float)[order], source=np.asarray(src, dtype=np.int64)[order],
        track_id=np.asarray(tid, dtype=np.int64)[order],
        track=None if track is None else track[order], track_valid=None if valid is None else valid[order], **extra)


def _line_intersection(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray | None:
    """Intersection of lines p + a d and q + b e, or None when (nearly) parallel."""
    cross = d[0] * e[1] - d[1] * e[0]
    if abs(cross) < 1e-6:
        return None
    w = q - p
    a = (w[0] * e[1] - w[1] * e[0]) / cross
    return p + a * d


def _advance_along(route: np.ndarray, distance: float) -> np.ndarray | None:
    """The rest of polyline `route` (K, 2) after walking `distance` [m] from its start; None past its end."""
    for k in range(len(route) - 1):
        seg = route[k + 1] - route[k]
        length = float(np.linalg.norm(seg))
        if distance < length:
            here = route[k] + seg * (distance / length)
            return np.vstack([here[None], route[k + 1:]])
        distance -= length
    return None


def flow_route(world: WorldSpec, flow: FlowSpec, lateral: float) -> np.ndarray:
    """Route (K, 2) [m] of a flow pedestrian at lateral position `lateral` in [-1, 1] (left of its heading > 0)."""
    a, b = world.arm(flow.from_arm), world.arm(flow.to_arm)
    d_in, d_out = a.direction, -b.direction
    n_in, n_out = np.array([-d_in[1], d_in[0]]), np.array([-d_out[1], d_out[0]])
    start = np.asarray(a.mouth, dtype=float) + lateral * a.half_width * n_in
    goal = np.asarray(b.mouth, dtype=float) + lateral * b.half_width * n_out
    via = _line_intersection(start, d_in, goal, d_out)
    if via is None or np.dot(via - start, d_in) <= 0.0 or np.dot(goal - via, d_out) <= 0.0:
        return np.stack([start, goal])
    return np.stack([start, via, goal])


def expected_presence(scenario: Scenario) -> float:
    """Mean number of flow pedestrians in the world at steady state: sum of rate x route length / mean speed."""
    total = 0.0
    for fl in scenario.flows:
        route = flow_route(scenario.world, fl, 0.0)
        length = float(np.sum(np.linalg.norm(np.diff(route, axis=0), axis=1)))
        total += fl.rate * length / fl.speed.mean
    return total


def resolve_data_dir(data_dir: str | os.PathLike[str] | None = None) -> Path:
    """The real-data directory: the argument, else env SOCNAV_DATA, else <repo>/../shared/data."""
    if data_dir is not None:
        return Path(data_dir)
    env = os.environ.get("SOCNAV_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared" / "data"


def expand_pedestrians(scenario: Scenario, rng: np.random.Generator,
                       data_dir: str | os.PathLike[str] | None = None) -> Pedestrians:
    """All pedestrians of one episode, deterministically from `rng`.

    Explicit agents first, then each flow in file order: Poisson arrivals (exponential gaps) from
    start_time - warmup to min(end_time, duration); per arrival a clipped-normal preferred speed and a lateral
    position s ~ U(-1, 1). Arrivals before t = 0 start at t = 0 part-way along their route (dropped if they would
    already have left). A replay window adds one pedestrian per track piece inside the region. Rows are sorted by
    spawn time (stable). Overlapping spawns are not resolved here: the rollout delays them until free.
    """
    routes: list[np.ndarray] = []
    v: list[float] = []
    r: list[float] = []
    t: list[float] = []
    after: list[float] = []
    src: list[int] = []
    tid: list[int] = []
    for ped in scenario.pedestrians:
        routes.append(np.array([ped.start, *ped.via, ped.goal], dtype=float))
        v.append(ped.preferred_speed)
        r.append(ped.radius)
        t.append(ped.spawn_time)
        after.append(0.0)
        src.append(SOURCE_EXPLICIT)
        tid.append(-1)
    for i, fl in enumerate(scenario.flows):
        t_end = min(fl.end_time, scenario.duration)
        time = fl.start_time - fl.warmup
        while fl.rate > 0.0:
            time += rng.exponential(1.0 / fl.rate)
            if time >= t_end:
                break
            speed = float(np.clip(rng.normal(fl.speed.mean, fl.speed.std), fl.speed.min, fl.speed.max))
            lateral = float(rng.uniform(-1.0, 1.0))
            route = flow_route(scenario.world, fl, lateral)
            spawn = time
            if time < 0.0:
                route = _advance_along(route, -time * speed)
                if route is None:
                    continue
                spawn = 0.0
            routes.append(route)
            v.append(speed)
            r.append(fl.radius)
            t.append(spawn)
            after.append(0.0)
            src.append(i)
            tid.append(-1)
    extra: dict[str, Any] = {}
    if scenario.replay is not None:
        rep = _replay_tracks(scenario, resolve_data_dir(data_dir))
        n_syn = len(routes)
        for k in range(rep.track.shape[0]):
            f = np.flatnonzero(rep.track_valid[k])
            routes.append(rep.track[k, [f[0], f[-1]]])
            v.append(rep.speed[k])
            r.append(scenario.replay.radius)
            t.append(f[0] * SPEEDWAY_FRAME_DT)
            after.append(f[-1] * SPEEDWAY_FRAME_DT)
            src.append(SOURCE_REPLAY)
            tid.append(int(rep.agent_id[k]))
        f_len = rep.track.shape[1]
        track = np.zeros((len(routes), f_len, 2))
        valid = np.zeros((len(routes), f_len), dtype=bool)
        track[n_syn:], valid[n_syn:] = rep.track, rep.track_valid
        extra = {"track": track, "track_valid": valid, "dropped_tracks": rep.dropped}
    return _pack(routes, v, r, t, after, src, tid, **extra)


@dataclass(frozen=True, eq=False)
class _ReplayTracks:
    """Track pieces of a replay window: track (M, F, 2) [m], track_valid (M, F), speed (M,) [m/s], agent_id (M,)."""

    track: np.ndarray
    track_valid: np.ndarray
    speed: np.ndarray
    agent_id: np.ndarray
    dropped: int


def _replay_tracks(scenario: Scenario, data_dir: Path) -> _ReplayTracks:
    rep = scenario.replay
    assert rep is not None
    path = data_dir / rep.file
    if not path.is_file() and scenario.source and (Path(scenario.source).parent / rep.file).is_file():
        path = Path(scenario.source).parent / rep.file
    if not path.is_file():
        raise ScenarioError(scenario.source, "replay.file",
                            f"recording not found: {path} (set --data-dir or SOCNAV_DATA)")
    n_frames = int(round(rep.duration / SPEEDWAY_FRAME_DT))
    region = rep.region if rep.region is not None else scenario.world.bounds
    rows: dict[int, list[tuple[int, float, float, float]]] = {}
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = {"frame", "agent_id", "agent_class", "x_m", "y_m", "speed_kmh"} - set(reader.fieldnames or [])
        if missing:
            raise ScenarioError(scenario.source, "replay.file", f"{path}: missing columns {sorted(missing)}")
        for line, row in enumerate(reader, start=2):
            if row["agent_class"] not in rep.classes:
                continue
            try:
                frame = int(row["frame"]) - rep.start_frame
                x, y, kmh = float(row["x_m"]), float(row["y_m"]), float(row["speed_kmh"])
            except ValueError:
                raise ScenarioError(scenario.source, "replay.file", f"{path}:{line}: non-numeric value") from None
            if 0 <= frame < n_frames and region[0] <= x <= region[1] and region[2] <= y <= region[3]:
                rows.setdefault(int(row["agent_id"]), []).append((frame, x, y, kmh / 3.6))
    tracks, valids, speeds, ids, dropped = [], [], [], [], 0
    for agent in sorted(rows):
        pts = sorted(rows[agent])
        frames = np.array([p[0] for p in pts])
        pieces = np.split(np.arange(len(pts)), np.flatnonzero(np.diff(frames) > 1) + 1)
        for piece in pieces:
            if len(piece) < rep.min_frames:
                dropped += 1
                continue
            tr = np.zeros((n_frames, 2))
            ok = np.zeros(n_frames, dtype=bool)
            tr[frames[piece]] = [(pts[j][1], pts[j][2]) for j in piece]
            ok[frames[piece]] = True
            tracks.append(tr)
            valids.append(ok)
            speeds.append(max(float(np.median([pts[j][3] for j in piece])), 0.1))
            ids.append(agent)
    return _ReplayTracks(
        track=np.array(tracks).reshape(-1, n_frames, 2), track_valid=np.array(valids, dtype=bool).reshape(-1, n_frames),
        speed=np.array(speeds), agent_id=np.array(ids, dtype=np.int64), dropped=dropped)
