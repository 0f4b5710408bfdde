"""Batch cost of the whole loop: intersection episodes (60 s limit) of the shipped `mpc` planner with `mairl`
forecasts among the `mairl` crowd, as the ratio of simulated to wall-clock time, on one core (one thread).

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_episode.py [--scenarios intersection_wes,...] [--seeds 0:2]
                                                              [--planner mpc] [--predictor mairl] [--crowd mairl]
                                                              [--out results/bench/episode.md]

Each episode runs as `socnav run` runs it (socnav.rollout.run_episode, no counterfactual rerun) and ends at the
goal or at the scenario's 60 s limit. Simulated time = the episode's last time stamp; wall time = the whole
run_episode call (pedestrian spawning, forecasts, plans, the crowd, physics). The forecaster is wrapped to time its
`forecast` calls; plan, crowd and physics times come from the episode's own logs (wall times); the CPU columns are
the process CPU time of the episode (what one dedicated core would take, without waiting for other processes).
The planner, forecaster and crowd are built once (as a batch worker would) before the first episode. Target:
ratio >= 5 (pooled: total simulated time over total wall time).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, set before numpy is imported

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from socnav.crowds import make_crowd  # noqa: E402
from socnav.planners import make_planner  # noqa: E402
from socnav.predictors import ForecastSetup, make_forecaster  # noqa: E402
from socnav.rollout import run_episode  # noqa: E402
from socnav.scenario import load_scenario  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


class TimedForecaster:
    """Wraps a forecaster and sums the wall time of its `forecast` calls."""

    def __init__(self, inner) -> None:  # noqa: ANN001 - any Forecaster
        self.inner, self.seconds, self.calls = inner, 0.0, 0

    def reset(self, scenario, seed: int) -> None:  # noqa: ANN001
        self.seconds, self.calls = 0.0, 0
        self.inner.reset(scenario, seed)

    def forecast(self, observation):  # noqa: ANN001, ANN201
        t0 = time.perf_counter()
        try:
            return self.inner.forecast(observation)
        finally:
            self.seconds += time.perf_counter() - t0
            self.calls += 1


def parse_seeds(text: str) -> list[int]:
    if ":" in text:
        a, b = text.split(":")
        return list(range(int(a), int(b)))
    return [int(s) for s in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="intersection_wes,intersection_sne")
    ap.add_argument("--seeds", default="0:2")
    ap.add_argument("--planner", default="mpc")
    ap.add_argument("--predictor", default="mairl")
    ap.add_argument("--crowd", default="mairl")
    ap.add_argument("--out", default="results/bench/episode.md")
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    planner = make_planner(args.planner)
    inner = make_forecaster(args.predictor, ForecastSetup(crowd=args.crowd))
    predictor = None if inner is None else TimedForecaster(inner)
    crowd = make_crowd(args.crowd)
    build = time.perf_counter() - t0
    lines = ["| scenario | seed | outcome | simulated [s] | wall [s] | ratio | CPU [s] | CPU ratio | forecast [s] | "
             "plan [s] | crowd [s] | physics [s] | plan median [ms] | plan p95 [ms] | max pedestrians |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    sim_total, wall_total, cpu_total, ratios, plan_ticks = 0.0, 0.0, 0.0, [], []
    for name in args.scenarios.split(","):
        scenario = load_scenario(REPO / "scenarios" / f"{name}.toml")
        for seed in seeds:
            c0, p0 = time.perf_counter(), time.process_time()
            ep = run_episode(scenario, planner, crowd, seed, predictor, planner_name=args.planner,
                             crowd_name=args.crowd, predictor_name=args.predictor)
            wall, cpu = time.perf_counter() - c0, time.process_time() - p0
            cpu_total += cpu
            sim = float(ep.time[-1])
            pt = np.asarray(ep.plans.time_s)
            plan_ticks.append(pt)
            sim_total, wall_total = sim_total + sim, wall_total + wall
            ratios.append(sim / wall)
            fc = 0.0 if predictor is None else predictor.seconds
            lines.append(
                f"| {name} | {seed} | {ep.outcome} | {sim:.1f} | {wall:.1f} | {sim / wall:.2f} | {cpu:.1f} | "
                f"{sim / cpu:.2f} | {fc:.1f} | "
                f"{pt.sum():.1f} | {np.sum(ep.crowd_time_s):.1f} | {np.sum(ep.physics_time_s):.1f} | "
                f"{1e3 * np.median(pt):.2f} | {1e3 * np.percentile(pt, 95):.2f} | "
                f"{int(ep.ped_active.sum(axis=1).max())} |")
            print(lines[-1], flush=True)
    load_after = os.getloadavg()[0]
    pooled = sim_total / wall_total
    allp = np.concatenate(plan_ticks)
    summary = [
        f"Pooled: {sim_total:.1f} s simulated in {wall_total:.1f} s wall: ratio {pooled:.2f} (median episode "
        f"{np.median(ratios):.2f}); target >= 5: {'met' if pooled >= 5 else 'MISSED'}; by process CPU time (one "
        f"core without waiting for the other sessions): {sim_total / cpu_total:.2f}. Plan time per tick over all "
        f"episodes: median {1e3 * np.median(allp):.2f} ms, p95 {1e3 * np.percentile(allp, 95):.2f} ms.",
        f"Build (planner, forecaster, crowd; once): {build:.1f} s. Load average (1 min) before / after: "
        f"{load_before:.2f} / {load_after:.2f} on {os.cpu_count()} cores (niceness {os.nice(0)}; other processes "
        "inflate wall times).",
    ]
    print("\n".join(summary))
    given = " ".join(argv if argv is not None else sys.argv[1:])
    niceness = os.nice(0)
    prefix = f"nice -n {niceness} " if niceness else ""
    cmd = f"{prefix}env OMP_NUM_THREADS=1 .venv/bin/python bench/bench_episode.py {given}".strip()
    doc = ["# Episode real-time ratio benchmark", "", f"Command: `{cmd}` (from the repository root)", "",
           f"Machine: {platform.machine()}, {os.cpu_count()} cores, one thread (BLAS threads 1); Python "
           f"{platform.python_version()}, numpy {np.__version__}.", "",
           f"Work: planner `{args.planner}`, predictor `{args.predictor}`, crowd `{args.crowd}`, scenarios "
           f"{args.scenarios}, seeds {args.seeds}; each episode ends at the goal or at the 60 s limit.", "",
           *lines, "", *summary, ""]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
