"""The scenario schema: frozen configuration dataclasses, one per TOML table, with their single-field checks in
`__post_init__`, and ScenarioError. Files are parsed into these by socnav.scenario.loader; checks that need the
whole scenario are in socnav.scenario.checks.

Units: metres, seconds, m/s, m/s^2, kg. Points are (x, y) pairs in the world frame.
"""

from __future__ import annotations

import dataclasses
import math
import types
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from socnav.geometry import polygon_segments
from socnav.toml_config import ALLOW_INF, ConfigError, FieldError, require, toml_key

Vec2 = tuple[float, float]
Bounds = tuple[float, float, float, float]

SPEEDWAY_FRAME_DT = 0.1
"""Frame period of the Speedway recordings [s] (10 Hz)."""


class ScenarioError(ConfigError):
    """A scenario file (or a Scenario built in code) is invalid; the message names the file and the key path."""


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
        require(len(self.points) >= (3 if self.closed else 2), "points",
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
        require(math.hypot(*self.inward) > 1e-9, "inward", "must be a non-zero direction")
        require(self.half_width >= 0.0, "half_width", "must be >= 0")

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
        require(self.bounds[0] < self.bounds[1] and self.bounds[2] < self.bounds[3], "bounds",
                 "must be (xmin, xmax, ymin, ymax) with xmin < xmax and ymin < ymax")
        for kind, items in (("walls", self.walls), ("arms", self.arms)):
            names = [x.name for x in items]
            for i, n in enumerate(names):
                require(n not in names[:i], f"{kind}[{i}].name", f"duplicate name '{n}'")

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
            require(getattr(self, name) > 0.0, name, "must be > 0")
        require(self.preferred_speed <= self.max_speed, "preferred_speed", "must be <= max_speed")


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
    stay_until: float = 0.0
    """The pedestrian does not leave at its goal before this time [s]: a pedestrian whose goal is its start stands
    there (an obstruction, a group member) until then (0: it leaves on arrival)."""
    velocity: Vec2 = (0.0, 0.0)
    """Velocity at spawn [m/s] (e.g. a replayed real pedestrian's first velocity); default at rest."""

    def __post_init__(self) -> None:
        require(self.preferred_speed > 0.0, "preferred_speed", "must be > 0")
        require(self.radius > 0.0, "radius", "must be > 0")
        require(self.spawn_time >= 0.0, "spawn_time", "must be >= 0")
        require(self.stay_until >= 0.0, "stay_until", "must be >= 0")
        require(all(math.isfinite(x) for x in self.velocity), "velocity", "must be finite")


@dataclass(frozen=True)
class SpeedDistribution:
    """Normal distribution of preferred speeds, clipped to [min, max] [m/s]."""

    mean: float = 1.3
    std: float = 0.1
    min: float = 1.0
    max: float = 1.6

    def __post_init__(self) -> None:
        require(self.std >= 0.0, "std", "must be >= 0")
        require(0.0 < self.min <= self.mean <= self.max, "mean", "must satisfy 0 < min <= mean <= max")


@dataclass(frozen=True)
class FlowSpec:
    """A stream of pedestrians from one arm to another: Poisson arrivals at `rate` pedestrians per second.

    Each pedestrian keeps a lateral position s * half_width (s ~ U(-1, 1), relative to its walking direction) from
    entry to exit; a turning pedestrian walks via the intersection of its entry and exit lane lines.
    """

    from_arm: str = field(metadata=toml_key("from"))
    """Name of the entry arm (TOML key `from`)."""
    to_arm: str = field(metadata=toml_key("to"))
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
        require(self.rate >= 0.0, "rate", "must be >= 0")
        require(self.radius > 0.0, "radius", "must be > 0")
        require(self.start_time >= 0.0, "start_time", "must be >= 0")
        require(self.end_time > self.start_time, "end_time", "must be > start_time")
        require(self.warmup >= 0.0, "warmup", "must be >= 0")
        require(self.from_arm != self.to_arm, "to", f"must differ from 'from' ('{self.from_arm}')")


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
        require(self.duration > 0.0, "duration", "must be > 0")
        require(self.start_frame >= 0, "start_frame", "must be >= 0")
        require(self.radius > 0.0, "radius", "must be > 0")
        require(self.min_frames >= 2, "min_frames", "must be >= 2")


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
            require(getattr(self, f.name) >= 0.0, f.name, "must be >= 0")
        for name in ("tau", "ped_range", "wall_range", "robot_range", "max_speed_factor"):
            require(getattr(self, name) > 0.0, name, "must be > 0")
        require(self.anisotropy <= 1.0, "anisotropy", "must be in [0, 1]")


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
    """Multiplier of the weights file's fitted noise level (sim_noise): actions are drawn from N(mean, temperature x
    covariance_scale x Sigma), Sigma the max-ent policy covariance at temperature 1 (0 = deterministic Nash means;
    a weights file without sim_noise has covariance_scale 1)."""
    terminal_goal_scale: float = 10.0
    """The goal feature at the horizon weighs this many stage steps (use the value the weights were fitted with)."""
    solver_tol: float = 0.1
    """Game solver convergence: trajectory change below this [m or m/s] (GameSolverConfig.tol)."""
    max_iterations: int = 8
    """Game solver iteration budget per solve (GameSolverConfig.max_iterations); unconverged solves are counted."""
    companion_distance: float = 2.0
    """Companions (mairl.grouping.companions: both walking, centres closer than this [m], velocities differing by
    less than companion_speed_difference) do not avoid each other in their game (pair weight 0: a walking group
    keeps together; nothing is on a collision course); the contact reflex still keeps them apart. 0: off."""
    companion_speed_difference: float = 0.4
    """See companion_distance [m/s]."""
    companions_standing: bool = False
    """True: two pedestrians both standing (slower than mairl.grouping.COMPANION_MIN_SPEED, 0.3 m/s) with centres
    closer than companion_distance are companions too (a group standing together: at rest they keep their
    distance, so avoiding each other could only push them apart). Off by default: on the ETH/UCY development file
    crowds_zara03_train it lowered W1 NN (0.279 -> 0.249 m) but raised ADE / FDE (0.82 / 0.46 -> 0.86 / 0.53)."""
    weights: str = ""
    """Path of a weights JSON (mairl fit); empty: the weights shipped with the package. A relative path is taken
    from the scenario file's directory; outside it and the data directory only with --allow-outside-paths."""

    def __post_init__(self) -> None:
        require(self.replan_every >= 1, "replan_every", "must be >= 1")
        require(self.neighbour_radius > 0.0, "neighbour_radius", "must be > 0")
        require(self.max_game_size >= 1, "max_game_size", "must be >= 1")
        require(self.horizon >= 1, "horizon", "must be >= 1")
        require(self.game_dt > 0.0, "game_dt", "must be > 0")
        require(self.temperature >= 0.0, "temperature", "must be >= 0")
        require(self.terminal_goal_scale >= 0.0, "terminal_goal_scale", "must be >= 0")
        require(self.solver_tol > 0.0, "solver_tol", "must be > 0")
        require(self.max_iterations >= 1, "max_iterations", "must be >= 1")
        require(self.companion_distance >= 0.0, "companion_distance", "must be >= 0")
        require(self.companion_speed_difference >= 0.0, "companion_speed_difference", "must be >= 0")


@dataclass(frozen=True)
class CrowdSpec:
    """Which crowd model drives the pedestrians, and the parameters shared by all models."""

    model: str = "social_force"
    """Name in the crowd registry (socnav.crowds): social_force, cv, replay, mairl, ..."""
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
        require(0.0 <= self.robot_visibility <= 1.0, "robot_visibility", "must be in [0, 1]")
        for name in ("goal_tolerance", "waypoint_radius", "max_speed", "max_accel"):
            require(getattr(self, name) > 0.0, name, "must be > 0")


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
    spawn_reaction_time: float = 1.0
    """A spawn also waits while its start velocity, against the present velocity of the robot or of a pedestrian,
    would bring it into contact with that disc within this time [s] (a walker that enters on someone's body, faster
    than anyone could react, is an artefact of the spawn, not a test of the planner or of the crowd). 0 disables."""

    def __post_init__(self) -> None:
        require(1 <= self.substeps <= 1000, "substeps", "must be in [1, 1000]")
        require(1 <= self.iterations <= 1000, "iterations", "must be in [1, 1000]")
        for name in ("collision_slop", "wall_radius", "spawn_clearance", "spawn_reaction_time"):
            require(getattr(self, name) >= 0.0, name, "must be >= 0")
        require(0.0 < self.collision_bias < 1.0, "collision_bias", "must be in (0, 1)")
        for name in ("pedestrian_mass", "robot_mass"):
            require(getattr(self, name) > 0.0, name, "must be > 0")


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
            require(getattr(self, f.name) >= 1, f.name, "must be >= 1")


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
        except FieldError as e:
            if not self.source:
                raise
            # a loaded scenario changed in code (dataclasses.replace, e.g. a suite case's duration): name its file
            raise ScenarioError(self.source, e.field, e.message) from None

    def _check(self) -> None:
        require(self.dt > 0.0, "dt", "must be > 0")
        require(self.duration > 0.0, "duration", "must be > 0")
        if math.isfinite(self.dt) and math.isfinite(self.duration):
            # the episode ends at tick num_ticks, time num_ticks x dt: that must be the time limit itself, so that no
            # time (to goal) can exceed the duration
            ticks = self.duration / self.dt
            n = round(ticks)
            require(n >= 1 and abs(ticks - n) <= 1e-9 * max(1, n), "duration",
                     f"{self.duration:g} s is not a whole number of ticks of dt = {self.dt:g} s ({ticks:.6g} ticks): "
                     "the last tick would end after the time limit; use "
                     + " or ".join(f"{k * self.dt:g}" for k in (math.floor(ticks), math.floor(ticks) + 1) if k >= 1))
        require(len(self.seeds) >= 1, "seeds", "must list at least one seed")
        for k, band in self.expected.items():
            require(band[0] <= band[1], f"expected.{k}", f"band must be [lo, hi] with lo <= hi, got {list(band)}")

    @property
    def num_ticks(self) -> int:
        """Number of control ticks in the time limit."""
        return int(math.ceil(self.duration / self.dt - 1e-9))


