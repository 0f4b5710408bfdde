"""Issue 12, section 2 and the batch part of section 3: batches that never hang and never die silently. A worker
that dies becomes a worker_died row and the batch goes on; a plug-in's SystemExit or KeyboardInterrupt is its job's
failure, not the end of the batch; the exit code says whether jobs failed; Ctrl-C stops cleanly and resumes;
damaged run files are moved aside; the grid is capped; bad --seeds/--out/--jobs are one-line errors.

The runs that can kill or hang a process run the CLI in a subprocess with a timeout, so a hang fails the test."""

from __future__ import annotations

import csv
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from short_scenarios import write_short_scenarios

from socnav import batch
from socnav.batch import FAILURES, MAX_JOBS, TIMING_COLUMNS, TooManyJobs, expand_grid
from socnav.cli import main
from socnav.store import ID_UNITS, CorruptFileError, RunStore

PLUGINS = '''
"""Plug-in planners that end (or try to end) the process running them at tick 2; goal_seek until then."""
import os
import signal
import sys
import time

from socnav.planners import GoalSeek


class _AtTick2(GoalSeek):
    def plan(self, observation):
        if observation.tick == 2:
            self.misbehave()
        return super().plan(observation)


class ExitsHard(_AtTick2):
    def misbehave(self):
        os._exit(3)


class CallsSysExit(_AtTick2):
    def misbehave(self):
        sys.exit(7)


class RaisesKeyboardInterrupt(_AtTick2):
    def misbehave(self):
        raise KeyboardInterrupt


class Aborts(_AtTick2):
    def misbehave(self):
        os.abort()


class Segfaults(_AtTick2):
    def misbehave(self):
        os.kill(os.getpid(), signal.SIGSEGV)


class BlocksTheTimer(_AtTick2):
    """Hangs where the SIGALRM of --episode-timeout cannot reach it (as a C loop would)."""

    def misbehave(self):
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
        time.sleep(60.0)


class Slow(GoalSeek):
    """goal_seek, 20 ms of wall clock per plan() call."""

    def plan(self, observation):
        time.sleep(0.02)
        return super().plan(observation)
'''

BAD = {"dying:ExitsHard": "exited with code 3", "dying:CallsSysExit": "exit code 7",
       "dying:RaisesKeyboardInterrupt": "raised KeyboardInterrupt itself", "dying:Aborts": "signal SIGABRT (6)",
       "dying:Segfaults": "signal SIGSEGV (11)"}
"""The dying plug-ins and what the error column of their rows says."""

RUN_TIMEOUT_S = 240.0
"""A subprocess run that takes longer than this hangs (the runs here take seconds)."""


@pytest.fixture()
def setup(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Path, dict[str, str]]:
    """(a 2 s corridor scenario, the environment of a subprocess that finds the `dying` plug-ins); the plug-ins
    importable in-process too."""
    plugins = tmp_path / "plugins"
    plugins.mkdir()
    (plugins / "dying.py").write_text(PLUGINS)
    monkeypatch.syspath_prepend(str(plugins))
    scen = write_short_scenarios(tmp_path / "scenarios", duration=2.0) / "corridor_short.toml"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(plugins), os.environ.get("PYTHONPATH", "")]))
    return scen, env


