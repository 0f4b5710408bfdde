"""Benchmark of the learned predictors: one ETH/UCY leave-one-out fit, and prediction of a 10-agent window.

    python bench/bench_predict.py --data-dir ../shared/data/ethucy [--scene eth] [--predictors maxent,mairl,mairl_goals]
        [--out results/bench/predict.md]

Targets (issue 4): one leave-one-out fit < 5 min on 2 cores; prediction of one window for 10 agents < 50 ms;
(issue 15) the same with K = 5 goal modes for ``mairl_goals``. Prediction is timed as the median over windows with
at least 10 agents (test windows first, then training windows), each cut to its first 10 agents; ``mairl_goals`` is
given each window's scene context (its goals: the training goal set of the window's frame, or online goals), and
the table reports the mean number of modes with positive weight per agent.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

from mairl.data import ethucy_splits
from mairl.evaluate import scene_contexts
from mairl.predictors import ScenePredictor, get_predictor
from mairl.types import Observation, as_mixture


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-dir", type=Path, default=Path("../shared/data/ethucy"))
    ap.add_argument("--scene", default="eth")
    ap.add_argument("--windows", type=int, default=30, help="10-agent windows to time")
    ap.add_argument("--predictors", default="maxent,mairl,mairl_goals")
    ap.add_argument("--out", type=Path, default=Path("results/bench/predict.md"))
    args = ap.parse_args(argv)
    split = ethucy_splits(args.data_dir, [args.scene])[0]
    rows = []
    pool = list(split.test.windows) + list(split.train.windows)
    contexts = scene_contexts(split.test.windows) + scene_contexts(split.train.windows)
    dense = [(w, c) for w, c in zip(pool, contexts, strict=True) if w.n_agents >= 10][: args.windows]
    for name in args.predictors.split(","):
        t0 = time.perf_counter()
        model = get_predictor(name).fit(split.train.windows)
        fit_s = time.perf_counter() - t0
        times, modes = [], []
        rng = np.random.default_rng(0)
        for w, ctx in dense:
            obs = w.observation
            obs10 = Observation(xy=obs.xy[:10], dt=obs.dt, agent=obs.agent[:10])
            t1 = time.perf_counter()
            if isinstance(model, ScenePredictor):
                out = model.predict_in_scene(obs10, w.n_pred, rng, ctx)
            else:
                out = model.predict(obs10, w.n_pred, rng)
            times.append(time.perf_counter() - t1)
            modes.append(float(np.mean(np.count_nonzero(as_mixture(out).weights > 0, axis=1))))
        med = 1e3 * float(np.median(times)) if times else float("nan")
        k = float(np.mean(modes)) if modes else float("nan")
        rows.append((name, fit_s, med, len(times), k))
        print(f"{name:11s} fit on {args.scene}/train {fit_s:6.1f} s   predict 10 agents: median {med:6.1f} ms "
              f"over {len(times)} windows, {k:.2f} modes per agent", flush=True)
    lines = [
        "# Learned-predictor benchmark",
        "",
        f"Command: `python bench/bench_predict.py --data-dir {args.data_dir} --scene {args.scene} --predictors "
        f"{args.predictors}` ({platform.machine()}, Python {sys.version.split()[0]}, numpy {np.__version__}; a shared "
        "2-core machine).",
        "",
        "| predictor | leave-one-out fit [s] | predict one 10-agent window, median [ms] | windows timed "
        "| modes per agent |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {n} | {f:.1f} | {m:.1f} | {c} | {k:.2f} |" for n, f, m, c, k in rows]
    lines += ["", "Targets: fit < 300 s on 2 cores; prediction < 50 ms for 10 agents (mairl_goals: with K = 5 goal "
              "modes).", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
