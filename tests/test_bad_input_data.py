"""Bad input on the data / mairl side (issue 12, section 3): frame-id gaps are indexed sparsely, bad data files and
arguments are one-line usage errors (exit 2) naming the file or argument, predictors reject NaN anywhere in the
observed steps, and the game separates two agents that start at the same point with the same goal.

Every file is small and synthetic, written into tmp_path."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from experiments.paper import load_paper_tracks
from experiments.paper import main as paper_experiment
from mairl.cli import main as mairl_main
from mairl.data import (
    DataError,
    DataFormatError,
    ReadSummary,
    Recording,
    load_speedway,
    load_standard_file,
    make_windows,
    speedway_split,
    standard_split,
)
from mairl.population import WeightPopulation
from mairl.types import Observation, ObservationError

SPEEDWAY_HEADER = "frame,agent_id,agent_class,x_m,y_m,speed_kmh"
PAPER_HEADER = "frame,agent_id,agent_class,x_m,y_m,speed_kmh,paper_group"


# ---- fixture builders ------------------------------------------------------------------------------------------


def standard_rows(steps: range, agents=(1, 2), frame_step: int = 10) -> list[str]:
    """Rows 'frame ped x y' of agents walking along x at 1 m/s (0.4 s steps), agent a at y = a."""
    return [f"{frame_step * t}\t{a}\t{0.4 * t:.2f}\t{float(a):.2f}" for t in steps for a in agents]


def write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def good_sgan(tmp_path: Path) -> Path:
    """25 steps of two agents: 6 standard windows."""
    return write(tmp_path / "good.txt", standard_rows(range(25)))


BAD_FILE_KINDS = ("empty", "header_only", "binary", "not_utf8")


def bad_file(tmp_path: Path, kind: str, header: str, suffix: str = ".txt") -> Path:
    """A data file of one bad kind; `header` is the format's header line ("" for the standard format)."""
    path = tmp_path / f"{kind}{suffix}"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "header_only":
        path.write_text((header or "frame_id ped_id x y") + "\n")
    elif kind == "binary":
        path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    else:  # a Latin-1 e acute in a data row
        path.write_bytes(((header + "\n") if header else "").encode() + "0,1,pedestrian,1.0,2.0,3.6,caf\xe9\n"
                         .encode("latin-1"))
    return path


def speedway_rows(frames, agent: int = 1, cls: str = "pedestrian") -> list[str]:
    return [f"{f},{agent},{cls},{0.1 * i:.3f},0.000,3.6" for i, f in enumerate(frames)]


def dense_windows_reference(rec: Recording, t_win: int, min_agents: int, stride: int, first_frame=None,
                            last_frame=None):
    """The former dense-grid windowing (agents x every step of the frame range), for small recordings only."""
    f0 = int(rec.frame.min())
    step = (rec.frame - f0) // rec.frame_step
    n_steps = int(step.max()) + 1
    ids, a_idx = np.unique(rec.agent, return_inverse=True)
    present = np.zeros((ids.size, n_steps), dtype=bool)
    present[a_idx, step] = True
    pos = np.full((ids.size, n_steps, 2), np.nan)
    pos[a_idx, step] = rec.xy
    if n_steps < t_win:
        return [], (0, 0, 0, 0, 0)
    csum = np.concatenate([np.zeros((ids.size, 1), dtype=np.int64), np.cumsum(present, axis=1)], axis=1)
    counts = csum[:, t_win:] - csum[:, : n_steps - t_win + 1]
    complete = counts == t_win
    partial = (counts > 0) & ~complete
    starts = np.arange(0, n_steps - t_win + 1, stride)
    start_frame = f0 + starts * rec.frame_step
    inside = np.ones(starts.shape, dtype=bool)
    if first_frame is not None:
        inside &= start_frame >= first_frame
    if last_frame is not None:
        inside &= start_frame + (t_win - 1) * rec.frame_step <= last_frame
    starts = starts[inside]
    n_complete = complete[:, starts].sum(axis=0)
    kept = starts[n_complete >= min_agents]
    windows = [(pos[np.flatnonzero(complete[:, s]), s: s + t_win], ids[np.flatnonzero(complete[:, s])],
                f0 + (s + np.arange(t_win)) * rec.frame_step) for s in kept]
    counts_ = (int(starts.size), len(windows), int((n_complete < min_agents).sum()),
               int(sum(w[1].size for w in windows)), int(partial[:, starts].sum()))
    return windows, counts_


