"""Batch runs: the scenario x planner x predictor x crowd x seed grid as a deterministic, hashed job list; one
isolated job (counterfactual, episode, metrics row); executors (serial, a process pool, Dask); resume.

A job (`JobSpec`) is identified by the SHA-256 of the scenario file's bytes, the scenario name, planner,
predictor, crowd, seed, the counterfactual switch, the socnav version and the SHA-256 of the MAIRL weights file
the job reads (`job_weights_sha256`: a scenario's own crowd.mairl.weights file for the mairl crowd, else the
shipped one); `JobSpec.hash` (16 hex digits of the SHA-256 of those fields as canonical JSON) names its row file,
so the same command run again skips what is done, and an edited scenario or weights file or a new package version
runs again. `expand_grid` orders the jobs by scenario file, planner, predictor, crowd, seed, in the order given.

One job (`execute_job`): (1) the counterfactual episode without the robot (socnav.rollout.run_counterfactual)
when the pedestrian metrics or the robot_free forecaster need it; (2) the episode, the predictor built for it;
(3) one row:
identification columns, then every registered metric. The job's weights are loaded once, at its setup
(`job_resources`: the mairl crowd's population, the mairl forecaster's fitted predictor), and passed to the
models; the counterfactual run and the episode share them. Isolation: a planner that raises or returns a
non-finite velocity ends its episode as planner_error (socnav.rollout.run_episode) and the row says why (`failure`:
the episode's socnav.episode.FailureKind, its string in the CSV); a job over the wall-clock limit, or whose
simulation raises, becomes a row with failure `wall_clock` or `crash`, its message in `error`, NaN metrics and no
episode file. A job that raises SystemExit or KeyboardInterrupt itself (a plug-in calling sys.exit, say) gets
failure `worker_died` (what it would have done to its process), in every executor; so does, in the process
pool, a job whose worker process dies (os._exit, abort, a fatal signal: the exit code or signal in `error`), and
under Dask a job whose workers keep dying (KilledWorker). The batch goes on in every case. Only os._exit and
fatal signals of a serial (in-process) run cannot be caught: they end the run.

The user's Ctrl-C (SIGINT while run_batch runs in the main thread) is not a KeyboardInterrupt of a plug-in:
run_batch turns it into BatchInterrupted, stops the workers, rebuilds the table from the rows finished so far and
raises it with a summary; the same command resumes.

Wall-clock limit (`--episode-timeout S`, covering the whole job): in the main thread of a process (serial and the
process pool) a SIGALRM timer interrupts the job wherever it is, even inside a plan() call that never returns;
in other threads (Dask runs tasks in worker threads) the limit is checked before and after every plan() call, so a
planner stuck inside one call is stopped only when that call returns.

Planner reuse: a registered planner (goal_seek, mpc, ...) is built once per process and reset per episode (the
MPC's cvxpy problem is compiled once; a reused MPC gives bit-identical episodes, see tests); a plug-in planner
(package.module:Class) is built fresh for every episode, so its state cannot leak between episodes.

Executors: `serial`; `process`: WorkerPool, worker processes that each hold one job at a time (fork on Linux,
where the workers inherit the imports and the planners warmed in the parent before the fork; each worker warms
them under other start methods); the workers write their own files; the parent watches every worker's sentinel,
writes the worker_died row of a dead one's job and starts a replacement, and kills a worker still on its job
HARD_KILL_GRACE_S past the wall-clock limit (failure `wall_clock`); `dask`: a distributed Client on `scheduler`, or a
LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True); every worker is warmed with Client.run, tasks
return the row and the episode's bytes and the client writes them (so the workers need no shared file system; the
scenario's text travels with the task, and a worker without the file loads a copy).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import datetime
import functools
import hashlib
import importlib.metadata
import json
import math
import multiprocessing as mp
import os
import platform
import re
import signal
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.connection import wait as mp_wait
from pathlib import Path
from typing import Any

from mairl.population import (
    SHIPPED_CROWD_WEIGHTS_RECIPE,
    MissingWeightsError,
    WeightPopulation,
    shipped_crowd_weights_path,
    shipped_weights_path,
)
from socnav.crowds import CrowdModel, make_crowd
from socnav.crowds.mairl import MairlCrowd, load_weight_population, weights_path
from socnav.episode import Episode, FailureKind, Observation, PlanOutput, save_episode
from socnav.metrics import (
    DEFAULT_THRESHOLDS,
    MetricThresholds,
    compute_metrics,
    load_metric_plugin,
    metric_names,
    units,
)
from socnav.planners import Planner, is_plugin, make_planner
from socnav.predictors import ForecastSetup, make_forecaster
from socnav.predictors.mairl import mairl_predictor_name, resolve_mairl_predictor
from socnav.rollout import run_counterfactual, run_episode
from socnav.scenario import Scenario, ScenarioError, load_scenario
from socnav.store import CorruptFileError, RunStore
from socnav.version import __version__

ID_COLUMNS = ("scenario", "seed", "planner", "predictor", "crowd", "duration_s", "spawn_delayed", "num_pedestrians",
              "error", "failure")
"""The columns of episodes.csv before the metrics (wall_time_s, job and episode come last)."""

TIMING_COLUMNS = ("plan_time_median_ms", "plan_time_p95_ms", "plan_time_max_ms", "plan_overrun_share", "wall_time_s")
"""Columns that measure the computer, not the episode: they differ between otherwise identical runs."""

EXECUTORS = ("serial", "process", "dask")

FAILURES = tuple(kind.value for kind in FailureKind if kind is not FailureKind.NONE)
"""Values of the `failure` column ('' for an episode that ran to its end): those of socnav.episode.FailureKind,
("planner_raised", "planner_nan", "predictor_error", "wall_clock", "crash", "worker_died")."""

MAX_JOBS = 100_000
"""The largest grid expand_grid builds unless given a higher max_jobs (`socnav run --max-jobs N`): a typo such as
--seeds 0:1000000000 is refused at once instead of filling the memory with a job list."""


class TooManyJobs(ValueError):
    """The grid has more jobs than the cap (count, cap)."""

    def __init__(self, count: int, cap: int) -> None:
        super().__init__(f"the grid has {count:,} jobs, above the cap of {cap:,}")
        self.count, self.cap = count, cap


# ----------------------------------------------------------------------------------------------------------------
# One episode job (in memory)
# ----------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Job:
    """One episode to run. crowd "" means the scenario's crowd.model; counterfactual False skips the rerun
    without the robot (the pedestrian metrics are then NaN; robot_free still runs its own)."""

    scenario: Scenario
    seed: int
    planner: str = "goal_seek"
    predictor: str = "none"
    crowd: str = ""
    counterfactual: bool = True
    data_dir: str | os.PathLike[str] | None = None

    @property
    def crowd_name(self) -> str:
        return self.crowd or self.scenario.crowd.model

    @property
    def stem(self) -> str:
        """File stem of the episode: scenario__planner__predictor__crowd__seedNNNN."""
        return episode_stem(self.scenario.name, self.planner, self.predictor, self.crowd_name, self.seed)


@dataclass(frozen=True, eq=False)
class JobResult:
    """episode, counterfactual (or None), row: column -> value (ID_COLUMNS then the metrics)."""

    episode: Episode
    counterfactual: Episode | None
    row: dict[str, object]


@dataclass(frozen=True, eq=False)
class JobResources:
    """What a job loads once when it is set up (`job_resources`) and passes explicitly to the models: its
    counterfactual run and its episode share them."""

    population: WeightPopulation | None = None
    """The mairl crowd's weight population: the scenario's crowd.mairl.weights file (relative to the scenario
    file's directory), else the shipped one; None for other crowds."""
    predictor: Any = None
    """The fitted mairl predictor of a mairl forecaster (`mairl`, `maxent`, `mairl:NAME`; its weights are the
    shipped ones); None for other forecasters."""


def job_resources(job: Job) -> JobResources:
    """Load what `job` needs once (see JobResources). ValueError for a weights file that is missing or not a weight
    population (mairl.population.MissingWeightsError for a missing shipped file)."""
    population = None
    if job.crowd_name == "mairl":
        population = load_weight_population(job.scenario.crowd.mairl.weights, job.scenario.source)
    name = mairl_predictor_name(job.predictor)
    predictor = resolve_mairl_predictor(name, job.crowd_name) if name is not None else None
    return JobResources(population=population, predictor=predictor)


def job_crowd(name: str, resources: JobResources) -> CrowdModel:
    """A fresh crowd model `name` given the job's resources (the mairl crowd gets its population)."""
    if name == "mairl":
        return MairlCrowd(resources.population)
    return make_crowd(name)


def _plain(value: object) -> object:
    """numpy scalars as Python numbers (rows go to JSON)."""
    return value.item() if hasattr(value, "item") and not isinstance(value, str) else value


def run_job(job: Job, thresholds: MetricThresholds = DEFAULT_THRESHOLDS, planner: Planner | None = None,
            resources: JobResources | None = None) -> JobResult:
    """Run one job (see the module docstring), with `planner` if given (else a fresh one by job.planner) and
    `resources` if given (else job_resources(job): the weights are loaded here, once). A planner or predictor
    failure is an episode outcome, not an error."""
    crowd = job.crowd_name
    res = resources if resources is not None else job_resources(job)
    cf = None
    if job.counterfactual or job.predictor == "robot_free":
        cf = run_counterfactual(job.scenario, job_crowd(crowd, res), job.seed, data_dir=job.data_dir,
                                crowd_name=crowd)
    setup = ForecastSetup(crowd=crowd, data_dir=job.data_dir, counterfactual=cf, predictor=res.predictor)
    ep = run_episode(job.scenario, planner if planner is not None else make_planner(job.planner), job_crowd(crowd, res),
                     job.seed, predictor=make_forecaster(job.predictor, setup), data_dir=job.data_dir,
                     planner_name=job.planner, crowd_name=crowd, predictor_name=job.predictor)
    if not job.counterfactual:
        cf = None
    row: dict[str, object] = {"scenario": job.scenario.name, "seed": job.seed, "planner": job.planner,
                              "predictor": job.predictor, "crowd": crowd, "duration_s": ep.duration_s,
                              "spawn_delayed": ep.spawn_delayed, "num_pedestrians": ep.num_pedestrians,
                              "error": ep.error, "failure": ep.failure.value}
    row.update(compute_metrics(ep, thresholds, cf))
    return JobResult(episode=ep, counterfactual=cf, row={k: _plain(v) for k, v in row.items()})


# ----------------------------------------------------------------------------------------------------------------
# The job list
# ----------------------------------------------------------------------------------------------------------------


def _safe(part: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]", "-", part)


def episode_stem(scenario: str, planner: str, predictor: str, crowd: str, seed: int) -> str:
    """scenario__planner__predictor__crowd__seedNNNN, characters other than letters, digits and ._+- as '-'."""
    return "__".join(_safe(p) for p in (scenario, planner, predictor, crowd)) + f"__seed{seed:04d}"


def file_sha256(path: str | os.PathLike[str]) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@functools.lru_cache(maxsize=1)
def shipped_weights_sha256() -> str:
    """SHA-256 of the shipped MAIRL weights file ('' when it is absent: a job that needs it fails at its setup)."""
    path = shipped_weights_path()
    return file_sha256(path) if path.is_file() else ""


NO_WEIGHTS_PREDICTORS = frozenset({"none", "cv", "robot_free"})
"""Built-in forecasters that read no MAIRL weights (robot_free's counterfactual uses the crowd's)."""


def job_weights_sha256(scenario: Scenario, crowd: str, predictor: str) -> str:
    """JobSpec.weights_sha256 of a job: the SHA-256 of the MAIRL weights file(s) it reads.

    A mairl crowd with the scenario's own crowd.mairl.weights file (resolved against the scenario file's
    directory; without one, the shipped crowd weights mairl/weights/crowd_all.json, which it then reads): that
    file's hash, followed by '+' and the shipped file's hash unless the predictor is one that
    reads no weights (NO_WEIGHTS_PREDICTORS; the mairl forecasters read the shipped file, plug-ins may). Every other
    job (a mairl forecaster, and the jobs that use no MAIRL weights at all):
    the shipped file's hash, as before this function existed, so their identity (and a finished run's resume) is
    unchanged. ScenarioError when the scenario's own weights file does not exist; MissingWeightsError when the job
    needs the shipped file and it is absent (a job without MAIRL weights then has '')."""
    own = weights_path(scenario.crowd.mairl.weights, scenario.source) if crowd == "mairl" else None
    if crowd == "mairl" and own is None:  # the mairl crowd's default: the shipped crowd weights (issue 14)
        own = shipped_crowd_weights_path()
        if not own.is_file():
            raise MissingWeightsError(own, SHIPPED_CROWD_WEIGHTS_RECIPE)
    if own is None:
        if not shipped_weights_sha256() and (crowd == "mairl" or mairl_predictor_name(predictor) is not None):
            raise MissingWeightsError(shipped_weights_path())
        return shipped_weights_sha256()
    if not own.is_file():
        raise ScenarioError(scenario.source, "crowd.mairl.weights", f"no such file: '{own}'")
    sha = file_sha256(own)
    return sha if predictor in NO_WEIGHTS_PREDICTORS else f"{sha}+{shipped_weights_sha256()}"


@dataclass(frozen=True)
class JobSpec:
    """One job of a grid, by value (picklable, JSON-able). crowd is the resolved crowd model name."""

    scenario: str
    """Scenario name."""
    scenario_path: str
    """The file as given on the command line (not part of the identity: moving a file does not rerun it)."""
    scenario_sha256: str
    """SHA-256 of the file's bytes."""
    planner: str
    predictor: str
    crowd: str
    seed: int
    counterfactual: bool = True
    version: str = __version__
    """socnav version that ran (or will run) the job."""
    weights_sha256: str = dataclasses.field(default_factory=lambda: shipped_weights_sha256())
    """SHA-256 of the MAIRL weights the job reads (job_weights_sha256, which expand_grid sets): a scenario's own
    crowd.mairl.weights file for the mairl crowd (plus the shipped file when the predictor may read it), else the
    shipped mairl/weights/speedway_dense.json (the default). Edited weights make their jobs new ones, so a resumed
    run does not keep episodes made with the old weights."""

    def identity(self) -> dict[str, Any]:
        """The fields the hash covers."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "scenario_path"}

    @property
    def hash(self) -> str:
        text = json.dumps(self.identity(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def stem(self) -> str:
        return episode_stem(self.scenario, self.planner, self.predictor, self.crowd, self.seed)

    def to_dict(self) -> dict[str, Any]:
        return {"hash": self.hash, "stem": self.stem, **dataclasses.asdict(self)}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> JobSpec:
        return JobSpec(**{f.name: d[f.name] for f in dataclasses.fields(JobSpec) if f.name in d})


_SCENARIOS: dict[tuple[str, str], Scenario] = {}
"""Per-process cache of loaded scenarios by (path, sha256)."""


def expand_grid(scenario_files: Sequence[str | os.PathLike[str]], planners: Sequence[str],
                predictors: Sequence[str] = ("none",), crowds: Sequence[str] = ("",),
                seeds: Sequence[int] | None = None, counterfactual: bool = True,
                max_jobs: int | None = MAX_JOBS) -> list[JobSpec]:
    """The job list: for each scenario file, planner, predictor, crowd ("" = the scenario's) and seed (None = the
    scenario's seeds; a range is fine), in that nesting order. ScenarioError for a bad file; TooManyJobs (before
    building anything) when the grid has more than `max_jobs` jobs (None: no cap); ValueError when two files share
    a scenario name or two jobs would share an episode file."""
    specs: list[JobSpec] = []
    by_name: dict[str, str] = {}
    loaded: list[tuple[str, Scenario]] = []
    for f in scenario_files:
        path = str(f)
        scenario = load_scenario(path)
        if scenario.name in by_name:
            raise ValueError(f"two scenario files define scenario '{scenario.name}': {by_name[scenario.name]} and "
                             f"{path} (their episode files would collide; rename one)")
        by_name[scenario.name] = path
        loaded.append((path, scenario))
    count = len(planners) * len(predictors) * len(crowds) * sum(
        len(seeds if seeds is not None else scenario.seeds) for _, scenario in loaded)
    if max_jobs is not None and count > max_jobs:
        raise TooManyJobs(count, max_jobs)
    for path, scenario in loaded:
        sha = file_sha256(path)
        _SCENARIOS[(path, sha)] = scenario
        for planner in planners:
            for predictor in predictors:
                for crowd in crowds:
                    model = crowd or scenario.crowd.model
                    weights = job_weights_sha256(scenario, model, predictor)
                    for seed in seeds if seeds is not None else scenario.seeds:
                        specs.append(JobSpec(scenario.name, path, sha, planner, predictor, model, int(seed),
                                             counterfactual, weights_sha256=weights))
    stems: dict[str, JobSpec] = {}
    for s in specs:
        if s.stem in stems:
            raise ValueError(f"jobs {stems[s.stem].identity()} and {s.identity()} share the episode file {s.stem}")
        stems[s.stem] = s
    return specs


def load_job_scenario(spec: JobSpec, text: str | None = None) -> Scenario:
    """The job's scenario: from spec.scenario_path when that file has the job's hash, else (a worker on another
    machine) from `text`, the file's content, written to a temporary file of the same name."""
    key = (spec.scenario_path, spec.scenario_sha256)
    if key in _SCENARIOS:
        return _SCENARIOS[key]
    path = Path(spec.scenario_path)
    if path.is_file() and file_sha256(path) == spec.scenario_sha256:
        scenario = load_scenario(path)
    elif text is not None:
        with tempfile.TemporaryDirectory() as d:
            copy = Path(d) / path.name
            copy.write_text(text)
            scenario = load_scenario(copy)
    else:
        raise ScenarioError(spec.scenario_path, "", "missing, or changed since the job list was made")
    _SCENARIOS[key] = scenario
    return scenario


# ----------------------------------------------------------------------------------------------------------------
# Isolation: failures as rows, the wall-clock limit
# ----------------------------------------------------------------------------------------------------------------


class EpisodeTimeout(BaseException):
    """The job exceeded its wall-clock limit. A BaseException so that run_episode's handler of plug-in errors
    (`except Exception`) lets it through: the whole job stops, wherever it was."""


class BatchInterrupted(KeyboardInterrupt):
    """The user interrupted the batch (SIGINT, Ctrl-C, while run_batch runs in the main thread). A KeyboardInterrupt
    of its own class, so that a plug-in raising KeyboardInterrupt itself is told apart (that is its job's failure,
    worker_died). run_batch raises it after rebuilding the table, with `summary` (a BatchSummary of how far the
    batch got; None when it was interrupted again while cleaning up)."""

    summary: BatchSummary | None = None


@contextlib.contextmanager
def user_interrupts() -> Iterator[None]:
    """In the body, SIGINT raises BatchInterrupted instead of KeyboardInterrupt (main thread only; elsewhere a
    no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise BatchInterrupted()

    previous = signal.signal(signal.SIGINT, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous if previous is not None else signal.default_int_handler)


def exit_message(exc: SystemExit | KeyboardInterrupt) -> str:
    """The `error` of a job that raised SystemExit or KeyboardInterrupt itself (failure worker_died): what it
    would have done to the process running it."""
    if isinstance(exc, SystemExit):
        code = exc.code
        status = 0 if code is None else code if isinstance(code, int) else 1
        detail = f" ({code!r})" if not (code is None or isinstance(code, int)) else ""
        return (f"the job raised SystemExit{detail}, which would have ended its process with exit code {status} "
                "(caught; the batch goes on)")
    return ("the job raised KeyboardInterrupt itself (not a Ctrl-C of the user), which would have ended its process "
            "(caught; the batch goes on)")


@contextlib.contextmanager
def wall_clock_limit(seconds: float | None) -> Iterator[None]:
    """Raise EpisodeTimeout in the body after `seconds` of wall-clock time (SIGALRM; main thread only, elsewhere a
    no-op: see the module docstring)."""
    if seconds is None or threading.current_thread() is not threading.main_thread() or not hasattr(signal,
                                                                                                   "setitimer"):
        yield
        return

    def alarm(signum: int, frame: object) -> None:
        raise EpisodeTimeout(seconds)

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous if previous is not None else signal.SIG_DFL)


class _Deadline:
    """A planner wrapper that raises EpisodeTimeout before or after a plan() call once time.perf_counter() is past
    `deadline` (the limit where no timer signal can be used)."""

    def __init__(self, planner: Planner, deadline: float, limit: float) -> None:
        self.planner, self.deadline, self.limit = planner, deadline, limit

    def _check(self) -> None:
        if time.perf_counter() > self.deadline:
            raise EpisodeTimeout(self.limit)

    def reset(self, scenario: Scenario, seed: int) -> None:
        self._check()
        self.planner.reset(scenario, seed)

    def plan(self, observation: Observation) -> PlanOutput:
        self._check()
        out = self.planner.plan(observation)
        self._check()
        return out


_PLANNERS: dict[str, Planner] = {}
"""Per-process cache of registered planners (see the module docstring)."""


def planner_for(name: str) -> Planner:
    """The process's instance of registered planner `name` (built on first use), or a fresh plug-in."""
    if is_plugin(name):
        return make_planner(name)
    if name not in _PLANNERS:
        _PLANNERS[name] = make_planner(name)
    return _PLANNERS[name]


def warm_worker(planners: Sequence[str] = ("mpc",), metric_plugins: Sequence[str] = ()) -> None:
    """Import the heavy modules and build (and so compile) the registered planners of `planners` once, so the
    episodes of this process reuse them; register the plug-in metrics (socnav.metrics.load_metric_plugin)."""
    importlib.import_module("mairl")
    importlib.import_module("cvxpy")
    for spec in metric_plugins:
        load_metric_plugin(spec)
    for name in planners:
        if not is_plugin(name):
            planner_for(name)


@dataclass(frozen=True, eq=False)
class JobOutcome:
    """row: column -> value (ID_COLUMNS, the metrics, wall_time_s, job); episode: None when the job failed without
    one (wall_clock, crash)."""

    row: dict[str, object]
    episode: Episode | None


def failure_row(spec: JobSpec, failure: FailureKind, message: str, wall_time_s: float) -> dict[str, object]:
    """The row of a job that produced no episode: its identification, NaN metrics, outcome 'failed', `failure`
    the kind's string (FailureKind.WALL_CLOCK, CRASH or WORKER_DIED)."""
    if not isinstance(failure, FailureKind) or failure is FailureKind.NONE:
        raise ValueError(f"failure_row: failure must be a FailureKind other than NONE, got {failure!r}")
    nan = math.nan
    row: dict[str, object] = {"scenario": spec.scenario, "seed": spec.seed, "planner": spec.planner,
                              "predictor": spec.predictor, "crowd": spec.crowd, "duration_s": nan,
                              "spawn_delayed": nan, "num_pedestrians": nan, "error": message, "failure": failure.value}
    metric_units = units()
    for name in metric_names():
        row[name] = "" if metric_units[name]["unit"] == "category" else nan
    row["outcome"] = "failed"
    row["wall_time_s"] = wall_time_s
    row["job"] = spec.hash
    return row


def execute_job(spec: JobSpec, scenario: Scenario | None = None, *, thresholds: MetricThresholds = DEFAULT_THRESHOLDS,
                data_dir: str | os.PathLike[str] | None = None, timeout: float | None = None) -> JobOutcome:
    """Run one job in isolation (see the module docstring); never raises for what the job itself does, including
    a SystemExit or KeyboardInterrupt raised by a plug-in (failure worker_died). Only BatchInterrupted (the user's
    Ctrl-C) passes; os._exit and fatal signals cannot be caught in-process (the process pool records them)."""
    t0 = time.perf_counter()
    try:
        with wall_clock_limit(timeout):
            scenario = scenario if scenario is not None else load_job_scenario(spec)
            planner = planner_for(spec.planner)
            guarded = planner if timeout is None else _Deadline(planner, t0 + timeout, timeout)
            job = Job(scenario, spec.seed, planner=spec.planner, predictor=spec.predictor, crowd=spec.crowd,
                      counterfactual=spec.counterfactual, data_dir=data_dir)
            result = run_job(job, thresholds, planner=guarded)  # type: ignore[arg-type]
    except BatchInterrupted:
        _PLANNERS.pop(spec.planner, None)
        raise
    except EpisodeTimeout:
        _PLANNERS.pop(spec.planner, None)  # interrupted anywhere: do not reuse it
        return JobOutcome(failure_row(spec, FailureKind.WALL_CLOCK, f"exceeded the wall-clock limit of {timeout:g} s",
                                      time.perf_counter() - t0), None)
    except (SystemExit, KeyboardInterrupt) as exc:
        _PLANNERS.pop(spec.planner, None)
        return JobOutcome(failure_row(spec, FailureKind.WORKER_DIED, exit_message(exc), time.perf_counter() - t0), None)
    except Exception as exc:
        _PLANNERS.pop(spec.planner, None)
        return JobOutcome(failure_row(spec, FailureKind.CRASH, f"{type(exc).__name__}: {exc}",
                                      time.perf_counter() - t0), None)
    if result.row["failure"]:
        _PLANNERS.pop(spec.planner, None)
    row = dict(result.row)
    row["wall_time_s"] = time.perf_counter() - t0
    row["job"] = spec.hash
    return JobOutcome(row, result.episode)


def store_outcome(store: RunStore, spec: JobSpec, outcome: JobOutcome) -> dict[str, object]:
    """Write the episode files, then the row (the commit record). Returns the row with its episode column."""
    row = dict(outcome.row)
    row["episode"] = store.write_episode(spec.stem, outcome.episode) if outcome.episode is not None else ""
    store.write_row(spec.to_dict(), row)
    return row


# ----------------------------------------------------------------------------------------------------------------
# Executors
# ----------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WorkerConfig:
    """What every worker needs besides the job."""

    root: str
    data_dir: str | None
    thresholds: MetricThresholds
    timeout: float | None
    warm: tuple[str, ...]
    metric_plugins: tuple[str, ...] = ()
    """package.module:NAME plug-in metrics every worker registers (socnav.metrics.load_metric_plugin)."""


_WORKER: WorkerConfig | None = None


def _die_with_parent() -> None:
    """Linux: the kernel kills this worker when its parent dies (even by kill -9), so no orphan keeps running."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _init_pool_worker(config: WorkerConfig) -> None:
    global _WORKER
    _WORKER = config
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and terminates the pool
    warm_worker(config.warm, config.metric_plugins)


def _pool_task(spec: JobSpec) -> dict[str, object]:
    assert _WORKER is not None
    outcome = execute_job(spec, thresholds=_WORKER.thresholds, data_dir=_WORKER.data_dir, timeout=_WORKER.timeout)
    return store_outcome(RunStore(_WORKER.root), spec, outcome)


def _dask_task(spec: JobSpec, text: str, config: WorkerConfig) -> tuple[dict[str, object], bytes | None, str]:
    scenario = load_job_scenario(spec, text)
    outcome = execute_job(spec, scenario, thresholds=config.thresholds, data_dir=config.data_dir,
                          timeout=config.timeout)
    if outcome.episode is None:
        return outcome.row, None, ""
    with tempfile.TemporaryDirectory() as d:
        npz, js = save_episode(outcome.episode, Path(d) / "episode")
        return outcome.row, npz.read_bytes(), js.read_text()


def _serial(todo: Sequence[JobSpec], store: RunStore, cfg: WorkerConfig) -> Iterator[dict[str, object]]:
    for spec in todo:
        outcome = execute_job(spec, thresholds=cfg.thresholds, data_dir=cfg.data_dir, timeout=cfg.timeout)
        yield store_outcome(store, spec, outcome)


def _pool_worker(conn: Connection, config: WorkerConfig) -> None:
    """A worker of WorkerPool: run the jobs it is sent, one at a time, and send back each row (None: stop)."""
    _init_pool_worker(config)
    while True:
        try:
            spec = conn.recv()
        except (EOFError, OSError):
            return
        if spec is None:
            return
        conn.send(_pool_task(spec))


HARD_KILL_GRACE_S = 10.0
"""With --episode-timeout S, a process-pool worker still on its job S + this many seconds after the job started
(stuck where the timer signal cannot reach, e.g. inside C code) is killed and the job recorded as wall_clock [s]."""


def death_message(exitcode: int | None) -> str:
    """The `error` of a job whose worker process died: its exit code or the signal that killed it."""
    if exitcode is None:
        return "the worker process running this job vanished"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "unknown signal"
        return f"the worker process running this job was killed by signal {name} ({-exitcode})"
    return f"the worker process running this job exited with code {exitcode}"


@dataclass
class _Worker:
    """One worker process of WorkerPool, the parent's end of its pipe and the job it holds (None: idle)."""

    process: Any
    conn: Connection
    spec: JobSpec | None = None
    started: float = 0.0


class WorkerPool:
    """A process pool that survives its workers: each worker runs one job at a time, so the parent knows which job
    a dead worker held (its sentinel says it died); that job gets a worker_died row with the exit code or signal
    (written by the parent; the other jobs write their own files) and a new worker takes the dead one's place. On
    Linux the workers are forked from the warm parent (imports and compiled planners inherited), and the kernel
    kills them if the parent dies (PR_SET_PDEATHSIG). close() stops them all (also after Ctrl-C)."""

    def __init__(self, cfg: WorkerConfig, size: int) -> None:
        methods = mp.get_all_start_methods()
        self.ctx = mp.get_context("fork" if "fork" in methods else "spawn")
        self.cfg, self.size = cfg, size
        self.store = RunStore(cfg.root)
        if self.ctx.get_start_method() == "fork":
            warm_worker(cfg.warm, cfg.metric_plugins)  # in the parent: the forked workers inherit it
        self.workers: list[_Worker] = []
        self.stopped: list[Any] = []
        """Processes told to stop (close() reaps them)."""

    def _start(self) -> _Worker:
        parent, child = self.ctx.Pipe(duplex=True)
        process = self.ctx.Process(target=_pool_worker, args=(child, self.cfg), daemon=True, name="socnav-worker")
        process.start()
        child.close()
        worker = _Worker(process, parent)
        self.workers.append(worker)
        return worker

    def _retire(self, worker: _Worker) -> None:
        with contextlib.suppress(OSError):
            worker.conn.close()
        self.workers.remove(worker)

    def start(self, count: int) -> None:
        """Start `count` workers (before the first job: forked before any progress-bar thread exists)."""
        for _ in range(count):
            self._start()

    def _died(self, worker: _Worker, failure: FailureKind = FailureKind.WORKER_DIED,
              message: str = "") -> dict[str, object]:
        """The row of the job a dead (or killed) worker held: the worker's own row if it committed one before it
        died, else a failure row (message '': death_message of its exit code)."""
        spec = worker.spec
        assert spec is not None
        worker.process.join(5.0)
        if worker.process.is_alive():  # its pipe broke but it lives on: it cannot be told anything
            worker.process.kill()
            worker.process.join()
        message = message or death_message(worker.process.exitcode)
        self._retire(worker)
        with contextlib.suppress(CorruptFileError, OSError):
            if (self.store.rows_dir / f"{spec.hash}.json").is_file():
                row = self.store.read_row(spec.hash)
                if row.get("job") == spec.hash:
                    return row
        outcome = JobOutcome(failure_row(spec, failure, message, time.perf_counter() - worker.started), None)
        return store_outcome(self.store, spec, outcome)

    def run(self, todo: Sequence[JobSpec]) -> Iterator[dict[str, object]]:
        """The rows of `todo`, as they finish."""
        pending = list(reversed(todo))
        self.start(min(self.size, len(pending)) - len(self.workers))
        while True:
            for w in [w for w in self.workers if w.spec is None]:
                if not pending:
                    with contextlib.suppress(OSError):
                        w.conn.send(None)
                    self._retire(w)
                    self.stopped.append(w.process)
                    continue
                w.spec, w.started = pending.pop(), time.perf_counter()
                try:
                    w.conn.send(w.spec)
                except OSError:  # it died before taking the job: the sentinel tells
                    pass
            busy = [w for w in self.workers if w.spec is not None]
            if not busy:
                return
            wait_s = None
            if self.cfg.timeout is not None:
                limit = self.cfg.timeout + HARD_KILL_GRACE_S
                wait_s = max(0.0, min(w.started + limit for w in busy) - time.perf_counter())
            ready = set(mp_wait([w.conn for w in busy] + [w.process.sentinel for w in busy], wait_s))
            for w in busy:
                row: dict[str, object] | None = None
                if w.conn in ready:
                    try:
                        row = w.conn.recv()
                    except Exception:  # EOFError, OSError, a message cut short by the death: the sentinel tells
                        ready.add(w.process.sentinel)
                        w.process.join(1.0)
                if row is not None:
                    w.spec = None
                    yield row
                elif w.process.sentinel in ready or not w.process.is_alive():
                    row = self._died(w)
                    if pending:
                        self._start()
                    yield row
                elif self.cfg.timeout is not None and \
                        time.perf_counter() - w.started > self.cfg.timeout + HARD_KILL_GRACE_S:
                    w.process.kill()
                    row = self._died(w, FailureKind.WALL_CLOCK,
                                     f"exceeded the wall-clock limit of {self.cfg.timeout:g} s and did not stop; its "
                                     f"worker was killed after {time.perf_counter() - w.started:.1f} s")
                    if pending:
                        self._start()
                    yield row

    def close(self) -> None:
        """Stop every worker (the busy ones with SIGTERM; SIGKILL for any still alive after a second) and reap
        them."""
        for w in self.workers:
            with contextlib.suppress(OSError):
                w.process.terminate()
        processes = [w.process for w in self.workers] + self.stopped
        deadline = time.monotonic() + 1.0
        for process in processes:
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join()
        for w in list(self.workers):
            self._retire(w)
        self.stopped.clear()


def _process_pool(todo: Sequence[JobSpec], cfg: WorkerConfig, jobs: int,
                  stack: contextlib.ExitStack) -> Iterator[dict[str, object]]:
    pool = WorkerPool(cfg, jobs)
    stack.callback(pool.close)
    pool.start(min(jobs, len(todo)))
    results = pool.run(todo)
    stack.callback(results.close)
    return results


SCHEDULER_TIMEOUT_S = 10.0
"""How long to try to reach a Dask scheduler given by address [s]."""


class SchedulerUnreachable(RuntimeError):
    """The Dask scheduler at --scheduler did not answer."""


def _dask(todo: Sequence[JobSpec], store: RunStore, cfg: WorkerConfig, jobs: int, scheduler: str | None,
          stack: contextlib.ExitStack) -> Iterator[dict[str, object]]:
    from distributed import Client, KilledWorker, LocalCluster, as_completed

    if scheduler:
        try:
            client = stack.enter_context(Client(scheduler, timeout=SCHEDULER_TIMEOUT_S))
        except (OSError, TimeoutError) as exc:
            raise SchedulerUnreachable(f"cannot connect to the Dask scheduler at {scheduler}: {exc}") from None
    else:
        cluster = stack.enter_context(LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                                   dashboard_address=None))
        client = stack.enter_context(Client(cluster))
    client.run(warm_worker, list(cfg.warm), list(cfg.metric_plugins))
    texts = {s.scenario_path: Path(s.scenario_path).read_text() for s in todo}
    remote = dataclasses.replace(cfg, root="")
    futures = {client.submit(_dask_task, s, texts[s.scenario_path], remote, key=f"socnav-job-{s.hash}",
                             pure=False): s for s in todo}

    def results() -> Iterator[dict[str, object]]:
        for fut in as_completed(futures):
            spec = futures[fut]
            try:
                row, npz, js = fut.result()
            except KilledWorker as exc:  # its worker died (every time the scheduler tried)
                row, npz, js = failure_row(spec, FailureKind.WORKER_DIED, f"{type(exc).__name__}: {exc}",
                                           math.nan), None, ""
            except Exception as exc:  # the task could not run
                row, npz, js = failure_row(spec, FailureKind.CRASH, f"{type(exc).__name__}: {exc}", math.nan), None, ""
            row = dict(row)
            row["episode"] = store.write_episode_bytes(spec.stem, npz, js) if npz is not None else ""
            store.write_row(spec.to_dict(), row)
            yield row

    return results()


