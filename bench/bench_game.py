"""Benchmark of the game solver: median times at T = 20 for N = 2, 3, 5, 10 agents, on one core.

    python bench/bench_game.py [--repeats 30] [--out results/bench/game.md]

Measures (median over repeats, after one warm-up call): the LQ backward pass around the constant-velocity
nominal, the full iLQ solve of an N-agent crossing (mairl.scenes.crossing), and sampling 100 rollouts of the
resulting policy. Targets: backward pass for 5 agents < 1.5 ms; full iLQ solve of a 5-agent crossing < 20 ms.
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

from mairl.lq import solve_lq_game  # noqa: E402
from mairl.policy import sample_rollouts  # noqa: E402
from mairl.scenes import crossing  # noqa: E402
from mairl.solver import quadratize, solve_game  # noqa: E402


def median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def measure(n: int, horizon: int, repeats: int):
    """(n, backward pass ms, solve ms, iterations, converged, 100 rollouts ms) for an n-agent crossing."""
    game, x0, theta = crossing(n, horizon=horizon)
    A, B = game.matrices()
    xs = game.dynamics.constant_velocity(x0.reshape(n, 4), game.horizon)
    Q, l, R, r = quadratize(game, theta, xs, np.zeros((game.horizon, n, 2)))
    t_lq = median_ms(lambda: solve_lq_game(A, B, Q, l, R, r), repeats)
    sol = solve_game(game, x0, theta)
    t_solve = median_ms(lambda: solve_game(game, x0, theta), max(5, repeats // 3))
    policy = sol.policy()
    rng = np.random.default_rng(0)
    t_sample = median_ms(lambda: sample_rollouts(policy, x0, 100, rng), repeats)
    return n, t_lq, t_solve, sol.iterations, sol.converged, t_sample


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--out", default="results/bench/game.md")
    args = ap.parse_args(argv)
    rows = []
    for n in (2, 3, 5, 10):
        row = measure(n, args.horizon, args.repeats)
        rows.append(row)
        _, t_lq, t_solve, iters, conv, t_sample = row
        print(f"N={n:2d}  backward pass {t_lq:7.2f} ms   iLQ solve {t_solve:8.2f} ms ({iters} it, "
              f"converged={conv})   100 rollouts {t_sample:6.2f} ms", flush=True)
    n5 = next(r for r in rows if r[0] == 5)
    lines = [
        "# Game solver benchmark",
        "",
        f"Command: `python bench/bench_game.py --repeats {args.repeats} --horizon {args.horizon}` "
        f"(one thread; {platform.processor() or platform.machine()}, Python {sys.version.split()[0]}, "
        f"numpy {np.__version__}).",
        "",
        f"Medians at T = {args.horizon}, dt = 0.2 s; scene: N agents on a 4 m circle walking to the antipode "
        "(`mairl.scenes.crossing`), solver defaults (tol 1 cm, Gauss-Newton Hessians).",
        "",
        "| N | backward pass [ms] | full iLQ solve [ms] | iterations | converged | 100 rollouts [ms] |",
        "|---|---|---|---|---|---|",
    ]
    lines += [f"| {n} | {a:.2f} | {b:.2f} | {it} | {c} | {s:.2f} |" for n, a, b, it, c, s in rows]
    lines += [
        "",
        f"Targets: backward pass for 5 agents < 1.5 ms: {n5[1]:.2f} ms "
        f"({'met' if n5[1] < 1.5 else 'NOT met'}); full iLQ solve of a 5-agent crossing < 20 ms: {n5[2]:.2f} ms "
        f"({'met' if n5[2] < 20 else 'NOT met'}).",
        "",
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
