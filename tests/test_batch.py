"""Batch runs: a deterministic, hashed job list; resume without losing or repeating an episode, even after kill -9;
failing plug-in planners recorded as rows while the batch goes on; the process pool and Dask reproduce the serial
results."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from short_scenarios import write_short_scenarios

from mairl.population import shipped_weights_path
from socnav.batch import FAILURES, TIMING_COLUMNS, JobSpec, execute_job, expand_grid, failure_row, planner_for
from socnav.cli import main
from socnav.crowds import make_crowd
from socnav.episode import FailureKind, load_episode
from socnav.planners import make_planner
from socnav.predictors import make_forecaster
from socnav.rollout import run_episode
from socnav.scenario import load_scenario
from socnav.store import ID_UNITS

TESTS = Path(__file__).resolve().parent


@pytest.fixture()
def scenarios(tmp_path: Path) -> Path:
    return write_short_scenarios(tmp_path / "scenarios")


def csv_rows(out: Path) -> list[dict[str, str]]:
    with (out / "episodes.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def without_timing(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    """The rows as text, without the columns that measure the computer (NaN == NaN as text)."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


# ----------------------------------------------------------------------------------------------------------------
# The job list
# ----------------------------------------------------------------------------------------------------------------


def test_the_job_list_is_a_deterministic_grid_and_the_hash_covers_every_identity_field(scenarios: Path,
                                                                                      tmp_path: Path) -> None:
    files = sorted(scenarios.glob("*.toml"))
    a = expand_grid(files, ["mpc", "goal_seek"], ["mairl", "cv"], [""], [0, 1, 2])
    b = expand_grid(files, ["mpc", "goal_seek"], ["mairl", "cv"], [""], [0, 1, 2])
    assert len(a) == 2 * 2 * 2 * 3 and [s.hash for s in a] == [s.hash for s in b]
    assert len({s.hash for s in a}) == len(a) and len({s.stem for s in a}) == len(a)
    assert [(s.scenario, s.planner, s.predictor, s.seed) for s in a[:4]] == [
        ("corridor", "mpc", "mairl", 0), ("corridor", "mpc", "mairl", 1), ("corridor", "mpc", "mairl", 2),
        ("corridor", "mpc", "cv", 0)]
    assert {s.crowd for s in a} == {"social_force"}  # "" resolves to the scenario's crowd.model
    s = a[0]
    for change in ({"seed": 9}, {"planner": "goal_seek"}, {"predictor": "cv"}, {"crowd": "straight_line"},
                   {"counterfactual": False}, {"version": "9.9.9"}, {"scenario_sha256": "0" * 64},
                   {"weights_sha256": "0" * 64}):
        assert dataclasses.replace(s, **change).hash != s.hash, change
    assert dataclasses.replace(s, scenario_path="elsewhere/corridor_short.toml").hash == s.hash
    # the file's bytes, not its name, identify the scenario
    moved = tmp_path / "moved.toml"
    moved.write_bytes(files[0].read_bytes())
    assert expand_grid([moved], ["mpc"], ["mairl"], [""], [0])[0].hash == s.hash
    assert JobSpec.from_dict(s.to_dict()) == s
    # without a weights file of the scenario's own, the shipped weights (which the mairl crowd and forecaster read)
    # are part of every job's identity (tests/test_resources.py: a scenario's own file)
    assert s.weights_sha256 == hashlib.sha256(shipped_weights_path().read_bytes()).hexdigest()