# ----------------------------------------------------------------------------------------------------------------
# A batch
# ----------------------------------------------------------------------------------------------------------------

TABLE_EVERY_S = 30.0
"""During a run the CSV is rebuilt at most this often [s] (and always at the end)."""


@dataclass(frozen=True)
class BatchSummary:
    """total jobs of this invocation, skipped (finished before), ran, failed (of those run), the table path;
    failures: failure value -> count (of those run); failed_before: how many of the skipped jobs are failure rows
    (a failure row is final: the job does not run again), failures_before their kinds."""

    total: int
    skipped: int
    ran: int
    failed: int
    table: Path
    failures: Mapping[str, int] = dataclasses.field(default_factory=dict)
    failed_before: int = 0
    failures_before: Mapping[str, int] = dataclasses.field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """No job of this invocation's grid is a failure row (run now or before)."""
        return not (self.failed or self.failed_before)

    def line(self) -> str:
        """'12 jobs: 0 already done, 12 run, 2 failed (worker_died: 1, planner_raised: 1); table: DIR/episodes.csv',
        with '; 3 of the done jobs had failed (...)' after the failed count when some had."""

        def kinds(counts: Mapping[str, int]) -> str:
            return " (" + ", ".join(f"{k}: {v}" for k, v in counts.items()) + ")" if counts else ""

        before = f"; {self.failed_before} of the done jobs had failed{kinds(self.failures_before)}" \
            if self.failed_before else ""
        return (f"{self.total} jobs: {self.skipped} already done, {self.ran} run, {self.failed} failed"
                f"{kinds(self.failures)}{before}; table: {self.table}")