def _no_core_dumps() -> None:
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def socnav(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """`socnav ARGS` in a subprocess (no core files); a hang fails the test after RUN_TIMEOUT_S."""
    return subprocess.run([sys.executable, "-m", "socnav.cli", *args], env=env, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S, preexec_fn=_no_core_dumps)


def csv_rows(out: Path) -> list[dict[str, str]]:
    with (out / "episodes.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def without_timing(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def grid(scen: Path, planners: str, seeds: str = "0:2") -> list[str]:
    return ["run", str(scen), "--planners", planners, "--crowd", "straight_line", "--seeds", seeds,
            "--no-counterfactual", "--no-progress"]


# ----------------------------------------------------------------------------------------------------------------
# 1. The process pool: a dead worker is a row, the batch goes on, resume does not hang
# ----------------------------------------------------------------------------------------------------------------


def test_a_dying_pool_worker_gives_its_job_a_worker_died_row_and_the_batch_goes_on(
        setup: tuple[Path, dict[str, str]], tmp_path: Path) -> None:
    scen, env = setup
    out, ref = tmp_path / "pool", tmp_path / "serial_ok"
    args = grid(scen, ",".join([*BAD, "goal_seek"]))
    done = socnav([*args, "--jobs", "2", "--out", str(out)], env)
    assert done.returncode == 1, done.stderr
    assert "12 jobs: 0 already done, 12 run, 10 failed (worker_died: 10); table: " in done.stdout
    rows = csv_rows(out)
    assert len(rows) == 12 and len(list((out / "rows").glob("*.json"))) == 12
    for r in rows:
        if r["planner"] in BAD:
            assert r["failure"] == "worker_died" and r["outcome"] == "failed" and r["episode"] == ""
            assert BAD[r["planner"]] in r["error"], r
    # the innocent jobs are the serial run's, bit for bit
    assert socnav([*grid(scen, "goal_seek"), "--out", str(ref)], env).returncode == 0
    ok = [r for r in rows if r["planner"] == "goal_seek"]
    assert len(ok) == 2 and without_timing(ok) == without_timing(csv_rows(ref))
    # resume: nothing runs again, nothing hangs; the failures are still reported
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "rows").iterdir()}
    again = socnav([*args, "--jobs", "2", "--out", str(out)], env)
    assert again.returncode == 1
    assert "12 jobs: 12 already done, 0 run, 0 failed; 10 of the done jobs had failed (worker_died: 10)" in again.stdout
    assert {p.name: p.stat().st_mtime_ns for p in (out / "rows").iterdir()} == stamps