def test_two_files_with_the_same_scenario_name_are_an_error_naming_both(scenarios: Path, tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    twin = tmp_path / "twin.toml"
    twin.write_text((scenarios / "corridor_short.toml").read_text())  # name = "corridor" in both
    with pytest.raises(SystemExit):
        main(["run", str(scenarios / "corridor_short.toml"), str(twin), "--out", str(tmp_path / "o")])
    assert "two scenario files define scenario 'corridor'" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------------------------
# Results on disk and resume
# ----------------------------------------------------------------------------------------------------------------


def test_a_run_writes_table_episodes_and_job_list_and_the_same_command_skips_what_is_done(
        scenarios: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "out"
    argv = ["run", str(scenarios), "--planners", "goal_seek,social_force", "--crowd", "straight_line", "--seeds", "0:2",
            "--no-counterfactual", "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    rows = csv_rows(out)
    assert len(rows) == 2 * 2 * 2 and len({r["job"] for r in rows}) == 8
    assert [(r["scenario"], r["planner"], r["seed"]) for r in rows[:3]] == [
        ("corridor", "goal_seek", "0"), ("corridor", "goal_seek", "1"), ("corridor", "social_force", "0")]
    run = json.loads((out / "run.json").read_text())
    assert [j["hash"] for j in run["jobs"]] == [r["job"] for r in rows]
    assert run["thresholds"]["personal_distance"] == 1.2 and run["versions"]["socnav"] == run["jobs"][0]["version"]
    assert "cvxpy" in run["versions"] and run["command"].startswith("socnav run ")
    for r in rows:
        assert load_episode(out / r["episode"]).seed == int(r["seed"])
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "rows").iterdir()}
    capsys.readouterr()
    assert main(argv) == 0
    assert "8 jobs: 8 already done, 0 run" in capsys.readouterr().out
    assert {p.name: p.stat().st_mtime_ns for p in (out / "rows").iterdir()} == stamps
    # an edited scenario file is a new job: its episodes run again, replacing the old rows
    crossing = scenarios / "crossing_short.toml"
    crossing.write_text(crossing.read_text() + "\n# edited\n")
    assert main(argv) == 0
    assert "8 jobs: 4 already done, 4 run" in capsys.readouterr().out
    again = csv_rows(out)
    assert len(again) == 8 and len(list((out / "rows").iterdir())) == 8
    assert [r["job"] for r in again[:4]] == [r["job"] for r in rows[:4]] and again[4]["job"] != rows[4]["job"]
    # a smaller grid into the same directory adds nothing and drops nothing
    assert main([*argv[:2], "--planner", "goal_seek", *argv[4:6], "--seeds", "0", *argv[8:]]) == 0
    assert "2 jobs: 2 already done, 0 run" in capsys.readouterr().out and len(csv_rows(out)) == 8
    # new shipped weights make every job a new one: nothing made with the old weights is kept
    monkeypatch.setattr("socnav.batch.shipped_weights_sha256", lambda: "f" * 64)
    assert main(argv) == 0
    assert "8 jobs: 0 already done, 8 run" in capsys.readouterr().out
    assert len(csv_rows(out)) == 8 and len(list((out / "rows").iterdir())) == 8


def test_a_run_killed_with_sigkill_resumes_with_no_episode_lost_repeated_or_truncated(scenarios: Path,
                                                                                     tmp_path: Path) -> None:
    out, ref = tmp_path / "killed", tmp_path / "reference"
    args = ["run", str(scenarios / "corridor_short.toml"), "--planner", "planner_plugins:Slow",
            "--crowd", "straight_line", "--seeds", "0:6", "--no-counterfactual", "--no-progress"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "socnav.cli", *args, "--out", str(out)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    rows_dir = out / "rows"
    deadline = time.monotonic() + 60.0
    while not (rows_dir.is_dir() and len(list(rows_dir.glob("*.json"))) >= 2):
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert time.monotonic() < deadline
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in rows_dir.glob("*.json")}
    assert 2 <= len(finished) < 6, "the kill must land mid-run"
    # every visible file is complete: rows parse, episodes load, the table has whole rows only
    for name, (_, data) in finished.items():
        assert json.loads(data)["job"]["hash"] == name.removesuffix(".json")
    for npz in (out / "episodes").glob("*.npz"):
        load_episode(npz)
    table = csv_rows(out)
    assert all(None not in r.values() and None not in r for r in table)
    # resume: only the unfinished jobs run; the finished rows are not rewritten
    assert main([*args, "--out", str(out)]) == 0
    after = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in rows_dir.glob("*.json")}
    assert len(after) == 6 and all(after[n] == finished[n] for n in finished)
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp") or p.name.startswith(".staging-")]
    rows = csv_rows(out)
    assert [r["seed"] for r in rows] == [str(s) for s in range(6)] and len({r["job"] for r in rows}) == 6
    # and the result is the uninterrupted run's
    assert main([*args, "--out", str(ref)]) == 0
    assert without_timing(rows) == without_timing(csv_rows(ref))


