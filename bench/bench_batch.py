"""Benchmark of batch throughput: the process pool on 2 cores against the serial executor, 16 episodes.

    .venv/bin/python bench/bench_batch.py [--jobs 2] [--seeds 8] [--duration 12] [--repeats 2]
                                          [--out results/bench/batch.md]

Grid: the corridor and crossing_low scenarios cut to `duration` seconds x planner mpc x predictor cv x their
social-force crowd x `seeds` seeds (2 x 8 = 16 episodes), each with its counterfactual run and all metrics,
written to a fresh run directory exactly as `socnav run` does (socnav.batch.run_batch: episode files, row files,
the table). Both executors start warm: the parent imports everything and builds (compiles) the MPC once before
the timings, which the forked pool workers inherit, so the ratio is the steady-state throughput of a long run;
the one-time warm-up is reported separately. Throughput = episodes / wall time of run_batch (pool start-up
included). Serial and process runs alternate `repeats` times; the ratio of the medians is reported. The rows of
both executors are checked to be equal (timing columns aside). Target: process pool >= 1.8x serial on 2 cores.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS thread per process, set before numpy is imported

import argparse  # noqa: E402
import csv  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def short_scenarios(d: Path, duration: float) -> list[Path]:
    files = []
    for src in ("corridor.toml", "crossing_low.toml"):
        text = (REPO / "scenarios" / src).read_text().replace("duration = 40.0", f"duration = {duration}")
        path = d / src
        path.write_text(text)
        files.append(path)
    return files


def rows_without_timing(table: Path) -> list[dict[str, str]]:
    from socnav.batch import TIMING_COLUMNS

    with table.open(newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(fh)]


def timed(specs: list, out: Path, executor: str, jobs: int) -> tuple[float, float]:
    """(wall, CPU of this process and its finished children) [s] of one run_batch."""
    from socnav.batch import run_batch

    t0, c0 = time.perf_counter(), os.times()
    summary = run_batch(specs, out, executor=executor, jobs=jobs, progress=False)
    wall, c1 = time.perf_counter() - t0, os.times()
    assert summary.ran == len(specs) and summary.failed == 0, summary
    cpu = (c1.user + c1.system + c1.children_user + c1.children_system
           - c0.user - c0.system - c0.children_user - c0.children_system)
    return wall, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=2, help="pool workers (default: 2)")
    parser.add_argument("--seeds", type=int, default=8, help="seeds per scenario (default: 8 -> 16 episodes)")
    parser.add_argument("--duration", type=float, default=12.0, help="episode time limit [s] (default: 12)")
    parser.add_argument("--repeats", type=int, default=2, help="alternating serial/process runs (default: 2)")
    parser.add_argument("--out", default=str(REPO / "results" / "bench" / "batch.md"), help="report file")
    args = parser.parse_args()

    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    import cvxpy
    import numpy as np

    from socnav.batch import expand_grid, warm_worker

    warm_worker(("mpc",))
    warm_s = time.perf_counter() - t0

    with tempfile.TemporaryDirectory() as tmp:
        files = short_scenarios(Path(tmp), args.duration)
        specs = expand_grid(files, ["mpc"], ["cv"], [""], list(range(args.seeds)))
        walls: dict[str, list[float]] = {"serial": [], "process": []}
        cpus: dict[str, list[float]] = {"serial": [], "process": []}
        for rep in range(args.repeats):
            for executor in ("serial", "process"):
                out = Path(tmp) / f"{executor}{rep}"
                wall, cpu = timed(specs, out, executor, 1 if executor == "serial" else args.jobs)
                walls[executor].append(wall)
                cpus[executor].append(cpu)
                print(f"repeat {rep + 1}: {executor:7s} {wall:6.2f} s wall, {len(specs) / wall:5.2f} episodes/s",
                      flush=True)
        same = rows_without_timing(Path(tmp) / "serial0" / "episodes.csv") == rows_without_timing(
            Path(tmp) / "process0" / "episodes.csv")
    load_after = os.getloadavg()[0]
    med = {k: statistics.median(v) for k, v in walls.items()}
    ratio = med["serial"] / med["process"]
    met = "met" if ratio >= 1.8 else "NOT met"
    print(f"throughput ratio process({args.jobs}) / serial: {ratio:.2f}x (target >= 1.8x: {met}); "
          f"rows equal: {same}")

    command = ".venv/bin/python bench/bench_batch.py" + "".join(
        f" {a}" for a in sys.argv[1:])
    lines = [
        "# Batch throughput benchmark: process pool vs serial", "",
        f"Command: `{command}` (from the repository root)", "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores; Python {platform.python_version()}, numpy "
        f"{np.__version__}, cvxpy {cvxpy.__version__}; pool start method fork, BLAS threads 1.", "",
        f"Work: {len(specs)} episodes = corridor and crossing_low cut to {args.duration:g} s x mpc x cv predictor x "
        f"social-force crowd x seeds 0..{args.seeds - 1}, each with its counterfactual run, all metrics, and the "
        "episode, row and table files written as by `socnav run` (socnav.batch.run_batch). Both executors warm "
        f"(imports and one compiled MPC, {warm_s:.2f} s once in the parent, inherited by the forked workers).", "",
        "| executor | wall time [s] (per repeat) | median | episodes/s | CPU [s] (median) |",
        "|---|---|---|---|---|",
    ]
    for executor in ("serial", "process"):
        label = "serial" if executor == "serial" else f"process pool ({args.jobs} workers)"
        lines.append(f"| {label} | {', '.join(f'{w:.2f}' for w in walls[executor])} | {med[executor]:.2f} | "
                     f"{len(specs) / med[executor]:.2f} | {statistics.median(cpus[executor]):.2f} |")
    lines += ["", f"Throughput ratio (median wall times): **{ratio:.2f}x** (target >= 1.8x: {met}). Rows of both "
              f"executors equal (timing columns aside): {same}.",
              f"Load average (1 min) before / after: {load_before:.2f} / {load_after:.2f} on {os.cpu_count()} cores "
              "(other processes on the machine lower the ratio)."]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