def test_a_pool_worker_stuck_out_of_the_timers_reach_is_killed_and_recorded_as_wall_clock(
        setup: tuple[Path, dict[str, str]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    scen, _ = setup
    monkeypatch.setattr(batch, "HARD_KILL_GRACE_S", 0.5)
    out = tmp_path / "out"
    assert main([*grid(scen, "dying:BlocksTheTimer,goal_seek", "0"), "--jobs", "2", "--episode-timeout", "0.5",
                 "--out", str(out)]) == 1
    stuck, ok = (next(r for r in csv_rows(out) if r["planner"] == p) for p in ("dying:BlocksTheTimer", "goal_seek"))
    assert stuck["failure"] == "wall_clock" and "did not stop; its worker was killed" in stuck["error"]
    assert 1.0 <= float(stuck["wall_time_s"]) < 30.0  # killed at limit + grace, not after the 60 s sleep
    assert ok["failure"] == ""


# ----------------------------------------------------------------------------------------------------------------
# 2. Serial: a plug-in's SystemExit or KeyboardInterrupt is its job's failure
# ----------------------------------------------------------------------------------------------------------------


def test_serially_a_plug_ins_sys_exit_and_keyboard_interrupt_become_rows_like_in_the_pool(
        setup: tuple[Path, dict[str, str]], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scen, env = setup
    planners = "dying:CallsSysExit,dying:RaisesKeyboardInterrupt,goal_seek"
    serial, pool = tmp_path / "serial", tmp_path / "pool"
    assert main([*grid(scen, planners, "0"), "--out", str(serial)]) == 1
    assert "3 jobs: 0 already done, 3 run, 2 failed (worker_died: 2); table: " in capsys.readouterr().out
    rows = {r["planner"]: r for r in csv_rows(serial)}
    assert rows["dying:CallsSysExit"]["failure"] == "worker_died"
    assert "SystemExit, which would have ended its process with exit code 7" in rows["dying:CallsSysExit"]["error"]
    assert rows["dying:RaisesKeyboardInterrupt"]["failure"] == "worker_died"
    assert "not a Ctrl-C of the user" in rows["dying:RaisesKeyboardInterrupt"]["error"]
    assert rows["goal_seek"]["failure"] == "" and rows["goal_seek"]["episode"]
    # the pool catches them the same way: the same rows
    assert socnav([*grid(scen, planners, "0"), "--jobs", "2", "--out", str(pool)], env).returncode == 1
    assert without_timing(csv_rows(pool)) == without_timing(csv_rows(serial))


def test_serially_os_exit_ends_the_run_with_the_plug_ins_code_and_the_pool_of_one_catches_it(
        setup: tuple[Path, dict[str, str]], tmp_path: Path) -> None:
    # documented (README, Batch runs): os._exit cannot be caught in-process; --executor process --jobs 1 can
    scen, env = setup
    args = grid(scen, "dying:ExitsHard,goal_seek", "0")
    assert socnav([*args, "--out", str(tmp_path / "serial")], env).returncode == 3
    done = socnav([*args, "--executor", "process", "--out", str(tmp_path / "pool1")], env)
    assert done.returncode == 1 and "2 jobs: 0 already done, 2 run, 1 failed (worker_died: 1)" in done.stdout
    assert {r["planner"]: r["failure"] for r in csv_rows(tmp_path / "pool1")} == {
        "dying:ExitsHard": "worker_died", "goal_seek": ""}


# ----------------------------------------------------------------------------------------------------------------
# 3. Dask: a worker killed every time is worker_died
# ----------------------------------------------------------------------------------------------------------------


def test_under_dask_a_job_that_kills_its_worker_is_worker_died(setup: tuple[Path, dict[str, str]],
                                                             tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    scen, env = setup
    # KilledWorker at the first death (by default the scheduler tries 3 more workers). Alone in the run: a task
    # queued on the dying worker counts that death too (Dask's rule, see the README)
    env = dict(env, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="0")
    done = socnav([*grid(scen, "dying:ExitsHard", "0"), "--executor", "dask", "--jobs", "1",
                   "--out", str(tmp_path / "dask")], env)
    if done.returncode not in (0, 1) and "LocalCluster" in done.stderr:  # pragma: no cover - environment
        pytest.skip(f"a Dask LocalCluster cannot start here: {done.stderr[-300:]}")
    assert done.returncode == 1, done.stderr[-2000:]
    assert "1 jobs: 0 already done, 1 run, 1 failed (worker_died: 1)" in done.stdout
    (row,) = csv_rows(tmp_path / "dask")
    assert row["failure"] == "worker_died" and row["error"].startswith("KilledWorker: ")
    assert row["episode"] == "" and row["outcome"] == "failed"


# ----------------------------------------------------------------------------------------------------------------
# 4. The exit code and the summary line
# ----------------------------------------------------------------------------------------------------------------


def test_the_exit_code_is_1_while_a_job_of_the_grid_failed_and_0_when_none_did(
        setup: tuple[Path, dict[str, str]], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scen, _ = setup
    assert "worker_died" in FAILURES and "worker_died" in ID_UNITS["failure"]["description"]
    out = tmp_path / "out"
    assert main([*grid(scen, "dying:CallsSysExit,goal_seek", "0:2"), "--out", str(out)]) == 1
    assert capsys.readouterr().out.strip() == (
        f"4 jobs: 0 already done, 4 run, 2 failed (worker_died: 2); table: {out / 'episodes.csv'}")
    # the part of the grid that did not fail
    assert main([*grid(scen, "goal_seek", "0:2"), "--out", str(out)]) == 0
    assert "2 jobs: 2 already done, 0 run, 0 failed; table: " in capsys.readouterr().out
    run = json.loads((out / "run.json").read_text())
    assert run["last_summary"]["failures"] == {} and run["last_summary"]["interrupted"] is False


# ----------------------------------------------------------------------------------------------------------------
# 5. Ctrl-C stops cleanly and resumes
# ----------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_ctrl_c_stops_with_a_message_and_exit_code_130_and_the_same_command_resumes(
        jobs: str, setup: tuple[Path, dict[str, str]], tmp_path: Path) -> None:
    scen, env = setup
    out = tmp_path / "out"
    args = [*grid(scen, "dying:Slow", "0:8"), "--jobs", jobs, "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "socnav.cli", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    rows_dir = out / "rows"
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while not (rows_dir.is_dir() and len(list(rows_dir.glob("*.json"))) >= 2):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does: SIGINT to the whole foreground group
    stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    finished = {p.name: p.read_bytes() for p in rows_dir.glob("*.json")}
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and stdout == ""
    assert f"interrupted: {len(finished)} of 8 jobs done; run the same command again to resume" in stderr
    assert 2 <= len(finished) < 8, "the interrupt must land mid-run"
    assert len(csv_rows(out)) == len(finished)  # the table was rebuilt before exiting
    again = socnav(args, env)
    assert again.returncode == 0, again.stderr
    assert f"8 jobs: {len(finished)} already done, {8 - len(finished)} run, 0 failed" in again.stdout
    assert all((rows_dir / n).read_bytes() == data for n, data in finished.items())
    assert [r["seed"] for r in csv_rows(out)] == [str(s) for s in range(8)]


# ----------------------------------------------------------------------------------------------------------------
# 6. Damaged row files and run.json
# ----------------------------------------------------------------------------------------------------------------


def test_damaged_row_files_are_moved_aside_with_a_warning_naming_them_and_their_jobs_run_again(
        setup: tuple[Path, dict[str, str]], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scen, _ = setup
    out = tmp_path / "out"
    args = [*grid(scen, "goal_seek", "0:3"), "--out", str(out)]
    assert main(args) == 0
    reference = without_timing(csv_rows(out))
    truncated, foreign, garbage = sorted((out / "rows").glob("*.json"))
    truncated.write_bytes(truncated.read_bytes()[:40])
    foreign.write_text('{"job": {"hash": "0123456789abcdef", "stem": "x"}, "row": {}}')
    garbage.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(CorruptFileError, match=f"{truncated}.* is not valid JSON"):
        RunStore(out).read_row(truncated.stem)
    capsys.readouterr()
    assert main(args) == 0
    captured = capsys.readouterr()
    assert f"warning: {truncated} is not valid JSON (" in captured.err
    assert f"warning: {foreign} holds the row of job '0123456789abcdef', not of job '{foreign.stem}'" in captured.err
    assert f"warning: {garbage} is not UTF-8 text" in captured.err
    assert f"moved it to {truncated}.corrupt, and its job runs again" in captured.err
    assert "3 jobs: 0 already done, 3 run, 0 failed" in captured.out
    assert all(p.with_name(p.name + ".corrupt").is_file() for p in (truncated, foreign, garbage))
    assert without_timing(csv_rows(out)) == reference


def test_a_damaged_run_json_is_moved_aside_and_the_job_list_rebuilt_from_the_rows(
        setup: tuple[Path, dict[str, str]], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scen, _ = setup
    out = tmp_path / "out"
    first = [*grid(scen, "goal_seek", "0:2"), "--out", str(out)]
    second = [*grid(scen, "social_force", "0"), "--out", str(out)]
    assert main(first) == 0 and main(second) == 0
    reference = without_timing(csv_rows(out))
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "rows").iterdir()}
    run_json = out / "run.json"
    run_json.write_text('{"format": 1, "jobs": [{"hash": 5}]')
    with pytest.raises(CorruptFileError, match=f"{run_json} is not valid JSON"):
        RunStore(out).load_run()
    capsys.readouterr()
    assert main(first) == 0  # names 2 of the 3 jobs: the third comes back from its row file
    captured = capsys.readouterr()
    assert f"warning: {run_json} is not valid JSON (" in captured.err
    assert f"moved it to {run_json}.corrupt; the job list is rebuilt from {out / 'rows'}" in captured.err
    assert "2 jobs: 2 already done, 0 run" in captured.out
    assert {p.name: p.stat().st_mtime_ns for p in (out / "rows").iterdir()} == stamps  # nothing ran again
    assert without_timing(csv_rows(out)) == reference
    assert len(json.loads(run_json.read_text())["jobs"]) == 3
    # a run.json of the wrong structure is damaged too
    run_json.write_text('{"jobs": {"not": "a list"}}')
    assert main(first) == 0
    assert f"warning: {run_json} does not hold a job list" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------------------------
# 7. The job cap and the argument errors
# ----------------------------------------------------------------------------------------------------------------


def test_a_huge_grid_is_refused_before_any_job_list_is_built(setup: tuple[Path, dict[str, str]]) -> None:
    scen, _ = setup
    with pytest.raises(TooManyJobs) as info:
        expand_grid([scen], ["goal_seek", "mpc"], ["none"], [""], range(10**9))  # a range: nothing materialized
    assert (info.value.count, info.value.cap) == (2 * 10**9, MAX_JOBS)
    assert len(expand_grid([scen], ["goal_seek"], ["none"], [""], range(3), max_jobs=3)) == 3


@pytest.mark.parametrize(("argv", "words"), [
    (["--seeds", "0:1000000000"], "argument --seeds: the grid has 1,000,000,000 jobs, above the cap of 100,000"),
    (["--seeds", "0:1000000000"], "pass --max-jobs 1000000000 to run it anyway"),
    (["--seeds", "0:3", "--max-jobs", "2"], "argument --seeds: the grid has 3 jobs, above the cap of 2"),
    (["--max-jobs", "0"], "argument --max-jobs: expected >= 1, got 0"),
    (["--seeds", "-1"], "argument --seeds: seeds must be >= 0, got -1 in '-1'"),
    (["--seeds=-3:2"], "argument --seeds: seeds must be >= 0, got -3 in '-3:2'"),
    (["--seeds", "1,1"], "argument --seeds: seed 1 is given twice in '1,1'"),
    (["--seeds", "4,2,x"], "argument --seeds: expected A:B (B > A), N or a comma list of integers, got '4,2,x'"),
    (["--jobs", "0"], "argument --jobs: expected >= 1, got 0"),
    (["--episode-timeout", "inf"], "argument --episode-timeout: expected a number of seconds > 0, got inf"),
    (["--out", "{file}"], "argument --out: '{file}' is a file, not a directory"),
    (["--out", "{file}/sub"], "argument --out: '{file}/sub' cannot be made: {file} is a file"),
])
def test_bad_run_arguments_are_one_line_errors_naming_the_argument(
        argv: list[str], words: str, setup: tuple[Path, dict[str, str]], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    scen, _ = setup
    file = tmp_path / "results.txt"
    file.write_text("not a directory\n")
    argv = [a.format(file=file) for a in argv]
    out = [] if "--out" in argv else ["--out", str(tmp_path / "o")]
    with pytest.raises(SystemExit) as info:
        main(["run", str(scen), "--crowd", "straight_line", "--no-progress", *out, *argv])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert words.format(file=file) in err and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("socnav run: error: argument ")
    assert not (tmp_path / "o").exists()  # nothing written


@pytest.mark.parametrize(("argv", "words"), [
    (["realism", "--data-dir", "{tmp}", "--seeds", "0:1000000000"],
     "argument --seeds: 1,000,000,000 seeds in '0:1000000000', above the cap of 100,000"),
    (["realism", "--data-dir", "{tmp}", "--seeds", "2,2"], "argument --seeds: seed 2 is given twice"),
    (["demo", "--out", "{file}"], "argument --out: '{file}' is a file, not a directory"),
    (["demo", "--seed", "-1", "--out", "{tmp}/demo"], "argument --seed: expected >= 0, got -1"),
])
def test_the_other_commands_check_seeds_and_out_the_same_way(argv: list[str], words: str, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    file = tmp_path / "results.txt"
    file.write_text("not a directory\n")
    with pytest.raises(SystemExit) as info:
        main([a.format(tmp=tmp_path, file=file) for a in argv])
    assert info.value.code == 2
    assert words.format(file=file) in capsys.readouterr().err