def random_recording(seed: int, frame_step: int) -> Recording:
    """Up to 6 agents with tracks broken by gaps, on a grid of frame_step ids per step."""
    rng = np.random.default_rng(seed)
    rows = []
    for agent in range(int(rng.integers(1, 7))):
        steps = np.flatnonzero(rng.random(60) < 0.85) + int(rng.integers(0, 5))
        rows += [(int(s) * frame_step + 7, agent * 3, rng.normal(), rng.normal()) for s in steps]
    rows.sort(key=lambda r: (r[0], r[1]))
    arr = np.array(rows, dtype=float)
    summary = ReadSummary("random", len(rows), len(rows), 0, 0)
    return Recording(frame=arr[:, 0].astype(np.int64), agent=arr[:, 1].astype(np.int64), xy=arr[:, 2:4],
                     speed=None, frame_step=frame_step, dt=0.4, source="random", summary=summary)


# ---- 1. frame-id gaps: sparse indexing, memory proportional to the rows ----------------------------------------


def test_sgan_file_with_a_far_off_frame_id_loads_into_the_right_tracks_with_small_arrays(tmp_path):
    path = write(tmp_path / "gap.txt", [f"{f}\t{a}\t{0.1 * f:.1f}\t{float(a)}" for f in (0, 10, 20) for a in (1, 2)]
                 + ["1000000000000\t1\t5.0\t1.0"])
    tracemalloc.start()
    rec = load_standard_file(path)
    windows = make_windows(rec, n_obs=2, n_pred=1)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 2_000_000  # bytes; the former dense grid asked for 10**11 steps x 2 agents
    assert rec.frame.shape == (7,) and rec.xy.shape == (7, 2)
    assert len(windows) == 1  # frames 0, 10, 20; the far-off row is alone
    (w,) = windows
    assert w.xy.shape == (2, 3, 2)
    assert np.array_equal(w.agent, [1, 2]) and np.array_equal(w.frame, [0, 10, 20])
    assert np.array_equal(w.xy[:, :, 0], [[0.0, 1.0, 2.0]] * 2)
    s = windows.summaries[0]
    # partial: starts 1 and 2 of both agents (steps 3, 4 are empty), and the last start, holding agent 1's far row
    assert (s.n_windows, s.n_agent_windows, s.n_agent_windows_partial) == (1, 2, 5)
    assert s.n_starts == 10**11 - 1  # every start of the frame range is counted, none is allocated


def test_standard_split_over_a_gap_keeps_the_windows_on_both_sides(tmp_path):
    far = 10**9
    lines = standard_rows(range(25)) + [f"{far + 10 * t}\t{a}\t{0.4 * t:.2f}\t{float(a):.2f}" for t in range(20)
                                        for a in (1, 2)]
    path = write(tmp_path / "two_parts.txt", lines)
    split = standard_split("gap", path, path)
    assert len(split.test) == 6 + 1
    assert [int(w.frame[0]) for w in split.test][-1] == far
    assert all(w.xy.shape == (2, 20, 2) for w in split.test)


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("stride", [1, 3])
def test_sparse_windows_equal_the_dense_reference(seed, stride):
    rec = random_recording(seed, frame_step=10)
    lo, hi = int(rec.frame.min()) + 50, int(rec.frame.max()) - 40
    for bounds in ({}, {"first_frame": lo}, {"last_frame": hi}, {"first_frame": lo, "last_frame": hi}):
        ws = make_windows(rec, n_obs=3, n_pred=2, min_agents=2, stride=stride, **bounds)
        ref, counts = dense_windows_reference(rec, 5, 2, stride, **bounds)
        s = ws.summaries[0]
        assert (s.n_starts, s.n_windows, s.n_starts_few_agents, s.n_agent_windows,
                s.n_agent_windows_partial) == counts
        for w, (xy, agent, frame) in zip(ws, ref, strict=True):
            assert np.array_equal(w.xy, xy) and np.array_equal(w.agent, agent) and np.array_equal(w.frame, frame)


