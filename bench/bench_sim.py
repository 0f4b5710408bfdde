"""Simulation speed: a 60 s intersection_dense episode at 10 Hz with the goal_seek robot, for 10/20/40/80
pedestrians present at once, as the ratio of simulated to wall-clock time (median of repeats), on one core. Several
crowds (``--crowd mairl,social_force``) run side by side in one run (same scenarios, same seed, interleaved per
count), and the report adds their ratios: crowd time per tick and pedestrian-pedestrian contacts per simulated
minute relative to the last crowd listed.

The flow rates of intersection_dense are scaled so that the mean number of pedestrians present equals the target
count (calibrated with a few social-force runs; the walkways are pre-filled at t = 0), and the
robot's preferred speed is lowered so that it is still crossing at 60 s (the episode runs the full minute).

    .venv/bin/python bench/bench_sim.py [--crowd mairl,social_force] [--counts 10,20,40,80] [--repeats 3]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core: no BLAS threads

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import importlib.metadata  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from socnav.crowds import crowd_names, make_crowd  # noqa: E402
from socnav.planners import make_planner  # noqa: E402
from socnav.rollout import run_episode  # noqa: E402
from socnav.scenario import Scenario, expected_presence, load_scenario  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


class CpuTimedCrowd:
    """Wraps a crowd and sums the process CPU time of its `act` calls (robust to other load on the machine, unlike
    the episode's wall-clock crowd times); other attributes (e.g. `stats`) are the inner crowd's."""

    def __init__(self, inner) -> None:  # noqa: ANN001 - any crowd model
        self.inner, self.cpu_s, self.ticks = inner, 0.0, 0

    def reset(self, scenario, pedestrians, rng) -> None:  # noqa: ANN001
        self.cpu_s, self.ticks = 0.0, 0
        self.inner.reset(scenario, pedestrians, rng)

    def act(self, world, robot, rng):  # noqa: ANN001, ANN201
        c0 = time.process_time()
        try:
            return self.inner.act(world, robot, rng)
        finally:
            self.cpu_s += time.process_time() - c0
            self.ticks += 1

    def __getattr__(self, name: str):  # noqa: ANN204
        return getattr(self.inner, name)


def scaled_scenario(base: Scenario, factor: float, duration: float) -> Scenario:
    """intersection_dense with flow rates x factor and a robot still crossing at the end."""
    flows = tuple(dataclasses.replace(f, rate=f.rate * factor) for f in base.flows)
    robot = dataclasses.replace(base.robot, preferred_speed=0.35)  # 23 m at 0.35 m/s: > 60 s
    return dataclasses.replace(base, flows=flows, robot=robot, duration=duration)


def calibrated_scenario(base: Scenario, count: int, duration: float, seed: int) -> Scenario:
    """Scale the rates so that the mean number present equals `count`: start from the free-flow estimate, then
    correct twice by the measured mean under social force (crowding slows walkers, so more are present). The
    same scenario is then used for every crowd model."""
    factor = count / expected_presence(base)
    for _ in range(2):
        ep = run_episode(scaled_scenario(base, factor, duration), make_planner("goal_seek"),
                         make_crowd("social_force"), seed)
        factor *= count / ep.ped_active.sum(axis=1).mean()
    return scaled_scenario(base, factor, duration)


def _weights_note(base: Scenario) -> str:
    """Where the mairl crowd's weights come from (the scenario's [crowd.mairl] weights, else the default)."""
    from socnav.crowds import load_weight_population

    pop = load_weight_population(base.crowd.mairl.weights, base.source)
    prov = pop.provenance or {}
    where = base.crowd.mairl.weights or "default population"
    return (f"{where}: {prov.get('source') or prov.get('command') or '?'}; median "
            f"{dict(zip(pop.features, (round(float(x), 4) for x in pop.median), strict=True))}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--crowd", default="social_force",
                   help=f"crowd model(s), comma list ({', '.join(crowd_names())}); ratios are to the last one")
    p.add_argument("--counts", default="10,20,40,80", help="pedestrians present at once, comma list")
    p.add_argument("--repeats", type=int, default=3, help="repeats per count (median reported)")
    p.add_argument("--duration", type=float, default=60.0, help="simulated time per episode [s]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(REPO / "results" / "bench" / "sim.md"), help="markdown report")
    args = p.parse_args(argv)
    crowds = args.crowd.split(",")
    for c in crowds:
        if c not in crowd_names():
            p.error(f"argument --crowd: unknown crowd model '{c}' (registered: {', '.join(crowd_names())})")
    counts = [int(c) for c in args.counts.split(",")]
    base = load_scenario(REPO / "scenarios" / "intersection_dense.toml")

    header = ("| crowd | target N | present mean / max | total N | sim / wall (median) | min-max | "
              "sim / CPU (median) | crowd ms/tick | crowd CPU ms/tick | physics ms/tick | planner ms/tick | "
              "ped-ped contacts | contacts / sim min |")
    lines = [header, "|---" * (header.count("|") - 1) + "|"]
    print(header)
    print(lines[1])
    load_before = os.getloadavg()
    diagnostics = []
    ratio_rows = []
    for count in counts:
        s = calibrated_scenario(base, count, args.duration, args.seed)
        per_crowd = {}
        for crowd_name in crowds:
            ratios, cpu_ratios, eps, crowd_cpu = [], [], [], []
            for _ in range(args.repeats):
                crowd, planner = CpuTimedCrowd(make_crowd(crowd_name)), make_planner("goal_seek")
                t0, c0 = time.perf_counter(), time.process_time()
                ep = run_episode(s, planner, crowd, args.seed)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                ratios.append(ep.duration_s / wall)
                cpu_ratios.append(ep.duration_s / cpu)
                crowd_cpu.append(crowd.cpu_s / max(crowd.ticks, 1))
                eps.append(ep)
            if hasattr(crowd, "stats"):  # e.g. the mairl crowd's solver diagnostics (last repeat)
                diagnostics.append(f"- {crowd_name} {count}: {crowd.stats}")
            ep = eps[0]
            present = ep.ped_active.sum(axis=1)
            c = ep.contacts
            contacts = int(np.count_nonzero((c.a >= 0) & (c.b >= 0)))
            crowd_ms = 1e3 * float(np.median([e.crowd_time_s.mean() for e in eps]))
            crowd_cpu_ms = 1e3 * float(np.median(crowd_cpu))
            per_min = contacts / (ep.duration_s / 60.0)
            per_crowd[crowd_name] = (crowd_ms, crowd_cpu_ms, per_min)
            line = (f"| {crowd_name} | {count} | {present.mean():.1f} / {present.max()} | {ep.num_pedestrians} | "
                    f"{statistics.median(ratios):.0f}x | {min(ratios):.0f}-{max(ratios):.0f}x | "
                    f"{statistics.median(cpu_ratios):.0f}x | {crowd_ms:.2f} | {crowd_cpu_ms:.2f} | "
                    f"{1e3 * np.median([e.physics_time_s.mean() for e in eps]):.2f} | "
                    f"{1e3 * np.median([e.plans.time_s.mean() for e in eps]):.3f} | {contacts} | {per_min:.1f} |")
            print(line, flush=True)
            lines.append(line)
        ref_ms, ref_cpu, ref_c = per_crowd[crowds[-1]]
        for crowd_name in crowds[:-1]:
            ms, cpu_ms, cm = per_crowd[crowd_name]
            ratio_rows.append(f"| {crowd_name} / {crowds[-1]} | {count} | {ms / ref_ms:.1f}x | "
                              f"{cpu_ms / ref_cpu:.1f}x | {cm:.1f} / {ref_c:.1f} |")

    niceness = os.nice(0)
    command = (f"{f'nice -n {niceness} env ' if niceness else ''}OMP_NUM_THREADS=1 .venv/bin/python bench/bench_sim.py "
               + " ".join(a for a in (sys.argv[1:] if argv is None else argv)))
    report = [
        "# Simulation speed",
        "",
        f"`{command.strip()}`",
        "",
        f"A {args.duration:.0f} s `intersection_dense` episode at 10 Hz (dt = 0.1 s, 10 physics substeps), crowd(s)",
        f"`{args.crowd}` (side by side in this run), robot `goal_seek` (preferred speed lowered to 0.35 m/s so it",
        "is still crossing at the end),",
        "flow rates scaled so the mean number of pedestrians present equals the target (calibrated with social force;",
        "walkways pre-filled at t = 0). Ratio = simulated time / wall-clock time of `run_episode`, median of",
        f"{args.repeats} repeats, one process, BLAS threads 1; sim / CPU uses the process CPU time instead (robust to",
        "other load on the machine). Total N = pedestrians of the episode (the fixed agent",
        "count with the active mask). Times per tick are means over the episode; crowd ms/tick is the episode's",
        "wall-clock log, crowd CPU ms/tick the process CPU time of the crowd's `act` calls (the ratio to rely on",
        "when other processes share the cores).",
        "",
        *lines,
        "",
        *(["Ratios (same scenario and seed, this run):", "",
           "| crowds | target N | crowd time per tick (wall) | crowd CPU time per tick | ped-ped contacts per "
           "simulated minute |",
           "|---|---|---|---|---|", *ratio_rows, ""] if ratio_rows else []),
        f"Load average (1, 5, 15 min) before: {', '.join(f'{x:.2f}' for x in load_before)}; after: "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())} (on {os.cpu_count()} cores).",
        "",
        *(["Crowd diagnostics (last repeat):", "", *diagnostics, ""] if diagnostics else []),
        *([f"mairl weights: {_weights_note(base)}", ""] if "mairl" in crowds else []),
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}, pymunk {importlib.metadata.version('pymunk')}.",
        "",
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(report))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