def _warn(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def environment_versions() -> dict[str, str]:
    """Versions of Python and of the packages that shape the results."""
    out = {"python": platform.python_version(), "socnav": __version__}
    for pkg in ("mairl", "numpy", "scipy", "pymunk", "cvxpy", "piqp", "clarabel", "dask", "distributed"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def run_batch(specs: Sequence[JobSpec], out: str | os.PathLike[str], *, executor: str = "serial", jobs: int = 1,
              scheduler: str | None = None, timeout: float | None = None,
              data_dir: str | os.PathLike[str] | None = None, thresholds: MetricThresholds = DEFAULT_THRESHOLDS,
              progress: bool = True, command: str = "",
              on_row: Callable[[dict[str, object]], None] | None = None,
              warn: Callable[[str], None] = _warn, metric_plugins: Sequence[str] = ()) -> BatchSummary:
    """Run the jobs of `specs` not yet finished in `out` (see socnav.store for the layout and the kill safety),
    with a tqdm bar (episodes done, failures, ETA) on stderr when `progress`. Damaged row files and run.json are
    moved aside (RunStore.check_files) with a message to `warn`. RunBusyError when another run holds the
    directory; BatchInterrupted (with its summary) after Ctrl-C, once the table is rebuilt. `metric_plugins`
    (package.module:NAME) are registered here and in every worker before any job, so their columns join the
    rows (ValueError for one that does not load)."""
    for spec in metric_plugins:
        load_metric_plugin(spec)
    with user_interrupts():
        return _run_batch(specs, out, executor=executor, jobs=jobs, scheduler=scheduler, timeout=timeout,
                          data_dir=data_dir, thresholds=thresholds, progress=progress, command=command,
                          on_row=on_row, warn=warn, metric_plugins=tuple(metric_plugins))


def _run_batch(specs: Sequence[JobSpec], out: str | os.PathLike[str], *, executor: str, jobs: int,
               scheduler: str | None, timeout: float | None, data_dir: str | os.PathLike[str] | None,
               thresholds: MetricThresholds, progress: bool, command: str,
               on_row: Callable[[dict[str, object]], None] | None, warn: Callable[[str], None],
               metric_plugins: tuple[str, ...] = ()) -> BatchSummary:
    from tqdm import tqdm

    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor '{executor}' (choose from {', '.join(EXECUTORS)})")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    store = RunStore(out)
    cfg = WorkerConfig(root=str(store.root), data_dir=None if data_dir is None else str(data_dir),
                       thresholds=thresholds, timeout=timeout,
                       warm=tuple(dict.fromkeys(s.planner for s in specs if not is_plugin(s.planner))),
                       metric_plugins=metric_plugins)
    meta = {"command": command, "metric_plugins": list(metric_plugins), "executor": executor, "workers": jobs,
            "scheduler": scheduler or "",
            "episode_timeout_s": timeout, "thresholds": thresholds.to_dict(), "versions": environment_versions(),
            "updated": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}
    with store.lock():
        store.clean_temporaries()
        for message in store.check_files():
            warn(message)
        merged = store.merge_jobs([s.to_dict() for s in specs], meta)
        done = store.finished()
        todo = [s for s in specs if s.hash not in done]
        skipped = len(specs) - len(todo)
        before = Counter(str(f) for s in specs if s.hash in done and (f := store.read_row(s.hash).get("failure")))
        store.write_table(merged, thresholds)
        failed = ran = 0
        failures: Counter[str] = Counter()
        interrupted: BatchInterrupted | None = None
        try:
            with contextlib.ExitStack() as stack:
                if not todo:
                    results: Iterator[dict[str, object]] = iter(())
                elif executor == "serial":
                    results = _serial(todo, store, cfg)
                elif executor == "process":
                    results = _process_pool(todo, cfg, jobs, stack)
                else:
                    results = _dask(todo, store, cfg, jobs, scheduler, stack)
                bar = stack.enter_context(tqdm(total=len(specs), initial=skipped, desc="episodes", unit="ep",
                                               disable=not progress, dynamic_ncols=True))
                bar.set_postfix(failed=0)
                last_table = time.monotonic()
                for row in results:
                    ran += 1
                    if row.get("failure"):
                        failed += 1
                        failures[str(row["failure"])] += 1
                    bar.set_postfix(failed=failed, refresh=False)
                    bar.update(1)
                    if on_row is not None:
                        on_row(row)
                    if time.monotonic() - last_table > TABLE_EVERY_S:
                        store.write_table(merged, thresholds)
                        last_table = time.monotonic()
        except BatchInterrupted as exc:  # the workers are stopped (the stack closed); finished rows are kept
            interrupted = exc
            committed = store.finished()  # also rows a worker committed but had not reported yet
            ran = max(ran, sum(s.hash in committed for s in todo))
        finally:
            table, _ = store.write_table(merged, thresholds)
        summary = BatchSummary(total=len(specs), skipped=skipped, ran=ran, failed=failed, table=table,
                               failures=dict(failures.most_common()), failed_before=before.total(),
                               failures_before=dict(before.most_common()))
        store.update_run(last_summary={"jobs": len(specs), "skipped": skipped, "ran": ran, "failed": failed,
                                       "failures": dict(summary.failures), "interrupted": interrupted is not None})
    if interrupted is not None:
        interrupted.summary = summary
        raise interrupted
    return summary