def test_speedway_recording_with_a_far_off_frame_id_splits_with_small_arrays(tmp_path):
    lines = [SPEEDWAY_HEADER] + [f"{f},{a},pedestrian,{0.1 * f:.2f},{float(a)},3.6" for f in range(0, 400)
                                 for a in (1, 2)] + ["1000000000000,1,pedestrian,0.0,0.0,3.6"]
    path = write(tmp_path / "sw.csv", lines)
    tracemalloc.start()
    split = speedway_split(path, "gap")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 20_000_000
    assert len(split.train) > 0 or len(split.test) > 0
    assert all(w.xy.shape == (2, 20, 2) for w in (*split.train, *split.test))


@pytest.mark.parametrize("line", ["1e17\t1\t0.0\t0.0", "0\t99999999999999999999\t0.0\t0.0"])
def test_ids_beyond_2_53_are_a_format_error_naming_the_column(tmp_path, line):
    path = write(tmp_path / "big.txt", [line])
    with pytest.raises(DataFormatError) as info:
        load_standard_file(path)
    assert type(info.value) is DataFormatError
    assert f"{path}: line 1, column" in str(info.value) and "out of range" in str(info.value)


def test_realism_replay_of_a_far_off_frame_id_is_capped_naming_the_file(tmp_path):
    from socnav.realism import load_speedway_recording

    write(tmp_path / "gap.csv", [SPEEDWAY_HEADER, *speedway_rows(range(30)), *speedway_rows([10**12], agent=2)])
    with pytest.raises(DataError) as info:
        load_speedway_recording(tmp_path / "gap.csv")
    assert type(info.value) is DataError
    assert str(tmp_path / "gap.csv") in str(info.value) and "--max-frames" in str(info.value)


# ---- 2. bad data files and arguments: one line naming the file or argument, exit 2 -----------------------------

STANDARD_EXPECTED = {"empty": DataError, "header_only": DataFormatError, "binary": DataError, "not_utf8": DataError}
SPEEDWAY_EXPECTED = {"empty": DataFormatError, "header_only": DataError, "binary": DataError, "not_utf8": DataError}
PAPER_EXPECTED = SPEEDWAY_EXPECTED  # the paper experiment reads paper_tracks.csv with the Speedway reader


READERS = {  # reader, header of a good file, suffix, the error class per bad kind
    "standard": (load_standard_file, "", ".txt", STANDARD_EXPECTED),
    "speedway": (load_speedway, SPEEDWAY_HEADER, ".csv", SPEEDWAY_EXPECTED),
    "paper": (load_paper_tracks, PAPER_HEADER, ".csv", PAPER_EXPECTED),
}


@pytest.mark.parametrize("reader", READERS)
@pytest.mark.parametrize("kind", BAD_FILE_KINDS)
def test_every_reader_rejects_bad_files_naming_them(tmp_path, kind, reader):
    load, header, suffix, expected = READERS[reader]
    path = bad_file(tmp_path, kind, header, suffix)
    with pytest.raises(DataError) as info:
        load(path)
    assert type(info.value) is expected[kind]
    assert str(info.value).startswith(f"{path}: ")


