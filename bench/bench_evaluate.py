"""Benchmark of the prediction harness: the full ETH/UCY leave-one-out evaluation of `cv`.

    python bench/bench_evaluate.py [--data-dir ../shared/data/ethucy] [--repeats 3] [--out results/bench/evaluate.md]

Times, per repeat, each stage of `mairl evaluate --dataset ethucy --predictors cv`: reading and windowing the five
scenes' train and test files, fitting and scoring (K = 20 samples per forecast), and writing the report with its
figures; then one end-to-end run of the console command in a fresh process (imports included). Prints the median
of each stage and the total, and writes a Markdown summary. Target: the full evaluation in under 2 minutes on
2 cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mairl.data import ethucy_splits
from mairl.evaluate import evaluate
from mairl.evaluate_report import write_report

REPO = Path(__file__).resolve().parents[1]
TARGET_S = 120.0


def main(argv: list[str] | None = None) -> int:
    default_data = Path(os.environ.get("SOCNAV_DATA", REPO.parent / "shared" / "data")) / "ethucy"
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-dir", type=Path, default=default_data)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=REPO / "results" / "bench" / "evaluate.md")
    args = ap.parse_args(argv)
    if not args.data_dir.is_dir():
        print(f"ETH/UCY data not found at {args.data_dir}", file=sys.stderr)
        return 1

    stages: dict[str, list[float]] = {"read + window": [], "fit + score": [], "report + figures": [], "total": []}
    n_windows = n_agent_windows = 0
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            splits = ethucy_splits(args.data_dir)
            t1 = time.perf_counter()
            ev = evaluate(["cv"], splits, seed=0)
            t2 = time.perf_counter()
            write_report(ev, tmp, dataset="ethucy", command="bench")
            t3 = time.perf_counter()
        stages["read + window"].append(t1 - t0)
        stages["fit + score"].append(t2 - t1)
        stages["report + figures"].append(t3 - t2)
        stages["total"].append(t3 - t0)
        mean = ev.results()["cv"]["mean"]
        n_windows, n_agent_windows = int(mean["n_windows"]), int(mean["n_agent_windows"])
        ade, fde = mean["ade"], mean["fde"]

    with tempfile.TemporaryDirectory() as tmp:
        cli = [str(Path(sys.executable).with_name("mairl")), "evaluate", "--dataset", "ethucy", "--data-dir",
               str(args.data_dir), "--predictors", "cv", "--out", tmp, "--no-progress"]
        t0 = time.perf_counter()
        subprocess.run(cli, check=True, stdout=subprocess.DEVNULL)
        t_cli = time.perf_counter() - t0

    lines = [f"{name:>18s}: median {np.median(v):6.2f} s  (min {min(v):6.2f}, max {max(v):6.2f})"
             for name, v in stages.items()]
    lines.append(f"{'end-to-end CLI':>18s}: {t_cli:6.2f} s (one run, fresh process)")
    verdict = "PASS" if max(max(stages["total"]), t_cli) < TARGET_S else "FAIL"
    print(f"ETH/UCY cv evaluation: {n_windows} test windows, {n_agent_windows} agent-windows, "
          f"mean ADE/FDE {ade:.3f}/{fde:.3f} m")
    print("\n".join(lines))
    print(f"target < {TARGET_S:.0f} s: {verdict}")

    given = argv if argv is not None else sys.argv[1:]
    command = ".venv/bin/python bench/bench_evaluate.py " + shlex.join(given)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        "# Benchmark: full ETH/UCY evaluation of `cv`\n\n"
        f"Command: `{command.strip()}` (from the repository root)\n\n"
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}; {args.repeats} repeats.\n\n"
        f"Work: 5 leave-one-out scenes, {n_windows} test windows / {n_agent_windows} agent-windows scored "
        f"(mean ADE/FDE {ade:.3f}/{fde:.3f} m), K = 20 samples per forecast, training windows of every "
        "scene read and fitted.\n\n"
        "```\n" + "\n".join(lines) + "\n```\n\n"
        f"Target: under {TARGET_S:.0f} s on 2 cores — **{verdict}** (single process; the evaluation does not "
        "need the second core).\n"
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