# ----------------------------------------------------------------------------------------------------------------
# Isolation
# ----------------------------------------------------------------------------------------------------------------


def test_failing_planners_become_rows_with_their_reason_and_the_batch_goes_on(
        scenarios: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    planners = "planner_plugins:Raises,planner_plugins:ReturnsNaN,planner_plugins:Sleeps,goal_seek"
    t0 = time.monotonic()
    assert main(["run", str(scenarios / "corridor_short.toml"), "--planners", planners, "--crowd", "straight_line",
                 "--seeds", "0", "--episode-timeout", "1.5", "--no-progress", "--out", str(out)]) == 1  # some failed
    assert time.monotonic() - t0 < 20.0  # the 60 s sleep was cut at the limit
    assert ("4 jobs: 0 already done, 4 run, 3 failed (planner_raised: 1, planner_nan: 1, wall_clock: 1); table: "
            in capsys.readouterr().out)
    by_planner = {r["planner"]: r for r in csv_rows(out)}
    raised, nan, slept, ok = (by_planner[p] for p in planners.split(","))
    assert raised["failure"] == "planner_raised" and raised["outcome"] == "planner_error"
    assert "deliberate failure at tick 3" in raised["error"] and load_episode(out / raised["episode"]).num_ticks == 3
    assert nan["failure"] == "planner_nan" and "returned velocity" in nan["error"]
    assert slept["failure"] == "wall_clock" and slept["outcome"] == "failed" and slept["episode"] == ""
    assert "1.5 s" in slept["error"] and slept["min_clearance_m"] == "nan"
    assert 1.4 < float(slept["wall_time_s"]) < 10.0
    assert ok["failure"] == "" and ok["outcome"] in ("success", "collision", "timeout")


FAILING_PLUGINS = """
import sys
import numpy as np
from mairl.types import GaussianForecast
from socnav.episode import PlanOutput
from socnav.planners import GoalSeek
from socnav.predictors import ConstantVelocityForecaster
from socnav.crowds import StraightLineCrowd


class SaysNaN(GoalSeek):
    def plan(self, observation):
        if observation.tick == 1:
            raise RuntimeError("tick 1: predictor: returned velocity [nan] (words of the other kinds)")
        return super().plan(observation)


class NaNVelocity(GoalSeek):
    def plan(self, observation):
        return PlanOutput(velocity=np.array([0.0, np.inf])) if observation.tick == 2 else super().plan(observation)


class Exits(GoalSeek):
    def plan(self, observation):
        sys.exit(3)


class BadForecast(ConstantVelocityForecaster):
    def forecast(self, observation):
        f = super().forecast(observation)
        return GaussianForecast(mean=f.mean[:, :, :1], cov=f.cov, dt=f.dt) if observation.tick == 1 else f


class CrowdRaises(StraightLineCrowd):
    def act(self, world, robot, rng):
        raise RuntimeError("the crowd model broke")
"""


@pytest.mark.parametrize(("planner", "predictor", "crowd", "kind"), [
    ("failing_kinds:SaysNaN", "none", "straight_line", FailureKind.PLANNER_RAISED),
    ("failing_kinds:NaNVelocity", "none", "straight_line", FailureKind.PLANNER_NAN),
    ("goal_seek", "failing_kinds:BadForecast", "straight_line", FailureKind.PREDICTOR_ERROR),
    ("goal_seek", "none", "failing_kinds:CrowdRaises", FailureKind.CRASH),
    ("failing_kinds:Exits", "none", "straight_line", FailureKind.WORKER_DIED),
])
def test_each_failure_kind_is_the_row_failure_as_the_episode_or_the_batch_set_it(
        planner: str, predictor: str, crowd: str, kind: FailureKind, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "failing_kinds.py").write_text(FAILING_PLUGINS)
    monkeypatch.syspath_prepend(str(tmp_path))
    scen = write_short_scenarios(tmp_path / "scen")
    (spec,) = expand_grid([scen / "corridor_short.toml"], [planner], [predictor], [crowd], [0], counterfactual=False)
    outcome = execute_job(spec)
    assert outcome.row["failure"] == kind.value and isinstance(outcome.row["failure"], str)
    if kind in (FailureKind.CRASH, FailureKind.WORKER_DIED):
        assert outcome.episode is None and outcome.row["outcome"] == "failed"
    else:  # the kind comes from the episode (set where it failed, not read from the message)
        assert outcome.episode is not None and outcome.episode.failure is kind
        assert outcome.row["outcome"] == "planner_error" and outcome.row["error"] == outcome.episode.error


def test_the_failure_column_holds_the_strings_of_the_failure_kinds() -> None:
    assert FAILURES == ("planner_raised", "planner_nan", "predictor_error", "wall_clock", "crash", "worker_died")
    assert set(FAILURES) == {k.value for k in FailureKind} - {""} and FailureKind.NONE.value == ""
    for kind in FAILURES:
        assert kind in ID_UNITS["failure"]["description"]
    spec = JobSpec("s", "s.toml", "0" * 64, "goal_seek", "none", "straight_line", 0)
    assert failure_row(spec, FailureKind.CRASH, "boom", 1.0)["failure"] == "crash"
    with pytest.raises(ValueError, match="failure_row: failure must be a FailureKind other than NONE, got 'crash'"):
        failure_row(spec, "crash", "boom", 1.0)  # type: ignore[arg-type]


def test_the_wall_clock_limit_holds_between_plan_calls_where_no_timer_signal_can_be_used(tmp_path: Path) -> None:
    scen = write_short_scenarios(tmp_path, duration=10.0)  # 100 plan() calls of 10 ms: 1 s to the end
    (spec,) = expand_grid([scen / "corridor_short.toml"], ["planner_plugins:Slow"], ["none"], ["straight_line"], [0],
                          counterfactual=False)
    result: list = []
    worker = threading.Thread(target=lambda: result.append(execute_job(spec, timeout=0.3)))
    worker.start()
    worker.join()
    (outcome,) = result
    assert outcome.row["failure"] == "wall_clock" and outcome.episode is None
    assert 0.3 <= outcome.row["wall_time_s"] < 0.6  # stopped at the first plan() call past the limit


@pytest.mark.parametrize(("argv", "words"), [
    (["--planner", "nosuch_module_xyz:P"],
     "argument --planner: plug-in planner 'nosuch_module_xyz:P': cannot import module 'nosuch_module_xyz'"),
    (["--planners", "goal_seek,planner_plugins:Missing"],
     "argument --planners: plug-in planner 'planner_plugins:Missing': module 'planner_plugins' has no attribute"),
    (["--planner", "planner_plugins:NotAPlanner"], "does not implement the Planner protocol"),
    (["--planners", "goal_seek,teleport"], "argument --planners: unknown planner 'teleport'"),
    (["--scheduler", "tcp://nowhere:1", "--executor", "process"], "argument --scheduler: needs --executor dask"),
    (["--episode-timeout", "0"], "argument --episode-timeout: expected a number of seconds > 0"),
])
def test_bad_planner_plugins_and_executor_options_are_errors_naming_the_argument(
        argv: list[str], words: str, scenarios: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["run", str(scenarios / "corridor_short.toml"), *argv, "--out", str(tmp_path / "o")])
    assert info.value.code == 2
    assert words in capsys.readouterr().err


def test_a_user_planner_next_to_the_users_files_is_loaded_by_module_path(scenarios: Path, tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    # the example class of the README (docs_snippet_issue7.md)
    (tmp_path / "my_planners.py").write_text('''
import numpy as np
from socnav.episode import Observation, PlanOutput

class Straight:
    """Walk straight to the goal at the preferred speed; ignore everyone."""

    def reset(self, scenario, seed):
        self.speed = scenario.robot.preferred_speed

    def plan(self, observation: Observation) -> PlanOutput:
        offset = observation.goal - observation.robot.position
        return PlanOutput(velocity=self.speed * offset / max(np.linalg.norm(offset), 1e-9))
''')
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    assert main(["run", str(scenarios / "crossing_short.toml"), "--planner", "my_planners:Straight",
                 "--crowd", "straight_line", "--seeds", "0", "--no-progress", "--out", "out"]) == 0
    (row,) = csv_rows(tmp_path / "out")
    assert row["planner"] == "my_planners:Straight" and row["failure"] == ""
    assert "__my_planners-Straight__" in row["episode"]
    ep = load_episode(tmp_path / "out" / row["episode"])
    assert ep.robot_states[-1, 1] > ep.robot_states[0, 1] + 3.0  # it walked north, toward the goal


# ----------------------------------------------------------------------------------------------------------------
# Executors
# ----------------------------------------------------------------------------------------------------------------

GRID = ["--planners", "goal_seek,mpc", "--predictor", "cv", "--crowd", "straight_line", "--seeds", "0:2",
        "--no-progress"]


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("serial")
    scen = write_short_scenarios(base / "scenarios", duration=3.0)
    assert main(["run", str(scen), *GRID, "--out", str(base / "out")]) == 0
    return scen, base / "out"


def test_a_reused_mpc_gives_the_same_episode_as_a_fresh_one(scenarios: Path) -> None:
    s = load_scenario(scenarios / "crossing_short.toml")

    def episode(planner):
        return run_episode(s, planner, make_crowd("straight_line"), 1, predictor=make_forecaster("cv"))

    reused = planner_for("mpc")
    run_episode(load_scenario(scenarios / "corridor_short.toml"), reused, make_crowd("straight_line"), 0)
    a, b = episode(make_planner("mpc")), episode(reused)
    assert np.array_equal(a.robot_states, b.robot_states) and np.array_equal(a.ped_states, b.ped_states)


def test_the_process_pool_gives_the_serial_results(serial_run: tuple[Path, Path], tmp_path: Path) -> None:
    scen, serial = serial_run
    out = tmp_path / "pool"
    assert main(["run", str(scen), *GRID, "--jobs", "2", "--executor", "process", "--out", str(out)]) == 0
    assert len(csv_rows(out)) == 8
    assert without_timing(csv_rows(out)) == without_timing(csv_rows(serial))
    run = json.loads((out / "run.json").read_text())
    assert run["executor"] == "process" and run["workers"] == 2


def test_a_two_worker_dask_local_cluster_gives_the_serial_results(serial_run: tuple[Path, Path],
                                                                  tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    try:  # can Dask start at all here (sockets, processes)?
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None):
            pass
    except Exception as exc:  # pragma: no cover - environment dependent
        pytest.skip(f"a Dask LocalCluster cannot start here: {exc}")
    scen, serial = serial_run
    out = tmp_path / "dask"
    assert main(["run", str(scen), *GRID, "--jobs", "2", "--executor", "dask", "--out", str(out)]) == 0
    assert without_timing(csv_rows(out)) == without_timing(csv_rows(serial))
    row = csv_rows(out)[-1]
    a, b = load_episode(out / row["episode"]), load_episode(serial / row["episode"])
    assert a.planner == "mpc" and np.array_equal(a.robot_states, b.robot_states)