def test_binary_and_non_utf8_errors_name_the_line(tmp_path):
    path = bad_file(tmp_path, "not_utf8", SPEEDWAY_HEADER, ".csv")
    with pytest.raises(DataError) as info:
        load_speedway(path)
    assert info.value.line == 2 and "not UTF-8" in str(info.value)


@pytest.mark.parametrize("kwargs", [{"frame_step": 0}, {"frame_step": -10}, {"dt": -1.0}, {"dt": float("nan")}])
def test_reader_clock_arguments_are_checked_before_reading(tmp_path, kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))) as info:
        load_standard_file(good_sgan(tmp_path), **kwargs)
    assert type(info.value) is ValueError


@pytest.mark.parametrize("blob", [b"\xff\xfe\x00", b"[1, 2]", b'{"features": 3}', b"{nope"])
def test_bad_weights_file_is_a_value_error_naming_it(tmp_path, blob):
    path = tmp_path / "w.json"
    path.write_bytes(blob)
    with pytest.raises(ValueError) as info:
        WeightPopulation.load(path)
    assert type(info.value) is ValueError and str(info.value).startswith(f"{path}: ")


def paper_main(argv: list[str]) -> int:
    """experiments/paper.py, called like the other commands here (argv[0] == "paper")."""
    return paper_experiment(argv[1:])


