"""Benchmark of the `mpc` planner tick: 20 pedestrians, horizon 20, dt 0.2 s, on one core (one thread).

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_mpc.py [--ticks 200] [--pedestrians 20] [--repeats 3]
                                                          [--seed 0] [--pin] [--out results/bench/mpc.md]

A synthetic crowd of N pedestrians walks with random constant velocities (0.5-1.5 m/s, random headings) inside
a 16 m x 8 m box, bouncing off its sides; the forecast is constant velocity with a covariance growing in time,
(0.1 m + 0.25 m/s * t)^2 along the walking direction and (0.1 m + 0.15 m/s * t)^2 across it, at dt 0.2 s for 20
steps. The robot crosses the box from x = -10 m to x = +10 m and back (goal swapped on arrival) between two corridor
walls, advanced by its command every control period of 0.1 s. The tick time is the wall time of `plan()`: input
checks, the constraint data in numpy, the parameter assignment, the solve and the output; its CPU (thread) time is
reported too, since other processes on the machine inflate wall times. The planner is built (and its problem
compiled) before the first tick; the first tick of each repeat (the solver's setup) is reported separately.
Targets: median < 25 ms, p95 < 50 ms (issue 16; the earlier 5 / 10 ms are reported too).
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

from mairl.types import GaussianForecast  # noqa: E402
from socnav.episode import Observation, RobotState, WorldState  # noqa: E402
from socnav.planners.mpc import MPCConfig, MPCPlanner  # noqa: E402
from socnav.scenario import RobotSpec, Scenario  # noqa: E402

BOX = (-8.0, 8.0, -4.0, 4.0)
CONTROL_DT = 0.1


def crowd_forecast(position: np.ndarray, velocity: np.ndarray, dt: float, horizon: int) -> GaussianForecast:
    """Constant-velocity forecast with an anisotropic covariance growing linearly in standard deviation."""
    t = dt * np.arange(1, horizon + 1)  # (H,)
    mean = position[:, None] + t[None, :, None] * velocity[:, None]  # (N, H, 2)
    speed = np.maximum(np.linalg.norm(velocity, axis=1, keepdims=True), 1e-9)
    along = velocity / speed  # (N, 2)
    across = np.stack([-along[:, 1], along[:, 0]], axis=1)
    s_along, s_across = 0.1 + 0.25 * t, 0.1 + 0.15 * t  # (H,)
    cov = (s_along[None, :, None, None] ** 2 * along[:, None, :, None] * along[:, None, None, :]
           + s_across[None, :, None, None] ** 2 * across[:, None, :, None] * across[:, None, None, :])
    return GaussianForecast(mean=mean, cov=cov, dt=dt)


def run(ticks: int, n: int, seed: int, config: MPCConfig) -> dict[str, np.ndarray]:
    """One crossing: per-tick wall and CPU time of plan(), solve times, slack and status."""
    rng = np.random.default_rng(seed)
    pos = np.column_stack([rng.uniform(BOX[0], BOX[1], n), rng.uniform(BOX[2], BOX[3], n)])
    heading = rng.uniform(0.0, 2.0 * np.pi, n)
    vel = rng.uniform(0.5, 1.5, n)[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    radius = np.full(n, 0.25)
    scenario = Scenario(robot=RobotSpec(start=(-10.0, 0.0), goal=(10.0, 0.0)))
    planner = MPCPlanner(config)
    planner.reset(scenario, seed)
    robot_p, robot_v = np.array([-10.0, 0.0]), np.zeros(2)
    goal = np.array([10.0, 0.0])
    walls = np.array([[[-12.0, -5.0], [12.0, -5.0]], [[-12.0, 5.0], [12.0, 5.0]]])  # corridor sides
    rec = {k: np.zeros(ticks) for k in ("tick", "cpu", "solve_wall", "solver", "slack", "status", "iterations")}
    min_dist = np.inf
    for k in range(ticks):
        ws = WorldState(time=k * CONTROL_DT, tick=k, position=pos.copy(), velocity=vel.copy(),
                        active=np.ones(n, dtype=bool), radius=radius)
        obs = Observation(time=k * CONTROL_DT, tick=k, dt=CONTROL_DT, robot=RobotState(robot_p, robot_v, 0.3),
                          goal=goal, pedestrians=ws, walls=walls,
                          forecast=crowd_forecast(pos, vel, config.dt, config.horizon))
        c0, t0 = time.thread_time(), time.perf_counter()
        out = planner.plan(obs)
        rec["tick"][k], rec["cpu"][k] = time.perf_counter() - t0, time.thread_time() - c0
        rec["solve_wall"][k] = out.stats["solve_wall_s"]
        rec["solver"][k] = out.stats["solve_time_s"]
        rec["slack"][k] = out.stats["max_slack"]
        rec["iterations"][k] = out.stats["iterations"]
        rec["status"][k] = out.stats["status_code"] if out.status != "fallback" else -1
        robot_v = np.asarray(out.velocity, dtype=float)
        robot_p = robot_p + CONTROL_DT * robot_v
        if np.linalg.norm(robot_p - goal) < 0.3:
            goal = -goal
        pos = pos + CONTROL_DT * vel
        for axis, (lo, hi) in enumerate(((BOX[0], BOX[1]), (BOX[2], BOX[3]))):
            out_of = (pos[:, axis] < lo) | (pos[:, axis] > hi)
            vel[out_of, axis] *= -1.0
            pos[:, axis] = np.clip(pos[:, axis], lo, hi)
        min_dist = min(min_dist, float(np.min(np.linalg.norm(pos - robot_p, axis=1) - radius - 0.3)))
    rec["min_clearance"] = np.array([min_dist])
    rec["fallbacks"] = np.array([planner.fallback_count])
    return rec


def stats_ms(x: np.ndarray) -> tuple[float, float, float]:
    ms = 1e3 * x
    return float(np.median(ms)), float(np.percentile(ms, 95)), float(ms.max())


def row(name: str, x: np.ndarray) -> str:
    med, p95, mx = stats_ms(x)
    return f"| {name} | {med:.2f} | {p95:.2f} | {mx:.2f} |"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=200)
    ap.add_argument("--pedestrians", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3, help="independent runs of the same crossing (fresh planners)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/bench/mpc.md")
    ap.add_argument("--pin", action="store_true", help="pin the process to the first allowed CPU (Linux)")
    ap.add_argument("--interaction-iterations", type=int, default=0,
                    help="MPCConfig.interaction_iterations (2: the mpc_ia planner)")
    ap.add_argument("--risk-allocation", default="joint", choices=("joint", "per_step"))
    ap.add_argument("--cvxpy", action="store_true", help="solve PIQP through cvxpy (MPCConfig.direct=False)")
    args = ap.parse_args(argv)
    if args.pin and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    import cvxpy
    import piqp

    config = MPCConfig(horizon=20, dt=0.2, max_pedestrians=args.pedestrians,
                       interaction_iterations=args.interaction_iterations, risk_allocation=args.risk_allocation,
                       direct=not args.cvxpy)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    MPCPlanner(config)
    build = time.perf_counter() - t0
    runs = [run(args.ticks, args.pedestrians, args.seed, config) for _ in range(args.repeats)]
    load_after = os.getloadavg()[0]
    steady = slice(1, None)  # the first tick sets the solver up; reported separately
    pooled = {k: np.concatenate([r[k][steady] for r in runs]) for k in ("tick", "cpu", "solve_wall", "solver")}
    lines = ["| per tick [ms], ticks 2.. of every repeat | median | p95 | max |", "|---|---|---|---|"]
    for i, r in enumerate(runs):
        lines.append(row(f"repeat {i + 1}: plan() wall time", r["tick"][steady]))
    lines += [
        row(f"all {args.repeats} repeats: plan() wall time", pooled["tick"]),
        row("all repeats: plan() CPU time (thread)", pooled["cpu"]),
        row("all repeats: problem.solve wall time", pooled["solve_wall"]),
        row("all repeats: PIQP-reported solve time", pooled["solver"]),
    ]
    med, p95, _ = stats_ms(pooled["tick"])
    r0 = runs[0]
    status = r0["status"]
    summary = [
        f"Build + compile (once per planner): {1e3 * build:.0f} ms; first tick (solver setup): "
        f"{1e3 * np.median([r['tick'][0] for r in runs]):.1f} ms (median over repeats).",
        f"Per run of {args.ticks} ticks (all repeats identical): optimal {int(np.sum(status == 0))}, "
        f"other {int(np.sum(status > 0))}, fallback {int(r0['fallbacks'][0])}; PIQP iterations median "
        f"{np.nanmedian(r0['iterations']):.0f}, max {np.nanmax(r0['iterations']):.0f}; ticks with slack > 1e-6 m: "
        f"{int(np.sum(r0['slack'] > 1e-6))} (max {np.nanmax(r0['slack']):.2f} m: the synthetic pedestrians do not "
        f"react and walk into the robot); min executed surface clearance {r0['min_clearance'][0]:.3f} m.",
        f"Load average (1 min) before / after: {load_before:.2f} / {load_after:.2f} on {os.cpu_count()} cores "
        f"(niceness {os.nice(0)}; other processes inflate wall times, the CPU-time row is unaffected by waiting).",
        f"Targets (pooled wall time): issue 16: median < 25 ms: {med:.2f} ms ({'met' if med < 25 else 'MISSED'}), "
        f"p95 < 50 ms: {p95:.2f} ms ({'met' if p95 < 50 else 'MISSED'}); the earlier ones: median < 5 ms "
        f"({'met' if med < 5 else 'MISSED'}), p95 < 10 ms ({'met' if p95 < 10 else 'MISSED'}).",
    ]
    print("\n".join(lines + [""] + summary))
    given = " ".join(argv if argv is not None else sys.argv[1:])
    niceness = os.nice(0)
    prefix = f"nice -n {niceness} " if niceness else ""
    cmd = f"{prefix}env OMP_NUM_THREADS=1 .venv/bin/python bench/bench_mpc.py {given}".strip()
    doc = [
        "# MPC planner tick benchmark",
        "",
        f"Command: `{cmd}` (from the repository root)",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, one thread (BLAS threads 1"
        f"{', pinned to one CPU' if args.pin else ''}); "
        f"Python {platform.python_version()}, numpy {np.__version__}, cvxpy {cvxpy.__version__}, "
        f"piqp {piqp.__version__}.",
        "",
        f"Work: {args.pedestrians} pedestrians with constant-velocity forecasts and growing anisotropic covariances, "
        f"horizon {config.horizon} at dt {config.dt} s, {config.max_walls} wall slots (2 corridor walls), "
        f"{config.polygon_faces}-gon speed and acceleration limits, risk allocation {config.risk_allocation}, "
        f"interaction iterations {config.interaction_iterations}, solver {config.solvers[0]} "
        f"({'through cvxpy' if args.cvxpy else 'called directly'}) "
        f"(fallback {', '.join(config.solvers[1:])}); the robot crosses the crowd and back over {args.ticks} "
        f"control ticks of {CONTROL_DT} s (seed {args.seed}). Tick = time of `plan()`: input checks, the constraint "
        "data in numpy, the QP data, the solve and the output.",
        "",
        *lines,
        "",
        *summary,
        "",
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