def run_cli(main, argv: list[str], capsys) -> str:
    """Run a CLI that must stop with a usage error: exit code 2, one 'error:' line; returns that line."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ": error: " in ln]
    assert len(lines) == 1 and "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("kind", BAD_FILE_KINDS)
@pytest.mark.parametrize("command", ["evaluate", "fit"])
def test_mairl_cli_bad_sgan_file_exits_2_naming_it(tmp_path, capsys, kind, command):
    bad = bad_file(tmp_path, kind, "")
    out = tmp_path / ("o" if command == "evaluate" else "w.json")
    line = run_cli(mairl_main, [command, "--dataset", "sgan", "--train", str(bad), "--test", str(good_sgan(tmp_path)),
                                "--out", str(out)], capsys)
    assert str(bad) in line


@pytest.mark.parametrize("kind", BAD_FILE_KINDS)
def test_mairl_cli_bad_speedway_recording_exits_2_naming_it(tmp_path, capsys, kind):
    bad = bad_file(tmp_path, kind, SPEEDWAY_HEADER, ".csv")
    for name in ("speedway_20240325-145445.csv", "speedway_20240323-134059.csv"):
        (tmp_path / name).write_bytes(bad.read_bytes())
    line = run_cli(mairl_main, ["evaluate", "--dataset", "speedway", "--data-dir", str(tmp_path), "--out",
                                str(tmp_path / "o")], capsys)
    assert "speedway_20240325-145445.csv" in line


@pytest.mark.parametrize("kind", BAD_FILE_KINDS)
def test_mairl_paper_bad_file_exits_2_naming_it(tmp_path, capsys, kind):
    bad = bad_file(tmp_path, kind, PAPER_HEADER, ".csv")
    bad.rename(tmp_path / "paper_tracks.csv")
    line = run_cli(paper_main, ["paper", "--data-dir", str(tmp_path), "--out", str(tmp_path / "o"), "--no-progress"],
                   capsys)
    assert str(tmp_path / "paper_tracks.csv") in line


@pytest.mark.parametrize("command", ["evaluate", "fit"])
def test_mairl_cli_empty_training_set_exits_2_naming_the_files(tmp_path, capsys, command):
    short = write(tmp_path / "short.txt", standard_rows(range(10)))  # 10 steps: no 20-step window
    out = tmp_path / ("o" if command == "evaluate" else "w.json")
    line = run_cli(mairl_main, [command, "--dataset", "sgan", "--train", str(short), "--test", str(good_sgan(tmp_path)),
                                "--out", str(out)], capsys)
    assert "no train" in line.replace("training", "train") and str(short) in line


def test_mairl_cli_empty_test_set_exits_2_naming_the_files(tmp_path, capsys):
    short = write(tmp_path / "short.txt", standard_rows(range(10)))
    line = run_cli(mairl_main, ["evaluate", "--dataset", "sgan", "--train", str(good_sgan(tmp_path)), "--test",
                                str(short), "--out", str(tmp_path / "o")], capsys)
    assert "no test windows" in line and str(short) in line


def test_mairl_paper_too_few_tracks_for_a_split_exits_2(tmp_path, capsys):
    rows = [PAPER_HEADER] + [f"{f},{a},pedestrian,{0.1 * f:.2f},{float(a)},3.6,{g}"
                             for a, g in enumerate(("left", "right", "up", "down")) for f in range(100)]
    write(tmp_path / "paper_tracks.csv", rows)
    line = run_cli(paper_main, ["paper", "--data-dir", str(tmp_path), "--out", str(tmp_path / "o"), "--no-progress"],
                   capsys)
    assert "paper_tracks.csv" in line and "0 to test" in line


BAD_ARGS = [
    (["evaluate", "--frame-step", "0"], "--frame-step"),
    (["evaluate", "--dt", "-1"], "--dt"),
    (["evaluate", "--dt", "inf"], "--dt"),
    (["evaluate", "--seed", "-1"], "--seed"),
    (["evaluate", "--k", "0"], "--k"),
    (["fit", "--frame-step", "0"], "--frame-step"),
    (["fit", "--dt", "-1"], "--dt"),
    (["solve", "--dt", "-1"], "--dt"),
    (["solve", "--horizon", "0"], "--horizon"),
    (["paper", "--seed", "-1"], "--seed"),
    (["paper", "--horizon", "1"], "--horizon"),
    (["paper", "--stride", "0"], "--stride"),
    (["paper", "--workers", "0"], "--workers"),
    (["paper", "--fit-demos", "0"], "--fit-demos"),
]


@pytest.mark.parametrize(("argv", "flag"), BAD_ARGS, ids=[" ".join(a) for a, _ in BAD_ARGS])
def test_mairl_cli_bad_argument_exits_2_naming_it(tmp_path, capsys, argv, flag):
    good = str(good_sgan(tmp_path))
    extra = {"evaluate": ["--dataset", "sgan", "--train", good, "--test", good, "--out", str(tmp_path / "o")],
             "fit": ["--dataset", "sgan", "--train", good, "--test", good, "--out", str(tmp_path / "w.json")],
             "solve": [], "paper": ["--data-dir", str(tmp_path), "--out", str(tmp_path / "o")]}[argv[0]]
    line = run_cli(paper_main if argv[0] == "paper" else mairl_main, [*argv, *extra], capsys)
    assert f"argument {flag}" in line


@pytest.mark.parametrize("command", ["evaluate", "paper", "fit_dir", "fit_parent"])
def test_mairl_cli_out_that_is_a_file_or_a_directory_exits_2(tmp_path, capsys, command):
    good = str(good_sgan(tmp_path))
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    argv = {"evaluate": ["evaluate", "--dataset", "sgan", "--train", good, "--test", good, "--out", str(blocker)],
            "paper": ["paper", "--data-dir", str(tmp_path), "--out", str(blocker)],
            "fit_dir": ["fit", "--dataset", "sgan", "--train", good, "--test", good, "--out", str(tmp_path)],
            "fit_parent": ["fit", "--dataset", "sgan", "--train", good, "--test", good, "--out",
                           str(blocker / "w.json")]}[command]
    line = run_cli(paper_main if command == "paper" else mairl_main, argv, capsys)
    assert "argument --out" in line and str(tmp_path) in line


def realism_argv(data_dir: Path, out: Path, *extra: str) -> list[str]:
    return ["realism", "--data-dir", str(data_dir), "--crowd", "straight_line", "--out", str(out), *extra]


@pytest.mark.parametrize(("seeds", "expect"), [("-1", "seeds must be >= 0"), ("-3:1", "seeds must be >= 0"),
                                               ("0,1,0", "seed 0 is given twice")])
def test_realism_bad_seeds_exit_2_naming_the_argument(tmp_path, capsys, seeds, expect):
    from socnav.cli import main as socnav_main

    write(tmp_path / "rec.csv", [SPEEDWAY_HEADER, *speedway_rows(range(30))])
    line = run_cli(socnav_main, realism_argv(tmp_path, tmp_path / "o", "--recordings", "rec.csv", f"--seeds={seeds}"),
                   capsys)
    assert "argument --seeds" in line and expect in line


def test_realism_out_that_is_a_file_exits_2(tmp_path, capsys):
    from socnav.cli import main as socnav_main

    write(tmp_path / "rec.csv", [SPEEDWAY_HEADER, *speedway_rows(range(30))])
    (tmp_path / "o").write_text("x")
    line = run_cli(socnav_main, realism_argv(tmp_path, tmp_path / "o", "--recordings", "rec.csv", "--seeds", "0"),
                   capsys)
    assert "argument --out" in line and str(tmp_path / "o") in line


@pytest.mark.parametrize("kind", [*BAD_FILE_KINDS, "far_off_frame", "too_short", "cars_only"])
def test_realism_bad_recording_exits_2_naming_it(tmp_path, capsys, kind):
    from socnav.cli import main as socnav_main

    if kind in BAD_FILE_KINDS:
        path = bad_file(tmp_path, kind, SPEEDWAY_HEADER, ".csv")
    else:
        path = tmp_path / f"{kind}.csv"
        rows = {"far_off_frame": [*speedway_rows(range(30)), *speedway_rows([10**12], agent=2)],
                "too_short": speedway_rows(range(5)), "cars_only": speedway_rows(range(30), cls="car")}[kind]
        write(path, [SPEEDWAY_HEADER, *rows])
    line = run_cli(socnav_main, realism_argv(tmp_path, tmp_path / "o", "--recordings", path.name, "--seeds", "0"),
                   capsys)
    assert "argument --recordings" in line and str(path) in line


def test_realism_bad_weights_file_exits_2_naming_it(tmp_path, capsys):
    from socnav.cli import main as socnav_main

    write(tmp_path / "rec.csv", [SPEEDWAY_HEADER, *speedway_rows(range(30))])
    (tmp_path / "w.json").write_bytes(b"\xff\xfe\x00")
    line = run_cli(socnav_main, realism_argv(tmp_path, tmp_path / "o", "--recordings", "rec.csv", "--seeds", "0",
                                             "--weights", str(tmp_path / "w.json")), capsys)
    assert "argument --weights" in line and str(tmp_path / "w.json") in line


# ---- 3. predictors reject NaN anywhere in the observed steps ---------------------------------------------------


def walking_xy(n_agents: int = 3, n_steps: int = 8) -> np.ndarray:
    """(N, T, 2) agents walking along x at 1 m/s, 0.4 s steps, agent i at y = 2 i."""
    t = 0.4 * np.arange(n_steps)
    return np.stack([np.stack([t, np.full(n_steps, 2.0 * i)], axis=-1) for i in range(n_agents)])


@pytest.mark.parametrize("step", [0, 3, 7])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_observation_rejects_a_non_finite_position_at_any_step_naming_agent_and_step(step, value):
    xy = walking_xy()
    xy[1, step, 0] = value
    with pytest.raises(ObservationError) as info:
        Observation(xy=xy, dt=0.4, agent=np.array([10, 11, 12]))
    assert type(info.value) is ObservationError
    assert (info.value.agent, info.value.row, info.value.step) == (11, 1, step)
    assert "agent 11 (row 1)" in str(info.value) and f"at observed step {step} of 0..7" in str(info.value)


@pytest.mark.parametrize("name", ["cv", "maxent", "mairl"])
def test_predictors_reject_an_observation_made_non_finite_after_construction(name):
    from mairl.predictors import get_predictor

    predictor = _fitted_cv() if name == "cv" else get_predictor(name).with_default_weights()
    obs = Observation(xy=walking_xy(), dt=0.4, agent=np.array([0, 1, 2]))
    assert np.all(np.isfinite(predictor.predict(obs, 12, np.random.default_rng(0)).mean))
    obs.xy[2, 0, 1] = np.nan  # the oldest step of the last agent (xy is a writable array)
    with pytest.raises(ObservationError) as info:
        predictor.predict(obs, 12, np.random.default_rng(0))
    assert (info.value.agent, info.value.step) == (2, 0)


def _fitted_cv():
    from mairl.data import Window
    from mairl.predictors.cv import ConstantVelocity

    xy = np.concatenate([walking_xy(2, 8), walking_xy(2, 20)[:, 8:] + 0.01], axis=1)
    window = Window(xy=xy, agent=np.array([0, 1]), frame=np.arange(20) * 10, dt=0.4, n_obs=8, source="t")
    return ConstantVelocity().fit([window])


def socnav_observations(ticks: int, bad_tick: int, bad_ped: int, active_bad: bool):
    """socnav Observations of 3 pedestrians at 10 Hz; pedestrian `bad_ped` has a NaN position at `bad_tick` and is
    present there iff `active_bad`."""
    from socnav.episode import Observation as SimObservation
    from socnav.episode import RobotState, WorldState

    out = []
    for k in range(ticks):
        t = 0.1 * k
        pos = np.array([[t, 0.0], [4.0, 4.0], [2.0, 6.0 - t]])
        active = np.ones(3, dtype=bool)
        if k == bad_tick:
            pos[bad_ped] = np.nan
            active[bad_ped] = active_bad
        ws = WorldState(time=t, tick=k, position=pos, velocity=np.zeros((3, 2)), active=active,
                        radius=np.full(3, 0.25))
        rs = RobotState(position=np.array([-3.0, 0.0]), velocity=np.array([0.5, 0.0]), radius=0.3)
        out.append(SimObservation(time=t, tick=k, dt=0.1, robot=rs, goal=np.array([5.0, 0.0]), pedestrians=ws,
                                  walls=np.zeros((0, 2, 2))))
    return out


@pytest.mark.parametrize("forecaster", ["cv", "mairl_cv"])
def test_socnav_forecasters_reject_nan_of_a_present_pedestrian_at_an_earlier_tick(forecaster):
    from socnav.predictors import ConstantVelocityForecaster, ForecastSetup, MairlForecaster

    fc = (ConstantVelocityForecaster() if forecaster == "cv"
          else MairlForecaster("cv", ForecastSetup(predictor=_fitted_cv(), refresh_every=1)))
    fc.reset(None, 0)  # type: ignore[arg-type]
    obs = socnav_observations(12, bad_tick=4, bad_ped=2, active_bad=True)
    for o in obs[:4]:
        fc.forecast(o)
    with pytest.raises(ValueError) as info:
        fc.forecast(obs[4])
    assert type(info.value) is ValueError
    assert "pedestrian 2 is present at tick 4" in str(info.value)


@pytest.mark.parametrize("forecaster", ["cv", "mairl_cv"])
def test_socnav_forecasters_accept_placeholder_nan_of_an_absent_pedestrian(forecaster):
    from socnav.predictors import ConstantVelocityForecaster, ForecastSetup, MairlForecaster

    fc = (ConstantVelocityForecaster() if forecaster == "cv"
          else MairlForecaster("cv", ForecastSetup(predictor=_fitted_cv(), refresh_every=1)))
    fc.reset(None, 0)  # type: ignore[arg-type]
    for o in socnav_observations(12, bad_tick=11, bad_ped=2, active_bad=False):
        out = fc.forecast(o)
    from mairl.types import as_mixture

    out = as_mixture(out)  # the mairl forecasters emit goal mixtures; cv a Gaussian (K = 1)
    assert np.all(np.isfinite(out.mean[:2])) and np.all(np.isfinite(out.cov[:2]))
    # Pedestrian 0 walks on at 1 m/s in +x (no one has left yet, so no goal pulls it elsewhere).
    assert out.mixture_mean()[0, 0] == pytest.approx([1.1 + 0.4, 0.0], abs=1e-6)


# ---- 4. coincident agents: the game separates them (or says it could not) --------------------------------------


def coincident_game(horizon: int = 40):
    from mairl.features import DEFAULT_FEATURES
    from mairl.scenes import DEFAULT_THETA
    from mairl.solver import Game

    theta = np.array([[DEFAULT_THETA[f] for f in DEFAULT_FEATURES]] * 2)
    game = Game.create(dt=0.2, horizon=horizon, goals=[[8.0, 0.0], [8.0, 0.0]], v_pref=1.2, radii=0.3)
    x0 = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    return game, x0, theta


def test_two_agents_with_one_start_and_goal_are_separated_by_the_game():
    from mairl.solver import solve_game

    game, x0, theta = coincident_game()
    sol = solve_game(game, x0, theta)
    pos = sol.agent_states[:, :, :2]
    dist = np.linalg.norm(pos[:, 0] - pos[:, 1], axis=-1)  # (T+1,)
    assert dist[0] == 0.0 and dist.max() > 0.6  # beyond the sum of the radii
    assert sol.converged
    # Symmetric game: the two agents mirror each other about the line of motion (y = 0), agent 0 to the left.
    assert np.allclose(pos[:, 0, 1], -pos[:, 1, 1], atol=1e-9) and pos[-1, 0, 1] > 0.0


def test_solver_reports_agents_it_could_not_separate(monkeypatch):
    import mairl.features.standard as features
    from mairl.solver import solve_game

    monkeypatch.setattr(features, "_break_coincidence", lambda e, dp, v: e)  # the former zero direction
    game, x0, theta = coincident_game()
    sol = solve_game(game, x0, theta)
    assert not sol.converged
    assert "agents 0 and 1 stay coincident at every step" in sol.diagnostics.message


def test_proximity_direction_is_antisymmetric_at_zero_distance():
    from mairl.features import FeatureParams, proximity_feature

    params = FeatureParams.create(goals=np.zeros((2, 2)), v_pref=1.0, radii=0.3)
    x = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    g = proximity_feature(x, None, params).grad_x  # (N, N, 4): d phi_i / d s_k
    # Pushed apart perpendicular to the common velocity (+x): descent moves agent 0 to +y and agent 1 to -y.
    assert g[0, 0, 1] < 0.0 and g[1, 1, 1] > 0.0 and g[0, 0, 1] == -g[1, 1, 1]
    assert g[0, 0, 0] == 0.0 and g[1, 1, 0] == 0.0


def test_proximity_feature_is_bit_identical_for_agents_apart(monkeypatch):
    import mairl.features as features
    import mairl.features.standard as standard

    rng = np.random.default_rng(3)
    x = rng.normal(size=(5, 4, 4))  # (batch, N, 4), all pairs apart
    x[0, 1, :2] = x[0, 0, :2] + [1e-12, 0.0]  # one pair 1e-12 m apart: not coincident
    params = features.FeatureParams.create(goals=np.zeros((4, 2)), v_pref=1.0, radii=0.3)
    for exact in (False, True):
        new = features.proximity_feature(x, None, params, exact)
        with monkeypatch.context() as m:
            m.setattr(standard, "_break_coincidence", lambda e, dp, v: e)
            old = features.proximity_feature(x, None, params, exact)
        for name in ("value", "grad_x", "hess_pair"):
            assert np.array_equal(getattr(new, name), getattr(old, name))
